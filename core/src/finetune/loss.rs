//! The loss of one matched state and of one retrieval sample, with their gradients, in the
//! flow forms of [`crate::form`] (the formulas and the recomputing backward pass: [`super`]).

use super::{FineTuneConfig, FineTuneError, FineTuner};
use crate::form::{FlowForm, dense_reward};
use crate::math::Float;
use crate::nn::{FlowNet, RetrievalNet};
use crate::replay::Episode;
use crate::rng::SplitMix64;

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
    /// Loss and gradient of state `s_t`, `t ∈ 1..=LEN`, of one episode, in `cfg.form`.
    pub(super) fn match_state(
        &mut self,
        cfg: &FineTuneConfig<T, A>,
        flow: &FlowNet<T, S, A, H>,
        retrieval: &RetrievalNet<T, S, A, HR>,
        ep: &Episode<T, S, A, LEN>,
        t: usize,
        rng: &mut SplitMix64,
    ) -> Result<(), FineTuneError> {
        let (Some(s), Some(s_prev), Some(a_prev)) =
            (ep.state(t), ep.state(t - 1), ep.action(t - 1))
        else {
            return Err(FineTuneError::EmptyBatch);
        };
        let terminal = t == LEN;
        let form = &cfg.form;
        let log = form.log_flow;
        let retrieved = !form.observed_parent;
        let beta = T::from_f32(form.step_beta);
        let scale = T::from_f32(form.log_scale());
        let tr = &mut self.flow_trace;

        // The K inflow actions are drawn even when unused, so the outflow draws stay the same.
        for a in self.in_actions.iter_mut() {
            cfg.actions.draw(rng, a);
        }
        if !terminal {
            for a in self.out_actions.iter_mut() {
                cfg.actions.draw(rng, a);
            }
        }
        // Inflow: the true parent transition, plus the parents of s_t through G.
        if retrieved {
            retrieval.state_part(s, &mut self.retrieval_state_part);
            for (p, a) in self.parents.iter_mut().zip(&self.in_actions) {
                retrieval.forward_from_state_part(
                    &self.retrieval_state_part,
                    a,
                    &mut self.retrieval_trace,
                );
                *p = self.retrieval_trace.out;
            }
        }
        let kr = if retrieved { K } else { 0 };
        let in_edges = core::iter::once((s_prev, a_prev))
            .chain(self.parents.iter().zip(&self.in_actions).take(kr));
        // Each in-edge's term: `ln F + w` (log form) or `e^w·F`, `w` its reward weight.
        let (mut lse_in, mut sum_in) = (Lse::new(), T::ZERO);
        for (p, a) in in_edges.clone() {
            let w = in_weight(form, beta, p, a);
            if log {
                lse_in.push(scale * flow.logit(p, a, tr) + w);
            } else {
                sum_in += times_exp(w, flow.forward(p, a, tr));
            }
        }
        let inflow = if log { lse_in.value() } else { sum_in.ln_1p() };

        // Outflow: the true next action and K uniform ones at s_t; or the terminal target.
        let (mut lse_out, mut sum_out) = (Lse::new(), T::ZERO);
        let other = if terminal {
            let lambda = T::from_f64(Self::LAMBDA as f64);
            form.terminal_target(lambda, cfg.reward_shift, ep.terminal_reward())
        } else {
            flow.state_part(s, &mut self.state_part);
            let a_next = ep.action(t).ok_or(FineTuneError::EmptyBatch)?;
            for a in core::iter::once(a_next).chain(self.out_actions.iter()) {
                if log {
                    let z = flow.logit_from_state_part(&self.state_part, a, tr);
                    lse_out.push(scale * z + out_weight(form, beta, s, a));
                } else {
                    sum_out += flow.forward_from_state_part(&self.state_part, a, tr);
                }
            }
            if log {
                lse_out.value()
            } else {
                sum_out.ln_1p()
            }
        };
        let diff = inflow - other;
        let inv_b = T::ONE / T::from_f64(B as f64);
        self.flow_loss += diff * diff * inv_b;
        if !self.flow_loss.is_finite() {
            return Err(FineTuneError::NonFiniteLoss);
        }

        // Backward, recomputing each term's forward pass (to `z`: the flow itself is not needed). Softplus form: every term of a sum
        // shares ∂L/∂F = ±2·diff/(B·(1 + Σ)) (times its weight); log form: ∂L/∂z is
        // ±2·diff/B·scale times the term's softmax weight.
        let g = T::from_f64(2.0) * diff * inv_b;
        let c_in = g / (T::ONE + sum_in);
        for (p, a) in in_edges {
            let z = flow.logit(p, a, tr);
            let w = in_weight(form, beta, p, a);
            if log {
                let dz = scale * g * (scale * z + w - inflow).exp();
                flow.backward_logit(p, a, tr, dz, &mut self.flow_grad);
            } else {
                flow.backward(p, a, tr, times_exp(w, c_in), &mut self.flow_grad);
            }
        }
        self.flop += Self::inflow_flop(kr as u64) + 6;
        if !terminal {
            let c_out = -g / (T::ONE + sum_out);
            self.state_grad = [T::ZERO; H];
            let a_next = ep.action(t).ok_or(FineTuneError::EmptyBatch)?;
            for a in core::iter::once(a_next).chain(self.out_actions.iter()) {
                let z = flow.logit_from_state_part(&self.state_part, a, tr);
                let dz = if log {
                    -scale * g * (scale * z + out_weight(form, beta, s, a) - other).exp()
                } else {
                    c_out * z.sigmoid()
                };
                flow.backward_logit_shared_state(
                    a,
                    tr,
                    dz,
                    &mut self.flow_grad,
                    &mut self.state_grad,
                );
            }
            flow.finish_shared_state(s, &self.state_grad, &mut self.flow_grad);
            self.flop += Self::outflow_flop();
        }
        Ok(())
    }

    /// MSE term and gradient of transition `t` for the retrieval network.
    pub(super) fn retrieval_sample(
        &mut self,
        retrieval: &RetrievalNet<T, S, A, HR>,
        ep: &Episode<T, S, A, LEN>,
        t: usize,
    ) {
        let Some(tr) = ep.transition(t) else { return };
        let tt = &mut self.retrieval_trace;
        retrieval.forward(tr.s_next, tr.a, tt);
        let n = T::from_f64((B * LEN * S) as f64);
        let mut d = [T::ZERO; S];
        for ((d, o), s) in d.iter_mut().zip(&tt.out).zip(tr.s) {
            let e = *o - *s;
            self.retrieval_loss += e * e / n;
            *d = T::from_f64(2.0) * e / n;
        }
        retrieval.backward(tr.s_next, tr.a, tt, &d, &mut self.retrieval_grad);
        self.flop += Self::RETRIEVAL_SAMPLE_FLOP;
    }
}

/// The log-weight an in-edge's reward puts on its flow: `−β_s·r(p, a)`, except in the
/// residual form, whose flows carry their edge's reward already (see [`crate::form`]).
#[inline]
fn in_weight<T: Float, const S: usize, const A: usize>(
    form: &FlowForm,
    beta: T,
    p: &[T; S],
    a: &[T; A],
) -> T {
    if beta == T::ZERO || form.residual {
        T::ZERO
    } else {
        -beta * dense_reward(p, a)
    }
}

/// `e^w·x`, and `x` itself when the weight is off: the reference form pays no `exp(0)` per
/// term for an option it does not use.
#[inline]
fn times_exp<T: Float>(w: T, x: T) -> T {
    if w == T::ZERO { x } else { w.exp() * x }
}

/// What an out-edge adds to `scale·z` in the log form: `β_s·r(s, a)` in the residual form.
#[inline]
fn out_weight<T: Float, const S: usize, const A: usize>(
    form: &FlowForm,
    beta: T,
    s: &[T; S],
    a: &[T; A],
) -> T {
    if form.residual && beta != T::ZERO {
        beta * dense_reward(s, a)
    } else {
        T::ZERO
    }
}

/// A streamed log-sum-exp: `ln Σ e^{u_i}` without forming `e^{u_i}`.
struct Lse<T> {
    max: T,
    sum: T,
}

impl<T: Float> Lse<T> {
    fn new() -> Self {
        Self {
            max: T::ZERO,
            sum: T::ZERO,
        }
    }

    #[inline]
    fn push(&mut self, u: T) {
        if self.sum == T::ZERO {
            (self.max, self.sum) = (u, T::ONE);
        } else if u > self.max {
            self.sum = self.sum * (self.max - u).exp() + T::ONE;
            self.max = u;
        } else {
            self.sum += (u - self.max).exp();
        }
    }

    fn value(&self) -> T {
        self.max + self.sum.ln()
    }
}
