//! `faultflow sim-check`.

use anyhow::{Context, Result};
use faultflow_host::reference::BUNDLED;
use faultflow_host::sim_check::{self, Precision};
use std::path::PathBuf;
use std::process::ExitCode;

/// Replay MuJoCo reference trajectories and check our simulator against them.
///
/// Each file's own `params` define the arm, so any variant generated the same way can be
/// checked (tools/make_reference.py writes such files with your own MuJoCo). With no file,
/// the ten bundled files (the study's five variants as its text has them, and its five coded
/// faults: rom-xml, damping-xml, actuator-xml, structural-xml, structural-l-xml) are checked.
/// Exits with status 1 when any error exceeds its gate.
#[derive(clap::Args)]
pub struct Args {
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
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args {
        mut files,
        reference,
        precision,
        json,
    } = args;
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
