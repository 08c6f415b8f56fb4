//! The report's tables: the study's comparisons per fault and transfer, and one row per cell.

use super::data::{
    Arm, Converged, Data, asymptotes, fmt_duration, fmt_steps, fmt_summary, mean, opt,
};
use super::study;
use crate::metrics;
use crate::stats::summarize;
use crate::train_loop::Algo;
use std::fmt::Write as _;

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
    pub(super) fn markdown(&self) -> String {
        let mut s = format!("## {}\n\n{}\n\n", self.title, self.note);
        let _ = writeln!(s, "| {} |", self.header.join(" | "));
        let _ = writeln!(s, "|{}", "---|".repeat(self.header.len()));
        for r in &self.rows {
            let _ = writeln!(s, "| {} |", r.join(" | "));
        }
        s.push('\n');
        s
    }

    pub(super) fn csv(&self) -> String {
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

pub(super) fn tables(d: &Data) -> Vec<Table> {
    let faults = &d.plan.faults;
    let arms = d.arms();
    let m = &d.plan.metrics;
    let arm_name = |a: &Arm| study::display_name(a.algo).to_string();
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
                fmt_summary(&asymptotes(&d.normal(a.algo)), 2),
            ];
            for f in faults {
                r.push(fmt_summary(&asymptotes(&d.stage3(a, f)), 2));
                r.push(opt(study::asymptote(a.algo, f), |x| format!("{x:.1}")));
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
            r.push(opt(study::converge_steps(a.algo, f), fmt_steps));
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
        .map(|&a| {
            let per: Vec<f64> = d
                .finished(|c| c.algo == a)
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
        .map(|&a| {
            let rss: Vec<f64> = d
                .finished(|c| c.algo == a)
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
            let normal = mean(&asymptotes(&d.normal(a.algo)));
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
    let cfn_arms: Vec<&Arm> = arms.iter().filter(|a| a.algo == Algo::Cfn).collect();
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
                    opt(study::asymptote(Algo::Cfn, f), |x| format!("{x:.1}")),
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

pub(super) fn runs_table(d: &Data) -> Table {
    let rows = d
        .cells
        .iter()
        .map(|c| {
            let dn = c.done;
            vec![
                c.cell.id.clone(),
                c.cell.stage.to_string(),
                c.cell.algo.name().to_string(),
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
