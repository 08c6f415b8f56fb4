//! Retrieval pre-training, as the reference does it: random-action transitions from the
//! env, MSE of `G(s', a)` against `s`, saved with its validation error.

use super::episodes::{Ep, episode_ring, minibatch};
use super::step::{BatchedTuner, StepConfig};
use crate::width::with_width;
use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::env::{EPISODE_LEN, EnvConfig, ReacherEnv, RewardKind};
use faultflow_core::nn::{FlowNet, RetrievalNet};
use faultflow_core::{ACT, OBS, SplitMix64};
use rand_core::Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

const MAGIC: &[u8; 16] = b"faultflow-retr/1";

/// A pre-trained retrieval network and how well it predicts parents.
#[derive(Serialize, Deserialize)]
#[serde(bound = "")]
pub struct Pretrained<const H: usize> {
    /// The network.
    pub net: Box<RetrievalNet<f32, OBS, ACT, H>>,
    /// Hidden width (checked on load).
    pub hidden: usize,
    /// MSE on held-out random episodes (per state component).
    pub val_mse: f64,
    /// MSE on the training episodes at the end.
    pub train_mse: f64,
    /// Random env steps it was trained on.
    pub steps: u64,
}

/// `n` whole episodes of uniform random actions on `env` (sparse reward stored), seeded.
pub fn random_episodes(env: &str, n: usize, seed: u64) -> Result<Vec<Ep>> {
    let cfg = EnvConfig {
        faults: crate::env_name::parse_env(env)?,
        kind: RewardKind::Sparse,
        ..EnvConfig::default()
    };
    let mut e = ReacherEnv::<f64>::new(cfg, seed).map_err(|e| anyhow!("env: {e}"))?;
    let mut rng = SplitMix64::new(seed ^ 0xa5a5);
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let mut ep = Ep::zeroed();
        ep.first_obs = e.reset().map(|x| x as f32);
        for t in 0..EPISODE_LEN {
            let a = [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)];
            let o = e.step(a).map_err(|e| anyhow!("env: {e}"))?;
            ep.actions[t] = a.map(|x| x as f32);
            ep.rewards[t] = o.reward_dist as f32;
            ep.next_obs[t] = o.obs.map(|x| x as f32);
        }
        out.push(ep);
    }
    Ok(out)
}

/// Pre-trains on `steps` random env steps: one update on ~256 transitions (5 episodes) per
/// 5 episodes' worth of steps... i.e. as many transitions are seen as the reference's one
/// 256-batch update per env step after 1,000 steps, at Adam `lr`.
pub fn pretrain<const H: usize>(
    env: &str,
    steps: u64,
    seed: u64,
    lr: f32,
) -> Result<Pretrained<H>> {
    let n_eps = (steps as usize / EPISODE_LEN).max(10);
    let val_n = (n_eps / 10).max(2);
    let train = random_episodes(env, n_eps, seed ^ 0x11)?;
    let val = random_episodes(env, val_n, seed ^ 0x22)?;
    let mut store = episode_ring(n_eps);
    for ep in &train {
        store
            .push_episode(ep)
            .map_err(|e| anyhow!("random episode: {e}"))?;
    }
    let mut net = Box::new(RetrievalNet::<f32, OBS, ACT, H>::zeroed());
    net.init(&mut SplitMix64::new(seed ^ 0x33));
    let mut dummy = Box::new(FlowNet::<f32, OBS, ACT, H>::zeroed());
    let mut tuner = BatchedTuner::<OBS, ACT, H>::new();
    let mut cfg = StepConfig::reference(0, 0.0, lr);
    cfg.train_flow = false;
    // The reference: one update of 256 transitions per env step after 1,000 steps.
    let updates = steps.saturating_sub(1000).max(100);
    let mut rng = SplitMix64::new(seed ^ 0x44);
    let mut train_mse = 0.0;
    for _ in 0..updates {
        let batch = minibatch(&store, &mut rng, 5);
        let s = tuner.step(
            &cfg,
            &mut dummy,
            &mut net,
            &batch,
            SplitMix64::new(rng.next_u64()),
        )?;
        train_mse = s.retrieval_loss;
    }
    let mut ev = BatchedTuner::<OBS, ACT, H>::new();
    let mut eval_cfg = cfg;
    eval_cfg.retrieval_adam.lr = 0.0;
    let refs: Vec<&Ep> = val.iter().collect();
    let mut probe = net.clone();
    let val_mse = ev
        .step(&eval_cfg, &mut dummy, &mut probe, &refs, SplitMix64::new(0))?
        .retrieval_loss;
    Ok(Pretrained {
        net,
        hidden: H,
        val_mse,
        train_mse,
        steps,
    })
}

/// `faultflow pretrain-retrieval`: [`pretrain`] at the run-time width `hidden` (one of
/// [`crate::width::CFN`]), [`save`]d to `out`; returns the validation and training MSE.
pub fn pretrain_to(
    out: &Path,
    hidden: usize,
    env: &str,
    steps: u64,
    seed: u64,
    lr: f32,
) -> Result<(f64, f64)> {
    fn go<const H: usize>(
        out: &Path,
        env: &str,
        steps: u64,
        seed: u64,
        lr: f32,
    ) -> Result<(f64, f64)> {
        let p = pretrain::<H>(env, steps, seed, lr)?;
        save(&p, out)?;
        Ok((p.val_mse, p.train_mse))
    }
    with_width!(CFN, hidden, go(out, env, steps, seed, lr))
}

/// Saves a pre-trained network.
pub fn save<const H: usize>(p: &Pretrained<H>, path: &Path) -> Result<()> {
    let mut bytes = MAGIC.to_vec();
    bytes.extend(postcard::to_stdvec(p).context("cannot encode retrieval network")?);
    crate::run::atomic::write(path, &bytes)
}

/// Loads a network saved by [`save`], checking its width.
pub fn load<const H: usize>(path: &Path) -> Result<RetrievalNet<f32, OBS, ACT, H>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let body = bytes
        .strip_prefix(MAGIC.as_slice())
        .with_context(|| format!("{} is not a faultflow retrieval network", path.display()))?;
    let p: Pretrained<H> = postcard::from_bytes(body).with_context(|| {
        format!(
            "{} does not decode as a retrieval network of width {H}",
            path.display()
        )
    })?;
    if p.hidden != H {
        bail!(
            "{} has hidden width {}, the run needs {H}",
            path.display(),
            p.hidden
        );
    }
    Ok(*p.net)
}
