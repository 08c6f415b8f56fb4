//! `faultflow bench ...`: the flags of each benchmark; the benchmarks and their typed
//! reports (which print themselves) are in `faultflow_host::bench`.

use anyhow::{Result, bail};
use clap::Subcommand;
use faultflow_host::bench;
use faultflow_host::train_loop::Algo;
use std::process::ExitCode;

/// Throughput benchmarks.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: BenchCmd,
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
    /// times measured there (fixed times: the machine's speed drifts, so for same-run ratios
    /// run tools/peers/cfn-bracket.sh, PyTorch before and after this bench).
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
    /// Time to quality: trains each algorithm from scratch on the healthy arm at its preset
    /// until the mean return over --eval-episodes fixed episodes (evaluated every
    /// --eval-every env steps, off the training clock) reaches each --targets value, and does
    /// the same for Stable-Baselines3 SAC and TD3 on gymnasium's Reacher-v5
    /// (tools/peers/sb3_ttq.py, embedded) when --python has their packages; prints env steps,
    /// wall and CPU seconds per target and the ratios. About 30 minutes, 25 of them the
    /// peers'.
    Ttq {
        /// Print the JSON object (keys `ours`, `peers`, `ratios`, …) instead of a summary.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        bench: bench::ttq::TtqBench,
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

/// Prints a bench report: its JSON with `--json`, else its own summary.
fn emit<R: serde::Serialize + std::fmt::Display>(json: bool, report: &R) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        print!("{report}");
    }
    Ok(())
}

pub fn run(args: Args) -> Result<ExitCode> {
    match args.what {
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
            let report = bench::rl::run(&algos, steps, repeats, sb3_td3)?;
            emit(json, &report)?;
        }
        BenchCmd::Cfn {
            json,
            repeats,
            skip_paper_update,
            train_steps,
            seed,
        } => {
            let r = bench::cfn::run(&bench::cfn::CfnBench {
                repeats,
                skip_paper_update,
                train_steps,
                seed,
            })?;
            emit(json, &r)?;
        }
        BenchCmd::Core {
            json,
            candidates,
            repeats,
            seed,
        } => {
            let r = bench::core::run(&bench::core::CoreBench {
                candidates,
                repeats,
                seed,
            })?;
            emit(json, &r)?;
        }
        BenchCmd::Ttq { json, bench } => {
            let r = bench::ttq::run(&bench)?;
            emit(json, &r)?;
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
            let report = bench::sim::run(&bench::sim::SimBench {
                steps,
                repeats,
                gymnasium: !no_gymnasium,
                gymnasium_steps,
            })?;
            emit(json, &report)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
