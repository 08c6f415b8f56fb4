//! `faultflow bench cfn`: the host CFlowNet paths at the paper preset, the device presets
//! (reference and log-flow form) and the reduced setting of `../shared/reference/peers.md`, beside the reference PyTorch
//! figures measured on this machine (peers.md), as ratios. Those are fixed times and this
//! machine's speed drifts; `tools/peers/cfn-bracket.sh` times the same work in PyTorch
//! (`tools/peers/torch_cfn.py`) before and after this bench for same-run ratios.

use super::{Timing, time_repeats};
use crate::cfn::config::CfnConfig;
use crate::cfn::episodes::{EpisodeRing, episode_ring, minibatch};
use crate::cfn::select::BatchedSampler;
use crate::cfn::step::{BatchedTuner, StepConfig};
use crate::cfn::train::{RunOptions, train};
use crate::kernels;
use crate::usage::{CpuSample, peak_rss_mb};
use anyhow::Result;
use faultflow_core::nn::{FlowNet, RetrievalNet};
use faultflow_core::sampler::{ActionBox, SampleMode};
use faultflow_core::{ACT, OBS, SplitMix64};
use serde::Serialize;
use std::fmt;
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

/// What to run (`faultflow bench cfn`'s flags).
#[derive(Clone, Debug, clap::Args)]
pub struct CfnBench {
    /// Repeats; the median and minimum are reported (paper update: at most 3).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Skip the paper-preset update (about 0.7 TFLOP each).
    #[arg(long)]
    pub skip_paper_update: bool,
    /// Env steps of the device-preset training-loop measurement.
    #[arg(long, default_value_t = 3000)]
    pub train_steps: u64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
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
    let mut flow = Box::new(FlowNet::<f32, OBS, ACT, H>::zeroed());
    let mut retr = Box::new(RetrievalNet::<f32, OBS, ACT, H>::zeroed());
    flow.init(&mut rng);
    retr.init(&mut rng);
    let mut tuner = BatchedTuner::<OBS, ACT, H>::new();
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
    let mut flow = Box::new(FlowNet::<f32, OBS, ACT, H>::zeroed());
    flow.init(&mut rng);
    let mut s = BatchedSampler::default();
    let boxa = ActionBox::uniform(-1.0, 1.0);
    let state = [0.1f32; OBS];
    // Enough selections per sample to be well above timer resolution.
    let per = (200_000 / m.max(1) as usize).clamp(1, 2000);
    let t = time_repeats(repeats, 2, || {
        for _ in 0..per {
            let _ = std::hint::black_box(s.select(&flow, &state, &boxa, m, mode, &mut rng));
        }
    });
    t.per(per)
}

/// The SGEMM ceiling the issue asks a selection to be measured against: the paper
/// selection's hidden layer (`m × H → H`, 95 % of its FLOP) as a plain SGEMM, without bias,
/// activation or sampling, timed two ways — one GEMM over all `m` rows on every core, and in
/// `tile`-row tiles spread over the cores with each tile's GEMM single-threaded (the
/// selection's own layout, activations in L2). Returns both timings and the product's FLOP.
fn select_sgemm<const H: usize>(
    repeats: usize,
    m: usize,
    tile: usize,
    seed: u64,
) -> (Timing, Timing, u64) {
    use rayon::prelude::*;
    let mut rng = SplitMix64::new(seed);
    let mut fill =
        |n: usize| -> Vec<f32> { (0..n).map(|_| rng.uniform(-0.1, 0.1) as f32).collect() };
    let (x, w) = (fill(m * H), fill(H * H));
    let mut y = vec![0.0f32; m * H];
    let threads = kernels::threads();
    let whole = time_repeats(repeats, threads, || {
        kernels::dense_accumulate(&x, &w, H, H, &mut y);
        std::hint::black_box(&y);
    });
    let tiled = time_repeats(repeats, threads, || {
        x.par_chunks(tile * H)
            .zip(y.par_chunks_mut(tile * H))
            .for_each(|(x, y)| kernels::serial(|| kernels::dense_accumulate(x, &w, H, H, y)));
        std::hint::black_box(&y);
    });
    (whole, tiled, 2 * (m * H * H) as u64)
}

fn ratio(reference: f64, ours: f64) -> f64 {
    reference / ours
}

/// Runs the benchmark.
pub fn run(o: &CfnBench) -> Result<CfnReport> {
    let r = o.repeats.max(1);
    let sel_paper = select::<256>(r, 10_000, SampleMode::Proportional, o.seed);
    let sel_paper_arg = select::<256>(r, 10_000, SampleMode::Argmax, o.seed);
    // The state's columns are computed once per selection, the rest once per candidate.
    type PaperNet = FlowNet<f32, OBS, ACT, 256>;
    let sel_flop_paper = PaperNet::STATE_FLOP as f64 + 10_000.0 * PaperNet::CANDIDATE_FLOP as f64;
    let (sgemm_whole, sgemm_tiled, sgemm_flop_paper) =
        select_sgemm::<256>(r, 10_000, crate::cfn::select::TILE, o.seed);
    // The ceiling: the faster of the two layouts.
    let sgemm_paper = if sgemm_tiled.median_s < sgemm_whole.median_s {
        &sgemm_tiled
    } else {
        &sgemm_whole
    };
    let sel_gflops_paper = sel_flop_paper / sel_paper.median_s / 1e9;
    let sgemm_gflops_paper = sgemm_flop_paper as f64 / sgemm_paper.median_s / 1e9;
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

    // The shipped device blob's width (the device-log preset), not the reference preset's 32.
    let log_cfg = CfnConfig::device_log();
    let device_log = update_in::<{ faultflow_core::device::HIDDEN }>(
        r,
        log_cfg.batch_episodes,
        log_cfg.step,
        o.seed,
    )?;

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
        let before = CpuSample::now();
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
            .zip(CpuSample::now())
            .and_then(|(a, b)| a.busy_fraction(&b));
        let _ = std::fs::remove_dir_all(&dir);
        Ok((o.train_steps as f64 / train_s, busy))
    };
    let (train_sps, busy) = train_loop(CfnConfig::device())?;
    let (train_sps_log, busy_log) = train_loop(CfnConfig::device_log())?;

    let gflops = |flop: u64, t: &Timing| flop as f64 / t.median_s / 1e9;
    Ok(CfnReport {
        update_ms_paper: paper.as_ref().map(|m| m.update.median_s * 1e3),
        update_ms_paper_best: paper.as_ref().map(|m| m.update.min_s * 1e3),
        update_flop_paper: paper.as_ref().map(|m| m.update_flop),
        update_gflop_per_s_paper: paper.as_ref().map(|m| gflops(m.update_flop, &m.update)),
        update_speedup_vs_pytorch_paper: paper
            .as_ref()
            .map(|m| ratio(reference::UPDATE_PAPER_S, m.update.median_s)),
        select_ms_paper: sel_paper.median_s * 1e3,
        select_ms_paper_best: sel_paper.min_s * 1e3,
        select_ms_paper_argmax: sel_paper_arg.median_s * 1e3,
        select_gflop_per_s_paper: sel_gflops_paper,
        select_speedup_vs_pytorch_paper: ratio(reference::SELECT_PAPER_S, sel_paper.median_s),
        select_sgemm_ms_paper: sgemm_paper.median_s * 1e3,
        select_sgemm_one_call_ms_paper: sgemm_whole.median_s * 1e3,
        select_sgemm_tiled_ms_paper: sgemm_tiled.median_s * 1e3,
        select_sgemm_gflop_per_s_paper: sgemm_gflops_paper,
        select_share_of_sgemm_paper: sel_gflops_paper / sgemm_gflops_paper,
        update_ms_reduced: reduced.update.median_s * 1e3,
        update_speedup_vs_pytorch_reduced: ratio(
            reference::UPDATE_REDUCED_S,
            reduced.update.median_s,
        ),
        select_us_reduced_argmax: sel_red_arg.median_s * 1e6,
        select_us_reduced_sampled: sel_red_prop.median_s * 1e6,
        select_speedup_vs_pytorch_reduced_argmax: ratio(
            reference::SELECT_REDUCED_ARGMAX_S,
            sel_red_arg.median_s,
        ),
        select_speedup_vs_pytorch_reduced_sampled: ratio(
            reference::SELECT_REDUCED_SAMPLED_S,
            sel_red_prop.median_s,
        ),
        update_ms_device: device.update.median_s * 1e3,
        update_ms_device_best: device.update.min_s * 1e3,
        update_gflop_per_s_device: gflops(device.update_flop, &device.update),
        select_us_device: sel_dev.median_s * 1e6,
        train_env_steps_per_s_device: train_sps,
        train_cpu_busy_fraction: busy,
        update_ms_device_log: device_log.update.median_s * 1e3,
        update_ms_device_log_best: device_log.update.min_s * 1e3,
        update_gflop_per_s_device_log: gflops(device_log.update_flop, &device_log.update),
        train_env_steps_per_s_device_log: train_sps_log,
        train_cpu_busy_fraction_device_log: busy_log,
        peak_rss_mb: peak_rss_mb(),
        reference_pytorch_s: ReferenceSeconds {
            update_paper: reference::UPDATE_PAPER_S,
            select_paper: reference::SELECT_PAPER_S,
            update_reduced: reference::UPDATE_REDUCED_S,
            select_reduced_argmax: reference::SELECT_REDUCED_ARGMAX_S,
            select_reduced_sampled: reference::SELECT_REDUCED_SAMPLED_S,
        },
        timing: CfnTimings {
            update_paper: paper.map(|m| m.update),
            select_paper: sel_paper,
            update_reduced: reduced.update,
            select_reduced_argmax: sel_red_arg,
            update_device: device.update,
            select_device: sel_dev,
            update_device_log: device_log.update,
        },
        matmul_threads: std::env::var("MATMUL_NUM_THREADS").ok(),
    })
}

/// The reference PyTorch figures the ratios divide by (seconds, [`reference`]).
#[derive(Clone, Debug, Serialize)]
pub struct ReferenceSeconds {
    /// Paper-preset update.
    pub update_paper: f64,
    /// Paper-preset selection.
    pub select_paper: f64,
    /// Reduced update.
    pub update_reduced: f64,
    /// Reduced selection, argmax.
    pub select_reduced_argmax: f64,
    /// Reduced selection, sampled.
    pub select_reduced_sampled: f64,
}

/// Every timing behind [`CfnReport`] (median, minimum, samples, load).
#[derive(Clone, Debug, Serialize)]
pub struct CfnTimings {
    /// Paper-preset update (absent with `--skip-paper-update`).
    pub update_paper: Option<Timing>,
    /// Paper-preset selection (sampled).
    pub select_paper: Timing,
    /// Reduced update.
    pub update_reduced: Timing,
    /// Reduced selection, argmax.
    pub select_reduced_argmax: Timing,
    /// Device-preset update.
    pub update_device: Timing,
    /// Device-preset selection.
    pub select_device: Timing,
    /// Device-log-preset update.
    pub update_device_log: Timing,
}

/// What `bench cfn` measured (`--json` prints it; `Display` prints the summary). Times are
/// medians unless `_best`; `_speedup_vs_pytorch_` ratios are the reference's time over ours.
#[derive(Clone, Debug, Serialize)]
#[allow(missing_docs)] // the field names are the documented JSON keys
pub struct CfnReport {
    pub update_ms_paper: Option<f64>,
    pub update_ms_paper_best: Option<f64>,
    pub update_flop_paper: Option<u64>,
    pub update_gflop_per_s_paper: Option<f64>,
    pub update_speedup_vs_pytorch_paper: Option<f64>,
    pub select_ms_paper: f64,
    pub select_ms_paper_best: f64,
    pub select_ms_paper_argmax: f64,
    pub select_gflop_per_s_paper: f64,
    pub select_speedup_vs_pytorch_paper: f64,
    /// The selection's hidden layer alone as a plain SGEMM (`select_sgemm`): the faster
    /// of one call over all candidates and the selection's tiles one per core, and each.
    pub select_sgemm_ms_paper: f64,
    pub select_sgemm_one_call_ms_paper: f64,
    pub select_sgemm_tiled_ms_paper: f64,
    pub select_sgemm_gflop_per_s_paper: f64,
    /// The selection's GFLOP/s over the SGEMM's: the share of the ceiling reached.
    pub select_share_of_sgemm_paper: f64,
    pub update_ms_reduced: f64,
    pub update_speedup_vs_pytorch_reduced: f64,
    pub select_us_reduced_argmax: f64,
    pub select_us_reduced_sampled: f64,
    pub select_speedup_vs_pytorch_reduced_argmax: f64,
    pub select_speedup_vs_pytorch_reduced_sampled: f64,
    pub update_ms_device: f64,
    pub update_ms_device_best: f64,
    pub update_gflop_per_s_device: f64,
    pub select_us_device: f64,
    pub train_env_steps_per_s_device: f64,
    /// Busy fraction of all cores during the device training loop.
    pub train_cpu_busy_fraction: Option<f64>,
    pub update_ms_device_log: f64,
    pub update_ms_device_log_best: f64,
    pub update_gflop_per_s_device_log: f64,
    pub train_env_steps_per_s_device_log: f64,
    pub train_cpu_busy_fraction_device_log: Option<f64>,
    /// Peak resident memory of the bench process (MiB).
    pub peak_rss_mb: Option<f64>,
    pub reference_pytorch_s: ReferenceSeconds,
    pub timing: CfnTimings,
    /// `MATMUL_NUM_THREADS` as set for the run.
    pub matmul_threads: Option<String>,
}

impl fmt::Display for CfnReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let opt = |x: Option<f64>| x.unwrap_or(f64::NAN);
        writeln!(
            f,
            "paper update     {:>10.1} ms  ({:.2}x PyTorch, {:.0} GFLOP/s)",
            opt(self.update_ms_paper),
            opt(self.update_speedup_vs_pytorch_paper),
            opt(self.update_gflop_per_s_paper)
        )?;
        writeln!(
            f,
            "paper select     {:>10.2} ms  ({:.2}x PyTorch, {:.0} GFLOP/s = {:.0} % of its \
             hidden layer's plain SGEMM, {:.0} GFLOP/s)",
            self.select_ms_paper,
            self.select_speedup_vs_pytorch_paper,
            self.select_gflop_per_s_paper,
            100.0 * self.select_share_of_sgemm_paper,
            self.select_sgemm_gflop_per_s_paper
        )?;
        writeln!(
            f,
            "reduced update   {:>10.2} ms  ({:.2}x PyTorch)",
            self.update_ms_reduced, self.update_speedup_vs_pytorch_reduced
        )?;
        writeln!(
            f,
            "reduced select   {:>10.1} us  ({:.2}x PyTorch, sampled)",
            self.select_us_reduced_sampled, self.select_speedup_vs_pytorch_reduced_sampled
        )?;
        writeln!(f, "device update    {:>10.2} ms", self.update_ms_device)?;
        writeln!(f, "device select    {:>10.1} us", self.select_us_device)?;
        writeln!(
            f,
            "device training  {:>10.0} env steps/s",
            self.train_env_steps_per_s_device
        )?;
        writeln!(f, "device-log update {:>9.2} ms", self.update_ms_device_log)?;
        writeln!(
            f,
            "device-log train {:>10.0} env steps/s (one update per step)",
            self.train_env_steps_per_s_device_log
        )
    }
}
