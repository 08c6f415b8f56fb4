//! `faultflow demo`: the study's pipeline end to end on built-in defaults — Stage 1 on the
//! healthy arm (the `device-log` preset unless `--preset` says otherwise), then for each of
//! the four faults Stage 3 with `params+buffer`, a table and a PNG of the learning curves.

use super::cli::{CfnArgs, Common, config};
use super::train::{RunOptions, Transfer, train};
use crate::plot::{Chart, Curve, write_png};
use crate::run::EvalRow;
use anyhow::Result;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

/// The study's CFlowNet asymptotic returns after adaptation (peers.md, from its text).
pub const STUDY_CFN: [(&str, f64); 4] = [
    ("rom", -4.6),
    ("damping", -4.9),
    ("actuator", -6.8),
    ("structural", -3.9),
];

/// Demo settings.
#[derive(Clone, Debug)]
pub struct Demo {
    /// Output folder (one run folder per stage and fault inside).
    pub out: PathBuf,
    /// Seed.
    pub seed: u64,
    /// Stage 1 env steps.
    pub stage1_steps: u64,
    /// Stage 3 env steps per fault.
    pub adapt_steps: u64,
    /// Evaluate every this many steps.
    pub eval_every: u64,
    /// Faults to adapt to.
    pub faults: Vec<String>,
    /// CFlowNet hyperparameters (`device-log` preset unless overridden).
    pub cfn: CfnArgs,
    /// No progress bars.
    pub quiet: bool,
}

/// One row of the demo table.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// Fault.
    pub fault: String,
    /// Stage 1 policy on the healthy arm (last eval).
    pub pre_fault: f64,
    /// Stage 1 policy on the faulty arm, before adaptation.
    pub after_fault: f64,
    /// After adaptation (mean of the last two evaluations).
    pub after_adaptation: f64,
    /// Final fingertip distance after adaptation (m).
    pub distance: f64,
    /// Env steps of adaptation.
    pub env_steps: u64,
    /// First evaluation within 1 of the final return (env steps).
    pub plateau_steps: u64,
    /// Wall seconds of adaptation.
    pub wall_s: f64,
    /// The study's CFlowNet figure.
    pub study: Option<f64>,
}

fn tail_mean(rows: &[EvalRow], n: usize) -> f64 {
    let k = rows.len().min(n).max(1);
    rows.iter()
        .rev()
        .take(k)
        .map(|r| r.return_mean)
        .sum::<f64>()
        / k as f64
}

fn curve(label: &str, rows: &[EvalRow], offset: f64) -> Curve {
    Curve {
        label: label.into(),
        points: rows
            .iter()
            .map(|r| (offset + r.env_steps as f64, r.return_mean))
            .collect(),
        band: rows
            .iter()
            .map(|r| {
                (
                    offset + r.env_steps as f64,
                    r.return_mean - r.return_std,
                    r.return_mean + r.return_std,
                )
            })
            .collect(),
    }
}

/// Runs the demo, prints the table, writes `demo.json`, `demo.csv` and `demo.png`.
pub fn run(d: &Demo) -> Result<Vec<Row>> {
    let t0 = Instant::now();
    let common = |env: &str, steps: u64| Common {
        env: env.into(),
        seed: d.seed,
        steps: Some(steps),
        eval_every: Some(d.eval_every),
        eval_episodes: None,
        eval_seed: None,
    };
    let stage1_dir = d.out.join("stage1-normal");
    let s1cfg = config(
        &common("normal", d.stage1_steps),
        &d.cfn,
        Transfer::None,
        None,
    )?;
    if !d.quiet {
        eprintln!(
            "Stage 1: {} env steps on the healthy arm -> {}",
            d.stage1_steps,
            stage1_dir.display()
        );
    }
    let opts = |out: PathBuf| RunOptions {
        out,
        resume: true,
        quiet: d.quiet,
        retrieval: d.cfn.retrieval.clone(),
    };
    let s1 = train(&s1cfg, &opts(stage1_dir.clone()))?;
    let pre = tail_mean(&s1.evals, 1);
    let mut rows = Vec::new();
    let mut chart = Chart {
        title: "faultflow demo: CFlowNet, healthy arm, then each fault (params+buffer)".into(),
        x_label: "env steps".into(),
        y_label: "greedy dense return (10 episodes, mean ± sd)".into(),
        curves: vec![curve("stage 1: normal", &s1.evals, 0.0)],
        markers: vec![(d.stage1_steps as f64, "fault".into())],
    };
    for fault in &d.faults {
        let dir = d.out.join(format!("stage3-{fault}"));
        if !d.quiet {
            eprintln!(
                "Stage 3: {fault}, {} env steps -> {}",
                d.adapt_steps,
                dir.display()
            );
        }
        let cfg = config(
            &common(fault, d.adapt_steps),
            &d.cfn,
            Transfer::ParamsBuffer,
            Some(stage1_dir.display().to_string()),
        )?;
        let s = train(&cfg, &opts(dir))?;
        let after = tail_mean(&s.evals, 2);
        let first = s.evals.first().map_or(f64::NAN, |r| r.return_mean);
        let plateau = s
            .evals
            .iter()
            .find(|r| r.return_mean >= after - 1.0)
            .map_or(s.env_steps, |r| r.env_steps);
        rows.push(Row {
            fault: fault.clone(),
            pre_fault: pre,
            after_fault: first,
            after_adaptation: after,
            distance: s.evals.last().map_or(f64::NAN, |r| r.distance_mean),
            env_steps: s.env_steps,
            plateau_steps: plateau,
            wall_s: s.wall_s,
            study: STUDY_CFN.iter().find(|(f, _)| f == fault).map(|(_, v)| *v),
        });
        chart.curves.push(curve(
            &format!("stage 3: {fault}"),
            &s.evals,
            d.stage1_steps as f64,
        ));
    }
    println!(
        "| fault | pre-fault | after fault | after adaptation | final distance (m) | env steps | plateau at | wall (s) | study CFN |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in &rows {
        println!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.3} | {} | {} | {:.0} | {} |",
            r.fault,
            r.pre_fault,
            r.after_fault,
            r.after_adaptation,
            r.distance,
            r.env_steps,
            r.plateau_steps,
            r.wall_s,
            r.study.map_or("—".into(), |v| format!("{v:.1}"))
        );
    }
    let adapted = rows
        .iter()
        .filter(|r| r.after_adaptation > r.after_fault)
        .count();
    println!(
        "adapted (return after adaptation > right after the fault): {adapted} of {}; total {:.0} s",
        rows.len(),
        t0.elapsed().as_secs_f64()
    );
    crate::atomic::write_json(&d.out.join("demo.json"), &rows)?;
    let mut csv = String::from(
        "fault,pre_fault,after_fault,after_adaptation,distance,env_steps,plateau_steps,wall_s,study\n",
    );
    for r in &rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            r.fault,
            r.pre_fault,
            r.after_fault,
            r.after_adaptation,
            r.distance,
            r.env_steps,
            r.plateau_steps,
            r.wall_s,
            r.study.map_or(String::new(), |v| v.to_string())
        ));
    }
    crate::atomic::write(&d.out.join("demo.csv"), csv.as_bytes())?;
    write_png(&chart, &d.out.join("demo.png"), (1100, 650))?;
    println!("wrote {}", d.out.join("demo.png").display());
    Ok(rows)
}
