//! An exported policy file of either kind, told apart by its first bytes: a CFlowNet blob
//! (`model.ffpb`, the core's `PolicyBundle`) or a baseline's actor (`model.json`). Every
//! command that evaluates a model file (`eval`, the pilot, the report's recovery) goes
//! through [`evaluate`], so both kinds are read the same way everywhere.

use crate::cfn::policy::{ReadoutOpts, eval_blob};
use crate::eval::Evaluation;
use anyhow::{Context, Result, bail};
use faultflow_core::env::{EnvConfig, RewardConvention};
use std::path::{Path, PathBuf};

/// The model file `path` names: itself, or for a run folder its `model.ffpb` (a CFlowNet
/// run) or `model.json` (a baseline's).
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    for name in ["model.ffpb", "model.json"] {
        let p = path.join(name);
        if p.is_file() {
            return Ok(p);
        }
    }
    bail!(
        "{} is a folder without model.ffpb or model.json (a finished run has one; \
         `faultflow export --run` writes it from a checkpoint)",
        path.display()
    )
}

/// What a model file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A CFlowNet blob.
    Blob,
    /// A baseline's exported actor.
    Actor,
}

/// Evaluates the model file `model` on `env` with `convention`, on episodes
/// `first..first + episodes` of the evaluation stream of `seed`; a blob is read out as
/// `opts` says (an actor has one read-out). Also says which kind the file was.
pub fn evaluate(
    model: &Path,
    env: &str,
    convention: RewardConvention,
    first: usize,
    episodes: usize,
    seed: u64,
    opts: ReadoutOpts,
) -> Result<(Kind, Evaluation)> {
    // Read once: the kind, then the model, from the same bytes.
    let bytes =
        std::fs::read(model).with_context(|| format!("cannot read model {}", model.display()))?;
    let cfg = EnvConfig {
        faults: crate::env_name::parse_env(env)?,
        convention,
        ..Default::default()
    };
    if bytes.starts_with(&faultflow_core::bundle::MAGIC) {
        let ev = eval_blob(&bytes, model, &cfg, first, episodes, seed, opts)?;
        return Ok((Kind::Blob, ev));
    }
    if opts.context_noise != 0.0 {
        bail!(
            "--context-noise is for a conditioned CFlowNet model; {} is a baseline's actor",
            model.display()
        );
    }
    let mut policy = crate::rl::model_from_bytes_with(model, &bytes, opts.context)?;
    Ok((
        Kind::Actor,
        crate::planned::evaluate_with(policy.as_mut(), opts.plan, &cfg, first, episodes, seed)?,
    ))
}
