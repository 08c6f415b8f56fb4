//! Runs of the baselines in a run folder ([`crate::run`]): `faultflow train` ([`train`]),
//! `faultflow adapt` from a Stage-1 run with a transfer ([`adapt`]) and `faultflow export`
//! ([`export`]), each dispatched to the learner and its networks' widths.

use super::actor::Exportable;
use super::buffer::{ACT, Buffer, OBS};
use super::context::ContextExport;
use super::hyper::default_start_steps;
use super::hyper::{Hyper, OffCommon};
use super::noise::{Stream, stream};
use super::offpolicy::{self, OffPolicyAgent, OffState};
use super::ppo::{self, Ppo, PpoState};
use super::sac::Sac;
use super::spec::RunSpec;
use super::td3::Td3;
use super::warmup::no_update_reason;
use crate::cfn::conditioned::trained_range;
use crate::run::dir::{RunDir, decode_checkpoint, read_checkpoint};
use crate::train_loop::{Algo, EvalProtocol, Progress, RunSummary, Transfer};
use crate::width::with_width;
use anyhow::{Context, Result, bail};
use faultflow_core::SplitMix64;
use faultflow_core::context::CONDITIONED_STATE;
use faultflow_core::env::EPISODE_LEN;
use std::path::Path;

/// One run to make: its spec, its folder, and where it starts from (nothing, or a Stage-1
/// checkpoint and a transfer).
#[derive(Clone, Copy)]
struct Launch<'a> {
    spec: &'a RunSpec,
    out: &'a Path,
    resume: bool,
    quiet: bool,
    from: Option<(&'a Path, Transfer)>,
}

fn off_run<const S: usize, A: OffPolicyAgent<S> + Exportable>(
    launch: Launch,
    common: OffCommon,
    batch: usize,
    fresh: impl FnOnce(&mut SplitMix64) -> A,
) -> Result<RunSummary> {
    let Launch {
        spec,
        out,
        resume,
        quiet,
        from,
    } = launch;
    let lc = spec.loop_config()?;
    let mut run = RunDir::create(out, &serde_json::to_value(spec)?, resume)?;
    run.set_stop_at(spec.stop_at_return);
    let mut st = match run.load_checkpoint::<OffState<A, S>>()? {
        Some(st) => st,
        None => {
            let mut rng = stream(spec.seed, Stream::Init, 0);
            let mut st = OffState {
                agent: fresh(&mut rng),
                buffer: Buffer::new(common.buffer_size),
                env_steps: 0,
                episodes: 0,
                updates: 0,
            };
            if let Some((src, transfer)) = from
                && transfer != Transfer::None
            {
                let ck = read_checkpoint::<OffState<A, S>>(&src.join("checkpoint.bin"))?;
                st.agent = ck.state.agent;
                st.agent.reset_optimisers();
                if transfer == Transfer::ParamsBuffer {
                    st.buffer = ck.state.buffer;
                }
            }
            st
        }
    };
    if st.updates == 0
        && let Some(why) = no_update_reason(&spec.hyper, spec.steps, st.env_steps, st.buffer.len())
    {
        eprintln!("warning: {why}");
    }
    let progress = Progress::new(spec.steps, quiet);
    let fin = offpolicy::train(&mut run, &lc, common.start_steps, batch, &mut st, &progress)?;
    progress.finish();
    let actor = with_context(st.agent.export(spec.algo), spec, st.env_steps)?;
    let summary = close(&mut run, &actor, st.env_steps, st.updates)?;
    Ok(summary.with_final(fin))
}

/// The context section of a conditioned run's exported actor after `env_steps` env steps:
/// the range of `c` its episodes trained on (`None`: unconditioned).
fn context_export(spec: &RunSpec, env_steps: u64) -> Result<Option<ContextExport>> {
    let Some(feed) = spec.context else {
        return Ok(None);
    };
    let env = spec.env_config()?;
    // Every episode is EPISODE_LEN steps; one cut by the budget still trained on its arm.
    let episodes = env_steps.div_ceil(EPISODE_LEN as u64);
    let hull = trained_range(feed, spec.arms.as_ref(), &env, spec.seed, episodes)?;
    Ok(Some(ContextExport::new(hull.bounds())))
}

/// The exported actor `actor` with its context section when the run is conditioned.
fn with_context(
    mut actor: serde_json::Value,
    spec: &RunSpec,
    env_steps: u64,
) -> Result<serde_json::Value> {
    if let (Some(ctx), Some(o)) = (context_export(spec, env_steps)?, actor.as_object_mut()) {
        o.insert("context".into(), serde_json::to_value(ctx)?);
    }
    Ok(actor)
}

/// An off-policy run at widths `H1`-`H2` on `S`-wide states (`SA` = `S + ACT`): TD3 (and
/// DDPG) or SAC, as the spec says.
fn off_run_s<const H1: usize, const H2: usize, const S: usize, const SA: usize>(
    launch: Launch,
) -> Result<RunSummary> {
    let spec = launch.spec;
    match spec.hyper {
        Hyper::Td3 { common, hp } => off_run::<S, _>(launch, common, hp.batch, |r| {
            Td3::<H1, H2, S, SA>::new(hp, r)
        }),
        Hyper::Sac { common, hp } => off_run::<S, _>(launch, common, hp.batch, |r| {
            Sac::<H1, H2, S, SA>::new(hp, r)
        }),
        Hyper::Ppo { .. } => bail!("internal: PPO is not off-policy"),
    }
}

/// An off-policy run at widths `H1`-`H2`, conditioned or not as the spec says.
fn off_run_at<const H1: usize, const H2: usize>(launch: Launch) -> Result<RunSummary> {
    if launch.spec.conditioned() {
        const C: usize = CONDITIONED_STATE;
        off_run_s::<H1, H2, C, { C + ACT }>(launch)
    } else {
        off_run_s::<H1, H2, OBS, { OBS + ACT }>(launch)
    }
}

/// Writes the exported actor and closes the run folder.
fn close(
    run: &mut RunDir,
    actor: &serde_json::Value,
    env_steps: u64,
    updates: u64,
) -> Result<RunSummary> {
    let model = run.write_model(
        "model.json",
        crate::run::integrity::seal_json(actor)?.as_bytes(),
    )?;
    run.finish(env_steps)?;
    Ok(RunSummary::of(run, env_steps, updates, model))
}

fn ppo_run<const H1: usize, const H2: usize>(launch: Launch) -> Result<RunSummary> {
    let Launch {
        spec,
        out,
        resume,
        quiet,
        from,
    } = launch;
    let Hyper::Ppo { hp, .. } = spec.hyper else {
        bail!("internal: not a PPO config");
    };
    let lc = spec.loop_config()?;
    let mut run = RunDir::create(out, &serde_json::to_value(spec)?, resume)?;
    run.set_stop_at(spec.stop_at_return);
    let mut st = match run.load_checkpoint::<PpoState<H1, H2>>()? {
        Some(st) => st,
        None => {
            let mut rng = stream(spec.seed, Stream::Init, 0);
            let mut st = PpoState::new(Ppo::<H1, H2>::new(hp, &mut rng));
            if let Some((src, transfer)) = from {
                match transfer {
                    Transfer::None => {}
                    Transfer::Params => {
                        let ck = read_checkpoint::<PpoState<H1, H2>>(&src.join("checkpoint.bin"))?;
                        st.agent.take_params(ck.state.agent);
                    }
                    Transfer::ParamsBuffer => bail!("internal: {PPO_NO_BUFFER}"),
                }
            }
            st
        }
    };
    if st.rollouts == 0
        && let Some(why) = no_update_reason(&spec.hyper, spec.steps, st.env_steps, 0)
    {
        eprintln!("warning: {why}");
    }
    let progress = Progress::new(spec.steps, quiet);
    let fin = ppo::train(&mut run, &lc, &mut st, &progress)?;
    progress.finish();
    // Gradient steps: every rollout (exactly `n_steps` long) trains `n_epochs` epochs of
    // minibatches of `batch`.
    let updates = st.rollouts * (hp.n_epochs * hp.n_steps.div_ceil(hp.batch)) as u64;
    Ok(close(&mut run, &st.agent.export(), st.env_steps, updates)?.with_final(fin))
}

fn dispatch(launch: Launch) -> Result<RunSummary> {
    let spec = launch.spec;
    match spec.hyper {
        Hyper::Td3 { common, .. } | Hyper::Sac { common, .. } => {
            with_width!(RL, common.hidden, off_run_at(launch))
        }
        Hyper::Ppo { hidden, .. } => {
            with_width!(RL, hidden, ppo_run(launch))
        }
    }
}

/// `faultflow train --algo td3|ddpg|sac|ppo`.
pub fn train(spec: &RunSpec, out: &Path, resume: bool, quiet: bool) -> Result<RunSummary> {
    dispatch(Launch {
        spec,
        out,
        resume,
        quiet,
        from: None,
    })
}

/// Why PPO refuses `--transfer params+buffer`.
pub const PPO_NO_BUFFER: &str = "--transfer params+buffer is for the off-policy algorithms: PPO is on-policy and keeps no replay buffer (use none or params)";

/// `faultflow adapt --from RUN`: the Stage-1 run `src` (read from `from`) with its algorithm
/// and hyperparameters on a new env, starting from its final state as `transfer` says
/// (`none`: a fresh learner), evaluated as `evals` says (and at step 0).
/// `start_steps` overrides the random warm-up (default: none when transferring, so Stage 3
/// acts with the transferred policy from its first step; without a transfer the default of a
/// fresh run of `steps`, not the Stage-1 run's warm-up, which was sized for its own budget).
#[allow(clippy::too_many_arguments)]
pub fn adapt(
    src: RunSpec,
    from: &Path,
    env: &str,
    seed: u64,
    steps: u64,
    transfer: Transfer,
    evals: EvalProtocol,
    start_steps: Option<u64>,
    out: &Path,
    resume: bool,
    quiet: bool,
) -> Result<RunSummary> {
    if transfer == Transfer::ParamsBuffer && !src.algo.has_buffer() {
        bail!("{PPO_NO_BUFFER}");
    }
    if !from.join("checkpoint.bin").exists() {
        bail!("{} has no checkpoint.bin to adapt from", from.display());
    }
    let mut hyper = src.hyper;
    let warm = |c: &mut OffCommon| {
        c.start_steps = start_steps.unwrap_or(if transfer == Transfer::None {
            default_start_steps(src.algo, steps)
        } else {
            0
        })
    };
    match &mut hyper {
        Hyper::Td3 { common, .. } | Hyper::Sac { common, .. } => warm(common),
        Hyper::Ppo { .. } => {}
    }
    let spec = RunSpec {
        env: env.to_string(),
        seed,
        steps,
        eval_every: evals.every,
        eval_episodes: evals.episodes,
        eval_seed: evals.seed,
        final_episodes: evals.final_episodes,
        hyper,
        from: Some(from.to_path_buf()),
        transfer: Some(transfer),
        ..src
    };
    dispatch(Launch {
        spec: &spec,
        out,
        resume,
        quiet,
        from: Some((from, transfer)),
    })
}

/// `faultflow export`: writes `out` (an actor `model.json`) from the latest checkpoint of the
/// run `spec` in `run_dir`.
pub fn export(spec: &RunSpec, run_dir: &Path, out: &Path) -> Result<()> {
    let ck = run_dir.join("checkpoint.bin");
    let bytes = std::fs::read(&ck).with_context(|| format!("cannot read {}", ck.display()))?;
    let v = actor_from_checkpoint(spec, &ck.display().to_string(), &bytes)?;
    crate::run::atomic::write(out, crate::run::integrity::seal_json(&v)?.as_bytes())
}

/// The exported actor of a checkpoint's bytes (`what` names them in errors): the whole
/// checkpoint is checked and decoded, replay data included; a conditioned run's with its
/// context section.
pub fn actor_from_checkpoint(
    spec: &RunSpec,
    what: &str,
    bytes: &[u8],
) -> Result<serde_json::Value> {
    type V = Result<(serde_json::Value, u64)>;
    fn off<const S: usize, A: OffPolicyAgent<S> + Exportable>(w: &str, b: &[u8], algo: Algo) -> V {
        let st = decode_checkpoint::<OffState<A, S>>(w, b)?.state;
        Ok((st.agent.export(algo), st.env_steps))
    }
    fn td3e<const H1: usize, const H2: usize>(w: &str, b: &[u8], a: Algo, c: bool) -> V {
        const C: usize = CONDITIONED_STATE;
        if c {
            off::<C, Td3<H1, H2, C, { C + ACT }>>(w, b, a)
        } else {
            off::<OBS, Td3<H1, H2>>(w, b, a)
        }
    }
    fn sace<const H1: usize, const H2: usize>(w: &str, b: &[u8], a: Algo, c: bool) -> V {
        const C: usize = CONDITIONED_STATE;
        if c {
            off::<C, Sac<H1, H2, C, { C + ACT }>>(w, b, a)
        } else {
            off::<OBS, Sac<H1, H2>>(w, b, a)
        }
    }
    fn ppoe<const H1: usize, const H2: usize>(w: &str, b: &[u8]) -> V {
        let st = decode_checkpoint::<PpoState<H1, H2>>(w, b)?.state;
        Ok((st.agent.export(), st.env_steps))
    }
    let (w, b, c) = (what, bytes, spec.conditioned());
    let (actor, env_steps) = match spec.hyper {
        Hyper::Td3 { common, .. } => with_width!(RL, common.hidden, td3e(w, b, spec.algo, c)),
        Hyper::Sac { common, .. } => with_width!(RL, common.hidden, sace(w, b, spec.algo, c)),
        Hyper::Ppo { hidden, .. } => with_width!(RL, hidden, ppoe(w, b)),
    }?;
    with_context(actor, spec, env_steps)
}
