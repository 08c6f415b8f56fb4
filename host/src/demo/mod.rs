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
//!
//! - [`runs`]: the firmware runs behind every number; [`table`]: rows, y, the CSV files;
//! - [`figure`]: `demo.png`; [`severity`]: `--find-severities`.

mod figure;
mod runs;
mod severity;
mod table;

pub use runs::{Quality, healthy_quality};
pub use severity::{Severity, find_severities};
pub use table::Row;

use crate::cfn::cli::{CfnArgs, Common, config};
use crate::cfn::train::{RunOptions, Transfer, train};
use crate::plot::write_grid_png;
use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::{DeviceBundle, FaultSpec};
use rayon::prelude::*;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;
use table::{mean_row, row, window};

/// The device's shipped blob (`firmware-sim/blobs/README.md` says what made it).
pub const SHIPPED_BLOB: &[u8] = faultflow_firmware::blob::SHIPPED;

/// R\* of the shipped blob at the default faults: the blob's training run adapted on the host
/// to each faulted arm for 100k steps (`faultflow adapt --from RUN --env FAULT --transfer
/// params+buffer --steps 100000 --seed 0`; configs and curves beside the blobs in
/// `docs/results/device/rstar/`).
pub const RSTAR: [(&str, &[u8]); 5] = [
    (
        "rom@1",
        include_bytes!("../../../docs/results/device/rstar/rom1.ffpb"),
    ),
    (
        "damping@2",
        include_bytes!("../../../docs/results/device/rstar/damping2.ffpb"),
    ),
    (
        "actuator@1",
        include_bytes!("../../../docs/results/device/rstar/actuator1.ffpb"),
    ),
    (
        "structural@0.9",
        include_bytes!("../../../docs/results/device/rstar/structural0.9.ffpb"),
    ),
    (
        "rom+damping+actuator+structural",
        include_bytes!("../../../docs/results/device/rstar/all1.ffpb"),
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

/// Loads and checks a device blob.
fn check_blob(bytes: &[u8], what: &str) -> Result<()> {
    DeviceBundle::decode(bytes)
        .map(|_| ())
        .map_err(|e| anyhow!("{what}: not a device blob: {e}"))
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
pub(super) fn device_blob(d: &Demo) -> Result<(Vec<u8>, String)> {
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
        .map(|seed| runs::healthy_trace(&blob, seed, n))
        .collect::<Result<_>>()?;
    let results: Vec<runs::Traces> = jobs
        .par_iter()
        .map(|&(i, seed)| {
            let (name, spec) = &faults[i];
            let h = (d.healthy, healthy[seed as usize].as_slice());
            runs::traces(&blob, rstar_for(name), *spec, seed, h, d.after)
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
        charts.push(figure::chart(name, ts, d.healthy));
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
    table::print(&mean_rows, d.seeds);
    table::write_csv(&d.out.join("demo.csv"), &seed_rows)?;
    let report = Report {
        blob: source,
        healthy: quality,
        faults: mean_rows,
    };
    crate::atomic::write_json(&d.out.join("demo.json"), &report)?;
    table::write_episodes(&d.out.join("episodes.csv"), &faults, &jobs, &results)?;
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
