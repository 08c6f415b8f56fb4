//! The critics of TD3, SAC (twin) and DDPG (one): the target's minimum over the target
//! critics and the critics' regression step, shared by the algorithms. The critics are
//! independent, so they run on rayon's pool side by side; each does the same arithmetic as
//! it would alone, so results do not depend on the thread count. With two or more critics
//! each runs its GEMMs on one thread ([`kernels::serial`]): the critics already fill the
//! cores, and splitting every product over threads as well only adds hand-offs.

use super::buffer::{ACT, OBS};
use super::mlp::{Act, Mlp, Opt, Trace};
use crate::kernels;
use anyhow::Result;
use faultflow_core::Params;
use rayon::prelude::*;

/// A critic `Q(s, a)` of `SA`-wide inputs: an `SA − ACT`-wide state, then the action.
pub type Critic<const H1: usize, const H2: usize, const SA: usize = { OBS + ACT }> =
    Mlp<SA, H1, H2, 1>;

/// One critic's work arrays (not saved).
pub struct Lane<const H1: usize, const H2: usize, const SA: usize = { OBS + ACT }> {
    tr: Trace,
    dq: Vec<f32>,
    dx: Vec<f32>,
    grad: Critic<H1, H2, SA>,
}

/// Work arrays for `n` critics.
pub fn lanes<const H1: usize, const H2: usize, const SA: usize>(n: usize) -> Vec<Lane<H1, H2, SA>> {
    (0..n)
        .map(|_| Lane {
            tr: Trace::default(),
            dq: Vec::new(),
            dx: Vec::new(),
            grad: Critic::<H1, H2, SA>::zeroed(),
        })
        .collect()
}

fn ensure<const H1: usize, const H2: usize, const SA: usize>(
    lanes: &mut Vec<Lane<H1, H2, SA>>,
    n: usize,
) {
    if lanes.len() < n {
        *lanes = self::lanes(n);
    }
}

/// Runs one critic's share of `n` critics: single-threaded GEMMs when the critics are
/// themselves spread over the threads.
fn one_of<R>(n: usize, f: impl FnOnce() -> R) -> R {
    if n > 1 { kernels::serial(f) } else { f() }
}

/// Every critic's forward pass of `x`, into its lane's trace.
fn forward_all<const H1: usize, const H2: usize, const SA: usize>(
    critics: &[Critic<H1, H2, SA>],
    x: &[f32],
    lanes: &mut [Lane<H1, H2, SA>],
) {
    critics
        .par_iter()
        .zip(lanes.par_iter_mut())
        .for_each(|(c, l)| {
            one_of(critics.len(), || {
                l.tr.x.clear();
                l.tr.x.extend_from_slice(x);
                c.forward(Act::Relu, &mut l.tr);
            })
        });
}

/// `out[i] = min_k Q_k(x_i)` over `critics` for the rows of `x` (`batch × SA`).
pub fn min_q<const H1: usize, const H2: usize, const SA: usize>(
    critics: &[Critic<H1, H2, SA>],
    x: &[f32],
    lanes: &mut Vec<Lane<H1, H2, SA>>,
    out: &mut Vec<f32>,
) {
    ensure(lanes, critics.len());
    forward_all(critics, x, lanes);
    out.clear();
    out.resize(x.len() / SA, f32::INFINITY);
    for l in &lanes[..critics.len()] {
        for (o, q) in out.iter_mut().zip(&l.tr.y) {
            *o = o.min(*q);
        }
    }
}

/// One Adam step of every critic on `scale/2 · Σ_i (Q_k(x_i) − y_i)²`: the output gradient
/// is `scale · (Q_k − y)` (TD3: scale 2/batch, the mean squared error; SAC: 1/batch).
pub fn regress<const H1: usize, const H2: usize, const SA: usize>(
    critics: &mut [Critic<H1, H2, SA>],
    opts: &mut [Opt<Critic<H1, H2, SA>>],
    x: &[f32],
    y: &[f32],
    scale: f32,
    lanes: &mut Vec<Lane<H1, H2, SA>>,
) -> Result<()> {
    let n = critics.len();
    ensure(lanes, n);
    critics
        .par_iter_mut()
        .zip(opts.par_iter_mut())
        .zip(lanes.par_iter_mut())
        .map(|((c, opt), l)| {
            one_of(n, || {
                l.tr.x.clear();
                l.tr.x.extend_from_slice(x);
                c.forward(Act::Relu, &mut l.tr);
                l.dq.clear();
                l.dq.extend(l.tr.y.iter().zip(y).map(|(q, y)| scale * (q - y)));
                l.grad.fill(0.0);
                c.backward(Act::Relu, &mut l.tr, &l.dq, Some(&mut l.grad), None);
                opt.step(c, &l.grad)
            })
        })
        .collect()
}

/// The gradient of `scale · Σ_i min_k Q_k(x_i)` with respect to the action columns of `x`,
/// each row through the critic that is its minimum (the first on ties), into `ga`
/// (`batch × ACT`). The critics are not changed.
pub fn min_q_action_grad<const H1: usize, const H2: usize, const SA: usize>(
    critics: &[Critic<H1, H2, SA>],
    x: &[f32],
    scale: f32,
    lanes: &mut Vec<Lane<H1, H2, SA>>,
    ga: &mut Vec<f32>,
) {
    let n = critics.len();
    ensure(lanes, n);
    let b = x.len() / SA;
    forward_all(critics, x, lanes);
    // Which critic is each row's minimum.
    let arg: Vec<usize> = (0..b)
        .map(|i| {
            (1..n).fold(0, |best, k| {
                if lanes[k].tr.y[i] < lanes[best].tr.y[i] {
                    k
                } else {
                    best
                }
            })
        })
        .collect();
    critics
        .par_iter()
        .zip(lanes.par_iter_mut())
        .enumerate()
        .for_each(|(k, (c, l))| {
            one_of(n, || {
                l.dq.clear();
                l.dq.extend(arg.iter().map(|&a| if a == k { scale } else { 0.0 }));
                l.dx.resize(b * SA, 0.0);
                c.backward(Act::Relu, &mut l.tr, &l.dq, None, Some(&mut l.dx));
            })
        });
    ga.clear();
    ga.resize(b * ACT, 0.0);
    for l in &lanes[..n] {
        for i in 0..b {
            for j in 0..ACT {
                ga[i * ACT + j] += l.dx[i * SA + SA - ACT + j];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::SplitMix64;

    /// Two critics and a regression batch of `b` rows, all drawn from `seed`: inputs `x`
    /// (`b × (OBS + ACT)`) in `[-1, 1]`, targets `y` in `[-2, 0]`.
    fn batch<const H1: usize, const H2: usize>(
        seed: u64,
        b: usize,
    ) -> (Vec<Critic<H1, H2>>, Vec<f32>, Vec<f32>) {
        let mut g = SplitMix64::new(seed);
        let critics = (0..2).map(|_| Critic::init(&mut g)).collect();
        let x = (0..b * (OBS + ACT))
            .map(|_| g.uniform(-1.0, 1.0) as f32)
            .collect();
        let y = (0..b).map(|_| g.uniform(-2.0, 0.0) as f32).collect();
        (critics, x, y)
    }

    /// At a width where a lone critic's GEMMs run on two threads, the twin step (each
    /// critic's GEMMs on one thread) still equals each critic stepped alone, bit for bit.
    #[test]
    fn single_threaded_twin_gemms_equal_multi_threaded_lone_critic() {
        let b = 256;
        let (critics, x, y) = batch::<256, 256>(6, b);
        let cfg = faultflow_core::AdamConfig::DEFAULT;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let mut par = critics.clone();
        let mut par_opts: Vec<_> = (0..2).map(|_| Opt::new(cfg)).collect();
        let mut lanes = lanes::<256, 256, { OBS + ACT }>(2);
        pool.install(|| regress(&mut par, &mut par_opts, &x, &y, 1.0 / b as f32, &mut lanes))
            .unwrap();
        for k in 0..2 {
            let mut one = vec![critics[k].clone()];
            let mut opt = vec![Opt::new(cfg)];
            let mut l = super::lanes::<256, 256, { OBS + ACT }>(1);
            pool.install(|| regress(&mut one, &mut opt, &x, &y, 1.0 / b as f32, &mut l))
                .unwrap();
            assert_eq!(one[0], par[k]);
        }
    }

    #[test]
    fn parallel_critics_equal_one_at_a_time() {
        let b = 33;
        let (critics, x, y) = batch::<16, 16>(5, b);
        // The minimum, against the per-sample core code.
        let mut lanes = lanes::<16, 16, { OBS + ACT }>(0);
        let mut m = Vec::new();
        min_q(&critics, &x, &mut lanes, &mut m);
        for i in 0..b {
            let xi: [f32; OBS + ACT] = x[i * 12..(i + 1) * 12].try_into().unwrap();
            let want = critics
                .iter()
                .map(|c| c.forward_one(Act::Relu, &xi)[0])
                .fold(f32::INFINITY, f32::min);
            assert!((m[i] - want).abs() < 1e-5, "{} {want}", m[i]);
        }
        // A step on a 2-thread pool is bit-identical to each critic stepped alone.
        let cfg = faultflow_core::AdamConfig::DEFAULT;
        let mut par = critics.clone();
        let mut par_opts: Vec<_> = (0..2).map(|_| Opt::new(cfg)).collect();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| regress(&mut par, &mut par_opts, &x, &y, 2.0 / b as f32, &mut lanes))
            .unwrap();
        for k in 0..2 {
            let mut one = vec![critics[k].clone()];
            let mut opt = vec![Opt::new(cfg)];
            let mut l = super::lanes::<16, 16, { OBS + ACT }>(1);
            regress(&mut one, &mut opt, &x, &y, 2.0 / b as f32, &mut l).unwrap();
            assert_eq!(one[0], par[k]);
            assert_ne!(one[0], critics[k]);
        }
    }
}
