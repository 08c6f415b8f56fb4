//! `faultflow check`.

use anyhow::Result;
use faultflow_host::run::check::{self, State};
use std::path::PathBuf;
use std::process::ExitCode;

/// Verify a run folder, a sweep folder (every run below it) or a model file: checksums of
/// checkpoints, configs and exported actors, and that every file reads back. Prints one line
/// per file (sound, unchecked: written before checksums existed, or DAMAGED and why); exits
/// 1 when anything is damaged. Changes nothing.
#[derive(clap::Args)]
pub struct Args {
    /// Run folder, sweep folder or model file.
    path: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let findings = check::path(&args.path)?;
    let damaged = findings
        .iter()
        .filter(|f| matches!(f.state, State::Damaged(_)))
        .count();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&findings)?);
    } else {
        for f in &findings {
            let s = match &f.state {
                State::Sound => "sound".to_string(),
                State::Unchecked => "readable (no checksum)".to_string(),
                State::Damaged(why) => format!("DAMAGED: {why}"),
            };
            println!("{}  {s}", f.path.display());
        }
        println!("{} files, {damaged} damaged", findings.len());
    }
    Ok(if damaged == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
