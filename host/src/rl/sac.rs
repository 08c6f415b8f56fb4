//! SAC (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications"): twin critics
//! with targets, a tanh-squashed Gaussian actor trained by the reparameterisation trick, and a
//! learned temperature α with target entropy −|A|. The order of one update follows
//! Stable-Baselines3's `SAC.train`: sample π(·|s), temperature step, critic step (target
//! actions from the current actor), actor step, Polyak update of the critic targets.

use super::buffer::{ACT, Batch, Buffer, OBS};
use super::gaussian::{Squashed, squashed, squashed_grad};
use super::mlp::{Act, Mlp, Opt, Scalar, Trace};
use super::noise::normal;
use super::offpolicy::OffPolicyAgent;
use super::twin::{self, Critic, Lane};
use anyhow::Result;
use faultflow_core::{AdamConfig, Params, SplitMix64};
use serde::{Deserialize, Serialize};

/// Bounds of the actor's log standard deviation (Stable-Baselines3's `LOG_STD_MIN/MAX`).
pub const LOG_STD_RANGE: (f32, f32) = (-20.0, 2.0);

/// Hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SacHyper {
    /// Learning rate of actor, critics and temperature (1e-4, the study's).
    pub lr: f32,
    /// Discount (0.99).
    pub gamma: f32,
    /// Polyak factor (0.005).
    pub tau: f32,
    /// Minibatch (256).
    pub batch: usize,
    /// Initial temperature (0.1, the study's).
    pub alpha_init: f32,
    /// Target entropy (−|A| = −2).
    pub target_entropy: f32,
}

/// SAC's defaults (the study: α₀ = 0.1, lr 1e-4; Stable-Baselines3 otherwise).
pub fn sac_defaults() -> SacHyper {
    SacHyper {
        lr: 1e-4,
        gamma: 0.99,
        tau: 0.005,
        batch: 256,
        alpha_init: 0.1,
        target_entropy: -2.0,
    }
}

#[derive(Default)]
struct Work {
    batch: Batch,
    a: Trace,
    a2: Trace,
    q: Trace,
    qt: Trace,
    sq: Vec<Squashed>,
    eps: Vec<f32>,
    y: Vec<f32>,
    ga: Vec<f32>,
    dy: Vec<f32>,
}

type Actor<const H1: usize, const H2: usize, const S: usize = OBS> = Mlp<S, H1, H2, { 2 * ACT }>;

/// SAC learner on `S`-wide states (the observation, or it and the fault context: `SA` is
/// `S + ACT`, the critics' input, spelled out because stable Rust cannot compute it).
#[derive(Serialize, Deserialize)]
pub struct Sac<
    const H1: usize,
    const H2: usize,
    const S: usize = OBS,
    const SA: usize = { OBS + ACT },
> {
    /// Hyperparameters.
    pub hp: SacHyper,
    /// Actor: means then raw log-stds.
    pub actor: Actor<H1, H2, S>,
    /// Twin critics.
    pub critics: [Critic<H1, H2, SA>; 2],
    /// Their targets.
    pub critics_t: [Critic<H1, H2, SA>; 2],
    /// ln α.
    pub log_alpha: Scalar,
    actor_opt: Opt<Actor<H1, H2, S>>,
    critic_opts: [Opt<Critic<H1, H2, SA>>; 2],
    alpha_opt: Opt<Scalar>,
    #[serde(skip)]
    work: Work,
    #[serde(skip)]
    grad_a: Option<Actor<H1, H2, S>>,
    #[serde(skip)]
    lanes: Vec<Lane<H1, H2, SA>>,
}

fn adam(lr: f32) -> AdamConfig {
    AdamConfig {
        lr,
        ..AdamConfig::DEFAULT
    }
}

/// Samples the squashed Gaussian for every row of an actor output (`B × 4`), with noise
/// `eps` (`B × 2`); returns per-row log-probabilities.
fn sample_rows(y: &[f32], eps: &[f32], sq: &mut Vec<Squashed>) -> Vec<f32> {
    sq.clear();
    let b = y.len() / (2 * ACT);
    let mut lp = vec![0.0; b];
    for i in 0..b {
        for j in 0..ACT {
            let mu = y[i * 2 * ACT + j];
            let ls = y[i * 2 * ACT + ACT + j].clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
            let s = squashed(mu, ls, eps[i * ACT + j]);
            lp[i] += s.log_prob;
            sq.push(s);
        }
    }
    lp
}

impl<const H1: usize, const H2: usize, const S: usize, const SA: usize> Sac<H1, H2, S, SA> {
    /// Fresh networks from `rng`.
    pub fn new(hp: SacHyper, rng: &mut SplitMix64) -> Self {
        const { assert!(SA == S + ACT) };
        let actor = Actor::<H1, H2, S>::init(rng);
        let critics = [
            Critic::<H1, H2, SA>::init(rng),
            Critic::<H1, H2, SA>::init(rng),
        ];
        Self {
            hp,
            actor,
            critics_t: critics.clone(),
            critics,
            log_alpha: Scalar([hp.alpha_init.ln()]),
            actor_opt: Opt::new(adam(hp.lr)),
            critic_opts: [Opt::new(adam(hp.lr)), Opt::new(adam(hp.lr))],
            alpha_opt: Opt::new(adam(hp.lr)),
            work: Work::default(),
            grad_a: None,
            lanes: Vec::new(),
        }
    }

    /// Current temperature.
    pub fn alpha(&self) -> f32 {
        self.log_alpha.0[0].exp()
    }

    /// Soft TD target `r + γ·nd·(min_k Q'_k(s', a') − α·ln π(a'|s'))`, `a' ~ π(·|s')` with
    /// noise `eps2`; fills `work.y`.
    fn targets(&mut self, alpha: f32, eps2: &[f32]) {
        let w = &mut self.work;
        let b = w.batch.r.len();
        w.a2.x.clear();
        w.a2.x.extend_from_slice(&w.batch.s2);
        self.actor.forward(Act::Relu, &mut w.a2);
        let mut sq = Vec::new();
        let lp = sample_rows(&w.a2.y, eps2, &mut sq);
        w.qt.x.clear();
        for i in 0..b {
            w.qt.x.extend_from_slice(&w.batch.s2[i * S..(i + 1) * S]);
            w.qt.x
                .extend(sq[i * ACT..(i + 1) * ACT].iter().map(|s| s.a));
        }
        twin::min_q(&self.critics_t, &w.qt.x, &mut self.lanes, &mut w.y);
        for i in 0..b {
            w.y[i] = w.batch.r[i] + self.hp.gamma * w.batch.nd[i] * (w.y[i] - alpha * lp[i]);
        }
    }

    /// Actor gradient of `mean(α·ln π(a|s) − min_k Q_k(s, a))` for the traced batch
    /// (`work.a`, noise `work.eps`) into `grad_a`.
    fn actor_grad(&mut self, alpha: f32) {
        let b = self.work.batch.r.len();
        let grad_a = self.grad_a.get_or_insert_with(Actor::<H1, H2, S>::zeroed);
        let w = &mut self.work;
        w.q.x.clear();
        for i in 0..b {
            w.q.x.extend_from_slice(&w.batch.s[i * S..(i + 1) * S]);
            w.q.x
                .extend(w.sq[i * ACT..(i + 1) * ACT].iter().map(|s| s.a));
        }
        // Both critics' input gradients, each row through the critic that is its minimum.
        twin::min_q_action_grad(
            &self.critics,
            &w.q.x,
            -1.0 / b as f32,
            &mut self.lanes,
            &mut w.ga,
        );
        w.dy.clear();
        w.dy.resize(b * 2 * ACT, 0.0);
        let c = alpha / b as f32;
        for i in 0..b {
            for j in 0..ACT {
                let raw = w.a.y[i * 2 * ACT + ACT + j];
                let ls = raw.clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
                let (gm, gl) = squashed_grad(
                    &w.sq[i * ACT + j],
                    ls,
                    w.eps[i * ACT + j],
                    w.ga[i * ACT + j],
                    c,
                );
                w.dy[i * 2 * ACT + j] = gm;
                let inside = raw > LOG_STD_RANGE.0 && raw < LOG_STD_RANGE.1;
                w.dy[i * 2 * ACT + ACT + j] = if inside { gl } else { 0.0 };
            }
        }
        grad_a.fill(0.0);
        self.actor
            .backward(Act::Relu, &mut w.a, &w.dy, Some(grad_a), None);
    }
}

impl<const H1: usize, const H2: usize, const S: usize, const SA: usize> OffPolicyAgent<S>
    for Sac<H1, H2, S, SA>
{
    fn greedy(&self, obs: &[f32; S]) -> [f32; ACT] {
        let y = self.actor.forward_one(Act::Relu, obs);
        [y[0].tanh(), y[1].tanh()]
    }

    fn explore(&self, obs: &[f32; S], rng: &mut SplitMix64) -> [f32; ACT] {
        let y = self.actor.forward_one(Act::Relu, obs);
        std::array::from_fn(|j| {
            let ls = y[ACT + j].clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
            squashed(y[j], ls, normal(rng)).a
        })
    }

    fn reset_optimisers(&mut self) {
        let lr = self.hp.lr;
        self.actor_opt = Opt::new(adam(lr));
        self.critic_opts = [Opt::new(adam(lr)), Opt::new(adam(lr))];
        self.alpha_opt = Opt::new(adam(lr));
    }

    fn update(&mut self, buf: &Buffer<S>, rng: &mut SplitMix64) -> Result<()> {
        let hp = self.hp;
        let b = hp.batch;
        buf.sample(b, rng, &mut self.work.batch);
        // π(·|s) for the temperature and actor losses.
        let w = &mut self.work;
        w.eps.clear();
        w.eps.extend((0..b * ACT).map(|_| normal(rng)));
        let eps2: Vec<f32> = (0..b * ACT).map(|_| normal(rng)).collect();
        w.a.x.clear();
        w.a.x.extend_from_slice(&w.batch.s);
        self.actor.forward(Act::Relu, &mut w.a);
        let lp = sample_rows(&w.a.y, &w.eps, &mut w.sq);
        let alpha = self.alpha();
        // Temperature: loss −ln α · mean(ln π + H̄), gradient −mean(ln π + H̄).
        let g = -lp.iter().map(|l| l + hp.target_entropy).sum::<f32>() / b as f32;
        self.alpha_opt.step(&mut self.log_alpha, &Scalar([g]))?;
        // Critics: ½ Σ_k mean (Q_k − y)².
        self.targets(alpha, &eps2);
        let w = &mut self.work;
        twin::regress(
            &mut self.critics,
            &mut self.critic_opts,
            &w.batch.sa,
            &w.y,
            1.0 / b as f32,
            &mut self.lanes,
        )?;
        // Actor, through the updated critics.
        self.actor_grad(alpha);
        let grad_a = self.grad_a.as_ref().expect("set by actor_grad");
        self.actor_opt.step(&mut self.actor, grad_a)?;
        for (t, c) in self.critics_t.iter_mut().zip(&self.critics) {
            t.soft_update(c, hp.tau);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actor_gradient_matches_finite_differences() {
        // Loss mean(α ln π(a|s) − min(Q1, Q2)(s, a)) with the noise held fixed; f32 central
        // differences (h = 3e-3) accumulated in f64, tolerance 2e-2 relative + 1e-4.
        let mut g = SplitMix64::new(21);
        let hp = SacHyper {
            batch: 12,
            ..sac_defaults()
        };
        let mut s = Sac::<8, 8>::new(hp, &mut g);
        let b = 12;
        for _ in 0..b {
            let st: Vec<f32> = (0..OBS).map(|_| g.uniform(-1.0, 1.0) as f32).collect();
            s.work.batch.s.extend_from_slice(&st);
            s.work.batch.r.push(0.0);
        }
        s.work.eps = (0..b * ACT).map(|_| normal(&mut g)).collect();
        s.work.a.x = s.work.batch.s.clone();
        s.actor.forward(Act::Relu, &mut s.work.a);
        let alpha = 0.3;
        let y = s.work.a.y.clone();
        let _ = sample_rows(&y, &s.work.eps.clone(), &mut s.work.sq);
        s.actor_grad(alpha);
        let grad = s.grad_a.clone().unwrap();
        let (states, eps) = (s.work.batch.s.clone(), s.work.eps.clone());
        let loss = |actor: &Actor<8, 8>| -> f64 {
            let mut sum = 0.0f64;
            for i in 0..b {
                let si: [f32; OBS] = states[i * OBS..(i + 1) * OBS].try_into().unwrap();
                let y = actor.forward_one(Act::Relu, &si);
                let mut sa = [0.0; 12];
                sa[..10].copy_from_slice(&si);
                let mut lp = 0.0f64;
                for j in 0..ACT {
                    let ls = y[ACT + j].clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
                    let q = squashed(y[j], ls, eps[i * ACT + j]);
                    sa[10 + j] = q.a;
                    lp += q.log_prob as f64;
                }
                let q1 = s.critics[0].forward_one(Act::Relu, &sa)[0];
                let q2 = s.critics[1].forward_one(Act::Relu, &sa)[0];
                sum += alpha as f64 * lp - q1.min(q2) as f64;
            }
            sum / b as f64
        };
        let mut nonzero = 0;
        for (blk, idx) in [
            (0, 3),
            (0, 40),
            (1, 2),
            (2, 5),
            (3, 6),
            (4, 7),
            (4, 20),
            (5, 0),
            (5, 3),
        ] {
            let mut p = s.actor.clone();
            let h = 3e-3f32;
            p.block_mut(blk)[idx] += h;
            let lp = loss(&p);
            p.block_mut(blk)[idx] -= 2.0 * h;
            let lm = loss(&p);
            let fd = (lp - lm) / (2.0 * h as f64);
            let an = grad.block(blk)[idx] as f64;
            assert!(
                (an - fd).abs() < 2e-2 * fd.abs() + 1e-4,
                "block {blk}[{idx}]: {an} vs {fd}"
            );
            nonzero += (an.abs() > 1e-6) as usize;
        }
        assert!(nonzero >= 5);
    }

    #[test]
    fn soft_target_subtracts_entropy_term() {
        let mut g = SplitMix64::new(3);
        let hp = SacHyper {
            batch: 4,
            ..sac_defaults()
        };
        let mut s = Sac::<8, 8>::new(hp, &mut g);
        let mut buf = Buffer::new(4);
        for k in 0..4 {
            let v = k as f32 * 0.1;
            buf.push(&[v; OBS], &[0.1, -0.1], -0.5, &[v + 0.3; OBS], false);
        }
        buf.sample(4, &mut g, &mut s.work.batch);
        let eps2 = [0.3f32, -0.2, 1.0, 0.0, -1.5, 0.4, 0.2, 0.9];
        s.targets(0.2, &eps2);
        for i in 0..4 {
            let s2: [f32; OBS] = s.work.batch.s2[i * OBS..(i + 1) * OBS].try_into().unwrap();
            let y = s.actor.forward_one(Act::Relu, &s2);
            let mut sa = [0.0; 12];
            sa[..10].copy_from_slice(&s2);
            let mut lp = 0.0;
            for j in 0..2 {
                let q = squashed(y[j], y[2 + j].clamp(-20.0, 2.0), eps2[i * 2 + j]);
                sa[10 + j] = q.a;
                lp += q.log_prob;
            }
            let q = s.critics_t[0].forward_one(Act::Relu, &sa)[0]
                .min(s.critics_t[1].forward_one(Act::Relu, &sa)[0]);
            let want = -0.5 + 0.99 * (q - 0.2 * lp);
            assert!((s.work.y[i] - want).abs() < 1e-5);
        }
    }
}
