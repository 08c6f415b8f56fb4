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
use faultflow_core::{ReacherEnv, SplitMix64};
use serde_json::{Value, json};
use std::hint::black_box;

/// What to measure.
#[derive(Clone, Debug)]
pub struct CoreBench {
    /// Candidates per selection.
    pub candidates: u32,
    /// Repeats of each measurement (median and minimum reported).
    pub repeats: usize,
    /// Seed of the random weights and episodes.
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

/// Runs the benchmark and returns its JSON report.
pub fn run(o: &CoreBench) -> Result<Value> {
    if o.candidates == 0 {
        return Err(anyhow!("--candidates must be positive"));
    }
    let mut dev = adapter(o.seed)?;
    let boxa = ActionBox::uniform(-1.0, 1.0);
    let obs = dev.replay.get(0).map(|e| e.first_obs).unwrap_or([0.0; 10]);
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
        let scale = |x: f64| x / per as f64;
        Timing {
            median_s: scale(t.median_s),
            min_s: scale(t.min_s),
            samples_s: t.samples_s.iter().map(|x| scale(*x)).collect(),
            ..t
        }
    };
    let sel_arg = time_select(SampleMode::Argmax);
    let sel_prop = time_select(SampleMode::Proportional);
    let sflop = select_flop::<10, 2, HIDDEN>(o.candidates);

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
    Ok(json!({
        "config": {
            "hidden": HIDDEN, "state": 10, "action": 2, "episode_len": EPISODE_LEN,
            "batch_episodes": BATCH, "flow_actions": FLOW_ACTIONS, "candidates": o.candidates,
            "default_candidates": SELECT_CANDIDATES, "replay_episodes": device::REPLAY_EPISODES,
            "threads": 1, "seed": o.seed,
        },
        "select_us": sel_arg.median_s * 1e6,
        "select_us_best": sel_arg.min_s * 1e6,
        "select_us_proportional": sel_prop.median_s * 1e6,
        "select_flop": sflop,
        "select_gflop_per_s": sel_g,
        "select_gflop_per_s_best": sel_g_best,
        "finetune_step_ms": step.median_s * 1e3,
        "finetune_step_ms_best": step.min_s * 1e3,
        "finetune_flop": fflop,
        "finetune_gflop_per_s": ft_g,
        "finetune_gflop_per_s_best": ft_g_best,
        "timing_select": sel_arg,
        "timing_select_proportional": sel_prop,
        "timing_finetune": step,
    }))
}

/// Prints a summary of a [`run`] report (`candidates`: the run's candidates per selection).
pub fn print(r: &Value, candidates: u32) {
    let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "select ({} candidates): {:.1} us median, {:.1} us best, {:.2} GFLOP/s",
        candidates,
        f("select_us"),
        f("select_us_best"),
        f("select_gflop_per_s")
    );
    println!(
        "fine-tuning step: {:.2} ms median, {:.2} ms best, {:.2} GFLOP/s ({:.1} MFLOP)",
        f("finetune_step_ms"),
        f("finetune_step_ms_best"),
        f("finetune_gflop_per_s"),
        f("finetune_flop") / 1e6
    );
}
