//! The retrieval network `G(s', a) → s`: `(state ⊕ action) → H → H → H → state`, ReLU
//! hidden layers, linear output. It predicts the parent state a transition came from, which
//! is how the flow-matching loss finds the inflow of a continuous state.

use super::{Dense, Params, SplitDense, relu, relu_backward};
use crate::math::Float;
use rand_core::Rng;
use serde::{Deserialize, Serialize};

/// Retrieval network with state size `S`, action size `A`, hidden width `H`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(serialize = "T: Serialize", deserialize = "T: Deserialize<'de>"))]
pub struct RetrievalNet<T, const S: usize, const A: usize, const H: usize> {
    /// Input layer over `(s', a)`, state and action columns apart.
    pub l1: SplitDense<T, S, A, H>,
    /// Second hidden layer.
    pub l2: Dense<T, H, H>,
    /// Third hidden layer.
    pub l3: Dense<T, H, H>,
    /// Linear output layer (the predicted parent state).
    pub l4: Dense<T, H, S>,
}

/// Activations of one forward pass, kept for the backward pass, plus its scratch.
#[derive(Clone, Debug, PartialEq)]
pub struct RetrievalTrace<T, const S: usize, const H: usize> {
    /// Hidden layers after ReLU.
    pub h1: [T; H],
    /// Second hidden layer after ReLU.
    pub h2: [T; H],
    /// Third hidden layer after ReLU.
    pub h3: [T; H],
    /// Output (the predicted parent state).
    pub out: [T; S],
    /// Backward scratch.
    pub g1: [T; H],
    /// Backward scratch.
    pub g2: [T; H],
    /// Backward scratch.
    pub g3: [T; H],
}

impl<T: Float, const S: usize, const H: usize> RetrievalTrace<T, S, H> {
    /// A zeroed trace.
    pub const fn new() -> Self {
        Self {
            h1: [T::ZERO; H],
            h2: [T::ZERO; H],
            h3: [T::ZERO; H],
            out: [T::ZERO; S],
            g1: [T::ZERO; H],
            g2: [T::ZERO; H],
            g3: [T::ZERO; H],
        }
    }
}

impl<T: Float, const S: usize, const H: usize> Default for RetrievalTrace<T, S, H> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Float, const S: usize, const A: usize, const H: usize> RetrievalNet<T, S, A, H> {
    /// Number of parameters.
    pub const PARAMS: usize =
        SplitDense::<T, S, A, H>::PARAMS + 2 * Dense::<T, H, H>::PARAMS + Dense::<T, H, S>::PARAMS;
    /// FLOPs of [`state_part`](Self::state_part).
    pub const STATE_FLOP: u64 = SplitDense::<T, S, A, H>::STATE_FLOP;
    /// FLOPs of [`forward_from_state_part`](Self::forward_from_state_part).
    pub const CANDIDATE_FLOP: u64 = SplitDense::<T, S, A, H>::ACTION_FLOP
        + 3 * H as u64
        + 2 * Dense::<T, H, H>::FORWARD_FLOP
        + Dense::<T, H, S>::FORWARD_FLOP;
    /// FLOPs of a full [`forward`](Self::forward).
    pub const FORWARD_FLOP: u64 = Self::STATE_FLOP + Self::CANDIDATE_FLOP;
    /// FLOPs of [`backward`](Self::backward).
    pub const BACKWARD_FLOP: u64 = Dense::<T, H, S>::BACKWARD_FLOP
        + Dense::<T, H, S>::BACKWARD_INPUT_FLOP
        + 2 * (Dense::<T, H, H>::BACKWARD_FLOP + Dense::<T, H, H>::BACKWARD_INPUT_FLOP)
        + 3 * H as u64
        + SplitDense::<T, S, A, H>::BACKWARD_STATE_FLOP
        + SplitDense::<T, S, A, H>::BACKWARD_ACTION_FLOP;

    /// All parameters zero (use as a gradient accumulator).
    pub const fn zeroed() -> Self {
        Self {
            l1: SplitDense::zeroed(),
            l2: Dense::zeroed(),
            l3: Dense::zeroed(),
            l4: Dense::zeroed(),
        }
    }

    /// PyTorch-default initialisation of every layer.
    pub fn init<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        self.l1.init(rng);
        self.l2.init(rng);
        self.l3.init(rng);
        self.l4.init(rng);
    }

    /// The child state's contribution to the first layer, shared by every action at `s'`.
    #[inline]
    pub fn state_part(&self, s_next: &[T; S], sp: &mut [T; H]) {
        self.l1.state_part(s_next, sp);
    }

    /// `G(s', a)` from a precomputed [`state_part`](Self::state_part), into `tr.out`.
    #[inline]
    pub fn forward_from_state_part(
        &self,
        sp: &[T; H],
        a: &[T; A],
        tr: &mut RetrievalTrace<T, S, H>,
    ) {
        tr.h1 = *sp;
        self.finish(a, tr);
    }

    /// `G(s', a)` into `tr.out`.
    #[inline]
    pub fn forward(&self, s_next: &[T; S], a: &[T; A], tr: &mut RetrievalTrace<T, S, H>) {
        self.l1.state_part(s_next, &mut tr.h1);
        self.finish(a, tr);
    }

    #[inline]
    fn finish(&self, a: &[T; A], tr: &mut RetrievalTrace<T, S, H>) {
        self.l1.add_action(a, &mut tr.h1);
        relu(&mut tr.h1);
        self.l2.forward(&tr.h1, &mut tr.h2);
        relu(&mut tr.h2);
        self.l3.forward(&tr.h2, &mut tr.h3);
        relu(&mut tr.h3);
        self.l4.forward(&tr.h3, &mut tr.out);
    }

    /// Back-propagates `d_out = ∂L/∂G` for the `(s', a)` pass recorded in `tr` into `grad`.
    #[inline]
    pub fn backward(
        &self,
        s_next: &[T; S],
        a: &[T; A],
        tr: &mut RetrievalTrace<T, S, H>,
        d_out: &[T; S],
        grad: &mut Self,
    ) {
        self.l4.backward(&tr.h3, d_out, &mut grad.l4);
        self.l4.backward_input(d_out, &mut tr.g3);
        relu_backward(&tr.h3, &mut tr.g3);
        self.l3.backward(&tr.h2, &tr.g3, &mut grad.l3);
        self.l3.backward_input(&tr.g3, &mut tr.g2);
        relu_backward(&tr.h2, &mut tr.g2);
        self.l2.backward(&tr.h1, &tr.g2, &mut grad.l2);
        self.l2.backward_input(&tr.g2, &mut tr.g1);
        relu_backward(&tr.h1, &mut tr.g1);
        self.l1.backward(s_next, a, &tr.g1, &mut grad.l1);
    }
}

impl<T: Float, const S: usize, const A: usize, const H: usize> Params<T>
    for RetrievalNet<T, S, A, H>
{
    const BLOCKS: usize = 9;

    fn zeroed() -> Self {
        Self::zeroed()
    }

    fn block(&self, i: usize) -> &[T] {
        match i {
            0..3 => self.l1.block(i),
            3..5 => self.l2.block(i - 3),
            5..7 => self.l3.block(i - 5),
            7..9 => self.l4.block(i - 7),
            _ => &[],
        }
    }

    fn block_mut(&mut self, i: usize) -> &mut [T] {
        match i {
            0..3 => self.l1.block_mut(i),
            3..5 => self.l2.block_mut(i - 3),
            5..7 => self.l3.block_mut(i - 5),
            7..9 => self.l4.block_mut(i - 7),
            _ => &mut [],
        }
    }
}

#[cfg(feature = "defmt")]
impl<T, const S: usize, const A: usize, const H: usize> defmt::Format for RetrievalNet<T, S, A, H> {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(f, "RetrievalNet {{ S: {}, A: {}, H: {} }}", S, A, H);
    }
}
