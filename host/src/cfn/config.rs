//! A CFlowNet run's hyperparameters (`config.json`), its presets and their checks.

use super::arms::{ArmDistribution, ArmSampler};
use super::conditioned::ContextFeed;
use super::step::StepConfig;
use crate::train_loop::Transfer;
use crate::width::{self};
use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::env::{EnvConfig, RewardKind};
use faultflow_core::{FlowForm, ReacherParams};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Every hyperparameter of a CFlowNet run (written to `config.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CfnConfig {
    /// Always "cfn".
    pub algo: String,
    /// Preset the defaults came from.
    pub preset: String,
    /// Env (fault spec).
    pub env: String,
    /// Seed of everything.
    pub seed: u64,
    /// Env steps to train.
    pub steps: u64,
    /// Hidden width of both networks.
    pub hidden: usize,
    /// Flow-matching step settings (K, rewards, optimisers).
    pub step: StepConfig,
    /// Candidates per action selection while training (∝ F).
    pub explore_candidates: u32,
    /// Candidates per action selection in evaluation (argmax).
    pub eval_candidates: u32,
    /// Episodes per minibatch.
    pub batch_episodes: usize,
    /// Ring capacity in episodes.
    pub buffer_episodes: usize,
    /// One update every this many env steps.
    pub update_every: usize,
    /// Episodes before the first update.
    pub warmup_episodes: usize,
    /// The retrieval network is fine-tuned on episodes whose index is a multiple of this.
    pub retrieval_every: usize,
    /// Random-action env steps of retrieval pre-training (0: none).
    pub pretrain_steps: u64,
    /// Evaluate every this many env steps.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Seed of the evaluation episodes (the same at every evaluation).
    pub eval_seed: u64,
    /// Fresh episodes of the evaluation at the end of the run (`final_eval.json`; 0: none).
    /// Left out of `config.json` when 0, so runs made before it existed resume unchanged.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub final_episodes: usize,
    /// Checkpoint every this many episodes.
    pub checkpoint_episodes: u64,
    /// Stage 3: what is taken over from `from`.
    pub transfer: Transfer,
    /// Stage 3: the Stage 1 run folder.
    pub from: Option<String>,
    /// Polyak average of the flow network, `w̄ ← τ·w̄ + (1 − τ)·w` after every update
    /// (0: off). Evaluations, the exported model and a transfer use `w̄`: flow matching's
    /// targets are Monte-Carlo log-sum-exps, so the live weights wander around the fixed point
    /// and the average sits closer to it. Left out of `config.json` when off, so runs made
    /// before it existed resume unchanged.
    #[serde(default, skip_serializing_if = "is_off")]
    pub ema: f32,
    /// Stop once an evaluation's mean return is at least this (`--stop-at-return`; `None`:
    /// the whole budget). Left out of `config.json` when unset, like `ema`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_at_return: Option<f64>,
    /// Training arms (`--arms`): with a distribution every episode draws a fresh arm from a
    /// stream of the seed and the episode index ([`super::arms`]), and `env` is only the
    /// evaluations' arm; `None`: every episode on `env`. Left out of `config.json` when
    /// unset, like `ema`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arms: Option<ArmDistribution>,
    /// The fault context the flow network is conditioned on (`--context`): `Some` makes its
    /// state the observation followed by `c` ([`super::conditioned`]), fed as this says;
    /// `None`: an unconditioned network. Left out of `config.json` when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub context: Option<ContextFeed>,
}

/// Env steps of the `device-ctx` preset: measured to finish in under 30 minutes on this
/// workplace's two shared cores (`docs/conditioned.md`).
pub const DEVICE_CTX_STEPS: u64 = 400_000;

pub(super) fn is_off(x: &f32) -> bool {
    *x == 0.0
}

pub(super) fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl CfnConfig {
    /// The study's settings (H 256, K 99, M 10,000, 128 episodes per batch, ...).
    pub fn paper() -> Self {
        Self {
            algo: "cfn".into(),
            preset: "paper".into(),
            env: "normal".into(),
            seed: 0,
            steps: 100_000,
            hidden: 256,
            step: StepConfig::reference(99, 3e-4, 3e-5),
            explore_candidates: 10_000,
            eval_candidates: 10_000,
            batch_episodes: 128,
            buffer_episodes: 2000,
            update_every: 7,
            warmup_episodes: 150,
            retrieval_every: 5,
            pretrain_steps: 100_000,
            eval_every: 5000,
            eval_episodes: 10,
            eval_seed: crate::eval::EVAL_SEED,
            final_episodes: 0,
            checkpoint_episodes: 100,
            transfer: Transfer::None,
            from: None,
            ema: 0.0,
            stop_at_return: None,
            arms: None,
            context: None,
        }
    }

    /// The device preset: the core's default sizes (H 32, K 15, B 4, ring 8 on the device;
    /// the host ring is larger so Stage 1 sees enough data), trains in minutes here.
    pub fn device() -> Self {
        Self {
            preset: "device".into(),
            hidden: 32,
            step: StepConfig::reference(15, 1e-3, 3e-4),
            explore_candidates: 256,
            eval_candidates: 256,
            batch_episodes: 16,
            buffer_episodes: 500,
            warmup_episodes: 20,
            pretrain_steps: 20_000,
            ..Self::paper()
        }
    }

    /// The device's recipe, the log-flow form that learns Reacher (README, "Does the CFlowNet
    /// learn Reacher?"): log flows in reward units with the residual, the observed parent and
    /// the time step, `β_s = 30`, `R = exp(30·r)`, one update per env step, at the device's
    /// flow width ([`faultflow_core::device::HIDDEN`], 56: the device has no retrieval
    /// network, so its blob loads there as exported) with a Polyak average of 0.999.
    pub fn device_log() -> Self {
        let mut c = Self::device();
        c.preset = "device-log".into();
        c.hidden = faultflow_core::device::HIDDEN;
        c.ema = 0.999;
        c.step.form = FlowForm {
            step_beta: 30.0,
            terminal_beta: 30.0,
            ..FlowForm::LOG_RESIDUAL
        };
        c.step.reward_shift = 0.0;
        c.update_every = 1;
        c
    }

    /// The device recipe ([`device_log`](Self::device_log)) conditioned on the fault context,
    /// trained over the study distribution of arms ([`super::arms`]) with the arms' true `c`,
    /// for [`DEVICE_CTX_STEPS`] env steps: under 30 minutes on two cores. The true `c`, not a
    /// noisy one: `noisy:0.05` trained a network that scored worse everywhere, even under a
    /// σ 0.1 identification error, and barely read `c` (`docs/conditioned.md`).
    pub fn device_ctx() -> Self {
        let mut c = Self::device_log();
        c.preset = "device-ctx".into();
        c.arms = Some(ArmDistribution::Study { leave_out: None });
        c.context = Some(ContextFeed::True);
        c.steps = DEVICE_CTX_STEPS;
        c.checkpoint_episodes = 200;
        c
    }

    /// The config in the `config.json` of the run folder `dir` (read as JSON `v`).
    pub fn from_json(dir: &Path, v: serde_json::Value) -> Result<Self> {
        serde_json::from_value(v)
            .with_context(|| format!("{} is not a CFlowNet run", dir.display()))
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(Self::paper()),
            "device" => Ok(Self::device()),
            "device-log" => Ok(Self::device_log()),
            "device-ctx" => Ok(Self::device_ctx()),
            _ => {
                bail!("unknown preset {name:?} (expected paper, device, device-log or device-ctx)")
            }
        }
    }

    pub(super) fn check(&self) -> Result<()> {
        width::CFN.check([self.hidden])?;
        crate::train_loop::check_stop_at(self.stop_at_return)?;
        if self.batch_episodes == 0 || self.buffer_episodes == 0 || self.update_every == 0 {
            bail!("--batch-episodes, --buffer-episodes and --update-every must be positive");
        }
        if self.explore_candidates == 0 || self.eval_candidates == 0 || self.retrieval_every == 0 {
            bail!("--explore-candidates, --eval-candidates and --retrieval-every must be positive");
        }
        if self.eval_every == 0 || self.eval_episodes == 0 {
            bail!("--eval-every and --eval-episodes must be positive");
        }
        if !(self.step.flow_adam.lr >= 0.0 && self.step.retrieval_adam.lr >= 0.0) {
            bail!("learning rates must be non-negative");
        }
        crate::env_name::parse_env(&self.env)?;
        if !(0.0..1.0).contains(&self.ema) {
            bail!("--ema must be in [0, 1) (got {})", self.ema);
        }
        let form = &self.step.form;
        if (form.residual || form.observed_parent) && !form.log_flow {
            bail!("--residual and --observed-parent need --log-flow");
        }
        if let Some(a) = &self.arms {
            ArmSampler::new(a)?;
        }
        if let Some(f) = &self.context {
            f.check()?;
            if !form.observed_parent {
                // Its retrieval network would have to predict contexts too; nothing needs it.
                bail!(
                    "--context needs --observed-parent (a conditioned network has no retrieval network)"
                );
            }
        }
        Ok(())
    }

    /// The state width of the run's flow network: [`faultflow_core::OBS`], or
    /// [`faultflow_core::context::CONDITIONED_STATE`] when conditioned.
    pub fn state_width(&self) -> usize {
        match self.context {
            None => faultflow_core::OBS,
            Some(_) => faultflow_core::context::CONDITIONED_STATE,
        }
    }

    /// The env every evaluation of the run plays (dense reward).
    pub fn eval_env(&self) -> Result<EnvConfig> {
        self.env_config(RewardKind::Dense)
    }

    pub(super) fn env_config(&self, kind: RewardKind) -> Result<EnvConfig> {
        Ok(EnvConfig {
            base: ReacherParams::HEALTHY,
            faults: crate::env_name::parse_env(&self.env)?,
            kind,
            ..EnvConfig::default()
        })
    }
}

/// Terminal-reward flag syntax, `linear` or `exp:BETA`, as the form's terminal β (0: linear).
pub fn parse_terminal(s: &str) -> Result<f32> {
    if s == "linear" {
        return Ok(0.0);
    }
    if let Some(b) = s.strip_prefix("exp:") {
        let beta: f32 = b
            .parse()
            .map_err(|_| anyhow!("invalid --terminal-reward {s:?}: BETA is not a number"))?;
        if !beta.is_finite() || beta <= 0.0 {
            bail!("invalid --terminal-reward {s:?}: BETA must be positive");
        }
        return Ok(beta);
    }
    bail!("invalid --terminal-reward {s:?} (expected linear or exp:BETA)")
}
