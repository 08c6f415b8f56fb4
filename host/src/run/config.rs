//! What kind of run a run folder holds, from its typed `config.json`: a CFlowNet run
//! ([`CfnConfig`]) or a baseline run ([`RunSpec`]). The one place that tells them apart
//! (by the config's `algo`); `adapt` and `export` go by it.

use crate::cfn::config::CfnConfig;
use crate::rl::RunSpec;
use crate::train_loop::{Algo, EvalProtocol};
use anyhow::{Context, Result, anyhow};
use faultflow_core::env::EnvConfig;
use std::path::Path;

/// A run folder's config.
#[derive(Clone, Debug, PartialEq)]
#[allow(clippy::large_enum_variant)] // read once per command
pub enum RunConfig {
    /// A CFlowNet run.
    Cfn(CfnConfig),
    /// A TD3, DDPG, SAC or PPO run.
    Rl(RunSpec),
}

impl RunConfig {
    /// Reads the `config.json` of the run folder `dir`.
    pub fn read(dir: &Path) -> Result<RunConfig> {
        Self::from_json(dir, crate::run::dir::read_config(dir)?)
    }

    /// The config of the run folder `dir` from its `config.json` read as JSON `v`: the
    /// algorithm it names decides which kind, and the rest must be that kind's config.
    pub fn from_json(dir: &Path, v: serde_json::Value) -> Result<RunConfig> {
        let algo = v.get("algo").and_then(|a| a.as_str()).ok_or_else(|| {
            anyhow!(
                "{} is not a faultflow run (its config names no algo)",
                dir.display()
            )
        })?;
        let algo = Algo::parse(algo)
            .with_context(|| format!("{} is not a faultflow run", dir.display()))?;
        Ok(match algo {
            Algo::Cfn => RunConfig::Cfn(CfnConfig::from_json(dir, v)?),
            Algo::Td3 | Algo::Ddpg | Algo::Sac | Algo::Ppo => {
                RunConfig::Rl(RunSpec::from_json(dir, v)?)
            }
        })
    }

    /// What the run's evaluations play: the env (rewards dense) and the protocol (period,
    /// fixed episodes, seed of the evaluation stream, fresh episodes at the end), as its
    /// training loop reads them.
    pub fn evaluation(&self) -> Result<(EnvConfig, EvalProtocol)> {
        Ok(match self {
            RunConfig::Cfn(c) => (
                c.eval_env()?,
                EvalProtocol {
                    every: c.eval_every,
                    episodes: c.eval_episodes,
                    seed: c.eval_seed,
                    final_episodes: c.final_episodes,
                },
            ),
            RunConfig::Rl(s) => {
                let lc = s.loop_config()?;
                (
                    lc.env,
                    EvalProtocol {
                        every: lc.eval_every,
                        episodes: lc.eval_episodes,
                        seed: lc.eval_seed,
                        final_episodes: lc.final_episodes,
                    },
                )
            }
        })
    }
}
