//! The exported actor (`model.json`, format [`ACTOR_FORMAT`]): what each learner writes
//! ([`Exportable`]; PPO's [`Ppo::export`](super::ppo::Ppo::export)) and how `faultflow eval`
//! loads it back as a policy ([`model_from_bytes`]).

use super::buffer::{ACT, OBS};
use super::mlp::{Act, Mlp};
use super::sac::Sac;
use super::td3::Td3;
use crate::eval::Policy;
use crate::train_loop::Algo;
use crate::width::with_width;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The exported actor (`model.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ActorExport<N> {
    /// `faultflow-actor/1`.
    pub format: String,
    /// Algorithm that trained it.
    pub algo: Algo,
    /// Hidden sizes.
    pub hidden: [usize; 2],
    /// Hidden activation.
    pub activation: Act,
    /// `tanh` (TD3/DDPG: tanh of the output), `tanh_mean` (SAC: tanh of the first two
    /// outputs, the mean), `clip_mean` (PPO: the mean clipped to [−1, 1]).
    pub head: String,
    /// Observation normalisation `clip((o − mean)/√(var + eps), ±clip)` (PPO).
    pub obs_norm: Option<ObsNormExport>,
    /// The network (core `Dense` layers).
    pub net: N,
}

/// The export format name.
pub const ACTOR_FORMAT: &str = "faultflow-actor/1";

/// An exported actor as a policy.
pub struct ExportedPolicy<const H1: usize, const H2: usize, const O: usize> {
    e: ActorExport<Mlp<OBS, H1, H2, O>>,
}

impl<const H1: usize, const H2: usize, const O: usize> Policy for ExportedPolicy<H1, H2, O> {
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        let o = match &self.e.obs_norm {
            Some(n) => n.apply(obs),
            None => *obs,
        };
        let y = self.e.net.forward_one(self.e.activation, &o);
        match self.e.head.as_str() {
            "clip_mean" => [y[0].clamp(-1.0, 1.0), y[1].clamp(-1.0, 1.0)],
            _ => [y[0].tanh(), y[1].tanh()],
        }
    }

    fn stateless(&self) -> bool {
        true
    }
}

/// Exported normalisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNormExport {
    /// Mean.
    pub mean: [f32; OBS],
    /// Variance.
    pub var: [f32; OBS],
    /// Clip of the normalised values.
    pub clip: f32,
    /// Variance guard.
    pub eps: f32,
}

impl ObsNormExport {
    /// `clip((o − mean)/√(var + eps), ±clip)`.
    pub fn apply(&self, o: &[f32; OBS]) -> [f32; OBS] {
        std::array::from_fn(|i| {
            ((o[i] - self.mean[i]) / (self.var[i] + self.eps).sqrt()).clamp(-self.clip, self.clip)
        })
    }
}

fn load_exported<const H1: usize, const H2: usize>(
    v: serde_json::Value,
    head: &str,
) -> Result<Box<dyn Policy>> {
    Ok(if head == "tanh_mean" {
        let e: ActorExport<Mlp<OBS, H1, H2, { 2 * ACT }>> =
            serde_json::from_value(v).context("model file does not match its header")?;
        Box::new(ExportedPolicy { e })
    } else {
        let e: ActorExport<Mlp<OBS, H1, H2, ACT>> =
            serde_json::from_value(v).context("model file does not match its header")?;
        Box::new(ExportedPolicy { e })
    })
}

/// An exported actor (`model.json`) as a policy, from the file's bytes (read once by the
/// caller, which has looked at them to tell the file's kind; `path` names it in errors).
pub fn model_from_bytes(path: &Path, bytes: &[u8]) -> Result<Box<dyn Policy>> {
    let text =
        std::str::from_utf8(bytes).with_context(|| format!("cannot read {}", path.display()))?;
    parse_model(&path.display().to_string(), text)
}

/// Parses the text of an exported actor (`what` names it in errors).
pub fn parse_model(what: &str, text: &str) -> Result<Box<dyn Policy>> {
    let v = crate::integrity::open_json(what, text)?;
    if v["format"].as_str() != Some(ACTOR_FORMAT) {
        bail!("{what} is not a {ACTOR_FORMAT} model");
    }
    let hidden: [usize; 2] = serde_json::from_value(v["hidden"].clone())
        .with_context(|| format!("{what}: bad \"hidden\""))?;
    let head = v["head"].as_str().unwrap_or("tanh").to_string();
    with_width!(RL, hidden, load_exported(v, &head))
}

/// An actor that can be exported.
pub trait Exportable {
    /// The export as JSON.
    fn export(&self, algo: Algo) -> serde_json::Value;
}

/// The export of a ReLU actor without observation normalisation (TD3, DDPG, SAC).
fn relu_export<N: Serialize>(
    algo: Algo,
    hidden: [usize; 2],
    head: &str,
    net: &N,
) -> serde_json::Value {
    serde_json::to_value(ActorExport {
        format: ACTOR_FORMAT.into(),
        algo,
        hidden,
        activation: Act::Relu,
        head: head.into(),
        obs_norm: None,
        net,
    })
    .unwrap_or_default()
}

impl<const H1: usize, const H2: usize> Exportable for Td3<H1, H2> {
    fn export(&self, algo: Algo) -> serde_json::Value {
        relu_export(algo, [H1, H2], "tanh", &self.actor)
    }
}

impl<const H1: usize, const H2: usize> Exportable for Sac<H1, H2> {
    fn export(&self, algo: Algo) -> serde_json::Value {
        relu_export(algo, [H1, H2], "tanh_mean", &self.actor)
    }
}
