//! `faultflow bench core`: the no_std core's per-sample code at the default device
//! configuration, on this CPU (one thread): one action selection and one fine-tuning step,
//! with their FLOP counts, so the achieved rate is visible.

use super::{Timing, time_repeats};
use anyhow::{Result, anyhow};
use faultflow_core::device::{
    self, BATCH, DeviceAdapter, DeviceFineTuner, EPISODE_LEN, FLOW_ACTIONS, HIDDEN,
    SELECT_CANDIDATES,
};
use faultflow_core::finetune::FineTuneConfig;
use faultflow_core::sampler::{ActionBox, SampleMode, select_action, select_flop};
use faultflow_core::{ACT, OBS, ReacherEnv, SplitMix64};
use serde::Serialize;
use std::fmt;
use std::hint::black_box;

/// What to measure (`faultflow bench core`'s flags).
#[derive(Clone, Debug, clap::Args)]
pub struct CoreBench {
    /// Candidate actions per selection.
    #[arg(long, default_value_t = faultflow_core::device::SELECT_CANDIDATES)]
    pub candidates: u32,
    /// Repeats; the median and minimum are reported.
    #[arg(long, default_value_t = 15)]
    pub repeats: usize,
    /// Seed of the random weights and episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Random device networks and a ring filled with real Reacher episodes.
fn adapter(seed: u64) -> Result<Box<DeviceAdapter>> {
    let mut dev = Box::new(DeviceAdapter::new());
    let mut rng = SplitMix64::new(seed);
    dev.flow.init(&mut rng);
    dev.retrieval.init(&mut rng);
    let mut env =
        ReacherEnv::<f32>::new(Default::default(), seed).map_err(|e| anyhow!("env: {e}"))?;
    for _ in 0..device::REPLAY_EPISODES {
        let obs = env.reset();
        dev.replay.begin_episode(&obs).map_err(|e| anyhow!("{e}"))?;
        loop {
            let a = [rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32];
            let out = env.step(a).map_err(|e| anyhow!("env: {e}"))?;
            dev.replay
                .record(&a, out.reward_dist, &out.obs)
                .map_err(|e| anyhow!("{e}"))?;
            if out.done {
                break;
            }
        }
    }
    Ok(dev)
}

fn rate(flop: u64, t: &Timing) -> (f64, f64) {
    (flop as f64 / t.median_s / 1e9, flop as f64 / t.min_s / 1e9)
}

/// Runs the benchmark.
pub fn run(o: &CoreBench) -> Result<CoreReport> {
    if o.candidates == 0 {
        return Err(anyhow!("--candidates must be positive"));
    }
    let mut dev = adapter(o.seed)?;
    let boxa = ActionBox::uniform(-1.0, 1.0);
    let obs = dev.replay.get(0).map(|e| e.first_obs).unwrap_or([0.0; OBS]);
    let mut rng = SplitMix64::new(o.seed ^ 1);
    // Time batches of selections so each sample is well above the timer's resolution.
    let per = 200usize;
    let mut time_select = |mode| {
        let t = time_repeats(o.repeats, 1, || {
            for _ in 0..per {
                let s = select_action(
                    &dev.flow,
                    &mut dev.sampler,
                    &obs,
                    &boxa,
                    o.candidates,
                    mode,
                    &mut rng,
                );
                black_box(s.ok());
            }
        });
        t.per(per)
    };
    let sel_arg = time_select(SampleMode::Argmax);
    let sel_prop = time_select(SampleMode::Proportional);
    let sflop = select_flop::<OBS, ACT, HIDDEN>(o.candidates);

    // The device's form (the observed parent: it has no retrieval network).
    let mut cfg = FineTuneConfig::<f32, 2>::new();
    cfg.form = faultflow_core::FlowForm::LOG_RESIDUAL;
    let d = &mut *dev;
    let mut step_err = None;
    let step = time_repeats(o.repeats, 1, || {
        if let Err(e) = d
            .tuner
            .step(&cfg, &mut d.flow, &mut d.retrieval, &d.replay, &mut rng)
        {
            step_err = Some(e);
        }
    });
    if let Some(e) = step_err {
        return Err(anyhow!("fine-tuning step failed: {e}"));
    }
    let fflop = DeviceFineTuner::step_flop_in(cfg.form.observed_parent, true, true);
    let (sel_g, sel_g_best) = rate(sflop, &sel_arg);
    let (ft_g, ft_g_best) = rate(fflop, &step);
    Ok(CoreReport {
        config: CoreConfig {
            hidden: HIDDEN,
            state: OBS,
            action: ACT,
            episode_len: EPISODE_LEN,
            batch_episodes: BATCH,
            flow_actions: FLOW_ACTIONS,
            candidates: o.candidates,
            default_candidates: SELECT_CANDIDATES,
            replay_episodes: device::REPLAY_EPISODES,
            threads: 1,
            seed: o.seed,
        },
        select_us: sel_arg.median_s * 1e6,
        select_us_best: sel_arg.min_s * 1e6,
        select_us_proportional: sel_prop.median_s * 1e6,
        select_flop: sflop,
        select_gflop_per_s: sel_g,
        select_gflop_per_s_best: sel_g_best,
        finetune_step_ms: step.median_s * 1e3,
        finetune_step_ms_best: step.min_s * 1e3,
        finetune_flop: fflop,
        finetune_gflop_per_s: ft_g,
        finetune_gflop_per_s_best: ft_g_best,
        timing_select: sel_arg,
        timing_select_proportional: sel_prop,
        timing_finetune: step,
    })
}

/// The device configuration `bench core` measured.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)] // the device constants of the same names
pub struct CoreConfig {
    pub hidden: usize,
    pub state: usize,
    pub action: usize,
    pub episode_len: usize,
    pub batch_episodes: usize,
    pub flow_actions: usize,
    /// Candidates per selection in this run.
    pub candidates: u32,
    /// The firmware's default candidates.
    pub default_candidates: u32,
    pub replay_episodes: usize,
    pub threads: usize,
    pub seed: u64,
}

/// What `bench core` measured (`--json` prints it; `Display` prints the summary): one
/// argmax selection (`select_*`) and one fine-tuning step (`finetune_*`), medians unless
/// `_best`, with their FLOP counts and the rates they imply.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)] // the field names are the documented JSON keys
pub struct CoreReport {
    pub config: CoreConfig,
    pub select_us: f64,
    pub select_us_best: f64,
    /// Proportional sampling instead of argmax.
    pub select_us_proportional: f64,
    pub select_flop: u64,
    pub select_gflop_per_s: f64,
    pub select_gflop_per_s_best: f64,
    pub finetune_step_ms: f64,
    pub finetune_step_ms_best: f64,
    pub finetune_flop: u64,
    pub finetune_gflop_per_s: f64,
    pub finetune_gflop_per_s_best: f64,
    pub timing_select: Timing,
    pub timing_select_proportional: Timing,
    pub timing_finetune: Timing,
}

impl fmt::Display for CoreReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "select ({} candidates): {:.1} us median, {:.1} us best, {:.2} GFLOP/s",
            self.config.candidates, self.select_us, self.select_us_best, self.select_gflop_per_s
        )?;
        writeln!(
            f,
            "fine-tuning step: {:.2} ms median, {:.2} ms best, {:.2} GFLOP/s ({:.1} MFLOP)",
            self.finetune_step_ms,
            self.finetune_step_ms_best,
            self.finetune_gflop_per_s,
            self.finetune_flop as f64 / 1e6
        )
    }
}
