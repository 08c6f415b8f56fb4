//! TD3 (Fujimoto, van Hoof & Meger 2018, "Addressing Function Approximation Error in
//! Actor-Critic Methods", and their reference `TD3.py`): twin critics with the smaller target,
//! target policy smoothing (clipped Gaussian noise on the target action), delayed actor and
//! target updates. With `twin = false`, no smoothing and delay 1 it is the paper's "our DDPG"
//! (`OurDDPG.py`), see [`super::ddpg`].

use super::buffer::{ACT, Batch, Buffer, OBS};
use super::mlp::{Act, Mlp, Opt, Trace};
use super::noise::normal;
use super::offpolicy::OffPolicyAgent;
use super::twin::{self, Critic, Lane};
use anyhow::Result;
use faultflow_core::{AdamConfig, Params, SplitMix64};
use serde::{Deserialize, Serialize};

/// Hyperparameters (defaults: `TD3.py` / `main.py` of the reference implementation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Td3Hyper {
    /// Actor learning rate (3e-4).
    pub lr_actor: f32,
    /// Critic learning rate (3e-4).
    pub lr_critic: f32,
    /// Discount (0.99).
    pub gamma: f32,
    /// Polyak factor for the targets (0.005).
    pub tau: f32,
    /// Minibatch size (256).
    pub batch: usize,
    /// Std of the Gaussian exploration noise (0.1 · max action).
    pub expl_noise: f32,
    /// Std of the target policy noise (0.2; 0 for DDPG).
    pub policy_noise: f32,
    /// Target noise clip (0.5).
    pub noise_clip: f32,
    /// Actor and target update every this many critic updates (2; 1 for DDPG).
    pub policy_delay: u32,
    /// Twin critics, minimum in the target (true; false for DDPG).
    pub twin: bool,
}

/// TD3's defaults (Fujimoto et al.'s `TD3.py` and `main.py`).
pub fn td3_defaults() -> Td3Hyper {
    Td3Hyper {
        lr_actor: 3e-4,
        lr_critic: 3e-4,
        gamma: 0.99,
        tau: 0.005,
        batch: 256,
        expl_noise: 0.1,
        policy_noise: 0.2,
        noise_clip: 0.5,
        policy_delay: 2,
        twin: true,
    }
}

/// Work arrays (not saved).
#[derive(Default)]
struct Work {
    batch: Batch,
    a: Trace,
    at: Trace,
    q: Trace,
    qt: Trace,
    y: Vec<f32>,
    dq: Vec<f32>,
    dsa: Vec<f32>,
    da: Vec<f32>,
}

type Actor<const H1: usize, const H2: usize, const S: usize = OBS> = Mlp<S, H1, H2, ACT>;

/// TD3/DDPG learner with `H1`-`H2` hidden layers on `S`-wide states (`SA` = `S + ACT`, the
/// critics' input, as for [`super::sac::Sac`]).
#[derive(Serialize, Deserialize)]
pub struct Td3<
    const H1: usize,
    const H2: usize,
    const S: usize = OBS,
    const SA: usize = { OBS + ACT },
> {
    /// Hyperparameters.
    pub hp: Td3Hyper,
    /// Actor.
    pub actor: Actor<H1, H2, S>,
    /// Target actor.
    pub actor_t: Actor<H1, H2, S>,
    /// Critics (one for DDPG).
    pub critics: Vec<Critic<H1, H2, SA>>,
    /// Target critics.
    pub critics_t: Vec<Critic<H1, H2, SA>>,
    actor_opt: Opt<Actor<H1, H2, S>>,
    critic_opts: Vec<Opt<Critic<H1, H2, SA>>>,
    /// Updates done (drives the policy delay).
    pub updates: u64,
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

impl<const H1: usize, const H2: usize, const S: usize, const SA: usize> Td3<H1, H2, S, SA> {
    /// Fresh networks (PyTorch default init) from `rng`; targets start as copies.
    pub fn new(hp: Td3Hyper, rng: &mut SplitMix64) -> Self {
        const { assert!(SA == S + ACT) };
        let actor = Actor::<H1, H2, S>::init(rng);
        let n = if hp.twin { 2 } else { 1 };
        let critics: Vec<_> = (0..n).map(|_| Critic::<H1, H2, SA>::init(rng)).collect();
        Self {
            hp,
            actor_t: actor.clone(),
            actor,
            critics_t: critics.clone(),
            critics,
            actor_opt: Opt::new(adam(hp.lr_actor)),
            critic_opts: (0..n).map(|_| Opt::new(adam(hp.lr_critic))).collect(),
            updates: 0,
            work: Work::default(),
            grad_a: None,
            lanes: Vec::new(),
        }
    }

    /// The TD target `r + γ·not_done·min_k Q'_k(s', clip(π'(s') + clip(ε, ±c), ±1))` for the
    /// sampled batch; fills `work.y`. `noise` supplies the standard-normal draws.
    fn targets(&mut self, noise: &mut dyn FnMut() -> f32) {
        let hp = self.hp;
        let w = &mut self.work;
        let b = w.batch.r.len();
        w.at.x.clear();
        w.at.x.extend_from_slice(&w.batch.s2);
        self.actor_t.forward(Act::Relu, &mut w.at);
        w.qt.x.clear();
        for i in 0..b {
            w.qt.x.extend_from_slice(&w.batch.s2[i * S..(i + 1) * S]);
            for j in 0..ACT {
                let mut a = w.at.y[i * ACT + j].tanh();
                if hp.policy_noise > 0.0 {
                    a += (hp.policy_noise * noise()).clamp(-hp.noise_clip, hp.noise_clip);
                }
                w.qt.x.push(a.clamp(-1.0, 1.0));
            }
        }
        twin::min_q(&self.critics_t, &w.qt.x, &mut self.lanes, &mut w.y);
        for i in 0..b {
            w.y[i] = w.batch.r[i] + hp.gamma * w.batch.nd[i] * w.y[i];
        }
    }
}

impl<const H1: usize, const H2: usize, const S: usize, const SA: usize> OffPolicyAgent<S>
    for Td3<H1, H2, S, SA>
{
    fn greedy(&self, obs: &[f32; S]) -> [f32; ACT] {
        self.actor.forward_one(Act::Relu, obs).map(f32::tanh)
    }

    fn explore(&self, obs: &[f32; S], rng: &mut SplitMix64) -> [f32; ACT] {
        let a = self.greedy(obs);
        a.map(|x| (x + self.hp.expl_noise * normal(rng)).clamp(-1.0, 1.0))
    }

    fn reset_optimisers(&mut self) {
        self.actor_opt = Opt::new(adam(self.hp.lr_actor));
        for o in &mut self.critic_opts {
            *o = Opt::new(adam(self.hp.lr_critic));
        }
        self.updates = 0;
    }

    fn update(&mut self, buf: &Buffer<S>, rng: &mut SplitMix64) -> Result<()> {
        let hp = self.hp;
        buf.sample(hp.batch, rng, &mut self.work.batch);
        self.targets(&mut || normal(rng));
        let w = &mut self.work;
        let b = hp.batch;
        // Critics: Σ_k mean (Q_k(s, a) − y)².
        twin::regress(
            &mut self.critics,
            &mut self.critic_opts,
            &w.batch.sa,
            &w.y,
            2.0 / b as f32,
            &mut self.lanes,
        )?;
        self.updates += 1;
        if !self.updates.is_multiple_of(hp.policy_delay as u64) {
            return Ok(());
        }
        // Actor: maximise Q_1(s, π(s)) through the (fixed) critic.
        w.a.x.clear();
        w.a.x.extend_from_slice(&w.batch.s);
        self.actor.forward(Act::Relu, &mut w.a);
        w.q.x.clear();
        for i in 0..b {
            w.q.x.extend_from_slice(&w.batch.s[i * S..(i + 1) * S]);
            w.q.x
                .extend(w.a.y[i * ACT..(i + 1) * ACT].iter().map(|u| u.tanh()));
        }
        self.critics[0].forward(Act::Relu, &mut w.q);
        w.dq.clear();
        w.dq.resize(b, -1.0 / b as f32);
        w.dsa.resize(b * SA, 0.0);
        self.critics[0].backward(Act::Relu, &mut w.q, &w.dq, None, Some(&mut w.dsa));
        w.da.clear();
        for i in 0..b {
            for j in 0..ACT {
                let a = w.q.x[i * SA + S + j];
                w.da.push(w.dsa[i * SA + S + j] * (1.0 - a * a));
            }
        }
        let grad_a = self.grad_a.get_or_insert_with(Actor::<H1, H2, S>::zeroed);
        grad_a.fill(0.0);
        self.actor
            .backward(Act::Relu, &mut w.a, &w.da, Some(grad_a), None);
        self.actor_opt.step(&mut self.actor, grad_a)?;
        self.actor_t.soft_update(&self.actor, hp.tau);
        for (t, c) in self.critics_t.iter_mut().zip(&self.critics) {
            t.soft_update(c, hp.tau);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hp() -> Td3Hyper {
        td3_defaults()
    }

    fn filled_buffer(n: usize, g: &mut SplitMix64) -> Buffer {
        let mut buf = Buffer::new(n);
        for _ in 0..n {
            let s: [f32; OBS] = std::array::from_fn(|_| g.uniform(-1.0, 1.0) as f32);
            let s2: [f32; OBS] = std::array::from_fn(|_| g.uniform(-1.0, 1.0) as f32);
            let a = [g.uniform(-1.0, 1.0) as f32, g.uniform(-1.0, 1.0) as f32];
            buf.push(&s, &a, g.uniform(-1.0, 0.0) as f32, &s2, false);
        }
        buf
    }

    #[test]
    fn target_is_reward_plus_discounted_min_of_twin_critics_with_clipped_noise() {
        let mut g = SplitMix64::new(2);
        let mut hp = hp();
        hp.batch = 8;
        let mut t = Td3::<16, 16>::new(hp, &mut g);
        let buf = filled_buffer(20, &mut g);
        buf.sample(8, &mut g, &mut t.work.batch);
        // Noise of 10σ: the clip at ±0.5 must bind.
        t.targets(&mut || 10.0);
        for i in 0..8 {
            let s2: [f32; OBS] = t.work.batch.s2[i * OBS..(i + 1) * OBS].try_into().unwrap();
            let a = t
                .actor_t
                .forward_one(Act::Relu, &s2)
                .map(|u| (u.tanh() + 0.5).clamp(-1.0, 1.0));
            let mut sa = [0.0; 12];
            sa[..10].copy_from_slice(&s2);
            sa[10..].copy_from_slice(&a);
            let q1 = t.critics_t[0].forward_one(Act::Relu, &sa)[0];
            let q2 = t.critics_t[1].forward_one(Act::Relu, &sa)[0];
            let want = t.work.batch.r[i] + 0.99 * q1.min(q2);
            assert!((t.work.y[i] - want).abs() < 1e-5, "{} {want}", t.work.y[i]);
        }
        // DDPG's settings: one critic, no noise.
        let mut d = Td3::<16, 16>::new(crate::rl::ddpg::defaults_with(8), &mut g);
        buf.sample(8, &mut g, &mut d.work.batch);
        d.targets(&mut || panic!("DDPG draws no target noise"));
        let s2: [f32; OBS] = d.work.batch.s2[..OBS].try_into().unwrap();
        let a = d.actor_t.forward_one(Act::Relu, &s2).map(f32::tanh);
        let mut sa = [0.0; 12];
        sa[..10].copy_from_slice(&s2);
        sa[10..].copy_from_slice(&a);
        let want = d.work.batch.r[0] + 0.99 * d.critics_t[0].forward_one(Act::Relu, &sa)[0];
        assert!((d.work.y[0] - want).abs() < 1e-5);
    }

    #[test]
    fn actor_gradient_through_critic_matches_finite_differences() {
        // The actor's gradient of −mean Q(s, tanh π(s)), taken by `update` (lr 0 → read the
        // gradient back), against f64-accumulated central differences of the same f32
        // forward; h = 3e-3 on a few weights, tolerance 2e-2 relative + 1e-4 absolute.
        let mut g = SplitMix64::new(9);
        let mut hp = hp();
        hp.batch = 16;
        hp.policy_delay = 1;
        let mut t = Td3::<8, 8>::new(hp, &mut g);
        let buf = filled_buffer(16, &mut g);
        t.actor_opt.cfg.lr = 0.0;
        t.critic_opts.iter_mut().for_each(|o| o.cfg.lr = 0.0);
        let mut r = SplitMix64::new(4);
        t.update(&buf, &mut r).unwrap();
        let grad = t.grad_a.clone().unwrap();
        let s = t.work.batch.s.clone();
        let loss = |actor: &Actor<8, 8>| -> f64 {
            let mut sum = 0.0f64;
            for i in 0..16 {
                let si: [f32; OBS] = s[i * OBS..(i + 1) * OBS].try_into().unwrap();
                let a = actor.forward_one(Act::Relu, &si).map(f32::tanh);
                let mut sa = [0.0; 12];
                sa[..10].copy_from_slice(&si);
                sa[10..].copy_from_slice(&a);
                sum += t.critics[0].forward_one(Act::Relu, &sa)[0] as f64;
            }
            -sum / 16.0
        };
        let mut checked = 0;
        for (blk, idx) in [
            (0, 3),
            (0, 17),
            (1, 2),
            (2, 5),
            (3, 1),
            (4, 7),
            (5, 0),
            (5, 1),
        ] {
            let mut p = t.actor.clone();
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
            checked += (an.abs() > 1e-6) as usize;
        }
        assert!(checked >= 4, "too many zero gradients to be a test");
    }
}
