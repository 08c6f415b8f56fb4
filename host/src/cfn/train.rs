//! The CFlowNet training loop (Stage 1 on the healthy arm, Stage 3 after a fault), following
//! the reference code: 50-step episodes with actions sampled ∝ F, whole episodes in a ring,
//! after a warm-up one flow-matching update every `update_every` env steps (at episode steps
//! 0, 7, …, 42 for 7), the retrieval network fine-tuned on every `retrieval_every`-th
//! episode's updates, greedy (argmax) evaluation every `eval_every` env steps.
//!
//! All randomness is forked from the run's seed by episode and update index, and
//! checkpoints are taken between episodes, so a resumed run is bit-identical to an
//! uninterrupted one.
//!
//! A conditioned run ([`CfnConfig::context`]) trains a network whose state is the
//! observation followed by the fault context `c` of the arm ([`super::conditioned`]); with a
//! distribution of arms ([`CfnConfig::arms`]) every episode injects a fresh arm drawn from its
//! own stream of the seed and the episode index, and the run's `arms.csv` lists them. Its blob
//! records the range of `c` the run was trained on (format version 4).

use super::agent::{Agent, Counters, Saved, State};
use super::arms::ArmSampler;
use super::conditioned::{ContextFeed, Feeder, Hull, arm_context, compose, trained_range};
use super::config::CfnConfig;
use super::episodes::{Ep, episode_ring, from_flat, minibatch};
use super::policy::{ContextSource, FlowPolicy};
use super::select::BatchedSampler;
use super::step::{BatchStats, BatchedTuner, observe};
use crate::run::dir::RunDir;
use crate::train_loop::{Progress, RunSummary, Transfer, record_eval, record_final};
use crate::width::with_width;
use anyhow::{Context as _, Result, anyhow, bail};
use faultflow_core::bundle::ContextInfo;
use faultflow_core::context::{BOUNDS, CONDITIONED_STATE, Context, LAYOUT};
use faultflow_core::env::EPISODE_LEN as LEN;
use faultflow_core::env::{ReacherEnv, RewardKind};
use faultflow_core::nn::{Params, RetrievalNet};
use faultflow_core::sampler::{ActionBox, SampleMode};
use faultflow_core::{ACT, OBS, SplitMix64};
use rand_core::Rng;
use std::path::{Path, PathBuf};

/// How a run is driven (not part of its config).
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Run folder.
    pub out: PathBuf,
    /// Continue the run in `out`.
    pub resume: bool,
    /// No progress bar.
    pub quiet: bool,
    /// A pre-trained retrieval network (checkpoint of `pretrain-retrieval`).
    pub retrieval: Option<PathBuf>,
}

/// Trains (Stage 1, or Stage 3 when `cfg.from` is set) and returns the summary.
pub fn train(cfg: &CfnConfig, opts: &RunOptions) -> Result<RunSummary> {
    cfg.check()?;
    with_width!(CFN, cfg.hidden, train_w(cfg, opts))
}

/// The run at hidden width `H`, at its state width.
fn train_w<const H: usize>(cfg: &CfnConfig, opts: &RunOptions) -> Result<RunSummary> {
    match cfg.context {
        None => train_h::<OBS, H>(cfg, opts),
        Some(_) => train_h::<CONDITIONED_STATE, H>(cfg, opts),
    }
}

/// Loads a Stage 1 checkpoint for transfer.
fn load_from<const S: usize, const H: usize>(from: &Path) -> Result<State<S, H>> {
    let p = from.join("checkpoint.bin");
    let state = match crate::run::dir::read_checkpoint::<State<S, H>>(&p) {
        Ok(ck) => ck.state,
        Err(e) => match crate::run::dir::read_checkpoint::<Saved<S, H>>(&p) {
            Ok(ck) => ck.state.into(),
            Err(_) => return Err(e.context(format!("cannot transfer from {}", from.display()))),
        },
    };
    Ok(state)
}

/// A retrieval network of the observation's width as one of width `S` (the same network:
/// only at `S = OBS`; pre-training is of unconditioned networks).
fn retrieval_at<const S: usize, const H: usize>(
    net: &RetrievalNet<f32, OBS, ACT, H>,
) -> Result<Box<RetrievalNet<f32, S, ACT, H>>> {
    if S != OBS {
        bail!("a pre-trained retrieval network is unconditioned; a conditioned run has none");
    }
    let mut out = Box::new(RetrievalNet::<f32, S, ACT, H>::zeroed());
    for i in 0..<RetrievalNet<f32, S, ACT, H> as Params<f32>>::BLOCKS {
        out.block_mut(i).copy_from_slice(net.block(i));
    }
    Ok(out)
}

/// The range of `c` a conditioned run of `episodes` episodes trained on (what its blob
/// records), recomputed from its config: the draws of its arms (their true `c`: noise is an
/// augmentation, not the range), or its env's arm from onset to settled; the healthy point for
/// the robust feed; a Stage-3 run's source's range too.
fn trained_hull<const S: usize, const H: usize>(cfg: &CfnConfig, episodes: u64) -> Result<Hull> {
    let feed = cfg.context.unwrap_or(ContextFeed::True);
    let env = cfg.env_config(RewardKind::Dense)?;
    let mut hull = trained_range(feed, cfg.arms.as_ref(), &env, cfg.seed, episodes)?;
    if let Some(from) = cfg.from.as_ref().filter(|_| cfg.transfer != Transfer::None) {
        let src = run_config(Path::new(from))?;
        let st = load_from::<S, H>(Path::new(from))?;
        hull.union(&trained_hull::<S, H>(&src, st.base.episode)?);
    }
    Ok(hull)
}

/// The context a run's blob records after `episodes` episodes (`None`: unconditioned).
fn blob_context<const S: usize, const H: usize>(
    cfg: &CfnConfig,
    episodes: u64,
) -> Result<Option<ContextInfo>> {
    if S != CONDITIONED_STATE {
        return Ok(None);
    }
    let bounds = trained_hull::<S, H>(cfg, episodes)?.bounds();
    Ok(Some(ContextInfo {
        layout: LAYOUT,
        bounds,
    }))
}

/// Writes `arms.csv` in `dir`: the arm of every episode of the run (episode, family, env
/// name; the name reproduces the arm in `--env`), and returns the draws per family; `None`
/// without a distribution. Written at the end from the episodes' streams, so a resumed run
/// writes the same file.
fn write_arms_log(dir: &Path, cfg: &CfnConfig, episodes: u64) -> Result<Option<serde_json::Value>> {
    let Some(arms) = &cfg.arms else {
        return Ok(None);
    };
    let arms = ArmSampler::new(arms)?;
    let mut csv = String::from("episode,family,env\n");
    let mut counts = std::collections::BTreeMap::<&str, u64>::new();
    for e in 0..episodes {
        let d = arms.draw_for(cfg.seed, e)?;
        *counts.entry(d.family).or_default() += 1;
        // Quoted: an edit's value may hold a comma (`fingertip_pos=a,b`).
        csv.push_str(&format!("{e},{},\"{}\"\n", d.family, d.faults));
    }
    crate::run::atomic::write(&dir.join("arms.csv"), csv.as_bytes())?;
    Ok(Some(serde_json::to_value(counts)?))
}

fn train_h<const S: usize, const H: usize>(
    cfg: &CfnConfig,
    opts: &RunOptions,
) -> Result<RunSummary> {
    let config_json = serde_json::to_value(cfg)?;
    // The CFlowNet loop has no schedule over the run's length, so a finished run can be
    // extended with a larger --steps.
    let mut run = RunDir::create_ignoring(&opts.out, &config_json, opts.resume, &["steps"])?;
    run.set_stop_at(cfg.stop_at_return);
    // An observed-parent form takes each state's in-edge from the observed transition and
    // never reads the retrieval network, so pre-training or fine-tuning it is work nothing
    // uses (the flow network's numbers are the same either way; its blob has no retrieval).
    let retrieval_read = !cfg.step.form.observed_parent;
    let mut agent = Agent::<S, H>::new(SplitMix64::new(cfg.seed).fork(1).next_u64());
    let mut store = episode_ring::<S>(cfg.buffer_episodes);
    let mut c = Counters::default();
    let saved = match run.load_checkpoint::<State<S, H>>() {
        Ok(st) => st,
        Err(e) => match run.load_checkpoint::<Saved<S, H>>() {
            Ok(st) => st.map(State::from),
            Err(_) => return Err(e),
        },
    };
    let resumed = match saved {
        Some(st) => {
            let (s, cc) = st.restore(&mut agent, cfg.buffer_episodes)?;
            store = s;
            c = cc;
            true
        }
        None => false,
    };
    if !resumed {
        let transfer_from = cfg.from.as_ref().filter(|_| cfg.transfer != Transfer::None);
        if let Some(from) = transfer_from {
            let src_cfg = run_config(Path::new(from))?;
            if src_cfg.state_width() != cfg.state_width() {
                bail!(
                    "{from} is {}, this run would be {}: pass the same --context to adapt",
                    conditioning(&src_cfg),
                    conditioning(cfg)
                );
            }
            let src = src_cfg.step;
            let (a, b) = (src.form, cfg.step.form);
            if !a.reads_like(&b) {
                bail!(
                    "{from} was trained in the flow form {}, this run would read it as {}: \
                     pass the same flow-form flags to adapt",
                    a,
                    b
                );
            }
            let st = load_from::<S, H>(Path::new(from))?;
            // The source's policy is its average when it kept one.
            agent.flow = st.ema.unwrap_or(st.base.flow);
            agent.retrieval = st.base.retrieval;
            if cfg.transfer == Transfer::ParamsBuffer {
                store = from_flat(cfg.buffer_episodes, &st.base.store)?;
            }
        } else if let Some(p) = &opts.retrieval {
            agent.retrieval = retrieval_at::<S, H>(&super::pretrain::load::<H>(p)?)?;
        } else if cfg.pretrain_steps > 0 && retrieval_read {
            let lr = cfg.step.retrieval_adam.lr.max(3e-4);
            let r = super::pretrain::pretrain::<H>(&cfg.env, cfg.pretrain_steps, cfg.seed, lr)?;
            agent.retrieval = retrieval_at::<S, H>(&r.net)?;
        }
    }

    if cfg.ema > 0.0 && agent.ema.is_none() {
        agent.ema = Some(agent.flow.clone());
    }

    let base = SplitMix64::new(cfg.seed);
    let mut env =
        ReacherEnv::<f64>::new(cfg.env_config(RewardKind::Dense)?, base.fork(2).next_u64())
            .map_err(|e| anyhow!("env: {e}"))?;
    env.set_steps_since_onset(c.since_onset);
    let eval_cfg = cfg.eval_env()?;
    let boxa = ActionBox::<f32, ACT>::uniform(-1.0, 1.0);
    let mut sampler = BatchedSampler::for_form(&cfg.step.form);
    let arms = cfg.arms.as_ref().map(ArmSampler::new).transpose()?;
    let feed = cfg.context.unwrap_or(ContextFeed::True);
    let conditioned = S == CONDITIONED_STATE;

    let progress = Progress::new(cfg.steps, opts.quiet);
    progress.set(c.env_steps, run.rows().last());

    let eval_now = |run: &mut RunDir, agent: &Agent<S, H>, steps: u64| -> Result<()> {
        let mut pol = greedy(cfg, agent);
        let (n, seed) = (cfg.eval_episodes, cfg.eval_seed);
        let row = record_eval(run, &mut pol, &eval_cfg, n, seed, steps)?;
        progress.set(steps, Some(&row));
        Ok(())
    };

    if c.env_steps == 0 && run.rows().is_empty() {
        eval_now(&mut run, &agent, 0)?;
    }

    while c.env_steps < cfg.steps && !run.stop_reached() {
        let ep_base = base.fork(1000 + c.episode);
        let mut act_rng = ep_base.fork(0);
        if let Some(arms) = &arms {
            // Fork 2 of the episode's stream (super::arms::arm_stream), before the reset so
            // the episode starts on its arm.
            let d = arms.draw(&mut ep_base.fork(2))?;
            env.inject(d.faults)
                .map_err(|e| anyhow!("episode {}: arm {}: {e}", c.episode, d.faults))?;
        }
        let obs64 = env.reset_with_seed(ep_base.fork(1).next_u64());
        // The context fed at each state (unconditioned runs neither compute nor draw it).
        let mut feeder = conditioned.then(|| Feeder::new(feed, ep_base.fork(3)));
        let mut context = |env: &ReacherEnv<f64>| match feeder.as_mut() {
            Some(f) => f.next(&arm_context(env)),
            None => Context::default().0,
        };
        let mut ep = Ep::<S>::zeroed();
        let first = observe(&cfg.step, obs64.map(|x| x as f32), 0, LEN);
        // The state at step t is the stored one (its `c` drawn once), so the flow is trained
        // on exactly the states it acted from.
        let mut state: [f32; S] = compose(&first, &context(&env));
        ep.first_obs = state;
        let train_now = c.episode >= cfg.warmup_episodes as u64 && !store.is_empty();
        let mut complete = false;
        for t in 0..LEN {
            let sel = sampler.select(
                &agent.flow,
                &state,
                &boxa,
                cfg.explore_candidates,
                SampleMode::Proportional,
                &mut act_rng,
            )?;
            let out = env
                .step(sel.action.map(f64::from))
                .map_err(|e| anyhow!("env: {e}"))?;
            ep.actions[t] = sel.action;
            ep.rewards[t] = out.reward_dist as f32;
            let next = observe(&cfg.step, out.obs.map(|x| x as f32), t + 1, LEN);
            state = compose(&next, &context(&env));
            ep.next_obs[t] = state;
            c.env_steps += 1;
            c.since_onset += 1;
            if train_now && t % cfg.update_every == 0 {
                let mut up = base.fork(1 << 40 | c.updates);
                let batch = minibatch(&store, &mut up, cfg.batch_episodes);
                let mut step_cfg = cfg.step;
                step_cfg.train_retrieval = retrieval_read
                    && cfg.step.train_retrieval
                    && c.episode % cfg.retrieval_every as u64 == 0;
                let seed = SplitMix64::new(up.next_u64());
                let s: BatchStats = agent
                    .tuner
                    .step(
                        &step_cfg,
                        &mut agent.flow,
                        &mut agent.retrieval,
                        &batch,
                        seed,
                    )
                    .with_context(|| format!("update {} failed", c.updates))?;
                let mut last = c.last.unwrap_or_default();
                last.flow_loss = s.flow_loss;
                last.terminal_loss = s.terminal_loss;
                if step_cfg.train_retrieval {
                    last.retrieval_loss = s.retrieval_loss;
                }
                c.last = Some(last);
                c.updates += 1;
                agent.average(cfg.ema);
            }
            complete = t + 1 == LEN;
            if c.env_steps % cfg.eval_every == 0 {
                eval_now(&mut run, &agent, c.env_steps)?;
            }
            if c.env_steps >= cfg.steps || run.stop_reached() {
                break;
            }
        }
        // Only whole episodes are stored (an episode cut by the step budget is dropped).
        if complete {
            store
                .push_episode(&ep)
                .map_err(|e| anyhow!("episode {}: {e}", c.episode))?;
        }
        c.episode += 1;
        progress.set(c.env_steps, None);
        if c.episode % cfg.checkpoint_episodes == 0
            || c.env_steps >= cfg.steps
            || run.stop_reached()
        {
            run.save_checkpoint(&State::capture(&agent, &store, c))?;
        }
    }
    if c.env_steps == 0 && run.stop_reached() {
        // Good enough before training (the step-0 evaluation): the loop never ran to save.
        run.save_checkpoint(&State::capture(&agent, &store, c))?;
    }
    progress.finish();
    let mut pol = greedy(cfg, &agent);
    let (fixed, n, seed) = (cfg.eval_episodes, cfg.final_episodes, cfg.eval_seed);
    let final_eval = record_final(&run, &mut pol, &eval_cfg, fixed, n, seed, c.env_steps)?;
    let context = blob_context::<S, H>(cfg, c.episode)?;
    let model = run.write_model("model.ffpb", &agent.bundle_bytes(cfg, context)?)?;
    let arm_counts = write_arms_log(run.path(), cfg, c.episode)?;
    run.finish(c.env_steps)?;
    if let Some(l) = c.last {
        let mut stats = serde_json::json!({
            "updates": c.updates, "episodes": c.episode, "env_steps": c.env_steps,
            "last_flow_loss": l.flow_loss, "last_terminal_loss": l.terminal_loss,
            "last_retrieval_loss": l.retrieval_loss,
        });
        if let (Some(counts), Some(m)) = (arm_counts, stats.as_object_mut()) {
            m.insert("arms".into(), counts);
        }
        crate::run::atomic::write_json(&run.path().join("train_stats.json"), &stats)?;
    }
    Ok(RunSummary::of(&run, c.env_steps, c.updates, model).with_final(final_eval))
}

/// The policy every evaluation of a run scores: argmax over the evaluation candidates, drawn
/// from a stream of the evaluation seed; a conditioned one told the true `c` of the arm (the
/// healthy one for the robust feed, as it trained).
fn greedy<'a, const S: usize, const H: usize>(
    cfg: &CfnConfig,
    agent: &'a Agent<S, H>,
) -> FlowPolicy<'a, S, H> {
    let pol = FlowPolicy::new(
        agent.policy_flow(),
        cfg.eval_candidates,
        cfg.eval_seed ^ 0x5eed,
    )
    .flow_form(&cfg.step.form);
    match cfg.context {
        None => pol,
        Some(ContextFeed::Robust) => pol.context(ContextSource::Healthy, BOUNDS),
        Some(_) => pol.context(ContextSource::Oracle, BOUNDS),
    }
}

/// "conditioned" or "unconditioned", for messages.
fn conditioning(cfg: &CfnConfig) -> &'static str {
    if cfg.context.is_some() {
        "conditioned on the fault context"
    } else {
        "unconditioned"
    }
}

/// The config of a CFlowNet run folder.
fn run_config(run_dir: &Path) -> Result<CfnConfig> {
    CfnConfig::from_json(run_dir, crate::run::dir::read_config(run_dir)?)
}

/// Writes the model blob of the latest checkpoint of the run `cfg` in `run_dir` to `out`
/// (format version 4 with the trained range of `c` for a conditioned run, else 3).
pub fn export(cfg: &CfnConfig, run_dir: &Path, out: &Path) -> Result<usize> {
    let bytes = with_width!(CFN, cfg.hidden, export_w(run_dir, cfg))?;
    crate::run::atomic::write(out, &bytes)?;
    Ok(bytes.len())
}

fn export_w<const H: usize>(run_dir: &Path, cfg: &CfnConfig) -> Result<Vec<u8>> {
    match cfg.context {
        None => export_h::<OBS, H>(run_dir, cfg),
        Some(_) => export_h::<CONDITIONED_STATE, H>(run_dir, cfg),
    }
}

fn export_h<const S: usize, const H: usize>(run_dir: &Path, cfg: &CfnConfig) -> Result<Vec<u8>> {
    let st = load_from::<S, H>(run_dir)?;
    let context = blob_context::<S, H>(cfg, st.base.episode)?;
    let agent = Agent::<S, H> {
        flow: st.base.flow,
        retrieval: st.base.retrieval,
        tuner: BatchedTuner::new(),
        ema: st.ema,
    };
    agent.bundle_bytes(cfg, context)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkpoint's state is the older layout followed by the average, so checkpoints
    /// written before `--ema` existed read back (as a state without an average), and the
    /// average survives a round trip.
    #[test]
    fn checkpoints_keep_the_older_layout_as_their_front() {
        let mut agent = Agent::<OBS, 16>::new(3);
        let mut store = episode_ring(4);
        let mut ep = Ep::zeroed();
        ep.actions[3] = [0.5, -0.25];
        store.push_episode(&ep).unwrap();
        let c = Counters {
            episode: 7,
            env_steps: 350,
            ..Counters::default()
        };
        let old = State::capture(&agent, &store, c);
        assert!(old.ema.is_none());
        let old_bytes = postcard::to_stdvec(&old.base).unwrap();
        // An older checkpoint: the trainer's state alone.
        let back: Saved<OBS, 16> = postcard::from_bytes(&old_bytes).unwrap();
        let back = State::from(back);
        assert!(back.ema.is_none());
        assert_eq!(back.base.flow, agent.flow);
        assert_eq!(back.base.episode, 7);
        // A new one starts with the same bytes and adds the average.
        let mut ema = agent.flow.clone();
        ema.l3.b[0] = 1.5;
        agent.ema = Some(ema);
        let new = State::capture(&agent, &store, c);
        let new_bytes = postcard::to_stdvec(&new).unwrap();
        assert_eq!(&new_bytes[..old_bytes.len()], &old_bytes[..]);
        let read: State<OBS, 16> = postcard::from_bytes(&new_bytes).unwrap();
        assert_eq!(read.ema.as_deref(), agent.ema.as_deref());
        // An older checkpoint is not mistaken for a new one.
        assert!(postcard::from_bytes::<State<OBS, 16>>(&old_bytes).is_err());
    }
}
