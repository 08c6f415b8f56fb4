//! The baselines' hyperparameters: the `--hidden`, `--lr`, … flags of `faultflow train`, and
//! the resolved values of a run (each algorithm's defaults with the flags applied), which
//! `config.json` records.

use super::ddpg;
use super::ppo::{self, PpoHyper};
use super::sac::{SacHyper, sac_defaults};
use super::td3::{Td3Hyper, td3_defaults};
use crate::train_loop::Algo;
use anyhow::{Result, anyhow, bail};
use serde::{Deserialize, Serialize};

/// Default random-action warm-up of TD3 and DDPG, in env steps. Fujimoto et al.'s 25,000
/// (`main.py`, sized for 1 M-step MuJoCo runs) leaves a 20k run without a single update and
/// a 100k run a quarter random; 1,000 is what the Stable-Baselines3 runs of peers.md and our
/// 100k baselines (docs/baselines.md) used, and Reacher learns with it.
pub const TD3_START_STEPS: u64 = 1_000;

/// Default warm-up of SAC: Stable-Baselines3's `learning_starts` (SAC learns with it; 1,000
/// did no better at 20k steps, docs/baselines.md).
pub const SAC_START_STEPS: u64 = 100;

/// The default warm-up of an `algo` run of `steps` env steps: its value above, or a tenth of
/// the run if that is less, so a short run still spends most of it learning (0 for PPO and
/// CFlowNets, which have none).
pub fn default_start_steps(algo: Algo, steps: u64) -> u64 {
    let full = match algo {
        Algo::Td3 | Algo::Ddpg => TD3_START_STEPS,
        Algo::Sac => SAC_START_STEPS,
        Algo::Ppo | Algo::Cfn => 0,
    };
    full.min(steps / 10)
}

/// Hyperparameter flags; unset ones take the algorithm's default.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct HyperArgs {
    /// Hidden layer sizes (TD3/SAC 256,256; DDPG 400,300; PPO 64,64). Built in: 256,256
    /// 400,300 64,64 32,32 16,16.
    #[arg(long, value_name = "H1,H2")]
    pub hidden: Option<String>,
    /// Learning rate of all networks (TD3/DDPG 3e-4, SAC 1e-4, PPO 3e-4 decaying linearly).
    #[arg(long)]
    pub lr: Option<f32>,
    /// Actor learning rate (TD3/DDPG; default --lr).
    #[arg(long)]
    pub lr_actor: Option<f32>,
    /// Critic learning rate (TD3/DDPG; default --lr).
    #[arg(long)]
    pub lr_critic: Option<f32>,
    /// Minibatch (off-policy 256, PPO 64).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Discount (0.99).
    #[arg(long)]
    pub gamma: Option<f32>,
    /// Target Polyak factor (0.005).
    #[arg(long)]
    pub tau: Option<f32>,
    /// Exploration noise std (TD3/DDPG 0.1).
    #[arg(long)]
    pub expl_noise: Option<f32>,
    /// Target policy noise std (TD3 0.2).
    #[arg(long)]
    pub policy_noise: Option<f32>,
    /// Target policy noise clip (TD3 0.5).
    #[arg(long)]
    pub noise_clip: Option<f32>,
    /// Policy delay (TD3 2).
    #[arg(long)]
    pub policy_delay: Option<u32>,
    /// Uniform random actions for this many first env steps, updates from then on
    /// (TD3/DDPG 1000, SAC 100, or a tenth of --steps if less; `adapt` with a transfer: 0).
    /// A run that cannot reach its first update says so on stderr.
    #[arg(long)]
    pub start_steps: Option<u64>,
    /// Replay capacity (1,000,000).
    #[arg(long)]
    pub buffer_size: Option<usize>,
    /// SAC initial temperature (0.1).
    #[arg(long)]
    pub alpha_init: Option<f32>,
    /// SAC target entropy (−2 = −|A|).
    #[arg(long, allow_hyphen_values = true)]
    pub target_entropy: Option<f32>,
    /// PPO rollout length (2048).
    #[arg(long)]
    pub n_steps: Option<usize>,
    /// PPO epochs per rollout (10).
    #[arg(long)]
    pub n_epochs: Option<usize>,
    /// PPO GAE λ (0.95).
    #[arg(long)]
    pub gae_lambda: Option<f32>,
    /// PPO clip range (0.2).
    #[arg(long)]
    pub clip_range: Option<f32>,
    /// PPO value clip range (off).
    #[arg(long)]
    pub clip_range_vf: Option<f32>,
    /// PPO entropy coefficient (0).
    #[arg(long)]
    pub ent_coef: Option<f32>,
    /// PPO value coefficient (0.5).
    #[arg(long)]
    pub vf_coef: Option<f32>,
    /// PPO gradient-norm clip (0.5).
    #[arg(long)]
    pub max_grad_norm: Option<f32>,
    /// PPO: keep the learning rate constant instead of decaying it linearly to 0.
    #[arg(long)]
    pub no_lr_decay: bool,
    /// PPO: no observation normalisation.
    #[arg(long)]
    pub no_obs_norm: bool,
}

/// Off-policy loop settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OffCommon {
    /// Hidden sizes.
    pub hidden: [usize; 2],
    /// Random-action steps before learning.
    pub start_steps: u64,
    /// Replay capacity.
    pub buffer_size: usize,
}

/// Resolved hyperparameters of a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hyper {
    /// TD3 or DDPG.
    Td3 {
        /// Loop settings.
        common: OffCommon,
        /// Learner.
        hp: Td3Hyper,
    },
    /// SAC.
    Sac {
        /// Loop settings.
        common: OffCommon,
        /// Learner.
        hp: SacHyper,
    },
    /// PPO.
    Ppo {
        /// Hidden sizes.
        hidden: [usize; 2],
        /// Learner.
        hp: PpoHyper,
    },
}

fn parse_hidden(s: &str) -> Result<[usize; 2]> {
    let v: Vec<usize> = s
        .split(',')
        .map(|x| x.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow!("invalid --hidden {s:?}: expected H1,H2"))?;
    match v[..] {
        [a, b] => Ok([a, b]),
        _ => bail!("invalid --hidden {s:?}: expected H1,H2"),
    }
}

impl HyperArgs {
    /// The hyperparameters of `algo` with these flags applied, for a run of `steps` env
    /// steps (the default warm-up depends on it).
    pub fn resolve(&self, algo: Algo, steps: u64) -> Result<Hyper> {
        let hidden = self.hidden.as_deref().map(parse_hidden).transpose()?;
        let off = |def_hidden: [usize; 2]| OffCommon {
            hidden: hidden.unwrap_or(def_hidden),
            start_steps: self.start_steps.unwrap_or(default_start_steps(algo, steps)),
            buffer_size: self.buffer_size.unwrap_or(1_000_000),
        };
        let positive = |v: Option<usize>, name: &str| -> Result<()> {
            if v == Some(0) {
                bail!("--{name} must be positive");
            }
            Ok(())
        };
        positive(self.batch, "batch")?;
        positive(self.buffer_size, "buffer-size")?;
        positive(self.n_steps, "n-steps")?;
        Ok(match algo {
            Algo::Cfn => bail!("cfn training lives in the cfn module"),
            Algo::Td3 | Algo::Ddpg => {
                let d = if algo == Algo::Td3 {
                    td3_defaults()
                } else {
                    ddpg::defaults_with(256)
                };
                let lr = self.lr;
                let hp = Td3Hyper {
                    lr_actor: self.lr_actor.or(lr).unwrap_or(d.lr_actor),
                    lr_critic: self.lr_critic.or(lr).unwrap_or(d.lr_critic),
                    gamma: self.gamma.unwrap_or(d.gamma),
                    tau: self.tau.unwrap_or(d.tau),
                    batch: self.batch.unwrap_or(d.batch),
                    expl_noise: self.expl_noise.unwrap_or(d.expl_noise),
                    policy_noise: self.policy_noise.unwrap_or(d.policy_noise),
                    noise_clip: self.noise_clip.unwrap_or(d.noise_clip),
                    policy_delay: self.policy_delay.unwrap_or(d.policy_delay).max(1),
                    twin: d.twin,
                };
                let h = if algo == Algo::Td3 {
                    [256, 256]
                } else {
                    [ddpg::HIDDEN.0, ddpg::HIDDEN.1]
                };
                Hyper::Td3 { common: off(h), hp }
            }
            Algo::Sac => {
                let d = sac_defaults();
                Hyper::Sac {
                    common: off([256, 256]),
                    hp: SacHyper {
                        lr: self.lr.unwrap_or(d.lr),
                        gamma: self.gamma.unwrap_or(d.gamma),
                        tau: self.tau.unwrap_or(d.tau),
                        batch: self.batch.unwrap_or(d.batch),
                        alpha_init: self.alpha_init.unwrap_or(d.alpha_init),
                        target_entropy: self.target_entropy.unwrap_or(d.target_entropy),
                    },
                }
            }
            Algo::Ppo => {
                let d = ppo::defaults();
                Hyper::Ppo {
                    hidden: hidden.unwrap_or([64, 64]),
                    hp: PpoHyper {
                        lr: self.lr.unwrap_or(d.lr),
                        lr_decay: !self.no_lr_decay,
                        n_steps: self.n_steps.unwrap_or(d.n_steps),
                        batch: self.batch.unwrap_or(d.batch),
                        n_epochs: self.n_epochs.unwrap_or(d.n_epochs),
                        gamma: self.gamma.unwrap_or(d.gamma),
                        gae_lambda: self.gae_lambda.unwrap_or(d.gae_lambda),
                        clip_range: self.clip_range.unwrap_or(d.clip_range),
                        clip_range_vf: self.clip_range_vf.or(d.clip_range_vf),
                        ent_coef: self.ent_coef.unwrap_or(d.ent_coef),
                        vf_coef: self.vf_coef.unwrap_or(d.vf_coef),
                        max_grad_norm: self.max_grad_norm.unwrap_or(d.max_grad_norm),
                        obs_norm: !self.no_obs_norm,
                        ..d
                    },
                }
            }
        })
    }
}
