//! A flow network as a policy: the read-outs (argmax, flow-weighted mean), evaluating a
//! blob, and decoding one for the host. A conditioned network ([`super::conditioned`]) also
//! reads the fault context, from the arm it acts on or the healthy one ([`ContextSource`]).

use super::conditioned::{ContextFeed, Feeder, compose};
use super::select::BatchedSampler;
use crate::eval::Policy;
use crate::width::with_width;
use anyhow::{Context as _, Result, anyhow, bail};
use faultflow_core::bundle::{BundleError, ContextInfo, PolicyBundle, SamplerParams};
use faultflow_core::context::{BOUNDS, CONDITIONED_STATE, CTX, Context};
use faultflow_core::env::EPISODE_LEN as LEN;
use faultflow_core::env::EnvConfig;
use faultflow_core::nn::FlowNet;
use faultflow_core::sampler::{ActionBox, SampleMode};
use faultflow_core::{ACT, FlowForm, OBS, ReacherParams, SplitMix64};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Where a conditioned policy's context `c` comes from in an evaluation (`--context`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ContextSource {
    /// The true `c` of the arm the env runs, at every step (a progressive fault moves it):
    /// what a perfect identifier would feed.
    Oracle,
    /// The healthy arm's `c`: what a conditioned policy does when never told of the fault.
    Healthy,
}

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

/// The CFlowNet policy for evaluation (argmax over `m` candidates unless told otherwise),
/// of a network with `S`-wide states: [`OBS`], or [`CONDITIONED_STATE`] for a conditioned one,
/// which reads the context as [`context`](Self::context) says (the oracle by default).
pub struct FlowPolicy<'a, const S: usize, const H: usize> {
    net: &'a FlowNet<f32, S, ACT, H>,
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
    /// Where `c` comes from (conditioned networks).
    source: ContextSource,
    /// The range `c` is clamped into: the blob's trained range.
    bounds: [[f32; 2]; CTX],
    /// The `c` the next action reads (before any noise).
    c: [f32; CTX],
    /// Std of the identification error added to `c` (0: none), and its stream.
    noise: f32,
    noise_rng: SplitMix64,
    /// Episodes begun (each draws its own noise offset).
    episode: u64,
    feeder: Option<Feeder>,
}

impl<'a, const S: usize, const H: usize> FlowPolicy<'a, S, H> {
    /// Argmax over `m` candidates, candidates drawn from `seed`.
    pub fn new(net: &'a FlowNet<f32, S, ACT, H>, m: u32, seed: u64) -> Self {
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
            source: ContextSource::Oracle,
            bounds: BOUNDS,
            c: Context::healthy().0,
            noise: 0.0,
            noise_rng: SplitMix64::new(seed ^ 0xc0_7e47),
            episode: 0,
            feeder: None,
        }
    }
}

impl<const S: usize, const H: usize> FlowPolicy<'_, S, H> {
    /// Reads the network in the form it was trained in (log-flow, residual, time step).
    pub fn flow_form(mut self, form: &FlowForm) -> Self {
        self.sampler = BatchedSampler::for_form(form);
        self.form = *form;
        self
    }

    /// A conditioned network's `c`: from `source`, clamped into `bounds` (a blob's trained
    /// range, so the network never reads a `c` it was not trained on).
    pub fn context(mut self, source: ContextSource, bounds: [[f32; 2]; CTX]) -> Self {
        self.source = source;
        self.bounds = bounds;
        let mut c = Context::healthy();
        c.clamp_to(&bounds);
        self.c = c.0;
        self
    }

    /// An identification error on `c`: Gaussian noise of std `sigma` as a conditioned run's
    /// `noisy:SIGMA` feed draws it (an offset per episode and a jitter per step), from a
    /// stream of the policy's seed.
    pub fn context_noise(mut self, sigma: f32) -> Self {
        self.noise = sigma;
        self
    }

    /// The `c` the next action reads, before any noise.
    pub fn current_context(&self) -> [f32; CTX] {
        self.c
    }

    /// The `c` fed to the network at this step: `c`, or with noise `c` plus its error,
    /// clamped into the range.
    fn fed_context(&mut self) -> [f32; CTX] {
        if self.noise == 0.0 || S != CONDITIONED_STATE {
            return self.c;
        }
        if self.t == 0 || self.feeder.is_none() {
            let rng = self.noise_rng.fork(self.episode);
            self.feeder = Some(Feeder::new(ContextFeed::Noisy(self.noise), rng));
            self.episode += 1;
        }
        let truth = Context(self.c);
        let mut c = Context(self.feeder.as_mut().map_or(self.c, |f| f.next(&truth)));
        c.clamp_to(&self.bounds);
        c.0
    }
}

impl<const S: usize, const H: usize> Policy for FlowPolicy<'_, S, H> {
    fn wants_arm(&self) -> bool {
        S == CONDITIONED_STATE && self.source == ContextSource::Oracle
    }

    fn see_arm(&mut self, arm: &ReacherParams) {
        if self.wants_arm() {
            let mut c = Context::of(arm);
            c.clamp_to(&self.bounds);
            self.c = c.0;
        }
    }

    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        let boxa = ActionBox::uniform(-1.0, 1.0);
        let mut obs = *obs;
        self.form.observe(&mut obs, self.t, LEN);
        let c = self.fed_context();
        let state = compose::<S>(&obs, &c);
        let obs = &state;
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
    /// Where a conditioned blob's context comes from (`None`: the oracle); refused for an
    /// unconditioned blob.
    pub context: Option<ContextSource>,
    /// A conditioned blob's identification error: std of the noise on its `c` (0: none;
    /// [`FlowPolicy::context_noise`]).
    pub context_noise: f32,
    /// Identification and planning around the policy, as the firmware does (`None`: the
    /// policy acts alone).
    pub plan: Option<crate::planned::PlanEval>,
}

impl Default for ReadoutOpts {
    /// The blob's own evaluation read-out: argmax over its evaluation candidates, no
    /// refinement, a conditioned blob told its arm (`faultflow eval`'s defaults).
    fn default() -> Self {
        Self {
            readout: Readout::Argmax,
            candidates: None,
            refine: 0,
            refine_width: 0.25,
            context: None,
            context_noise: 0.0,
            plan: None,
        }
    }
}

/// Evaluates the blob `bytes` (read from `path`, which errors name) on `cfg`, on episodes
/// `first..first + episodes` of the evaluation stream of `seed`: the argmax policy over the
/// blob's eval candidates unless `opts` says otherwise. Model files of either kind go
/// through [`crate::run::model_file::evaluate`], which reads the file once and calls this.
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
    let conditioned = header.context.is_some();
    if (opts.context.is_some() || opts.context_noise != 0.0) && !conditioned {
        bail!(
            "--context and --context-noise are for a conditioned model; {} is unconditioned \
             (it reads no fault context)",
            path.display()
        );
    }
    if !(opts.context_noise.is_finite() && opts.context_noise >= 0.0) {
        bail!("--context-noise must be finite and ≥ 0");
    }
    let run = if conditioned {
        with_width!(
            CFN,
            h,
            eval_conditioned(bytes, path, cfg, first, episodes, seed, opts)
        )
    } else {
        with_width!(
            CFN,
            h,
            eval_plain(bytes, path, cfg, first, episodes, seed, opts)
        )
    };
    run.with_context(|| format!("cannot evaluate {}", path.display()))
}

fn eval_plain<const H: usize>(
    bytes: &[u8],
    path: &Path,
    cfg: &EnvConfig,
    first: usize,
    episodes: usize,
    seed: u64,
    opts: ReadoutOpts,
) -> Result<crate::eval::Evaluation> {
    eval_h::<OBS, H>(bytes, path, cfg, first, episodes, seed, opts)
}

fn eval_conditioned<const H: usize>(
    bytes: &[u8],
    path: &Path,
    cfg: &EnvConfig,
    first: usize,
    episodes: usize,
    seed: u64,
    opts: ReadoutOpts,
) -> Result<crate::eval::Evaluation> {
    eval_h::<CONDITIONED_STATE, H>(bytes, path, cfg, first, episodes, seed, opts)
}

pub(super) fn eval_h<const S: usize, const H: usize>(
    bytes: &[u8],
    path: &Path,
    cfg: &EnvConfig,
    first: usize,
    episodes: usize,
    seed: u64,
    opts: ReadoutOpts,
) -> Result<crate::eval::Evaluation> {
    let d = decode_flow::<S, H>(bytes).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let m = opts.candidates.unwrap_or(d.sampler.eval_candidates);
    let mut pol = FlowPolicy::new(&d.flow, m, seed ^ 0x5eed).flow_form(&d.form);
    if let Some(ctx) = d.context {
        pol = pol
            .context(opts.context.unwrap_or(ContextSource::Oracle), ctx.bounds)
            .context_noise(opts.context_noise);
    }
    pol.readout = opts.readout;
    pol.refine = opts.refine;
    pol.refine_width = opts.refine_width;
    crate::planned::evaluate_with(&mut pol, opts.plan, cfg, first, episodes, seed)
}

/// A blob's flow network and what reads it.
pub struct DecodedFlow<const S: usize, const H: usize> {
    /// The flow network.
    pub flow: Box<FlowNet<f32, S, ACT, H>>,
    /// Sampler parameters.
    pub sampler: SamplerParams,
    /// The flow form.
    pub form: FlowForm,
    /// The context it is conditioned on (`Some` exactly for `S = CONDITIONED_STATE`).
    pub context: Option<ContextInfo>,
}

/// The flow network, sampler parameters, form and context of a blob with or without a
/// retrieval network (`HR = H`, or 0 for observed-parent forms).
pub fn decode_flow<const S: usize, const H: usize>(
    bytes: &[u8],
) -> Result<DecodedFlow<S, H>, BundleError> {
    let (header, _) = PolicyBundle::<S, ACT, H, 0>::peek_header(bytes)?;
    if header.dims.retrieval_hidden == 0 {
        let b = Box::new(PolicyBundle::<S, ACT, H, 0>::decode(bytes)?);
        Ok(DecodedFlow {
            flow: Box::new(b.flow),
            sampler: b.sampler,
            form: b.form,
            context: b.context,
        })
    } else {
        let b = Box::new(PolicyBundle::<S, ACT, H, H>::decode(bytes)?);
        Ok(DecodedFlow {
            flow: Box::new(b.flow),
            sampler: b.sampler,
            form: b.form,
            context: b.context,
        })
    }
}
