//! Env creation by name: `normal`, the four study faults, and composable fault specs.

use anyhow::{Result, anyhow};
use clap::ValueEnum;
use faultflow_core::env::{EnvConfig, ReacherEnv, RewardConvention, RewardKind};
use faultflow_core::{FaultSpec, ReacherParams};

/// `--reward` values.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, serde::Serialize, serde::Deserialize,
)]
pub enum RewardArg {
    /// gym Reacher-v2, as in the study: distance before the step.
    #[default]
    V2,
    /// gymnasium Reacher-v5: distance after the step.
    V5,
}

impl From<RewardArg> for RewardConvention {
    fn from(r: RewardArg) -> Self {
        match r {
            RewardArg::V2 => RewardConvention::V2Prestep,
            RewardArg::V5 => RewardConvention::V5,
        }
    }
}

/// The env-name syntax, for `--help` texts.
pub const ENV_HELP: &str = "\
Env names: normal | FAULT[+FAULT...], FAULT = KIND[@SEVERITY][~RAMP]
  KIND: rom (joint1 range ±3 -> ±1 rad), damping (joint1 damping 1 -> 5),
        actuator (gear 200 -> 100), structural (link1 bent 45°)
  @SEVERITY: 1 = the study's preset (default), 0 = healthy, in between or beyond scales the edit
  ~RAMP: progressive fault, severity ramps from 0 over RAMP env steps
  Examples: rom, damping@0.5, rom+actuator, structural@0.5~20000+damping";

/// Parses an env name into a fault spec, with a one-line error naming the bad input.
pub fn parse_env(name: &str) -> Result<FaultSpec> {
    FaultSpec::parse(name).map_err(|e| anyhow!("invalid env {name:?}: {e}"))
}

/// An f64 env on the healthy arm with `faults`, seeded.
pub fn make_env(
    name: &str,
    reward: RewardArg,
    kind: RewardKind,
    seed: u64,
) -> Result<ReacherEnv<f64>> {
    let cfg = EnvConfig {
        base: ReacherParams::HEALTHY,
        faults: parse_env(name)?,
        convention: reward.into(),
        kind,
        episode_len: 50,
    };
    ReacherEnv::new(cfg, seed).map_err(|e| anyhow!("env {name:?}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_build_envs_and_bad_names_say_why() {
        for n in [
            "normal",
            "rom",
            "damping",
            "actuator",
            "structural",
            "rom+damping@2~100",
        ] {
            assert!(
                make_env(n, RewardArg::V2, RewardKind::Dense, 0).is_ok(),
                "{n}"
            );
        }
        let e = make_env("broken", RewardArg::V2, RewardKind::Dense, 0).unwrap_err();
        assert!(e.to_string().contains("invalid env \"broken\""), "{e}");
    }
}
