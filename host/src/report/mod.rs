//! `faultflow report RUNS_DIR`: the study's tables and figures from a sweep's run folders.
//!
//! Reads `RUNS_DIR/sweep.json` (the plan) and every cell's `evals.csv` and `done.json`; only
//! finished cells enter the metrics ([`crate::metrics`]), unfinished ones are listed. Writes
//! `report.md`, one CSV per table, `runs.csv` (one row per cell) and PNG figures.

pub mod study;

use crate::metrics::{self, CurveMetrics};
use crate::plot::{self, Bars, Chart, Curve};
use crate::run::{Done, EvalRow, read_evals};
use crate::stats::summarize;
use crate::sweep::{Cell, Plan, read_plan};
use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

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
}

/// A table for `report.md` and its CSV.
#[derive(Clone, Debug)]
pub struct Table {
    /// File stem of the CSV.
    pub name: String,
    /// Heading.
    pub title: String,
    /// What the numbers are.
    pub note: String,
    /// Column names.
    pub header: Vec<String>,
    /// Rows.
    pub rows: Vec<Vec<String>>,
}

impl Table {
    fn markdown(&self) -> String {
        let mut s = format!("## {}\n\n{}\n\n", self.title, self.note);
        let _ = writeln!(s, "| {} |", self.header.join(" | "));
        let _ = writeln!(s, "|{}", "---|".repeat(self.header.len()));
        for r in &self.rows {
            let _ = writeln!(s, "| {} |", r.join(" | "));
        }
        s.push('\n');
        s
    }

    fn csv(&self) -> String {
        let q = |f: &str| {
            if f.contains([',', '"', '\n']) {
                format!("\"{}\"", f.replace('"', "\"\""))
            } else {
                f.to_string()
            }
        };
        let mut s = String::new();
        for r in std::iter::once(&self.header).chain(&self.rows) {
            let _ = writeln!(
                s,
                "{}",
                r.iter().map(|f| q(f)).collect::<Vec<_>>().join(",")
            );
        }
        s
    }
}

/// What `faultflow report` wrote.
#[derive(Clone, Debug)]
pub struct Written {
    /// `report.md`.
    pub markdown: PathBuf,
    /// All files written.
    pub files: Vec<PathBuf>,
    /// Cells finished / in the plan.
    pub finished: (usize, usize),
}

/// A row of the comparison tables: an algorithm with one of its transfers.
#[derive(Clone, Debug, PartialEq)]
struct Arm {
    algo: String,
    transfer: String,
}

struct Data {
    plan: Plan,
    cells: Vec<CellResult>,
}

impl Data {
    fn finished(&self, pred: impl Fn(&Cell) -> bool) -> Vec<&CellResult> {
        self.cells
            .iter()
            .filter(|c| c.done.is_some() && pred(&c.cell))
            .collect()
    }

    fn normal(&self, algo: &str) -> Vec<&CellResult> {
        self.finished(|c| c.stage == 1 && c.algo == algo)
    }

    fn stage3(&self, arm: &Arm, fault: &str) -> Vec<&CellResult> {
        self.finished(|c| {
            c.stage == 3
                && c.algo == arm.algo
                && c.env == fault
                && c.transfer.as_deref() == Some(arm.transfer.as_str())
        })
    }

    fn arms(&self) -> Vec<Arm> {
        let mut arms: Vec<Arm> = Vec::new();
        for a in &self.plan.algos {
            for c in &self.plan.cells {
                if c.algo == *a
                    && let Some(t) = &c.transfer
                {
                    let arm = Arm {
                        algo: a.clone(),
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

fn fmt_summary(xs: &[f64], digits: usize) -> String {
    let s = summarize(xs);
    match s.n {
        0 => "–".into(),
        1 => format!("{:.*} (1)", digits, s.mean),
        n => format!("{:.*} ± {:.*} ({n})", digits, s.mean, digits, s.ci95),
    }
}

fn fmt_steps(x: f64) -> String {
    if x >= 1e6 {
        format!("{:.2} M", x / 1e6)
    } else if x >= 1e3 {
        format!("{:.1} k", x / 1e3)
    } else {
        format!("{x:.0}")
    }
}

fn fmt_duration(s: f64) -> String {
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

fn opt(x: Option<f64>, f: impl Fn(f64) -> String) -> String {
    x.map_or_else(|| "–".into(), f)
}

fn asymptotes(cells: &[&CellResult]) -> Vec<f64> {
    cells.iter().map(|c| c.metrics.asymptote).collect()
}

fn mean(xs: &[f64]) -> f64 {
    summarize(xs).mean
}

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

/// The convergence of `cells`: the seeds that converged (steps, wall seconds).
struct Converged {
    steps: Vec<f64>,
    wall: Vec<f64>,
    of: usize,
}

impl Converged {
    fn of(cells: &[&CellResult]) -> Converged {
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
    fn steps_text(&self) -> String {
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

    fn mean_steps(&self) -> Option<f64> {
        (!self.steps.is_empty()).then(|| mean(&self.steps))
    }

    fn wall_text(&self) -> String {
        if self.wall.is_empty() {
            "–".into()
        } else {
            fmt_duration(mean(&self.wall))
        }
    }
}

fn gather(runs: &Path) -> Result<Data> {
    let plan = read_plan(runs)?;
    let mut cells = Vec::new();
    for cell in &plan.cells {
        let dir = runs.join(&cell.id);
        let rows = read_evals(&dir)?;
        let done = cell.done(runs)?;
        let m = metrics::curve_metrics(&rows, &plan.metrics);
        cells.push(CellResult {
            cell: cell.clone(),
            rows,
            done,
            metrics: m,
        });
    }
    Ok(Data { plan, cells })
}

fn tables(d: &Data) -> Vec<Table> {
    let faults = &d.plan.faults;
    let arms = d.arms();
    let m = &d.plan.metrics;
    let arm_name = |a: &Arm| study::display_name(&a.algo).to_string();
    let mut out = Vec::new();

    // 1. Asymptotic performance.
    let mut header = vec![
        "algorithm".into(),
        "transfer".into(),
        "healthy (Stage 1)".into(),
    ];
    for f in faults {
        header.push(f.to_string());
        header.push(format!("{f} (study)"));
    }
    let rows = arms
        .iter()
        .map(|a| {
            let mut r = vec![
                arm_name(a),
                a.transfer.clone(),
                fmt_summary(&asymptotes(&d.normal(&a.algo)), 2),
            ];
            for f in faults {
                r.push(fmt_summary(&asymptotes(&d.stage3(a, f)), 2));
                r.push(opt(study::asymptote(&a.algo, f), |x| format!("{x:.1}")));
            }
            r
        })
        .collect();
    out.push(Table {
        name: "asymptote".into(),
        title: "Asymptotic performance after adaptation".into(),
        note: format!(
            "Mean greedy dense return over each run's final {} evaluations, then mean ± 95% \
             t-interval over seeds (number of seeds in brackets). The study's column: its \
             asymptotic return after adaptation.",
            m.asymptote_evals
        ),
        header,
        rows,
    });

    // 2. Convergence.
    let mut header = vec!["algorithm".into(), "transfer".into()];
    for f in faults {
        header.push(format!("{f} steps"));
        header.push(format!("{f} wall"));
        header.push(format!("{f} steps (study)"));
    }
    let mut conv_rows = Vec::new();
    for a in &arms {
        let mut r = vec![arm_name(a), a.transfer.clone()];
        for f in faults {
            let c = Converged::of(&d.stage3(a, f));
            r.push(c.steps_text());
            r.push(c.wall_text());
            r.push(opt(study::converge_steps(&a.algo, f), fmt_steps));
        }
        conv_rows.push(r);
    }
    out.push(Table {
        name: "convergence".into(),
        title: "Env steps and wall time to converge after the fault".into(),
        note: format!(
            "Convergence: the first evaluation that closes a window of {} evaluations whose \
             population variance of the eval return is below {} (return²), in env steps after \
             the fault. Mean over the seeds that converged (converged / seeds in brackets); \
             wall = training wall-clock time to that evaluation on this machine.",
            m.window, m.variance_threshold
        ),
        header,
        rows: conv_rows,
    });

    // 3. Execution time.
    let rows = d
        .plan
        .algos
        .iter()
        .map(|a| {
            let per: Vec<f64> = d
                .finished(|c| c.algo == *a)
                .iter()
                .filter_map(|c| c.done)
                .map(|dn| metrics::seconds_per_million(dn.wall_s, dn.env_steps))
                .collect();
            let s = summarize(&per);
            vec![
                study::display_name(a).to_string(),
                per.len().to_string(),
                fmt_duration(s.mean),
                if s.n > 1 {
                    fmt_duration(s.ci95)
                } else {
                    "–".into()
                },
                opt(study::seconds_per_million(a), fmt_duration),
            ]
        })
        .collect();
    out.push(Table {
        name: "time".into(),
        title: "Execution time per 1 M env steps".into(),
        note: "Training wall-clock seconds × 10⁶ / env steps of each finished run (evaluations \
               included), mean and 95% half-width over runs; one CPU core per run here when \
               `--jobs` equals the cores. The study: CFlowNets on an RTX A6000."
            .into(),
        header: vec![
            "algorithm".into(),
            "runs".into(),
            "ours per 1 M steps".into(),
            "± 95%".into(),
            "study".into(),
        ],
        rows,
    });

    // 4. Memory.
    let rows = d
        .plan
        .algos
        .iter()
        .map(|a| {
            let rss: Vec<f64> = d
                .finished(|c| c.algo == *a)
                .iter()
                .filter_map(|c| c.done.and_then(|dn| dn.peak_rss_mb))
                .collect();
            let max = rss.iter().copied().fold(f64::NAN, f64::max);
            vec![
                study::display_name(a).to_string(),
                rss.len().to_string(),
                if rss.is_empty() {
                    "–".into()
                } else {
                    format!("{:.0}", mean(&rss))
                },
                if rss.is_empty() {
                    "–".into()
                } else {
                    format!("{max:.0}")
                },
                opt(study::memory_mb(a), |x| {
                    format!("{:.1} GB (GPU)", x * 1024.0 * 1024.0 / 1e9)
                }),
            ]
        })
        .collect();
    out.push(Table {
        name: "memory".into(),
        title: "Memory: peak resident set per run (MiB)".into(),
        note: "Peak RSS (`VmHWM`) of the process that finished each run, which includes the \
               replay buffer; the study: GPU memory of its CFlowNets runs."
            .into(),
        header: vec![
            "algorithm".into(),
            "runs".into(),
            "mean".into(),
            "max".into(),
            "study".into(),
        ],
        rows,
    });

    // 5. Retention.
    let mut header = vec!["algorithm".into(), "transfer".into()];
    header.extend(faults.iter().cloned());
    let rows = arms
        .iter()
        .map(|a| {
            let normal = mean(&asymptotes(&d.normal(&a.algo)));
            let mut r = vec![arm_name(a), a.transfer.clone()];
            for f in faults {
                let fa = mean(&asymptotes(&d.stage3(a, f)));
                let x = metrics::retention(fa, normal);
                r.push(if x.is_finite() {
                    format!("{x:.0} %")
                } else {
                    "–".into()
                });
            }
            r
        })
        .collect();
    out.push(Table {
        name: "retention".into(),
        title: "Retention: fault asymptote ÷ healthy asymptote".into(),
        note: "Seed-averaged asymptote on the fault ÷ seed-averaged Stage-1 asymptote, × 100. \
               Returns are costs (negative): 100 % is healthy performance, above 100 % the fault \
               costs return. The study's healthy asymptotes are not among the figures we have \
               (peers.md), so it has no column here."
            .into(),
        header,
        rows,
    });

    // 6. CFlowNets transfer comparison.
    let cfn_arms: Vec<&Arm> = arms.iter().filter(|a| a.algo == "cfn").collect();
    if !cfn_arms.is_empty() {
        let mut rows = Vec::new();
        for f in faults {
            for a in &cfn_arms {
                let cells = d.stage3(a, f);
                rows.push(vec![
                    f.clone(),
                    a.transfer.clone(),
                    fmt_summary(&asymptotes(&cells), 2),
                    Converged::of(&cells).steps_text(),
                    opt(study::asymptote("cfn", f), |x| format!("{x:.1}")),
                ]);
            }
        }
        out.push(Table {
            name: "cfn_transfer".into(),
            title: "CFlowNets: what is transferred".into(),
            note: "`params`: the Stage-1 networks; `params+buffer`: also the Stage-1 replay; \
                   `none`: from scratch. Same metrics as above."
                .into(),
            header: vec![
                "fault".into(),
                "transfer".into(),
                "asymptote".into(),
                "converged at".into(),
                "study (CFlowNets)".into(),
            ],
            rows,
        });
    }
    out
}

fn runs_table(d: &Data) -> Table {
    let rows = d
        .cells
        .iter()
        .map(|c| {
            let dn = c.done;
            vec![
                c.cell.id.clone(),
                c.cell.stage.to_string(),
                c.cell.algo.clone(),
                c.cell.seed.to_string(),
                c.cell.env.clone(),
                c.cell.transfer.clone().unwrap_or_default(),
                c.cell.steps.to_string(),
                dn.is_some().to_string(),
                c.rows.len().to_string(),
                format!("{}", c.metrics.asymptote),
                c.metrics
                    .converged_step
                    .map_or(String::new(), |s| s.to_string()),
                c.metrics
                    .converged_wall_s
                    .map_or(String::new(), |s| format!("{s:.1}")),
                dn.map_or(String::new(), |d| format!("{:.1}", d.wall_s)),
                dn.and_then(|d| d.peak_rss_mb)
                    .map_or(String::new(), |m| format!("{m:.1}")),
            ]
        })
        .collect();
    Table {
        name: "runs".into(),
        title: "Runs".into(),
        note: String::new(),
        header: [
            "id",
            "stage",
            "algo",
            "seed",
            "env",
            "transfer",
            "steps",
            "finished",
            "evals",
            "asymptote",
            "converged_step",
            "converged_wall_s",
            "wall_s",
            "peak_rss_mb",
        ]
        .map(String::from)
        .to_vec(),
        rows,
    }
}

fn figures(d: &Data, out: &Path) -> Result<Vec<(PathBuf, String)>> {
    let mut written = Vec::new();
    let arms = d.arms();
    let y_label = "greedy dense return (mean, 95% CI over seeds)".to_string();
    // Learning curves: Stage 1, then per fault.
    let curves: Vec<Curve> = d
        .plan
        .algos
        .iter()
        .filter_map(|a| mean_curve(study::display_name(a).into(), &d.normal(a)))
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
                    format!("{} {}", study::display_name(&a.algo), a.transfer),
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
                format!("{} {}", study::display_name(&a.algo), a.transfer),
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
    let cfn: Vec<&Arm> = arms.iter().filter(|a| a.algo == "cfn").collect();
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

/// Writes the report of the sweep in `runs` into `out`.
pub fn write(runs: &Path, out: &Path) -> Result<Written> {
    let d = gather(runs)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut files = Vec::new();
    let tables = tables(&d);
    let finished = d.cells.iter().filter(|c| c.done.is_some()).count();
    let mut md = format!(
        "# Sweep `{}`: report\n\n{} of {} cells finished ({} seeds: {:?}). Generated by \
         faultflow {} from `{}`. Metrics are defined in `host/src/metrics.rs`.\n\n",
        d.plan.name,
        finished,
        d.cells.len(),
        d.plan.seeds.len(),
        d.plan.seeds,
        env!("CARGO_PKG_VERSION"),
        runs.display()
    );
    let unfinished: Vec<&str> = d
        .cells
        .iter()
        .filter(|c| c.done.is_none())
        .map(|c| c.cell.id.as_str())
        .collect();
    if !unfinished.is_empty() {
        let _ = writeln!(
            md,
            "Unfinished cells (left out of every table): {}.\n",
            unfinished.join(", ")
        );
    }
    for t in &tables {
        md.push_str(&t.markdown());
        let p = out.join(format!("{}.csv", t.name));
        crate::atomic::write(&p, t.csv().as_bytes())?;
        files.push(p);
    }
    let runs_t = runs_table(&d);
    let p = out.join("runs.csv");
    crate::atomic::write(&p, runs_t.csv().as_bytes())?;
    files.push(p);
    let figs = figures(&d, out)?;
    md.push_str("## Figures\n\n");
    for (p, caption) in &figs {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default();
        let _ = writeln!(md, "{caption}:\n\n![{caption}]({name})\n");
        files.push(p.clone());
    }
    let p = out.join("report.md");
    crate::atomic::write(&p, md.as_bytes())?;
    files.push(p.clone());
    Ok(Written {
        markdown: p,
        files,
        finished: (finished, d.cells.len()),
    })
}

/// The sweep folder `faultflow report` uses without an argument: the `runs/*` folder whose
/// `sweep.json` is newest.
pub fn latest_sweep(root: &Path) -> Result<PathBuf> {
    let mut best: Option<(std::time::SystemTime, PathBuf)> = None;
    let entries = std::fs::read_dir(root)
        .with_context(|| format!("no sweep to report: cannot read {}", root.display()))?;
    for e in entries.flatten() {
        let p = e.path().join("sweep.json");
        if let Ok(t) = std::fs::metadata(&p).and_then(|m| m.modified())
            && best.as_ref().is_none_or(|(bt, _)| t > *bt)
        {
            best = Some((t, e.path()));
        }
    }
    best.map(|b| b.1).with_context(|| {
        format!(
            "no sweep to report: no {}/*/sweep.json (run `faultflow sweep FILE` first or name RUNS_DIR)",
            root.display()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats() {
        assert_eq!(fmt_summary(&[], 2), "–");
        assert_eq!(fmt_summary(&[-4.0], 1), "-4.0 (1)");
        assert_eq!(fmt_steps(1.2e6), "1.20 M");
        assert_eq!(fmt_steps(45000.0), "45.0 k");
        assert_eq!(fmt_duration(20340.0), "5h39");
        let t = Table {
            name: "t".into(),
            title: "T".into(),
            note: "n".into(),
            header: vec!["a".into(), "b".into()],
            rows: vec![vec!["1, 2".into(), "x".into()]],
        };
        assert_eq!(t.csv(), "a,b\n\"1, 2\",x\n");
        assert!(t.markdown().contains("| 1, 2 | x |"));
    }
}
