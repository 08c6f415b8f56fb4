//! The learner of a CFlowNet run: its networks, optimiser state and replay, and what a
//! checkpoint stores of it. Generic over the state width `S`: [`faultflow_core::OBS`], or the observation
//! and the fault context for a conditioned run ([`super::conditioned`]).

use super::config::CfnConfig;
use super::episodes::{EpisodeRing, from_flat, to_flat};
use super::step::BatchedTuner;
use anyhow::{Result, anyhow};
use faultflow_core::ACT;
use faultflow_core::SplitMix64;
use faultflow_core::bundle::{ContextInfo, ObsNorm, PolicyBundle, SamplerParams};
use faultflow_core::nn::{FlowNet, Params, RetrievalNet};
use serde::{Deserialize, Serialize};

/// Networks and optimiser state of one state width `S` and hidden width `H`.
pub struct Agent<const S: usize, const H: usize> {
    /// Edge-flow network.
    pub flow: Box<FlowNet<f32, S, ACT, H>>,
    /// Retrieval network.
    pub retrieval: Box<RetrievalNet<f32, S, ACT, H>>,
    /// Optimisers and buffers of the batched step.
    pub tuner: BatchedTuner<S, ACT, H>,
    /// Polyak average of `flow` ([`CfnConfig::ema`]), when on.
    pub ema: Option<Box<FlowNet<f32, S, ACT, H>>>,
}

impl<const S: usize, const H: usize> Agent<S, H> {
    /// Fresh networks (PyTorch's default initialisation) from `seed`.
    pub fn new(seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let mut flow = Box::new(FlowNet::zeroed());
        flow.init(&mut rng);
        let mut retrieval = Box::new(RetrievalNet::zeroed());
        retrieval.init(&mut rng);
        Self {
            flow,
            retrieval,
            tuner: BatchedTuner::new(),
            ema: None,
        }
    }

    /// The flow network that is evaluated and exported: the average when there is one.
    pub fn policy_flow(&self) -> &FlowNet<f32, S, ACT, H> {
        self.ema.as_deref().unwrap_or(&self.flow)
    }

    /// `w̄ ← τ·w̄ + (1 − τ)·w` (after an update).
    pub(super) fn average(&mut self, tau: f32) {
        if let Some(ema) = self.ema.as_deref_mut() {
            for i in 0..<FlowNet<f32, S, ACT, H> as Params<f32>>::BLOCKS {
                let w = self.flow.block(i);
                for (a, &x) in ema.block_mut(i).iter_mut().zip(w) {
                    *a = tau * *a + (1.0 - tau) * x;
                }
            }
        }
    }

    /// The model blob of these networks, conditioned on `context` (`Some` exactly for a
    /// conditioned `S`; format version 4, else 3). An observed-parent form never reads the
    /// retrieval network, so its blob has none (`HR = 0`): that is what lets the device spend
    /// the memory on a wider flow network.
    pub fn bundle_bytes(&self, cfg: &CfnConfig, context: Option<ContextInfo>) -> Result<Vec<u8>> {
        if cfg.step.form.observed_parent {
            let b = Box::new(PolicyBundle::<S, ACT, H, 0> {
                sampler: self.sampler_params(cfg),
                form: cfg.step.form,
                flow: self.policy_flow().clone(),
                retrieval: RetrievalNet::zeroed(),
                obs_norm: ObsNorm::IDENTITY,
                context,
            });
            return encode_bundle(&*b);
        }
        let b = Box::new(PolicyBundle::<S, ACT, H, H> {
            sampler: self.sampler_params(cfg),
            form: cfg.step.form,
            flow: self.policy_flow().clone(),
            retrieval: (*self.retrieval).clone(),
            obs_norm: ObsNorm::IDENTITY,
            context,
        });
        encode_bundle(&*b)
    }

    fn sampler_params(&self, cfg: &CfnConfig) -> SamplerParams {
        SamplerParams {
            explore_candidates: cfg.explore_candidates,
            eval_candidates: cfg.eval_candidates,
            flow_actions: cfg.step.flow_actions as u32,
            reward_shift: cfg.step.reward_shift,
            ..SamplerParams::DEFAULT
        }
    }
}

pub(super) fn encode_bundle<const S: usize, const H: usize, const HR: usize>(
    b: &PolicyBundle<S, ACT, H, HR>,
) -> Result<Vec<u8>> {
    let mut buf = vec![0u8; PolicyBundle::<S, ACT, H, HR>::MAX_ENCODED_LEN];
    let n = b
        .encode(&mut buf)
        .map_err(|e| anyhow!("cannot encode model: {e}"))?;
    buf.truncate(n);
    Ok(buf)
}

/// What a checkpoint holds (between episodes): the trainer's state and, when on, the
/// average of the flow network.
#[derive(Serialize, Deserialize)]
#[serde(bound = "")]
pub struct State<const S: usize, const H: usize> {
    pub(super) base: Saved<S, H>,
    pub(super) ema: Option<Box<FlowNet<f32, S, ACT, H>>>,
}

/// The trainer's state, all that checkpoints held before [`CfnConfig::ema`] existed. postcard
/// lays a nested struct out as its fields in order, so a [`State`] checkpoint starts with
/// this one, and an older checkpoint reads as a `Saved` (postcard has no optional trailing
/// fields).
#[derive(Serialize, Deserialize)]
#[serde(bound = "")]
pub(super) struct Saved<const S: usize, const H: usize> {
    pub(super) flow: Box<FlowNet<f32, S, ACT, H>>,
    pub(super) retrieval: Box<RetrievalNet<f32, S, ACT, H>>,
    pub(super) flow_m: Box<FlowNet<f32, S, ACT, H>>,
    pub(super) flow_v: Box<FlowNet<f32, S, ACT, H>>,
    pub(super) flow_t: u32,
    pub(super) retrieval_m: Box<RetrievalNet<f32, S, ACT, H>>,
    pub(super) retrieval_v: Box<RetrievalNet<f32, S, ACT, H>>,
    pub(super) retrieval_t: u32,
    pub(super) store: Vec<Vec<f32>>,
    pub(super) episode: u64,
    pub(super) env_steps: u64,
    pub(super) updates: u64,
    pub(super) since_onset: u64,
    pub(super) last: Option<LastStats>,
}

impl<const S: usize, const H: usize> From<Saved<S, H>> for State<S, H> {
    fn from(base: Saved<S, H>) -> Self {
        Self { base, ema: None }
    }
}

/// Training diagnostics of the latest update.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct LastStats {
    /// Flow-matching loss.
    pub flow_loss: f64,
    /// Terminal part of it.
    pub terminal_loss: f64,
    /// Retrieval MSE (last retrieval update).
    pub retrieval_loss: f64,
}

impl<const S: usize, const H: usize> State<S, H> {
    pub(super) fn capture(agent: &Agent<S, H>, store: &EpisodeRing<S>, c: Counters) -> Self {
        let base = Saved {
            flow: agent.flow.clone(),
            retrieval: agent.retrieval.clone(),
            flow_m: Box::new(agent.tuner.flow_adam.m.clone()),
            flow_v: Box::new(agent.tuner.flow_adam.v.clone()),
            flow_t: agent.tuner.flow_adam.steps(),
            retrieval_m: Box::new(agent.tuner.retrieval_adam.m.clone()),
            retrieval_v: Box::new(agent.tuner.retrieval_adam.v.clone()),
            retrieval_t: agent.tuner.retrieval_adam.steps(),
            store: to_flat(store),
            episode: c.episode,
            env_steps: c.env_steps,
            updates: c.updates,
            since_onset: c.since_onset,
            last: c.last,
        };
        Self {
            base,
            ema: agent.ema.clone(),
        }
    }

    pub(super) fn restore(
        self,
        agent: &mut Agent<S, H>,
        cap: usize,
    ) -> Result<(EpisodeRing<S>, Counters)> {
        agent.ema = self.ema;
        let saved = self.base;
        agent.flow = saved.flow;
        agent.retrieval = saved.retrieval;
        agent.tuner.flow_adam.m = *saved.flow_m;
        agent.tuner.flow_adam.v = *saved.flow_v;
        agent.tuner.flow_adam.set_steps(saved.flow_t);
        agent.tuner.retrieval_adam.m = *saved.retrieval_m;
        agent.tuner.retrieval_adam.v = *saved.retrieval_v;
        agent.tuner.retrieval_adam.set_steps(saved.retrieval_t);
        let store = from_flat(cap, &saved.store)?;
        Ok((
            store,
            Counters {
                episode: saved.episode,
                env_steps: saved.env_steps,
                updates: saved.updates,
                since_onset: saved.since_onset,
                last: saved.last,
            },
        ))
    }
}

#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Counters {
    pub(super) episode: u64,
    pub(super) env_steps: u64,
    pub(super) updates: u64,
    pub(super) since_onset: u64,
    pub(super) last: Option<LastStats>,
}
