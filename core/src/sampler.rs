//! The CFlowNet action sampler: at state `s`, draw `M` actions uniformly from the action
//! box, score each by `F(s, a)`, and return one with probability ∝ F (exploration) or the
//! best one (evaluation).
//!
//! The draw is streamed, so `M` costs time and never memory: the state part of the first
//! layer is computed once, each candidate is scored and then either kept or dropped at once.
//! Sampling ∝ F uses single-item weighted reservoir sampling: after `i` candidates with
//! running total `W_i`, candidate `i` replaces the kept one with probability `F_i / W_i`,
//! which leaves candidate `j` kept with probability exactly `F_j / W_M`.
//!
//! A network trained in the log-flow form ([`FlowForm`]) is read in the log domain: each
//! candidate's score is `ln F(s, a)`, the running total is `ln Σ F` ([`log_reservoir`]), and
//! the weights are never exponentiated (they over- or underflow for sharp flows).
//!
//! Candidate actions and the keep/drop decisions come from two separate streams
//! ([`select_action_split`]), so a test can hold the candidate set fixed and check the
//! choice frequencies exactly; [`select_action`] forks both from one generator.

use crate::form::{FlowForm, dense_reward_at, fingertip_distance};
use crate::math::Float;
use crate::nn::{BLOCK_SAMPLES, FlowNet, FlowTrace, unit};
use crate::rng::SplitMix64;
use core::fmt;
use rand_core::Rng;
use serde::{Deserialize, Serialize};

/// Exploration or evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SampleMode {
    /// Sample a candidate with probability ∝ F (training, adaptation).
    #[default]
    Proportional,
    /// The candidate with the largest F (evaluation).
    Argmax,
}

/// A box `[lo, hi]` per action component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionBox<T, const A: usize> {
    /// Lower bounds.
    pub lo: [T; A],
    /// Upper bounds.
    pub hi: [T; A],
}

impl<T: Float, const A: usize> ActionBox<T, A> {
    /// The same interval `[lo, hi]` for every component (Reacher: `[−1, 1]`).
    pub fn uniform(lo: T, hi: T) -> Self {
        Self {
            lo: [lo; A],
            hi: [hi; A],
        }
    }

    /// The box of half-width `w` around `center`, clipped to this one (the local refinement
    /// of an argmax).
    pub fn around(&self, center: &[T; A], w: T) -> Self {
        Self {
            lo: core::array::from_fn(|i| (center[i] - w).max(self.lo[i])),
            hi: core::array::from_fn(|i| (center[i] + w).min(self.hi[i])),
        }
    }

    /// True when every bound is finite, `lo ≤ hi` and the width `hi − lo` is finite too
    /// ([`draw`](Self::draw) computes `lo + (hi − lo)·u`: `[−f32::MAX, f32::MAX]` would draw
    /// infinities).
    pub fn is_valid(&self) -> bool {
        self.lo
            .iter()
            .zip(&self.hi)
            .all(|(l, h)| l.is_finite() && h.is_finite() && l <= h && (*h - *l).is_finite())
    }

    /// A uniform draw from the box.
    #[inline]
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R, out: &mut [T; A]) {
        for ((o, l), h) in out.iter_mut().zip(&self.lo).zip(&self.hi) {
            *o = *l + (*h - *l) * unit::<T, R>(rng);
        }
    }
}

/// What [`select_action`] chose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Selection<T, const A: usize> {
    /// The action.
    pub action: [T; A],
    /// Its flow `F(s, a)` (log form: `ln F(s, a)`).
    pub flow: T,
    /// Position of the chosen candidate in the draw (0-based).
    pub index: u32,
    /// `Σ F` over all candidates, the sampler's normaliser (log form: `ln Σ F`).
    pub total_flow: T,
    /// The flow-weighted mean of the candidates, `Σ F·a / Σ F`: a read-out that averages
    /// the near-best actions instead of taking one (in the log form a soft argmax).
    pub mean: [T; A],
}

/// Why a selection was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SamplerError {
    /// `M = 0`.
    NoCandidates,
    /// The state holds a NaN or an infinity.
    NonFiniteState,
    /// The action box has a non-finite bound or `lo > hi`.
    InvalidActionBox,
    /// The network produced a NaN or infinite flow (its weights are broken).
    NonFiniteFlow,
    /// The flow form is inconsistent ([`FlowForm::check`]).
    InvalidForm,
}

impl fmt::Display for SamplerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::NoCandidates => "need at least one candidate action",
            Self::NonFiniteState => "state is not finite",
            Self::InvalidActionBox => "action box is invalid",
            Self::NonFiniteFlow => "flow network produced a non-finite flow",
            Self::InvalidForm => "flow form is inconsistent",
        })
    }
}

impl core::error::Error for SamplerError {}

/// Scratch of one selection (the state part, and a block of candidates with their
/// activations: [`BLOCK_SAMPLES`] are scored at once). Owned by the caller so its size is
/// visible in the memory budget and large-`H` hosts can box it.
#[derive(Clone, Debug)]
pub struct SamplerScratch<T, const A: usize, const H: usize> {
    state_part: [T; H],
    trace: FlowTrace<T, H, BLOCK_SAMPLES>,
    candidates: [[T; A]; BLOCK_SAMPLES],
}

impl<T: Float, const A: usize, const H: usize> SamplerScratch<T, A, H> {
    /// Zeroed scratch.
    pub const fn new() -> Self {
        Self {
            state_part: [T::ZERO; H],
            trace: FlowTrace::new(),
            candidates: [[T::ZERO; A]; BLOCK_SAMPLES],
        }
    }
}

impl<T: Float, const A: usize, const H: usize> Default for SamplerScratch<T, A, H> {
    fn default() -> Self {
        Self::new()
    }
}

/// FLOPs of one selection over `m` candidates: the state part once, then per candidate the
/// network from the state part, 2 for the running sum and keep test and `1 + 3A` for the
/// running mean.
pub const fn select_flop<const S: usize, const A: usize, const H: usize>(m: u32) -> u64 {
    FlowNet::<f32, S, A, H>::STATE_FLOP
        + m as u64 * (FlowNet::<f32, S, A, H>::CANDIDATE_FLOP + 2 + 1 + 3 * A as u64)
}

/// Chooses an action at `state` from `m` uniform candidates (see the module docs), reading
/// the network in the reference form. Deterministic in `rng`.
///
/// # Example
///
/// ```
/// use faultflow_core::SplitMix64;
/// use faultflow_core::nn::FlowNet;
/// use faultflow_core::sampler::{ActionBox, SampleMode, SamplerScratch, select_action};
///
/// let mut net = FlowNet::<f32, 10, 2, 16>::zeroed();
/// net.init(&mut SplitMix64::new(1));
/// let mut scratch = SamplerScratch::new();
/// let state = [0.1; 10];
/// let actions = ActionBox::uniform(-1.0, 1.0);
/// let mut rng = SplitMix64::new(2);
/// let argmax = SampleMode::Argmax;
/// let best = select_action(&net, &mut scratch, &state, &actions, 64, argmax, &mut rng)?;
/// assert!(best.action.iter().all(|a| (-1.0..=1.0).contains(a)));
/// assert!(best.index < 64 && best.flow > 0.0 && best.flow <= best.total_flow);
///
/// // The same generator state draws the same candidates: the same choice.
/// let mut rng = SplitMix64::new(2);
/// let again = select_action(&net, &mut scratch, &state, &actions, 64, argmax, &mut rng)?;
/// assert_eq!(again, best);
/// # Ok::<(), faultflow_core::SamplerError>(())
/// ```
pub fn select_action<T: Float, R: Rng + ?Sized, const S: usize, const A: usize, const H: usize>(
    net: &FlowNet<T, S, A, H>,
    scratch: &mut SamplerScratch<T, A, H>,
    state: &[T; S],
    actions: &ActionBox<T, A>,
    m: u32,
    mode: SampleMode,
    rng: &mut R,
) -> Result<Selection<T, A>, SamplerError> {
    select_action_in(
        &FlowForm::REFERENCE,
        net,
        scratch,
        state,
        actions,
        m,
        mode,
        rng,
    )
}

/// [`select_action`] for a network trained in `form` (`state` as [`FlowForm::observe`]
/// gives it).
#[allow(clippy::too_many_arguments)]
pub fn select_action_in<
    T: Float,
    R: Rng + ?Sized,
    const S: usize,
    const A: usize,
    const H: usize,
>(
    form: &FlowForm,
    net: &FlowNet<T, S, A, H>,
    scratch: &mut SamplerScratch<T, A, H>,
    state: &[T; S],
    actions: &ActionBox<T, A>,
    m: u32,
    mode: SampleMode,
    rng: &mut R,
) -> Result<Selection<T, A>, SamplerError> {
    let base = SplitMix64::new(rng.next_u64());
    select_action_split(
        form,
        net,
        scratch,
        state,
        actions,
        m,
        mode,
        &mut base.fork(0),
        &mut base.fork(1),
    )
}

/// [`select_action_in`] with the candidate stream and the choice stream given separately.
#[allow(clippy::too_many_arguments)]
pub fn select_action_split<
    T: Float,
    R1: Rng + ?Sized,
    R2: Rng + ?Sized,
    const S: usize,
    const A: usize,
    const H: usize,
>(
    form: &FlowForm,
    net: &FlowNet<T, S, A, H>,
    scratch: &mut SamplerScratch<T, A, H>,
    state: &[T; S],
    actions: &ActionBox<T, A>,
    m: u32,
    mode: SampleMode,
    candidates: &mut R1,
    choice: &mut R2,
) -> Result<Selection<T, A>, SamplerError> {
    if m == 0 {
        return Err(SamplerError::NoCandidates);
    }
    if !state.iter().all(|x| x.is_finite()) {
        return Err(SamplerError::NonFiniteState);
    }
    if !actions.is_valid() {
        return Err(SamplerError::InvalidActionBox);
    }
    if form.check().is_err() {
        return Err(SamplerError::InvalidForm);
    }
    net.state_part(state, &mut scratch.state_part);
    let mut best = Selection {
        action: [T::ZERO; A],
        flow: T::ZERO,
        index: 0,
        total_flow: T::ZERO,
        mean: [T::ZERO; A],
    };
    let log = form.log_flow;
    let scale = T::from_f32(form.log_scale());
    let beta = T::from_f32(form.residual_beta());
    // The state's part of the residual's reward, shared by every candidate.
    let distance = if beta != T::ZERO {
        fingertip_distance(state)
    } else {
        T::ZERO
    };
    // Candidates are drawn and scored a block at a time (one loaded weight serves the whole
    // block), then taken in draw order; only the `m` real ones are drawn. A last, partial
    // block scores stale entries too and ignores them.
    let mut i = 0u32;
    while i < m {
        let n = ((m - i) as usize).min(BLOCK_SAMPLES);
        for c in scratch.candidates.iter_mut().take(n) {
            actions.draw(candidates, c);
        }
        let z = net.logits_from_state_part(
            &scratch.state_part,
            scratch.candidates.each_ref(),
            &mut scratch.trace,
        );
        for (cand, z) in scratch.candidates.iter().zip(z).take(n) {
            // The candidate's score (F, or ln F in the log form), the running total and
            // whether the proportional draw keeps it.
            let proportional = mode == SampleMode::Proportional && i > 0;
            let (score, sampled) = if log {
                let mut u = scale * z;
                if beta != T::ZERO {
                    u += beta * dense_reward_at(distance, cand);
                }
                if !u.is_finite() {
                    return Err(SamplerError::NonFiniteFlow);
                }
                let draw = if proportional {
                    unit::<T, R2>(choice)
                } else {
                    T::ZERO
                };
                let (total, sampled) = log_reservoir(i == 0, best.total_flow, u, draw);
                best.total_flow = total;
                // The running mean moves toward this candidate by its share of the total.
                let share = if i == 0 { T::ONE } else { (u - total).exp() };
                towards(&mut best.mean, cand, share);
                (u, sampled)
            } else {
                let f = z.softplus();
                if !f.is_finite() {
                    return Err(SamplerError::NonFiniteFlow);
                }
                best.total_flow += f;
                if best.total_flow > T::ZERO {
                    towards(&mut best.mean, cand, f / best.total_flow);
                } else if i == 0 {
                    best.mean = *cand;
                }
                (
                    f,
                    !proportional || unit::<T, R2>(choice) * best.total_flow < f,
                )
            };
            let keep = match mode {
                // The first candidate is always kept, so an all-zero flow still returns one.
                SampleMode::Proportional => sampled,
                SampleMode::Argmax => i == 0 || score > best.flow,
            };
            if keep {
                best.action = *cand;
                best.flow = score;
                best.index = i;
            }
            i += 1;
        }
    }
    Ok(best)
}

/// `mean ← mean + share·(a − mean)`: a running weighted mean after one more element whose
/// weight is `share` of the new total.
#[inline]
fn towards<T: Float, const A: usize>(mean: &mut [T; A], a: &[T; A], share: T) {
    for (m, x) in mean.iter_mut().zip(a) {
        *m += share * (*x - *m);
    }
}

/// One step of weighted reservoir sampling with log-weights: after candidates with
/// log-weights `z_0 … z_i`, `ln Σ e^z` is the returned total and candidate `i` replaces the
/// kept one with probability `e^{z_i} / Σ e^z` (`u` uniform in `[0, 1)`), which keeps each
/// candidate with probability ∝ `e^z` without forming `e^z`. `first` starts the sum.
#[inline]
pub fn log_reservoir<T: Float>(first: bool, total_prev: T, z: T, u: T) -> (T, bool) {
    if first {
        return (z, true);
    }
    let (hi, lo) = if z > total_prev {
        (z, total_prev)
    } else {
        (total_prev, z)
    };
    let total = hi + (lo - hi).exp().ln_1p();
    (total, u < (z - total).exp())
}
