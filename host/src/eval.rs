//! Policy evaluation as the study measures it: dense return over fixed episodes.
//!
//! Every algorithm evaluates through [`evaluate`], so one seed names the same episodes for
//! all of them: the *evaluation stream* of seed `s` is the episode sequence of a
//! [`ReacherEnv`] made with seed `s` (its first episode is the one `new` starts, each later one
//! a `reset`). Episode `k` of the stream depends only on `s`, `k` and the arm (with
//! `targets=reachable` the arm decides which targets are redrawn), never on the policy.

use crate::stats::{Summary, summarize};
use anyhow::{Result, anyhow};
use faultflow_core::env::{EnvConfig, ReacherEnv, RewardKind};
use faultflow_core::{ACT, OBS, SplitMix64};

/// The default seed of the evaluation episodes, for every algorithm and every command that
/// evaluates (`train`, `adapt`, `eval`, the demo): one seed, so CFlowNets and the baselines
/// are scored on the same episodes.
pub const EVAL_SEED: u64 = 1000;

/// Anything that maps an observation to an action in `[-1, 1]²`.
pub trait Policy {
    /// The action for `obs` (the policy may keep state, e.g. a random generator).
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT];
}

/// Zero torque: the study's weakest reference point.
pub struct ZeroPolicy;

impl Policy for ZeroPolicy {
    fn act(&mut self, _obs: &[f32; OBS]) -> [f32; ACT] {
        [0.0; ACT]
    }
}

/// Uniform random actions, seeded.
pub struct RandomPolicy(pub SplitMix64);

impl Policy for RandomPolicy {
    fn act(&mut self, _obs: &[f32; OBS]) -> [f32; ACT] {
        [
            self.0.uniform(-1.0, 1.0) as f32,
            self.0.uniform(-1.0, 1.0) as f32,
        ]
    }
}

/// Returns and final fingertip distances of an evaluation.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Evaluation {
    /// Dense return per episode.
    pub returns: Vec<f64>,
    /// Fingertip–target distance after each episode's last step (m).
    pub final_distances: Vec<f64>,
    /// Summary of `returns`.
    pub ret: Summary,
    /// Summary of `final_distances`.
    pub distance: Summary,
}

/// Runs `episodes` episodes of `cfg` (reward kind forced to dense) from starts fixed by
/// `seed`, so every evaluation with the same seed sees the same episodes: episodes
/// `0..episodes` of the evaluation stream of `seed`.
pub fn evaluate(
    policy: &mut dyn Policy,
    cfg: &EnvConfig,
    episodes: usize,
    seed: u64,
) -> Result<Evaluation> {
    evaluate_from(policy, cfg, 0, episodes, seed)
}

/// [`evaluate`] on episodes `first..first + episodes` of the evaluation stream of `seed`
/// (e.g. fresh episodes past the ones every periodic evaluation of a run sees).
pub fn evaluate_from(
    policy: &mut dyn Policy,
    cfg: &EnvConfig,
    first: usize,
    episodes: usize,
    seed: u64,
) -> Result<Evaluation> {
    let cfg = EnvConfig {
        kind: RewardKind::Dense,
        ..*cfg
    };
    let mut env = ReacherEnv::<f64>::new(cfg, seed).map_err(|e| anyhow!("eval env: {e}"))?;
    // A reset draws the next episode's start and nothing else, so skipping is exact.
    for _ in 0..first {
        env.reset();
    }
    let mut returns = Vec::with_capacity(episodes);
    let mut final_distances = Vec::with_capacity(episodes);
    for ep in 0..episodes {
        let mut obs = if ep == 0 {
            env.plant().observation()
        } else {
            env.reset()
        };
        let mut ret = 0.0;
        loop {
            let o32 = obs.map(|x| x as f32);
            let a = policy.act(&o32);
            let out = env
                .step(a.map(f64::from))
                .map_err(|e| anyhow!("eval episode {ep}: {e}"))?;
            ret += out.reward;
            obs = out.obs;
            if out.done {
                final_distances.push(out.distance);
                break;
            }
        }
        returns.push(ret);
    }
    Ok(Evaluation {
        ret: summarize(&returns),
        distance: summarize(&final_distances),
        returns,
        final_distances,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_policies_score_like_peers_md() {
        // peers.md (gymnasium Reacher-v5, 100 episodes): random −42.5 ± 4.0, zero −11.4 ± 3.9.
        let cfg = EnvConfig::default();
        let zero = evaluate(&mut ZeroPolicy, &cfg, 100, 7).unwrap();
        let rand = evaluate(&mut RandomPolicy(SplitMix64::new(1)), &cfg, 100, 7).unwrap();
        assert!((zero.ret.mean + 11.4).abs() < 1.5, "{:?}", zero.ret);
        assert!((rand.ret.mean + 42.5).abs() < 2.0, "{:?}", rand.ret);
        assert!(
            (zero.distance.mean - 0.23).abs() < 0.04,
            "{:?}",
            zero.distance
        );
        // Same seed, same episodes.
        let again = evaluate(&mut ZeroPolicy, &cfg, 100, 7).unwrap();
        assert_eq!(again.returns, zero.returns);
        // Episodes 40..100 of the stream are the tail of the 100.
        let tail = evaluate_from(&mut ZeroPolicy, &cfg, 40, 60, 7).unwrap();
        assert_eq!(tail.returns, zero.returns[40..]);
    }
}
