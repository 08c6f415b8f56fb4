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
//! - `settings`: [`Demo`]; `blob`: the blob it runs and the built-in R\* blobs;
//! - `runs`: the firmware runs behind every number; `table`: rows, y, the CSV files;
//! - `figure`: `demo.png`; `severity`: `--find-severities`.

mod blob;
mod figure;
mod runs;
mod settings;
mod severity;
mod table;

pub use blob::{RSTAR, SHIPPED_BLOB};
pub use runs::{QUALITY_EPISODES, QUALITY_SEED, Quality, healthy_quality};
pub use settings::{DEFAULT_FAULTS, Demo};
pub use severity::{Severity, find_severities};
pub use table::{MIN_GAP, Row, STUDY_CFN};

use crate::plot::write_grid_png;
use anyhow::{Context, Result, bail};
use blob::{check_blob, device_blob};
use faultflow_core::FaultSpec;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;
use table::{mean_row, row, window};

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
            crate::env_name::parse_env(f)
                .map(|s| (f.clone(), s))
                .map_err(|e| anyhow::anyhow!("--faults: {e}"))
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
        "device blob: {source}. Faults unannounced at tick {} of the fault's episode. Means \
         over {} seeds of episodes {w0}–{w1} after the fault, on the same episodes: adapted = \
         the firmware's defaults (detect, identify, plan; fine-tuning only as the fallback), \
         oracle = planning on the true arm, old fine-tuning = the study's loop without \
         planning; y (5–25) = the defaults over episodes 5–25 after the fault; pre-fault: the \
         episodes before it; right after: frozen, the first 10 after it.",
        runs::FAULT_AT_TICK,
        d.seeds
    );
    table::print(&mean_rows, d.seeds);
    table::write_csv(&d.out.join("demo.csv"), &seed_rows)?;
    let report = Report {
        blob: source,
        healthy: quality,
        faults: mean_rows,
    };
    crate::run::atomic::write_json(&d.out.join("demo.json"), &report)?;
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
