//! `faultflow bench ...`: one subcommand per benchmark; each benchmark's flags, its run and
//! its typed report (which prints itself) are in `faultflow_host::bench`.

use anyhow::Result;
use clap::Subcommand;
use faultflow_host::bench;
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
        #[command(flatten)]
        bench: bench::core::CoreBench,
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
        #[command(flatten)]
        bench: bench::cfn::CfnBench,
    },
    /// Training env steps per second of the baselines (one update per env step).
    Rl {
        /// Print a JSON object.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        bench: bench::rl::RlBench,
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
        #[command(flatten)]
        bench: bench::sim::SimBench,
    },
}

/// Prints a bench report with the machine it ran on: its JSON with `--json` (the report's
/// keys and `machine`), else the machine's line and the report's own summary.
fn emit<R: serde::Serialize + std::fmt::Display>(json: bool, report: &R) -> Result<()> {
    let machine = bench::machine::Machine::now();
    if json {
        let stamped = bench::machine::Stamped { report, machine };
        println!("{}", serde_json::to_string_pretty(&stamped)?);
    } else {
        println!("{machine}");
        print!("{report}");
    }
    Ok(())
}

pub fn run(args: Args) -> Result<ExitCode> {
    match args.what {
        BenchCmd::Rl { json, bench } => emit(json, &bench::rl::run(&bench)?)?,
        BenchCmd::Cfn { json, bench } => emit(json, &bench::cfn::run(&bench)?)?,
        BenchCmd::Core { json, bench } => emit(json, &bench::core::run(&bench)?)?,
        BenchCmd::Ttq { json, bench } => emit(json, &bench::ttq::run(&bench)?)?,
        BenchCmd::Sim { json, bench } => emit(json, &bench::sim::run(&bench)?)?,
    }
    Ok(ExitCode::SUCCESS)
}
