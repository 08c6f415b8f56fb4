//! The edge-flow network `F(s, a) ≥ 0`: `(state ⊕ action) → H → H → 1`, ReLU hidden
//! layers, softplus output.

use super::{Dense, Params, SplitDense, axpy, relu, relu_backward};
use crate::math::Float;
use rand_core::Rng;
use serde::{Deserialize, Serialize};

/// Edge-flow network with state size `S`, action size `A`, hidden width `H`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(serialize = "T: Serialize", deserialize = "T: Deserialize<'de>"))]
pub struct FlowNet<T, const S: usize, const A: usize, const H: usize> {
    /// Input layer, state and action columns apart.
    pub l1: SplitDense<T, S, A, H>,
    /// Hidden layer.
    pub l2: Dense<T, H, H>,
    /// Output layer (pre-softplus).
    pub l3: Dense<T, H, 1>,
}

/// Activations of one forward pass, kept for the backward pass, plus its scratch.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowTrace<T, const H: usize> {
    /// First hidden layer after ReLU.
    pub h1: [T; H],
    /// Second hidden layer after ReLU.
    pub h2: [T; H],
    /// Output before softplus.
    pub z: T,
    /// Backward scratch: gradient at the first hidden layer's pre-activation.
    pub g1: [T; H],
    /// Backward scratch: gradient at the second hidden layer's pre-activation.
    pub g2: [T; H],
}

impl<T: Float, const H: usize> FlowTrace<T, H> {
    /// A zeroed trace.
    pub const fn new() -> Self {
        Self {
            h1: [T::ZERO; H],
            h2: [T::ZERO; H],
            z: T::ZERO,
            g1: [T::ZERO; H],
            g2: [T::ZERO; H],
        }
    }
}

impl<T: Float, const H: usize> Default for FlowTrace<T, H> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Float, const S: usize, const A: usize, const H: usize> FlowNet<T, S, A, H> {
    /// Number of parameters.
    pub const PARAMS: usize =
        SplitDense::<T, S, A, H>::PARAMS + Dense::<T, H, H>::PARAMS + Dense::<T, H, 1>::PARAMS;
    /// FLOPs of [`state_part`](Self::state_part).
    pub const STATE_FLOP: u64 = SplitDense::<T, S, A, H>::STATE_FLOP;
    /// FLOPs of [`forward_from_state_part`](Self::forward_from_state_part): action columns
    /// and add, ReLU, hidden layer, ReLU, output, softplus (counted as 1).
    pub const CANDIDATE_FLOP: u64 = SplitDense::<T, S, A, H>::ACTION_FLOP
        + H as u64
        + Dense::<T, H, H>::FORWARD_FLOP
        + H as u64
        + Dense::<T, H, 1>::FORWARD_FLOP
        + 1;
    /// FLOPs of a full [`forward`](Self::forward).
    pub const FORWARD_FLOP: u64 = Self::STATE_FLOP + Self::CANDIDATE_FLOP;
    /// FLOPs of [`backward_shared_state`](Self::backward_shared_state) (everything but the
    /// state columns): output layer, ReLU mask, hidden layer and its input gradient, ReLU
    /// mask, action columns, accumulation into the shared sum.
    pub const BACKWARD_CANDIDATE_FLOP: u64 = 2
        + Dense::<T, H, 1>::BACKWARD_FLOP
        + 2 * H as u64
        + Dense::<T, H, H>::BACKWARD_FLOP
        + Dense::<T, H, H>::BACKWARD_INPUT_FLOP
        + H as u64
        + SplitDense::<T, S, A, H>::BACKWARD_ACTION_FLOP
        + H as u64;
    /// FLOPs of [`finish_shared_state`](Self::finish_shared_state).
    pub const BACKWARD_STATE_FLOP: u64 = SplitDense::<T, S, A, H>::BACKWARD_STATE_FLOP;

    /// All parameters zero (use as a gradient accumulator).
    pub const fn zeroed() -> Self {
        Self {
            l1: SplitDense::zeroed(),
            l2: Dense::zeroed(),
            l3: Dense::zeroed(),
        }
    }

    /// PyTorch-default initialisation of every layer.
    pub fn init<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        self.l1.init(rng);
        self.l2.init(rng);
        self.l3.init(rng);
    }

    /// The state's contribution to the first layer, `W_s s + b`, shared by every action
    /// scored at `s`.
    #[inline]
    pub fn state_part(&self, s: &[T; S], sp: &mut [T; H]) {
        self.l1.state_part(s, sp);
    }

    /// `F(s, a)` from a precomputed [`state_part`](Self::state_part); fills `tr` for a
    /// backward pass.
    #[inline]
    pub fn forward_from_state_part(&self, sp: &[T; H], a: &[T; A], tr: &mut FlowTrace<T, H>) -> T {
        self.logit_from_state_part(sp, a, tr).softplus()
    }

    /// The output before softplus, `z`, from a precomputed state part; fills `tr` as
    /// [`forward_from_state_part`](Self::forward_from_state_part) does (the log-flow form
    /// and recomputed passes need `z` and the trace, not the flow).
    #[inline]
    pub fn logit_from_state_part(&self, sp: &[T; H], a: &[T; A], tr: &mut FlowTrace<T, H>) -> T {
        tr.h1 = *sp;
        self.finish(a, tr)
    }

    /// The rest of the forward pass once `tr.h1` holds the state part; returns `z`.
    #[inline]
    fn finish(&self, a: &[T; A], tr: &mut FlowTrace<T, H>) -> T {
        self.l1.add_action(a, &mut tr.h1);
        relu(&mut tr.h1);
        self.l2.forward(&tr.h1, &mut tr.h2);
        relu(&mut tr.h2);
        let mut z = [T::ZERO; 1];
        self.l3.forward(&tr.h2, &mut z);
        tr.z = z[0];
        tr.z
    }

    /// `F(s, a)`; fills `tr` for a backward pass.
    #[inline]
    pub fn forward(&self, s: &[T; S], a: &[T; A], tr: &mut FlowTrace<T, H>) -> T {
        self.logit(s, a, tr).softplus()
    }

    /// The output before softplus, `z`, at `(s, a)`; fills `tr` as [`forward`](Self::forward)
    /// does.
    #[inline]
    pub fn logit(&self, s: &[T; S], a: &[T; A], tr: &mut FlowTrace<T, H>) -> T {
        self.l1.state_part(s, &mut tr.h1);
        self.finish(a, tr)
    }

    /// Back-propagates `d = ∂L/∂F` from the pass recorded in `tr` into `grad`, except for
    /// the state columns and bias of the first layer: their gradient `∂L/∂(pre-activation)`
    /// is *added* to `state_grad`, so several actions at one state can share a single
    /// [`finish_shared_state`](Self::finish_shared_state).
    #[inline]
    pub fn backward_shared_state(
        &self,
        a: &[T; A],
        tr: &mut FlowTrace<T, H>,
        d: T,
        grad: &mut Self,
        state_grad: &mut [T; H],
    ) {
        self.backward_logit_shared_state(a, tr, d * tr.z.sigmoid(), grad, state_grad);
    }

    /// [`backward_shared_state`](Self::backward_shared_state) from `dz = ∂L/∂z`, the
    /// gradient at the output before softplus (the log-flow form reads `z` itself).
    #[inline]
    pub fn backward_logit_shared_state(
        &self,
        a: &[T; A],
        tr: &mut FlowTrace<T, H>,
        dz: T,
        grad: &mut Self,
        state_grad: &mut [T; H],
    ) {
        let dz = [dz];
        self.l3.backward(&tr.h2, &dz, &mut grad.l3);
        tr.g2 = [T::ZERO; H];
        axpy(dz[0], &self.l3.w[0], &mut tr.g2);
        relu_backward(&tr.h2, &mut tr.g2);
        self.l2.backward(&tr.h1, &tr.g2, &mut grad.l2);
        self.l2.backward_input(&tr.g2, &mut tr.g1);
        relu_backward(&tr.h1, &mut tr.g1);
        self.l1.backward_action(a, &tr.g1, &mut grad.l1);
        axpy(T::ONE, &tr.g1, state_grad);
    }

    /// Applies a state gradient summed by [`backward_shared_state`](Self::backward_shared_state).
    #[inline]
    pub fn finish_shared_state(&self, s: &[T; S], state_grad: &[T; H], grad: &mut Self) {
        self.l1.backward_state(s, state_grad, &mut grad.l1);
    }

    /// Back-propagates `d = ∂L/∂F` for one `(s, a)` pass recorded in `tr` into `grad`.
    #[inline]
    pub fn backward(
        &self,
        s: &[T; S],
        a: &[T; A],
        tr: &mut FlowTrace<T, H>,
        d: T,
        grad: &mut Self,
    ) {
        self.backward_logit(s, a, tr, d * tr.z.sigmoid(), grad);
    }

    /// [`backward`](Self::backward) from `dz = ∂L/∂z`, the gradient before softplus.
    #[inline]
    pub fn backward_logit(
        &self,
        s: &[T; S],
        a: &[T; A],
        tr: &mut FlowTrace<T, H>,
        dz: T,
        grad: &mut Self,
    ) {
        let mut sg = [T::ZERO; H];
        self.backward_logit_shared_state(a, tr, dz, grad, &mut sg);
        self.finish_shared_state(s, &sg, grad);
    }
}

impl<T: Float, const S: usize, const A: usize, const H: usize> Params<T> for FlowNet<T, S, A, H> {
    const BLOCKS: usize = 7;

    fn zeroed() -> Self {
        Self::zeroed()
    }

    fn block(&self, i: usize) -> &[T] {
        match i {
            0..3 => self.l1.block(i),
            3..5 => self.l2.block(i - 3),
            5..7 => self.l3.block(i - 5),
            _ => &[],
        }
    }

    fn block_mut(&mut self, i: usize) -> &mut [T] {
        match i {
            0..3 => self.l1.block_mut(i),
            3..5 => self.l2.block_mut(i - 3),
            5..7 => self.l3.block_mut(i - 5),
            _ => &mut [],
        }
    }
}

#[cfg(feature = "defmt")]
impl<T, const S: usize, const A: usize, const H: usize> defmt::Format for FlowNet<T, S, A, H> {
    fn format(&self, f: defmt::Formatter<'_>) {
        // Weights are not worth a log line; the shape is.
        defmt::write!(f, "FlowNet {{ S: {}, A: {}, H: {} }}", S, A, H);
    }
}
