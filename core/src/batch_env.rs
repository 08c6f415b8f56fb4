//! `N` Reacher envs stepped together on a [`BatchPlant`], each lane exactly the
//! [`ReacherEnv`] it was made from.
//!
//! Every lane keeps its own configuration (faults, rewards, episode length), reset stream,
//! step counts and errors. The physics is batched, and so is the common path of the episode
//! bookkeeping (counters, rewards, done): the batch holds every lane's counters as lane
//! arrays and hands them back to the lane's `ReacherEnv` only when that env is needed (a
//! reset, a fault injected, a ramping fault's new model, [`BatchEnv::env`]). A lane's outcome
//! is bit for bit what its own `ReacherEnv` would return for the same calls, so code can
//! batch episodes without moving a single figure.

// Lane loops index several arrays by the same lane on purpose: that is what vectorises.
#![allow(clippy::needless_range_loop)]

use crate::env::{
    Counters, EnvConfig, EnvError, Observation, ReacherEnv, RewardConvention, RewardKind,
    StepOutcome, step_rewards,
};
use crate::fault::FaultSpec;
use crate::reacher::{ACT, BatchPlant, OBS};

/// `N` envs (f64) whose plants step together.
#[derive(Clone, Debug)]
pub struct BatchEnv<const N: usize> {
    /// Each lane's env: configuration and reset stream. Their plants' states and their
    /// counters are stale while the batch holds them; [`Self::env`] hands out a synchronised
    /// copy.
    envs: [ReacherEnv<f64>; N],
    plant: BatchPlant<N>,
    lanes: LaneCounters<N>,
}

/// Every lane's episode counters and the configuration the common step path reads.
#[derive(Clone, Debug)]
struct LaneCounters<const N: usize> {
    t: [u32; N],
    since_onset: [u64; N],
    prev_distance: [f64; N],
    episode_len: [u32; N],
    /// The faults' ramp length ([`FaultSpec::settle_steps`]), 0 when nothing ramps.
    settle: [u64; N],
    convention: [RewardConvention; N],
    kind: [RewardKind; N],
}

impl<const N: usize> LaneCounters<N> {
    fn pull(&mut self, l: usize, e: &ReacherEnv<f64>) {
        let c = e.counters();
        self.t[l] = c.t;
        self.since_onset[l] = c.since_onset;
        self.prev_distance[l] = c.prev_distance;
        let cfg = e.config();
        self.episode_len[l] = cfg.episode_len;
        self.settle[l] = cfg.faults.settle_steps();
        self.convention[l] = cfg.convention;
        self.kind[l] = cfg.kind;
    }

    fn counters(&self, l: usize) -> Counters<f64> {
        Counters {
            t: self.t[l],
            since_onset: self.since_onset[l],
            prev_distance: self.prev_distance[l],
        }
    }
}

/// One lane's step: `None` for a lane that was not stepped.
pub type LaneOutcome = Option<Result<StepOutcome<f64>, EnvError>>;

/// Every lane's step as lane arrays ([`BatchEnv::step_into`]); lane `l` of it is
/// [`Self::lane`]. Fields of lanes that were not stepped or failed are unspecified.
#[derive(Clone, Debug)]
pub struct BatchOutcome<const N: usize> {
    /// `None` for a lane not stepped, else whether its step was taken.
    pub result: [Option<Result<(), EnvError>>; N],
    /// Observations after the step.
    pub obs: [Observation<f64>; N],
    /// Rewards of each lane's kind and convention.
    pub reward: [f64; N],
    /// True on a lane's episode's last step.
    pub done: [bool; N],
    /// `−distance` under each lane's convention.
    pub reward_dist: [f64; N],
    /// `−(a0² + a1²)` of the actions as given.
    pub reward_ctrl: [f64; N],
    /// Fingertip-target distances after the step.
    pub distance: [f64; N],
}

impl<const N: usize> Default for BatchOutcome<N> {
    fn default() -> Self {
        Self {
            result: [None; N],
            obs: [[0.0; OBS]; N],
            reward: [0.0; N],
            done: [false; N],
            reward_dist: [0.0; N],
            reward_ctrl: [0.0; N],
            distance: [0.0; N],
        }
    }
}

impl<const N: usize> BatchOutcome<N> {
    /// Lane `lane`'s outcome as [`ReacherEnv::step`] returns it; `None` past `N` or for a
    /// lane that was not stepped.
    pub fn lane(&self, lane: usize) -> LaneOutcome {
        (*self.result.get(lane)?).map(|r| {
            r.map(|()| StepOutcome {
                obs: self.obs[lane],
                reward: self.reward[lane],
                done: self.done[lane],
                reward_dist: self.reward_dist[lane],
                reward_ctrl: self.reward_ctrl[lane],
                distance: self.distance[lane],
            })
        })
    }
}

impl<const N: usize> BatchEnv<N> {
    /// `N` new envs, lane `l` as `ReacherEnv::new(cfgs[l], seeds[l])`.
    pub fn new(cfgs: &[EnvConfig; N], seeds: &[u64; N]) -> Result<Self, EnvError> {
        let mut envs: [Option<ReacherEnv<f64>>; N] = [const { None }; N];
        for (l, e) in envs.iter_mut().enumerate() {
            *e = Some(ReacherEnv::new(cfgs[l], seeds[l])?);
        }
        Ok(Self::from_envs(
            envs.map(|e| e.expect("every lane was made above")),
        ))
    }

    /// A batch whose lanes continue these envs exactly where they are.
    pub fn from_envs(envs: [ReacherEnv<f64>; N]) -> Self {
        let plants = core::array::from_fn(|l| envs[l].plant().clone());
        let mut lanes = LaneCounters {
            t: [0; N],
            since_onset: [0; N],
            prev_distance: [0.0; N],
            episode_len: [0; N],
            settle: [0; N],
            convention: [RewardConvention::default(); N],
            kind: [RewardKind::default(); N],
        };
        for (l, e) in envs.iter().enumerate() {
            lanes.pull(l, e);
        }
        Self {
            plant: BatchPlant::from_plants(&plants),
            envs,
            lanes,
        }
    }

    /// Lane `lane` as a standalone env, in the state the batch has it; `None` past `N`.
    pub fn env(&self, lane: usize) -> Option<ReacherEnv<f64>> {
        let mut e = self.envs.get(lane)?.clone();
        *e.plant_mut() = self.plant.lane(lane)?;
        e.set_counters(self.lanes.counters(lane));
        Some(e)
    }

    /// The batched plant (every lane's state and model).
    pub fn plant(&self) -> &BatchPlant<N> {
        &self.plant
    }

    /// Lane `lane`'s configuration; `None` past `N`.
    pub fn config(&self, lane: usize) -> Option<&EnvConfig> {
        self.envs.get(lane).map(|e| e.config())
    }

    /// Lane `lane`'s current observation ([`crate::reacher::Plant::observation`]).
    pub fn observation(&self, lane: usize) -> Option<Observation<f64>> {
        Some(self.plant.lane(lane)?.observation())
    }

    /// Runs `f` on lane `lane`'s env with the batch's counters, then takes its counters
    /// (and configuration) and plant back; `None` past `N`.
    fn with_env<T>(&mut self, lane: usize, f: impl FnOnce(&mut ReacherEnv<f64>) -> T) -> Option<T> {
        let e = self.envs.get_mut(lane)?;
        e.set_counters(self.lanes.counters(lane));
        let out = f(e);
        self.lanes.pull(lane, &self.envs[lane]);
        Some(out)
    }

    /// [`ReacherEnv::reset`] of lane `lane`; `None` past `N`.
    pub fn reset(&mut self, lane: usize) -> Option<Observation<f64>> {
        let obs = self.with_env(lane, |e| e.reset())?;
        self.plant.set_lane(lane, self.envs[lane].plant())?;
        Some(obs)
    }

    /// [`ReacherEnv::reset_with_seed`] of lane `lane`; `None` past `N`.
    pub fn reset_with_seed(&mut self, lane: usize, seed: u64) -> Option<Observation<f64>> {
        let obs = self.with_env(lane, |e| e.reset_with_seed(seed))?;
        self.plant.set_lane(lane, self.envs[lane].plant())?;
        Some(obs)
    }

    /// [`ReacherEnv::inject`] in lane `lane`; `None` past `N`.
    pub fn inject(&mut self, lane: usize, faults: FaultSpec) -> Option<Result<(), EnvError>> {
        let r = self.with_env(lane, |e| e.inject(faults))?;
        self.plant
            .set_model(lane, *self.envs[lane].plant().model())?;
        Some(r)
    }

    /// [`ReacherEnv::step`] of every lane with its action.
    pub fn step(&mut self, actions: &[[f64; ACT]; N]) -> [Result<StepOutcome<f64>, EnvError>; N] {
        self.step_lanes(actions, &[true; N])
            .map(|o| o.unwrap_or(Err(EnvError::EpisodeOver)))
    }

    /// [`ReacherEnv::step`] of the lanes marked `active` (the others are untouched, `None`).
    pub fn step_lanes(
        &mut self,
        actions: &[[f64; ACT]; N],
        active: &[bool; N],
    ) -> [LaneOutcome; N] {
        let mut out = BatchOutcome::default();
        self.step_into(actions, active, &mut out);
        core::array::from_fn(|l| out.lane(l))
    }

    /// [`Self::step_lanes`] written into `out` as lane arrays (no per-lane outcome built).
    pub fn step_into(
        &mut self,
        actions: &[[f64; ACT]; N],
        active: &[bool; N],
        out: &mut BatchOutcome<N>,
    ) {
        // ReacherEnv::begin_step: past the episode's end, or a ramping fault's new model.
        let c = &self.lanes;
        let mut run = [false; N];
        let mut ramping = false;
        for l in 0..N {
            let over = c.t[l] >= c.episode_len[l];
            let ramp = c.settle[l] > 0 && c.since_onset[l] <= c.settle[l];
            out.result[l] = if !active[l] {
                None
            } else if over {
                Some(Err(EnvError::EpisodeOver))
            } else {
                Some(Ok(()))
            };
            run[l] = active[l] & !over;
            ramping |= run[l] & ramp;
        }
        if ramping {
            for l in 0..N {
                let c = &self.lanes;
                if run[l] && c.settle[l] > 0 && c.since_onset[l] <= c.settle[l] {
                    self.envs[l].set_counters(c.counters(l));
                    let r = self.envs[l].begin_step();
                    if r.is_ok() {
                        let _ = self.plant.set_model(l, *self.envs[l].plant().model());
                    }
                    if let Err(e) = r {
                        out.result[l] = Some(Err(e));
                        run[l] = false;
                    }
                }
            }
        }
        let stepped = self.plant.step_lanes(actions, &run);
        out.distance = self.plant.distances();
        self.plant.observations_into(&mut out.obs);
        // ReacherEnv::finish_step of the lanes that stepped, as lane arrays.
        let c = &mut self.lanes;
        for l in 0..N {
            let ok = run[l] & stepped[l].is_ok();
            if run[l]
                && let Err(e) = stepped[l]
            {
                out.result[l] = Some(Err(e.into()));
            }
            let distance = out.distance[l];
            let t = c.t[l] + u32::from(ok);
            let done = t >= c.episode_len[l];
            let (reward, reward_dist, reward_ctrl) = step_rewards(
                c.convention[l],
                c.kind[l],
                c.prev_distance[l],
                distance,
                actions[l],
                done,
            );
            out.reward[l] = reward;
            out.done[l] = done;
            out.reward_dist[l] = reward_dist;
            out.reward_ctrl[l] = reward_ctrl;
            c.t[l] = t;
            c.since_onset[l] = c.since_onset[l].saturating_add(u64::from(ok));
            c.prev_distance[l] = if ok { distance } else { c.prev_distance[l] };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{RewardConvention, RewardKind};
    use crate::fault::FaultKind;
    use crate::rng::SplitMix64;

    const N: usize = 8;

    fn configs() -> [EnvConfig; N] {
        let spec = |s: &str| FaultSpec::parse(s).unwrap();
        let d = EnvConfig::default();
        [
            d,
            EnvConfig {
                faults: FaultSpec::preset(FaultKind::ReducedRange),
                ..d
            },
            EnvConfig {
                faults: spec("damping~120"),
                kind: RewardKind::Sparse,
                ..d
            },
            EnvConfig {
                faults: FaultSpec::preset(FaultKind::ActuatorDamage),
                convention: RewardConvention::V5,
                ..d
            },
            EnvConfig {
                faults: FaultSpec::preset(FaultKind::StructuralDamage),
                episode_len: 17,
                ..d
            },
            EnvConfig {
                faults: spec("rom@1.3 + targets=reachable"),
                ..d
            },
            EnvConfig {
                faults: spec("rom@0.7 + damping@0.5 + actuator~60 + structural@0.5"),
                ..d
            },
            EnvConfig {
                faults: spec("frame_skip=3"),
                ..d
            },
        ]
    }

    fn same(a: &StepOutcome<f64>, b: &StepOutcome<f64>) -> bool {
        let bits = |o: &StepOutcome<f64>| {
            let mut v = [0u64; 14];
            for (i, x) in o.obs.iter().enumerate() {
                v[i] = x.to_bits();
            }
            v[10] = o.reward.to_bits();
            v[11] = o.reward_dist.to_bits();
            v[12] = o.reward_ctrl.to_bits();
            v[13] = o.distance.to_bits();
            v
        };
        a.done == b.done && bits(a) == bits(b)
    }

    /// Every lane against its own `ReacherEnv` through thousands of steps: per-lane faults
    /// (ramping, joint-limit contact, reachable targets, another frame_skip), rewards of
    /// each kind and convention, resets, steps past the episode's end, NaN actions,
    /// reseeds and injected faults. Every outcome and state must be bit-identical.
    #[test]
    fn lanes_match_single_envs_bit_for_bit() {
        let cfgs = configs();
        let seeds: [u64; N] = core::array::from_fn(|l| 100 + l as u64);
        let mut batch = BatchEnv::<N>::new(&cfgs, &seeds).unwrap();
        let mut single: [ReacherEnv<f64>; N] =
            core::array::from_fn(|l| ReacherEnv::new(cfgs[l], seeds[l]).unwrap());
        let mut rng = SplitMix64::new(9);
        let (mut errors, mut dones, mut skipped) = (0, 0, 0);
        for step in 0..3000 {
            let actions: [[f64; ACT]; N] = core::array::from_fn(|_| {
                let u = rng.uniform(0.0, 1.0);
                let mut a = [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5)];
                if u < 0.01 {
                    a[1] = f64::NAN;
                }
                a
            });
            // Every fifth step through step_lanes with some lanes left out.
            let got: [LaneOutcome; N] = if step % 5 == 0 {
                let active = core::array::from_fn(|_| rng.uniform(0.0, 1.0) < 0.7);
                batch.step_lanes(&actions, &active)
            } else {
                batch.step(&actions).map(Some)
            };
            for l in 0..N {
                let Some(got) = got[l] else {
                    skipped += 1;
                    continue;
                };
                let want = single[l].step(actions[l]);
                match (&got, &want) {
                    (Ok(g), Ok(w)) => assert!(same(g, w), "step {step} lane {l}"),
                    (g, w) => assert_eq!(g, w, "step {step} lane {l}"),
                }
                errors += usize::from(want.is_err());
                let done = want.map_or(true, |o| o.done);
                dones += usize::from(done);
                // Mostly reset at the end; sometimes step on into EpisodeOver first.
                if done && rng.uniform(0.0, 1.0) < 0.8 {
                    let (a, b) = (batch.reset(l).unwrap(), single[l].reset());
                    assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
                }
                let e = batch.env(l).unwrap();
                assert_eq!(e.plant().state(), single[l].plant().state());
                assert_eq!(e.plant().fingertip(), single[l].plant().fingertip());
                assert_eq!(e.episode_step(), single[l].episode_step());
                assert_eq!(e.steps_since_onset(), single[l].steps_since_onset());
            }
            if step % 500 == 250 {
                let l = (step / 500) % N;
                let f = FaultSpec::preset(FaultKind::IncreasedDamping);
                assert_eq!(batch.inject(l, f), Some(single[l].inject(f)));
                let (a, b) = (
                    batch.reset_with_seed(l, 7).unwrap(),
                    single[l].reset_with_seed(7),
                );
                assert_eq!(a, b);
            }
        }
        assert!(errors > 300 && dones > 300, "{errors} {dones}");
        assert!(skipped > 500, "{skipped}");
        assert!(batch.env(N).is_none() && batch.reset(N).is_none());
        assert!(batch.inject(N, FaultSpec::HEALTHY).is_none());
        assert!(BatchOutcome::<N>::default().lane(N).is_none());
    }
}
