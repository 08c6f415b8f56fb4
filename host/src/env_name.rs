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
Env names: normal | ITEM[+ITEM...], applied left to right; `faultflow env --list` shows all
  ITEM = KIND[@SEVERITY][~RAMP] | PRESET[@SEVERITY][~RAMP] | FIELD[=...][@SEVERITY][~RAMP]
       | ARM-FILE (.json or .toml: any arm parameters) | targets=reachable
  KIND (the study's text): rom (joint1 range ±3 -> ±1 rad), damping (joint1 damping 1 -> 5),
        actuator (gear 200 -> 100), structural (link1 bent 45°)
  PRESET (the study's code): rom-xml, damping-xml, actuator-xml, structural-xml, structural-l-xml
  FIELD: range damping armature gear ctrl_limit link0_length link1_length link_radius
        fingertip_radius fingertip_pos bend kink density solref solimp timestep frame_skip,
        e.g. gear[0]=150, damping=10, range[1]=-0.5:0.5, link_radius=0.1, bend=-30deg
  @SEVERITY: 1 = as named or written (default), 0 = healthy, in between or beyond scales it
  ~RAMP: progressive fault, severity ramps from 0 over RAMP env steps
  targets=reachable: redraw gymnasium's targets that the faulted arm cannot reach
  Examples: rom, damping@0.5, rom+actuator, structural@0.5~20000+damping, gear[0]=150+rom-xml";

/// Whether an env-name item names an arm file (by its extension).
pub fn is_arm_file(item: &str) -> bool {
    let i = item.trim().to_ascii_lowercase();
    i.ends_with(".json") || i.ends_with(".toml")
}

/// The env name with every arm-file item replaced by the edits it stands for; names without
/// arm files come back unchanged (so run folders store what the user typed).
pub fn resolve_env(name: &str) -> Result<String> {
    if !name.split('+').any(is_arm_file) {
        return Ok(name.to_string());
    }
    let mut parts = Vec::new();
    for item in name.split('+') {
        if is_arm_file(item) {
            let path = std::path::Path::new(item.trim());
            let arm = crate::arm::ArmFile::read(path)?.apply(&ReacherParams::HEALTHY)?;
            let spec = FaultSpec::between(&ReacherParams::HEALTHY, &arm)
                .map_err(|e| anyhow!("arm file {}: {e}", path.display()))?;
            parts.push(spec.to_string());
        } else {
            parts.push(item.to_string());
        }
    }
    Ok(parts.join("+"))
}

/// Parses an env name (arm files included) into a fault spec, with a one-line error naming
/// the bad item.
pub fn parse_env(name: &str) -> Result<FaultSpec> {
    let text = resolve_env(name)?;
    FaultSpec::parse(&text).map_err(|e| anyhow!("invalid env {name:?}: {}", e.in_context(&text)))
}

/// The env name to store in a run folder: checked, with arm files resolved into edits (so
/// the run does not depend on the file staying where it was).
pub fn stored_env(name: &str) -> Result<String> {
    parse_env(name)?;
    resolve_env(name)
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
