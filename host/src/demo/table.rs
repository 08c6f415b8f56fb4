//! The demo's table: one row per fault and seed and their means, recovery y over episodes
//! 5–25 after the fault (20 s of robot time) and over the window of episodes 150–200, the
//! printed table and the CSV files.

use super::runs::{Traces, mean};
use anyhow::Result;
use faultflow_core::FaultSpec;
use serde::Serialize;
use std::path::Path;

/// The study's CFlowNet asymptotic returns after adaptation (peers.md, from its text).
pub const STUDY_CFN: [(&str, f64); 4] = [
    ("rom", -4.6),
    ("damping", -4.9),
    ("actuator", -6.8),
    ("structural", -3.9),
];

/// R\* − frozen below this leaves y out.
pub const MIN_GAP: f64 = 0.2;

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
    /// The firmware's defaults (identification, planning, the fine-tuning fallback), the
    /// window.
    pub adapted: f64,
    /// The defaults planning on the arm's true model (the oracle), the window.
    pub oracle: f64,
    /// The study's loop (fine-tuning from the detected fault on, no planning), the window.
    pub fine_tune: f64,
    /// R\*, frozen, the window (`None`: no R\* blob for this fault and blob).
    pub rstar: Option<f64>,
    /// Recovery y of the defaults.
    pub y: Option<f64>,
    /// Recovery y of the defaults over episodes 5–25 after the fault.
    pub y_early: Option<f64>,
    /// Recovery y of the oracle.
    pub y_oracle: Option<f64>,
    /// Recovery y of the study's fine-tuning loop.
    pub y_fine_tune: Option<f64>,
    /// Ticks from the fault to the first alarm (the mean row: the median over seeds that
    /// detected; `None`: never detected).
    pub detection: Option<f64>,
    /// Seeds where the fine-tuning fallback started (0 or 1 for a seed's row).
    pub fallback: usize,
    /// Final fingertip distance, adapted, the window (m).
    pub distance: f64,
    /// Zero action, the window.
    pub zero: f64,
    /// Uniformly random action, the window.
    pub random: f64,
    /// Frozen's loss against healthy on the window (fraction of the healthy return).
    pub loss: f64,
    /// Fine-tuning steps the defaults finished (the fallback's).
    pub updates: u32,
    /// Seeds where adapted beat frozen (mean row only).
    pub better_seeds: Option<usize>,
    /// The study's CFlowNet figure for this kind (single faults).
    pub study: Option<f64>,
}

fn recovery(adapted: f64, frozen: f64, rstar: Option<f64>) -> Option<f64> {
    let r = rstar?;
    (r - frozen >= MIN_GAP).then(|| (adapted - frozen) / (r - frozen))
}

/// Episodes 5–25 after the fault (20 s of robot time; fewer in a shorter run).
pub(super) fn early(healthy: u32, after: u32) -> std::ops::Range<usize> {
    let (h, a) = (healthy as usize, after as usize);
    h + 5.min(a.saturating_sub(1))..h + 26.min(a)
}

/// The window of episodes 150–200 after the fault (or the last quarter of shorter runs).
pub(super) fn window(healthy: u32, after: u32) -> std::ops::Range<usize> {
    let (h, a) = (healthy as usize, after as usize);
    if a >= 200 {
        h + 150..h + 200
    } else {
        h + a * 3 / 4..h + a
    }
}

pub(super) fn row(fault: &str, seed: u64, t: &Traces, healthy: u32, after: u32) -> Row {
    let w = window(healthy, after);
    let h = healthy as usize;
    let m = |v: &[f32]| mean(&v[w.clone()]);
    let frozen = m(&t.frozen);
    let adapted = m(&t.adapted);
    let oracle = m(&t.oracle);
    let fine_tune = m(&t.fine_tune);
    let rstar = t.rstar.as_deref().map(m);
    let e = early(healthy, after);
    let me = |v: &[f32]| mean(&v[e.clone()]);
    let y_early = recovery(me(&t.adapted), me(&t.frozen), t.rstar.as_deref().map(me));
    let healthy_w = m(&t.healthy);
    Row {
        fault: fault.into(),
        seed: Some(seed),
        pre_fault: mean(&t.frozen[..h]),
        right_after: mean(&t.frozen[h..(h + 10).min(t.frozen.len())]),
        healthy: healthy_w,
        frozen,
        adapted,
        oracle,
        fine_tune,
        rstar,
        y: recovery(adapted, frozen, rstar),
        y_early,
        y_oracle: recovery(oracle, frozen, rstar),
        y_fine_tune: recovery(fine_tune, frozen, rstar),
        detection: t.detection.map(f64::from),
        fallback: usize::from(t.fallback),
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
pub(super) fn mean_row(rows: &[Row]) -> Row {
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
        oracle: avg(&|r| r.oracle),
        fine_tune: avg(&|r| r.fine_tune),
        rstar: avg_opt(&|r| r.rstar),
        y: avg_opt(&|r| r.y),
        y_early: avg_opt(&|r| r.y_early),
        y_oracle: avg_opt(&|r| r.y_oracle),
        y_fine_tune: avg_opt(&|r| r.y_fine_tune),
        detection: {
            let d: Vec<f64> = rows.iter().filter_map(|r| r.detection).collect();
            (!d.is_empty()).then(|| crate::stats::median(&d))
        },
        fallback: rows.iter().map(|r| r.fallback).sum(),
        distance: avg(&|r| r.distance),
        zero: avg(&|r| r.zero),
        random: avg(&|r| r.random),
        loss: avg(&|r| r.loss),
        updates: (avg(&|r| f64::from(r.updates))).round() as u32,
        better_seeds: Some(rows.iter().filter(|r| r.adapted > r.frozen).count()),
        study: rows[0].study,
    }
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("—".into(), |v| format!("{v:.2}"))
}

fn csv_opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:.4}"))
}

pub(super) fn write_episodes(
    path: &Path,
    faults: &[(String, FaultSpec)],
    jobs: &[(usize, u64)],
    results: &[Traces],
) -> Result<()> {
    let mut s = String::from(
        "fault,seed,episode,adapted,oracle,fine_tune,frozen,healthy,rstar,zero,random,distance_adapted\n",
    );
    for (&(i, seed), t) in jobs.iter().zip(results) {
        for e in 0..t.adapted.len() {
            s.push_str(&format!(
                "{},{seed},{e},{:.4},{:.4},{:.4},{:.4},{:.4},{},{:.4},{:.4},{:.4}\n",
                faults[i].0,
                t.adapted[e],
                t.oracle[e],
                t.fine_tune[e],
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
    crate::run::atomic::write(path, s.as_bytes())
}

/// Prints the table of the mean rows (markdown).
pub(super) fn print(mean_rows: &[Row], seeds: u64) {
    println!(
        "| fault | pre-fault | right after | healthy arm | frozen | adapted | oracle | old fine-tuning | R* | y | y (5–25) | y oracle | y old fine-tuning | detected after (ticks) | fallback | better than frozen | final distance (m) | zero | study CFN |"
    );
    println!(
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for r in mean_rows {
        println!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {} | {} | {} | {} | {}/{} | {}/{} | {:.3} | {:.2} | {} |",
            r.fault,
            r.pre_fault,
            r.right_after,
            r.healthy,
            r.frozen,
            r.adapted,
            r.oracle,
            r.fine_tune,
            fmt_opt(r.rstar),
            fmt_opt(r.y),
            fmt_opt(r.y_early),
            fmt_opt(r.y_oracle),
            fmt_opt(r.y_fine_tune),
            r.detection.map_or("never".into(), |d| format!("{d:.0}")),
            r.fallback,
            seeds,
            r.better_seeds.unwrap_or(0),
            seeds,
            r.distance,
            r.zero,
            r.study.map_or("—".into(), |v| format!("{v:.1}"))
        );
    }
}

/// `demo.csv`: one line per fault and seed.
pub(super) fn write_csv(path: &Path, seed_rows: &[Row]) -> Result<()> {
    let mut csv = String::from(
        "fault,seed,pre_fault,right_after,healthy,frozen,adapted,oracle,fine_tune,rstar,y,y_early,y_oracle,y_fine_tune,detection_ticks,fallback,distance,zero,random,loss,updates\n",
    );
    for r in seed_rows {
        csv.push_str(&format!(
            "{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{},{},{},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{}\n",
            r.fault,
            r.seed.unwrap_or(0),
            r.pre_fault,
            r.right_after,
            r.healthy,
            r.frozen,
            r.adapted,
            r.oracle,
            r.fine_tune,
            csv_opt(r.rstar),
            csv_opt(r.y),
            csv_opt(r.y_early),
            csv_opt(r.y_oracle),
            csv_opt(r.y_fine_tune),
            r.detection.map_or(String::new(), |d| format!("{d:.0}")),
            r.fallback,
            r.distance,
            r.zero,
            r.random,
            r.loss,
            r.updates
        ));
    }
    crate::run::atomic::write(path, csv.as_bytes())
}
