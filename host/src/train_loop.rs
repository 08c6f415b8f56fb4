//! What every training loop shares, the CFlowNet's ([`crate::cfn`]) and the baselines'
//! ([`crate::rl`]) alike: the algorithm names, the Stage-3 transfers, recording a greedy
//! evaluation in the run folder, the progress bar and the summary of a finished run.

use crate::eval::{Policy, evaluate};
use crate::run::{EvalRow, RunDir};
use anyhow::Result;
use faultflow_core::env::EnvConfig;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `--algo`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// CFlowNets (the cfn module).
    Cfn,
    /// TD3 (Fujimoto et al. 2018).
    Td3,
    /// DDPG, "our DDPG" of Fujimoto et al. 2018.
    Ddpg,
    /// SAC (Haarnoja et al. 2018).
    Sac,
    /// PPO (Schulman et al. 2017), as Stable-Baselines3 runs it.
    Ppo,
}

impl Algo {
    /// The lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Cfn => "cfn",
            Algo::Td3 => "td3",
            Algo::Ddpg => "ddpg",
            Algo::Sac => "sac",
            Algo::Ppo => "ppo",
        }
    }

    /// An algorithm by name (any case), as `--algo` reads it.
    pub fn parse(a: &str) -> Result<Algo> {
        <Algo as clap::ValueEnum>::from_str(a, true)
            .map_err(|_| anyhow::anyhow!("unknown algo {a:?} (one of cfn, td3, ddpg, sac, ppo)"))
    }

    /// Whether the algorithm keeps a replay buffer that `--transfer params+buffer` carries
    /// over (PPO is on-policy and keeps none).
    pub fn has_buffer(self) -> bool {
        self != Algo::Ppo
    }
}

/// `--transfer` of `adapt`: what a Stage-3 run takes over from its Stage-1 run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
pub enum Transfer {
    /// Fresh networks on the faulted env (the from-scratch reference).
    #[value(name = "none")]
    #[serde(rename = "none")]
    None,
    /// The Stage-1 networks (and PPO's observation statistics); fresh optimisers, empty buffer.
    #[value(name = "params")]
    #[serde(rename = "params")]
    Params,
    /// The networks and the Stage-1 replay buffer (off-policy only).
    #[value(name = "params+buffer")]
    #[serde(rename = "params+buffer")]
    ParamsBuffer,
}

impl Transfer {
    /// A transfer by the name `--transfer` takes (`none`, `params`, `params+buffer`).
    pub fn parse(name: &str) -> Option<Transfer> {
        <Transfer as clap::ValueEnum>::from_str(name, false).ok()
    }

    /// The names `--transfer` takes, in `--help` order.
    pub fn names() -> Vec<String> {
        <Transfer as clap::ValueEnum>::value_variants()
            .iter()
            .filter_map(clap::ValueEnum::to_possible_value)
            .map(|v| v.get_name().to_string())
            .collect()
    }
}

/// Evaluates `policy` greedily on `episodes` episodes of `env` from `seed` (the same episodes
/// at every evaluation of a run), records the row after `env_steps` env steps in `run` (its
/// wall clock read when the evaluation is done) and returns it.
pub fn record_eval(
    run: &mut RunDir,
    policy: &mut dyn Policy,
    env: &EnvConfig,
    episodes: usize,
    seed: u64,
    env_steps: u64,
) -> Result<EvalRow> {
    let e = evaluate(policy, env, episodes, seed)?;
    let row = EvalRow {
        env_steps,
        wall_s: run.wall_s(),
        return_mean: e.ret.mean,
        return_std: e.ret.std,
        distance_mean: e.distance.mean,
    };
    run.push_eval(row)?;
    Ok(row)
}

/// A progress bar on stderr (position, rate, the last evaluation), or nothing with `--quiet`.
pub struct Progress {
    bar: indicatif::ProgressBar,
    quiet: bool,
}

impl Progress {
    /// A bar over `total` env steps, hidden when `quiet`.
    pub fn new(total: u64, quiet: bool) -> Self {
        Self::counting(total, "env steps", quiet)
    }

    /// A bar over `total` of `unit` (e.g. "cells"), hidden when `quiet`.
    pub fn counting(total: u64, unit: &str, quiet: bool) -> Self {
        let bar = if quiet {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new(total)
        };
        let template = format!(
            "{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit}  {{per_sec}}  eta {{eta}}  {{msg}}"
        );
        if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
            bar.set_style(style.progress_chars("=> "));
        }
        Self { bar, quiet }
    }

    /// Sets the position and, when given, shows the last evaluation.
    pub fn set(&self, pos: u64, last: Option<&EvalRow>) {
        self.bar.set_position(pos);
        if let Some(r) = last {
            self.bar.set_message(format!(
                "last eval return {:.2}, distance {:.3} m",
                r.return_mean, r.distance_mean
            ));
        }
    }

    /// Advances by one.
    pub fn inc(&self) {
        self.bar.inc(1);
    }

    /// The position.
    pub fn position(&self) -> u64 {
        self.bar.position()
    }

    /// Prints a line on stderr (above the bar on a terminal); nothing with `--quiet`.
    pub fn line(&self, line: &str) {
        match (self.quiet, self.bar.is_hidden()) {
            (true, _) => {}
            (false, true) => eprintln!("{line}"),
            (false, false) => self.bar.println(line),
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Summary of a finished run (`faultflow train`/`adapt`).
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// Run folder.
    pub dir: PathBuf,
    /// Evaluations.
    pub evals: Vec<EvalRow>,
    /// Env steps trained.
    pub env_steps: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Wall-clock seconds of training (across resumes).
    pub wall_s: f64,
    /// Exported model.
    pub model: PathBuf,
}

impl RunSummary {
    /// A summary of the run in `run` after `env_steps` env steps and `updates` updates.
    pub fn of(run: &RunDir, env_steps: u64, updates: u64, model: PathBuf) -> Self {
        Self {
            dir: run.path().to_path_buf(),
            evals: run.rows().to_vec(),
            env_steps,
            updates,
            wall_s: run.wall_s(),
            model,
        }
    }

    /// Prints every evaluation and where the run and its model are.
    pub fn print(&self) {
        for r in &self.evals {
            println!(
                "{:>9} env steps  return {:>8.3} ± {:.3}  distance {:.4} m  ({:.0} s)",
                r.env_steps, r.return_mean, r.return_std, r.distance_mean, r.wall_s
            );
        }
        println!(
            "run {} done: {} env steps, {} updates, {:.1} s; model {}",
            self.dir.display(),
            self.env_steps,
            self.updates,
            self.wall_s,
            self.model.display()
        );
    }
}
