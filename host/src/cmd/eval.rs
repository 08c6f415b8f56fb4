//! `faultflow eval`.

use anyhow::{Result, bail};
use faultflow_core::plan::PlanConfig;
use faultflow_host::cfn::policy::{ContextSource, Readout, ReadoutOpts};
use faultflow_host::env_name::{RewardArg, parse_env};
use faultflow_host::planned::{PlanEval, PlanModel};
use faultflow_host::run::model_file::{self, Kind};
use std::path::PathBuf;
use std::process::ExitCode;

/// Evaluate an exported model (a CFlowNet blob or a baseline's model.json, or a run folder's
/// model): mean dense return with a 95% interval.
#[derive(clap::Args)]
pub struct Args {
    /// Exported model, or a run folder (its model.ffpb or model.json).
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
    /// Conditioned CFlowNet models: the fault context they read, clamped to the range they
    /// were trained on: oracle (the default: the true context of the env's arm at every step,
    /// so a progressive fault moves it) or healthy (the healthy arm's: the policy never told).
    #[arg(long, value_enum)]
    context: Option<ContextSource>,
    /// Conditioned CFlowNet models: an identification error on the context, Gaussian noise
    /// of this std (normalised units) drawn per episode and per step, as `--context
    /// noisy:SIGMA` trains with (0: none).
    #[arg(long, value_name = "SIGMA", default_value_t = 0.0)]
    context_noise: f32,
    /// Any model: act as the firmware does, the model's action a proposal to the planner
    /// on the identified plant (identified: the core's identifier from the arm's own
    /// transitions, starting from the healthy arm; oracle: the arm's true model).
    #[arg(long, value_enum, value_name = "MODEL")]
    plan: Option<PlanModel>,
    /// With --plan: rollouts per tick.
    #[arg(long, default_value_t = PlanConfig::DEFAULT.samples, value_name = "K")]
    plan_samples: u32,
    /// With --plan: steps per rollout.
    #[arg(long, default_value_t = PlanConfig::DEFAULT.horizon, value_name = "H")]
    plan_horizon: u32,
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
        context,
        context_noise,
        plan,
        plan_samples,
        plan_horizon,
    } = args;
    if episodes == 0 {
        bail!("--episodes must be positive");
    }
    parse_env(&env)?;
    if plan.is_none()
        && (plan_samples != PlanConfig::DEFAULT.samples
            || plan_horizon != PlanConfig::DEFAULT.horizon)
    {
        bail!("--plan-samples and --plan-horizon need --plan identified|oracle");
    }
    let opts = ReadoutOpts {
        readout,
        candidates,
        refine,
        refine_width,
        context,
        context_noise,
        plan: plan.map(|model| PlanEval {
            plan: PlanConfig {
                samples: plan_samples,
                horizon: plan_horizon,
                ..PlanConfig::DEFAULT
            },
            model,
            seed: seed ^ faultflow_core::plan::STREAM,
        }),
    };
    let model = model_file::resolve(&model)?;
    let (kind, ev) = model_file::evaluate(&model, &env, reward.into(), 0, episodes, seed, opts)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&ev)?);
        return Ok(ExitCode::SUCCESS);
    }
    // The two kinds have always had their own summary line (precision, the model named).
    match kind {
        Kind::Blob => println!(
            "{} on {env}: return {:.2} ± {:.2} (95% CI, {episodes} episodes), final distance {:.3} m",
            model.display(),
            ev.ret.mean,
            ev.ret.ci95,
            ev.distance.mean
        ),
        Kind::Actor => println!(
            "{}: return {:.3} ± {:.3} (95% CI, {} episodes), final distance {:.4} m",
            env, ev.ret.mean, ev.ret.ci95, episodes, ev.distance.mean
        ),
    }
    Ok(ExitCode::SUCCESS)
}
