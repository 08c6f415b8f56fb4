//! The loss of one matched state and of one retrieval sample, with their gradients, in the
//! flow forms of [`crate::form`] (the formulas and the recomputing backward pass: [`super`]).

use super::{FineTuneConfig, FineTuneError, FineTuner};
use crate::form::{FlowForm, dense_reward, dense_reward_at, fingertip_distance};
use crate::math::Float;
use crate::nn::{BLOCK_SAMPLES, FlowNet, RetrievalNet};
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
        // The true next action (the terminal state has none and no outflow).
        let a_next = match ep.action(t) {
            Some(a) => a,
            None if terminal => a_prev,
            None => return Err(FineTuneError::EmptyBatch),
        };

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
        // In-edge `j`: the true parent transition, then the retrieved parents.
        let (parents, in_actions) = (&self.parents, &self.in_actions);
        let in_edge = |j: usize| match j.checked_sub(1) {
            Some(k) => (&parents[k], &in_actions[k]),
            None => (s_prev, a_prev),
        };
        let n_in = 1 + kr;
        // Terms are evaluated a block of `BLOCK_SAMPLES` at a time (each loaded weight serves
        // the block), the rest one by one, always taken in term order: the same sums as one
        // term at a time.
        let (tr, blk) = (&mut self.flow_trace, &mut self.flow_block);
        // Each in-edge's term: `ln F + w` (log form) or `e^w·F`, `w` its reward weight.
        let (mut lse_in, mut sum_in) = (Lse::new(), T::ZERO);
        let mut push_in = |(p, a): (&[T; S], &[T; A]), z: T| {
            let w = in_weight(form, beta, p, a);
            if log {
                lse_in.push(scale * z + w);
            } else {
                sum_in += times_exp(w, z.softplus());
            }
        };
        for (j, full) in blocks(n_in) {
            if full {
                let e: [_; NB] = core::array::from_fn(|q| in_edge(j + q));
                let z = flow.logits(e.map(|e| e.0), e.map(|e| e.1), blk);
                e.into_iter().zip(z).for_each(|(e, z)| push_in(e, z));
            } else {
                let (p, a) = in_edge(j);
                push_in((p, a), flow.logit(p, a, tr));
            }
        }
        let inflow = if log { lse_in.value() } else { sum_in.ln_1p() };

        // Outflow: the true next action and K uniform ones at s_t; or the terminal target.
        let out_actions = &self.out_actions;
        let out_edge = |j: usize| match j.checked_sub(1) {
            Some(k) => &out_actions[k],
            None => a_next,
        };
        let n_out = 1 + K;
        let (mut lse_out, mut sum_out) = (Lse::new(), T::ZERO);
        // The state's part of the out-edges' rewards (residual form), shared by all of them.
        let d_s = if form.residual && beta != T::ZERO {
            fingertip_distance(s)
        } else {
            T::ZERO
        };
        let other = if terminal {
            let lambda = T::from_f64(Self::LAMBDA as f64);
            form.terminal_target(lambda, cfg.reward_shift, ep.terminal_reward())
        } else {
            flow.state_part(s, &mut self.state_part);
            let sp = &self.state_part;
            let mut push_out = |a: &[T; A], z: T| {
                if log {
                    lse_out.push(scale * z + out_weight(form, beta, d_s, a));
                } else {
                    sum_out += z.softplus();
                }
            };
            for (j, full) in blocks(n_out) {
                if full {
                    let e: [_; NB] = core::array::from_fn(|q| out_edge(j + q));
                    let z = flow.logits_from_state_part(sp, e, blk);
                    e.into_iter().zip(z).for_each(|(a, z)| push_out(a, z));
                } else {
                    let a = out_edge(j);
                    push_out(a, flow.logit_from_state_part(sp, a, tr));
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

        // Backward, recomputing each term's forward pass (to `z`: the flow itself is not
        // needed). Softplus form: every term of a sum shares ∂L/∂F = ±2·diff/(B·(1 + Σ))
        // (times its weight); log form: ∂L/∂z is ±2·diff/B·scale times the term's softmax
        // weight.
        let g = T::from_f64(2.0) * diff * inv_b;
        let c_in = g / (T::ONE + sum_in);
        let dz_in = |(p, a): (&[T; S], &[T; A]), z: T| {
            let w = in_weight(form, beta, p, a);
            if log {
                scale * g * (scale * z + w - inflow).exp()
            } else {
                times_exp(w, c_in) * z.sigmoid()
            }
        };
        let grad = &mut self.flow_grad;
        for (j, full) in blocks(n_in) {
            if full {
                let e: [_; NB] = core::array::from_fn(|q| in_edge(j + q));
                let (p, a) = (e.map(|e| e.0), e.map(|e| e.1));
                let z = flow.logits(p, a, blk);
                let dz = core::array::from_fn(|q| dz_in(e[q], z[q]));
                flow.backward_logits(p, a, blk, dz, grad);
            } else {
                let (p, a) = in_edge(j);
                let z = flow.logit(p, a, tr);
                flow.backward_logit(p, a, tr, dz_in((p, a), z), grad);
            }
        }
        self.flop += Self::inflow_flop(kr as u64) + 6;
        if !terminal {
            let c_out = -g / (T::ONE + sum_out);
            let dz_out = |a: &[T; A], z: T| {
                if log {
                    -scale * g * (scale * z + out_weight(form, beta, d_s, a) - other).exp()
                } else {
                    c_out * z.sigmoid()
                }
            };
            let (sp, sg) = (&self.state_part, &mut self.state_grad);
            *sg = [T::ZERO; H];
            for (j, full) in blocks(n_out) {
                if full {
                    let e: [_; NB] = core::array::from_fn(|q| out_edge(j + q));
                    let z = flow.logits_from_state_part(sp, e, blk);
                    let dz = core::array::from_fn(|q| dz_out(e[q], z[q]));
                    flow.backward_logits_shared_state(e, blk, dz, grad, sg);
                } else {
                    let a = out_edge(j);
                    let z = flow.logit_from_state_part(sp, a, tr);
                    flow.backward_logit_shared_state(a, tr, dz_out(a, z), grad, sg);
                }
            }
            flow.finish_shared_state(s, sg, grad);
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

/// Terms per block ([`BLOCK_SAMPLES`]).
const NB: usize = BLOCK_SAMPLES;

/// The terms `0..n` in order as `(first, full)`: full blocks of [`NB`] terms, then single
/// terms.
fn blocks(n: usize) -> impl Iterator<Item = (usize, bool)> {
    let full = n / NB * NB;
    (0..full)
        .step_by(NB)
        .map(|j| (j, true))
        .chain((full..n).map(|j| (j, false)))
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

/// What an out-edge adds to `scale·z` in the log form: `β_s·r(s, a)` in the residual form,
/// from the state's [`fingertip_distance`] `d`.
#[inline]
fn out_weight<T: Float, const A: usize>(form: &FlowForm, beta: T, d: T, a: &[T; A]) -> T {
    if form.residual && beta != T::ZERO {
        beta * dense_reward_at(d, a)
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
