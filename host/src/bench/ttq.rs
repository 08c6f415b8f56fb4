//! `faultflow bench ttq`: time to quality — how long a user waits, training from scratch on
//! the healthy arm, until the greedy policy's mean return over fixed episodes reaches a
//! target, for each algorithm at its preset, against Stable-Baselines3 SAC and TD3 on
//! gymnasium's Reacher-v5 (`tools/peers/sb3_ttq.py`) run in the same invocation.
//!
//! The protocol is the same on both sides: an evaluation of the same `eval_episodes`
//! episodes every `eval_every` env steps, off the training clock (wall and CPU), the v2
//! (study's) return, the run stopping at the last target. Both sides may use every core.

use super::sim::speed_probe;
use crate::cfn::cli::{self as cfn_cli, CfnArgs, Common};
use crate::cfn::train::{RunOptions, train as cfn_train};
use crate::env_name::RewardArg;
use crate::rl::{self, HyperArgs, RunSpec};
use crate::run::dir::ClockAt;
use crate::train_loop::{Algo, RunSummary, Transfer};
use crate::usage::{CpuSample, process_cpu_s};
use anyhow::{Context, Result, bail};
use clap::Parser;
use serde::Serialize;
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

/// The peer script, embedded so the bench runs from any folder.
const PEER_SCRIPT: &str = include_str!("../../../tools/peers/sb3_ttq.py");

/// SB3 SAC's time to −6.0 recorded in `../shared/reference/peers.md` (30k env steps,
/// 307.7 s, 100 episodes every 5k steps, idle machine): the yardstick when this run cannot
/// measure the peers itself.
pub const PEERS_MD_SB3_SAC_TO_MINUS6: (u64, f64) = (30_000, 307.7);

/// Each algorithm's preset here: the flags of `faultflow train` that reached the targets
/// soonest in wall time on this machine (`docs/speed.md` has the runs that chose them).
pub fn preset(algo: Algo) -> &'static str {
    match algo {
        // The log-flow form (docs/results/cfn, experiments/faults.toml) with half its
        // minibatch, which learns as much per update at half the cost, a Polyak average the
        // evaluations read, and H 32 at twice the learning rate: about as many env steps to
        // −6.0 as H 64 (docs/speed.md, three seeds each) at under half the cost per update.
        // Its greedy policy takes the argmax of 4,096 candidates (the study evaluates with
        // 10,000), off the clock like every evaluation: the same training reads as −6.0 at
        // 64k env steps where 256 candidates read it at 78k. Updates start after the first
        // episode instead of the 20th: −6.0 at 52k / 60k / 62k env steps on seeds 0 / 1 / 2,
        // against 64k / 90k / 56k (docs/speed.md, fourth round).
        Algo::Cfn => {
            "--log-flow --residual --time-feature --observed-parent --update-every 1 \
             --step-beta 30 --terminal-reward exp:30 --hidden 32 --flow-lr 2e-3 \
             --batch-episodes 8 --ema 0.99 --eval-candidates 4096 --warmup-episodes 1"
        }
        // 64-64 networks at Stable-Baselines3's learning rates (SAC 3e-4, TD3 1e-3; ours
        // default to the TD3 paper's 3e-4 and 1e-4 for SAC).
        Algo::Td3 => "--hidden 64,64 --lr 1e-3",
        Algo::Sac => "--hidden 64,64 --lr 3e-4",
        Algo::Ddpg => "--hidden 64,64",
        Algo::Ppo => "",
    }
}

/// Env-step budget when `--max-steps` is not given: PPO needs about ten times the samples.
pub fn default_max_steps(algo: Algo) -> u64 {
    match algo {
        Algo::Ppo => 1_000_000,
        _ => 100_000,
    }
}

/// Options of `bench ttq`, and its flags (the field docs are their `--help`).
#[derive(Clone, Debug, clap::Args)]
pub struct TtqBench {
    /// Our algorithms.
    #[arg(long, value_delimiter = ',', default_value = "cfn,td3,sac,ddpg,ppo")]
    pub algos: Vec<Algo>,
    /// Mean returns to time (the v2, study's, return).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "-6,-5"
    )]
    pub targets: Vec<f64>,
    /// Evaluate every this many env steps (both sides).
    #[arg(long, default_value_t = 2000)]
    pub eval_every: u64,
    /// Fixed episodes per evaluation (both sides).
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: usize,
    /// Seed of our evaluation episodes.
    #[arg(long, default_value_t = crate::eval::EVAL_SEED)]
    pub eval_seed: u64,
    /// Seed of training (both sides).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Env-step budget of each of ours (default: 100,000; PPO 1,000,000).
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Replace an algorithm's preset flags, e.g. --args "cfn=--log-flow --hidden 32"
    /// (repeatable; the presets: docs/speed.md).
    #[arg(long = "args", value_name = "ALGO=FLAGS", value_parser = parse_algo_flags)]
    pub args: Vec<(Algo, String)>,
    /// Peers to run (sac, td3; "none": skip them).
    #[arg(long, value_delimiter = ',', default_value = "sac,td3")]
    pub peers: Vec<String>,
    /// Python with the peers' packages: `pip install -r tools/peers/requirements.txt`
    /// (stable-baselines3, torch, gymnasium[mujoco], mujoco; else $FAULTFLOW_PYTHON, else
    /// python3).
    #[arg(long, default_value_t = default_python(), hide_default_value = true)]
    pub python: String,
    /// Env-step budget of each peer.
    #[arg(long, default_value_t = 60_000)]
    pub peer_max_steps: u64,
    /// Keep our run folders here (default: a temporary folder, removed afterwards).
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

/// `--python`'s default: `$FAULTFLOW_PYTHON`, else `python3`.
fn default_python() -> String {
    std::env::var("FAULTFLOW_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// `--args ALGO=FLAGS`.
fn parse_algo_flags(s: &str) -> Result<(Algo, String)> {
    let (a, f) = s
        .split_once('=')
        .ok_or_else(|| anyhow::anyhow!("expected ALGO=FLAGS, got {s:?}"))?;
    Ok((Algo::parse(a.trim())?, f.trim().to_string()))
}

/// When one run first reached one target.
#[derive(Clone, Debug, Serialize)]
pub struct Reached {
    /// The mean return aimed at.
    pub target: f64,
    /// Env steps of training at the first evaluation at or above it (`None`: never).
    pub env_steps: Option<u64>,
    /// Training wall seconds by then (evaluations excluded).
    pub train_wall_s: Option<f64>,
    /// Training CPU seconds of the whole process by then (evaluations excluded).
    pub train_cpu_s: Option<f64>,
}

/// One algorithm's run.
#[derive(Clone, Debug, Serialize)]
pub struct RunTtq {
    /// `cfn`, `td3`, …, or `sb3 sac`, `sb3 td3`.
    pub who: String,
    /// The flags (ours) or settings (peers) it ran with.
    pub settings: String,
    /// Per target.
    pub reached: Vec<Reached>,
    /// Best evaluation's mean return.
    pub best_return: f64,
    /// Env steps trained.
    pub env_steps: u64,
    /// Training wall seconds in all (evaluations excluded).
    pub train_wall_s: f64,
    /// Training env steps per wall second.
    pub env_steps_per_s: f64,
    /// Busy fraction of all cores during the run (this process included).
    pub cpu_busy_fraction: Option<f64>,
    /// Cores' worth of CPU other processes used meanwhile (all-core busy time minus the
    /// measured process's own CPU, per wall second).
    pub other_processes_cores: Option<f64>,
    /// The machine's speed just before and just after the run ([`speed_probe`], million
    /// env steps/s): a ratio between two runs is only as good as these agree.
    pub speed_probe: Option<[f64; 2]>,
    /// Every evaluation: env steps, training wall seconds, mean return.
    pub curve: Vec<(u64, f64, f64)>,
}

impl RunTtq {
    /// A run of `env_steps` from its clock and mean returns at each evaluation (the training
    /// time from the last one; no load figures).
    fn from_curve(
        who: &str,
        settings: String,
        targets: &[f64],
        clock: &[ClockAt],
        returns: &[f64],
        env_steps: u64,
    ) -> Self {
        let train_wall_s = clock.last().map_or(0.0, |c| c.train_wall_s);
        RunTtq {
            who: who.into(),
            settings,
            reached: reached(targets, clock, returns),
            best_return: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            env_steps,
            train_wall_s,
            env_steps_per_s: env_steps as f64 / train_wall_s.max(1e-9),
            cpu_busy_fraction: None,
            other_processes_cores: None,
            speed_probe: None,
            curve: clock
                .iter()
                .zip(returns)
                .map(|(c, r)| (c.env_steps, c.train_wall_s, *r))
                .collect(),
        }
    }
}

/// A ratio of waits: how many times sooner `ours` reached `target` than `peer`.
#[derive(Clone, Debug, Serialize)]
pub struct Ratio {
    /// Our algorithm.
    pub ours: String,
    /// The peer.
    pub peer: String,
    /// Target return.
    pub target: f64,
    /// Peer wall seconds / ours (`None` when either never reached it).
    pub wall_ratio: Option<f64>,
    /// Peer env steps / ours.
    pub env_steps_ratio: Option<f64>,
    /// Peer CPU seconds / ours.
    pub cpu_ratio: Option<f64>,
    /// When only ours reached the target: the peer's whole training wall time / ours, a
    /// lower bound on `wall_ratio`.
    pub wall_ratio_at_least: Option<f64>,
    /// `measured` (this run) or `peers.md` (the recorded yardstick).
    pub peer_source: String,
}

/// `bench ttq`'s report.
#[derive(Clone, Debug, Serialize)]
pub struct TtqReport {
    /// Targets timed.
    pub targets: Vec<f64>,
    /// Evaluation interval (env steps).
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Evaluation seed (ours; the peers use gymnasium seeds from 100,000).
    pub eval_seed: u64,
    /// Training seed.
    pub seed: u64,
    /// Cores on this machine (both sides may use all).
    pub cores: usize,
    /// Our runs.
    pub ours: Vec<RunTtq>,
    /// The peers' runs.
    pub peers: Vec<RunTtq>,
    /// Why peers were not measured, if they were not.
    pub peers_skipped: Option<String>,
    /// Ours vs the peers.
    pub ratios: Vec<Ratio>,
}

/// `faultflow train`'s hyperparameter flags, parsed from a preset string.
#[derive(Parser)]
#[command(no_binary_name = true)]
struct PresetFlags {
    #[command(flatten)]
    hyper: HyperArgs,
    #[command(flatten)]
    cfn: CfnArgs,
}

fn parse_flags(algo: Algo, flags: &str) -> Result<PresetFlags> {
    PresetFlags::try_parse_from(flags.split_whitespace())
        .with_context(|| format!("flags for {} ({flags:?})", algo.name()))
}

/// Trains `algo` with `flags` into `out` until the last target or `steps`.
fn train_one(o: &TtqBench, algo: Algo, flags: &str, steps: u64, out: &Path) -> Result<RunSummary> {
    let f = parse_flags(algo, flags)?;
    let stop = o.targets.last().copied();
    if algo == Algo::Cfn {
        let mut cfn = f.cfn;
        cfn.hidden = cfn_cli::hidden_flag(f.hyper.hidden.as_deref())?;
        let common = Common {
            env: "normal".into(),
            seed: o.seed,
            steps: Some(steps),
            eval_every: Some(o.eval_every),
            eval_episodes: Some(o.eval_episodes),
            eval_seed: Some(o.eval_seed),
            final_episodes: Some(0),
        };
        let mut cfg = cfn_cli::config(&common, &cfn, None, Transfer::None, None)?;
        cfg.stop_at_return = stop;
        let opts = RunOptions {
            out: out.to_path_buf(),
            resume: false,
            quiet: o.quiet,
            retrieval: cfn.retrieval.clone(),
        };
        return cfn_train(&cfg, &opts);
    }
    let spec = RunSpec {
        algo,
        env: "normal".into(),
        reward: RewardArg::V2,
        seed: o.seed,
        steps,
        eval_every: o.eval_every,
        eval_episodes: o.eval_episodes,
        eval_seed: o.eval_seed,
        final_episodes: 0,
        hyper: f.hyper.resolve(algo, steps)?,
        from: None,
        transfer: None,
        faultflow_version: env!("CARGO_PKG_VERSION").into(),
        stop_at_return: stop,
        arms: None,
        context: None,
    };
    rl::train(&spec, out, false, o.quiet)
}

/// The first evaluation of `clock`/`returns` at or above each target.
fn reached(targets: &[f64], clock: &[ClockAt], returns: &[f64]) -> Vec<Reached> {
    targets
        .iter()
        .map(|&t| {
            let hit = clock.iter().zip(returns).find(|(_, r)| **r >= t);
            Reached {
                target: t,
                env_steps: hit.map(|(c, _)| c.env_steps),
                train_wall_s: hit.map(|(c, _)| c.train_wall_s),
                train_cpu_s: hit.and_then(|(c, _)| c.train_cpu_s),
            }
        })
        .collect()
}

/// Machine load over a run: (all-core busy fraction, other processes' cores).
fn load(
    before: Option<CpuSample>,
    after: Option<CpuSample>,
    own_cpu_s: Option<f64>,
    wall_s: f64,
    cores: usize,
) -> (Option<f64>, Option<f64>) {
    let busy = before.zip(after).and_then(|(a, b)| a.busy_fraction(&b));
    let others = busy
        .zip(own_cpu_s)
        .map(|(b, own)| (b * cores as f64 - own / wall_s.max(1e-9)).max(0.0));
    (busy, others)
}

fn ours(o: &TtqBench, algo: Algo, root: &Path, cores: usize) -> Result<RunTtq> {
    let flags = o
        .args
        .iter()
        .rev()
        .find(|(a, _)| *a == algo)
        .map_or(preset(algo), |(_, f)| f.as_str())
        .to_string();
    let steps = o.max_steps.unwrap_or(default_max_steps(algo));
    let out = root.join(algo.name());
    if !o.quiet {
        eprintln!("== {}: {flags} (at most {steps} env steps)", algo.name());
    }
    let probe0 = speed_probe();
    let (cpu0, t0, own0) = (CpuSample::now(), Instant::now(), process_cpu_s());
    let s = train_one(o, algo, &flags, steps, &out)?;
    let wall = t0.elapsed().as_secs_f64();
    let own = process_cpu_s().zip(own0).map(|(b, a)| b - a);
    let (busy, others) = load(cpu0, CpuSample::now(), own, wall, cores);
    let probe = probe0.zip(speed_probe()).map(|(a, b)| [a, b]);
    let returns: Vec<f64> = s.evals.iter().map(|r| r.return_mean).collect();
    let mut r = RunTtq::from_curve(
        algo.name(),
        flags,
        &o.targets,
        &s.clock,
        &returns,
        s.env_steps,
    );
    (r.cpu_busy_fraction, r.other_processes_cores) = (busy, others);
    r.speed_probe = probe;
    Ok(r)
}

/// Whether `python` can import the peers' packages (`Err`: why not).
fn peer_python_ok(python: &str) -> Result<(), String> {
    let out = Command::new(python)
        // `imageio` and `packaging`: what gymnasium's Reacher-v5 imports (its mujoco extra).
        .args([
            "-c",
            "import stable_baselines3, torch, gymnasium, mujoco, imageio, packaging",
        ])
        .output()
        .map_err(|e| format!("cannot run {python}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err
            .lines()
            .last()
            .unwrap_or("import failed")
            .trim()
            .to_string();
        Err(format!(
            "{python} lacks the peers' packages ({last}): pip install -r tools/peers/requirements.txt"
        ))
    }
}

fn peer(o: &TtqBench, algo: &str, cores: usize) -> Result<RunTtq> {
    let targets: Vec<String> = o.targets.iter().map(|t| t.to_string()).collect();
    if !o.quiet {
        eprintln!(
            "== sb3 {algo} (gymnasium Reacher-v5, at most {} env steps)",
            o.peer_max_steps
        );
    }
    let probe0 = speed_probe();
    let cpu0 = CpuSample::now();
    let mut cmd = Command::new(&o.python);
    cmd.args(["-c", PEER_SCRIPT, "--algo", algo, "--json"])
        // `=`: argparse would read "-6,-5" as an option.
        .arg(format!("--targets={}", targets.join(",")))
        .args(["--eval-every", &o.eval_every.to_string()])
        .args(["--eval-episodes", &o.eval_episodes.to_string()])
        .args(["--max-steps", &o.peer_max_steps.to_string()])
        .args(["--threads", &cores.to_string()])
        .args(["--seed", &o.seed.to_string()])
        .stderr(if o.quiet {
            Stdio::piped()
        } else {
            Stdio::inherit()
        });
    if o.quiet {
        cmd.arg("--quiet");
    }
    let out = cmd
        .output()
        .with_context(|| format!("cannot run {}", o.python))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(3).collect();
        bail!(
            "the SB3 {algo} peer failed ({}): {}",
            out.status,
            tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
        );
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("the SB3 {algo} peer printed no JSON"))?;
    let num = |v: &serde_json::Value, k: &str| v.get(k).and_then(serde_json::Value::as_f64);
    let evals = v
        .get("evals")
        .and_then(|e| e.as_array())
        .cloned()
        .unwrap_or_default();
    let clock: Vec<ClockAt> = evals
        .iter()
        .map(|e| ClockAt {
            env_steps: num(e, "env_steps").unwrap_or(0.0) as u64,
            train_wall_s: num(e, "train_wall_s").unwrap_or(f64::NAN),
            train_cpu_s: num(e, "train_cpu_s"),
        })
        .collect();
    let returns: Vec<f64> = evals
        .iter()
        .map(|e| num(e, "return_v2").unwrap_or(f64::NEG_INFINITY))
        .collect();
    let wall = num(&v, "process_wall_s").unwrap_or(f64::NAN);
    let (busy, others) = load(
        cpu0,
        CpuSample::now(),
        num(&v, "process_cpu_s"),
        wall,
        cores,
    );
    let probe = probe0.zip(speed_probe()).map(|(a, b)| [a, b]);
    let settings = v.get("settings").and_then(|s| s.as_str()).unwrap_or("");
    let mut r = RunTtq::from_curve(
        &format!("sb3 {algo}"),
        settings.into(),
        &o.targets,
        &clock,
        &returns,
        clock.last().map_or(0, |c| c.env_steps),
    );
    (r.cpu_busy_fraction, r.other_processes_cores) = (busy, others);
    r.speed_probe = probe;
    Ok(r)
}

/// Which peer each of ours is compared with: the CFlowNet and SAC with SB3 SAC (the
/// strongest peer per step in peers.md), TD3 and DDPG with SB3 TD3.
fn peer_of(algo: &str) -> Option<&'static str> {
    match algo {
        "cfn" | "sac" => Some("sb3 sac"),
        "td3" | "ddpg" => Some("sb3 td3"),
        _ => None,
    }
}

fn ratios(ours: &[RunTtq], peers: &[RunTtq], targets: &[f64]) -> Vec<Ratio> {
    let div = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(p, q)| p / q.max(1e-9));
    let mut out = Vec::new();
    for r in ours {
        let Some(p_name) = peer_of(&r.who) else {
            continue;
        };
        for (k, &t) in targets.iter().enumerate() {
            let mine = &r.reached[k];
            if let Some(p) = peers.iter().find(|p| p.who == p_name) {
                let theirs = &p.reached[k];
                out.push(Ratio {
                    ours: r.who.clone(),
                    peer: p_name.into(),
                    target: t,
                    wall_ratio: div(theirs.train_wall_s, mine.train_wall_s),
                    env_steps_ratio: div(
                        theirs.env_steps.map(|x| x as f64),
                        mine.env_steps.map(|x| x as f64),
                    ),
                    cpu_ratio: div(theirs.train_cpu_s, mine.train_cpu_s),
                    wall_ratio_at_least: match theirs.env_steps {
                        None => div(Some(p.train_wall_s), mine.train_wall_s),
                        Some(_) => None,
                    },
                    peer_source: "measured".into(),
                });
            } else if p_name == "sb3 sac" && t == -6.0 {
                let (steps, wall) = PEERS_MD_SB3_SAC_TO_MINUS6;
                out.push(Ratio {
                    ours: r.who.clone(),
                    peer: p_name.into(),
                    target: t,
                    wall_ratio: div(Some(wall), mine.train_wall_s),
                    env_steps_ratio: div(Some(steps as f64), mine.env_steps.map(|x| x as f64)),
                    cpu_ratio: None,
                    wall_ratio_at_least: None,
                    peer_source: "peers.md".into(),
                });
            }
        }
    }
    out
}

/// Runs the bench.
pub fn run(o: &TtqBench) -> Result<TtqReport> {
    let mut targets = o.targets.clone();
    if targets.is_empty() || targets.iter().any(|t| !t.is_finite()) {
        bail!("--targets needs finite returns, e.g. -6,-5");
    }
    targets.sort_by(f64::total_cmp);
    targets.dedup();
    if o.eval_every == 0 || o.eval_episodes == 0 || o.peer_max_steps == 0 {
        bail!("--eval-every, --eval-episodes and --peer-max-steps must be positive");
    }
    if o.max_steps == Some(0) {
        bail!("--max-steps must be positive");
    }
    // `--peers none` asks for no peers.
    let peers: Vec<String> = o.peers.iter().filter(|p| *p != "none").cloned().collect();
    for p in &peers {
        if p != "sac" && p != "td3" {
            bail!("unknown peer {p:?} (sac or td3)");
        }
    }
    for (a, f) in &o.args {
        parse_flags(*a, f)?;
    }
    let o = TtqBench {
        targets: targets.clone(),
        peers,
        ..o.clone()
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (root, temporary) = match &o.keep {
        Some(d) => (d.clone(), false),
        None => (
            std::env::temp_dir().join(format!("faultflow-ttq-{}", std::process::id())),
            true,
        ),
    };
    std::fs::create_dir_all(&root).with_context(|| format!("cannot create {}", root.display()))?;
    let mut runs = Vec::new();
    let result = (|| -> Result<()> {
        for &a in &o.algos {
            runs.push(ours(&o, a, &root, cores)?);
        }
        Ok(())
    })();
    if temporary {
        let _ = std::fs::remove_dir_all(&root);
    }
    result?;
    let (mut peers, mut skipped) = (Vec::new(), None);
    if o.peers.is_empty() {
        skipped = Some("no peers asked for (--peers)".to_string());
    } else {
        match peer_python_ok(&o.python) {
            Ok(()) => {
                for p in &o.peers {
                    peers.push(peer(&o, p, cores)?);
                }
            }
            Err(why) => skipped = Some(why),
        }
    }
    let ratios = ratios(&runs, &peers, &targets);
    Ok(TtqReport {
        targets,
        eval_every: o.eval_every,
        eval_episodes: o.eval_episodes,
        eval_seed: o.eval_seed,
        seed: o.seed,
        cores,
        ours: runs,
        peers,
        peers_skipped: skipped,
        ratios,
    })
}

fn opt<T: fmt::Display>(x: Option<T>, f: impl Fn(T) -> String) -> String {
    x.map_or("never".into(), f)
}

impl fmt::Display for TtqReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "time to quality: from scratch on the healthy arm, {} fixed episodes every {} env \
             steps (off the clock), seed {}, {} cores",
            self.eval_episodes, self.eval_every, self.seed, self.cores
        )?;
        for r in self.ours.iter().chain(&self.peers) {
            writeln!(
                f,
                "  {:<8} best {:>7.3} after {:>7} steps, {:>7.1} s ({:.0} steps/s); other \
                 processes {} cores; machine speed {} M env steps/s before → after",
                r.who,
                r.best_return,
                r.env_steps,
                r.train_wall_s,
                r.env_steps_per_s,
                r.other_processes_cores
                    .map_or("?".into(), |c| format!("{c:.2}")),
                r.speed_probe
                    .map_or("?".into(), |[a, b]| format!("{a:.2} → {b:.2}"))
            )?;
            for h in &r.reached {
                writeln!(
                    f,
                    "           ≥ {:>5.1}: {:>9} steps {:>9} wall {:>9} CPU",
                    h.target,
                    opt(h.env_steps, |s| s.to_string()),
                    opt(h.train_wall_s, |s| format!("{s:.1} s")),
                    opt(h.train_cpu_s, |s| format!("{s:.1} s")),
                )?;
            }
        }
        if let Some(why) = &self.peers_skipped {
            writeln!(f, "peers not measured: {why}")?;
        }
        for r in &self.ratios {
            let wall = match (r.wall_ratio, r.wall_ratio_at_least) {
                (Some(x), _) => format!("{x:.1}×"),
                (None, Some(x)) => format!("≥ {x:.1}× (the peer never got there)"),
                _ => "never".into(),
            };
            writeln!(
                f,
                "  {} vs {} to {:.1}: {} sooner in wall time, {} fewer env steps ({})",
                r.ours,
                r.peer,
                r.target,
                wall,
                opt(r.env_steps_ratio, |x| format!("{x:.2}×")),
                r.peer_source
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(steps: u64, wall: f64) -> ClockAt {
        ClockAt {
            env_steps: steps,
            train_wall_s: wall,
            train_cpu_s: Some(2.0 * wall),
        }
    }

    #[test]
    fn first_evaluation_at_or_above_each_target() {
        let clock = [at(0, 0.0), at(2000, 1.0), at(4000, 2.0), at(6000, 3.0)];
        let returns = [-40.0, -6.0, -6.5, -4.9];
        let r = reached(&[-6.0, -5.0, -3.0], &clock, &returns);
        assert_eq!(r[0].env_steps, Some(2000));
        assert_eq!(r[0].train_wall_s, Some(1.0));
        assert_eq!(r[1].env_steps, Some(6000));
        assert_eq!(r[1].train_cpu_s, Some(6.0));
        assert_eq!(r[2].env_steps, None);
    }

    #[test]
    fn ratios_pair_each_algorithm_with_its_peer() {
        let run = |who: &str, steps: u64, wall: f64| RunTtq {
            who: who.into(),
            settings: String::new(),
            reached: vec![Reached {
                target: -6.0,
                env_steps: Some(steps),
                train_wall_s: Some(wall),
                train_cpu_s: None,
            }],
            best_return: -5.0,
            env_steps: steps,
            train_wall_s: wall,
            env_steps_per_s: 0.0,
            cpu_busy_fraction: None,
            other_processes_cores: None,
            speed_probe: None,
            curve: vec![],
        };
        let ours = [
            run("cfn", 20_000, 10.0),
            run("td3", 30_000, 20.0),
            run("ppo", 1, 1.0),
        ];
        let mut peers = [run("sb3 sac", 30_000, 300.0), run("sb3 td3", 24_000, 240.0)];
        let r = ratios(&ours, &peers, &[-6.0]);
        assert_eq!(r[0].wall_ratio_at_least, None);
        assert_eq!(r.len(), 2);
        assert_eq!((r[0].ours.as_str(), r[0].peer.as_str()), ("cfn", "sb3 sac"));
        assert_eq!(r[0].wall_ratio, Some(30.0));
        assert_eq!(r[0].env_steps_ratio, Some(1.5));
        assert_eq!(r[1].peer, "sb3 td3");
        assert_eq!(r[1].wall_ratio, Some(12.0));
        assert_eq!(r[1].peer_source, "measured");
        // A peer that never got there bounds the ratio from below by its whole run.
        peers[1].reached[0].env_steps = None;
        peers[1].reached[0].train_wall_s = None;
        peers[1].train_wall_s = 600.0;
        let r = ratios(&ours, &peers, &[-6.0]);
        assert_eq!(r[1].wall_ratio, None);
        assert_eq!(r[1].wall_ratio_at_least, Some(30.0));
        // Without measured peers the CFlowNet is set against peers.md's SB3 SAC figure.
        let r = ratios(&ours, &[], &[-6.0]);
        assert_eq!(r[0].peer_source, "peers.md");
        assert!((r[0].wall_ratio.unwrap() - 30.77).abs() < 1e-9);
    }

    #[test]
    fn presets_parse_as_train_flags() {
        for a in [Algo::Cfn, Algo::Td3, Algo::Sac, Algo::Ddpg, Algo::Ppo] {
            parse_flags(a, preset(a)).unwrap();
        }
        assert!(parse_flags(Algo::Td3, "--no-such-flag").is_err());
    }
}
