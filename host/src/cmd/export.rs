//! `faultflow export`.

use anyhow::Result;
use faultflow_host::rl;
use std::path::PathBuf;
use std::process::ExitCode;

/// Export a run's actor from its latest checkpoint.
#[derive(clap::Args)]
pub struct Args {
    /// Run folder.
    #[arg(long)]
    run: PathBuf,
    /// Output file (default RUN/model.json).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args { run, out } = args;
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
