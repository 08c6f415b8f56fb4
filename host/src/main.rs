//! The `faultflow` command line: parses the arguments and hands them to the subcommand's
//! module in `cmd`, which holds its flags and runs it.

mod cmd;

use clap::{Parser, Subcommand};
use faultflow_host::env_name::ENV_HELP;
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

/// The subcommands, in `--help` order, each `Variant => module` of `cmd/`: one list makes
/// both the enum clap parses (each one's help is its `Args`' doc comment) and the dispatch.
macro_rules! commands {
    ($($variant:ident => $module:ident),* $(,)?) => {
        #[derive(Subcommand)]
        #[allow(clippy::large_enum_variant)] // parsed once; boxing the flags buys nothing
        enum Cmd {
            $($variant(cmd::$module::Args),)*
        }

        impl Cmd {
            fn run(self) -> anyhow::Result<ExitCode> {
                match self {
                    $(Cmd::$variant(a) => cmd::$module::run(a),)*
                }
            }
        }
    };
}

commands! {
    SimCheck => sim_check,
    Bench => bench,
    Train => train,
    Adapt => adapt,
    Eval => eval,
    Export => export,
    Demo => demo,
    Identify => identify,
    PretrainRetrieval => pretrain_retrieval,
    Plot => plot,
    Sweep => sweep,
    Pilot => pilot,
    Report => report,
    Env => env,
    Check => check,
}

/// `faultflow … | head`: a reader that closes stdout early is not a crash. `println!` panics
/// on the broken pipe; exit quietly instead, with the status of a process killed by SIGPIPE.
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map_or("", String::as_str);
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(128 + 13);
        }
        default(info);
    }));
}

fn main() -> ExitCode {
    quiet_on_broken_pipe();
    faultflow_host::run::dir::die_with_parent();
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
    // The command runs on a worker of the thread pool, not beside it: a parallel step
    // (a CFlowNet update's two shares, the twin critics) then runs one half on this thread
    // and hands the other to the second worker, instead of this thread handing both off
    // and sleeping until they are done — a sleep and a wake-up fewer per update. Its
    // threads get the main thread's usual 8 MiB of stack (the command's frames now live
    // there), not a spawned thread's 2 MiB.
    let pool = rayon::ThreadPoolBuilder::new().stack_size(8 << 20).build();
    let result = match pool {
        Ok(pool) => pool.install(|| cli.command.run()),
        Err(_) => cli.command.run(),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
