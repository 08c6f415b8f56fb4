//! The Reacher task around the plant: gymnasium's reset distribution, 50-step episodes,
//! dense and sparse rewards, and faults that can be injected (and can develop) mid-run.

use crate::fault::{FaultSpec, Targets};
use crate::reacher::{
    ACT, OBS, ParamError, Plant, PlantError, PlantState, ReacherModel, ReacherParams, reach,
};
use crate::real::Real;
use crate::rng::SplitMix64;
use core::fmt;

/// gymnasium `Reacher-v5` observation ([`OBS`] values, see [`Plant::observation`]).
pub type Observation<R> = [R; OBS];

/// Steps per episode by default (gymnasium's Reacher time limit, the study's).
pub const EPISODE_LEN: usize = 50;

/// Radius of the disc gymnasium draws targets from (m).
pub const TARGET_DISC: f64 = 0.2;

/// With `targets=reachable`, arms reaching less of gymnasium's draw than this are refused
/// (redrawing would take too long and the task would be another one).
pub const MIN_REACHABLE: f64 = 0.01;

/// Redraws per reset before an unreachable target is kept (only while a ramp passes an
/// arm below [`MIN_REACHABLE`]; at 1 % reachable, all fail with probability 1e-18).
pub const MAX_REDRAWS: u32 = 4096;

/// Which fingertip positions `reward_dist` is computed from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum RewardConvention {
    /// gym `Reacher-v2` (the study): the distance *before* the step.
    #[default]
    V2Prestep,
    /// gymnasium `Reacher-v5`: the distance *after* the step.
    V5,
}

/// Dense (every step) or sparse (terminal only) reward.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum RewardKind {
    /// `reward_dist + reward_ctrl` on every step (the study's evaluation metric).
    #[default]
    Dense,
    /// 0 on every step but the last, which gets `reward_dist` (what CFlowNets train on).
    Sparse,
}

/// Everything that defines an env apart from its seed.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct EnvConfig {
    /// The arm before any fault.
    pub base: ReacherParams,
    /// Faults in effect from the env's creation (or the last [`ReacherEnv::inject`]).
    pub faults: FaultSpec,
    /// Reward convention.
    pub convention: RewardConvention,
    /// Reward kind.
    pub kind: RewardKind,
    /// Steps per episode (50 in the study).
    pub episode_len: u32,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            base: ReacherParams::HEALTHY,
            faults: FaultSpec::HEALTHY,
            convention: RewardConvention::V2Prestep,
            kind: RewardKind::Dense,
            episode_len: EPISODE_LEN as u32,
        }
    }
}

/// What one step returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome<R> {
    /// Observation after the step.
    pub obs: Observation<R>,
    /// The reward of the configured kind and convention.
    pub reward: R,
    /// True on the episode's last step.
    pub done: bool,
    /// `−distance` under the configured convention.
    pub reward_dist: R,
    /// `−(a0² + a1²)` of the action as given.
    pub reward_ctrl: R,
    /// Fingertip-target distance after the step.
    pub distance: R,
}

/// Why the env refused a call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum EnvError {
    /// The plant refused (e.g. a NaN action).
    Plant(PlantError),
    /// The (faulted) parameters are not simulable.
    Params(ParamError),
    /// The episode ended; call `reset`.
    EpisodeOver,
    /// `targets=reachable` on an arm that reaches less than [`MIN_REACHABLE`] of the targets.
    Unreachable,
}

impl fmt::Display for EnvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Plant(e) => write!(f, "{e}"),
            Self::Params(e) => write!(f, "{e}"),
            Self::EpisodeOver => f.write_str("episode is over; call reset"),
            Self::Unreachable => write!(
                f,
                "targets=reachable: this arm reaches less than {} % of gymnasium's targets",
                MIN_REACHABLE * 100.0
            ),
        }
    }
}

impl core::error::Error for EnvError {}

impl From<PlantError> for EnvError {
    fn from(e: PlantError) -> Self {
        Self::Plant(e)
    }
}

impl From<ParamError> for EnvError {
    fn from(e: ParamError) -> Self {
        Self::Params(e)
    }
}

/// A step's `(reward, reward_dist, reward_ctrl)` under `convention` and `kind`, the fingertip
/// having moved from `prev_distance` to `distance` under `action`; `done` on the episode's
/// last step. The one formula of [`ReacherEnv`] and of a batch's lanes
/// ([`crate::batch_env`]).
#[inline(always)]
pub(crate) fn step_rewards<R: Real>(
    convention: RewardConvention,
    kind: RewardKind,
    prev_distance: R,
    distance: R,
    action: [R; ACT],
    done: bool,
) -> (R, R, R) {
    let reward_dist = -match convention {
        RewardConvention::V2Prestep => prev_distance,
        RewardConvention::V5 => distance,
    };
    let reward_ctrl = -(action[0] * action[0] + action[1] * action[1]);
    let reward = match kind {
        RewardKind::Dense => reward_dist + reward_ctrl,
        RewardKind::Sparse if done => reward_dist,
        RewardKind::Sparse => R::ZERO,
    };
    (reward, reward_dist, reward_ctrl)
}

/// The state of an env's episode bookkeeping: steps in the episode, steps since the
/// faults' onset, and the distance before the step (the V2 reward's).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Counters<R> {
    pub(crate) t: u32,
    pub(crate) since_onset: u64,
    pub(crate) prev_distance: R,
}

/// The Reacher task.
#[derive(Clone, Debug)]
pub struct ReacherEnv<R> {
    cfg: EnvConfig,
    plant: Plant<R>,
    rng: SplitMix64,
    t: u32,
    since_onset: u64,
    prev_distance: R,
}

impl<R: Real> ReacherEnv<R> {
    /// A new env, already reset from `seed`.
    pub fn new(cfg: EnvConfig, seed: u64) -> Result<Self, EnvError> {
        let model = ReacherModel::new(&cfg.faults.params_at(&cfg.base, 0))?;
        Self::check_reach(&cfg.base, &cfg.faults)?;
        let plant = Plant::new(model, PlantState::default())?;
        let mut env = Self {
            cfg,
            plant,
            rng: SplitMix64::new(seed),
            t: 0,
            since_onset: 0,
            prev_distance: R::ZERO,
        };
        env.reset();
        Ok(env)
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The plant (state, model, positions).
    pub fn plant(&self) -> &Plant<R> {
        &self.plant
    }

    /// Steps taken in the current episode.
    pub fn episode_step(&self) -> u32 {
        self.t
    }

    /// Env steps since the current faults' onset.
    pub fn steps_since_onset(&self) -> u64 {
        self.since_onset
    }

    /// Sets the step count since the faults' onset (to resume a saved run mid-ramp).
    pub fn set_steps_since_onset(&mut self, steps: u64) {
        self.since_onset = steps;
    }

    /// Replaces the faults from now on (onset now); the episode continues.
    pub fn inject(&mut self, faults: FaultSpec) -> Result<(), EnvError> {
        let model = ReacherModel::new(&faults.params_at(&self.cfg.base, 0))?;
        Self::check_reach(&self.cfg.base, &faults)?;
        self.cfg.faults = faults;
        self.since_onset = 0;
        self.plant.set_model(model);
        Ok(())
    }

    /// Refuses `targets=reachable` on arms that reach too little, at onset or once settled.
    fn check_reach(base: &ReacherParams, faults: &FaultSpec) -> Result<(), EnvError> {
        if faults.targets() == Targets::Reachable {
            for at in [0, faults.settle_steps()] {
                let p = faults.params_at(base, at);
                if reach::fraction_in_disc(&p, TARGET_DISC) < MIN_REACHABLE {
                    return Err(EnvError::Unreachable);
                }
            }
        }
        Ok(())
    }

    /// Starts a new episode from gymnasium's reset distribution: joint angles U(−0.1, 0.1),
    /// target uniform in the disc of radius 0.2 (by rejection), joint velocities
    /// U(−0.005, 0.005). With `targets=reachable`, targets the arm as it is now cannot reach
    /// are redrawn (see [`reach`]).
    pub fn reset(&mut self) -> Observation<R> {
        let reachable_only = self.cfg.faults.targets() == Targets::Reachable;
        let arm = &self.plant.model().params;
        let r = &mut self.rng;
        let q0 = r.uniform(-0.1, 0.1);
        let q1 = r.uniform(-0.1, 0.1);
        let mut redraws = 0;
        let target = loop {
            let t = [
                r.uniform(-TARGET_DISC, TARGET_DISC),
                r.uniform(-TARGET_DISC, TARGET_DISC),
            ];
            if libm::hypot(t[0], t[1]) < TARGET_DISC {
                if !reachable_only || redraws >= MAX_REDRAWS || reach::reachable(arm, t) {
                    break t;
                }
                redraws += 1;
            }
        };
        let v = [r.uniform(-0.005, 0.005), r.uniform(-0.005, 0.005)];
        let f = R::from_f64;
        let state = PlantState {
            qpos: [f(q0), f(q1), f(target[0]), f(target[1])],
            qvel: [f(v[0]), f(v[1]), R::ZERO, R::ZERO],
        };
        // Finite by construction, so this cannot fail.
        let _ = self.plant.set_state(state);
        self.start_episode()
    }

    /// Reseeds the reset distribution and resets.
    pub fn reset_with_seed(&mut self, seed: u64) -> Observation<R> {
        self.rng = SplitMix64::new(seed);
        self.reset()
    }

    /// Starts an episode from a given state (for replays of recorded data).
    pub fn reset_to(&mut self, state: PlantState<R>) -> Result<Observation<R>, EnvError> {
        self.plant.set_state(state)?;
        Ok(self.start_episode())
    }

    fn start_episode(&mut self) -> Observation<R> {
        self.t = 0;
        self.prev_distance = self.plant.distance();
        self.plant.observation()
    }

    /// Applies `action` for one env step (20 ms).
    pub fn step(&mut self, action: [R; ACT]) -> Result<StepOutcome<R>, EnvError> {
        self.begin_step()?;
        self.plant.step(action)?;
        let distance = self.plant.distance();
        Ok(self.finish_step(action, distance, self.plant.observation()))
    }

    /// What a step does before the plant moves: refuses a step past the episode's end and
    /// rebuilds the model of a ramping fault. True when the model was replaced.
    pub(crate) fn begin_step(&mut self) -> Result<bool, EnvError> {
        if self.t >= self.cfg.episode_len {
            return Err(EnvError::EpisodeOver);
        }
        // Ramping faults: rebuild the model until (and including) the step they settle.
        let settle = self.cfg.faults.settle_steps();
        if settle > 0 && self.since_onset <= settle {
            let p = self.cfg.faults.params_at(&self.cfg.base, self.since_onset);
            self.plant.set_model(ReacherModel::new(&p)?);
            return Ok(true);
        }
        Ok(false)
    }

    /// What a step does after the plant moved to `distance` and `obs`: counts and rewards.
    pub(crate) fn finish_step(
        &mut self,
        action: [R; ACT],
        distance: R,
        obs: Observation<R>,
    ) -> StepOutcome<R> {
        self.t += 1;
        self.since_onset = self.since_onset.saturating_add(1);
        let done = self.t >= self.cfg.episode_len;
        let (reward, reward_dist, reward_ctrl) = step_rewards(
            self.cfg.convention,
            self.cfg.kind,
            self.prev_distance,
            distance,
            action,
            done,
        );
        self.prev_distance = distance;
        StepOutcome {
            obs,
            reward,
            done,
            reward_dist,
            reward_ctrl,
            distance,
        }
    }

    /// The plant, to be replaced by a batch lane's copy (see [`crate::batch_env`]).
    pub(crate) fn plant_mut(&mut self) -> &mut Plant<R> {
        &mut self.plant
    }

    /// The episode counters a batch keeps per lane while it steps (see [`crate::batch_env`]).
    pub(crate) fn counters(&self) -> Counters<R> {
        Counters {
            t: self.t,
            since_onset: self.since_onset,
            prev_distance: self.prev_distance,
        }
    }

    /// Puts back counters a batch stepped on.
    pub(crate) fn set_counters(&mut self, c: Counters<R>) {
        self.t = c.t;
        self.since_onset = c.since_onset;
        self.prev_distance = c.prev_distance;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault::FaultKind;

    #[test]
    fn reset_distribution_and_determinism() {
        let mut a = ReacherEnv::<f64>::new(EnvConfig::default(), 5).unwrap();
        let mut b = ReacherEnv::<f64>::new(EnvConfig::default(), 5).unwrap();
        for _ in 0..200 {
            let (oa, ob) = (a.reset(), b.reset());
            assert_eq!(oa, ob);
            let s = a.plant().state();
            assert!(s.qpos[0].abs() <= 0.1 && s.qpos[1].abs() <= 0.1);
            assert!(libm::hypot(s.qpos[2], s.qpos[3]) < 0.2);
            assert!(s.qvel[0].abs() <= 0.005 && s.qvel[1].abs() <= 0.005);
        }
    }

    #[test]
    fn episode_rewards() {
        let cfg = EnvConfig {
            kind: RewardKind::Sparse,
            ..EnvConfig::default()
        };
        let mut e = ReacherEnv::<f64>::new(cfg, 1).unwrap();
        for t in 1..=50 {
            let o = e.step([0.1, -0.2]).unwrap();
            assert_eq!(o.done, t == 50);
            if t < 50 {
                assert_eq!(o.reward, 0.0);
            } else {
                assert!(o.reward < 0.0 && o.reward == o.reward_dist);
            }
            assert!((o.reward_ctrl + 0.05).abs() < 1e-15);
        }
        assert_eq!(e.step([0.0, 0.0]), Err(EnvError::EpisodeOver));
        e.reset();
        assert!(e.step([f64::NAN, 0.0]).is_err());
    }

    #[test]
    fn v2_reward_lags_v5_by_one_step() {
        let mk = |convention| {
            let cfg = EnvConfig {
                convention,
                ..EnvConfig::default()
            };
            ReacherEnv::<f64>::new(cfg, 2).unwrap()
        };
        let (mut v2, mut v5) = (mk(RewardConvention::V2Prestep), mk(RewardConvention::V5));
        let mut last_v5 = -v5.plant().distance();
        for k in 0..50 {
            let a = [0.5 * (k as f64 * 0.3).sin(), 0.2];
            let (o2, o5) = (v2.step(a).unwrap(), v5.step(a).unwrap());
            assert_eq!(o2.reward_dist, last_v5);
            last_v5 = o5.reward_dist;
        }
    }

    #[test]
    fn progressive_fault_ramps_the_model() {
        let faults = FaultSpec::parse("actuator~100").unwrap();
        let cfg = EnvConfig {
            faults,
            ..EnvConfig::default()
        };
        let mut e = ReacherEnv::<f64>::new(cfg, 3).unwrap();
        for _ in 0..50 {
            e.step([0.0, 0.0]).unwrap();
        }
        assert!((e.plant().model().gear[0] - 200.0 * (1.0 - 0.5 * 49.0 / 100.0)).abs() < 1e-9);
        e.reset();
        for _ in 0..50 {
            e.step([0.0, 0.0]).unwrap();
        }
        // Last model of the second episode: onset + 99 steps.
        assert!((e.plant().model().gear[1] - 200.0 * (1.0 - 0.5 * 99.0 / 100.0)).abs() < 1e-9);
        e.reset();
        e.step([0.0, 0.0]).unwrap();
        assert_eq!(e.plant().model().gear, [100.0, 100.0]);
        e.inject(FaultSpec::preset(FaultKind::IncreasedDamping))
            .unwrap();
        assert_eq!(e.plant().model().damping, [1.0, 5.0]);
        assert_eq!(e.plant().model().gear, [200.0, 200.0]);
    }
}
