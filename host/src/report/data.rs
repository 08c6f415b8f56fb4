//! What a report is made from: the plan's cells with their folders' curves and metrics,
//! the comparison arms, convergence summaries and the number formats of the tables.

use crate::metrics;
use crate::metrics::CurveMetrics;
use crate::run::dir::read_evals;
use crate::run::dir::{Done, EvalRow};
use crate::stats::summarize;
use crate::sweep::{Cell, Plan, read_plan};
use crate::train_loop::Algo;
use anyhow::Result;
use std::path::Path;

/// One cell with what its folder holds.
#[derive(Clone, Debug)]
pub struct CellResult {
    /// The cell.
    pub cell: Cell,
    /// Its evaluations so far.
    pub rows: Vec<EvalRow>,
    /// Its done record (`None`: unfinished).
    pub done: Option<Done>,
    /// The curve metrics of `rows`.
    pub metrics: CurveMetrics,
    /// Its `final_eval.json` (Stage 3: the final policy on fresh episodes), if any.
    pub final_eval: Option<crate::run::dir::FinalEval>,
}

/// A row of the comparison tables: an algorithm with one of its transfers.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct Arm {
    pub(super) algo: Algo,
    pub(super) transfer: String,
}

pub(super) struct Data {
    /// The sweep folder.
    pub(super) runs: std::path::PathBuf,
    pub(super) plan: Plan,
    pub(super) cells: Vec<CellResult>,
}

impl Data {
    pub(super) fn finished(&self, pred: impl Fn(&Cell) -> bool) -> Vec<&CellResult> {
        self.cells
            .iter()
            .filter(|c| c.done.is_some() && pred(&c.cell))
            .collect()
    }

    pub(super) fn normal(&self, algo: Algo) -> Vec<&CellResult> {
        self.finished(|c| c.stage == 1 && c.algo == algo)
    }

    pub(super) fn stage3(&self, arm: &Arm, fault: &str) -> Vec<&CellResult> {
        self.finished(|c| {
            c.stage == 3
                && c.algo == arm.algo
                && c.env == fault
                && c.transfer.as_deref() == Some(arm.transfer.as_str())
        })
    }

    pub(super) fn arms(&self) -> Vec<Arm> {
        let mut arms: Vec<Arm> = Vec::new();
        for a in &self.plan.algos {
            for c in &self.plan.cells {
                if c.algo == *a
                    && let Some(t) = &c.transfer
                {
                    let arm = Arm {
                        algo: *a,
                        transfer: t.clone(),
                    };
                    if !arms.contains(&arm) {
                        arms.push(arm);
                    }
                }
            }
        }
        arms
    }
}

pub(super) fn fmt_summary(xs: &[f64], digits: usize) -> String {
    let s = summarize(xs);
    match s.n {
        0 => "–".into(),
        1 => format!("{:.*} (1)", digits, s.mean),
        n => format!("{:.*} ± {:.*} ({n})", digits, s.mean, digits, s.ci95),
    }
}

pub(super) fn fmt_steps(x: f64) -> String {
    if x >= 1e6 {
        format!("{:.2} M", x / 1e6)
    } else if x >= 1e3 {
        format!("{:.1} k", x / 1e3)
    } else {
        format!("{x:.0}")
    }
}

pub(super) fn fmt_duration(s: f64) -> String {
    if !s.is_finite() {
        "–".into()
    } else if s >= 3600.0 {
        format!(
            "{}h{:02}",
            (s / 3600.0) as u64,
            ((s % 3600.0) / 60.0) as u64
        )
    } else if s >= 60.0 {
        format!("{:.1} min", s / 60.0)
    } else if s < 10.0 {
        format!("{s:.1} s")
    } else {
        format!("{s:.0} s")
    }
}

pub(super) fn opt(x: Option<f64>, f: impl Fn(f64) -> String) -> String {
    x.map_or_else(|| "–".into(), f)
}

pub(super) fn asymptotes(cells: &[&CellResult]) -> Vec<f64> {
    cells.iter().map(|c| c.metrics.asymptote).collect()
}

pub(super) fn mean(xs: &[f64]) -> f64 {
    summarize(xs).mean
}

/// The convergence of `cells`: the seeds that converged (steps, wall seconds).
pub(super) struct Converged {
    pub(super) steps: Vec<f64>,
    pub(super) wall: Vec<f64>,
    pub(super) of: usize,
}

impl Converged {
    pub(super) fn of(cells: &[&CellResult]) -> Converged {
        let (steps, wall) = cells
            .iter()
            .filter_map(|c| {
                let m = &c.metrics;
                Some((m.converged_step? as f64, m.converged_wall_s?))
            })
            .unzip();
        Converged {
            steps,
            wall,
            of: cells.len(),
        }
    }

    /// `45.0 k (2/3)` or `not converged (0/3)`.
    pub(super) fn steps_text(&self) -> String {
        if self.steps.is_empty() {
            format!("not converged (0/{})", self.of)
        } else {
            format!(
                "{} ({}/{})",
                fmt_steps(mean(&self.steps)),
                self.steps.len(),
                self.of
            )
        }
    }

    pub(super) fn mean_steps(&self) -> Option<f64> {
        (!self.steps.is_empty()).then(|| mean(&self.steps))
    }

    pub(super) fn wall_text(&self) -> String {
        if self.wall.is_empty() {
            "–".into()
        } else {
            fmt_duration(mean(&self.wall))
        }
    }
}

pub(super) fn gather(runs: &Path) -> Result<Data> {
    let plan = read_plan(runs)?;
    let mut cells = Vec::new();
    for cell in &plan.cells {
        let dir = runs.join(&cell.id);
        let rows = read_evals(&dir)?;
        let done = cell.done(runs)?;
        let m = metrics::curve_metrics(&rows, &plan.metrics);
        let final_eval = crate::run::dir::read_final_eval(&dir)?;
        cells.push(CellResult {
            cell: cell.clone(),
            rows,
            done,
            metrics: m,
            final_eval,
        });
    }
    Ok(Data {
        runs: runs.to_path_buf(),
        plan,
        cells,
    })
}
