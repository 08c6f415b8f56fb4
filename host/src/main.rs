//! The `faultflow` command line.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use faultflow_host::bench::sim::SimBench;
use faultflow_host::env::{ENV_HELP, parse_env};
use faultflow_host::reference::BUNDLED;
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
    /// The main job on built-in defaults: Stage 1 on the healthy arm (device preset), then
    /// each of the study's four faults adapted with params+buffer; prints a table and writes
    /// demo.png, demo.csv and demo.json. Rerunning continues where it stopped.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "runs/demo")]
        out: PathBuf,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Stage 1 env steps on the healthy arm.
        #[arg(long, default_value_t = 20_000)]
        stage1_steps: u64,
        /// Stage 3 env steps per fault.
        #[arg(long, default_value_t = 10_000)]
        adapt_steps: u64,
        /// Evaluate every this many env steps.
        #[arg(long, default_value_t = 2_500)]
        eval_every: u64,
        /// Faults, comma-separated env names.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "rom,damping,actuator,structural"
        )]
        faults: Vec<String>,
        /// No progress bars.
        #[arg(long)]
        quiet: bool,
        #[command(flatten)]
        cfn: faultflow_host::cfn::cli::CfnArgs,
    },
    /// Stage 1: train an agent on an env (default the healthy arm).
    ///
    /// Writes a run folder: config.json (every hyperparameter), evals.csv (greedy dense
    /// return every --eval-every env steps), checkpoint.bin (atomic; --resume continues
    /// bit-identically) and model.ffpb (the core's model blob).
    Train {
        #[command(flatten)]
        run: RunArgs,
        #[command(flatten)]
        cfn: faultflow_host::cfn::cli::CfnArgs,
    },
    /// Stage 3: continue a Stage 1 run on a faulty arm.
    Adapt {
        /// The Stage 1 run folder.
        #[arg(long, value_name = "RUN")]
        from: PathBuf,
        /// What to take over: network parameters, parameters and the replay contents, or
        /// nothing (train from scratch, for reference).
        #[arg(long, value_enum, default_value = "params+buffer")]
        transfer: faultflow_host::cfn::train::Transfer,
        #[command(flatten)]
        run: RunArgs,
        #[command(flatten)]
        cfn: faultflow_host::cfn::cli::CfnArgs,
    },
    /// Evaluate a model blob: greedy dense return with a 95% confidence interval.
    Eval {
        /// Model blob (model.ffpb of a run, or from `faultflow export`).
        #[arg(long)]
        model: PathBuf,
        /// Env name (see below).
        #[arg(long, default_value = "normal")]
        env: String,
        /// Episodes.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Seed of the evaluation episodes.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Action read-out: argmax (the study's), mean (flow-weighted mean of the
        /// candidates), sample (∝ F).
        #[arg(long, value_enum, default_value = "argmax")]
        readout: faultflow_host::cfn::train::Readout,
    },
    /// Write the model blob of a run's latest checkpoint.
    Export {
        /// Run folder.
        #[arg(long)]
        run: PathBuf,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Pre-train a retrieval network G(s', a) -> s on random-action transitions.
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
    /// Show the arm parameters an env name resolves to (JSON).
    Env {
        /// Env name, e.g. `rom`, `damping@0.5+actuator`, `structural~20000`.
        name: String,
        /// Env steps after the fault's onset (for progressive faults).
        #[arg(long, default_value_t = 0)]
        after: u64,
    },
}

/// Settings every training run shares.
#[derive(clap::Args, Clone, Debug)]
struct RunArgs {
    /// Algorithm.
    #[arg(long, default_value = "cfn", value_parser = ["cfn"])]
    algo: String,
    /// Env name: normal, rom, damping, actuator, structural, with severities, couplings and
    /// ramps (see `faultflow --help`).
    #[arg(long, default_value = "normal")]
    env: String,
    /// Seed of everything in the run.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Env steps to train (default: the preset's, 100,000).
    #[arg(long)]
    steps: Option<u64>,
    /// Evaluate every this many env steps (default 5,000).
    #[arg(long)]
    eval_every: Option<u64>,
    /// Episodes per evaluation (default 10).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Run folder.
    #[arg(long)]
    out: PathBuf,
    /// Continue the run in --out from its checkpoint.
    #[arg(long)]
    resume: bool,
    /// No progress bar; print only the summary.
    #[arg(long)]
    quiet: bool,
}

impl RunArgs {
    fn common(&self) -> faultflow_host::cfn::cli::Common {
        faultflow_host::cfn::cli::Common {
            env: self.env.clone(),
            seed: self.seed,
            steps: self.steps,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
        }
    }
}

fn run_cfn(
    run: &RunArgs,
    cfn: &faultflow_host::cfn::cli::CfnArgs,
    transfer: faultflow_host::cfn::train::Transfer,
    from: Option<String>,
) -> Result<ExitCode> {
    use faultflow_host::cfn::{cli, train};
    parse_env(&run.env)?;
    let cfg = cli::config(&run.common(), cfn, transfer, from)?;
    let summary = train::train(
        &cfg,
        &train::RunOptions {
            out: run.out.clone(),
            resume: run.resume,
            quiet: run.quiet,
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

#[derive(Subcommand)]
enum BenchCmd {
    /// CFlowNet update and action selection at the paper preset, the device preset and the
    /// reduced setting of peers.md, vs the reference PyTorch code's times measured there.
    Cfn {
        /// Print the JSON object (keys `update_ms_paper`, `select_ms_paper`,
        /// `update_ms_device`, `select_us_device`, `train_env_steps_per_s_device`,
        /// `peak_rss_mb`, ratios) instead of a summary.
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
    match run(Cli::parse()) {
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
        Cmd::Demo {
            out,
            seed,
            stage1_steps,
            adapt_steps,
            eval_every,
            faults,
            quiet,
            cfn,
        } => {
            for f in &faults {
                parse_env(f)?;
            }
            if stage1_steps == 0 || adapt_steps == 0 || eval_every == 0 {
                bail!("--stage1-steps, --adapt-steps and --eval-every must be positive");
            }
            faultflow_host::cfn::demo::run(&faultflow_host::cfn::demo::Demo {
                out,
                seed,
                stage1_steps,
                adapt_steps,
                eval_every,
                faults,
                cfn,
                quiet,
            })?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Train { run, cfn } => {
            run_cfn(&run, &cfn, faultflow_host::cfn::train::Transfer::None, None)
        }
        Cmd::Adapt {
            from,
            transfer,
            run,
            cfn,
        } => {
            if !from.join("config.json").exists() {
                bail!(
                    "--from {}: not a run folder (no config.json)",
                    from.display()
                );
            }
            run_cfn(&run, &cfn, transfer, Some(from.display().to_string()))
        }
        Cmd::Eval {
            model,
            env,
            episodes,
            seed,
            json,
            readout,
        } => {
            parse_env(&env)?;
            if episodes == 0 {
                bail!("--episodes must be positive");
            }
            let ev = faultflow_host::cfn::train::eval_model(&model, &env, episodes, seed, readout)?;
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
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Export { run, out } => {
            let n = faultflow_host::cfn::train::export(&run, &out)?;
            println!("{}: {n} bytes", out.display());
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
