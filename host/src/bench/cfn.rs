//! `faultflow bench cfn`: the host CFlowNet paths at the paper preset, the device presets
//! (reference and log-flow form) and the reduced setting of `../shared/reference/peers.md`, beside the reference PyTorch
//! figures measured on this machine (peers.md), as ratios.

use super::{Timing, peak_rss_mb, time_repeats};
use crate::cfn::episodes::{EpisodeRing, episode_ring, minibatch};
use crate::cfn::select::BatchedSampler;
use crate::cfn::step::{BatchedTuner, StepConfig};
use crate::cfn::train::{CfnConfig, RunOptions, train};
use anyhow::Result;
use faultflow_core::SplitMix64;
use faultflow_core::nn::{FlowNet, RetrievalNet};
use faultflow_core::sampler::{ActionBox, SampleMode};
use serde_json::{Value, json};
use std::time::Instant;

/// Reference PyTorch (CPU, 2 threads) figures from peers.md, seconds.
pub mod reference {
    /// Paper-preset update.
    pub const UPDATE_PAPER_S: f64 = 6.0;
    /// 10,000-candidate selection (13–14 ms; midpoint).
    pub const SELECT_PAPER_S: f64 = 13.5e-3;
    /// Reduced update: 16 episodes × 50 × (31 + 1), H 64.
    pub const UPDATE_REDUCED_S: f64 = 24.7e-3;
    /// Reduced selection: 256 candidates, H 64, argmax.
    pub const SELECT_REDUCED_ARGMAX_S: f64 = 100e-6;
    /// Reduced selection, sampled.
    pub const SELECT_REDUCED_SAMPLED_S: f64 = 184e-6;
}

/// What to run.
#[derive(Clone, Debug)]
pub struct CfnBench {
    /// Repeats of each timing.
    pub repeats: usize,
    /// Skip the paper-preset update (≈ 0.7 TFLOP each).
    pub skip_paper_update: bool,
    /// Env steps of the device-preset training loop measurement.
    pub train_steps: u64,
    /// Seed.
    pub seed: u64,
}

fn random_store(n: usize, seed: u64) -> Result<EpisodeRing> {
    let mut s = episode_ring(n);
    for ep in crate::cfn::pretrain::random_episodes("normal", n, seed)? {
        s.push_episode(&ep)?;
    }
    Ok(s)
}

struct Measured {
    update: Timing,
    update_flop: u64,
}

fn update<const H: usize>(repeats: usize, b: usize, k: usize, seed: u64) -> Result<Measured> {
    update_in::<H>(repeats, b, StepConfig::reference(k, 3e-4, 3e-5), seed)
}

fn update_in<const H: usize>(
    repeats: usize,
    b: usize,
    mut cfg: StepConfig,
    seed: u64,
) -> Result<Measured> {
    let store = random_store(b.max(8), seed)?;
    let mut rng = SplitMix64::new(seed);
    let mut flow = Box::new(FlowNet::<f32, 10, 2, H>::zeroed());
    let mut retr = Box::new(RetrievalNet::<f32, 10, 2, H>::zeroed());
    flow.init(&mut rng);
    retr.init(&mut rng);
    let mut tuner = BatchedTuner::<10, 2, H>::new();
    // The reference's timed `train()` is the flow update; the retrieval is fine-tuned on
    // one episode in five.
    cfg.train_retrieval = false;
    let mut flop = 0;
    let mut err = None;
    let t = time_repeats(repeats, 2, || {
        let batch = minibatch(&store, &mut rng, b);
        match tuner.step(
            &cfg,
            &mut flow,
            &mut retr,
            &batch,
            SplitMix64::new(rng.next()),
        ) {
            Ok(s) => flop = s.flop,
            Err(e) => err = Some(e),
        }
    });
    if let Some(e) = err {
        return Err(e);
    }
    Ok(Measured {
        update: t,
        update_flop: flop,
    })
}

fn select<const H: usize>(repeats: usize, m: u32, mode: SampleMode, seed: u64) -> Timing {
    let mut rng = SplitMix64::new(seed);
    let mut flow = Box::new(FlowNet::<f32, 10, 2, H>::zeroed());
    flow.init(&mut rng);
    let mut s = BatchedSampler::default();
    let boxa = ActionBox::uniform(-1.0, 1.0);
    let state = [0.1f32; 10];
    // Enough selections per sample to be well above timer resolution.
    let per = (200_000 / m.max(1) as usize).clamp(1, 2000);
    let t = time_repeats(repeats, 2, || {
        for _ in 0..per {
            let _ = std::hint::black_box(s.select(&flow, &state, &boxa, m, mode, &mut rng));
        }
    });
    let k = 1.0 / per as f64;
    Timing {
        median_s: t.median_s * k,
        min_s: t.min_s * k,
        samples_s: t.samples_s.iter().map(|x| x * k).collect(),
        ..t
    }
}

fn ratio(reference: f64, ours: f64) -> f64 {
    reference / ours
}

/// Runs the benchmark and returns its JSON report.
pub fn run(o: &CfnBench) -> Result<Value> {
    let r = o.repeats.max(1);
    let sel_paper = select::<256>(r, 10_000, SampleMode::Proportional, o.seed);
    let sel_paper_arg = select::<256>(r, 10_000, SampleMode::Argmax, o.seed);
    let sel_flop_paper = 10_000.0 * FlowNet::<f32, 10, 2, 256>::FORWARD_FLOP as f64;
    let paper = if o.skip_paper_update {
        None
    } else {
        Some(update::<256>(r.min(3), 128, 99, o.seed)?)
    };
    let reduced = update::<64>(r, 16, 31, o.seed)?;
    let sel_red_arg = select::<64>(r, 256, SampleMode::Argmax, o.seed);
    let sel_red_prop = select::<64>(r, 256, SampleMode::Proportional, o.seed);
    let dev_cfg = CfnConfig::device();
    let device = update::<32>(r, dev_cfg.batch_episodes, dev_cfg.step.flow_actions, o.seed)?;
    let sel_dev = select::<32>(
        r,
        dev_cfg.explore_candidates,
        SampleMode::Proportional,
        o.seed,
    );

    let log_cfg = CfnConfig::device_log();
    let device_log = update_in::<32>(r, log_cfg.batch_episodes, log_cfg.step, o.seed)?;

    // The whole training loop (updates from the first episodes on), env steps per second.
    let train_loop = |mut cfg: CfnConfig| -> Result<(f64, Option<f64>)> {
        let dir = std::env::temp_dir().join(format!(
            "faultflow-bench-cfn-{}-{}",
            cfg.preset,
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        cfg.steps = o.train_steps;
        cfg.warmup_episodes = 2;
        cfg.pretrain_steps = 0;
        cfg.eval_every = u64::MAX / 2;
        cfg.checkpoint_episodes = u64::MAX / 2;
        let t0 = Instant::now();
        let before = super::CpuSample::now();
        train(
            &cfg,
            &RunOptions {
                out: dir.clone(),
                resume: false,
                quiet: true,
                retrieval: None,
            },
        )?;
        let train_s = t0.elapsed().as_secs_f64();
        let busy = before
            .zip(super::CpuSample::now())
            .and_then(|(a, b)| a.busy_fraction(&b));
        let _ = std::fs::remove_dir_all(&dir);
        Ok((o.train_steps as f64 / train_s, busy))
    };
    let (train_sps, busy) = train_loop(CfnConfig::device())?;
    let (train_sps_log, busy_log) = train_loop(CfnConfig::device_log())?;

    let gflops = |flop: u64, t: &Timing| flop as f64 / t.median_s / 1e9;
    Ok(json!({
        "update_ms_paper": paper.as_ref().map(|m| m.update.median_s * 1e3),
        "update_ms_paper_best": paper.as_ref().map(|m| m.update.min_s * 1e3),
        "update_flop_paper": paper.as_ref().map(|m| m.update_flop),
        "update_gflop_per_s_paper": paper.as_ref().map(|m| gflops(m.update_flop, &m.update)),
        "update_speedup_vs_pytorch_paper": paper.as_ref().map(|m| ratio(reference::UPDATE_PAPER_S, m.update.median_s)),
        "select_ms_paper": sel_paper.median_s * 1e3,
        "select_ms_paper_best": sel_paper.min_s * 1e3,
        "select_ms_paper_argmax": sel_paper_arg.median_s * 1e3,
        "select_gflop_per_s_paper": sel_flop_paper / sel_paper.median_s / 1e9,
        "select_speedup_vs_pytorch_paper": ratio(reference::SELECT_PAPER_S, sel_paper.median_s),
        "update_ms_reduced": reduced.update.median_s * 1e3,
        "update_speedup_vs_pytorch_reduced": ratio(reference::UPDATE_REDUCED_S, reduced.update.median_s),
        "select_us_reduced_argmax": sel_red_arg.median_s * 1e6,
        "select_us_reduced_sampled": sel_red_prop.median_s * 1e6,
        "select_speedup_vs_pytorch_reduced_argmax": ratio(reference::SELECT_REDUCED_ARGMAX_S, sel_red_arg.median_s),
        "select_speedup_vs_pytorch_reduced_sampled": ratio(reference::SELECT_REDUCED_SAMPLED_S, sel_red_prop.median_s),
        "update_ms_device": device.update.median_s * 1e3,
        "update_ms_device_best": device.update.min_s * 1e3,
        "update_gflop_per_s_device": gflops(device.update_flop, &device.update),
        "select_us_device": sel_dev.median_s * 1e6,
        "train_env_steps_per_s_device": train_sps,
        "train_cpu_busy_fraction": busy,
        "update_ms_device_log": device_log.update.median_s * 1e3,
        "update_ms_device_log_best": device_log.update.min_s * 1e3,
        "update_gflop_per_s_device_log": gflops(device_log.update_flop, &device_log.update),
        "train_env_steps_per_s_device_log": train_sps_log,
        "train_cpu_busy_fraction_device_log": busy_log,
        "peak_rss_mb": peak_rss_mb(),
        "reference_pytorch_s": {
            "update_paper": reference::UPDATE_PAPER_S, "select_paper": reference::SELECT_PAPER_S,
            "update_reduced": reference::UPDATE_REDUCED_S,
            "select_reduced_argmax": reference::SELECT_REDUCED_ARGMAX_S,
            "select_reduced_sampled": reference::SELECT_REDUCED_SAMPLED_S,
        },
        "timing": {
            "update_paper": paper.as_ref().map(|m| &m.update), "select_paper": sel_paper,
            "update_reduced": reduced.update, "select_reduced_argmax": sel_red_arg,
            "update_device": device.update, "select_device": sel_dev,
            "update_device_log": device_log.update,
        },
        "matmul_threads": std::env::var("MATMUL_NUM_THREADS").ok(),
    }))
}

/// Prints a summary of a [`run`] report.
pub fn print(r: &Value) {
    let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "paper update     {:>10.1} ms  ({:.2}x PyTorch, {:.0} GFLOP/s)",
        f("update_ms_paper"),
        f("update_speedup_vs_pytorch_paper"),
        f("update_gflop_per_s_paper")
    );
    println!(
        "paper select     {:>10.2} ms  ({:.2}x PyTorch)",
        f("select_ms_paper"),
        f("select_speedup_vs_pytorch_paper")
    );
    println!(
        "reduced update   {:>10.2} ms  ({:.2}x PyTorch)",
        f("update_ms_reduced"),
        f("update_speedup_vs_pytorch_reduced")
    );
    println!(
        "reduced select   {:>10.1} us  ({:.2}x PyTorch, sampled)",
        f("select_us_reduced_sampled"),
        f("select_speedup_vs_pytorch_reduced_sampled")
    );
    println!("device update    {:>10.2} ms", f("update_ms_device"));
    println!("device select    {:>10.1} us", f("select_us_device"));
    println!(
        "device training  {:>10.0} env steps/s",
        f("train_env_steps_per_s_device")
    );
    println!("device-log update {:>9.2} ms", f("update_ms_device_log"));
    println!(
        "device-log train {:>10.0} env steps/s (one update per step)",
        f("train_env_steps_per_s_device_log")
    );
}
