//! The edge-flow network `F(s, a) ≥ 0`: `(state ⊕ action) → H → H → 1`, ReLU hidden
//! layers, softplus output.

use super::{Dense, Params, SplitDense, axpy, relu_backward, relu1};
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

/// Activations of the forward passes of `N` samples (one by default), kept for the backward
/// pass. The backward pass's own scratch lives on the stack (`2·N·H` values), so a trace
/// used only for scoring (the sampler's) holds no gradient storage.
#[derive(Clone, Debug, PartialEq)]
pub struct FlowTrace<T, const H: usize, const N: usize = 1> {
    /// First hidden layer after ReLU, per sample.
    pub h1: [[T; H]; N],
    /// Second hidden layer after ReLU, per sample.
    pub h2: [[T; H]; N],
    /// Output before softplus, per sample.
    pub z: [T; N],
}

impl<T: Float, const H: usize, const N: usize> FlowTrace<T, H, N> {
    /// A zeroed trace.
    pub const fn new() -> Self {
        Self {
            h1: [[T::ZERO; H]; N],
            h2: [[T::ZERO; H]; N],
            z: [T::ZERO; N],
        }
    }
}

impl<T: Float, const H: usize, const N: usize> Default for FlowTrace<T, H, N> {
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
        let [z] = self.logits_from_state_part(sp, [a], tr);
        z
    }

    /// [`logit_from_state_part`](Self::logit_from_state_part) of `N` actions at one state:
    /// each loaded weight serves all `N`; bit-identical to `N` single calls.
    #[inline]
    pub fn logits_from_state_part<const N: usize>(
        &self,
        sp: &[T; H],
        a: [&[T; A]; N],
        tr: &mut FlowTrace<T, H, N>,
    ) -> [T; N] {
        self.l1.actions_at_then(sp, a, &mut tr.h1, relu1);
        self.finish(tr)
    }

    /// The rest of the forward pass once `tr.h1` holds the first hidden layer; returns `z`.
    #[inline]
    fn finish<const N: usize>(&self, tr: &mut FlowTrace<T, H, N>) -> [T; N] {
        self.l2
            .forward_many_then(tr.h1.each_ref(), &mut tr.h2, relu1);
        let mut z = [[T::ZERO; 1]; N];
        self.l3.forward_many(tr.h2.each_ref(), &mut z);
        tr.z = z.map(|[v]| v);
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
        let [z] = self.logits([s], [a], tr);
        z
    }

    /// [`logit`](Self::logit) of `N` pairs `(s[j], a[j])` (bit-identical to `N` single calls).
    #[inline]
    pub fn logits<const N: usize>(
        &self,
        s: [&[T; S]; N],
        a: [&[T; A]; N],
        tr: &mut FlowTrace<T, H, N>,
    ) -> [T; N] {
        self.l1.state_parts(s, &mut tr.h1);
        self.l1.add_actions_then(a, &mut tr.h1, relu1);
        self.finish(tr)
    }

    /// Back-propagates `d = ∂L/∂F` from the pass recorded in `tr` into `grad`, except for
    /// the state columns and bias of the first layer: their gradient `∂L/∂(pre-activation)`
    /// is *added* to `state_grad`, so several actions at one state can share a single
    /// [`finish_shared_state`](Self::finish_shared_state).
    #[inline]
    pub fn backward_shared_state(
        &self,
        a: &[T; A],
        tr: &FlowTrace<T, H>,
        d: T,
        grad: &mut Self,
        state_grad: &mut [T; H],
    ) {
        self.backward_logit_shared_state(a, tr, d * tr.z[0].sigmoid(), grad, state_grad);
    }

    /// [`backward_shared_state`](Self::backward_shared_state) from `dz = ∂L/∂z`, the
    /// gradient at the output before softplus (the log-flow form reads `z` itself).
    #[inline]
    pub fn backward_logit_shared_state(
        &self,
        a: &[T; A],
        tr: &FlowTrace<T, H>,
        dz: T,
        grad: &mut Self,
        state_grad: &mut [T; H],
    ) {
        self.backward_logits_shared_state([a], tr, [dz], grad, state_grad);
    }

    /// [`backward_logit_shared_state`](Self::backward_logit_shared_state) of `N` actions
    /// recorded in `tr` (at one state), accumulated in sample order: bit-identical to `N`
    /// single calls in order.
    #[inline]
    pub fn backward_logits_shared_state<const N: usize>(
        &self,
        a: [&[T; A]; N],
        tr: &FlowTrace<T, H, N>,
        dz: [T; N],
        grad: &mut Self,
        state_grad: &mut [T; H],
    ) {
        let mut g1 = [[T::ZERO; H]; N];
        self.backward_to_first_layer(a, tr, dz, grad, &mut g1);
        for g in &g1 {
            axpy(T::ONE, g, state_grad);
        }
    }

    /// The backward pass down to the first layer's pre-activation gradient `g1` (masked),
    /// with the action columns' gradient accumulated.
    #[inline]
    fn backward_to_first_layer<const N: usize>(
        &self,
        a: [&[T; A]; N],
        tr: &FlowTrace<T, H, N>,
        dz: [T; N],
        grad: &mut Self,
        g1: &mut [[T; H]; N],
    ) {
        let dz1 = dz.map(|d| [d]);
        self.l3
            .backward_many(tr.h2.each_ref(), dz1.each_ref(), &mut grad.l3);
        let mut g2 = [[T::ZERO; H]; N];
        for ((g, d), h2) in g2.iter_mut().zip(dz).zip(&tr.h2) {
            axpy(d, &self.l3.w[0], g);
            relu_backward(h2, g);
        }
        self.l2
            .backward_many(tr.h1.each_ref(), g2.each_ref(), &mut grad.l2);
        self.l2.backward_input_many(g2.each_ref(), g1);
        for (g, h1) in g1.iter_mut().zip(&tr.h1) {
            relu_backward(h1, g);
        }
        self.l1.backward_actions(a, g1.each_ref(), &mut grad.l1);
    }

    /// Applies a state gradient summed by [`backward_shared_state`](Self::backward_shared_state).
    #[inline]
    pub fn finish_shared_state(&self, s: &[T; S], state_grad: &[T; H], grad: &mut Self) {
        self.l1.backward_state(s, state_grad, &mut grad.l1);
    }

    /// Back-propagates `d = ∂L/∂F` for one `(s, a)` pass recorded in `tr` into `grad`.
    #[inline]
    pub fn backward(&self, s: &[T; S], a: &[T; A], tr: &FlowTrace<T, H>, d: T, grad: &mut Self) {
        self.backward_logit(s, a, tr, d * tr.z[0].sigmoid(), grad);
    }

    /// [`backward`](Self::backward) from `dz = ∂L/∂z`, the gradient before softplus.
    #[inline]
    pub fn backward_logit(
        &self,
        s: &[T; S],
        a: &[T; A],
        tr: &FlowTrace<T, H>,
        dz: T,
        grad: &mut Self,
    ) {
        self.backward_logits([s], [a], tr, [dz], grad);
    }

    /// [`backward_logit`](Self::backward_logit) of `N` pairs recorded in `tr`, accumulated in
    /// sample order: bit-identical to `N` single calls in order.
    #[inline]
    pub fn backward_logits<const N: usize>(
        &self,
        s: [&[T; S]; N],
        a: [&[T; A]; N],
        tr: &FlowTrace<T, H, N>,
        dz: [T; N],
        grad: &mut Self,
    ) {
        let mut g1 = [[T::ZERO; H]; N];
        self.backward_to_first_layer(a, tr, dz, grad, &mut g1);
        // The state gradient is `0 + 1·g1`, as summed into a zeroed shared one (it differs
        // from `g1` only in the sign of a zero; kept so the sums stay identical).
        for v in g1.as_flattened_mut() {
            *v = T::ZERO + T::ONE * *v;
        }
        self.l1.backward_states(s, g1.each_ref(), &mut grad.l1);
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
