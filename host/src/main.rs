//! The `faultflow` command line.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use faultflow_host::bench::sim::SimBench;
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
        /// Algorithm (cfn: CFlowNets).
        #[arg(long, value_enum)]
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
    /// Show the arm parameters an env name resolves to (JSON).
    Env {
        /// Env name, e.g. `rom`, `damping@0.5+actuator`, `structural~20000`.
        name: String,
        /// Env steps after the fault's onset (for progressive faults).
        #[arg(long, default_value_t = 0)]
        after: u64,
    },
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Evaluate every this many env steps.
    #[arg(long, default_value_t = 5000)]
    eval_every: u64,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// Seed of the evaluation episodes (the same episodes at every evaluation).
    #[arg(long, default_value_t = 1000)]
    eval_seed: u64,
    /// Reward convention (v2: the study's).
    #[arg(long, value_enum, default_value_t = RewardArg::V2)]
    reward: RewardArg,
}

#[derive(Subcommand)]
enum BenchCmd {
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
        } => {
            let spec = match algo {
                Algo::Cfn => bail!("cfn training lives in the cfn module"),
                Algo::Td3 | Algo::Ddpg | Algo::Sac | Algo::Ppo => RunSpec {
                    algo,
                    env: parse_env(&env).map(|_| env.clone())?,
                    reward: eval.reward,
                    seed,
                    steps,
                    eval_every: eval.eval_every,
                    eval_episodes: eval.eval_episodes,
                    eval_seed: eval.eval_seed,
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
        } => {
            parse_env(&env)?;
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
        } => {
            if episodes == 0 {
                bail!("--episodes must be positive");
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
            let out = out.unwrap_or_else(|| run.join("model.json"));
            rl::export(&run, &out)?;
            println!("wrote {}", out.display());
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
