//! Two-hidden-layer perceptrons built from the core's [`Dense`] layers, run two ways: the
//! core's per-sample code (acting in the env, the reference in tests) and batched through
//! [`crate::kernels`] (training). The weights live in the core types either way.

use crate::kernels;
use faultflow_core::nn::Dense;
use faultflow_core::{Params, SplitMix64};
use serde::{Deserialize, Serialize};

/// Hidden-layer activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Act {
    /// max(0, x) (TD3, DDPG, SAC).
    Relu,
    /// tanh (Stable-Baselines3's PPO policy).
    Tanh,
}

impl Act {
    fn apply(self, y: &mut [f32]) {
        match self {
            Act::Relu => kernels::relu(y),
            Act::Tanh => y.iter_mut().for_each(|v| *v = v.tanh()),
        }
    }

    /// Multiplies `dy` by the activation's derivative, given its output `y`.
    fn backward(self, y: &[f32], dy: &mut [f32]) {
        match self {
            Act::Relu => kernels::relu_backward(y, dy),
            Act::Tanh => dy.iter_mut().zip(y).for_each(|(g, v)| *g *= 1.0 - v * v),
        }
    }
}

/// Arrays of a batch's rows (each `batch × width`, row-major) that split after row `half`
/// into the rows before and the rows from it: what [`Mlp`]'s row halves hand to each thread.
trait RowHalves: Sized + Send {
    /// The first `half` of `batch` rows, and the rest.
    fn split(self, batch: usize, half: usize) -> (Self, Self);
}

impl RowHalves for &[f32] {
    fn split(self, batch: usize, half: usize) -> (Self, Self) {
        self.split_at(self.len() / batch * half)
    }
}

impl RowHalves for &mut [f32] {
    fn split(self, batch: usize, half: usize) -> (Self, Self) {
        self.split_at_mut(self.len() / batch * half)
    }
}

impl<A: RowHalves, B: RowHalves, C: RowHalves> RowHalves for (A, B, C) {
    fn split(self, batch: usize, half: usize) -> (Self, Self) {
        let ((a0, a1), (b0, b1), (c0, c1)) = (
            self.0.split(batch, half),
            self.1.split(batch, half),
            self.2.split(batch, half),
        );
        ((a0, b0, c0), (a1, b1, c1))
    }
}

impl<A: RowHalves, B: RowHalves, C: RowHalves, D: RowHalves> RowHalves for (A, B, C, D) {
    fn split(self, batch: usize, half: usize) -> (Self, Self) {
        let ((a0, b0, c0), (a1, b1, c1)) = (self.0, self.1, self.2).split(batch, half);
        let (d0, d1) = self.3.split(batch, half);
        ((a0, b0, c0, d0), (a1, b1, c1, d1))
    }
}

/// `I → H1 → H2 → O` with an activation after both hidden layers and a linear output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mlp<const I: usize, const H1: usize, const H2: usize, const O: usize> {
    /// First layer.
    pub l1: Box<Dense<f32, I, H1>>,
    /// Second layer.
    pub l2: Box<Dense<f32, H1, H2>>,
    /// Output layer.
    pub l3: Box<Dense<f32, H2, O>>,
}

/// Activations of a batched forward pass, kept for the backward pass, plus scratch.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// Inputs, `batch × I` (fill before [`Mlp::forward`]).
    pub x: Vec<f32>,
    /// First hidden layer after the activation.
    pub h1: Vec<f32>,
    /// Second hidden layer after the activation.
    pub h2: Vec<f32>,
    /// Outputs, `batch × O`.
    pub y: Vec<f32>,
    d1: Vec<f32>,
    d2: Vec<f32>,
}

impl<const I: usize, const H1: usize, const H2: usize, const O: usize> Mlp<I, H1, H2, O> {
    /// FLOPs of one sample's forward pass.
    pub const FORWARD_FLOP: u64 = 2 * (I * H1 + H1 * H2 + H2 * O) as u64;

    /// PyTorch's default initialisation of every layer, from `rng`.
    pub fn init(rng: &mut SplitMix64) -> Self {
        let mut n = Self::zeroed();
        n.l1.init(rng);
        n.l2.init(rng);
        n.l3.init(rng);
        n
    }

    /// Per-sample forward (the core's code): the reference path, and acting in the env.
    pub fn forward_one(&self, act: Act, x: &[f32; I]) -> [f32; O] {
        let mut h1 = [0.0f32; H1];
        let mut h2 = [0.0f32; H2];
        let mut y = [0.0f32; O];
        self.l1.forward(x, &mut h1);
        act.apply(&mut h1);
        self.l2.forward(&h1, &mut h2);
        act.apply(&mut h2);
        self.l3.forward(&h2, &mut y);
        y
    }

    /// Per-sample backward through the core's code: accumulates parameter gradients into
    /// `grad` and returns the input gradient (the reference for [`backward`](Self::backward)).
    pub fn backward_one(&self, act: Act, x: &[f32; I], dy: &[f32; O], grad: &mut Self) -> [f32; I] {
        let mut h1 = [0.0f32; H1];
        let mut h2 = [0.0f32; H2];
        self.l1.forward(x, &mut h1);
        act.apply(&mut h1);
        self.l2.forward(&h1, &mut h2);
        act.apply(&mut h2);
        let mut d2 = [0.0f32; H2];
        let mut d1 = [0.0f32; H1];
        let mut dx = [0.0f32; I];
        self.l3.backward(&h2, dy, &mut grad.l3);
        self.l3.backward_input(dy, &mut d2);
        act.backward(&h2, &mut d2);
        self.l2.backward(&h1, &d2, &mut grad.l2);
        self.l2.backward_input(&d2, &mut d1);
        act.backward(&h1, &mut d1);
        self.l1.backward(x, &d1, &mut grad.l1);
        self.l1.backward_input(&d1, &mut dx);
        dx
    }

    /// Batched forward of `tr.x` (`batch × I`) into `tr.y` (`batch × O`). Large batches run
    /// their hidden layers as two row halves side by side ([`kernels::split_rows`]), bit for
    /// bit the same; the narrow output layer runs whole (its GEMM's kernel choice depends on
    /// the row count, and it is cheap).
    pub fn forward(&self, act: Act, tr: &mut Trace) {
        let batch = tr.x.len() / I;
        tr.h1.resize(batch * H1, 0.0);
        tr.h2.resize(batch * H2, 0.0);
        tr.y.resize(batch * O, 0.0);
        Self::by_row_halves(
            batch,
            (&tr.x[..], &mut tr.h1[..], &mut tr.h2[..]),
            |(x, h1, h2)| self.hidden_rows(act, x, h1, h2),
        );
        kernels::dense_forward(
            &tr.h2,
            self.l3.w.as_flattened(),
            &self.l3.b,
            H2,
            O,
            &mut tr.y,
        );
    }

    /// Runs `f` on `rows` (arrays of `batch` rows each), or, for a batch wide enough to be
    /// worth it ([`kernels::split_rows`]), on their two row halves side by side, each half's
    /// GEMMs on one thread. Every row's arithmetic is the same either way.
    fn by_row_halves<R: RowHalves>(batch: usize, rows: R, f: impl Fn(R) + Sync) {
        if kernels::split_rows(batch, H1.min(H2)) {
            let (a, b) = rows.split(batch, batch / 2);
            rayon::join(|| kernels::serial(|| f(a)), || kernels::serial(|| f(b)));
        } else {
            f(rows);
        }
    }

    /// The hidden layers of the rows of `x`; each layer's bias and activation are applied in
    /// one pass over its product.
    fn hidden_rows(&self, act: Act, x: &[f32], h1: &mut [f32], h2: &mut [f32]) {
        let layer = |x: &[f32], w: &[f32], b: &[f32], inp, out, h: &mut [f32]| match act {
            Act::Relu => kernels::dense_forward_relu(x, w, b, inp, out, h),
            Act::Tanh => {
                kernels::dense_forward(x, w, b, inp, out, h);
                act.apply(h);
            }
        };
        layer(x, self.l1.w.as_flattened(), &self.l1.b, I, H1, h1);
        layer(h1, self.l2.w.as_flattened(), &self.l2.b, H1, H2, h2);
    }

    /// Batched backward of the last [`forward`](Self::forward) for output gradients `dy`:
    /// accumulates parameter gradients into `grad` when given, and writes the input gradient
    /// into `dx` when given. With neither, it does nothing.
    pub fn backward(
        &self,
        act: Act,
        tr: &mut Trace,
        dy: &[f32],
        grad: Option<&mut Self>,
        dx: Option<&mut [f32]>,
    ) {
        let batch = tr.x.len() / I;
        assert_eq!(dy.len(), batch * O);
        tr.d2.resize(batch * H2, 0.0);
        tr.d1.resize(batch * H1, 0.0);
        let (w1, w2, w3) = (
            self.l1.w.as_flattened(),
            self.l2.w.as_flattened(),
            self.l3.w.as_flattened(),
        );
        match grad {
            Some(g) => {
                kernels::dense_backward(
                    &tr.h2,
                    dy,
                    w3,
                    H2,
                    O,
                    Some(&mut tr.d2),
                    g.l3.w.as_flattened_mut(),
                    &mut g.l3.b,
                );
                act.backward(&tr.h2, &mut tr.d2);
                kernels::dense_backward(
                    &tr.h1,
                    &tr.d2,
                    w2,
                    H1,
                    H2,
                    Some(&mut tr.d1),
                    g.l2.w.as_flattened_mut(),
                    &mut g.l2.b,
                );
                act.backward(&tr.h1, &mut tr.d1);
                kernels::dense_backward(
                    &tr.x,
                    &tr.d1,
                    w1,
                    I,
                    H1,
                    dx,
                    g.l1.w.as_flattened_mut(),
                    &mut g.l1.b,
                );
            }
            None => {
                let Some(dx) = dx else { return };
                assert_eq!(dx.len(), batch * I);
                // The narrow output layer whole, as in `forward`; the rest in row halves.
                kernels::dense_backward_input(dy, w3, H2, O, &mut tr.d2);
                act.backward(&tr.h2, &mut tr.d2);
                Self::by_row_halves(
                    batch,
                    (&tr.d2[..], &tr.h1[..], &mut tr.d1[..], dx),
                    |(d2, h1, d1, dx)| self.input_grad_rows(act, d2, h1, d1, dx),
                );
            }
        }
    }

    /// The input gradient `dx` of rows whose second hidden layer has gradient `d2` and whose
    /// first has output `h1` (`d1` scratch).
    fn input_grad_rows(&self, act: Act, d2: &[f32], h1: &[f32], d1: &mut [f32], dx: &mut [f32]) {
        kernels::dense_backward_input(d2, self.l2.w.as_flattened(), H1, H2, d1);
        act.backward(h1, d1);
        kernels::dense_backward_input(d1, self.l1.w.as_flattened(), I, H1, dx);
    }

    /// Polyak averaging `self ← τ·src + (1 − τ)·self` (target networks).
    pub fn soft_update(&mut self, src: &Self, tau: f32) {
        for i in 0..Self::BLOCKS {
            for (t, s) in self.block_mut(i).iter_mut().zip(src.block(i)) {
                *t += tau * (*s - *t);
            }
        }
    }
}

impl<const I: usize, const H1: usize, const H2: usize, const O: usize> Params<f32>
    for Mlp<I, H1, H2, O>
{
    const BLOCKS: usize = 6;

    fn zeroed() -> Self {
        Self {
            l1: Box::new(Dense::zeroed()),
            l2: Box::new(Dense::zeroed()),
            l3: Box::new(Dense::zeroed()),
        }
    }

    fn block(&self, i: usize) -> &[f32] {
        match i {
            0 | 1 => self.l1.block(i),
            2 | 3 => self.l2.block(i - 2),
            4 | 5 => self.l3.block(i - 4),
            _ => &[],
        }
    }

    fn block_mut(&mut self, i: usize) -> &mut [f32] {
        match i {
            0 | 1 => self.l1.block_mut(i),
            2 | 3 => self.l2.block_mut(i - 2),
            4 | 5 => self.l3.block_mut(i - 4),
            _ => &mut [],
        }
    }
}

/// Adam moments and step count in a form that can be saved (the core's `Adam` keeps its
/// step count private behind `steps`/`set_steps`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AdamState<P> {
    /// First moments.
    pub m: P,
    /// Second moments.
    pub v: P,
    /// Steps taken.
    pub t: u32,
}

/// The core's Adam plus its config, saveable.
pub struct Opt<P: Params<f32>> {
    /// Hyperparameters (the learning rate may change between steps).
    pub cfg: faultflow_core::AdamConfig,
    /// State.
    pub adam: faultflow_core::Adam<f32, P>,
}

impl<P: Params<f32> + Clone> Opt<P> {
    /// Fresh optimiser.
    pub fn new(cfg: faultflow_core::AdamConfig) -> Self {
        Self {
            cfg,
            adam: faultflow_core::Adam::new(),
        }
    }

    /// One step; a non-finite gradient is an error (training diverged).
    pub fn step(&mut self, params: &mut P, grad: &P) -> anyhow::Result<()> {
        self.adam
            .step(&self.cfg, params, grad)
            .map(|_| ())
            .map_err(|e| anyhow::anyhow!("optimiser: {e}"))
    }

    /// Saveable state.
    pub fn state(&self) -> AdamState<P> {
        AdamState {
            m: self.adam.m.clone(),
            v: self.adam.v.clone(),
            t: self.adam.steps(),
        }
    }

    /// Restores a saved state.
    pub fn restore(cfg: faultflow_core::AdamConfig, s: AdamState<P>) -> Self {
        let mut adam = faultflow_core::Adam::with_moments(s.m, s.v);
        adam.set_steps(s.t);
        Self { cfg, adam }
    }
}

impl<P: Params<f32> + Clone + Serialize> Serialize for Opt<P> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        (self.cfg, self.state()).serialize(s)
    }
}

impl<'de, P: Params<f32> + Clone + Deserialize<'de>> Deserialize<'de> for Opt<P> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let (cfg, st) = <(faultflow_core::AdamConfig, AdamState<P>)>::deserialize(d)?;
        Ok(Opt::restore(cfg, st))
    }
}

/// A single trainable scalar (SAC's log-temperature) as core `Params`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scalar(pub [f32; 1]);

impl Params<f32> for Scalar {
    const BLOCKS: usize = 1;
    fn zeroed() -> Self {
        Scalar([0.0])
    }
    fn block(&self, i: usize) -> &[f32] {
        if i == 0 { &self.0 } else { &[] }
    }
    fn block_mut(&mut self, i: usize) -> &mut [f32] {
        if i == 0 { &mut self.0 } else { &mut [] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<const I: usize, const H1: usize, const H2: usize, const O: usize>(act: Act) {
        let mut g = SplitMix64::new(5);
        let net = Mlp::<I, H1, H2, O>::init(&mut g);
        let batch = 37;
        let mut tr = Trace {
            x: (0..batch * I)
                .map(|_| g.uniform(-1.5, 1.5) as f32)
                .collect(),
            ..Trace::default()
        };
        let dy: Vec<f32> = (0..batch * O)
            .map(|_| g.uniform(-1.0, 1.0) as f32)
            .collect();
        net.forward(act, &mut tr);
        let mut grad = Mlp::<I, H1, H2, O>::zeroed();
        let mut dx = vec![0.0; batch * I];
        net.backward(act, &mut tr, &dy, Some(&mut grad), Some(&mut dx));
        let mut dx_only = vec![0.0; batch * I];
        net.forward(act, &mut tr);
        net.backward(act, &mut tr, &dy, None, Some(&mut dx_only));
        let mut want_grad = Mlp::<I, H1, H2, O>::zeroed();
        let close = |a: f32, b: f32, scale: f32| (a - b).abs() <= 2e-5 * (1.0 + scale);
        for b in 0..batch {
            let x: [f32; I] = tr.x[b * I..(b + 1) * I].try_into().unwrap();
            let d: [f32; O] = dy[b * O..(b + 1) * O].try_into().unwrap();
            let y = net.forward_one(act, &x);
            for o in 0..O {
                assert!(close(tr.y[b * O + o], y[o], y[o].abs()), "y {b} {o}");
            }
            let wdx = net.backward_one(act, &x, &d, &mut want_grad);
            for i in 0..I {
                assert!(close(dx[b * I + i], wdx[i], wdx[i].abs()), "dx {b} {i}");
                assert!(close(dx_only[b * I + i], wdx[i], wdx[i].abs()));
            }
        }
        for k in 0..6 {
            for (a, b) in grad.block(k).iter().zip(want_grad.block(k)) {
                assert!(close(*a, *b, b.abs() * 4.0), "block {k}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn batched_path_matches_core_per_sample_path() {
        // The sizes the baselines use: critic input 12, actor 10, SAC head 4, PPO 64-64 tanh.
        check::<12, 256, 256, 1>(Act::Relu);
        check::<10, 256, 256, 4>(Act::Relu);
        check::<10, 64, 64, 2>(Act::Tanh);
        check::<12, 40, 30, 1>(Act::Relu);
    }

    /// Forward passes and input gradients of a large batch, split into row halves on a
    /// 2-thread pool, against the same on one thread unsplit: bit for bit.
    fn split_matches_serial<const I: usize, const H1: usize, const H2: usize, const O: usize>(
        act: Act,
        batch: usize,
    ) {
        let mut g = SplitMix64::new(8);
        let net = Mlp::<I, H1, H2, O>::init(&mut g);
        let x: Vec<f32> = (0..batch * I)
            .map(|_| g.uniform(-1.5, 1.5) as f32)
            .collect();
        let dy: Vec<f32> = (0..batch * O)
            .map(|_| g.uniform(-1.0, 1.0) as f32)
            .collect();
        let run = |tr: &mut Trace, dx: &mut Vec<f32>| {
            tr.x.clone_from(&x);
            net.forward(act, tr);
            dx.resize(batch * I, 0.0);
            net.backward(act, tr, &dy, None, Some(dx));
        };
        let (mut one, mut dx_one) = (Trace::default(), Vec::new());
        kernels::serial(|| run(&mut one, &mut dx_one));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let (mut two, mut dx_two) = (Trace::default(), Vec::new());
        pool.install(|| {
            if kernels::threads() > 1 {
                assert!(
                    kernels::split_rows(batch, H1.min(H2)),
                    "the test must split"
                );
            }
            run(&mut two, &mut dx_two)
        });
        assert!(one.h1 == two.h1, "h1 {I} {H1} {H2} {O}");
        assert!(one.h2 == two.h2, "h2 {I} {H1} {H2} {O}");
        assert!(one.y == two.y, "y {I} {H1} {H2} {O}");
        assert!(dx_one == dx_two, "dx {I} {H1} {H2} {O}");
        assert!(dx_one.iter().any(|v| *v != 0.0));
    }

    #[test]
    fn row_halves_are_bit_identical_to_one_pass() {
        // TD3's SB3-sized critic and actor, SAC's actor, PPO's tanh nets.
        split_matches_serial::<12, 400, 300, 1>(Act::Relu, 256);
        split_matches_serial::<10, 400, 300, 2>(Act::Relu, 256);
        split_matches_serial::<10, 256, 256, 4>(Act::Relu, 256);
        split_matches_serial::<12, 256, 256, 1>(Act::Relu, 201);
        split_matches_serial::<10, 64, 64, 2>(Act::Tanh, 300);
    }

    #[test]
    fn soft_update_and_scalar() {
        let mut g = SplitMix64::new(1);
        let a = Mlp::<3, 4, 4, 1>::init(&mut g);
        let mut t = Mlp::<3, 4, 4, 1>::zeroed();
        t.soft_update(&a, 0.25);
        assert_eq!(t.l2.w[1][2], 0.25 * a.l2.w[1][2]);
        let mut s = Scalar([1.0]);
        s.scale(2.0);
        assert_eq!(s.0, [2.0]);
    }
}
