//! `faultflow demo`: the product end to end, through the firmware's own code path. The device
//! blob (the shipped one, or one Stage 1 trains here) boots on the desktop board; each fault
//! is injected and announced after `healthy` episodes; the firmware adapts on-device at the
//! Cortex-M4F's per-tick budget. Beside it, on the same episodes: the same blob frozen, the
//! same blob on the healthy arm, R\* (the host's best policy for that faulted arm, frozen),
//! zero action and uniformly random action. Prints the table, writes `demo.csv`,
//! `demo.json`, `episodes.csv` and `demo.png`.
//!
//! Recovery y = (adapted − frozen) / (R\* − frozen) over episodes 150–200 after the fault
//! (issue 13); left out where R\* − frozen < [`MIN_GAP`], where it would only measure noise.

use crate::cfn::cli::{CfnArgs, Common, config};
use crate::cfn::train::{RunOptions, Transfer, train};
use crate::plot::{Chart, Curve, write_grid_png};
use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::{DeviceBundle, FaultSpec, SplitMix64};
use faultflow_firmware::board::MotorCommand;
use faultflow_firmware::{
    AdaptWhen, Event, Firmware, FirmwareConfig, SimBoard, SimEpisode, SimSetup, run_episodes,
};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The device's shipped blob (`firmware-sim/blobs/README.md` says what made it).
pub const SHIPPED_BLOB: &[u8] = faultflow_firmware::blob::SHIPPED;

/// R\* of the shipped blob at the default faults: the blob's training run adapted on the host
/// to each faulted arm for 100k steps (`faultflow adapt --from RUN --env FAULT --transfer
/// params+buffer --steps 100000 --seed 0`; configs and curves beside the blobs in
/// `docs/results/device/rstar/`).
pub const RSTAR: [(&str, &[u8]); 5] = [
    (
        "rom@1",
        include_bytes!("../../docs/results/device/rstar/rom1.ffpb"),
    ),
    (
        "damping@2",
        include_bytes!("../../docs/results/device/rstar/damping2.ffpb"),
    ),
    (
        "actuator@1",
        include_bytes!("../../docs/results/device/rstar/actuator1.ffpb"),
    ),
    (
        "structural@0.9",
        include_bytes!("../../docs/results/device/rstar/structural0.9.ffpb"),
    ),
    (
        "rom+damping+actuator+structural",
        include_bytes!("../../docs/results/device/rstar/all1.ffpb"),
    ),
];

/// Each kind at the smallest severity (a 0.1-step grid; damping 0.5) where the shipped blob,
/// frozen, loses ≥ 30 % of its healthy return over the 200 episodes after the fault, 3 seeds
/// (`faultflow demo --find-severities 0.3`: rom 32 %, damping 36 %, actuator 31 %,
/// structural 35 %), and all four at the study's severity 1.
pub const DEFAULT_FAULTS: &str =
    "rom@1,damping@2,actuator@1,structural@0.9,rom+damping+actuator+structural";

/// The study's CFlowNet asymptotic returns after adaptation (peers.md, from its text).
pub const STUDY_CFN: [(&str, f64); 4] = [
    ("rom", -4.6),
    ("damping", -4.9),
    ("actuator", -6.8),
    ("structural", -3.9),
];

/// The fixed healthy episodes every device blob is judged on (issue 13: 100 episodes, seed
/// 1000, the firmware's defaults).
pub const QUALITY_EPISODES: u32 = 100;
/// Their seed.
pub const QUALITY_SEED: u64 = 1000;

/// R\* − frozen below this leaves y out.
pub const MIN_GAP: f64 = 0.2;

/// Demo settings.
#[derive(Clone, Debug)]
pub struct Demo {
    /// Output folder.
    pub out: PathBuf,
    /// The device blob; `None`: the shipped one (or Stage 1's when `train_steps > 0`).
    pub blob: Option<PathBuf>,
    /// Stage 1 on the host first (`device-log` preset unless `cfn` says otherwise), this
    /// many env steps; 0: no training.
    pub train_steps: u64,
    /// Hyperparameters of that training.
    pub cfn: CfnArgs,
    /// Faults (FaultSpec syntax).
    pub faults: Vec<String>,
    /// Seeds 0..seeds (env draws and the firmware's).
    pub seeds: u64,
    /// Healthy episodes before the fault.
    pub healthy: u32,
    /// Episodes after the fault.
    pub after: u32,
    /// R\* blobs by fault spec, beside (and before) the built-in ones of the shipped blob.
    pub rstar: Vec<(String, PathBuf)>,
    /// No progress output.
    pub quiet: bool,
}

/// Per-episode dense returns of every run of one fault and seed, all on the same episodes.
#[derive(Debug)]
struct Traces {
    adapted: Vec<f32>,
    adapted_params: Vec<f32>,
    frozen: Vec<f32>,
    healthy: Vec<f32>,
    rstar: Option<Vec<f32>>,
    zero: Vec<f32>,
    random: Vec<f32>,
    distance_adapted: Vec<f32>,
    updates: u32,
}

/// One row of the table (one fault and seed, or the mean over seeds).
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// Fault spec.
    pub fault: String,
    /// Seed, or `None` for the mean over seeds.
    pub seed: Option<u64>,
    /// The blob on the healthy arm: the `healthy` episodes before the fault.
    pub pre_fault: f64,
    /// Frozen, the first 10 episodes after the fault.
    pub right_after: f64,
    /// The blob on the healthy arm, the window's episodes.
    pub healthy: f64,
    /// Frozen, the window.
    pub frozen: f64,
    /// Adapted on the device with `params+buffer`, the window.
    pub adapted: f64,
    /// Adapted with `params` (the ring cleared at the fault), the window.
    pub adapted_params: f64,
    /// R\*, frozen, the window (`None`: no R\* blob for this fault and blob).
    pub rstar: Option<f64>,
    /// Recovery y with `params+buffer`.
    pub y: Option<f64>,
    /// Recovery y with `params`.
    pub y_params: Option<f64>,
    /// Final fingertip distance, adapted, the window (m).
    pub distance: f64,
    /// Zero action, the window.
    pub zero: f64,
    /// Uniformly random action, the window.
    pub random: f64,
    /// Frozen's loss against healthy on the window (fraction of the healthy return).
    pub loss: f64,
    /// Fine-tuning steps the firmware finished (`params+buffer`).
    pub updates: u32,
    /// Seeds where adapted beat frozen (mean row only).
    pub better_seeds: Option<usize>,
    /// The study's CFlowNet figure for this kind (single faults).
    pub study: Option<f64>,
}

fn mean(xs: &[f32]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.iter().map(|&x| f64::from(x)).sum::<f64>() / xs.len() as f64
}

fn recovery(adapted: f64, frozen: f64, rstar: Option<f64>) -> Option<f64> {
    let r = rstar?;
    (r - frozen >= MIN_GAP).then(|| (adapted - frozen) / (r - frozen))
}

/// Loads and checks a device blob.
fn check_blob(bytes: &[u8], what: &str) -> Result<()> {
    DeviceBundle::decode(bytes)
        .map(|_| ())
        .map_err(|e| anyhow!("{what}: not a device blob: {e}"))
}

/// The firmware's defaults with `seed`, adapting after the fault or never.
fn firmware_config(seed: u64, adapt: AdaptWhen, keep_replay: bool) -> FirmwareConfig {
    FirmwareConfig {
        seed,
        adapt,
        keep_replay_on_fault: keep_replay,
        ..FirmwareConfig::DEFAULT
    }
}

/// Episodes of one firmware run (returns, final distances, fine-tuning steps).
fn firmware_run(
    blob: &[u8],
    setup: SimSetup,
    cfg: FirmwareConfig,
    episodes: u32,
) -> Result<(Vec<SimEpisode>, u32)> {
    let mut board =
        SimBoard::new(setup, blob, |_: &Event| {}).map_err(|e| anyhow!("simulator: {e}"))?;
    let mut fw = Box::new(Firmware::new(cfg));
    let mut eps = Vec::with_capacity(episodes as usize);
    run_episodes(&mut fw, &mut board, episodes, |e, _| eps.push(e))
        .map_err(|e| anyhow!("{} (seed {}): {e}", setup.fault, setup.seed))?;
    Ok((eps, fw.counters().updates))
}

fn open_loop(
    setup: SimSetup,
    episodes: u32,
    act: impl FnMut(&faultflow_firmware::SensorFrame) -> MotorCommand,
) -> Result<Vec<f32>> {
    let mut board =
        SimBoard::new(setup, &[], |_: &Event| {}).map_err(|e| anyhow!("simulator: {e}"))?;
    let mut r = Vec::with_capacity(episodes as usize);
    board.run_open_loop(episodes, act, |e| r.push(e.dense_return));
    Ok(r)
}

fn returns(eps: &[SimEpisode]) -> Vec<f32> {
    eps.iter().map(|e| e.dense_return).collect()
}

/// The blob, frozen, on the healthy arm: the same episodes every fault of `seed` runs.
fn healthy_trace(blob: &[u8], seed: u64, episodes: u32) -> Result<Vec<f32>> {
    let setup = SimSetup {
        seed,
        fault: FaultSpec::HEALTHY,
        fault_at_episode: None,
        nan_at_tick: None,
    };
    let cfg = firmware_config(seed, AdaptWhen::Never, true);
    Ok(returns(&firmware_run(blob, setup, cfg, episodes)?.0))
}

/// Every run of one fault and seed (`healthy`: that seed's [`healthy_trace`]).
fn traces(
    blob: &[u8],
    rstar: Option<&[u8]>,
    fault: FaultSpec,
    seed: u64,
    healthy: (u32, &[f32]),
    after: u32,
) -> Result<Traces> {
    let (healthy, healthy_run) = healthy;
    let n = healthy + after;
    let setup = SimSetup {
        seed,
        fault,
        fault_at_episode: Some(healthy),
        nan_at_tick: None,
    };
    let (adapted, updates) = firmware_run(
        blob,
        setup,
        firmware_config(seed, AdaptWhen::AfterFault, true),
        n,
    )?;
    let (adapted_params, _) = firmware_run(
        blob,
        setup,
        firmware_config(seed, AdaptWhen::AfterFault, false),
        n,
    )?;
    let frozen = firmware_run(
        blob,
        setup,
        firmware_config(seed, AdaptWhen::Never, true),
        n,
    )?
    .0;
    let rstar = rstar
        .map(|b| {
            firmware_run(b, setup, firmware_config(seed, AdaptWhen::Never, true), n)
                .map(|r| returns(&r.0))
        })
        .transpose()?;
    let zero = open_loop(setup, n, |_| MotorCommand::ZERO)?;
    let mut rng = SplitMix64::new(seed ^ 0x00D3_3D0A_11CE);
    let random = open_loop(setup, n, |_| {
        MotorCommand([2.0 * rng.unit_f32() - 1.0, 2.0 * rng.unit_f32() - 1.0])
    })?;
    Ok(Traces {
        distance_adapted: adapted.iter().map(|e| e.final_distance).collect(),
        adapted: returns(&adapted),
        adapted_params: returns(&adapted_params),
        frozen: returns(&frozen),
        healthy: healthy_run.to_vec(),
        rstar,
        zero,
        random,
        updates,
    })
}

/// The window of episodes 150–200 after the fault (or the last quarter of shorter runs).
fn window(healthy: u32, after: u32) -> std::ops::Range<usize> {
    let (h, a) = (healthy as usize, after as usize);
    if a >= 200 {
        h + 150..h + 200
    } else {
        h + a * 3 / 4..h + a
    }
}

fn row(fault: &str, seed: u64, t: &Traces, healthy: u32, after: u32) -> Row {
    let w = window(healthy, after);
    let h = healthy as usize;
    let m = |v: &[f32]| mean(&v[w.clone()]);
    let frozen = m(&t.frozen);
    let adapted = m(&t.adapted);
    let adapted_params = m(&t.adapted_params);
    let rstar = t.rstar.as_deref().map(m);
    let healthy_w = m(&t.healthy);
    Row {
        fault: fault.into(),
        seed: Some(seed),
        pre_fault: mean(&t.frozen[..h]),
        right_after: mean(&t.frozen[h..(h + 10).min(t.frozen.len())]),
        healthy: healthy_w,
        frozen,
        adapted,
        adapted_params,
        rstar,
        y: recovery(adapted, frozen, rstar),
        y_params: recovery(adapted_params, frozen, rstar),
        distance: m(&t.distance_adapted),
        zero: m(&t.zero),
        random: m(&t.random),
        loss: (healthy_w - frozen) / healthy_w.abs(),
        updates: t.updates,
        better_seeds: None,
        study: study_figure(fault),
    }
}

fn study_figure(fault: &str) -> Option<f64> {
    let kind = fault.split('@').next()?;
    STUDY_CFN.iter().find(|(k, _)| *k == kind).map(|(_, v)| *v)
}

/// The mean over seeds of `rows` (one fault); y is averaged over the seeds that have one.
fn mean_row(rows: &[Row]) -> Row {
    let n = rows.len() as f64;
    let avg = |f: &dyn Fn(&Row) -> f64| rows.iter().map(f).sum::<f64>() / n;
    let avg_opt = |f: &dyn Fn(&Row) -> Option<f64>| {
        let v: Vec<f64> = rows.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    Row {
        fault: rows[0].fault.clone(),
        seed: None,
        pre_fault: avg(&|r| r.pre_fault),
        right_after: avg(&|r| r.right_after),
        healthy: avg(&|r| r.healthy),
        frozen: avg(&|r| r.frozen),
        adapted: avg(&|r| r.adapted),
        adapted_params: avg(&|r| r.adapted_params),
        rstar: avg_opt(&|r| r.rstar),
        y: avg_opt(&|r| r.y),
        y_params: avg_opt(&|r| r.y_params),
        distance: avg(&|r| r.distance),
        zero: avg(&|r| r.zero),
        random: avg(&|r| r.random),
        loss: avg(&|r| r.loss),
        updates: (avg(&|r| f64::from(r.updates))).round() as u32,
        better_seeds: Some(rows.iter().filter(|r| r.adapted > r.frozen).count()),
        study: rows[0].study,
    }
}

/// A 10-episode moving mean of the per-episode mean over seeds.
fn smoothed(per_seed: &[&[f32]]) -> Vec<(f64, f64)> {
    let n = per_seed.iter().map(|v| v.len()).min().unwrap_or(0);
    let avg: Vec<f64> = (0..n)
        .map(|i| per_seed.iter().map(|v| f64::from(v[i])).sum::<f64>() / per_seed.len() as f64)
        .collect();
    (0..n)
        .map(|i| {
            let lo = i.saturating_sub(9);
            let s = &avg[lo..=i];
            (i as f64, s.iter().sum::<f64>() / s.len() as f64)
        })
        .collect()
}

fn chart(fault: &str, ts: &[Traces], healthy: u32) -> Chart {
    let line = |label: &str, from: usize, get: &dyn Fn(&Traces) -> Option<&[f32]>| {
        let v: Option<Vec<&[f32]>> = ts.iter().map(get).collect();
        v.map(|v| Curve {
            label: label.into(),
            points: smoothed(&v).split_off(from.min(v.iter().map(|x| x.len()).min().unwrap_or(0))),
            band: Vec::new(),
        })
    };
    let h = healthy as usize;
    // Uniform random torques pay ≈ 0.67 of control cost a step: far below the rest, so the
    // legend carries its level instead of a line that would flatten the others.
    let random = ts.iter().map(|t| mean(&t.random[h..])).sum::<f64>() / ts.len().max(1) as f64;
    let curves = [
        line("adapted on the device", 0, &|t| Some(&t.adapted)),
        line("frozen (same blob)", 0, &|t| Some(&t.frozen)),
        line("healthy arm (same blob)", 0, &|t| Some(&t.healthy)),
        line("R* (host's policy for this arm, frozen)", h, &|t| {
            t.rstar.as_deref()
        }),
        line("zero action", 0, &|t| Some(&t.zero)),
        Some(Curve {
            label: format!("random action: {random:.1} (off the scale)"),
            ..Curve::default()
        }),
    ];
    Chart {
        title: format!("{fault} ({} seeds)", ts.len()),
        x_label: "episode (1 s of robot time each)".into(),
        y_label: "dense return, 10-episode mean".into(),
        curves: curves.into_iter().flatten().collect(),
        markers: vec![(f64::from(healthy), "fault".into())],
    }
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("—".into(), |v| format!("{v:.2}"))
}

fn csv_opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:.4}"))
}

/// The blob through the firmware's defaults on the healthy arm, [`QUALITY_EPISODES`] episodes
/// of seed [`QUALITY_SEED`]: mean return and mean final distance.
pub fn healthy_quality(blob: &[u8]) -> Result<Quality> {
    let setup = SimSetup {
        seed: QUALITY_SEED,
        fault: FaultSpec::HEALTHY,
        fault_at_episode: None,
        nan_at_tick: None,
    };
    let cfg = firmware_config(QUALITY_SEED, AdaptWhen::Never, true);
    let (eps, _) = firmware_run(blob, setup, cfg, QUALITY_EPISODES)?;
    Ok(Quality {
        episodes: QUALITY_EPISODES,
        seed: QUALITY_SEED,
        return_mean: mean(&returns(&eps)),
        distance_mean: mean(&eps.iter().map(|e| e.final_distance).collect::<Vec<_>>()),
    })
}

/// A blob's healthy quality on the firmware.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Quality {
    /// Episodes.
    pub episodes: u32,
    /// Their seed.
    pub seed: u64,
    /// Mean dense return.
    pub return_mean: f64,
    /// Mean final fingertip distance (m).
    pub distance_mean: f64,
}

/// What `demo.json` holds.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// Where the blob came from.
    pub blob: String,
    /// Its healthy quality on the firmware.
    pub healthy: Quality,
    /// One row per fault, means over seeds.
    pub faults: Vec<Row>,
}

/// Trains Stage 1 on the host and returns the blob its run exported.
fn stage1(d: &Demo) -> Result<Vec<u8>> {
    let dir = d.out.join("stage1-normal");
    let common = Common {
        env: "normal".into(),
        seed: 0,
        steps: Some(d.train_steps),
        eval_every: None,
        eval_episodes: None,
        eval_seed: None,
    };
    let mut cfn = d.cfn.clone();
    cfn.preset.get_or_insert_with(|| "device-log".to_string());
    let cfg = config(&common, &cfn, Transfer::None, None)?;
    if !d.quiet {
        eprintln!(
            "Stage 1: {} env steps on the healthy arm -> {}",
            d.train_steps,
            dir.display()
        );
    }
    train(
        &cfg,
        &RunOptions {
            out: dir.clone(),
            resume: true,
            quiet: d.quiet,
            retrieval: cfn.retrieval.clone(),
        },
    )?;
    let path = dir.join("model.ffpb");
    std::fs::read(&path).with_context(|| format!("read {}", path.display()))
}

/// The blob the demo runs (`--blob`, Stage 1 when `--train-steps` asks for it, else the
/// shipped one), checked, and where it came from.
fn device_blob(d: &Demo) -> Result<(Vec<u8>, String)> {
    let (blob, source) = match (&d.blob, d.train_steps) {
        (Some(p), _) => (
            std::fs::read(p).with_context(|| format!("read blob {}", p.display()))?,
            p.display().to_string(),
        ),
        (None, 0) => (
            SHIPPED_BLOB.to_vec(),
            "the shipped blob, firmware-sim/blobs/reacher-h56-log.ffpb".into(),
        ),
        (None, n) => (stage1(d)?, format!("Stage 1, {n} env steps")),
    };
    check_blob(&blob, &source)?;
    Ok((blob, source))
}

/// Runs the demo: prints the table, writes the files, returns what `demo.json` holds.
pub fn run(d: &Demo) -> Result<Report> {
    let t0 = Instant::now();
    if d.seeds == 0 || d.after == 0 {
        bail!("--seeds and --episodes must be positive");
    }
    let faults: Vec<(String, FaultSpec)> = d
        .faults
        .iter()
        .map(|f| {
            FaultSpec::parse(f)
                .map(|s| (f.clone(), s))
                .map_err(|e| anyhow!("--faults {f:?}: {e}"))
        })
        .collect::<Result<_>>()?;
    std::fs::create_dir_all(&d.out).with_context(|| format!("create {}", d.out.display()))?;
    let (blob, source) = device_blob(d)?;
    let shipped = blob == SHIPPED_BLOB;
    if !d.quiet {
        eprintln!(
            "device blob: {source}; {} faults × {} seeds, {} healthy + {} faulted episodes each, \
             through the firmware (desktop board, the Cortex-M4F's per-tick budget)",
            faults.len(),
            d.seeds,
            d.healthy,
            d.after
        );
    }
    let mut rstar_given = Vec::new();
    for (f, p) in &d.rstar {
        let b = std::fs::read(p).with_context(|| format!("read R* blob {}", p.display()))?;
        check_blob(&b, &format!("R* blob {}", p.display()))?;
        rstar_given.push((f.clone(), b));
    }
    let rstar_for = |name: &str| -> Option<&[u8]> {
        let given = rstar_given.iter().find(|(f, _)| f == name);
        let built_in = || {
            shipped
                .then(|| RSTAR.iter().find(|(f, _)| *f == name).map(|(_, b)| *b))
                .flatten()
        };
        given.map(|(_, b)| b.as_slice()).or_else(built_in)
    };
    let jobs: Vec<(usize, u64)> = (0..faults.len())
        .flat_map(|i| (0..d.seeds).map(move |s| (i, s)))
        .collect();
    let n = d.healthy + d.after;
    let healthy: Vec<Vec<f32>> = (0..d.seeds)
        .into_par_iter()
        .map(|seed| healthy_trace(&blob, seed, n))
        .collect::<Result<_>>()?;
    let results: Vec<Traces> = jobs
        .par_iter()
        .map(|&(i, seed)| {
            let (name, spec) = &faults[i];
            let h = (d.healthy, healthy[seed as usize].as_slice());
            traces(&blob, rstar_for(name), *spec, seed, h, d.after)
        })
        .collect::<Result<_>>()?;
    let mut seed_rows = Vec::new();
    let mut mean_rows = Vec::new();
    let mut charts = Vec::new();
    // `jobs` is fault-major: each fault's seeds are one chunk.
    for ((name, _), ts) in faults.iter().zip(results.chunks(d.seeds as usize)) {
        let rows: Vec<Row> = ts
            .iter()
            .enumerate()
            .map(|(s, t)| row(name, s as u64, t, d.healthy, d.after))
            .collect();
        mean_rows.push(mean_row(&rows));
        charts.push(chart(name, ts, d.healthy));
        seed_rows.extend(rows);
    }
    let quality = healthy_quality(&blob)?;
    println!(
        "healthy arm, firmware defaults, {} episodes of seed {}: return {:.2}, final distance \
         {:.3} m (our SAC: -5.3, 0.043 m; DDPG: -4.6, 0.026 m; gym's solved: -3.75)",
        quality.episodes, quality.seed, quality.return_mean, quality.distance_mean
    );
    let w = window(d.healthy, d.after);
    let (w0, w1) = (w.start - d.healthy as usize, w.end - d.healthy as usize);
    println!(
        "device blob: {source}. Means over {} seeds; healthy arm, frozen, adapted, R*, zero and \
         random over episodes {w0}–{w1} after the fault, on the same episodes; pre-fault: the \
         episodes before it; right after: frozen, the first 10 after it.",
        d.seeds
    );
    println!(
        "| fault | pre-fault | right after | healthy arm | frozen | adapted | R* | y | adapted (params) | y (params) | better than frozen | final distance (m) | zero | random | study CFN |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &mean_rows {
        println!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {:.2} | {} | {}/{} | {:.3} | {:.2} | {:.2} | {} |",
            r.fault,
            r.pre_fault,
            r.right_after,
            r.healthy,
            r.frozen,
            r.adapted,
            fmt_opt(r.rstar),
            fmt_opt(r.y),
            r.adapted_params,
            fmt_opt(r.y_params),
            r.better_seeds.unwrap_or(0),
            d.seeds,
            r.distance,
            r.zero,
            r.random,
            r.study.map_or("—".into(), |v| format!("{v:.1}"))
        );
    }
    let mut csv = String::from(
        "fault,seed,pre_fault,right_after,healthy,frozen,adapted,adapted_params,rstar,y,y_params,distance,zero,random,loss,updates\n",
    );
    for r in &seed_rows {
        csv.push_str(&format!(
            "{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{},{:.4},{:.4},{:.4},{:.4},{}\n",
            r.fault,
            r.seed.unwrap_or(0),
            r.pre_fault,
            r.right_after,
            r.healthy,
            r.frozen,
            r.adapted,
            r.adapted_params,
            csv_opt(r.rstar),
            csv_opt(r.y),
            csv_opt(r.y_params),
            r.distance,
            r.zero,
            r.random,
            r.loss,
            r.updates
        ));
    }
    crate::atomic::write(&d.out.join("demo.csv"), csv.as_bytes())?;
    let report = Report {
        blob: source,
        healthy: quality,
        faults: mean_rows,
    };
    crate::atomic::write_json(&d.out.join("demo.json"), &report)?;
    write_episodes(&d.out.join("episodes.csv"), &faults, &jobs, &results)?;
    let png = d.out.join("demo.png");
    write_grid_png(
        &charts,
        2,
        &png,
        (1400, 420 * charts.len().div_ceil(2) as u32),
    )?;
    println!(
        "wrote {}, demo.csv, demo.json, episodes.csv ({:.0} s)",
        png.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(report)
}

fn write_episodes(
    path: &Path,
    faults: &[(String, FaultSpec)],
    jobs: &[(usize, u64)],
    results: &[Traces],
) -> Result<()> {
    let mut s = String::from(
        "fault,seed,episode,adapted,adapted_params,frozen,healthy,rstar,zero,random,distance_adapted\n",
    );
    for (&(i, seed), t) in jobs.iter().zip(results) {
        for e in 0..t.adapted.len() {
            s.push_str(&format!(
                "{},{seed},{e},{:.4},{:.4},{:.4},{:.4},{},{:.4},{:.4},{:.4}\n",
                faults[i].0,
                t.adapted[e],
                t.adapted_params[e],
                t.frozen[e],
                t.healthy[e],
                t.rstar
                    .as_ref()
                    .map_or(String::new(), |r| format!("{:.4}", r[e])),
                t.zero[e],
                t.random[e],
                t.distance_adapted[e],
            ));
        }
    }
    crate::atomic::write(path, s.as_bytes())
}

/// One kind's severity scan result.
#[derive(Clone, Debug, Serialize)]
pub struct Severity {
    /// Fault kind.
    pub kind: String,
    /// The smallest grid severity with loss ≥ `threshold`, or the range's end.
    pub severity: f64,
    /// Frozen's mean loss there (fraction of the healthy return).
    pub loss: f64,
    /// False when the range's end was reached without the loss.
    pub reached: bool,
}

/// Scans each kind's severity upwards (0.1 steps; damping 0.5) for the smallest one where
/// the blob, frozen, loses at least `threshold` of its healthy return over all episodes
/// after the fault, mean over seeds.
pub fn find_severities(d: &Demo, threshold: f64) -> Result<Vec<Severity>> {
    let (blob, _) = device_blob(d)?;
    let n = d.healthy + d.after;
    let h = d.healthy as usize;
    let frozen_mean = |spec: FaultSpec| -> Result<f64> {
        let per_seed: Vec<f64> = (0..d.seeds)
            .into_par_iter()
            .map(|seed| {
                let setup = SimSetup {
                    seed,
                    fault: spec,
                    fault_at_episode: Some(d.healthy),
                    nan_at_tick: None,
                };
                firmware_run(
                    &blob,
                    setup,
                    firmware_config(seed, AdaptWhen::Never, true),
                    n,
                )
                .map(|(e, _)| mean(&returns(&e)[h..]))
            })
            .collect::<Result<_>>()?;
        Ok(per_seed.iter().sum::<f64>() / per_seed.len() as f64)
    };
    let healthy = frozen_mean(FaultSpec::HEALTHY)?;
    let mut out = Vec::new();
    for kind in faultflow_core::FaultKind::ALL {
        let step = if kind == faultflow_core::FaultKind::IncreasedDamping {
            0.5
        } else {
            0.1
        };
        let max = kind.max_severity();
        let mut k = 1;
        let found = loop {
            // Rounded so the grid prints as typed (0.3, not 0.30000000000000004).
            let sev = ((step * f64::from(k) * 100.0).round() / 100.0).min(max);
            let spec = FaultSpec::parse(&format!("{}@{sev}", kind.name()))
                .map_err(|e| anyhow!("{}@{sev}: {e}", kind.name()))?;
            let loss = (healthy - frozen_mean(spec)?) / healthy.abs();
            if !d.quiet {
                eprintln!("{}@{sev}: loss {:.0} %", kind.name(), loss * 100.0);
            }
            if loss >= threshold || sev >= max {
                break Severity {
                    kind: kind.name().into(),
                    severity: sev,
                    loss,
                    reached: loss >= threshold,
                };
            }
            k += 1;
        };
        out.push(found);
    }
    println!("healthy return (frozen, episodes after the fault's onset): {healthy:.2}");
    println!("| kind | severity | frozen loss | reached |");
    println!("|---|---:|---:|---|");
    for s in &out {
        println!(
            "| {} | {} | {:.0} % | {} |",
            s.kind,
            s.severity,
            s.loss * 100.0,
            if s.reached { "yes" } else { "no: range's end" }
        );
    }
    crate::atomic::write_json(&d.out.join("severities.json"), &out)?;
    Ok(out)
}
