//! `faultflow eval`.

use anyhow::{Context, Result, bail};
use faultflow_host::cfn::policy::{Readout, ReadoutOpts, eval_model};
use faultflow_host::env::{RewardArg, parse_env};
use faultflow_host::rl;
use std::path::PathBuf;
use std::process::ExitCode;

/// Evaluate an exported actor (model.json): mean dense return with a 95% interval.
#[derive(clap::Args)]
pub struct Args {
    /// Exported model.
    #[arg(long)]
    model: PathBuf,
    /// Env name.
    #[arg(long, default_value = "normal")]
    env: String,
    /// Episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the episodes (the default is the one every training run evaluates with).
    #[arg(long, default_value_t = faultflow_host::eval::EVAL_SEED)]
    seed: u64,
    /// Reward convention.
    #[arg(long, value_enum, default_value_t = RewardArg::V2)]
    reward: RewardArg,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// CFlowNet models: action read-out (argmax: the study's; mean: flow-weighted mean of
    /// the candidates; sample: ∝ F).
    #[arg(long, value_enum, default_value = "argmax")]
    readout: Readout,
    /// CFlowNet models: candidates per selection (default: the blob's evaluation M).
    #[arg(long, value_name = "M")]
    candidates: Option<u32>,
    /// CFlowNet models, argmax: local refinement with this many more candidates drawn
    /// around the argmax (the better of the two is taken; 0: none).
    #[arg(long, value_name = "M2", default_value_t = 0)]
    refine: u32,
    /// Half-width of the refinement box around the argmax (clipped to the action box).
    #[arg(long, value_name = "W", default_value_t = 0.25)]
    refine_width: f32,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args {
        model,
        env,
        episodes,
        seed,
        reward,
        json,
        readout,
        candidates,
        refine,
        refine_width,
    } = args;
    if episodes == 0 {
        bail!("--episodes must be positive");
    }
    parse_env(&env)?;
    let head =
        std::fs::read(&model).with_context(|| format!("cannot read model {}", model.display()))?;
    if head.starts_with(&faultflow_core::bundle::MAGIC) {
        let ev = eval_model(
            &model,
            &env,
            reward.into(),
            episodes,
            seed,
            ReadoutOpts {
                readout,
                candidates,
                refine,
                refine_width,
            },
        )?;
        if json {
            println!("{}", serde_json::to_string_pretty(&ev)?);
        } else {
            println!(
                "{} on {env}: return {:.2} ± {:.2} (95% CI, {episodes} episodes), final distance {:.3} m",
                model.display(),
                ev.ret.mean,
                ev.ret.ci95,
                ev.distance.mean
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    let mut policy = rl::load_model(&model)?;
    let cfg = faultflow_core::env::EnvConfig {
        faults: parse_env(&env)?,
        convention: reward.into(),
        ..Default::default()
    };
    let e = faultflow_host::eval::evaluate(policy.as_mut(), &cfg, episodes, seed)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&e)?);
    } else {
        println!(
            "{}: return {:.3} ± {:.3} (95% CI, {} episodes), final distance {:.4} m",
            env, e.ret.mean, e.ret.ci95, episodes, e.distance.mean
        );
    }
    Ok(ExitCode::SUCCESS)
}
