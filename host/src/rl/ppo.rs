//! PPO (Schulman et al. 2017) the way Stable-Baselines3 runs it on MuJoCo tasks (`PPO` with
//! `MlpPolicy`, `VecNormalize(norm_obs=True)`): separate 64-64 tanh policy and value
//! networks, a state-independent log-std, rollouts of 2048 steps, GAE(λ = 0.95), 10 epochs of
//! minibatch 64, clipped surrogate (0.2), optional value clipping, advantages normalised per
//! minibatch, one Adam (ε = 1e-5) over all parameters with global gradient clipping 0.5, the
//! learning rate decaying linearly to 0, and time-limit truncation bootstrapped with `γ·V`.
//! Initialisation: PyTorch's default for every layer (SB3 uses orthogonal), with the
//! policy's output layer scaled by 0.01 as SB3's gain does.

use super::actor::{ACTOR_FORMAT, ActorExport, ObsNormExport};
use super::buffer::{ACT, OBS};
use super::gaussian::{normal_entropy, normal_log_prob, normal_log_prob_grad};
use super::loop_config::{LoopConfig, fast_forward_env};
use super::mlp::{Act, AdamState, Mlp, Opt, Trace};
use super::noise::{Stream, normal, stream};
use crate::eval::Policy;
use crate::run::dir::{FinalEval, RunDir};
use crate::train_loop::{Algo, Progress};
use anyhow::{Result, anyhow};
use faultflow_core::env::ReacherEnv;
use faultflow_core::{AdamConfig, Params, SplitMix64};
use serde::{Deserialize, Serialize};

/// Hyperparameters (Stable-Baselines3 `PPO` defaults unless noted).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoHyper {
    /// Initial learning rate (3e-4).
    pub lr: f32,
    /// Linear decay to 0 over the run (the brief; SB3's schedule form).
    pub lr_decay: bool,
    /// Rollout length (2048).
    pub n_steps: usize,
    /// Minibatch (64).
    pub batch: usize,
    /// Epochs per rollout (10).
    pub n_epochs: usize,
    /// Discount (0.99).
    pub gamma: f32,
    /// GAE λ (0.95).
    pub gae_lambda: f32,
    /// Surrogate clip (0.2).
    pub clip_range: f32,
    /// Value clip (None).
    pub clip_range_vf: Option<f32>,
    /// Entropy coefficient (0).
    pub ent_coef: f32,
    /// Value-loss coefficient (0.5).
    pub vf_coef: f32,
    /// Global gradient-norm clip (0.5).
    pub max_grad_norm: f32,
    /// Normalise observations with running statistics (VecNormalize, clip 10).
    pub obs_norm: bool,
    /// Initial log-std (0).
    pub log_std_init: f32,
    /// Adam ε (1e-5, SB3's for on-policy algorithms).
    pub adam_eps: f32,
}

/// SB3's defaults.
pub fn defaults() -> PpoHyper {
    PpoHyper {
        lr: 3e-4,
        lr_decay: true,
        n_steps: 2048,
        batch: 64,
        n_epochs: 10,
        gamma: 0.99,
        gae_lambda: 0.95,
        clip_range: 0.2,
        clip_range_vf: None,
        ent_coef: 0.0,
        vf_coef: 0.5,
        max_grad_norm: 0.5,
        obs_norm: true,
        log_std_init: 0.0,
        adam_eps: 1e-5,
    }
}

/// Running mean and variance of observations (SB3's `RunningMeanStd`, count starts at 1e-4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    /// Mean.
    pub mean: [f64; OBS],
    /// Variance.
    pub var: [f64; OBS],
    /// Sample count.
    pub count: f64,
}

impl Default for ObsNorm {
    fn default() -> Self {
        Self {
            mean: [0.0; OBS],
            var: [1.0; OBS],
            count: 1e-4,
        }
    }
}

impl ObsNorm {
    /// Adds one observation (Chan et al.'s parallel update with a batch of one).
    pub fn update(&mut self, x: &[f64; OBS]) {
        let tot = self.count + 1.0;
        for i in 0..OBS {
            let d = x[i] - self.mean[i];
            self.mean[i] += d / tot;
            self.var[i] = (self.var[i] * self.count + d * d * self.count / tot) / tot;
        }
        self.count = tot;
    }

    /// Normalised, clipped to ±10.
    pub fn apply(&self, x: &[f64; OBS]) -> [f32; OBS] {
        std::array::from_fn(|i| {
            ((x[i] - self.mean[i]) / (self.var[i] + 1e-8).sqrt()).clamp(-10.0, 10.0) as f32
        })
    }
}

/// All trainable parameters, as one core `Params` value so Adam clips their global norm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoParams<const H1: usize, const H2: usize> {
    /// Policy mean network.
    pub pi: Mlp<OBS, H1, H2, ACT>,
    /// Log standard deviations.
    pub log_std: [f32; ACT],
    /// Value network.
    pub vf: Mlp<OBS, H1, H2, 1>,
}

impl<const H1: usize, const H2: usize> Params<f32> for PpoParams<H1, H2> {
    const BLOCKS: usize = 13;
    fn zeroed() -> Self {
        Self {
            pi: Mlp::zeroed(),
            log_std: [0.0; ACT],
            vf: Mlp::zeroed(),
        }
    }
    fn block(&self, i: usize) -> &[f32] {
        match i {
            0..6 => self.pi.block(i),
            6 => &self.log_std,
            7..13 => self.vf.block(i - 7),
            _ => &[],
        }
    }
    fn block_mut(&mut self, i: usize) -> &mut [f32] {
        match i {
            0..6 => self.pi.block_mut(i),
            6 => &mut self.log_std,
            7..13 => self.vf.block_mut(i - 7),
            _ => &mut [],
        }
    }
}

/// The learner.
#[derive(Serialize, Deserialize)]
pub struct Ppo<const H1: usize, const H2: usize> {
    /// Hyperparameters.
    pub hp: PpoHyper,
    /// Parameters.
    pub p: PpoParams<H1, H2>,
    /// Observation statistics.
    pub norm: ObsNorm,
    opt: AdamState<PpoParams<H1, H2>>,
}

impl<const H1: usize, const H2: usize> Ppo<H1, H2> {
    /// Fresh networks from `rng`.
    pub fn new(hp: PpoHyper, rng: &mut SplitMix64) -> Self {
        let mut pi = Mlp::<OBS, H1, H2, ACT>::init(rng);
        pi.l3
            .w
            .as_flattened_mut()
            .iter_mut()
            .for_each(|w| *w *= 0.01);
        pi.l3.b.iter_mut().for_each(|b| *b *= 0.01);
        let vf = Mlp::<OBS, H1, H2, 1>::init(rng);
        Self {
            hp,
            p: PpoParams {
                pi,
                log_std: [hp.log_std_init; ACT],
                vf,
            },
            norm: ObsNorm::default(),
            opt: AdamState {
                m: PpoParams::zeroed(),
                v: PpoParams::zeroed(),
                t: 0,
            },
        }
    }

    /// Takes a Stage-1 learner's parameters and observation statistics (fresh optimiser).
    pub fn take_params(&mut self, src: Ppo<H1, H2>) {
        self.p = src.p;
        self.norm = src.norm;
    }

    fn obs(&self, raw: &[f64; OBS]) -> [f32; OBS] {
        if self.hp.obs_norm {
            self.norm.apply(raw)
        } else {
            raw.map(|x| x as f32)
        }
    }

    /// The deterministic action (mean, clipped) for a raw observation.
    pub fn greedy(&self, raw: &[f64; OBS]) -> [f32; ACT] {
        let m = self.p.pi.forward_one(Act::Tanh, &self.obs(raw));
        m.map(|x| x.clamp(-1.0, 1.0))
    }

    /// The actor export.
    pub fn export(&self) -> serde_json::Value {
        let n = &self.norm;
        serde_json::to_value(ActorExport {
            format: ACTOR_FORMAT.into(),
            algo: Algo::Ppo,
            hidden: [H1, H2],
            activation: Act::Tanh,
            head: "clip_mean".into(),
            obs_norm: self.hp.obs_norm.then(|| ObsNormExport {
                mean: n.mean.map(|x| x as f32),
                var: n.var.map(|x| x as f32),
                clip: 10.0,
                eps: 1e-8,
            }),
            net: &self.p.pi,
            context: None,
        })
        .unwrap_or_default()
    }
}

/// Generalised advantage estimation over a rollout: `done[k]` means step `k` ended its
/// episode (truncation already bootstrapped into `r[k]`), `last_value` is `V` of the
/// observation after the rollout. Returns (advantages, returns = advantages + values).
pub fn gae(
    r: &[f32],
    v: &[f32],
    done: &[bool],
    last_value: f32,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = r.len();
    let mut adv = vec![0.0f32; n];
    let mut last = 0.0f32;
    for k in (0..n).rev() {
        let nnt = if done[k] { 0.0 } else { 1.0 };
        let next_v = if k + 1 < n { v[k + 1] } else { last_value };
        let delta = r[k] + gamma * next_v * nnt - v[k];
        last = delta + gamma * lambda * nnt * last;
        adv[k] = last;
    }
    let ret = adv.iter().zip(v).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// Loss gradient of the clipped surrogate `−min(A·ρ, A·clip(ρ, 1±ε))` with respect to
/// `ln π` (ρ = exp(ln π − ln π_old)), for one sample.
pub fn surrogate_grad(adv: f32, ratio: f32, clip: f32) -> f32 {
    let unclipped = adv * ratio;
    let clipped = adv * ratio.clamp(1.0 - clip, 1.0 + clip);
    if unclipped <= clipped {
        -adv * ratio
    } else {
        0.0
    }
}

/// The clipped surrogate loss of one sample (for tests and logs).
pub fn surrogate_loss(adv: f32, ratio: f32, clip: f32) -> f32 {
    -(adv * ratio).min(adv * ratio.clamp(1.0 - clip, 1.0 + clip))
}

/// What a checkpoint holds (taken at episode ends, with the rollout collected so far).
#[derive(Serialize, Deserialize)]
pub struct PpoState<const H1: usize, const H2: usize> {
    /// Learner.
    pub agent: Ppo<H1, H2>,
    /// Env steps.
    pub env_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Rollouts trained on.
    pub rollouts: u64,
    /// The rollout in progress.
    pub rollout: Rollout,
}

impl<const H1: usize, const H2: usize> PpoState<H1, H2> {
    /// At the start of training.
    pub fn new(agent: Ppo<H1, H2>) -> Self {
        Self {
            agent,
            env_steps: 0,
            episodes: 0,
            rollouts: 0,
            rollout: Rollout::default(),
        }
    }
}

struct Greedy<'a, const H1: usize, const H2: usize>(&'a Ppo<H1, H2>);

impl<const H1: usize, const H2: usize> Policy for Greedy<'_, H1, H2> {
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        self.0.greedy(&obs.map(|x| x as f64))
    }

    fn stateless(&self) -> bool {
        true
    }
}

/// Steps collected for one update.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Rollout {
    obs: Vec<f32>,
    act: Vec<f32>,
    logp: Vec<f32>,
    val: Vec<f32>,
    rew: Vec<f32>,
    done: Vec<bool>,
}

/// Runs (or continues) PPO until `cfg.steps` env steps: rollouts of `n_steps`, an update
/// after each; a run that ends mid-rollout leaves the partial rollout untrained. Returns the
/// evaluation on fresh episodes at the end, if the run has one.
pub fn train<const H1: usize, const H2: usize>(
    run: &mut RunDir,
    cfg: &LoopConfig,
    st: &mut PpoState<H1, H2>,
    progress: &Progress,
) -> Result<Option<FinalEval>> {
    let mut env = ReacherEnv::<f64>::new(cfg.env, 0).map_err(|e| anyhow!("env: {e}"))?;
    fast_forward_env(&mut env, st.env_steps)?;
    let ep_seed = |k: u64| stream(cfg.seed, Stream::Episode, k).next();
    let mut obs = env.reset_with_seed(ep_seed(st.episodes));
    let hp = st.agent.hp;
    let mut pending = false;
    if cfg.eval_at_start && st.env_steps == 0 && run.rows().is_empty() {
        let row = cfg.eval(run, &mut Greedy(&st.agent), 0)?;
        progress.set(0, Some(&row));
    }
    progress.set(st.env_steps, run.rows().last());
    let mut work = Work::default();
    while st.env_steps < cfg.steps && !run.stop_reached() {
        let a = &st.agent;
        let o = a.obs(&obs);
        let mean = a.p.pi.forward_one(Act::Tanh, &o);
        let v = a.p.vf.forward_one(Act::Tanh, &o)[0];
        let mut rng = stream(cfg.seed, Stream::Explore, st.env_steps);
        let act: [f32; ACT] =
            std::array::from_fn(|j| mean[j] + a.p.log_std[j].exp() * normal(&mut rng));
        let logp: f32 = (0..ACT)
            .map(|j| normal_log_prob(act[j], mean[j], a.p.log_std[j]))
            .sum();
        let ae = act.map(|x| x.clamp(-1.0, 1.0) as f64);
        let out = env
            .step(ae)
            .map_err(|e| anyhow!("env step {}: {e}", st.env_steps))?;
        st.env_steps += 1;
        let mut next = out.obs;
        if hp.obs_norm {
            st.agent.norm.update(&next);
        }
        let mut r = out.reward as f32;
        if out.done {
            // Time-limit truncation: bootstrap (SB3 adds γ·V(terminal obs) to the reward).
            let a = &st.agent;
            r += hp.gamma * a.p.vf.forward_one(Act::Tanh, &a.obs(&next))[0];
            st.episodes += 1;
            next = env.reset_with_seed(ep_seed(st.episodes));
            if hp.obs_norm {
                st.agent.norm.update(&next);
            }
        }
        let ro = &mut st.rollout;
        ro.obs.extend_from_slice(&o);
        ro.act.extend_from_slice(&act);
        ro.logp.push(logp);
        ro.val.push(v);
        ro.rew.push(r);
        ro.done.push(out.done);
        obs = next;
        if ro.rew.len() >= hp.n_steps {
            let last_v = {
                let a = &st.agent;
                a.p.vf.forward_one(Act::Tanh, &a.obs(&obs))[0]
            };
            let ro = std::mem::take(&mut st.rollout);
            let (adv, ret) = gae(&ro.rew, &ro.val, &ro.done, last_v, hp.gamma, hp.gae_lambda);
            let lr = if hp.lr_decay {
                hp.lr * (1.0 - st.env_steps as f32 / cfg.steps as f32).max(0.0)
            } else {
                hp.lr
            };
            update(
                &mut st.agent,
                &ro,
                &adv,
                &ret,
                lr,
                cfg.seed,
                st.rollouts,
                &mut work,
            )?;
            st.rollouts += 1;
        }
        if st.env_steps.is_multiple_of(cfg.eval_every) || st.env_steps == cfg.steps {
            let row = cfg.eval(run, &mut Greedy(&st.agent), st.env_steps)?;
            progress.set(st.env_steps, Some(&row));
            pending = true;
        } else if st.env_steps.is_multiple_of(512) {
            progress.set(st.env_steps, None);
        }
        if out.done && pending {
            run.save_checkpoint(st)?;
            pending = false;
        }
    }
    if pending || run.rows().is_empty() {
        run.save_checkpoint(st)?;
    }
    cfg.final_eval(run, &mut Greedy(&st.agent), st.env_steps)
}

#[derive(Default)]
struct Work {
    pi: Trace,
    vf: Trace,
    dmu: Vec<f32>,
    dv: Vec<f32>,
}

#[allow(clippy::too_many_arguments)]
fn update<const H1: usize, const H2: usize>(
    agent: &mut Ppo<H1, H2>,
    ro: &Rollout,
    adv: &[f32],
    ret: &[f32],
    lr: f32,
    seed: u64,
    rollout: u64,
    w: &mut Work,
) -> Result<()> {
    let hp = agent.hp;
    let n = ro.rew.len();
    let cfg = AdamConfig {
        lr,
        beta1: 0.9,
        beta2: 0.999,
        eps: hp.adam_eps,
        clip_norm: Some(hp.max_grad_norm),
    };
    let st = std::mem::replace(
        &mut agent.opt,
        AdamState {
            m: PpoParams::zeroed(),
            v: PpoParams::zeroed(),
            t: 0,
        },
    );
    let mut opt = Opt::restore(cfg, st);
    let mut grad = PpoParams::<H1, H2>::zeroed();
    let mut idx: Vec<usize> = (0..n).collect();
    for epoch in 0..hp.n_epochs {
        let mut rng = stream(seed, Stream::Update, rollout * 1000 + epoch as u64);
        for i in (1..n).rev() {
            idx.swap(i, rng.below(i as u64 + 1) as usize);
        }
        for mb in idx.chunks(hp.batch) {
            let m = mb.len();
            w.pi.x.clear();
            for &i in mb {
                w.pi.x.extend_from_slice(&ro.obs[i * OBS..(i + 1) * OBS]);
            }
            w.vf.x.clone_from(&w.pi.x);
            agent.p.pi.forward(Act::Tanh, &mut w.pi);
            agent.p.vf.forward(Act::Tanh, &mut w.vf);
            let a_mb: Vec<f32> = mb.iter().map(|&i| adv[i]).collect();
            let mean = a_mb.iter().sum::<f32>() / m as f32;
            let sd = if m > 1 {
                (a_mb.iter().map(|a| (a - mean) * (a - mean)).sum::<f32>() / (m - 1) as f32).sqrt()
            } else {
                0.0
            };
            grad.fill(0.0);
            w.dmu.clear();
            w.dmu.resize(m * ACT, 0.0);
            w.dv.clear();
            let ls = agent.p.log_std;
            for (k, &i) in mb.iter().enumerate() {
                let a_n = if m > 1 {
                    (adv[i] - mean) / (sd + 1e-8)
                } else {
                    adv[i]
                };
                let mut lp = 0.0;
                for j in 0..ACT {
                    lp += normal_log_prob(ro.act[i * ACT + j], w.pi.y[k * ACT + j], ls[j]);
                }
                let ratio = (lp - ro.logp[i]).exp();
                let g = surrogate_grad(a_n, ratio, hp.clip_range) / m as f32;
                for j in 0..ACT {
                    let (gm, gl) =
                        normal_log_prob_grad(ro.act[i * ACT + j], w.pi.y[k * ACT + j], ls[j]);
                    w.dmu[k * ACT + j] = g * gm;
                    grad.log_std[j] += g * gl;
                }
                let v = w.vf.y[k];
                let (pred, pass) = match hp.clip_range_vf {
                    Some(c) => {
                        let d = v - ro.val[i];
                        (ro.val[i] + d.clamp(-c, c), d.abs() < c)
                    }
                    None => (v, true),
                };
                let dv = if pass {
                    hp.vf_coef * 2.0 * (pred - ret[i]) / m as f32
                } else {
                    0.0
                };
                w.dv.push(dv);
            }
            // Entropy bonus: loss −ent_coef·mean(entropy), ∂entropy/∂log σ = 1 per dimension.
            for j in 0..ACT {
                grad.log_std[j] -= hp.ent_coef;
                let _ = normal_entropy(ls[j]);
            }
            agent
                .p
                .pi
                .backward(Act::Tanh, &mut w.pi, &w.dmu, Some(&mut grad.pi), None);
            agent
                .p
                .vf
                .backward(Act::Tanh, &mut w.vf, &w.dv, Some(&mut grad.vf), None);
            opt.step(&mut agent.p, &grad)?;
        }
    }
    agent.opt = opt.state();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_hand_computed_episode() {
        // Three steps, the last ends its episode; γ = 0.9, λ = 0.5.
        let r = [1.0, 0.0, 2.0];
        let v = [0.5, 1.0, 1.5];
        let (adv, ret) = gae(&r, &v, &[false, false, true], 10.0, 0.9, 0.5);
        let d2 = 2.0 - 1.5; // no bootstrap past the end
        let d1 = 0.0 + 0.9 * 1.5 - 1.0;
        let d0 = 1.0 + 0.9 * 1.0 - 0.5;
        let a2 = d2;
        let a1 = d1 + 0.45 * a2;
        let a0 = d0 + 0.45 * a1;
        for (x, y) in adv.iter().zip([a0, a1, a2]) {
            assert!((x - y).abs() < 1e-6, "{adv:?}");
        }
        assert!((ret[0] - (a0 + 0.5)).abs() < 1e-6);
        // Not done: the last value bootstraps.
        let (adv, _) = gae(&[1.0], &[0.0], &[false], 10.0, 0.9, 0.5);
        assert!((adv[0] - 10.0).abs() < 1e-6);
        // λ = 1: advantages are discounted returns minus values.
        let (adv, _) = gae(&r, &v, &[false, false, true], 0.0, 0.9, 1.0);
        assert!((adv[0] - (1.0 + 0.81 * 2.0 - 0.5)).abs() < 1e-5);
    }

    #[test]
    fn clipped_surrogate_and_its_gradient() {
        let c = 0.2;
        // Inside the range: plain −A·ρ.
        assert_eq!(surrogate_loss(2.0, 1.1, c), -2.2);
        // A > 0 and ρ above 1 + ε: clipped, no gradient.
        assert!((surrogate_loss(2.0, 1.5, c) + 2.4).abs() < 1e-6);
        assert_eq!(surrogate_grad(2.0, 1.5, c), 0.0);
        // A < 0 and ρ below 1 − ε: clipped, no gradient; above 1 + ε: not clipped.
        assert_eq!(surrogate_grad(-1.0, 0.5, c), 0.0);
        assert_eq!(surrogate_grad(-1.0, 1.5, c), 1.5);
        // Gradient vs central differences in ln π (ρ = e^{ln π − ln π_old}).
        for &(a, lr) in &[(1.3f32, 0.05f32), (-0.7, -0.1), (0.4, 0.15), (-2.0, 0.1)] {
            let h = 1e-3;
            let f = |x: f32| surrogate_loss(a, x.exp(), c);
            let fd = (f(lr + h) - f(lr - h)) / (2.0 * h);
            let an = surrogate_grad(a, lr.exp(), c);
            assert!(
                (an - fd).abs() < 2e-3 * (1.0 + fd.abs()),
                "{a} {lr}: {an} vs {fd}"
            );
        }
    }

    #[test]
    fn obs_norm_matches_batch_statistics() {
        let mut n = ObsNorm::default();
        let xs: Vec<[f64; OBS]> = (0..100)
            .map(|k| std::array::from_fn(|i| (k as f64 * 0.37 + i as f64).sin() * (i + 1) as f64))
            .collect();
        for x in &xs {
            n.update(x);
        }
        for i in 0..OBS {
            let m = xs.iter().map(|x| x[i]).sum::<f64>() / 100.0;
            let v = xs.iter().map(|x| (x[i] - m).powi(2)).sum::<f64>() / 100.0;
            assert!((n.mean[i] - m).abs() < 1e-5 && (n.var[i] - v).abs() < 1e-4 * (1.0 + v));
        }
    }
}
