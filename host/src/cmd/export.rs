//! `faultflow export`.

use anyhow::Result;
use faultflow_host::run::config::RunConfig;
use faultflow_host::{cfn, rl};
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
    match RunConfig::read(&run)? {
        RunConfig::Cfn(cfg) => {
            let out = out.unwrap_or_else(|| run.join("model.ffpb"));
            let n = cfn::train::export(&cfg, &run, &out)?;
            println!("wrote {} ({n} bytes)", out.display());
        }
        RunConfig::Rl(spec) => {
            let out = out.unwrap_or_else(|| run.join("model.json"));
            rl::export(&spec, &run, &out)?;
            println!("wrote {}", out.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
