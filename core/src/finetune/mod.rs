//! The flow-matching fine-tuning step of CFlowNets, for a minibatch of `B` episodes of
//! `LEN` steps with `K` uniform actions per state, in fixed memory and in bounded slices.
//!
//! # The loss, with its indexing
//!
//! For a stored episode (`s_0 … s_LEN`, `a_0 … a_{LEN−1}`, see [`crate::replay`]), the
//! states that are flow-matched are `s_1 … s_LEN`: the observations *after* each action, as
//! in the reference code, which matches its `next_state` tensor. `s_0` has no parent
//! transition and is not matched. For `t ∈ 1..=LEN`, with `u_1 … u_K` and `v_1 … v_K` fresh
//! uniform actions:
//!
//! ```text
//! inflow(s_t)  = ln(1 + Σ_k F(G(s_t, u_k), u_k) + F(s_{t−1}, a_{t−1}))
//! outflow(s_t) = ln(1 + Σ_k F(s_t, v_k)        + F(s_t, a_t))          for t < LEN
//! target(s_LEN) = ln(1 + λ·R),  R = max(0, reward_shift + r_{LEN−1}),  λ = K + 1
//! L_flow = (1/B) Σ_episodes [ Σ_{t<LEN} (inflow − outflow)² + (inflow(s_LEN) − target)² ]
//! ```
//!
//! That is the reference form. [`FineTuneConfig::form`] selects the documented extensions
//! of [`crate::form`]: step rewards weight each in-edge by `e^{−β_s·r}`; the terminal reward
//! may be `exp(β·r_last)` and scaled by `Z`; in the log form the network's output is
//! `ln F = scale·z` (plus `β_s·r(s, a)` in the residual form), both sides are
//! `ln Σ e^{ln F}`, the terminal target is `ln(λ·Z) + ln R`, and with `observed_parent` the
//! inflow is the true parent edge alone (no retrieval passes).
//!
//! The parent transition `(s_{t−1}, a_{t−1})` is the true one the episode took into `s_t`;
//! the true next action `a_t` is the one it took out of `s_t`. Like the reference, the
//! parents `G(s_t, u_k)` are constants for this loss (no gradient reaches `G` through it);
//! the retrieval network is fine-tuned separately by the MSE of `G(s_{t+1}, a_t)` against
//! `s_t` over all `B·LEN` transitions of the same minibatch (mean over elements, like
//! PyTorch's `mse_loss`).
//!
//! # Memory and slicing
//!
//! The loss of one state needs only scalar sums, and `∂L/∂F` is the same for every term of
//! a sum (`±2·diff/(B·(1+Σ))`), so the backward pass *recomputes* each term's forward pass
//! instead of storing `2(K+1)` sets of activations: about a third more arithmetic, and the
//! scratch is one trace plus the `K` parents and `2K` actions of the current state. Gradients
//! accumulate in place into one gradient value per network.
//!
//! Work is cut into units (one matched state; one retrieval sample; one Adam update).
//! [`FineTuner::run_slice`] runs units until a FLOP budget is spent (at least one unit per
//! call), so a control loop can interleave adaptation with real-time control. The
//! randomness of each state is forked from the step's seed by the state's position, so the
//! result does not depend on how the step was sliced.
//!
//! # Where
//!
//! This module: the configuration, the errors, and the step's phases and slicing
//! ([`FineTuner::begin`], [`FineTuner::run_slice`], [`FineTuner::step`]); `loss`: one matched
//! state's and one retrieval sample's loss and gradient.

mod loss;

use crate::form::FlowForm;
use crate::math::Float;
use crate::nn::{
    Adam, AdamConfig, AdamError, BLOCK_SAMPLES, FlowNet, FlowTrace, Params, RetrievalNet,
    RetrievalTrace,
};
use crate::replay::{Episode, EpisodeHandle, Replay, ReplayError};
use crate::rng::SplitMix64;
use crate::sampler::ActionBox;
use core::fmt;
use rand_core::Rng;

/// Hyperparameters of a fine-tuning step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FineTuneConfig<T, const A: usize> {
    /// Optimiser of the flow network.
    pub flow_adam: AdamConfig,
    /// Optimiser of the retrieval network.
    pub retrieval_adam: AdamConfig,
    /// The box the `K` uniform actions are drawn from.
    pub actions: ActionBox<T, A>,
    /// `R = reward_shift + r_{LEN−1}`; 1 maps the sparse `reward_dist ∈ [−1, 0]` into `[0, 1]`.
    pub reward_shift: T,
    /// Update the flow network.
    pub train_flow: bool,
    /// Update the retrieval network.
    pub train_retrieval: bool,
    /// The loss's flow form (the reference, or a log-flow extension; see [`crate::form`]).
    pub form: FlowForm,
    /// Minibatches leave out the ring's this many oldest episodes, so that many can be
    /// recorded while a step runs without evicting one it reads (0: sample them all, the
    /// reference).
    pub spare_oldest: u32,
}

impl<T: Float, const A: usize> FineTuneConfig<T, A> {
    /// Adam defaults for both networks, actions in `[−1, 1]`, reward shift 1, both trained,
    /// the reference form.
    pub fn new() -> Self {
        Self {
            form: FlowForm::REFERENCE,
            flow_adam: AdamConfig::DEFAULT,
            retrieval_adam: AdamConfig::DEFAULT,
            actions: ActionBox::uniform(-T::ONE, T::ONE),
            reward_shift: T::ONE,
            train_flow: true,
            train_retrieval: true,
            spare_oldest: 0,
        }
    }
}

impl<T: Float, const A: usize> Default for FineTuneConfig<T, A> {
    fn default() -> Self {
        Self::new()
    }
}

/// Why a step was refused or aborted. After an error the step is abandoned (call
/// [`FineTuner::begin`] again); the networks are updated only by steps that succeed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FineTuneError {
    /// `run_slice` without a `begin`, or after the step finished or failed.
    NotStarted,
    /// `B`, `LEN` is 0.
    EmptyBatch,
    /// The action box is invalid.
    InvalidConfig,
    /// Sampling the minibatch failed (e.g. no complete episode yet).
    Replay(ReplayError),
    /// A sampled episode was overwritten in the ring during the step.
    ReplayChanged,
    /// The loss became NaN or infinite; nothing was updated.
    NonFiniteLoss,
    /// A gradient became NaN or infinite; the update was skipped.
    Optimiser(AdamError),
}

impl fmt::Display for FineTuneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotStarted => f.write_str("no fine-tuning step in progress"),
            Self::EmptyBatch => f.write_str("batch or episode length is zero"),
            Self::InvalidConfig => f.write_str("invalid fine-tuning configuration"),
            Self::Replay(e) => write!(f, "replay: {e}"),
            Self::ReplayChanged => f.write_str("a sampled episode was overwritten during the step"),
            Self::NonFiniteLoss => f.write_str("loss is not finite; step abandoned"),
            Self::Optimiser(e) => write!(f, "optimiser: {e}"),
        }
    }
}

impl core::error::Error for FineTuneError {}

impl From<ReplayError> for FineTuneError {
    fn from(e: ReplayError) -> Self {
        Self::Replay(e)
    }
}

impl From<AdamError> for FineTuneError {
    fn from(e: AdamError) -> Self {
        Self::Optimiser(e)
    }
}

/// Result of a completed step.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct StepStats {
    /// Flow-matching loss at the parameters before the update.
    pub flow_loss: f32,
    /// Retrieval MSE at the parameters before the update.
    pub retrieval_loss: f32,
    /// Global gradient norm of the flow network (before clipping).
    pub flow_grad_norm: f32,
    /// Global gradient norm of the retrieval network (before clipping).
    pub retrieval_grad_norm: f32,
    /// FLOPs spent.
    pub flop: u64,
}

/// Where a sliced step stands after [`FineTuner::run_slice`]: still running, or done.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SliceOutcome {
    /// More work remains: units done so far, of the total.
    Running {
        /// Units completed.
        done: u32,
        /// Units in the whole step.
        total: u32,
    },
    /// The step finished and the networks were updated.
    Done(StepStats),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Idle,
    /// Matching state `cursor` (episode `cursor / LEN`, `t = cursor % LEN + 1`).
    Flow,
    FlowUpdate,
    /// Retrieval sample `cursor` (episode `cursor / LEN`, transition `cursor % LEN`).
    Retrieval,
    RetrievalUpdate,
}

/// Optimiser state, gradients and scratch of the fine-tuning step (everything it needs
/// besides the networks and the replay ring).
///
/// # Example
///
/// ```
/// use faultflow_core::nn::{FlowNet, RetrievalNet};
/// use faultflow_core::{FineTuneConfig, FineTuner, Replay, SliceOutcome, SplitMix64};
///
/// // 10-value states, 2-value actions, both networks 8 wide, 5-step episodes, minibatches of
/// // 2 episodes, 3 uniform actions per state; a ring of 4 episodes.
/// type Tuner = FineTuner<f32, 10, 2, 8, 8, 5, 2, 3>;
/// let mut rng = SplitMix64::new(3);
/// let mut flow = FlowNet::<f32, 10, 2, 8>::zeroed();
/// let mut retrieval = RetrievalNet::<f32, 10, 2, 8>::zeroed();
/// flow.init(&mut rng);
/// retrieval.init(&mut rng);
/// let mut replay = Replay::<f32, 10, 2, 5, 4>::new();
/// for _ in 0..2 {
///     replay.begin_episode(&[0.0; 10])?;
///     for t in 1..=5 {
///         let reward = if t == 5 { -0.1 } else { 0.0 }; // sparse: the last step's alone
///         replay.record(&[0.5, -0.5], reward, &[0.1 * t as f32; 10])?;
///     }
/// }
/// let cfg = FineTuneConfig::new();
/// let mut tuner = Tuner::new();
///
/// // A whole step...
/// let stats = tuner.step(&cfg, &mut flow, &mut retrieval, &replay, &mut rng)?;
/// assert!(stats.flow_loss.is_finite());
///
/// // ...or the same work in slices of a FLOP budget, between control ticks.
/// tuner.begin(&cfg, &replay, &mut rng)?;
/// let sliced = loop {
///     match tuner.run_slice(&cfg, &mut flow, &mut retrieval, &replay, 20_000)? {
///         SliceOutcome::Running { done, total } => assert!(done < total),
///         SliceOutcome::Done(stats) => break stats,
///     }
/// };
/// assert_eq!(sliced.flop, Tuner::step_flop(true, true));
/// # Ok::<(), faultflow_core::FineTuneError>(())
/// ```
#[derive(Clone, Debug)]
pub struct FineTuner<
    T,
    const S: usize,
    const A: usize,
    const H: usize,
    const HR: usize,
    const LEN: usize,
    const B: usize,
    const K: usize,
> {
    /// Adam state of the flow network.
    pub flow_adam: Adam<T, FlowNet<T, S, A, H>>,
    /// Adam state of the retrieval network.
    pub retrieval_adam: Adam<T, RetrievalNet<T, S, A, HR>>,
    flow_grad: FlowNet<T, S, A, H>,
    retrieval_grad: RetrievalNet<T, S, A, HR>,
    parents: [[T; S]; K],
    in_actions: [[T; A]; K],
    out_actions: [[T; A]; K],
    state_part: [T; H],
    retrieval_state_part: [T; HR],
    state_grad: [T; H],
    flow_trace: FlowTrace<T, H>,
    flow_block: FlowTrace<T, H, BLOCK_SAMPLES>,
    retrieval_trace: RetrievalTrace<T, S, HR>,
    batch: [EpisodeHandle; B],
    phase: Phase,
    cursor: usize,
    done_units: u32,
    seed: SplitMix64,
    flow_loss: T,
    retrieval_loss: T,
    flow_grad_norm: f32,
    retrieval_grad_norm: f32,
    flop: u64,
}

type Flow<T, const S: usize, const A: usize, const H: usize> = FlowNet<T, S, A, H>;
type Retr<T, const S: usize, const A: usize, const H: usize> = RetrievalNet<T, S, A, H>;

impl<
    T: Float,
    const S: usize,
    const A: usize,
    const H: usize,
    const HR: usize,
    const LEN: usize,
    const B: usize,
    const K: usize,
> FineTuner<T, S, A, H, HR, LEN, B, K>
{
    /// `λ = K + 1`, the terminal-reward scale (the number of terms of a flow sum).
    pub const LAMBDA: usize = K + 1;

    /// FLOPs of matching one non-terminal state: `K` retrieval passes from a shared state
    /// part, `K + 1` full flow passes for the inflow, `K + 1` passes from a shared state part
    /// for the outflow, two logs and the loss, then for every term a recomputed forward pass
    /// and a backward pass.
    pub const FLOW_STATE_FLOP: u64 = Self::inflow_flop(K as u64) + Self::outflow_flop() + 6;
    /// FLOPs of matching the terminal state (no outflow).
    pub const FLOW_TERMINAL_FLOP: u64 = Self::inflow_flop(K as u64) + 6;
    /// FLOPs of one retrieval sample (forward, MSE, backward).
    pub const RETRIEVAL_SAMPLE_FLOP: u64 =
        Retr::<T, S, A, HR>::FORWARD_FLOP + 3 * S as u64 + Retr::<T, S, A, HR>::BACKWARD_FLOP;
    /// Units of one step (matched states, retrieval samples, two updates) when both networks
    /// are trained.
    pub const UNITS: u32 = (2 * B * LEN + 2) as u32;

    /// FLOPs of the inflow side with `k` retrieved parents (`K`, or 0 with the observed
    /// parent alone).
    const fn inflow_flop(k: u64) -> u64 {
        let terms = k + 1;
        // The retrieval network's state part is computed only when it retrieves parents.
        let retrieval_state = if k > 0 {
            Retr::<T, S, A, HR>::STATE_FLOP
        } else {
            0
        };
        retrieval_state
            + k * Retr::<T, S, A, HR>::CANDIDATE_FLOP
            + terms * Flow::<T, S, A, H>::FORWARD_FLOP
            + terms
            + 1
            + terms
                * (Flow::<T, S, A, H>::FORWARD_FLOP
                    + Flow::<T, S, A, H>::BACKWARD_CANDIDATE_FLOP
                    + Flow::<T, S, A, H>::BACKWARD_STATE_FLOP)
    }

    const fn outflow_flop() -> u64 {
        let terms = K as u64 + 1;
        Flow::<T, S, A, H>::STATE_FLOP
            + terms * Flow::<T, S, A, H>::CANDIDATE_FLOP
            + terms
            + 1
            + terms
                * (Flow::<T, S, A, H>::CANDIDATE_FLOP + Flow::<T, S, A, H>::BACKWARD_CANDIDATE_FLOP)
            + Flow::<T, S, A, H>::BACKWARD_STATE_FLOP
    }

    /// FLOPs of one complete step of the reference form training the networks selected.
    pub const fn step_flop(train_flow: bool, train_retrieval: bool) -> u64 {
        Self::step_flop_in(false, train_flow, train_retrieval)
    }

    /// [`step_flop`](Self::step_flop) of a form with the observed parent alone
    /// ([`FlowForm::observed_parent`]: no retrieval passes, one inflow term) or not.
    pub const fn step_flop_in(
        observed_parent: bool,
        train_flow: bool,
        train_retrieval: bool,
    ) -> u64 {
        let (b, len) = (B as u64, LEN as u64);
        let kr = if observed_parent { 0 } else { K as u64 };
        let mut f = 0;
        if train_flow && LEN > 0 {
            let terminal = Self::inflow_flop(kr) + 6;
            f += b * ((len - 1) * (terminal + Self::outflow_flop()) + terminal);
            f += Adam::<T, Flow<T, S, A, H>>::step_flop(Flow::<T, S, A, H>::PARAMS);
        }
        if train_retrieval && HR > 0 {
            f += b * len * Self::RETRIEVAL_SAMPLE_FLOP;
            f += Adam::<T, Retr<T, S, A, HR>>::step_flop(Retr::<T, S, A, HR>::PARAMS);
        }
        f
    }

    /// A fresh tuner (zero moments and gradients, no step in progress). `const`, and all
    /// zero bytes, so a firmware can place it in a `static` in `.bss`.
    pub const fn new() -> Self {
        Self {
            flow_adam: Adam::with_moments(FlowNet::zeroed(), FlowNet::zeroed()),
            retrieval_adam: Adam::with_moments(RetrievalNet::zeroed(), RetrievalNet::zeroed()),
            flow_grad: FlowNet::zeroed(),
            retrieval_grad: RetrievalNet::zeroed(),
            parents: [[T::ZERO; S]; K],
            in_actions: [[T::ZERO; A]; K],
            out_actions: [[T::ZERO; A]; K],
            state_part: [T::ZERO; H],
            retrieval_state_part: [T::ZERO; HR],
            state_grad: [T::ZERO; H],
            flow_trace: FlowTrace::new(),
            flow_block: FlowTrace::new(),
            retrieval_trace: RetrievalTrace::new(),
            batch: [EpisodeHandle::NONE; B],
            phase: Phase::Idle,
            cursor: 0,
            done_units: 0,
            seed: SplitMix64::new(0),
            flow_loss: T::ZERO,
            retrieval_loss: T::ZERO,
            flow_grad_norm: 0.0,
            retrieval_grad_norm: 0.0,
            flop: 0,
        }
    }

    /// Resets the optimiser state and abandons any step, in place.
    pub fn reset(&mut self) {
        self.flow_adam.reset();
        self.retrieval_adam.reset();
        self.phase = Phase::Idle;
    }

    /// The flow-network gradient of the current (or last) step.
    pub fn flow_grad(&self) -> &FlowNet<T, S, A, H> {
        &self.flow_grad
    }

    /// The retrieval-network gradient of the current (or last) step.
    pub fn retrieval_grad(&self) -> &RetrievalNet<T, S, A, HR> {
        &self.retrieval_grad
    }

    /// Flow-matching loss and retrieval MSE of the current (or last) step, in the network
    /// scalar (the `f32` values in [`StepStats`] are rounded; gradient tests need these).
    pub fn losses(&self) -> (T, T) {
        (self.flow_loss, self.retrieval_loss)
    }

    /// True while a step is in progress.
    pub fn in_progress(&self) -> bool {
        self.phase != Phase::Idle
    }

    /// True when the step in progress reads episode `h`.
    pub fn reads(&self, h: EpisodeHandle) -> bool {
        self.in_progress() && self.batch.contains(&h)
    }

    /// Starts a step: samples the `B` episodes and the step's seed from `rng`, zeroes the
    /// gradients.
    pub fn begin<R: Rng + ?Sized, const CAP: usize>(
        &mut self,
        cfg: &FineTuneConfig<T, A>,
        replay: &Replay<T, S, A, LEN, CAP>,
        rng: &mut R,
    ) -> Result<(), FineTuneError> {
        self.phase = Phase::Idle;
        if B == 0 || LEN == 0 {
            return Err(FineTuneError::EmptyBatch);
        }
        if !cfg.actions.is_valid() || !cfg.reward_shift.is_finite() || cfg.form.check().is_err() {
            return Err(FineTuneError::InvalidConfig);
        }
        if !cfg.form.runs_with_retrieval_width(HR) {
            return Err(FineTuneError::InvalidConfig);
        }
        replay.sample_batch_sparing(rng, &mut self.batch, cfg.spare_oldest as usize)?;
        self.seed = SplitMix64::new(rng.next_u64());
        self.flow_grad.fill(T::ZERO);
        self.retrieval_grad.fill(T::ZERO);
        self.flow_loss = T::ZERO;
        self.retrieval_loss = T::ZERO;
        self.flow_grad_norm = 0.0;
        self.retrieval_grad_norm = 0.0;
        self.flop = 0;
        self.done_units = 0;
        self.cursor = 0;
        self.phase = Phase::Flow;
        self.skip_disabled(cfg);
        Ok(())
    }

    fn skip_disabled(&mut self, cfg: &FineTuneConfig<T, A>) {
        if self.phase == Phase::Flow && !cfg.train_flow {
            self.phase = Phase::Retrieval;
            self.cursor = 0;
        }
        if self.phase == Phase::Retrieval && !Self::trains_retrieval(cfg) {
            self.phase = Phase::Idle;
        }
    }

    /// The retrieval network is trained when asked to and when there is one (`HR > 0`).
    fn trains_retrieval(cfg: &FineTuneConfig<T, A>) -> bool {
        cfg.train_retrieval && HR > 0
    }

    fn total_units(cfg: &FineTuneConfig<T, A>) -> u32 {
        let per = (B * LEN + 1) as u32;
        per * cfg.train_flow as u32 + per * Self::trains_retrieval(cfg) as u32
    }

    /// Runs units of the step begun by [`begin`](Self::begin) until `flop_budget` FLOPs are
    /// spent (at least one unit). The largest unit is one matched state,
    /// [`FLOW_STATE_FLOP`](Self::FLOW_STATE_FLOP). `cfg`, the networks and the sampled
    /// episodes must stay the same for the whole step; other episodes may be recorded
    /// between slices.
    pub fn run_slice<const CAP: usize>(
        &mut self,
        cfg: &FineTuneConfig<T, A>,
        flow: &mut FlowNet<T, S, A, H>,
        retrieval: &mut RetrievalNet<T, S, A, HR>,
        replay: &Replay<T, S, A, LEN, CAP>,
        flop_budget: u64,
    ) -> Result<SliceOutcome, FineTuneError> {
        if self.phase == Phase::Idle {
            return Err(FineTuneError::NotStarted);
        }
        let start = self.flop;
        let result = loop {
            match self.unit(cfg, flow, retrieval, replay) {
                Err(e) => break Err(e),
                Ok(Some(stats)) => break Ok(SliceOutcome::Done(stats)),
                Ok(None) => {}
            }
            if self.flop - start >= flop_budget {
                break Ok(SliceOutcome::Running {
                    done: self.done_units,
                    total: Self::total_units(cfg),
                });
            }
        };
        if result.is_err() {
            self.phase = Phase::Idle;
        }
        result
    }

    /// A whole step: [`begin`](Self::begin), then [`run_slice`](Self::run_slice) to the end.
    pub fn step<R: Rng + ?Sized, const CAP: usize>(
        &mut self,
        cfg: &FineTuneConfig<T, A>,
        flow: &mut FlowNet<T, S, A, H>,
        retrieval: &mut RetrievalNet<T, S, A, HR>,
        replay: &Replay<T, S, A, LEN, CAP>,
        rng: &mut R,
    ) -> Result<StepStats, FineTuneError> {
        self.begin(cfg, replay, rng)?;
        loop {
            if let SliceOutcome::Done(s) = self.run_slice(cfg, flow, retrieval, replay, u64::MAX)? {
                return Ok(s);
            }
        }
    }

    fn stats(&self) -> StepStats {
        StepStats {
            flow_loss: self.flow_loss.to_f32(),
            retrieval_loss: self.retrieval_loss.to_f32(),
            flow_grad_norm: self.flow_grad_norm,
            retrieval_grad_norm: self.retrieval_grad_norm,
            flop: self.flop,
        }
    }

    fn episode<'r, const CAP: usize>(
        &self,
        replay: &'r Replay<T, S, A, LEN, CAP>,
        b: usize,
    ) -> Result<&'r Episode<T, S, A, LEN>, FineTuneError> {
        let h = self
            .batch
            .get(b)
            .copied()
            .ok_or(FineTuneError::NotStarted)?;
        replay.episode(h).ok_or(FineTuneError::ReplayChanged)
    }

    /// One unit of work; `Some` when the step completed.
    fn unit<const CAP: usize>(
        &mut self,
        cfg: &FineTuneConfig<T, A>,
        flow: &mut FlowNet<T, S, A, H>,
        retrieval: &mut RetrievalNet<T, S, A, HR>,
        replay: &Replay<T, S, A, LEN, CAP>,
    ) -> Result<Option<StepStats>, FineTuneError> {
        match self.phase {
            Phase::Idle => return Err(FineTuneError::NotStarted),
            Phase::Flow => {
                let (b, t) = (self.cursor / LEN, self.cursor % LEN + 1);
                let ep = self.episode(replay, b)?;
                let mut rng = self.seed.fork((b * (LEN + 1) + t) as u64);
                self.match_state(cfg, flow, retrieval, ep, t, &mut rng)?;
                self.cursor += 1;
                if self.cursor == B * LEN {
                    self.phase = Phase::FlowUpdate;
                }
            }
            Phase::FlowUpdate => {
                if !self.flow_loss.is_finite() {
                    return Err(FineTuneError::NonFiniteLoss);
                }
                let r = self.flow_adam.step(&cfg.flow_adam, flow, &self.flow_grad)?;
                self.flow_grad_norm = r.grad_norm;
                self.flop += Adam::<T, Flow<T, S, A, H>>::step_flop(Flow::<T, S, A, H>::PARAMS);
                self.phase = Phase::Retrieval;
                self.cursor = 0;
                self.skip_disabled(cfg);
            }
            Phase::Retrieval => {
                let (b, t) = (self.cursor / LEN, self.cursor % LEN);
                let ep = self.episode(replay, b)?;
                self.retrieval_sample(retrieval, ep, t);
                self.cursor += 1;
                if self.cursor == B * LEN {
                    self.phase = Phase::RetrievalUpdate;
                }
            }
            Phase::RetrievalUpdate => {
                if !self.retrieval_loss.is_finite() {
                    return Err(FineTuneError::NonFiniteLoss);
                }
                let r = self.retrieval_adam.step(
                    &cfg.retrieval_adam,
                    retrieval,
                    &self.retrieval_grad,
                )?;
                self.retrieval_grad_norm = r.grad_norm;
                self.flop += Adam::<T, Retr<T, S, A, HR>>::step_flop(Retr::<T, S, A, HR>::PARAMS);
                self.phase = Phase::Idle;
            }
        }
        self.done_units += 1;
        Ok(if self.phase == Phase::Idle {
            Some(self.stats())
        } else {
            None
        })
    }
}

impl<
    T: Float,
    const S: usize,
    const A: usize,
    const H: usize,
    const HR: usize,
    const LEN: usize,
    const B: usize,
    const K: usize,
> Default for FineTuner<T, S, A, H, HR, LEN, B, K>
{
    fn default() -> Self {
        Self::new()
    }
}
