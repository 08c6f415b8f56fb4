//! The training loop shared by TD3, DDPG and SAC (Fujimoto et al.'s `main.py` loop): uniform
//! random actions for the first `start_steps` env steps, then the policy with exploration;
//! after each env step from `start_steps` on, one gradient update on a minibatch; a greedy
//! evaluation every `eval_every` env steps (and at step 0 in Stage 3, on fresh episodes at the
//! end when asked); a checkpoint at the first episode end after each
//! evaluation, so a resume continues exactly where the run stopped.
//!
//! A conditioned learner ([`LoopConfig::context`]) acts on `S`-wide states, the observation
//! then the fault context `c` ([`crate::cfn::conditioned`]); with a distribution of arms
//! ([`LoopConfig::arms`]) every episode injects the arm a CFlowNet run of the same seed
//! draws for that episode, before its reset. An unconditioned run on one arm is the same code
//! at `S = OBS` and draws nothing more.

use super::buffer::{ACT, Buffer, OBS};
use super::context::ContextInput;
use super::loop_config::{LoopConfig, fast_forward_env};
use super::noise::{Stream, stream};
use crate::cfn::conditioned::{ContextFeed, Feeder, arm_context, compose};
use crate::cfn::policy::ContextSource;
use crate::eval::Policy;
use crate::run::dir::{FinalEval, RunDir};
use crate::train_loop::Progress;
use anyhow::{Result, anyhow};
use faultflow_core::context::{BOUNDS, CONDITIONED_STATE, CTX};
use faultflow_core::env::ReacherEnv;
use faultflow_core::{ReacherParams, SplitMix64};
use serde::{Deserialize, Serialize, de::DeserializeOwned};

/// What the loop needs from an off-policy learner on `S`-wide states.
pub trait OffPolicyAgent<const S: usize = OBS>: Serialize + DeserializeOwned {
    /// The greedy (deterministic) action.
    fn greedy(&self, obs: &[f32; S]) -> [f32; ACT];
    /// An exploratory action.
    fn explore(&self, obs: &[f32; S], rng: &mut SplitMix64) -> [f32; ACT];
    /// One gradient update on a minibatch drawn from `buf` with `rng`.
    fn update(&mut self, buf: &Buffer<S>, rng: &mut SplitMix64) -> Result<()>;
    /// Fresh optimiser states (for transfer with `params`).
    fn reset_optimisers(&mut self);
}

/// Greedy evaluation wrapper: the learner's greedy action on the observation and, when
/// conditioned, the context `ctx` gives.
pub struct Greedy<'a, A, const S: usize = OBS> {
    agent: &'a A,
    ctx: ContextInput,
}

impl<'a, A, const S: usize> Greedy<'a, A, S> {
    /// The greedy policy of a learner trained with `feed` (`None`: unconditioned), as the
    /// run's own evaluations read it: the oracle's `c` (the healthy one for the robust feed).
    pub fn during_training(agent: &'a A, feed: Option<ContextFeed>) -> Self {
        let ctx = match feed {
            _ if S != CONDITIONED_STATE => ContextInput::NONE,
            None => ContextInput::NONE,
            Some(ContextFeed::Robust) => ContextInput::new(ContextSource::Healthy, BOUNDS),
            Some(_) => ContextInput::new(ContextSource::Oracle, BOUNDS),
        };
        Self { agent, ctx }
    }
}

impl<A: OffPolicyAgent<S>, const S: usize> Policy for Greedy<'_, A, S> {
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        self.agent.greedy(&self.ctx.state::<S>(obs))
    }

    fn stateless(&self) -> bool {
        true
    }

    fn wants_arm(&self) -> bool {
        self.ctx.wants_arm()
    }

    fn see_arm(&mut self, arm: &ReacherParams) {
        self.ctx.see_arm(arm);
    }
}

/// Everything a checkpoint holds.
#[derive(Serialize, Deserialize)]
#[serde(bound(serialize = "A: Serialize", deserialize = "A: DeserializeOwned"))]
pub struct OffState<A, const S: usize = OBS> {
    /// The learner (networks and optimisers).
    pub agent: A,
    /// The replay buffer.
    pub buffer: Buffer<S>,
    /// Env steps taken.
    pub env_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Gradient updates done.
    pub updates: u64,
}

/// Starts episode `k` on `env`: with a distribution, the episode's arm injected first (so
/// the episode starts on it); then the reset. Returns the first observation and, for a
/// conditioned learner, the feeder of the episode's `c`.
fn begin_episode(
    cfg: &LoopConfig,
    env: &mut ReacherEnv<f64>,
    k: u64,
    conditioned: bool,
) -> Result<([f32; OBS], Option<Feeder>)> {
    if let Some(arms) = &cfg.arms {
        let d = arms.draw_for(cfg.seed, k)?;
        env.inject(d.faults)
            .map_err(|e| anyhow!("episode {k}: arm {}: {e}", d.faults))?;
    }
    let obs = env
        .reset_with_seed(stream(cfg.seed, Stream::Episode, k).next())
        .map(|x| x as f32);
    let feeder = conditioned.then(|| {
        let feed = cfg.context.unwrap_or(ContextFeed::True);
        Feeder::new(feed, stream(cfg.seed, Stream::Context, k))
    });
    Ok((obs, feeder))
}

/// The learner's state for `obs` on `env` now: `obs`, then the fed `c` when conditioned.
fn state_of<const S: usize>(
    obs: &[f32; OBS],
    env: &ReacherEnv<f64>,
    feeder: &mut Option<Feeder>,
) -> [f32; S] {
    match feeder {
        Some(f) => compose(obs, &f.next(&arm_context(env))),
        None => compose(obs, &[0.0; CTX]),
    }
}

/// Runs (or continues) training until `cfg.steps` env steps; returns the evaluation on fresh
/// episodes at the end, if the run has one.
pub fn train<const S: usize, A: OffPolicyAgent<S>>(
    run: &mut RunDir,
    cfg: &LoopConfig,
    start_steps: u64,
    batch: usize,
    st: &mut OffState<A, S>,
    progress: &Progress,
) -> Result<Option<FinalEval>> {
    let conditioned = S == CONDITIONED_STATE;
    let mut env = ReacherEnv::<f64>::new(cfg.env, 0).map_err(|e| anyhow!("env: {e}"))?;
    fast_forward_env(&mut env, st.env_steps)?;
    let (first, mut feeder) = begin_episode(cfg, &mut env, st.episodes, conditioned)?;
    // The state the learner acts from is the one stored (its `c` drawn once per step).
    let mut state: [f32; S] = state_of(&first, &env, &mut feeder);
    let mut pending_checkpoint = false;
    if cfg.eval_at_start && st.env_steps == 0 && run.rows().is_empty() {
        let row = cfg.eval(
            run,
            &mut Greedy::<A, S>::during_training(&st.agent, cfg.context),
            0,
        )?;
        progress.set(0, Some(&row));
    }
    progress.set(st.env_steps, run.rows().last());
    while st.env_steps < cfg.steps && !run.stop_reached() {
        let t = st.env_steps;
        let mut rng = stream(cfg.seed, Stream::Explore, t);
        let a = if t < start_steps {
            [rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32]
        } else {
            st.agent.explore(&state, &mut rng)
        };
        let out = env
            .step([a[0] as f64, a[1] as f64])
            .map_err(|e| anyhow!("env step {t}: {e}"))?;
        let next: [f32; S] = state_of(&out.obs.map(|x| x as f32), &env, &mut feeder);
        // Reacher's episodes end by the time limit only: never a terminal state.
        st.buffer.push(&state, &a, out.reward as f32, &next, false);
        state = next;
        st.env_steps += 1;
        if t >= start_steps && st.buffer.len() >= batch {
            let mut r = stream(cfg.seed, Stream::Update, st.updates);
            st.agent.update(&st.buffer, &mut r)?;
            st.updates += 1;
        }
        if out.done {
            st.episodes += 1;
            let (first, f) = begin_episode(cfg, &mut env, st.episodes, conditioned)?;
            feeder = f;
            state = state_of(&first, &env, &mut feeder);
            if pending_checkpoint {
                run.save_checkpoint(st)?;
                pending_checkpoint = false;
            }
        }
        if st.env_steps.is_multiple_of(cfg.eval_every) || st.env_steps == cfg.steps {
            let row = cfg.eval(
                run,
                &mut Greedy::<A, S>::during_training(&st.agent, cfg.context),
                st.env_steps,
            )?;
            progress.set(st.env_steps, Some(&row));
            pending_checkpoint = true;
        } else if st.env_steps.is_multiple_of(256) {
            progress.set(st.env_steps, None);
        }
    }
    if pending_checkpoint || run.rows().is_empty() {
        run.save_checkpoint(st)?;
    }
    cfg.final_eval(
        run,
        &mut Greedy::<A, S>::during_training(&st.agent, cfg.context),
        st.env_steps,
    )
}
