//! `faultflow demo`: its flags; the demo itself is `faultflow_host::demo`.

use anyhow::Result;
use faultflow_host::cfn::cli::CfnArgs;
use faultflow_host::demo::{self, DEFAULT_FAULTS, Demo};
use std::path::PathBuf;
use std::process::ExitCode;

/// The main job on built-in defaults: the device blob on the firmware's own code path
/// (desktop board, the Cortex-M4F's per-tick budget), each fault at a severity that hurts,
/// injected mid-episode and never announced. On the same episodes: the firmware's defaults
/// (it detects the fault, identifies the arm and plans on it; fine-tuning only as the
/// fallback), the oracle (the same, planning on the true arm), the study's fine-tuning loop
/// (the old adaptation), the same blob frozen and on the healthy arm, R* (the host's best
/// policy for that arm), zero and random action. Prints the table (recovery y over episodes
/// 5–25 and 150–200 after the fault, the ticks to detection, whether the fallback started)
/// and writes demo.png (the fault and its detection marked), demo.csv (per seed), demo.json
/// (means), episodes.csv.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Device blob (default: the shipped firmware-sim/blobs/reacher-h56-log.ffpb, which
    /// `faultflow train --algo cfn --preset device-log --seed 0 --steps 200000` made).
    #[arg(long, value_name = "FILE", conflicts_with = "train_steps")]
    blob: Option<PathBuf>,
    /// Train Stage 1 on the host first for this many env steps (device-log preset unless
    /// --preset says otherwise; H 56 takes ≈ 10–20 min per 100k steps here) and run its blob.
    /// R* is built in only for the shipped blob (see --rstar).
    #[arg(long, default_value_t = 0, value_name = "STEPS")]
    train_steps: u64,
    /// Faults (env-name syntax, comma-separated: write two-value edits per entry, e.g.
    /// `damping[0]=2+damping[1]=7`).
    #[arg(long, value_delimiter = ',', default_value = DEFAULT_FAULTS)]
    faults: Vec<String>,
    /// Seeds 0..N (env draws and the firmware's).
    #[arg(long, default_value_t = 3, value_name = "N")]
    seeds: u64,
    /// Healthy episodes before the fault.
    #[arg(long, default_value_t = 20, value_name = "N")]
    healthy_episodes: u32,
    /// Episodes after the fault (1 s of robot time each); y is read over episodes
    /// 150–200 after it.
    #[arg(long, default_value_t = 200, value_name = "N")]
    episodes: u32,
    /// R* blob of a fault, as FAULT=FILE (repeatable): the run of the blob adapted on the
    /// host to that arm (`faultflow adapt --from RUN --env FAULT --transfer params+buffer`,
    /// its model.ffpb). Built in for the shipped blob at the default faults, structural@2,
    /// rom-xml, damping-xml and actuator-xml.
    #[arg(long, value_name = "FAULT=FILE", value_parser = parse_rstar)]
    rstar: Vec<(String, PathBuf)>,
    /// Instead: find each kind's smallest severity where the frozen blob loses at least
    /// this fraction of its healthy return (e.g. 0.3), print it and write
    /// severities.json.
    #[arg(long, value_name = "LOSS")]
    find_severities: Option<f64>,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    cfn: CfnArgs,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let d = Demo {
        rstar: args.rstar,
        out: args.out,
        blob: args.blob,
        train_steps: args.train_steps,
        cfn: args.cfn,
        faults: args.faults,
        seeds: args.seeds,
        healthy: args.healthy_episodes,
        after: args.episodes,
        quiet: args.quiet,
    };
    match args.find_severities {
        Some(loss) => {
            demo::find_severities(&d, loss)?;
        }
        None => {
            demo::run(&d)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `FAULT=FILE` of `demo --rstar`; the fault must parse.
fn parse_rstar(s: &str) -> std::result::Result<(String, PathBuf), String> {
    let (f, p) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected FAULT=FILE"))?;
    faultflow_host::env_name::parse_env(f).map_err(|e| e.to_string())?;
    Ok((f.to_string(), PathBuf::from(p)))
}
