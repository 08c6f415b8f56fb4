//! The exported actor (`model.json`, format [`ACTOR_FORMAT`]): what each learner writes
//! ([`Exportable`]; PPO's [`Ppo::export`](super::ppo::Ppo::export)) and how `faultflow eval`
//! loads it back as a policy ([`model_from_bytes`]). A conditioned actor's file also has a
//! `context` section ([`ContextExport`]); it reads `[obs, c]` and its evaluation feeds `c`
//! ([`ContextSource`]), as for a conditioned CFlowNet blob.

use super::buffer::{ACT, OBS};
use super::context::{ContextExport, ContextInput};
use super::mlp::{Act, Mlp};
use super::sac::Sac;
use super::td3::Td3;
use crate::cfn::policy::ContextSource;
use crate::eval::Policy;
use crate::train_loop::Algo;
use crate::width::with_width;
use anyhow::{Context, Result, bail};
use faultflow_core::ReacherParams;
use faultflow_core::context::CONDITIONED_STATE;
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
    /// A conditioned actor's context (its network reads `[obs, c]`); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub context: Option<ContextExport>,
}

/// The export format name.
pub const ACTOR_FORMAT: &str = "faultflow-actor/1";

/// An exported actor as a policy, its network `I` wide ([`OBS`], or
/// [`CONDITIONED_STATE`] for a conditioned actor, which reads `ctx`'s `c`).
pub struct ExportedPolicy<const H1: usize, const H2: usize, const O: usize, const I: usize = OBS> {
    e: ActorExport<Mlp<I, H1, H2, O>>,
    ctx: ContextInput,
}

impl<const H1: usize, const H2: usize, const O: usize, const I: usize> Policy
    for ExportedPolicy<H1, H2, O, I>
{
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        let o = match &self.e.obs_norm {
            Some(n) => n.apply(obs),
            None => *obs,
        };
        let y = self
            .e
            .net
            .forward_one(self.e.activation, &self.ctx.state::<I>(&o));
        match self.e.head.as_str() {
            "clip_mean" => [y[0].clamp(-1.0, 1.0), y[1].clamp(-1.0, 1.0)],
            _ => [y[0].tanh(), y[1].tanh()],
        }
    }

    fn stateless(&self) -> bool {
        true
    }

    fn wants_arm(&self) -> bool {
        self.ctx.wants_arm()
    }

    fn see_arm(&mut self, arm: &ReacherParams) {
        self.ctx.see_arm(arm);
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

/// The actor `v` at input width `I` with output `O`, reading `ctx`.
fn load_io<const H1: usize, const H2: usize, const O: usize, const I: usize>(
    v: serde_json::Value,
    ctx: ContextInput,
) -> Result<Box<dyn Policy>> {
    let e: ActorExport<Mlp<I, H1, H2, O>> =
        serde_json::from_value(v).context("model file does not match its header")?;
    Ok(Box::new(ExportedPolicy { e, ctx }))
}

fn load_exported<const H1: usize, const H2: usize>(
    v: serde_json::Value,
    head: &str,
    ctx: Option<ContextInput>,
) -> Result<Box<dyn Policy>> {
    const C: usize = CONDITIONED_STATE;
    match (head == "tanh_mean", ctx) {
        (true, None) => load_io::<H1, H2, { 2 * ACT }, OBS>(v, ContextInput::NONE),
        (false, None) => load_io::<H1, H2, ACT, OBS>(v, ContextInput::NONE),
        (true, Some(c)) => load_io::<H1, H2, { 2 * ACT }, C>(v, c),
        (false, Some(c)) => load_io::<H1, H2, ACT, C>(v, c),
    }
}

/// An exported actor (`model.json`) as a policy, from the file's bytes (read once by the
/// caller, which has looked at them to tell the file's kind; `path` names it in errors); a
/// conditioned one reads the oracle's `c`.
pub fn model_from_bytes(path: &Path, bytes: &[u8]) -> Result<Box<dyn Policy>> {
    model_from_bytes_with(path, bytes, None)
}

/// [`model_from_bytes`] with the context a conditioned actor reads (`None`: the oracle);
/// `Some` for an unconditioned actor is refused.
pub fn model_from_bytes_with(
    path: &Path,
    bytes: &[u8],
    source: Option<ContextSource>,
) -> Result<Box<dyn Policy>> {
    let text =
        std::str::from_utf8(bytes).with_context(|| format!("cannot read {}", path.display()))?;
    parse_model_with(&path.display().to_string(), text, source)
}

/// Parses the text of an exported actor (`what` names it in errors); a conditioned one
/// reads the oracle's `c`.
pub fn parse_model(what: &str, text: &str) -> Result<Box<dyn Policy>> {
    parse_model_with(what, text, None)
}

/// [`parse_model`] with the context a conditioned actor reads (`None`: the oracle); `Some`
/// for an unconditioned actor is refused.
pub fn parse_model_with(
    what: &str,
    text: &str,
    source: Option<ContextSource>,
) -> Result<Box<dyn Policy>> {
    let v = crate::run::integrity::open_json(what, text)?;
    if v["format"].as_str() != Some(ACTOR_FORMAT) {
        bail!("{what} is not a {ACTOR_FORMAT} model");
    }
    let hidden: [usize; 2] = serde_json::from_value(v["hidden"].clone())
        .with_context(|| format!("{what}: bad \"hidden\""))?;
    let head = v["head"].as_str().unwrap_or("tanh").to_string();
    let ctx = match v.get("context") {
        None | Some(serde_json::Value::Null) => None,
        Some(c) => Some(
            serde_json::from_value::<ContextExport>(c.clone())
                .with_context(|| format!("{what}: bad \"context\""))?,
        ),
    };
    let input = match (ctx, source) {
        (None, Some(_)) => bail!(
            "--context is for a conditioned model; {what} is an unconditioned actor (it reads \
             no fault context)"
        ),
        (None, None) => None,
        (Some(c), source) => {
            c.check(what)?;
            if v["obs_norm"].is_object() {
                bail!("{what}: a conditioned actor with observation normalisation is not built");
            }
            Some(ContextInput::new(
                source.unwrap_or(ContextSource::Oracle),
                c.bounds,
            ))
        }
    };
    with_width!(RL, hidden, load_exported(v, &head, input))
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
        context: None,
    })
    .unwrap_or_default()
}

impl<const H1: usize, const H2: usize, const S: usize, const SA: usize> Exportable
    for Td3<H1, H2, S, SA>
{
    fn export(&self, algo: Algo) -> serde_json::Value {
        relu_export(algo, [H1, H2], "tanh", &self.actor)
    }
}

impl<const H1: usize, const H2: usize, const S: usize, const SA: usize> Exportable
    for Sac<H1, H2, S, SA>
{
    fn export(&self, algo: Algo) -> serde_json::Value {
        relu_export(algo, [H1, H2], "tanh_mean", &self.actor)
    }
}
