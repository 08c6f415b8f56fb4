//! The flow form: how a flow network's output is read and which flow-matching loss trained
//! it. A model blob records it ([`crate::bundle`]), the sampler reads the network through it
//! and the fine-tuner trains in it, so a device adapts in the form the desktop trained.
//!
//! [`FlowForm::REFERENCE`] is the CFlowNets reference: `F = softplus(z)`, sums compared
//! through `ln(1 + Σ F)`, `K` retrieved parents plus the observed one, terminal reward
//! `R = max(0, shift + r_last)`. The other fields are documented extensions that keep it a
//! flow network (README, "Does the CFlowNet learn Reacher?"):
//!
//! - `step_beta = β_s > 0`: forward-looking intermediate rewards. An in-edge `(p, a)` is
//!   weighted by `e^{−β_s·r(p, a)}`, `r` the edge's dense reward ([`dense_reward`]), so at a
//!   fixed point `ln F` is a soft action value of the dense return (Pan et al., 2023).
//! - `terminal_beta = β > 0`: terminal reward `R = exp(β·r_last)` instead of `shift + r_last`.
//! - `flow_scale = Z`: terminal target `ln(1 + λ·Z·R)` (log form: `ln(λ·Z) + ln R`).
//! - `log_flow`: the output is `ln F = scale·z` (`scale` = `β_s` when step rewards are on,
//!   else 1: the network works in reward units) and both sides are log-sum-exps.
//! - `residual` (log form): `ln F(s, a) = scale·z + β_s·r(s, a)`: the network learns only
//!   what the edge's known dense reward does not say.
//! - `observed_parent` (log form): a state's inflow is its observed parent edge alone.
//! - `time_feature`: the network sees the time step in place of the target coordinates
//!   ([`FlowForm::observe`]), which makes the state graph acyclic.

use crate::math::Float;
use serde::{Deserialize, Serialize};

/// How a flow network is read and trained (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FlowForm {
    /// The output is `ln F = log_scale()·z`; the loss compares log-sum-exps.
    pub log_flow: bool,
    /// With `log_flow`: the edge's dense reward `β_s·r(s, a)` is added to the output.
    pub residual: bool,
    /// With `log_flow`: a state's inflow is its observed parent edge alone.
    pub observed_parent: bool,
    /// Observations carry the time step (indices 4 and 5, see [`observe`](Self::observe)).
    pub time_feature: bool,
    /// Intermediate-reward weight `β_s` (0: none).
    pub step_beta: f32,
    /// Terminal reward `R = exp(β·r_last)` for `β > 0`; 0: `R = max(0, shift + r_last)`.
    pub terminal_beta: f32,
    /// Terminal target scale `Z` (1: the reference).
    pub flow_scale: f32,
}

/// Why a [`FlowForm`] is inconsistent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FormError {
    /// `residual` or `observed_parent` without `log_flow`.
    NeedsLogFlow,
    /// `step_beta` or `terminal_beta` negative or not finite, or `flow_scale` not positive.
    BadParameter,
}

impl core::fmt::Display for FormError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::NeedsLogFlow => "residual and observed-parent need the log-flow form",
            Self::BadParameter => {
                "step and terminal betas must be finite and ≥ 0, the flow scale finite and > 0"
            }
        })
    }
}

impl core::error::Error for FormError {}

impl FlowForm {
    /// The CFlowNets reference.
    pub const REFERENCE: Self = Self {
        log_flow: false,
        residual: false,
        observed_parent: false,
        time_feature: false,
        step_beta: 0.0,
        terminal_beta: 0.0,
        flow_scale: 1.0,
    };

    /// The form that learns Reacher (`experiments/cfn-flow.toml`): log flows in reward units
    /// with `β_s = 10`, the residual, the observed parent, the time step, `R = exp(10·r)`.
    pub const LOG_RESIDUAL: Self = Self {
        log_flow: true,
        residual: true,
        observed_parent: true,
        time_feature: true,
        step_beta: 10.0,
        terminal_beta: 10.0,
        flow_scale: 1.0,
    };

    /// True when a network read in this form can run beside a retrieval network of hidden
    /// width `retrieval_hidden`: without one (0) only the observed parent can be the inflow.
    pub fn runs_with_retrieval_width(&self, retrieval_hidden: usize) -> bool {
        retrieval_hidden > 0 || self.observed_parent
    }

    /// Checks the combination.
    pub fn check(&self) -> Result<(), FormError> {
        if (self.residual || self.observed_parent) && !self.log_flow {
            return Err(FormError::NeedsLogFlow);
        }
        let nonneg = |x: f32| x.is_finite() && x >= 0.0;
        let positive = self.flow_scale.is_finite() && self.flow_scale > 0.0;
        if !(nonneg(self.step_beta) && nonneg(self.terminal_beta) && positive) {
            return Err(FormError::BadParameter);
        }
        Ok(())
    }

    /// The log form's output unit: `ln F = scale·z` with `scale = β_s` when step rewards are
    /// on (so the network works in units of the dense reward), else 1.
    pub fn log_scale(&self) -> f32 {
        if self.log_flow && self.step_beta > 0.0 {
            self.step_beta
        } else {
            1.0
        }
    }

    /// The weight `β` of the edge's dense reward added to the output in the residual form
    /// (0 otherwise).
    pub fn residual_beta(&self) -> f32 {
        if self.log_flow && self.residual {
            self.step_beta
        } else {
            0.0
        }
    }

    /// The flow-matching target of a terminal state with `lambda` (= λ = K + 1) terms per
    /// flow sum and last stored reward `r_last`: `ln(1 + λ·Z·R)`, or `ln(λ·Z) + ln R` in the
    /// log form (formed in the log domain, so a sharp `R` neither overflows nor underflows),
    /// with `R = exp(β·r_last)` or `max(0, reward_shift + r_last)`.
    pub fn terminal_target<T: Float>(&self, lambda: T, reward_shift: T, r_last: T) -> T {
        self.terminal_target_in::<T, CoreMath>(lambda, reward_shift, r_last)
    }

    /// [`terminal_target`](Self::terminal_target) with the exponential and logarithms of
    /// `M`. The host trainer forms it in std's arithmetic, which rounds differently from
    /// libm's, so that its seeded runs stay bit-identical.
    pub fn terminal_target_in<T: Float, M: ExpLn<T>>(
        &self,
        lambda: T,
        reward_shift: T,
        r_last: T,
    ) -> T {
        let lz = lambda * T::from_f32(self.flow_scale);
        let tb = T::from_f32(self.terminal_beta);
        let exp_r = tb > T::ZERO;
        if self.log_flow {
            let ln_r = if exp_r {
                tb * r_last
            } else {
                M::ln((reward_shift + r_last).max(T::from_f64(1e-30)))
            };
            M::ln(lz) + ln_r
        } else {
            let big_r = if exp_r {
                M::exp(tb * r_last)
            } else {
                (reward_shift + r_last).max(T::ZERO)
            };
            M::ln_1p(lz * big_r)
        }
    }

    /// What the network sees at step `t` of a `len`-step episode: `obs` itself, or with
    /// `time_feature` the target coordinates (indices 4, 5; the target is also in the
    /// fingertip − target vector) replaced by `2t/len − 1` and 0.
    pub fn observe<T: Float, const S: usize>(&self, obs: &mut [T; S], t: usize, len: usize) {
        if self.time_feature && S >= 6 && len > 0 {
            obs[4] = T::from_f64(2.0 * t as f64 / len as f64 - 1.0);
            obs[5] = T::ZERO;
        }
    }
}

impl FlowForm {
    /// True when a network trained in `self` is read the same way in `other`: same output
    /// form and scale, same residual term, same inputs. (The loss's other settings may
    /// differ, e.g. when Stage 3 changes the terminal reward.)
    pub fn reads_like(&self, other: &Self) -> bool {
        self.log_flow == other.log_flow
            && self.log_scale() == other.log_scale()
            && self.residual_beta() == other.residual_beta()
            && self.time_feature == other.time_feature
    }
}

/// The exponential and logarithms a terminal target is formed with
/// ([`FlowForm::terminal_target_in`]).
pub trait ExpLn<T> {
    /// `e^x`.
    fn exp(x: T) -> T;
    /// `ln x`.
    fn ln(x: T) -> T;
    /// `ln(1 + x)`.
    fn ln_1p(x: T) -> T;
}

/// The core's arithmetic: [`Float`]'s (libm, or `micromath` with that feature).
#[derive(Clone, Copy, Debug, Default)]
pub struct CoreMath;

impl<T: Float> ExpLn<T> for CoreMath {
    #[inline]
    fn exp(x: T) -> T {
        x.exp()
    }
    #[inline]
    fn ln(x: T) -> T {
        x.ln()
    }
    #[inline]
    fn ln_1p(x: T) -> T {
        x.ln_1p()
    }
}

impl core::fmt::Display for FlowForm {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.log_flow {
            write!(f, "log-flow (scale {})", self.log_scale())?;
        } else {
            f.write_str("softplus flows")?;
        }
        if self.residual_beta() != 0.0 {
            write!(f, ", residual (β_s {})", self.residual_beta())?;
        } else if self.step_beta > 0.0 {
            write!(f, ", step rewards (β_s {})", self.step_beta)?;
        }
        if self.observed_parent {
            f.write_str(", observed parent")?;
        }
        if self.time_feature {
            f.write_str(", time feature")?;
        }
        Ok(())
    }
}

impl Default for FlowForm {
    fn default() -> Self {
        Self::REFERENCE
    }
}

/// Dense reward of the edge `(s, a)` read from the Reacher observation layout (fingertip −
/// target at indices 8, 9): `−‖fingertip − target‖ − ‖a‖²`, the gym v2 pre-step reward the
/// study used. States shorter than 10 contribute no distance.
pub fn dense_reward<T: Float, const S: usize, const A: usize>(s: &[T; S], a: &[T; A]) -> T {
    dense_reward_at(fingertip_distance(s), a)
}

/// The state's part of [`dense_reward`], `‖fingertip − target‖` (0 for states shorter than
/// 10): computed once when many actions are scored at one state.
pub fn fingertip_distance<T: Float, const S: usize>(s: &[T; S]) -> T {
    if S >= 10 {
        (s[8] * s[8] + s[9] * s[9]).sqrt()
    } else {
        T::ZERO
    }
}

/// [`dense_reward`] from the state's [`fingertip_distance`] `d`: `−d − ‖a‖²`.
#[inline]
pub fn dense_reward_at<T: Float, const A: usize>(d: T, a: &[T; A]) -> T {
    let mut c = T::ZERO;
    for x in a {
        c += *x * *x;
    }
    -d - c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::OBS;

    #[test]
    fn checks_and_reads_the_form() {
        assert_eq!(FlowForm::REFERENCE.check(), Ok(()));
        assert_eq!(FlowForm::LOG_RESIDUAL.check(), Ok(()));
        assert_eq!(FlowForm::LOG_RESIDUAL.log_scale(), 10.0);
        assert_eq!(FlowForm::LOG_RESIDUAL.residual_beta(), 10.0);
        assert!(FlowForm::LOG_RESIDUAL.runs_with_retrieval_width(0));
        assert!(!FlowForm::REFERENCE.runs_with_retrieval_width(0));
        assert!(FlowForm::REFERENCE.runs_with_retrieval_width(32));
        let mut f = FlowForm::REFERENCE;
        f.residual = true;
        assert_eq!(f.check(), Err(FormError::NeedsLogFlow));
        f = FlowForm::REFERENCE;
        f.step_beta = 3.0;
        assert_eq!(f.log_scale(), 1.0, "softplus flows have no scale");
        assert_eq!(f.residual_beta(), 0.0);
        for bad in [-1.0, f32::NAN, f32::INFINITY] {
            f.step_beta = bad;
            assert_eq!(f.check(), Err(FormError::BadParameter));
        }
        f = FlowForm::REFERENCE;
        f.flow_scale = 0.0;
        assert_eq!(f.check(), Err(FormError::BadParameter));
    }

    /// The terminal targets of both forms, and the same in any arithmetic that rounds as the
    /// core's does.
    #[test]
    fn terminal_targets() {
        struct Libm;
        impl ExpLn<f64> for Libm {
            fn exp(x: f64) -> f64 {
                libm::exp(x)
            }
            fn ln(x: f64) -> f64 {
                libm::log(x)
            }
            fn ln_1p(x: f64) -> f64 {
                libm::log1p(x)
            }
        }
        let r = FlowForm::REFERENCE.terminal_target(16.0f64, 1.0, -0.25);
        assert!((r - 13.0f64.ln()).abs() < 1e-12);
        let mut f = FlowForm::REFERENCE;
        f.terminal_beta = 2.0;
        let r = f.terminal_target(16.0f64, 1.0, -0.25);
        assert!((r - (16.0 * (-0.5f64).exp()).ln_1p()).abs() < 1e-12);
        let l = FlowForm::LOG_RESIDUAL.terminal_target(16.0f64, 0.0, -0.25);
        assert!((l - (16.0f64.ln() - 2.5)).abs() < 1e-12);
        f.log_flow = true;
        f.terminal_beta = 0.0;
        let l = f.terminal_target(16.0f64, 1.0, -1.5);
        assert!(
            (l - (16.0f64.ln() + 1e-30f64.ln())).abs() < 1e-9,
            "R floored at 1e-30"
        );
        for form in [FlowForm::REFERENCE, FlowForm::LOG_RESIDUAL, f] {
            assert_eq!(
                form.terminal_target_in::<f64, Libm>(16.0, 1.0, -0.25),
                form.terminal_target(16.0, 1.0, -0.25)
            );
        }
    }

    #[test]
    fn observe_replaces_the_target_by_the_time() {
        let mut o = [7.0f32; OBS];
        FlowForm::REFERENCE.observe(&mut o, 3, 50);
        assert_eq!(o, [7.0; OBS]);
        FlowForm::LOG_RESIDUAL.observe(&mut o, 25, 50);
        assert_eq!(o[4], 0.0);
        assert_eq!(o[5], 0.0);
        FlowForm::LOG_RESIDUAL.observe(&mut o, 50, 50);
        assert_eq!(o[4], 1.0);
        assert_eq!(&o[6..], &[7.0; 4]);
    }

    #[test]
    fn dense_reward_is_distance_plus_effort() {
        let mut s = [0.0f64; OBS];
        s[8] = 0.3;
        s[9] = -0.4;
        let r = dense_reward(&s, &[0.5, -1.0]);
        assert!((r - (-0.5 - 1.25)).abs() < 1e-12);
        assert_eq!(dense_reward(&[1.0f64; 4], &[2.0]), -4.0);
    }
}
