//! `faultflow adapt`.

use super::train::RunFolderArgs;
use anyhow::Result;
use faultflow_host::cfn::cli::{self as cfn_cli, CfnArgs, Common};
use faultflow_host::env_name::stored_env;
use faultflow_host::eval::EVAL_SEED;
use faultflow_host::rl;
use faultflow_host::run::config::RunConfig;
use faultflow_host::train_loop::{
    EvalProtocol, FINAL_EVAL_EPISODES, STAGE3_EVAL_EPISODES, STAGE3_EVAL_EVERY, Transfer,
};
use std::path::PathBuf;
use std::process::ExitCode;

/// Adapt a Stage-1 run to a (faulted) env (Stage 3), into a new run folder.
///
/// Every algorithm is evaluated the same way: the greedy policy at step 0 (before any update,
/// on the faulted arm), then every --eval-every env steps on --eval-episodes fixed episodes
/// (evals.csv), and at the end on --final-episodes fresh ones (final_eval.json), all from the
/// evaluation episodes of --eval-seed, which are the same whatever the algorithm.
#[derive(clap::Args)]
pub struct Args {
    /// The Stage-1 run folder.
    #[arg(long)]
    from: PathBuf,
    /// Env name of the faulted arm, e.g. rom.
    #[arg(long)]
    env: String,
    /// What to carry over from the Stage-1 run: none (a fresh learner with the source's
    /// architecture and hyperparameters, trained from scratch), params (its networks), or
    /// params+buffer (also its replay buffer; not PPO, which keeps none).
    #[arg(long, value_enum, default_value_t = Transfer::Params)]
    transfer: Transfer,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Env steps.
    #[arg(long, default_value_t = 100_000)]
    steps: u64,
    /// Evaluate every this many env steps (and at step 0).
    #[arg(long, default_value_t = STAGE3_EVAL_EVERY)]
    eval_every: u64,
    /// Fixed episodes per evaluation.
    #[arg(long, default_value_t = STAGE3_EVAL_EPISODES)]
    eval_episodes: usize,
    /// Seed of the evaluation episodes (the same episodes for every algorithm).
    #[arg(long, default_value_t = EVAL_SEED)]
    eval_seed: u64,
    /// Fresh episodes (past the fixed ones) of the evaluation at the end, written to
    /// final_eval.json (0: none).
    #[arg(long, default_value_t = FINAL_EVAL_EPISODES)]
    final_episodes: usize,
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
        eval_every,
        eval_episodes,
        eval_seed,
        final_episodes,
        start_steps,
        folder: RunFolderArgs { out, resume, quiet },
        hidden,
        mut cfn,
    } = args;
    let env = stored_env(&env)?;
    let evals = EvalProtocol {
        every: eval_every,
        episodes: eval_episodes,
        seed: eval_seed,
        final_episodes,
    };
    let from_cfg = faultflow_host::run::dir::read_config(&from)
        .map_err(|e| anyhow::anyhow!("--from {}: not a run folder ({e:#})", from.display()))?;
    match RunConfig::from_json(&from, from_cfg)? {
        RunConfig::Cfn(src) => {
            cfn.hidden = hidden.or(Some(src.hidden));
            let common = Common {
                env: env.clone(),
                seed,
                steps: Some(steps),
                eval_every: Some(evals.every),
                eval_episodes: Some(evals.episodes),
                eval_seed: Some(evals.seed),
                final_episodes: Some(evals.final_episodes),
            };
            let from = Some(from.display().to_string());
            // Unset flags take the source run's values (its preset and every flag it had).
            let cfg = cfn_cli::config(&common, &cfn, Some(&src), transfer, from)?;
            cfn_cli::run(&cfg, &cfn, &out, resume, quiet)?;
        }
        RunConfig::Rl(src) => rl::adapt(
            src,
            &from,
            &env,
            seed,
            steps,
            transfer,
            evals,
            start_steps,
            &out,
            resume,
            quiet,
        )?
        .print(),
    }
    Ok(ExitCode::SUCCESS)
}
