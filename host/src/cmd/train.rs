//! `faultflow train`.

use anyhow::{Result, bail};
use faultflow_host::cfn::arms::ArmDistribution;
use faultflow_host::cfn::cli::{self as cfn_cli, CfnArgs, Common};
use faultflow_host::cfn::conditioned::ContextFeed;
use faultflow_host::env_name::{RewardArg, stored_env};
use faultflow_host::eval::EVAL_SEED;
use faultflow_host::rl::{self, HyperArgs, RunSpec};
use faultflow_host::train_loop::{Algo, Transfer};
use std::path::PathBuf;
use std::process::ExitCode;

/// Env steps of a run without `--steps` (a CFlowNet preset may have its own budget).
const DEFAULT_STEPS: u64 = 100_000;

/// Train a policy on an env (Stage 1) into a run folder.
///
/// The folder gets config.json, evals.csv (a greedy evaluation every --eval-every env
/// steps), checkpoint.bin (resume with --resume) and the exported actor model.json.
/// Defaults and their sources: docs/baselines.md.
#[derive(clap::Args)]
pub struct Args {
    /// Algorithm (cfn: CFlowNets, the default).
    #[arg(long, value_enum, default_value = "cfn")]
    algo: Algo,
    /// Env name (see below).
    #[arg(long, default_value = "normal")]
    env: String,
    /// Seed (networks, exploration, episodes).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Env steps [default: 100000; the cfn preset device-ctx: its own budget, 400000]
    #[arg(long)]
    steps: Option<u64>,
    #[command(flatten)]
    folder: RunFolderArgs,
    #[command(flatten)]
    eval: EvalArgs,
    #[command(flatten)]
    hyper: HyperArgs,
    #[command(flatten)]
    cfn: CfnArgs,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Evaluate every this many env steps.
    #[arg(long, default_value_t = 5000)]
    eval_every: u64,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// Seed of the evaluation episodes, the same episodes at every evaluation and for every
    /// algorithm
    #[arg(long, default_value_t = EVAL_SEED)]
    eval_seed: u64,
    /// Fresh episodes (past the --eval-episodes fixed ones) of an evaluation at the end of
    /// the run, written to final_eval.json (0: none)
    #[arg(long, default_value_t = 0)]
    final_episodes: usize,
    /// Reward convention (v2: the study's).
    #[arg(long, value_enum, default_value_t = RewardArg::V2)]
    reward: RewardArg,
    /// Stop training at the first evaluation whose mean return is at least this (the run
    /// then ends as at the end of its budget: checkpoint, final evaluation, model)
    #[arg(long, allow_hyphen_values = true)]
    stop_at_return: Option<f64>,
}

/// The run folder's flags (`train` and `adapt`).
#[derive(clap::Args)]
pub struct RunFolderArgs {
    /// Run folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its checkpoint (same config required).
    #[arg(long)]
    pub resume: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args {
        algo,
        env,
        seed,
        steps,
        folder: RunFolderArgs { out, resume, quiet },
        eval,
        hyper,
        mut cfn,
    } = args;
    let spec = match algo {
        Algo::Cfn => {
            cfn.hidden = cfn_cli::hidden_flag(hyper.hidden.as_deref())?;
            let common = Common {
                env: stored_env(&env)?,
                seed,
                // None: the preset's budget (100,000 but for device-ctx).
                steps,
                eval_every: Some(eval.eval_every),
                eval_episodes: Some(eval.eval_episodes),
                eval_seed: Some(eval.eval_seed),
                final_episodes: Some(eval.final_episodes),
            };
            if !matches!(eval.reward, RewardArg::V2) {
                bail!(
                    "--reward v5 is not available for cfn: its flow-form extensions read \
                     the v2 pre-step reward from the observation"
                );
            }
            let mut cfg = cfn_cli::config(&common, &cfn, None, Transfer::None, None)?;
            cfg.stop_at_return = eval.stop_at_return;
            cfn_cli::run(&cfg, &cfn, &out, resume, quiet)?;
            return Ok(ExitCode::SUCCESS);
        }
        Algo::Td3 | Algo::Ddpg | Algo::Sac | Algo::Ppo => {
            let steps = steps.unwrap_or(DEFAULT_STEPS);
            // The CFlowNet's --arms, --leave-out and --context, read the same way.
            let arms = match &cfn.arms {
                Some(a) => ArmDistribution::parse(a, cfn.leave_out)?,
                None if cfn.leave_out.is_some() => bail!("--leave-out needs --arms study"),
                None => None,
            };
            let context = cfn
                .context
                .as_deref()
                .map(ContextFeed::parse)
                .transpose()?
                .flatten();
            RunSpec {
                algo,
                env: stored_env(&env)?,
                reward: eval.reward,
                seed,
                steps,
                eval_every: eval.eval_every,
                eval_episodes: eval.eval_episodes,
                eval_seed: eval.eval_seed,
                final_episodes: eval.final_episodes,
                hyper: hyper.resolve(algo, steps)?,
                from: None,
                transfer: None,
                faultflow_version: env!("CARGO_PKG_VERSION").into(),
                stop_at_return: eval.stop_at_return,
                arms,
                context,
            }
        }
    };
    rl::train(&spec, &out, resume, quiet)?.print();
    Ok(ExitCode::SUCCESS)
}
