//! The `faultflow` command line: parses the arguments and hands them to the subcommand's
//! module in `cmd`, which holds its flags and runs it.

mod cmd;

use clap::{Parser, Subcommand};
use faultflow_host::env::ENV_HELP;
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

/// The subcommands, in `--help` order; each one's help is its `Args`' doc comment.
#[derive(Subcommand)]
#[allow(clippy::large_enum_variant)] // parsed once; boxing the flags buys nothing
enum Cmd {
    SimCheck(cmd::sim_check::Args),
    Bench(cmd::bench::Args),
    Train(cmd::train::Args),
    Adapt(cmd::adapt::Args),
    Eval(cmd::eval::Args),
    Export(cmd::export::Args),
    Demo(cmd::demo::Args),
    PretrainRetrieval(cmd::pretrain_retrieval::Args),
    Plot(cmd::plot::Args),
    Sweep(cmd::sweep::Args),
    Report(cmd::report::Args),
    Env(cmd::env::Args),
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
    let result = match cli.command {
        Cmd::SimCheck(a) => cmd::sim_check::run(a),
        Cmd::Bench(a) => cmd::bench::run(a),
        Cmd::Train(a) => cmd::train::run(a),
        Cmd::Adapt(a) => cmd::adapt::run(a),
        Cmd::Eval(a) => cmd::eval::run(a),
        Cmd::Export(a) => cmd::export::run(a),
        Cmd::Demo(a) => cmd::demo::run(a),
        Cmd::PretrainRetrieval(a) => cmd::pretrain_retrieval::run(a),
        Cmd::Plot(a) => cmd::plot::run(a),
        Cmd::Sweep(a) => cmd::sweep::run(a),
        Cmd::Report(a) => cmd::report::run(a),
        Cmd::Env(a) => cmd::env::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
