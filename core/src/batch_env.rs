//! `N` Reacher envs stepped together on a [`BatchPlant`], each lane exactly the
//! [`ReacherEnv`] it was made from.
//!
//! Every lane keeps its own configuration (faults, rewards, episode length), reset stream,
//! step counts and errors; only the physics is batched. A lane's outcome is bit for bit what
//! its own `ReacherEnv` would return for the same calls, so code can batch episodes without
//! moving a single figure.

use crate::env::{EnvConfig, EnvError, Observation, ReacherEnv, StepOutcome};
use crate::fault::FaultSpec;
use crate::reacher::{ACT, BatchPlant};

/// `N` envs (f64) whose plants step together.
#[derive(Clone, Debug)]
pub struct BatchEnv<const N: usize> {
    /// Each lane's env: configuration, reset stream and counters. Their plants are stale
    /// while the batch holds the state; [`Self::env`] hands out a synchronised copy.
    envs: [ReacherEnv<f64>; N],
    plant: BatchPlant<N>,
}

/// One lane's step: `None` for a lane that was not stepped.
pub type LaneOutcome = Option<Result<StepOutcome<f64>, EnvError>>;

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
        Self {
            plant: BatchPlant::from_plants(&plants),
            envs,
        }
    }

    /// Lane `lane` as a standalone env, in the state the batch has it; `None` past `N`.
    pub fn env(&self, lane: usize) -> Option<ReacherEnv<f64>> {
        let mut e = self.envs.get(lane)?.clone();
        *e.plant_mut() = self.plant.lane(lane)?;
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

    /// [`ReacherEnv::reset`] of lane `lane`; `None` past `N`.
    pub fn reset(&mut self, lane: usize) -> Option<Observation<f64>> {
        let obs = self.envs.get_mut(lane)?.reset();
        self.plant.set_lane(lane, self.envs[lane].plant())?;
        Some(obs)
    }

    /// [`ReacherEnv::reset_with_seed`] of lane `lane`; `None` past `N`.
    pub fn reset_with_seed(&mut self, lane: usize, seed: u64) -> Option<Observation<f64>> {
        let obs = self.envs.get_mut(lane)?.reset_with_seed(seed);
        self.plant.set_lane(lane, self.envs[lane].plant())?;
        Some(obs)
    }

    /// [`ReacherEnv::inject`] in lane `lane`; `None` past `N`.
    pub fn inject(&mut self, lane: usize, faults: FaultSpec) -> Option<Result<(), EnvError>> {
        let r = self.envs.get_mut(lane)?.inject(faults);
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
        let mut begun: [Result<(), EnvError>; N] = [Ok(()); N];
        let mut run = [false; N];
        for l in 0..N {
            if !active[l] {
                continue;
            }
            begun[l] = match self.envs[l].begin_step() {
                Ok(true) => {
                    // A ramping fault's new model for this step.
                    let _ = self.plant.set_model(l, *self.envs[l].plant().model());
                    Ok(())
                }
                Ok(false) => Ok(()),
                Err(e) => Err(e),
            };
            run[l] = begun[l].is_ok();
        }
        let stepped = self.plant.step_lanes(actions, &run);
        let distance = self.plant.distances();
        let obs = self.plant.observations();
        core::array::from_fn(|l| {
            active[l].then(|| {
                begun[l]?;
                stepped[l]?;
                Ok(self.envs[l].finish_step(actions[l], distance[l], obs[l]))
            })
        })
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
        let (mut errors, mut dones) = (0, 0);
        for step in 0..3000 {
            let actions: [[f64; ACT]; N] = core::array::from_fn(|_| {
                let u = rng.uniform(0.0, 1.0);
                let mut a = [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5)];
                if u < 0.01 {
                    a[1] = f64::NAN;
                }
                a
            });
            let got = batch.step(&actions);
            for l in 0..N {
                let want = single[l].step(actions[l]);
                match (&got[l], &want) {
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
        assert!(batch.env(N).is_none() && batch.reset(N).is_none());
    }
}
