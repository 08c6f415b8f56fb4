//! The report's PNG figures.

use super::data::CellResult;
use super::data::{Arm, Converged, Data};
use super::study;
use crate::plot::{self, Bars, Chart, Curve};
use crate::stats::summarize;
use crate::train_loop::Algo;
use anyhow::Result;
use std::path::{Path, PathBuf};

/// Seed-averaged curve of `cells` (over the evaluations all of them have), with a 95% band.
fn mean_curve(label: String, cells: &[&CellResult]) -> Option<Curve> {
    let n = cells.iter().map(|c| c.rows.len()).min()?;
    if n == 0 {
        return None;
    }
    let mut c = Curve {
        label: format!("{label} (n={})", cells.len()),
        ..Curve::default()
    };
    for i in 0..n {
        let x = cells[0].rows[i].env_steps as f64;
        let ys: Vec<f64> = cells.iter().map(|c| c.rows[i].return_mean).collect();
        let s = summarize(&ys);
        c.points.push((x, s.mean));
        c.band.push((x, s.mean - s.ci95, s.mean + s.ci95));
    }
    Some(c)
}

pub(super) fn figures(d: &Data, out: &Path) -> Result<Vec<(PathBuf, String)>> {
    let mut written = Vec::new();
    let arms = d.arms();
    let y_label = "greedy dense return (mean, 95% CI over seeds)".to_string();
    // Learning curves: Stage 1, then per fault.
    let curves: Vec<Curve> = d
        .plan
        .algos
        .iter()
        .filter_map(|&a| mean_curve(study::display_name(a).into(), &d.normal(a)))
        .collect();
    if !curves.is_empty() {
        let p = out.join("curves-normal.png");
        let chart = Chart {
            title: format!("Stage 1: {}", d.plan.normal),
            x_label: "env steps".into(),
            y_label: y_label.clone(),
            curves,
            markers: Vec::new(),
        };
        plot::write_png(&chart, &p, (1000, 600))?;
        written.push((p, format!("Stage 1 learning curves on `{}`", d.plan.normal)));
    }
    for f in &d.plan.faults {
        let curves: Vec<Curve> = arms
            .iter()
            .filter_map(|a| {
                mean_curve(
                    format!("{} {}", study::display_name(a.algo), a.transfer),
                    &d.stage3(a, f),
                )
            })
            .collect();
        if curves.is_empty() {
            continue;
        }
        let p = out.join(format!("curves-{}.png", crate::sweep::spec::env_label(f)));
        let chart = Chart {
            title: format!("Stage 3: adapting to {f}"),
            x_label: "env steps after the fault".into(),
            y_label: y_label.clone(),
            curves,
            markers: Vec::new(),
        };
        plot::write_png(&chart, &p, (1000, 600))?;
        written.push((p, format!("Adaptation curves on `{f}`")));
    }
    // Convergence steps, wall time on top.
    let series = arms
        .iter()
        .map(|a| {
            let (vals, texts): (Vec<Option<f64>>, Vec<String>) = d
                .plan
                .faults
                .iter()
                .map(|f| {
                    let c = Converged::of(&d.stage3(a, f));
                    match c.mean_steps() {
                        Some(m) => (Some(m), c.wall_text()),
                        None => (None, String::new()),
                    }
                })
                .unzip();
            (
                format!("{} {}", study::display_name(a.algo), a.transfer),
                vals,
                texts,
            )
        })
        .collect();
    let bars = Bars {
        title: "Env steps to converge after the fault (wall time above each bar)".into(),
        y_label: "env steps".into(),
        groups: d.plan.faults.clone(),
        series,
    };
    let p = out.join("convergence.png");
    plot::write_bars_png(&bars, &p, (1100, 600))?;
    written.push((p, "Env steps to converge, wall time on top".into()));
    // CFlowNets: params vs params+buffer.
    let cfn: Vec<&Arm> = arms.iter().filter(|a| a.algo == Algo::Cfn).collect();
    if cfn.len() > 1 {
        let charts: Vec<Chart> = d
            .plan
            .faults
            .iter()
            .map(|f| Chart {
                title: format!("CFlowNets on {f}"),
                x_label: "env steps after the fault".into(),
                y_label: "greedy dense return".into(),
                curves: cfn
                    .iter()
                    .filter_map(|a| mean_curve(a.transfer.clone(), &d.stage3(a, f)))
                    .collect(),
                markers: Vec::new(),
            })
            .collect();
        let p = out.join("cfn-transfer.png");
        let cols = if charts.len() > 1 { 2 } else { 1 };
        let rows = charts.len().div_ceil(cols) as u32;
        plot::write_grid_png(&charts, cols, &p, (1200, 420 * rows.max(1)))?;
        written.push((p, "CFlowNets: params vs params+buffer".into()));
    }
    Ok(written)
}
