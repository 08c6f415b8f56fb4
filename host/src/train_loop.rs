//! What every training loop shares, the CFlowNet's ([`crate::cfn`]) and the baselines'
//! ([`crate::rl`]) alike: the algorithm names, the Stage-3 transfers, the evaluation
//! protocol and recording its evaluations in the run folder, the progress bar and the summary
//! of a finished run.

use crate::eval::{Policy, evaluate, evaluate_from};
use crate::run::dir::{ClockAt, EvalRow, FinalEval, RunDir};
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
    /// The networks and the Stage-1 replay buffer (CFlowNets, TD3, DDPG, SAC; PPO keeps none).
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

/// Stage 3's evaluation protocol, the same for every algorithm (`faultflow adapt`'s
/// defaults): the greedy policy at step 0 (before any update, on the faulted arm), then every
/// [`STAGE3_EVAL_EVERY`] env steps on [`STAGE3_EVAL_EPISODES`] fixed episodes, and at the end
/// on [`FINAL_EVAL_EPISODES`] fresh ones, all from the evaluation stream of
/// [`crate::eval::EVAL_SEED`].
pub const STAGE3_EVAL_EVERY: u64 = 1000;

/// Episodes per periodic Stage-3 evaluation (see [`STAGE3_EVAL_EVERY`]).
pub const STAGE3_EVAL_EPISODES: usize = 20;

/// Fresh episodes of the evaluation at the end of a Stage-3 run (see [`STAGE3_EVAL_EVERY`]).
pub const FINAL_EVAL_EPISODES: usize = 100;

/// How a run evaluates (the `--eval-*` and `--final-episodes` flags).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EvalProtocol {
    /// Evaluate every this many env steps.
    pub every: u64,
    /// Fixed episodes per evaluation.
    pub episodes: usize,
    /// Seed of the evaluation stream.
    pub seed: u64,
    /// Fresh episodes at the end (0: none).
    pub final_episodes: usize,
}

impl EvalProtocol {
    /// Stage 3's protocol (see [`STAGE3_EVAL_EVERY`]).
    pub const STAGE3: EvalProtocol = EvalProtocol {
        every: STAGE3_EVAL_EVERY,
        episodes: STAGE3_EVAL_EPISODES,
        seed: crate::eval::EVAL_SEED,
        final_episodes: FINAL_EVAL_EPISODES,
    };
}

/// Refuses a `--stop-at-return` that no evaluation could meet or that is meaningless.
pub fn check_stop_at(target: Option<f64>) -> Result<()> {
    match target {
        Some(t) if !t.is_finite() => {
            anyhow::bail!("--stop-at-return must be a finite return, not {t}")
        }
        _ => Ok(()),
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
    let (t0, cpu0) = (std::time::Instant::now(), crate::usage::process_cpu_s());
    let e = evaluate(policy, env, episodes, seed)?;
    let cpu = crate::usage::process_cpu_s().zip(cpu0).map(|(b, a)| b - a);
    run.charge_eval(t0.elapsed().as_secs_f64(), cpu);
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

/// The evaluation at the end of a run: `policy` on `episodes` fresh episodes of `env`, the
/// ones of the evaluation stream of `seed` right after the `fixed` episodes every periodic
/// evaluation sees, written to `final_eval.json` (nothing when `episodes` is 0).
pub fn record_final(
    run: &RunDir,
    policy: &mut dyn Policy,
    env: &EnvConfig,
    fixed: usize,
    episodes: usize,
    seed: u64,
    env_steps: u64,
) -> Result<Option<FinalEval>> {
    if episodes == 0 {
        return Ok(None);
    }
    let e = evaluate_from(policy, env, fixed, episodes, seed)?;
    let f = FinalEval {
        env_steps,
        seed,
        first_episode: fixed,
        episodes,
        return_mean: e.ret.mean,
        return_std: e.ret.std,
        return_ci95: e.ret.ci95.is_finite().then_some(e.ret.ci95),
        distance_mean: e.distance.mean,
        returns: e.returns,
        final_distances: e.final_distances,
    };
    run.write_final_eval(&f)?;
    Ok(Some(f))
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
    /// The evaluation on fresh episodes at the end (`final_eval.json`), if the run has one.
    pub final_eval: Option<FinalEval>,
    /// The training clock (evaluations off it) at each evaluation this process made.
    pub clock: Vec<ClockAt>,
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
            final_eval: None,
            clock: run.clock().at_evals.clone(),
        }
    }

    /// The summary with the run's final evaluation.
    pub fn with_final(self, final_eval: Option<FinalEval>) -> Self {
        Self { final_eval, ..self }
    }

    /// Prints every evaluation and where the run and its model are.
    pub fn print(&self) {
        for r in &self.evals {
            println!(
                "{:>9} env steps  return {:>8.3} ± {:.3}  distance {:.4} m  ({:.0} s)",
                r.env_steps, r.return_mean, r.return_std, r.distance_mean, r.wall_s
            );
        }
        if let Some(f) = &self.final_eval {
            println!(
                "final: {} fresh episodes  return {:>8.3} ± {:.3}  distance {:.4} m",
                f.episodes, f.return_mean, f.return_std, f.distance_mean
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
