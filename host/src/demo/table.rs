//! The demo's table: one row per fault and seed and their means, recovery y over the
//! window of episodes 150–200 after the fault, the printed table and the CSV files.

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

fn recovery(adapted: f64, frozen: f64, rstar: Option<f64>) -> Option<f64> {
    let r = rstar?;
    (r - frozen >= MIN_GAP).then(|| (adapted - frozen) / (r - frozen))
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

/// Prints the table of the mean rows (markdown).
pub(super) fn print(mean_rows: &[Row], seeds: u64) {
    println!(
        "| fault | pre-fault | right after | healthy arm | frozen | adapted | R* | y | adapted (params) | y (params) | better than frozen | final distance (m) | zero | random | study CFN |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in mean_rows {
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
            seeds,
            r.distance,
            r.zero,
            r.random,
            r.study.map_or("—".into(), |v| format!("{v:.1}"))
        );
    }
}

/// `demo.csv`: one line per fault and seed.
pub(super) fn write_csv(path: &Path, seed_rows: &[Row]) -> Result<()> {
    let mut csv = String::from(
        "fault,seed,pre_fault,right_after,healthy,frozen,adapted,adapted_params,rstar,y,y_params,distance,zero,random,loss,updates\n",
    );
    for r in seed_rows {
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
    crate::atomic::write(path, csv.as_bytes())
}
