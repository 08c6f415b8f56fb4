//! The training loop shared by TD3, DDPG and SAC (Fujimoto et al.'s `main.py` loop): uniform
//! random actions for the first `start_steps` env steps, then the policy with exploration;
//! after each env step from `start_steps` on, one gradient update on a minibatch; a greedy
//! evaluation every `eval_every` env steps (and at step 0 in Stage 3, on fresh episodes at the
//! end when asked); a checkpoint at the first episode end after each
//! evaluation, so a resume continues exactly where the run stopped.

use super::buffer::{ACT, Buffer, OBS};
use super::loop_config::{LoopConfig, fast_forward_env};
use super::noise::{Stream, stream};
use crate::eval::Policy;
use crate::run::{FinalEval, RunDir};
use crate::train_loop::Progress;
use anyhow::{Result, anyhow};
use faultflow_core::SplitMix64;
use faultflow_core::env::ReacherEnv;
use serde::{Deserialize, Serialize, de::DeserializeOwned};

/// What the loop needs from an off-policy learner.
pub trait OffPolicyAgent: Serialize + DeserializeOwned {
    /// The greedy (deterministic) action.
    fn greedy(&self, obs: &[f32; OBS]) -> [f32; ACT];
    /// An exploratory action.
    fn explore(&self, obs: &[f32; OBS], rng: &mut SplitMix64) -> [f32; ACT];
    /// One gradient update on a minibatch drawn from `buf` with `rng`.
    fn update(&mut self, buf: &Buffer, rng: &mut SplitMix64) -> Result<()>;
    /// Fresh optimiser states (for transfer with `params`).
    fn reset_optimisers(&mut self);
}

/// Greedy evaluation wrapper.
pub struct Greedy<'a, A>(pub &'a A);

impl<A: OffPolicyAgent> Policy for Greedy<'_, A> {
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        self.0.greedy(obs)
    }

    fn stateless(&self) -> bool {
        true
    }
}

/// Everything a checkpoint holds.
#[derive(Serialize, Deserialize)]
#[serde(bound(serialize = "A: Serialize", deserialize = "A: DeserializeOwned"))]
pub struct OffState<A> {
    /// The learner (networks and optimisers).
    pub agent: A,
    /// The replay buffer.
    pub buffer: Buffer,
    /// Env steps taken.
    pub env_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Gradient updates done.
    pub updates: u64,
}

/// Runs (or continues) training until `cfg.steps` env steps; returns the evaluation on fresh
/// episodes at the end, if the run has one.
pub fn train<A: OffPolicyAgent>(
    run: &mut RunDir,
    cfg: &LoopConfig,
    start_steps: u64,
    batch: usize,
    st: &mut OffState<A>,
    progress: &Progress,
) -> Result<Option<FinalEval>> {
    let mut env = ReacherEnv::<f64>::new(cfg.env, 0).map_err(|e| anyhow!("env: {e}"))?;
    fast_forward_env(&mut env, st.env_steps)?;
    let ep_seed = |k: u64| stream(cfg.seed, Stream::Episode, k).next();
    let mut obs = env.reset_with_seed(ep_seed(st.episodes)).map(|x| x as f32);
    let mut pending_checkpoint = false;
    if cfg.eval_at_start && st.env_steps == 0 && run.rows().is_empty() {
        let row = cfg.eval(run, &mut Greedy(&st.agent), 0)?;
        progress.set(0, Some(&row));
    }
    progress.set(st.env_steps, run.rows().last());
    while st.env_steps < cfg.steps && !run.stop_reached() {
        let t = st.env_steps;
        let mut rng = stream(cfg.seed, Stream::Explore, t);
        let a = if t < start_steps {
            [rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32]
        } else {
            st.agent.explore(&obs, &mut rng)
        };
        let out = env
            .step([a[0] as f64, a[1] as f64])
            .map_err(|e| anyhow!("env step {t}: {e}"))?;
        let next = out.obs.map(|x| x as f32);
        // Reacher's episodes end by the time limit only: never a terminal state.
        st.buffer.push(&obs, &a, out.reward as f32, &next, false);
        obs = next;
        st.env_steps += 1;
        if t >= start_steps && st.buffer.len() >= batch {
            let mut r = stream(cfg.seed, Stream::Update, st.updates);
            st.agent.update(&st.buffer, &mut r)?;
            st.updates += 1;
        }
        if out.done {
            st.episodes += 1;
            obs = env.reset_with_seed(ep_seed(st.episodes)).map(|x| x as f32);
            if pending_checkpoint {
                run.save_checkpoint(st)?;
                pending_checkpoint = false;
            }
        }
        if st.env_steps.is_multiple_of(cfg.eval_every) || st.env_steps == cfg.steps {
            let row = cfg.eval(run, &mut Greedy(&st.agent), st.env_steps)?;
            progress.set(st.env_steps, Some(&row));
            pending_checkpoint = true;
        } else if st.env_steps.is_multiple_of(256) {
            progress.set(st.env_steps, None);
        }
    }
    if pending_checkpoint || run.rows().is_empty() {
        run.save_checkpoint(st)?;
    }
    cfg.final_eval(run, &mut Greedy(&st.agent), st.env_steps)
}
