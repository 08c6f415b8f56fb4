//! `faultflow adapt`.

use super::train::RunFolderArgs;
use anyhow::Result;
use faultflow_host::cfn::cli::{self as cfn_cli, CfnArgs, Common};
use faultflow_host::env::stored_env;
use faultflow_host::rl;
use faultflow_host::run_config::RunConfig;
use faultflow_host::train_loop::Transfer;
use std::path::PathBuf;
use std::process::ExitCode;

/// Adapt a Stage-1 run to a (faulted) env (Stage 3), into a new run folder.
#[derive(clap::Args)]
pub struct Args {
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
    /// Random-action warm-up steps (off-policy; default: 0 with a transfer, else as `train`:
    /// TD3/DDPG 1000, SAC 100, or a tenth of --steps if less).
    #[arg(long)]
    start_steps: Option<u64>,
    #[command(flatten)]
    folder: RunFolderArgs,
    /// Hidden width of a CFlowNet run (must match the Stage-1 run).
    #[arg(long)]
    hidden: Option<usize>,
    #[command(flatten)]
    cfn: CfnArgs,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args {
        from,
        env,
        transfer,
        seed,
        steps,
        start_steps,
        folder: RunFolderArgs { out, resume, quiet },
        hidden,
        mut cfn,
    } = args;
    let env = stored_env(&env)?;
    let from_cfg = faultflow_host::run::read_config(&from)
        .map_err(|e| anyhow::anyhow!("--from {}: not a run folder ({e:#})", from.display()))?;
    match RunConfig::from_json(&from, from_cfg)? {
        RunConfig::Cfn(src) => {
            cfn.hidden = hidden.or(Some(src.hidden));
            if cfn.preset.is_none() {
                cfn.preset = Some(src.preset);
            }
            let common = Common {
                env: env.clone(),
                seed,
                steps: Some(steps),
                eval_every: Some(src.eval_every),
                eval_episodes: Some(src.eval_episodes),
                eval_seed: Some(src.eval_seed),
            };
            let from = Some(from.display().to_string());
            cfn_cli::run(&common, &cfn, transfer, from, &out, resume, quiet)?;
        }
        RunConfig::Rl(src) => rl::adapt(
            src,
            &from,
            &env,
            seed,
            steps,
            transfer,
            start_steps,
            &out,
            resume,
            quiet,
        )?
        .print(),
    }
    Ok(ExitCode::SUCCESS)
}
