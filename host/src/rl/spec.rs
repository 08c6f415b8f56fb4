//! The run spec of a baseline run: everything its `config.json` records.

use super::hyper::Hyper;
use super::loop_config::LoopConfig;
use crate::cfn::arms::{ArmDistribution, ArmSampler};
use crate::cfn::conditioned::ContextFeed;
use crate::train_loop::{Algo, Transfer};
use anyhow::{Context, Result, bail};
use faultflow_core::env::EnvConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Everything `config.json` records about a baseline run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Algorithm.
    pub algo: Algo,
    /// Env name.
    pub env: String,
    /// Reward convention (`v2` or `v5`).
    pub reward: crate::env_name::RewardArg,
    /// Seed.
    pub seed: u64,
    /// Env steps in all.
    pub steps: u64,
    /// Evaluate every this many env steps.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Seed of the evaluation episodes (the same for every evaluation).
    pub eval_seed: u64,
    /// Fresh episodes of the evaluation at the end of the run (`final_eval.json`; 0: none).
    /// Left out of `config.json` when 0, so runs made before it existed resume unchanged.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub final_episodes: usize,
    /// Hyperparameters.
    pub hyper: Hyper,
    /// Stage-1 run adapted from (`adapt`), if any.
    pub from: Option<PathBuf>,
    /// Transfer from `from`.
    pub transfer: Option<Transfer>,
    /// faultflow version.
    pub faultflow_version: String,
    /// Stop once an evaluation's mean return is at least this (`--stop-at-return`; `None`:
    /// the whole budget). Left out of `config.json` when unset, so older runs resume.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_at_return: Option<f64>,
    /// Where training episodes take their arm (`--arms`; `None`: every episode on `env`; with
    /// a distribution `env` is only the evaluations' arm). Left out when unset, so older runs
    /// resume.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arms: Option<ArmDistribution>,
    /// The fault context fed to a conditioned learner (`--context`; `None`: unconditioned).
    /// Off-policy algorithms only. Left out when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub context: Option<ContextFeed>,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl RunSpec {
    /// The spec in the `config.json` of the run folder `dir` (read as JSON `v`).
    pub fn from_json(dir: &Path, v: serde_json::Value) -> Result<RunSpec> {
        serde_json::from_value(v)
            .with_context(|| format!("{} is not a td3/ddpg/sac/ppo run", dir.display()))
    }

    /// The env configuration (dense reward).
    pub fn env_config(&self) -> Result<EnvConfig> {
        Ok(EnvConfig {
            faults: crate::env_name::parse_env(&self.env)?,
            convention: self.reward.into(),
            ..EnvConfig::default()
        })
    }

    /// What the training loops need (the evaluation settings checked).
    pub fn loop_config(&self) -> Result<LoopConfig> {
        if self.eval_every == 0 {
            bail!("--eval-every must be positive");
        }
        if self.eval_episodes == 0 {
            bail!("--eval-episodes must be positive");
        }
        crate::train_loop::check_stop_at(self.stop_at_return)?;
        self.check_conditioning()?;
        Ok(LoopConfig {
            env: self.env_config()?,
            seed: self.seed,
            steps: self.steps,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            eval_seed: self.eval_seed,
            // Stage 3 scores the transferred (or fresh) policy before its first update.
            eval_at_start: self.from.is_some(),
            final_episodes: self.final_episodes,
            arms: self.arms.as_ref().map(ArmSampler::new).transpose()?,
            context: self.context,
        })
    }

    /// Refuses `--arms` and `--context` where they are not built: PPO (on-policy, its own
    /// loop) and a Stage-3 run (adapting a conditioned baseline is not built).
    pub fn check_conditioning(&self) -> Result<()> {
        if self.arms.is_none() && self.context.is_none() {
            return Ok(());
        }
        if self.algo == Algo::Ppo {
            bail!(
                "--arms and --context are for the off-policy algorithms (td3, ddpg, sac), not ppo"
            );
        }
        if self.from.is_some() {
            bail!("adapting a baseline trained with --arms or --context is not built");
        }
        if let Some(c) = &self.context {
            c.check()?;
        }
        Ok(())
    }

    /// Whether the learner reads the fault context.
    pub fn conditioned(&self) -> bool {
        self.context.is_some()
    }
}
