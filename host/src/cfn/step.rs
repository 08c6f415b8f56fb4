//! The flow-matching step, batched for the host: the same loss, the same random draws and
//! the same weights (`faultflow_core`'s network types) as the core's per-sample
//! [`FineTuner`](faultflow_core::finetune::FineTuner), with every layer run as one GEMM over all
//! the state-action pairs of a tile of states.
//!
//! Differences from the core path are in *how*, not *what*: activations are stored instead
//! of recomputed (the host has memory), and the minibatch is given as episodes instead of a
//! ring. The flow update runs tile by tile (a few hundred rows, so a tile's activations stay
//! in L2 from its forward pass to its weight gradients; whole-minibatch layers were bound by
//! memory bandwidth), the tiles shared out into parts whose gradients are summed in order,
//! so the numbers do not depend on the thread count. The loss is the one of the run's [`FlowForm`](faultflow_core::FlowForm) (the
//! core's, so a model blob records it and the device reads and fine-tunes it the same way):
//! the reference's by default, or one of the documented extensions that make the flow learn
//! Reacher (step rewards, log flows, the residual, the observed parent, the time step; see
//! [`faultflow_core::form`] and README, "Does the CFlowNet learn"). Its terminal targets are
//! the core's ([`faultflow_core::FlowForm::terminal_target_in`]) in std's arithmetic.
//!
//! [`StepConfig`] (in `step/config.rs`) holds the hyperparameters; the tests, in
//! `step/tests.rs`, check the step against the core's fine-tuner and finite differences.

use crate::kernels::{
    dense_backward, dense_backward_1_relu, dense_forward, dense_forward_bias, dense_forward_relu,
    dense_forward_relu_1, narrow_accumulate, narrow_backward, narrow_backward_t, narrow_relu, relu,
    relu_backward, serial, spread_narrow_relu, threads, transposed,
};
use anyhow::{Result, bail};
use faultflow_core::math::Float;
use faultflow_core::nn::{Adam, FlowNet, Params, RetrievalNet};
use faultflow_core::replay::Episode;
use faultflow_core::sampler::ActionBox;
use faultflow_core::{ACT, OBS, SplitMix64};
use serde::{Deserialize, Serialize};

mod config;
pub use config::StepConfig;

/// What the flow network sees at step `t` of a `len`-step episode
/// ([`FlowForm::observe`](faultflow_core::FlowForm::observe)).
pub fn observe(cfg: &StepConfig, mut obs: [f32; OBS], t: usize, len: usize) -> [f32; OBS] {
    cfg.form.observe(&mut obs, t, len);
    obs
}

/// Dense reward of the transition `(p, a)` ([`faultflow_core::dense_reward`]; slices
/// shorter than the Reacher layout give no distance term).
pub fn transition_reward(p: &[f32], a: &[f32]) -> f32 {
    reward_at(state_distance(p), a)
}

/// The state's part of [`transition_reward`]: the fingertip's distance to the target, read
/// from the state's first [`OBS`] values as the core reads it (a conditioned state carries the
/// context after them), 0 for a shorter state.
fn state_distance(p: &[f32]) -> f32 {
    p.get(..OBS)
        .and_then(|o| <&[f32; OBS]>::try_from(o).ok())
        .map_or(0.0, faultflow_core::form::fingertip_distance)
}

/// [`transition_reward`] from its state's part `d`, with the same bits.
fn reward_at(d: f32, a: &[f32]) -> f32 {
    match <&[f32; ACT]>::try_from(a) {
        Ok(a) => faultflow_core::form::dense_reward_at(d, a),
        Err(_) => -a.iter().map(|x| x * x).sum::<f32>(),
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
    parts: Vec<Part<S, A, H>>,
    /// [`TILE_VALUES`], smaller in tests (many tiles and parts from a small minibatch).
    tile_values: usize,
    /// Threads the parts may run on ([`threads`]; tests compare one with several).
    threads: usize,
}

/// One thread's share of the flow update: its scratch, its gradient and its statistics.
/// The shares are fixed by the minibatch's size alone, and summed in order, so the step's
/// numbers do not depend on how many threads ran them.
struct Part<const S: usize, const A: usize, const H: usize> {
    w: Work,
    grad: Box<FlowNet<f32, S, A, H>>,
    /// `∂L/∂wa` transposed (`A × H`), the layout its accumulation runs in.
    wa_t: Vec<f32>,
    stats: BatchStats,
}

impl<const S: usize, const A: usize, const H: usize> Part<S, A, H> {
    fn new() -> Self {
        Self {
            w: Work::default(),
            grad: Box::new(FlowNet::zeroed()),
            wa_t: vec![0.0; A * H],
            stats: BatchStats::default(),
        }
    }
}

/// What every tile reads: the shared inputs and the action weights transposed once.
struct Shared<'a, const S: usize, const A: usize, const H: usize, const LEN: usize> {
    cfg: &'a StepConfig,
    flow: &'a FlowNet<f32, S, A, H>,
    retr: &'a RetrievalNet<f32, S, A, H>,
    batch: &'a [&'a Episode<f32, S, A, LEN>],
    seed: &'a SplitMix64,
    inv_b: f32,
    /// `flow.l1.wa` transposed (`A × H`).
    flow_wa_t: Vec<f32>,
    /// `retr.l1.wa` transposed.
    retr_wa_t: Vec<f32>,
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

/// Pairs per chunk of the retrieval update: bounds the activation memory (≈ 2·H·4 bytes per
/// pair).
const CHUNK_PAIRS: usize = 1 << 16;

/// Activation values per tile of the flow update (rows × H): a tile's activations and their
/// gradients (≈ 4 such matrices) stay in a core's L2 cache while every layer runs over
/// them, instead of each layer streaming the whole minibatch through memory.
const TILE_VALUES: usize = 1 << 15;

/// At most this many shares of the flow update ([`Part`]), and at least this many tiles in
/// each: a share is what one thread runs, so small updates stay on one thread.
const MAX_PARTS: usize = 8;
const MIN_TILES_PER_PART: usize = 4;

/// Shares of an update of `tiles` tiles: one per [`MIN_TILES_PER_PART`] tiles, but two from
/// that many tiles on — a share of two tiles still pays for its hand-off, and a small
/// network's update (H 32, 8 episodes: 7 tiles) would otherwise leave the second core idle.
/// A function of the sizes alone, so the bits do not depend on the thread count.
fn parts_of(tiles: usize) -> usize {
    let n = (tiles / MIN_TILES_PER_PART).clamp(1, MAX_PARTS);
    if tiles >= MIN_TILES_PER_PART {
        n.max(2)
    } else {
        n
    }
}

/// States per tile, tiles and shares of an update of `n_states` states with tiles of at most
/// `max_per_tile` states. Two shares of an odd number of tiles would leave one core idle
/// for a tile (H 32, 8 episodes: 4 tiles against 3), so such an update takes one more,
/// smaller tile and the shares are even. A function of the sizes alone, like [`parts_of`].
fn tiling(n_states: usize, max_per_tile: usize) -> (usize, usize, usize) {
    let tiles = n_states.div_ceil(max_per_tile);
    let parts = parts_of(tiles);
    if parts == 2 && !tiles.is_multiple_of(2) {
        let per_tile = n_states.div_ceil(tiles + 1);
        let even = n_states.div_ceil(per_tile);
        if even.is_multiple_of(2) {
            return (per_tile, even, parts);
        }
    }
    (max_per_tile, tiles, parts)
}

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
            parts: Vec::new(),
            tile_values: TILE_VALUES,
            threads: threads(),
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
        if cfg.train_flow {
            self.flow_update(cfg, flow, retrieval, batch, &seed, &mut stats);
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

    /// The flow network's loss and gradient over `batch`, tile by tile, the tiles split into
    /// [`Part`]s that run on up to [`crate::kernels::threads`] threads.
    fn flow_update<const LEN: usize>(
        &mut self,
        cfg: &StepConfig,
        flow: &FlowNet<f32, S, A, H>,
        retr: &RetrievalNet<f32, S, A, H>,
        batch: &[&Episode<f32, S, A, LEN>],
        seed: &SplitMix64,
        stats: &mut BatchStats,
    ) {
        let kk = cfg.flow_actions + 1;
        let kin = if cfg.form.observed_parent { 1 } else { kk };
        let n_states = batch.len() * LEN;
        let (per_tile, tiles, n_parts) =
            tiling(n_states, (self.tile_values / (H * (kin + kk))).max(1));
        while self.parts.len() < n_parts {
            self.parts.push(Part::new());
        }
        let sh = Shared {
            cfg,
            flow,
            retr,
            batch,
            seed,
            inv_b: 1.0 / batch.len() as f32,
            flow_wa_t: transposed(flow.l1.wa.as_flattened(), H, A),
            retr_wa_t: transposed(retr.l1.wa.as_flattened(), H, A),
        };
        let run = |j: usize, p: &mut Part<S, A, H>| {
            p.grad.fill(0.0);
            p.wa_t.fill(0.0);
            p.stats = BatchStats::default();
            let (t0, t1) = (j * tiles / n_parts, (j + 1) * tiles / n_parts);
            serial(|| {
                for t in t0..t1 {
                    let states = t * per_tile..((t + 1) * per_tile).min(n_states);
                    flow_tile(&sh, states, p);
                }
            });
            for o in 0..H {
                for i in 0..A {
                    p.grad.l1.wa[o][i] += p.wa_t[i * H + o];
                }
            }
        };
        let parts = &mut self.parts[..n_parts];
        if n_parts > 1 && self.threads > 1 {
            use rayon::prelude::*;
            parts
                .par_iter_mut()
                .enumerate()
                .for_each(|(j, p)| run(j, p));
        } else {
            for (j, p) in parts.iter_mut().enumerate() {
                run(j, p);
            }
        }
        // In part order, whatever thread ran which.
        self.flow_grad.fill(0.0);
        for p in parts.iter() {
            for b in 0..FlowNet::<f32, S, A, H>::BLOCKS {
                for (g, x) in self.flow_grad.block_mut(b).iter_mut().zip(p.grad.block(b)) {
                    *g += x;
                }
            }
            stats.flow_loss += p.stats.flow_loss;
            stats.terminal_loss += p.stats.terminal_loss;
            stats.flop += p.stats.flop;
        }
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

/// The flow loss and gradient of the states `states` (indices `e·LEN + t − 1` into the
/// minibatch), accumulated into `p`: every layer runs over this tile's rows only, so its
/// activations stay in cache from the forward pass to the weight gradients.
fn flow_tile<const S: usize, const A: usize, const H: usize, const LEN: usize>(
    sh: &Shared<'_, S, A, H, LEN>,
    states: core::ops::Range<usize>,
    p: &mut Part<S, A, H>,
) {
    let (cfg, flow, retr) = (sh.cfg, sh.flow, sh.retr);
    let k = cfg.flow_actions;
    let kk = k + 1;
    // In-rows per state: the observed parent edge, then `kr` retrieved ones.
    let kin = if cfg.form.observed_parent { 1 } else { kk };
    let kr = kin - 1;
    let boxa = ActionBox::<f32, A>::uniform(-1.0, 1.0);
    let first = states.start;
    let n_states = states.len();
    let terminal = |i: usize| (first + i) % LEN == LEN - 1;
    let n_nt = (0..n_states).filter(|&i| !terminal(i)).count();
    let n_in = n_states * kin;
    let n_out = n_nt * kk;
    let rows = n_in + n_out;
    let w = &mut p.w;
    let stats = &mut p.stats;

    // Draws, in the core's order; inflow actions into `ra`, outflow actions straight
    // into the action columns of the out-rows.
    let ra = sized(&mut w.ra, n_states * kr * A);
    let xa = sized(&mut w.xa, rows * A);
    let xs = sized(&mut w.xs, n_in * S);
    let st = sized(&mut w.st, n_states * S);
    let mut q = 0;
    for i in 0..n_states {
        let (e, t) = ((first + i) / LEN, (first + i) % LEN + 1);
        let ep = sh.batch[e];
        let mut rng = sh.seed.fork((e * (LEN + 1) + t) as u64);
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

    // Parents through the retrieval network (no gradient, as in the reference).
    if kr > 0 {
        let sp = sized(&mut w.sp, n_states * H);
        dense_forward_bias(st, retr.l1.ws.as_flattened(), &retr.l1.b, S, H, sp);
        let rh1 = sized(&mut w.rh1, n_states * kr * H);
        spread_narrow_relu(sp, kr, ra, &sh.retr_wa_t, A, H, rh1);
        let rh2 = sized(&mut w.rh2, n_states * kr * H);
        dense_forward_relu(rh1, retr.l2.w.as_flattened(), &retr.l2.b, H, H, rh2);
        let rh3 = sized(&mut w.rh3, n_states * kr * H);
        dense_forward_relu(rh2, retr.l3.w.as_flattened(), &retr.l3.b, H, H, rh3);
        let parents = sized(&mut w.parents, n_states * kr * S);
        dense_forward_bias(rh3, retr.l4.w.as_flattened(), &retr.l4.b, H, S, parents);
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
    dense_forward_bias(xs, flow.l1.ws.as_flattened(), &flow.l1.b, S, H, h1_in);
    let snt = sized(&mut w.sp, n_nt * S);
    let mut q = 0;
    for i in 0..n_states {
        if !terminal(i) {
            snt[q * S..(q + 1) * S].copy_from_slice(&st[i * S..(i + 1) * S]);
            q += 1;
        }
    }
    let spo = sized(&mut w.dsum, n_nt * H);
    dense_forward_bias(snt, flow.l1.ws.as_flattened(), &flow.l1.b, S, H, spo);
    let (xa_in, xa_out) = xa.split_at(n_in * A);
    narrow_relu(xa_in, &sh.flow_wa_t, A, H, h1_in);
    spread_narrow_relu(spo, kk, xa_out, &sh.flow_wa_t, A, H, h1_out);
    let h2 = sized(&mut w.h2, rows * H);
    let z = sized(&mut w.z, rows);
    let (w3, b3) = (&flow.l3.w[0], flow.l3.b[0]);
    dense_forward_relu_1(
        h1,
        flow.l2.w.as_flattened(),
        &flow.l2.b,
        H,
        H,
        h2,
        w3,
        b3,
        z,
    );

    // Per-state sums, loss and ∂L/∂z. `wt[j]` is what edge `j`'s dense reward adds,
    // computed once per edge: in the softplus form the factor `e^{−β_s·r}` of an in-edge;
    // in the log-flow form the term added to `scale·z` — `−β_s·r` on an in-edge, or with
    // `residual` `+β_s·r(s', a')` on an out-edge (an in-edge's residual is its weighted
    // log-flow already).
    let wt = sized(&mut w.wt, rows);
    let log_residual = cfg.form.log_flow && cfg.form.residual;
    for (j, wj) in wt[..n_in].iter_mut().enumerate() {
        let lw = if cfg.form.step_beta != 0.0 && !log_residual {
            let p = &xs[j * S..(j + 1) * S];
            let a = &xa[j * A..(j + 1) * A];
            -cfg.form.step_beta * transition_reward(p, a)
        } else {
            0.0
        };
        *wj = if cfg.form.log_flow { lw } else { lw.exp() };
    }
    wt[n_in..].fill(0.0);
    if log_residual {
        let non_terminal = (0..n_states).filter(|&i| !terminal(i));
        for (q, i) in non_terminal.enumerate() {
            // The state's distance once for its `kk` out-edges.
            let d = state_distance(&st[i * S..(i + 1) * S]);
            for j in n_in + q * kk..n_in + (q + 1) * kk {
                wt[j] = cfg.form.step_beta * reward_at(d, &xa[j * A..(j + 1) * A]);
            }
        }
    }
    let dz = sized(&mut w.dz, rows);
    let sc = cfg.form.log_scale();
    let inv_b = sh.inv_b;
    let mut q = 0;
    for i in 0..n_states {
        let terminal = terminal(i);
        let ins = i * kin..(i + 1) * kin;
        let outs = n_in + q * kk..n_in + (q + 1) * kk;
        let ep = sh.batch[(first + i) / LEN];
        let diff = if cfg.form.log_flow {
            // ln Σ e^{scale·z_j + wt_j}: the softmax weights are the gradient.
            let u = |j: usize| sc * z[j] + wt[j];
            let lse = |r: core::ops::Range<usize>| {
                let m = r.clone().map(u).fold(f32::MIN, f32::max);
                m + r.map(|j| (u(j) - m).exp()).sum::<f32>().ln()
            };
            let inflow = lse(ins.clone());
            let other = if terminal {
                cfg.terminal_target(ep.terminal_reward())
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
    let fg = &mut *p.grad;
    let dh2 = sized(&mut w.dh2, rows * H);
    dense_backward_1_relu(h2, dz, &flow.l3.w[0], dh2, &mut fg.l3.w[0], &mut fg.l3.b[0]);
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
    narrow_backward_t(xa, dh1, A, H, &mut p.wa_t);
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

#[cfg(test)]
mod tests;
