//! A flow network as a policy: the read-outs (argmax, flow-weighted mean), evaluating a
//! blob, and decoding one for the host.

use super::select::BatchedSampler;
use crate::eval::Policy;
use crate::width::with_width;
use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::SplitMix64;
use faultflow_core::bundle::{BundleError, PolicyBundle, SamplerParams};
use faultflow_core::env::EPISODE_LEN as LEN;
use faultflow_core::env::EnvConfig;
use faultflow_core::nn::FlowNet;
use faultflow_core::sampler::{ActionBox, SampleMode};
use faultflow_core::{ACT, FlowForm, OBS};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How the evaluation policy reads an action out of the flow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Readout {
    /// The candidate with the largest flow (the study's evaluation).
    Argmax,
    /// The flow-weighted mean of the candidates (extension; see `BatchedSampler::last_mean`).
    Mean,
    /// A sample ∝ F (the training policy).
    Sample,
}

/// The CFlowNet policy for evaluation (argmax over `m` candidates unless told otherwise).
pub struct FlowPolicy<'a, const H: usize> {
    net: &'a FlowNet<f32, OBS, ACT, H>,
    /// Read-out of the action.
    pub readout: Readout,
    sampler: BatchedSampler,
    m: u32,
    rng: SplitMix64,
    /// Selections that failed (non-finite flows); the action was zero.
    pub failures: u64,
    /// How the network is read (and whether it sees the time step).
    form: FlowForm,
    /// Step within the episode (episodes have a fixed length).
    t: usize,
    /// Local refinement of the argmax: this many more candidates in a box of half-width
    /// `refine_width` around it (0: none).
    pub refine: u32,
    /// Half-width of the refinement box.
    pub refine_width: f32,
}

impl<'a, const H: usize> FlowPolicy<'a, H> {
    /// Argmax over `m` candidates, candidates drawn from `seed`.
    pub fn new(net: &'a FlowNet<f32, OBS, ACT, H>, m: u32, seed: u64) -> Self {
        Self {
            net,
            readout: Readout::Argmax,
            sampler: BatchedSampler::default(),
            m,
            rng: SplitMix64::new(seed),
            failures: 0,
            form: FlowForm::REFERENCE,
            t: 0,
            refine: 0,
            refine_width: 0.25,
        }
    }
}

impl<const H: usize> FlowPolicy<'_, H> {
    /// Reads the network in the form it was trained in (log-flow, residual, time step).
    pub fn flow_form(mut self, form: &FlowForm) -> Self {
        self.sampler = BatchedSampler::for_form(form);
        self.form = *form;
        self
    }
}

impl<const H: usize> Policy for FlowPolicy<'_, H> {
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        let boxa = ActionBox::uniform(-1.0, 1.0);
        let mut obs = *obs;
        self.form.observe(&mut obs, self.t, LEN);
        let obs = &obs;
        self.t = (self.t + 1) % LEN;
        let mode = match self.readout {
            Readout::Sample => SampleMode::Proportional,
            _ => SampleMode::Argmax,
        };
        let first = match self
            .sampler
            .select(self.net, obs, &boxa, self.m, mode, &mut self.rng)
        {
            Ok(s) => s,
            Err(_) => {
                self.failures += 1;
                return [0.0; ACT];
            }
        };
        if self.refine > 0 && self.readout != Readout::Sample {
            // The local refinement: more candidates around the argmax, and then their
            // flow-weighted mean or the better of the two argmaxes (as the firmware does).
            let near = boxa.around(&first.action, self.refine_width);
            return match self
                .sampler
                .select(self.net, obs, &near, self.refine, mode, &mut self.rng)
            {
                Ok(r) if self.readout == Readout::Mean => r.mean,
                Ok(r) if r.flow > first.flow => r.action,
                _ => first.action,
            };
        }
        if self.readout == Readout::Mean {
            first.mean
        } else {
            first.action
        }
    }
}

/// How an evaluation reads actions out of a blob's flow network.
#[derive(Clone, Copy, Debug)]
pub struct ReadoutOpts {
    /// Argmax, flow-weighted mean or a sample.
    pub readout: Readout,
    /// Candidates per selection (None: the blob's evaluation M).
    pub candidates: Option<u32>,
    /// Argmax only: this many more candidates around the argmax (0: none).
    pub refine: u32,
    /// Half-width of the refinement box.
    pub refine_width: f32,
}

impl Default for ReadoutOpts {
    /// The blob's own evaluation read-out: argmax over its evaluation candidates, no
    /// refinement (`faultflow eval`'s defaults).
    fn default() -> Self {
        Self {
            readout: Readout::Argmax,
            candidates: None,
            refine: 0,
            refine_width: 0.25,
        }
    }
}

/// Evaluates the blob `bytes` (read from `path`, which errors name) on `cfg`, on episodes
/// `first..first + episodes` of the evaluation stream of `seed`: the argmax policy over the
/// blob's eval candidates unless `opts` says otherwise. Model files of either kind go
/// through [`crate::model_file::evaluate`], which reads the file once and calls this.
pub fn eval_blob(
    bytes: &[u8],
    path: &Path,
    cfg: &EnvConfig,
    first: usize,
    episodes: usize,
    seed: u64,
    opts: ReadoutOpts,
) -> Result<crate::eval::Evaluation> {
    if opts.candidates == Some(0) {
        bail!("--candidates must be positive");
    }
    if !(opts.refine_width > 0.0 && opts.refine_width.is_finite()) {
        bail!("--refine-width must be positive");
    }
    let (header, _) = PolicyBundle::<OBS, ACT, 32, 32>::peek_header(bytes)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let h = header.dims.hidden as usize;
    with_width!(
        CFN,
        h,
        eval_h(bytes, path, cfg, first, episodes, seed, opts)
    )
    .with_context(|| format!("cannot evaluate {}", path.display()))
}

pub(super) fn eval_h<const H: usize>(
    bytes: &[u8],
    path: &Path,
    cfg: &EnvConfig,
    first: usize,
    episodes: usize,
    seed: u64,
    opts: ReadoutOpts,
) -> Result<crate::eval::Evaluation> {
    let (flow, sampler, form) =
        decode_flow::<H>(bytes).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let m = opts.candidates.unwrap_or(sampler.eval_candidates);
    let mut pol = FlowPolicy::new(&flow, m, seed ^ 0x5eed).flow_form(&form);
    pol.readout = opts.readout;
    pol.refine = opts.refine;
    pol.refine_width = opts.refine_width;
    crate::eval::evaluate_from(&mut pol, cfg, first, episodes, seed)
}

/// The flow network, sampler parameters and form of a blob with or without a retrieval
/// network (`HR = H`, or 0 for observed-parent forms).
pub fn decode_flow<const H: usize>(
    bytes: &[u8],
) -> Result<(Box<FlowNet<f32, OBS, ACT, H>>, SamplerParams, FlowForm), BundleError> {
    let (header, _) = PolicyBundle::<OBS, ACT, H, 0>::peek_header(bytes)?;
    if header.dims.retrieval_hidden == 0 {
        let b = Box::new(PolicyBundle::<OBS, ACT, H, 0>::decode(bytes)?);
        Ok((Box::new(b.flow), b.sampler, b.form))
    } else {
        let b = Box::new(PolicyBundle::<OBS, ACT, H, H>::decode(bytes)?);
        Ok((Box::new(b.flow), b.sampler, b.form))
    }
}
