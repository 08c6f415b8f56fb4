//! The flow-matching step, batched for the host: the same loss, the same random draws and
//! the same weights (`faultflow_core`'s network types) as the core's per-sample
//! [`FineTuner`](faultflow_core::finetune::FineTuner), with every layer run as one GEMM over all
//! the state-action pairs of a chunk of episodes.
//!
//! Differences from the core path are in *how*, not *what*: activations are stored instead
//! of recomputed (the host has memory), the minibatch is given as episodes instead of a
//! ring, and two optional, documented extensions of the loss exist (both off by default,
//! where the loss is exactly the reference's):
//!
//! - `terminal = exp(β)`: terminal reward `R = exp(β·r_last)` instead of `1 + r_last`, a
//!   sharper target (peers.md tried β = 10, 30);
//! - `step_beta = β_s > 0`: forward-looking intermediate rewards. Each inflow term of `s'` is
//!   weighted by `exp(−β_s·r(p, a))`, `r` the dense reward of the transition `(p, a) → s'`
//!   (`−‖fingertip − target‖(p) − ‖a‖²`, read from the Reacher observation layout). At a fixed
//!   point `F(s, a) = e^{β_s r(s,a)} · mean F(s', ·)`, so `ln F` becomes a soft action value
//!   of the dense reward (control effort included) and sampling ∝ F a soft-optimal policy —
//!   still a flow network, with the reward entering multiplicatively along each edge as in
//!   forward-looking GFlowNets (Pan et al., 2023).
//! - `flow_scale = Z`: terminal target `ln(1 + λ·Z·R)`; lets flows that the step rewards
//!   shrink stay above the `1 +` of the log.
//!
//! The *log-flow form* (`log_flow`; the core's [`FlowForm`], so model blobs record it and the
//! device reads and fine-tunes it the same way) and its options, which together make the flow learn Reacher (README, "Does the CFlowNet learn"):
//!
//! - `log_flow`: the output is `ln F = β_s·z` (`log_scale`; `β_s` when step rewards are on)
//!   and both sides of flow matching are log-sum-exps, `(ln Σ_in e^{ln F} − ln Σ_out
//!   e^{ln F})²`. With step rewards, `ln F` spans `β_s` times the return (hundreds), which
//!   softplus flows and `ln(1 + ·)` cannot follow; in reward units the network's output
//!   stays of the size of a return.
//! - `residual`: forward-looking parametrisation. The network gives the residual
//!   `z = (ln F(s, a) − β_s·r(s, a)) / β_s`, the edge's known dense reward is added
//!   analytically (as forward-looking GFlowNets add the known energy), so the network need not
//!   learn `−β_s‖a‖²`, a term that otherwise swamps the direction to the target.
//! - `observed_parent`: a state's inflow is its observed parent edge alone. The retrieval
//!   network's parents are too far off (validation MSE ≈ 0.06) to carry the flow of a sharp
//!   reward; with the observed edge alone, the fixed point is `ln F(s, a) = β_s·r(s, a) +
//!   ln Σ_a' F(s', a')`, a soft value of the dense return at temperature `1/β_s`.
//! - `time_feature` ([`observe`]): the flow sees the time step. Without it the same arm state
//!   recurs at different times with different remaining flow, so the state graph is not the
//!   DAG flow matching assumes.

use crate::kernels::{
    dense_backward, dense_backward_1, dense_forward, dense_forward_1, narrow_accumulate,
    narrow_backward, relu, relu_backward,
};
use anyhow::{Result, bail};
use faultflow_core::math::Float;
use faultflow_core::nn::{Adam, AdamConfig, FlowNet, Params, RetrievalNet};
use faultflow_core::replay::Episode;
use faultflow_core::sampler::ActionBox;
use faultflow_core::{FlowForm, SplitMix64};
use serde::{Deserialize, Serialize};

/// How the terminal reward `R` is formed from the last stored reward `r` (`reward_dist`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TerminalReward {
    /// `R = max(0, shift + r)` — the reference (shift 1).
    Linear,
    /// `R = exp(β·r)`.
    Exp {
        /// Sharpness.
        beta: f32,
    },
}

/// Hyperparameters of one step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepConfig {
    /// `K`, uniform actions per state (λ = K + 1).
    pub flow_actions: usize,
    /// `shift` of [`TerminalReward::Linear`].
    pub reward_shift: f32,
    /// Terminal reward form.
    pub terminal: TerminalReward,
    /// Intermediate-reward weight `β_s` (0: the reference).
    pub step_beta: f32,
    /// Terminal target scale `Z` (1: the reference).
    pub flow_scale: f32,
    /// Extension: the output is `ln F` and the loss compares log-sum-exps (off: the
    /// reference's `softplus` flows and `ln(1 + Σ F)`).
    #[serde(default)]
    pub log_flow: bool,
    /// Extension (with `log_flow`): the network outputs only the forward-looking residual
    /// `ln F(s, a) − β_s·r(s, a)`; the known dense reward of the edge is added analytically.
    #[serde(default)]
    pub residual: bool,
    /// Extension (with `log_flow`): the inflow of a state is the observed parent edge
    /// alone, not the observed edge plus `K` retrieved parents.
    #[serde(default)]
    pub observed_parent: bool,
    /// Extension: the flow sees the time step (`observe`), which makes the state graph
    /// acyclic as flow matching assumes.
    #[serde(default)]
    pub time_feature: bool,
    /// Adam of the flow network.
    pub flow_adam: AdamConfig,
    /// Adam of the retrieval network.
    pub retrieval_adam: AdamConfig,
    /// Update the flow network.
    pub train_flow: bool,
    /// Update the retrieval network.
    pub train_retrieval: bool,
}

impl StepConfig {
    /// The reference's loss with `K` actions and the given learning rates.
    pub fn reference(k: usize, flow_lr: f32, retrieval_lr: f32) -> Self {
        Self {
            flow_actions: k,
            reward_shift: 1.0,
            terminal: TerminalReward::Linear,
            step_beta: 0.0,
            flow_scale: 1.0,
            log_flow: false,
            residual: false,
            observed_parent: false,
            time_feature: false,
            flow_adam: AdamConfig {
                lr: flow_lr,
                ..AdamConfig::DEFAULT
            },
            retrieval_adam: AdamConfig {
                lr: retrieval_lr,
                ..AdamConfig::DEFAULT
            },
            train_flow: true,
            train_retrieval: true,
        }
    }

    fn terminal_target(&self, r_last: f32) -> f32 {
        let big_r = match self.terminal {
            TerminalReward::Linear => (self.reward_shift + r_last).max(0.0),
            TerminalReward::Exp { beta } => (beta * r_last).exp(),
        };
        ((self.flow_actions + 1) as f32 * self.flow_scale * big_r).ln_1p()
    }

    /// The core's description of this form (what a model blob records).
    pub fn flow_form(&self) -> FlowForm {
        FlowForm {
            log_flow: self.log_flow,
            residual: self.residual,
            observed_parent: self.observed_parent,
            time_feature: self.time_feature,
            step_beta: self.step_beta,
            terminal_beta: match self.terminal {
                TerminalReward::Linear => 0.0,
                TerminalReward::Exp { beta } => beta,
            },
            flow_scale: self.flow_scale,
        }
    }

    /// [`terminal_target`](Self::terminal_target) of the log-flow loss: `ln(λ·Z·R)`, formed
    /// in the log domain so a sharp `R` neither overflows nor underflows. (The core's
    /// [`FlowForm::terminal_target`] is the same formula in libm's arithmetic; this one uses
    /// std's, which rounds differently, and trained host runs are kept bit-identical.)
    fn log_terminal_target(&self, r_last: f32) -> f32 {
        let ln_r = match self.terminal {
            TerminalReward::Linear => (self.reward_shift + r_last).max(1e-30).ln(),
            TerminalReward::Exp { beta } => beta * r_last,
        };
        ((self.flow_actions + 1) as f32 * self.flow_scale).ln() + ln_r
    }
}

/// What the flow network sees at step `t` of a `len`-step episode ([`FlowForm::observe`]).
pub fn observe(cfg: &StepConfig, mut obs: [f32; 10], t: usize, len: usize) -> [f32; 10] {
    cfg.flow_form().observe(&mut obs, t, len);
    obs
}

/// Dense reward of the transition `(p, a)` ([`faultflow_core::dense_reward`]; slices of
/// other lengths than the Reacher layout's give no distance term).
pub fn transition_reward(p: &[f32], a: &[f32]) -> f32 {
    match (<&[f32; 10]>::try_from(p), <&[f32; 2]>::try_from(a)) {
        (Ok(p), Ok(a)) => faultflow_core::dense_reward(p, a),
        _ => -a.iter().map(|x| x * x).sum::<f32>(),
    }
}

/// What a step did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BatchStats {
    /// Flow-matching loss before the update.
    pub flow_loss: f64,
    /// Of which the terminal terms.
    pub terminal_loss: f64,
    /// Retrieval MSE before the update.
    pub retrieval_loss: f64,
    /// Flow-network gradient norm.
    pub flow_grad_norm: f32,
    /// Retrieval-network gradient norm.
    pub retrieval_grad_norm: f32,
    /// Useful FLOPs (3× forward per trained pair, 1× per retrieval parent).
    pub flop: u64,
}

/// Optimiser state and buffers of the batched step.
pub struct BatchedTuner<const S: usize, const A: usize, const H: usize> {
    /// Adam of the flow network.
    pub flow_adam: Box<Adam<f32, FlowNet<f32, S, A, H>>>,
    /// Adam of the retrieval network.
    pub retrieval_adam: Box<Adam<f32, RetrievalNet<f32, S, A, H>>>,
    flow_grad: Box<FlowNet<f32, S, A, H>>,
    retrieval_grad: Box<RetrievalNet<f32, S, A, H>>,
    w: Work,
}

/// Scratch, grown on demand and reused.
#[derive(Default)]
struct Work {
    st: Vec<f32>,
    sp: Vec<f32>,
    ra: Vec<f32>,
    rh1: Vec<f32>,
    rh2: Vec<f32>,
    rh3: Vec<f32>,
    parents: Vec<f32>,
    xs: Vec<f32>,
    xa: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    z: Vec<f32>,
    wt: Vec<f32>,
    dz: Vec<f32>,
    dh1: Vec<f32>,
    dh2: Vec<f32>,
    dsum: Vec<f32>,
    g1: Vec<f32>,
    g2: Vec<f32>,
    g3: Vec<f32>,
    target: Vec<f32>,
}

/// `v` grown to `n` values, contents unspecified: every caller overwrites what it reads.
fn sized(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    if v.len() < n {
        v.resize(n, 0.0);
    }
    &mut v[..n]
}

/// `v` as `n` zeros (for accumulators).
fn zeroed(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    let s = sized(v, n);
    s.fill(0.0);
    s
}

/// Pairs per chunk: bounds the activation memory (≈ 2·H·4 bytes per pair).
const CHUNK_PAIRS: usize = 1 << 16;

impl<const S: usize, const A: usize, const H: usize> Default for BatchedTuner<S, A, H> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const S: usize, const A: usize, const H: usize> BatchedTuner<S, A, H> {
    /// Fresh optimiser state.
    pub fn new() -> Self {
        Self {
            flow_adam: Box::default(),
            retrieval_adam: Box::default(),
            flow_grad: Box::new(FlowNet::zeroed()),
            retrieval_grad: Box::new(RetrievalNet::zeroed()),
            w: Work::default(),
        }
    }

    /// The flow-network gradient of the last step.
    pub fn flow_grad(&self) -> &FlowNet<f32, S, A, H> {
        &self.flow_grad
    }

    /// The retrieval-network gradient of the last step.
    pub fn retrieval_grad(&self) -> &RetrievalNet<f32, S, A, H> {
        &self.retrieval_grad
    }

    /// One step on `batch` with the per-state random streams forked from `seed` exactly as
    /// the core's fine-tuner forks them (state `t` of batch entry `b`: `seed.fork(b·(LEN+1)+t)`,
    /// K inflow actions first, then K outflow actions).
    pub fn step<const LEN: usize>(
        &mut self,
        cfg: &StepConfig,
        flow: &mut FlowNet<f32, S, A, H>,
        retrieval: &mut RetrievalNet<f32, S, A, H>,
        batch: &[&Episode<f32, S, A, LEN>],
        seed: SplitMix64,
    ) -> Result<BatchStats> {
        if batch.is_empty() || LEN == 0 {
            bail!("empty minibatch");
        }
        self.flow_grad.fill(0.0);
        self.retrieval_grad.fill(0.0);
        let mut stats = BatchStats::default();
        let k = cfg.flow_actions;
        let per_episode = LEN * 2 * (k + 1);
        let chunk = (CHUNK_PAIRS / per_episode).max(1);
        let inv_b = 1.0 / batch.len() as f32;
        if cfg.train_flow {
            for (c, eps) in batch.chunks(chunk).enumerate() {
                self.flow_chunk(
                    cfg,
                    flow,
                    retrieval,
                    eps,
                    c * chunk,
                    &seed,
                    inv_b,
                    &mut stats,
                );
            }
        }
        if cfg.train_retrieval {
            let n = (batch.len() * LEN * S) as f32;
            for eps in batch.chunks(chunk) {
                self.retrieval_chunk(retrieval, eps, n, &mut stats);
            }
        }
        if !stats.flow_loss.is_finite() || !stats.retrieval_loss.is_finite() {
            bail!("loss is not finite; step abandoned");
        }
        if cfg.train_flow {
            let r = self
                .flow_adam
                .step(&cfg.flow_adam, flow, &self.flow_grad)
                .map_err(|e| anyhow::anyhow!("flow update: {e}"))?;
            stats.flow_grad_norm = r.grad_norm;
        }
        if cfg.train_retrieval {
            let r = self
                .retrieval_adam
                .step(&cfg.retrieval_adam, retrieval, &self.retrieval_grad)
                .map_err(|e| anyhow::anyhow!("retrieval update: {e}"))?;
            stats.retrieval_grad_norm = r.grad_norm;
        }
        Ok(stats)
    }

    #[allow(clippy::too_many_arguments)]
    fn flow_chunk<const LEN: usize>(
        &mut self,
        cfg: &StepConfig,
        flow: &FlowNet<f32, S, A, H>,
        retr: &RetrievalNet<f32, S, A, H>,
        eps: &[&Episode<f32, S, A, LEN>],
        first: usize,
        seed: &SplitMix64,
        inv_b: f32,
        stats: &mut BatchStats,
    ) {
        let k = cfg.flow_actions;
        let kk = k + 1;
        // In-rows per state: the observed parent edge, then `kr` retrieved ones.
        let kin = if cfg.observed_parent { 1 } else { kk };
        let kr = kin - 1;
        let boxa = ActionBox::<f32, A>::uniform(-1.0, 1.0);
        let n_states = eps.len() * LEN;
        let n_nt = eps.len() * (LEN - 1);
        let n_in = n_states * kin;
        let n_out = n_nt * kk;
        let rows = n_in + n_out;
        let w = &mut self.w;

        // Draws, in the core's order; inflow actions into `ra`, outflow actions straight
        // into the action columns of the out-rows.
        let ra = sized(&mut w.ra, n_states * kr * A);
        let xa = sized(&mut w.xa, rows * A);
        let xs = sized(&mut w.xs, n_in * S);
        let st = sized(&mut w.st, n_states * S);
        let mut q = 0;
        for (e, ep) in eps.iter().enumerate() {
            for t in 1..=LEN {
                let i = e * LEN + (t - 1);
                let mut rng = seed.fork(((first + e) * (LEN + 1) + t) as u64);
                let s = ep.state(t).copied().unwrap_or([0.0; S]);
                st[i * S..(i + 1) * S].copy_from_slice(&s);
                // Drawn even when unused, so the outflow draws stay the same.
                for j in 0..k {
                    let mut a = [0.0; A];
                    boxa.draw(&mut rng, &mut a);
                    if j < kr {
                        ra[(i * kr + j) * A..(i * kr + j + 1) * A].copy_from_slice(&a);
                        xa[(i * kin + 1 + j) * A..(i * kin + 2 + j) * A].copy_from_slice(&a);
                    }
                }
                // True parent transition.
                let sp = ep.state(t - 1).copied().unwrap_or([0.0; S]);
                let ap = ep.action(t - 1).copied().unwrap_or([0.0; A]);
                xs[i * kin * S..(i * kin + 1) * S].copy_from_slice(&sp);
                xa[i * kin * A..(i * kin + 1) * A].copy_from_slice(&ap);
                if t < LEN {
                    let base = n_in + q * kk;
                    let an = ep.action(t).copied().unwrap_or([0.0; A]);
                    xa[base * A..(base + 1) * A].copy_from_slice(&an);
                    for j in 0..k {
                        let mut a = [0.0; A];
                        boxa.draw(&mut rng, &mut a);
                        xa[(base + 1 + j) * A..(base + 2 + j) * A].copy_from_slice(&a);
                    }
                    q += 1;
                }
            }
        }

        // Parents through the retrieval network (no gradient, as in the reference).
        if kr > 0 {
            let sp = sized(&mut w.sp, n_states * H);
            dense_forward(st, retr.l1.ws.as_flattened(), &retr.l1.b, S, H, sp);
            let rh1 = sized(&mut w.rh1, n_states * kr * H);
            for (r, row) in rh1.chunks_exact_mut(H).enumerate() {
                row.copy_from_slice(&sp[(r / kr) * H..(r / kr + 1) * H]);
            }
            narrow_accumulate(ra, retr.l1.wa.as_flattened(), A, H, rh1);
            relu(rh1);
            let rh2 = sized(&mut w.rh2, n_states * kr * H);
            dense_forward(rh1, retr.l2.w.as_flattened(), &retr.l2.b, H, H, rh2);
            relu(rh2);
            let rh3 = sized(&mut w.rh3, n_states * kr * H);
            dense_forward(rh2, retr.l3.w.as_flattened(), &retr.l3.b, H, H, rh3);
            relu(rh3);
            let parents = sized(&mut w.parents, n_states * kr * S);
            dense_forward(rh3, retr.l4.w.as_flattened(), &retr.l4.b, H, S, parents);
            for i in 0..n_states {
                for j in 0..kr {
                    let src = &parents[(i * kr + j) * S..(i * kr + j + 1) * S];
                    xs[(i * kin + 1 + j) * S..(i * kin + 2 + j) * S].copy_from_slice(src);
                }
            }
            stats.flop += (n_states * kr) as u64 * RetrievalNet::<f32, S, A, H>::FORWARD_FLOP;
        }

        // Flow forward over in-rows (full first layer) and out-rows (shared state part).
        let h1 = sized(&mut w.h1, rows * H);
        let (h1_in, h1_out) = h1.split_at_mut(n_in * H);
        dense_forward(xs, flow.l1.ws.as_flattened(), &flow.l1.b, S, H, h1_in);
        let snt = sized(&mut w.sp, n_nt * S);
        let mut q = 0;
        for i in 0..n_states {
            if i % LEN != LEN - 1 {
                snt[q * S..(q + 1) * S].copy_from_slice(&st[i * S..(i + 1) * S]);
                q += 1;
            }
        }
        let spo = sized(&mut w.dsum, n_nt * H);
        dense_forward(snt, flow.l1.ws.as_flattened(), &flow.l1.b, S, H, spo);
        for (r, row) in h1_out.chunks_exact_mut(H).enumerate() {
            row.copy_from_slice(&spo[(r / kk) * H..(r / kk + 1) * H]);
        }
        narrow_accumulate(xa, flow.l1.wa.as_flattened(), A, H, h1);
        relu(h1);
        let h2 = sized(&mut w.h2, rows * H);
        dense_forward(h1, flow.l2.w.as_flattened(), &flow.l2.b, H, H, h2);
        relu(h2);
        let z = sized(&mut w.z, rows);
        dense_forward_1(h2, &flow.l3.w[0], flow.l3.b[0], z);

        // Per-state sums, loss and ∂L/∂z. `wt[j]` is what edge `j`'s dense reward adds,
        // computed once per edge: in the softplus form the factor `e^{−β_s·r}` of an in-edge;
        // in the log-flow form the term added to `scale·z` — `−β_s·r` on an in-edge, or with
        // `residual` `+β_s·r(s', a')` on an out-edge (an in-edge's residual is its weighted
        // log-flow already).
        let wt = sized(&mut w.wt, rows);
        let log_residual = cfg.log_flow && cfg.residual;
        for (j, wj) in wt[..n_in].iter_mut().enumerate() {
            let lw = if cfg.step_beta != 0.0 && !log_residual {
                let p = &xs[j * S..(j + 1) * S];
                let a = &xa[j * A..(j + 1) * A];
                -cfg.step_beta * transition_reward(p, a)
            } else {
                0.0
            };
            *wj = if cfg.log_flow { lw } else { lw.exp() };
        }
        wt[n_in..].fill(0.0);
        if log_residual {
            let non_terminal = (0..n_states).filter(|i| i % LEN != LEN - 1);
            for (q, i) in non_terminal.enumerate() {
                let sn = &st[i * S..(i + 1) * S];
                for j in n_in + q * kk..n_in + (q + 1) * kk {
                    wt[j] = cfg.step_beta * transition_reward(sn, &xa[j * A..(j + 1) * A]);
                }
            }
        }
        let dz = sized(&mut w.dz, rows);
        let sc = cfg.flow_form().log_scale();
        let mut q = 0;
        for i in 0..n_states {
            let terminal = i % LEN == LEN - 1;
            let ins = i * kin..(i + 1) * kin;
            let outs = n_in + q * kk..n_in + (q + 1) * kk;
            let ep = eps[i / LEN];
            let diff = if cfg.log_flow {
                // ln Σ e^{scale·z_j + wt_j}: the softmax weights are the gradient.
                let u = |j: usize| sc * z[j] + wt[j];
                let lse = |r: core::ops::Range<usize>| {
                    let m = r.clone().map(u).fold(f32::MIN, f32::max);
                    m + r.map(|j| (u(j) - m).exp()).sum::<f32>().ln()
                };
                let inflow = lse(ins.clone());
                let other = if terminal {
                    cfg.log_terminal_target(ep.terminal_reward())
                } else {
                    lse(outs.clone())
                };
                let diff = inflow - other;
                let g = 2.0 * diff * inv_b;
                for j in ins {
                    dz[j] = sc * g * (u(j) - inflow).exp();
                }
                if !terminal {
                    for j in outs {
                        dz[j] = -sc * g * (u(j) - other).exp();
                    }
                }
                diff
            } else {
                let sum_in: f32 = ins.clone().map(|j| wt[j] * z[j].softplus()).sum();
                let inflow = sum_in.ln_1p();
                let (other, sum_out) = if terminal {
                    (cfg.terminal_target(ep.terminal_reward()), 0.0)
                } else {
                    let s: f32 = outs.clone().map(|j| z[j].softplus()).sum();
                    (s.ln_1p(), s)
                };
                let diff = inflow - other;
                let g = 2.0 * diff * inv_b;
                let c_in = g / (1.0 + sum_in);
                for j in ins {
                    dz[j] = c_in * wt[j] * z[j].sigmoid();
                }
                if !terminal {
                    let c_out = -g / (1.0 + sum_out);
                    for j in outs {
                        dz[j] = c_out * z[j].sigmoid();
                    }
                }
                diff
            };
            if !terminal {
                q += 1;
            }
            let l = (diff * diff * inv_b) as f64;
            stats.flow_loss += l;
            if terminal {
                stats.terminal_loss += l;
            }
        }

        // Backward.
        let fg = &mut *self.flow_grad;
        let dh2 = sized(&mut w.dh2, rows * H);
        dense_backward_1(h2, dz, &flow.l3.w[0], dh2, &mut fg.l3.w[0], &mut fg.l3.b[0]);
        relu_backward(h2, dh2);
        let dh1 = sized(&mut w.dh1, rows * H);
        dense_backward(
            h1,
            dh2,
            flow.l2.w.as_flattened(),
            H,
            H,
            Some(dh1),
            fg.l2.w.as_flattened_mut(),
            &mut fg.l2.b,
        );
        relu_backward(h1, dh1);
        narrow_backward(xa, dh1, A, H, fg.l1.wa.as_flattened_mut());
        let (dh1_in, dh1_out) = dh1.split_at(n_in * H);
        dense_backward(
            xs,
            dh1_in,
            flow.l1.ws.as_flattened(),
            S,
            H,
            None,
            fg.l1.ws.as_flattened_mut(),
            &mut fg.l1.b,
        );
        let dsum = zeroed(&mut w.dsum, n_nt * H);
        for (r, row) in dh1_out.chunks_exact(H).enumerate() {
            let acc = &mut dsum[(r / kk) * H..(r / kk + 1) * H];
            for (a, d) in acc.iter_mut().zip(row) {
                *a += d;
            }
        }
        dense_backward(
            snt,
            dsum,
            flow.l1.ws.as_flattened(),
            S,
            H,
            None,
            fg.l1.ws.as_flattened_mut(),
            &mut fg.l1.b,
        );
        stats.flop += 3 * rows as u64 * FlowNet::<f32, S, A, H>::FORWARD_FLOP;
    }

    fn retrieval_chunk<const LEN: usize>(
        &mut self,
        retr: &RetrievalNet<f32, S, A, H>,
        eps: &[&Episode<f32, S, A, LEN>],
        n_elems: f32,
        stats: &mut BatchStats,
    ) {
        let n = eps.len() * LEN;
        let w = &mut self.w;
        let xs = sized(&mut w.xs, n * S);
        let xa = sized(&mut w.xa, n * A);
        let target = sized(&mut w.target, n * S);
        for (e, ep) in eps.iter().enumerate() {
            for t in 0..LEN {
                let r = e * LEN + t;
                if let Some(tr) = ep.transition(t) {
                    xs[r * S..(r + 1) * S].copy_from_slice(tr.s_next);
                    xa[r * A..(r + 1) * A].copy_from_slice(tr.a);
                    target[r * S..(r + 1) * S].copy_from_slice(tr.s);
                }
            }
        }
        let h1 = sized(&mut w.rh1, n * H);
        dense_forward(xs, retr.l1.ws.as_flattened(), &retr.l1.b, S, H, h1);
        narrow_accumulate(xa, retr.l1.wa.as_flattened(), A, H, h1);
        relu(h1);
        let h2 = sized(&mut w.rh2, n * H);
        dense_forward(h1, retr.l2.w.as_flattened(), &retr.l2.b, H, H, h2);
        relu(h2);
        let h3 = sized(&mut w.rh3, n * H);
        dense_forward(h2, retr.l3.w.as_flattened(), &retr.l3.b, H, H, h3);
        relu(h3);
        let out = sized(&mut w.parents, n * S);
        dense_forward(h3, retr.l4.w.as_flattened(), &retr.l4.b, H, S, out);
        for (o, t) in out.iter_mut().zip(target.iter()) {
            let e = *o - *t;
            stats.retrieval_loss += (e * e / n_elems) as f64;
            *o = 2.0 * e / n_elems;
        }
        let g = &mut *self.retrieval_grad;
        let g3 = sized(&mut w.g3, n * H);
        dense_backward(
            h3,
            out,
            retr.l4.w.as_flattened(),
            H,
            S,
            Some(g3),
            g.l4.w.as_flattened_mut(),
            &mut g.l4.b,
        );
        relu_backward(h3, g3);
        let g2 = sized(&mut w.g2, n * H);
        dense_backward(
            h2,
            g3,
            retr.l3.w.as_flattened(),
            H,
            H,
            Some(g2),
            g.l3.w.as_flattened_mut(),
            &mut g.l3.b,
        );
        relu_backward(h2, g2);
        let g1 = sized(&mut w.g1, n * H);
        dense_backward(
            h1,
            g2,
            retr.l2.w.as_flattened(),
            H,
            H,
            Some(g1),
            g.l2.w.as_flattened_mut(),
            &mut g.l2.b,
        );
        relu_backward(h1, g1);
        dense_backward(
            xs,
            g1,
            retr.l1.ws.as_flattened(),
            S,
            H,
            None,
            g.l1.ws.as_flattened_mut(),
            &mut g.l1.b,
        );
        narrow_backward(xa, g1, A, H, g.l1.wa.as_flattened_mut());
        stats.flop += 3 * n as u64 * RetrievalNet::<f32, S, A, H>::FORWARD_FLOP;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::finetune::{FineTuneConfig, FineTuner};
    use faultflow_core::replay::{EpisodeHandle, Replay};
    use rand_core::Rng;

    const LEN: usize = 6;
    type Ring = Replay<f32, 10, 2, LEN, 6>;

    fn ring(rng: &mut SplitMix64) -> Box<Ring> {
        let mut r = Box::new(Ring::new());
        for _ in 0..6 {
            let mut ep = Episode::<f32, 10, 2, LEN>::zeroed();
            ep.first_obs = core::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32);
            for t in 0..LEN {
                ep.next_obs[t] = core::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32);
                ep.actions[t] = core::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32);
                ep.rewards[t] = -rng.uniform(0.0, 0.4) as f32;
            }
            r.push_episode(&ep).unwrap();
        }
        r
    }

    /// The batched step computes the core's per-sample step: same loss, same gradients,
    /// same updated weights, within f32 rounding, in the reference form and in every
    /// extension (the core's `FlowForm` is the host's `StepConfig::flow_form`).
    #[test]
    fn matches_the_core_fine_tuner() {
        let reference = StepConfig::reference(5, 1e-3, 1e-3);
        let mut softplus_ext = reference;
        softplus_ext.step_beta = 2.0;
        softplus_ext.terminal = TerminalReward::Exp { beta: 3.0 };
        softplus_ext.flow_scale = 2.0;
        let mut log = reference;
        log.log_flow = true;
        let mut log_steps = log;
        log_steps.step_beta = 5.0;
        log_steps.terminal = TerminalReward::Exp { beta: 10.0 };
        let mut log_residual = log_steps;
        log_residual.residual = true;
        log_residual.observed_parent = true;
        log_residual.time_feature = true;
        let mut log_residual_retrieved = log_residual;
        log_residual_retrieved.observed_parent = false;
        for cfg in [
            reference,
            softplus_ext,
            log,
            log_steps,
            log_residual,
            log_residual_retrieved,
        ] {
            matches_the_core_in(cfg);
        }
    }

    fn matches_the_core_in(cfg: StepConfig) {
        let form = cfg.flow_form();
        let mut rng = SplitMix64::new(1);
        let ring = ring(&mut rng);
        let mut flow = Box::new(FlowNet::<f32, 10, 2, 16>::zeroed());
        let mut retr = Box::new(RetrievalNet::<f32, 10, 2, 16>::zeroed());
        flow.init(&mut rng);
        retr.init(&mut rng);

        let mut core_cfg = FineTuneConfig::<f32, 2>::new();
        core_cfg.form = form;
        core_cfg.flow_adam.lr = 1e-3;
        core_cfg.retrieval_adam.lr = 1e-3;
        let mut tuner = Box::new(FineTuner::<f32, 10, 2, 16, 16, LEN, 3, 5>::new());
        let (mut f1, mut r1) = (flow.clone(), retr.clone());
        let s1 = tuner
            .step(&core_cfg, &mut f1, &mut r1, &ring, &mut SplitMix64::new(9))
            .unwrap();

        // Same minibatch and seed as FineTuner::begin draws them.
        let mut step_rng = SplitMix64::new(9);
        let mut handles = [EpisodeHandle::NONE; 3];
        ring.sample_batch(&mut step_rng, &mut handles).unwrap();
        let seed = SplitMix64::new(step_rng.next_u64());
        let batch: Vec<_> = handles.iter().map(|h| ring.episode(*h).unwrap()).collect();
        let mut bt = BatchedTuner::<10, 2, 16>::new();
        let (mut f2, mut r2) = (flow.clone(), retr.clone());
        let s2 = bt.step(&cfg, &mut f2, &mut r2, &batch, seed).unwrap();

        let close =
            |a: f64, b: f64, tol: f64| (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-30);
        assert!(
            close(s1.flow_loss as f64, s2.flow_loss, 1e-4),
            "{form}: {} vs {}",
            s1.flow_loss,
            s2.flow_loss
        );
        assert!(close(s1.retrieval_loss as f64, s2.retrieval_loss, 1e-4));
        let cmp = |a: &dyn Fn(usize) -> Option<f32>,
                   b: &dyn Fn(usize) -> Option<f32>,
                   n: usize,
                   what: &str| {
            let mut num = 0.0f64;
            let mut den = 0.0f64;
            for i in 0..n {
                let (x, y) = (a(i).unwrap() as f64, b(i).unwrap() as f64);
                num += (x - y).powi(2);
                den += x * x;
            }
            let rel = (num / den).sqrt();
            assert!(rel < 1e-4, "{form}: {what}: relative difference {rel:e}");
        };
        let n = tuner.flow_grad().param_count();
        cmp(
            &|i| tuner.flow_grad().get(i),
            &|i| bt.flow_grad().get(i),
            n,
            "flow gradient",
        );
        let n = tuner.retrieval_grad().param_count();
        cmp(
            &|i| tuner.retrieval_grad().get(i),
            &|i| bt.retrieval_grad().get(i),
            n,
            "retrieval gradient",
        );
        let n = f1.param_count();
        cmp(&|i| f1.get(i), &|i| f2.get(i), n, "updated flow weights");
        assert_ne!(f1, flow);
    }

    #[test]
    fn step_reward_weights_change_the_loss_only_when_enabled() {
        let mut rng = SplitMix64::new(2);
        let ring = ring(&mut rng);
        let mut flow = Box::new(FlowNet::<f32, 10, 2, 8>::zeroed());
        let mut retr = Box::new(RetrievalNet::<f32, 10, 2, 8>::zeroed());
        flow.init(&mut rng);
        retr.init(&mut rng);
        let batch: Vec<_> = (0..2).map(|i| ring.get(i).unwrap()).collect();
        let mut cfg = StepConfig::reference(3, 0.0, 0.0);
        let mut bt = BatchedTuner::<10, 2, 8>::new();
        let (mut f, mut r) = (flow.clone(), retr.clone());
        let a = bt
            .step(&cfg, &mut f, &mut r, &batch, SplitMix64::new(3))
            .unwrap();
        cfg.step_beta = 1.0;
        let b = bt
            .step(&cfg, &mut f, &mut r, &batch, SplitMix64::new(3))
            .unwrap();
        assert_ne!(a.flow_loss, b.flow_loss);
        assert!(transition_reward(&[0.0; 10], &[0.0, 0.0]) == 0.0);
        let mut p = [0.0; 10];
        p[8] = 0.3;
        p[9] = 0.4;
        assert!((transition_reward(&p, &[1.0, 0.0]) + 1.5).abs() < 1e-6);
    }

    /// Loss and flow gradient of one step, weights unchanged (learning rates 0).
    fn loss_and_grad(
        cfg: &StepConfig,
        flow: &FlowNet<f32, 10, 2, 8>,
        retr: &RetrievalNet<f32, 10, 2, 8>,
        batch: &[&Episode<f32, 10, 2, LEN>],
    ) -> (f64, FlowNet<f32, 10, 2, 8>) {
        let mut bt = BatchedTuner::<10, 2, 8>::new();
        let (mut f, mut r) = (flow.clone(), retr.clone());
        let s = bt
            .step(cfg, &mut f, &mut r, batch, SplitMix64::new(5))
            .unwrap();
        (s.flow_loss, bt.flow_grad().clone())
    }

    /// The extensions' gradients (step rewards, log flows, residual form, observed parent)
    /// against central finite differences of their loss, in every combination.
    #[test]
    fn log_flow_gradients_match_finite_differences() {
        let mut rng = SplitMix64::new(4);
        let ring = ring(&mut rng);
        let mut flow = Box::new(FlowNet::<f32, 10, 2, 8>::zeroed());
        let mut retr = Box::new(RetrievalNet::<f32, 10, 2, 8>::zeroed());
        flow.init(&mut rng);
        retr.init(&mut rng);
        // Nonzero biases: with zero ones, a row whose ReLUs are all off puts the next layer
        // exactly on its kink, where a central difference sees half the derivative.
        for i in 0..flow.param_count() {
            let w = flow.get(i).unwrap();
            flow.set(i, w + 0.1 * rng.uniform(-1.0, 1.0) as f32);
        }
        let batch: Vec<_> = (0..2).map(|i| ring.get(i).unwrap()).collect();
        for (log, residual, observed, beta) in [
            (false, false, false, 2.0),
            (true, false, false, 0.0),
            (true, false, false, 2.0),
            (true, true, false, 2.0),
            (true, true, true, 2.0),
            (true, false, true, 0.0),
        ] {
            let mut cfg = StepConfig::reference(3, 0.0, 0.0);
            cfg.log_flow = log;
            cfg.residual = residual;
            cfg.observed_parent = observed;
            cfg.step_beta = beta;
            cfg.terminal = TerminalReward::Exp { beta: 2.0 };
            cfg.train_retrieval = false;
            let (loss, grad) = loss_and_grad(&cfg, &flow, &retr, &batch);
            assert!(loss > 0.0);
            // Directional derivatives (along the gradient and three random unit directions):
            // a whole-vector step moves the loss far above its f32 rounding, which
            // per-coordinate differences of small entries do not.
            let n = grad.param_count();
            let gv: Vec<f64> = (0..n).map(|i| grad.get(i).unwrap() as f64).collect();
            let gnorm = gv.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!(gnorm > 0.0);
            let mut dirs = vec![gv.iter().map(|x| x / gnorm).collect::<Vec<_>>()];
            for _ in 0..3 {
                let d: Vec<f64> = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
                let dn = d.iter().map(|x| x * x).sum::<f64>().sqrt();
                dirs.push(d.iter().map(|x| x / dn).collect());
            }
            for (k, d) in dirs.iter().enumerate() {
                let h = 1e-2;
                let shifted = |sign: f64| {
                    let mut f = flow.clone();
                    for (i, di) in d.iter().enumerate() {
                        f.set(i, (flow.get(i).unwrap() as f64 + sign * h * di) as f32);
                    }
                    loss_and_grad(&cfg, &f, &retr, &batch).0
                };
                let fd = (shifted(1.0) - shifted(-1.0)) / (2.0 * h);
                let g: f64 = gv.iter().zip(d).map(|(a, b)| a * b).sum();
                assert!(
                    (fd - g).abs() <= 1e-2 * gnorm,
                    "log {log} residual {residual} observed {observed} β {beta}, direction {k}: \
                     analytic {g}, finite difference {fd} (|∇| {gnorm})"
                );
            }
        }
    }
}
