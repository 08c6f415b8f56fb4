//! Dense (fully connected) layers: `y = W x + b`, and a first layer whose input columns are
//! split into a state part and an action part.

use super::{Params, matvec, unit};
use crate::math::Float;
use rand_core::Rng;
use serde::{Deserialize, Serialize};
use serde_with::serde_as;

/// A dense layer with `I` inputs and `O` outputs; `w[o]` is the row of output `o`.
#[serde_as]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(serialize = "T: Serialize", deserialize = "T: Deserialize<'de>"))]
pub struct Dense<T, const I: usize, const O: usize> {
    /// Weights, row-major: `w[o][i]` multiplies input `i` into output `o`.
    #[serde_as(as = "[[_; I]; O]")]
    pub w: [[T; I]; O],
    /// Biases.
    #[serde_as(as = "[_; O]")]
    pub b: [T; O],
}

impl<T: Float, const I: usize, const O: usize> Dense<T, I, O> {
    /// Number of parameters.
    pub const PARAMS: usize = I * O + O;
    /// FLOPs of [`forward`](Self::forward) (a multiply-add counts 2).
    pub const FORWARD_FLOP: u64 = 2 * (I * O) as u64;
    /// FLOPs of [`backward`](Self::backward) (weight and bias gradients).
    pub const BACKWARD_FLOP: u64 = 2 * (I * O) as u64 + O as u64;
    /// FLOPs of [`backward_input`](Self::backward_input).
    pub const BACKWARD_INPUT_FLOP: u64 = 2 * (I * O) as u64;

    /// All parameters zero.
    pub const fn zeroed() -> Self {
        Self {
            w: [[T::ZERO; I]; O],
            b: [T::ZERO; O],
        }
    }

    /// PyTorch's default initialisation, `U(−1/√I, 1/√I)` for weights and biases, so
    /// networks start where the study's did.
    pub fn init<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        let bound = T::ONE / T::from_f64(I.max(1) as f64).sqrt();
        for row in self.w.iter_mut() {
            for w in row.iter_mut() {
                *w = bound * (unit::<T, R>(rng) * T::from_f64(2.0) - T::ONE);
            }
        }
        for b in self.b.iter_mut() {
            *b = bound * (unit::<T, R>(rng) * T::from_f64(2.0) - T::ONE);
        }
    }

    /// `y = W x + b`.
    #[inline]
    pub fn forward(&self, x: &[T; I], y: &mut [T; O]) {
        self.forward_many([x], core::array::from_mut(y));
    }

    /// [`forward`](Self::forward) of `N` samples at once (`y[s] = W x[s] + b`), each loaded
    /// weight serving several samples; bit-identical to `N` calls of `forward`.
    #[inline]
    pub fn forward_many<const N: usize>(&self, x: [&[T; I]; N], y: &mut [[T; O]; N]) {
        self.forward_many_then(x, y, |v| v);
    }

    /// [`forward_many`](Self::forward_many) with `act` applied to each output as it is
    /// stored (`y[s] = act(W x[s] + b)`; ReLU this way costs no second pass over `y`).
    #[inline]
    pub fn forward_many_then<const N: usize>(
        &self,
        x: [&[T; I]; N],
        y: &mut [[T; O]; N],
        act: impl Fn(T) -> T,
    ) {
        matvec::dots(&self.w, x, |s, o, v| y[s][o] = act(self.b[o] + v));
    }

    /// Accumulates the parameter gradients of `y = W x + b` given `dy = ∂L/∂y`:
    /// `grad.w += dy xᵀ`, `grad.b += dy`.
    #[inline]
    pub fn backward(&self, x: &[T; I], dy: &[T; O], grad: &mut Self) {
        self.backward_many([x], [dy], grad);
    }

    /// [`backward`](Self::backward) of `N` samples, accumulated in sample order (bit-identical
    /// to `N` calls of `backward`).
    #[inline]
    pub fn backward_many<const N: usize>(
        &self,
        x: [&[T; I]; N],
        dy: [&[T; O]; N],
        grad: &mut Self,
    ) {
        for d in dy {
            for (gb, v) in grad.b.iter_mut().zip(d) {
                *gb += *v;
            }
        }
        matvec::add_outer(dy, x, &mut grad.w);
    }

    /// `dx = Wᵀ dy` (overwrites `dx`).
    #[inline]
    pub fn backward_input(&self, dy: &[T; O], dx: &mut [T; I]) {
        self.backward_input_many([dy], core::array::from_mut(dx));
    }

    /// [`backward_input`](Self::backward_input) of `N` samples (bit-identical to `N` calls).
    #[inline]
    pub fn backward_input_many<const N: usize>(&self, dy: [&[T; O]; N], dx: &mut [[T; I]; N]) {
        matvec::transposed(&self.w, dy, dx);
    }
}

impl<T: Float, const I: usize, const O: usize> Params<T> for Dense<T, I, O> {
    const BLOCKS: usize = 2;

    fn zeroed() -> Self {
        Self::zeroed()
    }

    fn block(&self, i: usize) -> &[T] {
        match i {
            0 => self.w.as_flattened(),
            1 => &self.b,
            _ => &[],
        }
    }

    fn block_mut(&mut self, i: usize) -> &mut [T] {
        match i {
            0 => self.w.as_flattened_mut(),
            1 => &mut self.b,
            _ => &mut [],
        }
    }
}

/// A first layer over the concatenated input `(state ⊕ action)`, with the weight columns
/// kept apart: `y = W_s s + W_a a + b`.
///
/// The split is what makes scoring many actions at one state cheap: the state part
/// `W_s s + b` ([`state_part`](Self::state_part)) is computed once, and each candidate
/// action only costs `W_a a` ([`add_action`](Self::add_action)), `2·A·O` instead of
/// `2·(S + A)·O` FLOPs.
#[serde_as]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(serialize = "T: Serialize", deserialize = "T: Deserialize<'de>"))]
pub struct SplitDense<T, const S: usize, const A: usize, const O: usize> {
    /// State columns, row-major (`ws[o][i]`).
    #[serde_as(as = "[[_; S]; O]")]
    pub ws: [[T; S]; O],
    /// Action columns, row-major (`wa[o][j]`).
    #[serde_as(as = "[[_; A]; O]")]
    pub wa: [[T; A]; O],
    /// Biases.
    #[serde_as(as = "[_; O]")]
    pub b: [T; O],
}

impl<T: Float, const S: usize, const A: usize, const O: usize> SplitDense<T, S, A, O> {
    /// Number of parameters.
    pub const PARAMS: usize = (S + A) * O + O;
    /// FLOPs of [`state_part`](Self::state_part).
    pub const STATE_FLOP: u64 = 2 * (S * O) as u64;
    /// FLOPs of [`add_action`](Self::add_action).
    pub const ACTION_FLOP: u64 = 2 * (A * O) as u64;
    /// FLOPs of [`backward_state`](Self::backward_state).
    pub const BACKWARD_STATE_FLOP: u64 = 2 * (S * O) as u64 + O as u64;
    /// FLOPs of [`backward_action`](Self::backward_action).
    pub const BACKWARD_ACTION_FLOP: u64 = 2 * (A * O) as u64;

    /// All parameters zero.
    pub const fn zeroed() -> Self {
        Self {
            ws: [[T::ZERO; S]; O],
            wa: [[T::ZERO; A]; O],
            b: [T::ZERO; O],
        }
    }

    /// PyTorch's default initialisation for a layer of fan-in `S + A`.
    pub fn init<R: Rng + ?Sized>(&mut self, rng: &mut R) {
        let bound = T::ONE / T::from_f64((S + A).max(1) as f64).sqrt();
        let two = T::from_f64(2.0);
        for (rs, ra) in self.ws.iter_mut().zip(self.wa.iter_mut()) {
            for w in rs.iter_mut().chain(ra.iter_mut()) {
                *w = bound * (unit::<T, R>(rng) * two - T::ONE);
            }
        }
        for b in self.b.iter_mut() {
            *b = bound * (unit::<T, R>(rng) * two - T::ONE);
        }
    }

    /// `y = W_s s + b`.
    #[inline]
    pub fn state_part(&self, s: &[T; S], y: &mut [T; O]) {
        self.state_parts([s], core::array::from_mut(y));
    }

    /// [`state_part`](Self::state_part) of `N` states (bit-identical to `N` calls).
    #[inline]
    pub fn state_parts<const N: usize>(&self, s: [&[T; S]; N], y: &mut [[T; O]; N]) {
        matvec::dots(&self.ws, s, |j, o, v| y[j][o] = self.b[o] + v);
    }

    /// `y += W_a a` (turns a state part into the full pre-activation).
    #[inline]
    pub fn add_action(&self, a: &[T; A], y: &mut [T; O]) {
        self.add_actions([a], core::array::from_mut(y));
    }

    /// [`add_action`](Self::add_action) of `N` actions, `y[j] += W_a a[j]` (bit-identical to
    /// `N` calls).
    #[inline]
    pub fn add_actions<const N: usize>(&self, a: [&[T; A]; N], y: &mut [[T; O]; N]) {
        self.add_actions_then(a, y, |v| v);
    }

    /// [`add_actions`](Self::add_actions) with `act` applied to each output as it is stored.
    #[inline]
    pub fn add_actions_then<const N: usize>(
        &self,
        a: [&[T; A]; N],
        y: &mut [[T; O]; N],
        act: impl Fn(T) -> T,
    ) {
        matvec::dots(&self.wa, a, |j, o, v| y[j][o] = act(y[j][o] + v));
    }

    /// `y[j] = sp + W_a a[j]`: `N` actions at one state from its precomputed
    /// [`state_part`](Self::state_part) `sp` (the same sums as copying `sp` into each `y[j]`
    /// and [`add_actions`](Self::add_actions)).
    #[inline]
    pub fn actions_at<const N: usize>(&self, sp: &[T; O], a: [&[T; A]; N], y: &mut [[T; O]; N]) {
        self.actions_at_then(sp, a, y, |v| v);
    }

    /// [`actions_at`](Self::actions_at) with `act` applied to each output as it is stored.
    #[inline]
    pub fn actions_at_then<const N: usize>(
        &self,
        sp: &[T; O],
        a: [&[T; A]; N],
        y: &mut [[T; O]; N],
        act: impl Fn(T) -> T,
    ) {
        matvec::dots(&self.wa, a, |j, o, v| y[j][o] = act(sp[o] + v));
    }

    /// `y = W_s s + W_a a + b`.
    #[inline]
    pub fn forward(&self, s: &[T; S], a: &[T; A], y: &mut [T; O]) {
        self.state_part(s, y);
        self.add_action(a, y);
    }

    /// Accumulates the state-column and bias gradients: `grad.ws += dy sᵀ`, `grad.b += dy`.
    /// Linear in `dy`, so for many actions at one state the `dy`s can be summed first and
    /// this called once.
    #[inline]
    pub fn backward_state(&self, s: &[T; S], dy: &[T; O], grad: &mut Self) {
        self.backward_states([s], [dy], grad);
    }

    /// [`backward_state`](Self::backward_state) of `N` samples, accumulated in sample order
    /// (bit-identical to `N` calls).
    #[inline]
    pub fn backward_states<const N: usize>(
        &self,
        s: [&[T; S]; N],
        dy: [&[T; O]; N],
        grad: &mut Self,
    ) {
        for d in dy {
            for (gb, v) in grad.b.iter_mut().zip(d) {
                *gb += *v;
            }
        }
        matvec::add_outer(dy, s, &mut grad.ws);
    }

    /// Accumulates the action-column gradients: `grad.wa += dy aᵀ`.
    #[inline]
    pub fn backward_action(&self, a: &[T; A], dy: &[T; O], grad: &mut Self) {
        self.backward_actions([a], [dy], grad);
    }

    /// [`backward_action`](Self::backward_action) of `N` samples, in sample order
    /// (bit-identical to `N` calls).
    #[inline]
    pub fn backward_actions<const N: usize>(
        &self,
        a: [&[T; A]; N],
        dy: [&[T; O]; N],
        grad: &mut Self,
    ) {
        matvec::add_outer(dy, a, &mut grad.wa);
    }

    /// Accumulates all parameter gradients of [`forward`](Self::forward).
    #[inline]
    pub fn backward(&self, s: &[T; S], a: &[T; A], dy: &[T; O], grad: &mut Self) {
        self.backward_state(s, dy, grad);
        self.backward_action(a, dy, grad);
    }
}

impl<T: Float, const S: usize, const A: usize, const O: usize> Params<T>
    for SplitDense<T, S, A, O>
{
    const BLOCKS: usize = 3;

    fn zeroed() -> Self {
        Self::zeroed()
    }

    fn block(&self, i: usize) -> &[T] {
        match i {
            0 => self.ws.as_flattened(),
            1 => self.wa.as_flattened(),
            2 => &self.b,
            _ => &[],
        }
    }

    fn block_mut(&mut self, i: usize) -> &mut [T] {
        match i {
            0 => self.ws.as_flattened_mut(),
            1 => self.wa.as_flattened_mut(),
            2 => &mut self.b,
            _ => &mut [],
        }
    }
}
