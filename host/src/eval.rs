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
use faultflow_core::reacher::PlantState;
use faultflow_core::{ACT, BatchEnv, OBS, ReacherParams, SplitMix64};

/// The default seed of the evaluation episodes, for every algorithm and every command that
/// evaluates (`train`, `adapt`, `eval`, the demo): one seed, so CFlowNets and the baselines
/// are scored on the same episodes.
pub const EVAL_SEED: u64 = 1000;

/// Anything that maps an observation to an action in `[-1, 1]²`.
pub trait Policy {
    /// The action for `obs` (the policy may keep state, e.g. a random generator).
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT];

    /// True when `act` depends on `obs` alone (no state, no randomness), so the order of
    /// calls does not matter and [`evaluate`] may step several episodes at once.
    fn stateless(&self) -> bool {
        false
    }

    /// True when the policy reads the arm it acts on ([`see_arm`](Self::see_arm)): a
    /// conditioned policy told its fault context by an oracle.
    fn wants_arm(&self) -> bool {
        false
    }

    /// The arm the next `act`'s action will move (called before every `act` when
    /// [`wants_arm`](Self::wants_arm); a ramping fault changes it from step to step).
    fn see_arm(&mut self, _arm: &ReacherParams) {}

    /// True when the policy reads the arm's sensors beside the observation
    /// ([`see_state`](Self::see_state)): joint angles as encoders give them, unwrapped.
    fn wants_state(&self) -> bool {
        false
    }

    /// The plant's state and fingertip before the next `act` (when
    /// [`wants_state`](Self::wants_state)).
    fn see_state(&mut self, _state: &PlantState<f64>, _tip: [f64; 2]) {}
}

/// Zero torque: the study's weakest reference point.
pub struct ZeroPolicy;

impl Policy for ZeroPolicy {
    fn act(&mut self, _obs: &[f32; OBS]) -> [f32; ACT] {
        [0.0; ACT]
    }

    fn stateless(&self) -> bool {
        true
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
    // Without a ramping fault the episodes are independent; a stateless policy cannot tell
    // their order, so they can run [`EVAL_LANES`] at a time on the batched plant.
    if policy.stateless()
        && !policy.wants_arm()
        && !policy.wants_state()
        && cfg.faults.settle_steps() == 0
    {
        return evaluate_batched(policy, env, episodes);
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
            if policy.wants_arm() {
                // The arm of the step about to run: `step` rebuilds a ramping fault's model
                // at the current step count first.
                let c = env.config();
                policy.see_arm(&c.faults.params_at(&c.base, env.steps_since_onset()));
            }
            if policy.wants_state() {
                policy.see_state(&env.plant().state(), env.plant().fingertip());
            }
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

/// Episodes [`evaluate`] steps together for a stateless policy.
pub const EVAL_LANES: usize = 8;

/// The episodes of `stream` (a fresh env at its first episode) `EVAL_LANES` at a time, each
/// lane a copy of the stream at that episode's start: bit-identical to the sequential loop.
fn evaluate_batched(
    policy: &mut dyn Policy,
    mut stream: ReacherEnv<f64>,
    episodes: usize,
) -> Result<Evaluation> {
    let len = stream.config().episode_len as usize;
    let mut returns = vec![0.0; episodes];
    let mut final_distances = vec![0.0; episodes];
    let mut chunk_start = 0;
    while chunk_start < episodes {
        let n = (episodes - chunk_start).min(EVAL_LANES);
        // Lane l: the stream at episode chunk_start + l (lanes past n idle on a copy).
        let mut lanes = Vec::with_capacity(EVAL_LANES);
        for l in 0..EVAL_LANES {
            if l < n && chunk_start + l > 0 {
                stream.reset();
            }
            let mut e = stream.clone();
            e.set_steps_since_onset(((chunk_start + l.min(n - 1)) * len) as u64);
            lanes.push(e);
        }
        let lanes: [ReacherEnv<f64>; EVAL_LANES] =
            lanes.try_into().map_err(|_| anyhow!("eval: lane count"))?;
        let mut batch = BatchEnv::from_envs(lanes);
        let mut active = [false; EVAL_LANES];
        active[..n].fill(true);
        let mut obs = batch.plant().observations();
        let mut failed: [Option<String>; EVAL_LANES] = Default::default();
        while active.iter().any(|&a| a) {
            let mut actions = [[0.0; ACT]; EVAL_LANES];
            for l in 0..n {
                if active[l] {
                    actions[l] = policy.act(&obs[l].map(|x| x as f32)).map(f64::from);
                }
            }
            let outs = batch.step_lanes(&actions, &active);
            for (l, out) in outs.into_iter().enumerate() {
                let Some(out) = out else { continue };
                let ep = chunk_start + l;
                match out {
                    Ok(o) => {
                        returns[ep] += o.reward;
                        obs[l] = o.obs;
                        if o.done {
                            final_distances[ep] = o.distance;
                            active[l] = false;
                        }
                    }
                    Err(e) => {
                        failed[l] = Some(format!("eval episode {ep}: {e}"));
                        active[l] = false;
                    }
                }
            }
        }
        // The sequential loop stops at the first episode that fails.
        if let Some(e) = failed.into_iter().flatten().next() {
            return Err(anyhow!(e));
        }
        chunk_start += n;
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

    /// A deterministic feedback policy that can claim to be stateless or not.
    struct Feedback {
        stateless: bool,
        nan_when: Option<f32>,
    }

    impl Policy for Feedback {
        fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
            // Push the fingertip toward the target, hard enough to hit the joint limits.
            let a = [
                (-40.0 * (obs[8] * obs[2] - obs[9] * obs[0])).clamp(-1.0, 1.0),
                (30.0 * obs[8] - 0.1 * obs[7]).clamp(-1.0, 1.0),
            ];
            match self.nan_when {
                Some(x) if obs[4] > x => [f32::NAN, 0.0],
                _ => a,
            }
        }

        fn stateless(&self) -> bool {
            self.stateless
        }
    }

    /// A policy that reads its arm is shown, before every action, the arm that action moves:
    /// a ramping fault's arm changes step by step, and is the settled one from the ramp's end.
    #[test]
    fn a_policy_that_reads_its_arm_sees_a_ramp() {
        struct Recorder(Vec<f64>);
        impl Policy for Recorder {
            fn act(&mut self, _obs: &[f32; OBS]) -> [f32; ACT] {
                [0.0; ACT]
            }
            fn stateless(&self) -> bool {
                true
            }
            fn wants_arm(&self) -> bool {
                true
            }
            fn see_arm(&mut self, arm: &ReacherParams) {
                self.0.push(arm.gear[0]);
            }
        }
        let cfg = EnvConfig {
            faults: faultflow_core::FaultSpec::parse("actuator~60").unwrap(),
            ..EnvConfig::default()
        };
        let mut r = Recorder(Vec::new());
        evaluate(&mut r, &cfg, 2, 3).unwrap();
        assert_eq!(r.0.len(), 100);
        // gear 200 → 100 over 60 steps: 200 at the first step, 100 from step 60 on.
        assert_eq!(r.0[0], 200.0);
        assert!((r.0[30] - 150.0).abs() < 1e-9, "{}", r.0[30]);
        assert!(r.0.windows(2).all(|w| w[1] <= w[0]));
        assert!(r.0[60..].iter().all(|&g| (g - 100.0).abs() < 1e-9));
    }

    /// The batched evaluation of a stateless policy gives the sequential loop's figures
    /// bit for bit (and its error), on faulted arms with joint-limit contact, reachable
    /// targets, a partial last batch and a skipped start.
    #[test]
    fn batched_evaluation_is_the_sequential_one() {
        let spec = |s: &str| faultflow_core::FaultSpec::parse(s).unwrap();
        for faults in [
            faultflow_core::FaultSpec::HEALTHY,
            spec("rom@1.2 + targets=reachable"),
            spec("rom@0.7 + damping@0.5 + actuator@0.3 + structural@0.5"),
        ] {
            let cfg = EnvConfig {
                faults,
                ..EnvConfig::default()
            };
            for (first, episodes) in [(0, 21), (5, 16), (3, 1)] {
                let mut seq = Feedback {
                    stateless: false,
                    nan_when: None,
                };
                let mut bat = Feedback {
                    stateless: true,
                    nan_when: None,
                };
                let a = evaluate_from(&mut seq, &cfg, first, episodes, 11).unwrap();
                let b = evaluate_from(&mut bat, &cfg, first, episodes, 11).unwrap();
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a.returns), bits(&b.returns));
                assert_eq!(bits(&a.final_distances), bits(&b.final_distances));
            }
        }
        // A policy that fails on some episodes: the same (first) failing episode is reported.
        let cfg = EnvConfig::default();
        let mut seq = Feedback {
            stateless: false,
            nan_when: Some(0.15),
        };
        let mut bat = Feedback {
            stateless: true,
            nan_when: Some(0.15),
        };
        let a = evaluate(&mut seq, &cfg, 30, 2).unwrap_err().to_string();
        let b = evaluate(&mut bat, &cfg, 30, 2).unwrap_err().to_string();
        assert_eq!(a, b);
        assert!(a.starts_with("eval episode"), "{a}");
    }
}
