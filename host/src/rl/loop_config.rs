//! What the baselines' training loops ([`super::offpolicy`], [`super::ppo`]) need beyond the
//! learner: the env, seeds, budget and evaluation settings, and the env's fault clock on a
//! resume; for a conditioned run, the arms and the context it feeds.

use crate::cfn::arms::ArmSampler;
use crate::cfn::conditioned::ContextFeed;
use crate::eval::Policy;
use crate::run::dir::{EvalRow, FinalEval, RunDir};
use crate::train_loop::{record_eval, record_final};
use anyhow::{Result, anyhow};
use faultflow_core::env::{EnvConfig, ReacherEnv};

/// What the training loops need.
#[derive(Clone, Debug)]
pub struct LoopConfig {
    /// Training env.
    pub env: EnvConfig,
    /// Seed.
    pub seed: u64,
    /// Total env steps.
    pub steps: u64,
    /// Evaluation period.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Evaluation seed.
    pub eval_seed: u64,
    /// Evaluate before the first env step (Stage 3).
    pub eval_at_start: bool,
    /// Fresh episodes of the evaluation at the end (0: none).
    pub final_episodes: usize,
    /// The arms training episodes draw (episode `k` from
    /// [`arm_stream`](crate::cfn::arms::arm_stream)`(seed, k)`, as a CFlowNet run draws
    /// them); `None`: every episode on `env`.
    pub arms: Option<ArmSampler>,
    /// The context a conditioned learner is fed (`None`: unconditioned).
    pub context: Option<ContextFeed>,
}

impl LoopConfig {
    /// Records the evaluation of `policy` after `env_steps` env steps in `run`.
    pub fn eval(
        &self,
        run: &mut RunDir,
        policy: &mut dyn Policy,
        env_steps: u64,
    ) -> Result<EvalRow> {
        let (n, seed) = (self.eval_episodes, self.eval_seed);
        record_eval(run, policy, &self.env, n, seed, env_steps)
    }

    /// Records the evaluation on fresh episodes at the end of the run (if it has one).
    pub fn final_eval(
        &self,
        run: &RunDir,
        policy: &mut dyn Policy,
        env_steps: u64,
    ) -> Result<Option<FinalEval>> {
        let (fixed, n, seed) = (self.eval_episodes, self.final_episodes, self.eval_seed);
        record_final(run, policy, &self.env, fixed, n, seed, env_steps)
    }
}

/// Brings a fresh env's fault clock to `env_steps` steps after onset (only the clock of a
/// progressive fault matters; the episode is reset by the caller afterwards).
pub fn fast_forward_env(env: &mut ReacherEnv<f64>, env_steps: u64) -> Result<()> {
    let settle = env.config().faults.settle_steps();
    if settle == 0 {
        return Ok(());
    }
    for _ in 0..env_steps.min(settle + 1) {
        if env.episode_step() >= env.config().episode_len {
            env.reset();
        }
        env.step([0.0, 0.0]).map_err(|e| anyhow!("env: {e}"))?;
    }
    Ok(())
}
