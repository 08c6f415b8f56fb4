//! The `faultflow` command line.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use faultflow_host::bench::sim::SimBench;
use faultflow_host::cfn::cli::{CfnArgs, Common};
use faultflow_host::cfn::train::Readout;
use faultflow_host::env::RewardArg;
use faultflow_host::env::{ENV_HELP, parse_env};
use faultflow_host::reference::BUNDLED;
use faultflow_host::rl::{self, Algo, HyperArgs, RunSpec, Transfer};
use faultflow_host::sim_check::{self, Precision};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "faultflow",
    version,
    about = "CFlowNets that keep a robot arm working after a hardware fault",
    long_about = "faultflow trains continuous generative flow networks on the MuJoCo Reacher arm, \
injects the study's machine faults, adapts, and exports the result for a microcontroller.",
    after_help = ENV_HELP
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
#[allow(clippy::large_enum_variant)] // parsed once; boxing the flags buys nothing
enum Cmd {
    /// Replay MuJoCo reference trajectories and check our simulator against them.
    ///
    /// Each file's own `params` define the arm, so any variant generated the same way can be
    /// checked (tools/make_reference.py writes such files with your own MuJoCo). With no file,
    /// the five bundled files (normal, rom, damping, actuator, structural) are checked.
    /// Exits with status 1 when any error exceeds its gate.
    SimCheck {
        /// Reference files (`reacher-reference/1` JSON).
        files: Vec<PathBuf>,
        /// More reference files (same as positional).
        #[arg(long = "reference", value_name = "FILE")]
        reference: Vec<PathBuf>,
        /// Plant precision(s) to check.
        #[arg(long, value_enum, default_value_t = Precision::Both)]
        precision: Precision,
        /// Print the results as JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Throughput benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCmd,
    },
    /// Train a policy on an env (Stage 1) into a run folder.
    ///
    /// The folder gets config.json, evals.csv (a greedy evaluation every --eval-every env
    /// steps), checkpoint.bin (resume with --resume) and the exported actor model.json.
    /// Defaults and their sources: docs/baselines.md.
    Train {
        /// Algorithm (cfn: CFlowNets, the default).
        #[arg(long, value_enum, default_value = "cfn")]
        algo: Algo,
        /// Env name (see below).
        #[arg(long, default_value = "normal")]
        env: String,
        /// Seed (networks, exploration, episodes).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Env steps.
        #[arg(long, default_value_t = 100_000)]
        steps: u64,
        /// Run folder.
        #[arg(long)]
        out: PathBuf,
        /// Continue the run in --out from its checkpoint (same config required).
        #[arg(long)]
        resume: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        #[command(flatten)]
        eval: EvalArgs,
        #[command(flatten)]
        hyper: HyperArgs,
        #[command(flatten)]
        cfn: CfnArgs,
    },
    /// Adapt a Stage-1 run to a (faulted) env (Stage 3), into a new run folder.
    Adapt {
        /// The Stage-1 run folder.
        #[arg(long)]
        from: PathBuf,
        /// Env name of the faulted arm, e.g. rom.
        #[arg(long)]
        env: String,
        /// What to carry over from the Stage-1 run.
        #[arg(long, value_enum, default_value_t = Transfer::Params)]
        transfer: Transfer,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Env steps.
        #[arg(long, default_value_t = 100_000)]
        steps: u64,
        /// Random-action warm-up steps (default: 0 with a transfer, the algorithm's without).
        #[arg(long)]
        start_steps: Option<u64>,
        /// Run folder.
        #[arg(long)]
        out: PathBuf,
        /// Continue the run in --out.
        #[arg(long)]
        resume: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Hidden width of a CFlowNet run (must match the Stage-1 run).
        #[arg(long)]
        hidden: Option<usize>,
        #[command(flatten)]
        cfn: CfnArgs,
    },
    /// Evaluate an exported actor (model.json): mean dense return with a 95% interval.
    Eval {
        /// Exported model.
        #[arg(long)]
        model: PathBuf,
        /// Env name.
        #[arg(long, default_value = "normal")]
        env: String,
        /// Episodes.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Seed of the episodes.
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Reward convention.
        #[arg(long, value_enum, default_value_t = RewardArg::V2)]
        reward: RewardArg,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// CFlowNet models: action read-out (argmax: the study's; mean: flow-weighted mean of
        /// the candidates; sample: ∝ F).
        #[arg(long, value_enum, default_value = "argmax")]
        readout: Readout,
        /// CFlowNet models: candidates per selection (default: the blob's evaluation M).
        #[arg(long, value_name = "M")]
        candidates: Option<u32>,
        /// CFlowNet models, argmax: local refinement with this many more candidates drawn
        /// around the argmax (the better of the two is taken; 0: none).
        #[arg(long, value_name = "M2", default_value_t = 0)]
        refine: u32,
        /// Half-width of the refinement box around the argmax (clipped to the action box).
        #[arg(long, value_name = "W", default_value_t = 0.25)]
        refine_width: f32,
    },
    /// Export a run's actor from its latest checkpoint.
    Export {
        /// Run folder.
        #[arg(long)]
        run: PathBuf,
        /// Output file (default RUN/model.json).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The main job on built-in defaults: the device blob on the firmware's own code path
    /// (desktop board, the Cortex-M4F's per-tick budget), each fault at a severity that
    /// hurts: adapted on the device vs the same blob frozen vs the healthy arm, with R* (the
    /// host's best policy for that arm), zero and random action on the same episodes. Prints
    /// the table (pre-fault, right after, frozen, adapted, R*, recovery y) and writes
    /// demo.png, demo.csv (per seed), demo.json (means), episodes.csv.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "runs/demo")]
        out: PathBuf,
        /// Device blob (default: the shipped firmware-sim/blobs/reacher-h56-log.ffpb, which
        /// `faultflow train --algo cfn --preset device-log --seed 0 --steps 200000` made).
        #[arg(long, value_name = "FILE", conflicts_with = "train_steps")]
        blob: Option<PathBuf>,
        /// Train Stage 1 on the host first for this many env steps (device-log preset unless
        /// --preset says otherwise; H 56 takes ≈ 10–20 min per 100k steps here) and run its blob.
        /// R* is built in only for the shipped blob (see --rstar).
        #[arg(long, default_value_t = 0, value_name = "STEPS")]
        train_steps: u64,
        /// Faults (FaultSpec syntax, comma-separated).
        #[arg(long, value_delimiter = ',', default_value = faultflow_host::demo::DEFAULT_FAULTS)]
        faults: Vec<String>,
        /// Seeds 0..N (env draws and the firmware's).
        #[arg(long, default_value_t = 3, value_name = "N")]
        seeds: u64,
        /// Healthy episodes before the fault.
        #[arg(long, default_value_t = 20, value_name = "N")]
        healthy_episodes: u32,
        /// Episodes after the fault (1 s of robot time each); y is read over episodes
        /// 150–200 after it.
        #[arg(long, default_value_t = 200, value_name = "N")]
        episodes: u32,
        /// R* blob of a fault, as FAULT=FILE (repeatable): the run of the blob adapted on the
        /// host to that arm (`faultflow adapt --from RUN --env FAULT --transfer params+buffer`,
        /// its model.ffpb). Built in for the shipped blob at the default faults.
        #[arg(long, value_name = "FAULT=FILE", value_parser = parse_rstar)]
        rstar: Vec<(String, PathBuf)>,
        /// Instead: find each kind's smallest severity where the frozen blob loses at least
        /// this fraction of its healthy return (e.g. 0.3), print it and write
        /// severities.json.
        #[arg(long, value_name = "LOSS")]
        find_severities: Option<f64>,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
        #[command(flatten)]
        cfn: CfnArgs,
    },
    /// Pre-train a CFlowNet retrieval network G(s', a) -> s on random-action transitions.
    PretrainRetrieval {
        /// Env name.
        #[arg(long, default_value = "normal")]
        env: String,
        /// Random env steps.
        #[arg(long, default_value_t = 100_000)]
        steps: u64,
        /// Hidden width (16, 32, 64, 128, 256).
        #[arg(long, default_value_t = 32)]
        hidden: usize,
        /// Adam learning rate.
        #[arg(long, default_value_t = 3e-4)]
        lr: f32,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Plot the evals.csv of run folders as learning curves (PNG).
    Plot {
        /// Run folders.
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// What to plot.
        #[arg(long, value_parser = ["return", "distance"], default_value = "return")]
        metric: String,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Title.
        #[arg(long, default_value = "learning curves")]
        title: String,
    },
    /// Run an experiment file: Stage 1 per algorithm and seed, then Stage 3 per fault and
    /// transfer, skipping finished cells (a killed sweep resumes where it stopped).
    ///
    /// Each cell is one `faultflow train` / `faultflow adapt` command (see --dry-run), run as a
    /// child process with its log in OUT/logs/; OUT/sweep.json records the plan for
    /// `faultflow report`. Shipped files: experiments/quick.toml (about 30 minutes here) and
    /// experiments/paper.toml (the study's protocol). Stop with Ctrl-C (it stops the cells too;
    /// each resumes from its last checkpoint).
    Sweep {
        /// The experiment file (TOML).
        file: PathBuf,
        /// Cells run at once (default: the number of cores); each gets cores / jobs threads.
        #[arg(long)]
        jobs: Option<usize>,
        /// Output folder (default: the file's `out`, else runs/NAME).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write job scripts for a cluster instead of running here (OUT/slurm/).
        #[arg(long, value_enum)]
        emit: Option<Emit>,
        /// Print each cell's command line (and whether it is finished) and exit.
        #[arg(long)]
        dry_run: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Tables (Markdown, CSV) and PNG figures of a sweep in the study's layout.
    ///
    /// Asymptotic performance per algorithm and fault, steps and wall time to converge,
    /// execution time per 1 M steps, peak memory, retention and the CFlowNets transfer
    /// comparison, each beside the study's published figures; learning curves per fault with
    /// 95% bands, a convergence bar chart, params vs params+buffer curves.
    Report {
        /// The sweep's output folder (default: the runs/* folder with the newest sweep.json).
        runs: Option<PathBuf>,
        /// Where to write (default: RUNS_DIR/report).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Show the arm parameters an env name resolves to (JSON).
    Env {
        /// Env name, e.g. `rom`, `damping@0.5+actuator`, `structural~20000`.
        name: String,
        /// Env steps after the fault's onset (for progressive faults).
        #[arg(long, default_value_t = 0)]
        after: u64,
    },
}

/// Cluster job scripts.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Emit {
    /// A Slurm job array (one task per cell), a report job and submit.sh.
    Slurm,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Evaluate every this many env steps.
    #[arg(long, default_value_t = 5000)]
    eval_every: u64,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// Seed of the evaluation episodes, the same episodes at every evaluation (default 1000;
    /// cfn: 12345)
    #[arg(long)]
    eval_seed: Option<u64>,
    /// Reward convention (v2: the study's).
    #[arg(long, value_enum, default_value_t = RewardArg::V2)]
    reward: RewardArg,
}

#[derive(Subcommand)]
enum BenchCmd {
    /// The no_std core at the device configuration: one action selection and one
    /// fine-tuning step (one thread), with FLOP counts and the rate they imply.
    Core {
        /// Print the JSON object (keys `select_us`, `finetune_step_ms`, `select_flop`,
        /// `finetune_flop`, ...) instead of a summary.
        #[arg(long)]
        json: bool,
        /// Candidate actions per selection.
        #[arg(long, default_value_t = faultflow_core::device::SELECT_CANDIDATES)]
        candidates: u32,
        /// Repeats; the median and minimum are reported.
        #[arg(long, default_value_t = 15)]
        repeats: usize,
        /// Seed of the random weights and episodes.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// CFlowNet update and action selection at the paper preset, the device presets (reference
    /// and log-flow form) and the reduced setting of peers.md, vs the reference PyTorch code's
    /// times measured there.
    Cfn {
        /// Print the JSON object (keys `update_ms_paper`, `select_ms_paper`,
        /// `update_ms_device`, `select_us_device`, `train_env_steps_per_s_device`,
        /// `update_ms_device_log`, `train_env_steps_per_s_device_log`, `peak_rss_mb`, ratios)
        /// instead of a summary.
        #[arg(long)]
        json: bool,
        /// Repeats; the median and minimum are reported (paper update: at most 3).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Skip the paper-preset update (about 0.7 TFLOP each).
        #[arg(long)]
        skip_paper_update: bool,
        /// Env steps of the device-preset training-loop measurement.
        #[arg(long, default_value_t = 3000)]
        train_steps: u64,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Training env steps per second of the baselines (one update per env step).
    Rl {
        /// Print a JSON object.
        #[arg(long)]
        json: bool,
        /// Algorithms to time.
        #[arg(long, value_delimiter = ',', default_value = "td3,sac,ddpg,ppo")]
        algos: Vec<Algo>,
        /// Timed env steps per repeat (off-policy; PPO times whole rollouts of this many).
        #[arg(long, default_value_t = 500)]
        steps: u64,
        /// Repeats; the median and minimum are reported.
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Also time TD3 with Stable-Baselines3's default 400-300 networks.
        #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
        sb3_td3: bool,
    },
    /// Env steps per second of the simulator (one thread), vs gymnasium + MuJoCo.
    Sim {
        /// Print a JSON object (key `env_steps_per_s`) instead of a table.
        #[arg(long)]
        json: bool,
        /// Env steps per repeat.
        #[arg(long, default_value_t = 2_000_000)]
        steps: u64,
        /// Repeats; the median and minimum are reported.
        #[arg(long, default_value_t = 7)]
        repeats: usize,
        /// Skip timing gymnasium + MuJoCo through python3 (the peers.md figure is used).
        #[arg(long)]
        no_gymnasium: bool,
        /// Env steps per gymnasium repeat.
        #[arg(long, default_value_t = 50_000)]
        gymnasium_steps: u64,
    },
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) if !e.use_stderr() => e.exit(),
        Err(e) => {
            // clap's usage error as one line: message and hints joined, no help pointer.
            let text = e.to_string();
            let parts: Vec<&str> = text
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.starts_with("For more information"))
                .collect();
            eprintln!("{}", parts.join(" "));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Cmd::SimCheck {
            mut files,
            reference,
            precision,
            json,
        } => {
            files.extend(reference);
            let inputs: Vec<(String, String)> = if files.is_empty() {
                BUNDLED
                    .iter()
                    .map(|(n, t)| (format!("bundled/{n}"), t.to_string()))
                    .collect()
            } else {
                files
                    .iter()
                    .map(|p| {
                        let text = std::fs::read_to_string(p)
                            .with_context(|| format!("cannot read {}", p.display()))?;
                        Ok((p.display().to_string(), text))
                    })
                    .collect::<Result<_>>()?
            };
            let rows = sim_check::check(&inputs, precision)?;
            let failed = rows.iter().filter(|r| !r.failed.is_empty()).count();
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                print!("{}", sim_check::table(&rows));
                println!(
                    "{} checks over {} files: {} passed, {} failed",
                    rows.len(),
                    inputs.len(),
                    rows.len() - failed,
                    failed
                );
            }
            Ok(if failed == 0 {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Cmd::Bench { what } => match what {
            BenchCmd::Rl {
                json,
                algos,
                steps,
                repeats,
                sb3_td3,
            } => {
                if steps == 0 {
                    bail!("--steps must be positive");
                }
                let report = faultflow_host::bench::rl::run(&algos, steps, repeats, sb3_td3)?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&report)?);
                } else {
                    faultflow_host::bench::rl::print(&report);
                }
                Ok(ExitCode::SUCCESS)
            }
            BenchCmd::Cfn {
                json,
                repeats,
                skip_paper_update,
                train_steps,
                seed,
            } => {
                let r = faultflow_host::bench::cfn::run(&faultflow_host::bench::cfn::CfnBench {
                    repeats,
                    skip_paper_update,
                    train_steps,
                    seed,
                })?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&r)?);
                } else {
                    let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
                    println!(
                        "paper update     {:>10.1} ms  ({:.2}x PyTorch, {:.0} GFLOP/s)",
                        f("update_ms_paper"),
                        f("update_speedup_vs_pytorch_paper"),
                        f("update_gflop_per_s_paper")
                    );
                    println!(
                        "paper select     {:>10.2} ms  ({:.2}x PyTorch)",
                        f("select_ms_paper"),
                        f("select_speedup_vs_pytorch_paper")
                    );
                    println!(
                        "reduced update   {:>10.2} ms  ({:.2}x PyTorch)",
                        f("update_ms_reduced"),
                        f("update_speedup_vs_pytorch_reduced")
                    );
                    println!(
                        "reduced select   {:>10.1} us  ({:.2}x PyTorch, sampled)",
                        f("select_us_reduced_sampled"),
                        f("select_speedup_vs_pytorch_reduced_sampled")
                    );
                    println!("device update    {:>10.2} ms", f("update_ms_device"));
                    println!("device select    {:>10.1} us", f("select_us_device"));
                    println!(
                        "device training  {:>10.0} env steps/s",
                        f("train_env_steps_per_s_device")
                    );
                    println!("device-log update {:>9.2} ms", f("update_ms_device_log"));
                    println!(
                        "device-log train {:>10.0} env steps/s (one update per step)",
                        f("train_env_steps_per_s_device_log")
                    );
                }
                Ok(ExitCode::SUCCESS)
            }
            BenchCmd::Core {
                json,
                candidates,
                repeats,
                seed,
            } => {
                let r =
                    faultflow_host::bench::core::run(&faultflow_host::bench::core::CoreBench {
                        candidates,
                        repeats,
                        seed,
                    })?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&r)?);
                } else {
                    let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
                    println!(
                        "select ({} candidates): {:.1} us median, {:.1} us best, {:.2} GFLOP/s",
                        candidates,
                        f("select_us"),
                        f("select_us_best"),
                        f("select_gflop_per_s")
                    );
                    println!(
                        "fine-tuning step: {:.2} ms median, {:.2} ms best, {:.2} GFLOP/s ({:.1} MFLOP)",
                        f("finetune_step_ms"),
                        f("finetune_step_ms_best"),
                        f("finetune_gflop_per_s"),
                        f("finetune_flop") / 1e6
                    );
                }
                Ok(ExitCode::SUCCESS)
            }
            BenchCmd::Sim {
                json,
                steps,
                repeats,
                no_gymnasium,
                gymnasium_steps,
            } => {
                if steps == 0 {
                    bail!("--steps must be positive");
                }
                let report = faultflow_host::bench::sim::run(&SimBench {
                    steps,
                    repeats,
                    gymnasium: !no_gymnasium,
                    gymnasium_steps,
                })?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&report)?);
                } else {
                    print_sim_bench(&report);
                }
                Ok(ExitCode::SUCCESS)
            }
        },
        Cmd::Train {
            algo,
            env,
            seed,
            steps,
            out,
            resume,
            quiet,
            eval,
            hyper,
            cfn,
        } => {
            let spec = match algo {
                Algo::Cfn => {
                    let mut cfn = cfn;
                    cfn.hidden = cfn_hidden(hyper.hidden.as_deref())?;
                    let common = Common {
                        env: parse_env(&env).map(|_| env.clone())?,
                        seed,
                        steps: Some(steps),
                        eval_every: Some(eval.eval_every),
                        eval_episodes: Some(eval.eval_episodes),
                        eval_seed: eval.eval_seed,
                    };
                    if !matches!(eval.reward, RewardArg::V2) {
                        bail!(
                            "--reward v5 is not available for cfn: its flow-form extensions read \
                             the v2 pre-step reward from the observation"
                        );
                    }
                    return run_cfn(
                        &common,
                        &cfn,
                        faultflow_host::cfn::train::Transfer::None,
                        None,
                        &out,
                        resume,
                        quiet,
                    );
                }
                Algo::Td3 | Algo::Ddpg | Algo::Sac | Algo::Ppo => RunSpec {
                    algo,
                    env: parse_env(&env).map(|_| env.clone())?,
                    reward: eval.reward,
                    seed,
                    steps,
                    eval_every: eval.eval_every,
                    eval_episodes: eval.eval_episodes,
                    eval_seed: eval.eval_seed.unwrap_or(1000),
                    hyper: hyper.resolve(algo)?,
                    from: None,
                    transfer: None,
                    faultflow_version: env!("CARGO_PKG_VERSION").into(),
                },
            };
            let s = rl::train(&spec, &out, resume, quiet)?;
            print_run(&s);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Adapt {
            from,
            env,
            transfer,
            seed,
            steps,
            start_steps,
            out,
            resume,
            quiet,
            hidden,
            cfn,
        } => {
            parse_env(&env)?;
            let from_cfg = faultflow_host::run::read_config(&from).map_err(|e| {
                anyhow::anyhow!("--from {}: not a run folder ({e:#})", from.display())
            })?;
            if from_cfg["algo"] == "cfn" {
                let mut cfn = cfn;
                cfn.hidden = hidden.or(from_cfg["hidden"].as_u64().map(|h| h as usize));
                if cfn.preset.is_none() {
                    cfn.preset = from_cfg["preset"].as_str().map(str::to_string);
                }
                let t = match transfer {
                    Transfer::None => faultflow_host::cfn::train::Transfer::None,
                    Transfer::Params => faultflow_host::cfn::train::Transfer::Params,
                    Transfer::ParamsBuffer => faultflow_host::cfn::train::Transfer::ParamsBuffer,
                };
                let common = Common {
                    env: env.clone(),
                    seed,
                    steps: Some(steps),
                    eval_every: from_cfg["eval_every"].as_u64(),
                    eval_episodes: from_cfg["eval_episodes"].as_u64().map(|n| n as usize),
                    eval_seed: from_cfg["eval_seed"].as_u64(),
                };
                return run_cfn(
                    &common,
                    &cfn,
                    t,
                    Some(from.display().to_string()),
                    &out,
                    resume,
                    quiet,
                );
            }
            let s = rl::adapt(
                &from,
                &env,
                seed,
                steps,
                transfer,
                start_steps,
                &out,
                resume,
                quiet,
            )?;
            print_run(&s);
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Eval {
            model,
            env,
            episodes,
            seed,
            reward,
            json,
            readout,
            candidates,
            refine,
            refine_width,
        } => {
            if episodes == 0 {
                bail!("--episodes must be positive");
            }
            parse_env(&env)?;
            let head = std::fs::read(&model)
                .with_context(|| format!("cannot read model {}", model.display()))?;
            if head.starts_with(&faultflow_core::bundle::MAGIC) {
                let ev = faultflow_host::cfn::train::eval_model(
                    &model,
                    &env,
                    reward.into(),
                    episodes,
                    seed,
                    faultflow_host::cfn::train::ReadoutOpts {
                        readout,
                        candidates,
                        refine,
                        refine_width,
                    },
                )?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&ev)?);
                } else {
                    println!(
                        "{} on {env}: return {:.2} ± {:.2} (95% CI, {episodes} episodes), final distance {:.3} m",
                        model.display(),
                        ev.ret.mean,
                        ev.ret.ci95,
                        ev.distance.mean
                    );
                }
                return Ok(ExitCode::SUCCESS);
            }
            let mut policy = rl::load_model(&model)?;
            let cfg = faultflow_core::env::EnvConfig {
                faults: parse_env(&env)?,
                convention: reward.into(),
                ..Default::default()
            };
            let e = faultflow_host::eval::evaluate(policy.as_mut(), &cfg, episodes, seed)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&e)?);
            } else {
                println!(
                    "{}: return {:.3} ± {:.3} (95% CI, {} episodes), final distance {:.4} m",
                    env, e.ret.mean, e.ret.ci95, episodes, e.distance.mean
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Export { run, out } => {
            let cfg = faultflow_host::run::read_config(&run)?;
            if cfg["algo"] == "cfn" {
                let out = out.unwrap_or_else(|| run.join("model.ffpb"));
                let n = faultflow_host::cfn::train::export(&run, &out)?;
                println!("wrote {} ({n} bytes)", out.display());
                return Ok(ExitCode::SUCCESS);
            }
            let out = out.unwrap_or_else(|| run.join("model.json"));
            rl::export(&run, &out)?;
            println!("wrote {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Demo {
            out,
            blob,
            train_steps,
            faults,
            seeds,
            healthy_episodes,
            episodes,
            find_severities,
            rstar,
            quiet,
            cfn,
        } => {
            let d = faultflow_host::demo::Demo {
                rstar,
                out,
                blob,
                train_steps,
                cfn,
                faults,
                seeds,
                healthy: healthy_episodes,
                after: episodes,
                quiet,
            };
            match find_severities {
                Some(loss) => {
                    faultflow_host::demo::find_severities(&d, loss)?;
                }
                None => {
                    faultflow_host::demo::run(&d)?;
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::PretrainRetrieval {
            env,
            steps,
            hidden,
            lr,
            seed,
            out,
        } => {
            use faultflow_host::cfn::pretrain;
            parse_env(&env)?;
            macro_rules! go {
                ($h:literal) => {{
                    let p = pretrain::pretrain::<$h>(&env, steps, seed, lr)?;
                    pretrain::save(&p, &out)?;
                    println!(
                        "{}: H {}, {} random steps, validation MSE {:.4e}, training MSE {:.4e}",
                        out.display(),
                        $h,
                        steps,
                        p.val_mse,
                        p.train_mse
                    );
                }};
            }
            match hidden {
                16 => go!(16),
                32 => go!(32),
                64 => go!(64),
                128 => go!(128),
                256 => go!(256),
                h => bail!("--hidden must be one of 16, 32, 64, 128, 256 (got {h})"),
            }
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Plot {
            runs,
            metric,
            out,
            title,
        } => {
            use faultflow_host::plot::{Chart, Curve, write_png};
            let mut curves = Vec::new();
            for r in &runs {
                let p = r.join("evals.csv");
                if !p.exists() {
                    bail!("cannot read {}", p.display());
                }
                let rows = faultflow_host::run::read_evals(r)?;
                let mut c = Curve {
                    label: r.file_name().map_or_else(
                        || r.display().to_string(),
                        |n| n.to_string_lossy().into_owned(),
                    ),
                    ..Curve::default()
                };
                for e in &rows {
                    let x = e.env_steps as f64;
                    if metric == "return" {
                        c.points.push((x, e.return_mean));
                        c.band.push((
                            x,
                            e.return_mean - e.return_std,
                            e.return_mean + e.return_std,
                        ));
                    } else {
                        c.points.push((x, e.distance_mean));
                    }
                }
                curves.push(c);
            }
            let chart = Chart {
                title,
                x_label: "env steps".into(),
                y_label: if metric == "return" {
                    "greedy dense return (mean ± sd over eval episodes)".into()
                } else {
                    "mean final fingertip distance (m)".into()
                },
                curves,
                markers: Vec::new(),
            };
            write_png(&chart, &out, (1000, 600))?;
            println!("wrote {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Sweep {
            file,
            jobs,
            out,
            emit,
            dry_run,
            quiet,
        } => {
            use faultflow_host::sweep::{self, local, plan::command_line, slurm};
            let f = sweep::SweepFile::load(&file)?;
            let plan = sweep::expand(&f, out.as_deref())?;
            if dry_run {
                for c in &plan.cells {
                    let state = if c.is_done(&plan.out) { "done" } else { "todo" };
                    println!("{state} {}", command_line("faultflow", c));
                }
                return Ok(ExitCode::SUCCESS);
            }
            if let Some(Emit::Slurm) = emit {
                let files = slurm::emit(&plan, &f.slurm)?;
                for p in &files {
                    println!("wrote {}", p.display());
                }
                println!(
                    "{} cells; submit with: bash {}",
                    plan.cells.len(),
                    files[2].display()
                );
                return Ok(ExitCode::SUCCESS);
            }
            let jobs =
                jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let program = std::env::current_exe().context("cannot find the faultflow binary")?;
            let o = local::run(
                &plan,
                &local::LocalOptions {
                    jobs,
                    program,
                    quiet,
                },
            )?;
            println!(
                "sweep {}: {} cells run, {} already finished, {} failed, {} not run (their Stage 1 failed); results in {}",
                plan.name,
                o.ran.len(),
                o.skipped.len(),
                o.failed.len(),
                o.blocked.len(),
                plan.out.display()
            );
            for (id, e) in &o.failed {
                eprintln!("failed {id}: {e}");
            }
            Ok(if o.failed.is_empty() && o.blocked.is_empty() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Cmd::Report { runs, out } => {
            let runs = match runs {
                Some(r) => r,
                None => faultflow_host::report::latest_sweep(std::path::Path::new("runs"))?,
            };
            let out = out.unwrap_or_else(|| runs.join("report"));
            let w = faultflow_host::report::write(&runs, &out)?;
            println!(
                "wrote {} and {} more files ({} of {} cells finished)",
                w.markdown.display(),
                w.files.len() - 1,
                w.finished.0,
                w.finished.1
            );
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Env { name, after } => {
            let spec = parse_env(&name)?;
            let p = spec.params_at(&faultflow_core::ReacherParams::HEALTHY, after);
            println!(
                "{}",
                serde_json::to_string_pretty(&serde_json::json!({
                    "env": spec.to_string(),
                    "steps_after_onset": after,
                    "settle_steps": spec.settle_steps(),
                    "joint_range": p.joint_range,
                    "damping": p.damping,
                    "armature": p.armature,
                    "gear": p.gear,
                    "link1_bend_rad": p.link1_bend,
                    "fingertip_pos_in_link1": p.fingertip_in_link1(),
                }))?
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `--hidden` for a CFlowNet run: one width for both networks.
fn cfn_hidden(h: Option<&str>) -> Result<Option<usize>> {
    h.map(|h| {
        h.trim()
            .parse::<usize>()
            .map_err(|_| anyhow::anyhow!("--hidden for cfn is one width, e.g. 32 (got {h:?})"))
    })
    .transpose()
}

#[allow(clippy::too_many_arguments)]
fn run_cfn(
    common: &Common,
    cfn: &CfnArgs,
    transfer: faultflow_host::cfn::train::Transfer,
    from: Option<String>,
    out: &std::path::Path,
    resume: bool,
    quiet: bool,
) -> Result<ExitCode> {
    use faultflow_host::cfn::{cli, train};
    let cfg = cli::config(common, cfn, transfer, from)?;
    let summary = train::train(
        &cfg,
        &train::RunOptions {
            out: out.to_path_buf(),
            resume,
            quiet,
            retrieval: cfn.retrieval.clone(),
        },
    )?;
    if let Some(last) = summary.evals.last() {
        println!(
            "{}: {} env steps, {} updates, {:.1} s; last eval return {:.2} ± {:.2}, final distance {:.3} m",
            summary.out.display(),
            summary.env_steps,
            summary.updates,
            summary.wall_s,
            last.return_mean,
            last.return_std,
            last.distance_mean
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn print_run(s: &rl::RunSummary) {
    for r in &s.evals {
        println!(
            "{:>9} env steps  return {:>8.3} ± {:.3}  distance {:.4} m  ({:.0} s)",
            r.env_steps, r.return_mean, r.return_std, r.distance_mean, r.wall_s
        );
    }
    println!("run {} done; model {}", s.dir.display(), s.model.display());
}

fn print_sim_bench(r: &serde_json::Value) {
    let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    let busy = r["timing_f64"]["other_cores_busy_fraction"].as_f64();
    println!("simulator            env steps/s (median)   best");
    println!(
        "faultflow f64        {:>20.0} {:>10.0}",
        f("env_steps_per_s"),
        f("env_steps_per_s_best")
    );
    println!(
        "faultflow f32        {:>20.0} {:>10.0}",
        f("env_steps_per_s_f32"),
        f("env_steps_per_s_f32_best")
    );
    let g = &r["gymnasium"];
    println!(
        "gymnasium Reacher-v5 {:>20.0} {}",
        g["env_steps_per_s"].as_f64().unwrap_or(f64::NAN),
        if g["measured_in_this_run"].as_bool() == Some(true) {
            "(this run)"
        } else {
            "(peers.md)"
        }
    );
    if let Some(raw) = g["raw_mj_step_x2_per_s"].as_f64() {
        println!("raw mj_step x2       {raw:>20.0} (this run)");
    }
    println!(
        "ratio faultflow f64 / gymnasium: {:.1}x; other cores busy during ours: {}",
        f("ratio_vs_gymnasium"),
        busy.map(|b| format!("{:.0}%", 100.0 * b))
            .unwrap_or("unknown".into())
    );
}

/// `FAULT=FILE` of `demo --rstar`; the fault must parse.
fn parse_rstar(s: &str) -> std::result::Result<(String, PathBuf), String> {
    let (f, p) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected FAULT=FILE"))?;
    faultflow_core::FaultSpec::parse(f).map_err(|e| format!("{f:?}: {e}"))?;
    Ok((f.to_string(), PathBuf::from(p)))
}
