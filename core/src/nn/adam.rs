//! Adam (Kingma & Ba, 2015) with bias correction and optional global gradient-norm clipping.

use super::Params;
use crate::math::Float;
use core::fmt;
use core::marker::PhantomData;
use serde::{Deserialize, Serialize};

/// Adam hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AdamConfig {
    /// Step size.
    pub lr: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Denominator guard.
    pub eps: f32,
    /// Rescale the gradient to this global L2 norm when it is larger (`None`: no clipping).
    pub clip_norm: Option<f32>,
}

impl AdamConfig {
    /// PyTorch's defaults (lr 1e-3, β = (0.9, 0.999), ε = 1e-8), no clipping.
    pub const DEFAULT: Self = Self {
        lr: 1e-3,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        clip_norm: None,
    };
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct AdamReport {
    /// Global L2 norm of the gradient as given.
    pub grad_norm: f32,
    /// Factor the gradient was scaled by (1 when not clipped).
    pub clip_scale: f32,
    /// Steps taken so far, this one included.
    pub t: u32,
}

/// Why a step was refused. The parameters and moments are left untouched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum AdamError {
    /// The gradient holds a NaN or an infinity.
    NonFiniteGradient,
}

impl fmt::Display for AdamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("gradient is not finite; step skipped")
    }
}

impl core::error::Error for AdamError {}

/// Adam state for parameters of type `P`: the two moment estimates (same shape as `P`) and
/// the step count. A fresh state is all zero bytes, so on a device it lives in `.bss`
/// rather than costing its size again in flash.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam<T, P> {
    /// First-moment estimate.
    pub m: P,
    /// Second-moment estimate.
    pub v: P,
    t: u32,
    _scalar: PhantomData<T>,
}

impl<T: Float, P: Params<T>> Adam<T, P> {
    /// Fresh state (zero moments, t = 0).
    pub fn new() -> Self {
        Self::with_moments(P::zeroed(), P::zeroed())
    }

    /// Fresh state from zeroed moment values (usable in `const` contexts, e.g.
    /// `Adam::with_moments(FlowNet::zeroed(), FlowNet::zeroed())`).
    pub const fn with_moments(m: P, v: P) -> Self {
        Self {
            m,
            v,
            t: 0,
            _scalar: PhantomData,
        }
    }

    /// Resets to the fresh state in place (no large temporary on the stack).
    pub fn reset(&mut self) {
        self.m.fill(T::ZERO);
        self.v.fill(T::ZERO);
        self.t = 0;
    }

    /// Steps taken.
    pub fn steps(&self) -> u32 {
        self.t
    }

    /// Sets the step count (restoring a saved optimiser state, together with `m` and `v`).
    pub fn set_steps(&mut self, t: u32) {
        self.t = t;
    }

    /// FLOPs of one [`step`](Self::step) on `n` parameters (norm, clip, two moment updates,
    /// square root counted as 1, divide, update).
    pub const fn step_flop(n: usize) -> u64 {
        14 * n as u64
    }

    /// One update `p ← p − α_t·m / (√v + ε̂_t)` with the bias corrections folded into
    /// `α_t = lr·√(1−β₂ᵗ)/(1−β₁ᵗ)` and `ε̂_t = ε·√(1−β₂ᵗ)`, which is algebraically
    /// PyTorch's `lr·m̂/(√v̂ + ε)` without two divisions per parameter.
    pub fn step(
        &mut self,
        cfg: &AdamConfig,
        params: &mut P,
        grad: &P,
    ) -> Result<AdamReport, AdamError> {
        let norm = grad.sq_norm().sqrt();
        if !norm.is_finite() {
            return Err(AdamError::NonFiniteGradient);
        }
        let mut scale = T::ONE;
        if let Some(c) = cfg.clip_norm {
            let c = T::from_f32(c);
            if norm > c && norm > T::ZERO {
                scale = c / norm;
            }
        }
        let (b1, b2) = (T::from_f32(cfg.beta1), T::from_f32(cfg.beta2));
        self.t = self.t.saturating_add(1);
        // β^t once per step (not per parameter) keeps the state free of running products.
        let tt = T::from_f64(self.t as f64);
        let c2 = (T::ONE - b2.powf(tt)).sqrt();
        let alpha = T::from_f32(cfg.lr) * c2 / (T::ONE - b1.powf(tt));
        let eps = T::from_f32(cfg.eps) * c2;
        let (one_b1, one_b2) = (T::ONE - b1, T::ONE - b2);
        for i in 0..P::BLOCKS {
            let g = grad.block(i);
            let m = self.m.block_mut(i);
            let v = self.v.block_mut(i);
            let p = params.block_mut(i);
            for (((p, m), v), g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                let g = *g * scale;
                *m = b1 * *m + one_b1 * g;
                *v = b2 * *v + one_b2 * g * g;
                *p -= alpha * *m / (v.sqrt() + eps);
            }
        }
        Ok(AdamReport {
            grad_norm: norm.to_f32(),
            clip_scale: scale.to_f32(),
            t: self.t,
        })
    }
}

impl<T: Float, P: Params<T>> Default for Adam<T, P> {
    fn default() -> Self {
        Self::new()
    }
}
