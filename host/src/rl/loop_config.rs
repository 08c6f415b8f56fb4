//! What the baselines' training loops ([`super::offpolicy`], [`super::ppo`]) need beyond the
//! learner: the env, seeds, budget and evaluation settings, and the env's fault clock on a
//! resume.

use anyhow::{Result, anyhow};
use faultflow_core::env::{EnvConfig, ReacherEnv};

/// What the training loops need.
#[derive(Clone, Copy, Debug)]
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
