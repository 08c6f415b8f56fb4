//! Planning with the identified plant: model-predictive control on the core's own arm model.
//!
//! The identifier ([`crate::identify`]) keeps a model of the arm under `ĉ`; this module rolls
//! that model forward to choose the command. Each tick, [`Planner::plan`] scores
//! [`PlanConfig::samples`] command sequences of [`PlanConfig::horizon`] steps by the episode's
//! own cost (fingertip distance after every step plus `|u|²`, the dense reward's terms) and
//! moves its plan to their cost-weighted mean (MPPI: Williams et al. 2017). The sequences are
//! the plan kept from the last tick (shifted by one step), the policy's proposal held for the
//! whole horizon, the plan with the proposal as its first command, and the plan perturbed by
//! seeded uniform noise. So the flow network proposes and the plant disposes: with a good
//! proposal and an exact model the plan is at least as good as the proposal on the model.
//!
//! Why these choices: the Reacher's cost is smooth and its horizon short, so a few dozen
//! rollouts warm-started across ticks refine the plan where a fresh search each tick would
//! need hundreds; the cost is what the episode scores, so nothing is tuned per fault. The
//! work is `samples × horizon` plant steps a tick, fixed, so the tick's budget is known.
//! No heap, no `unsafe`; any non-finite input or a diverging rollout is an error or a
//! skipped candidate, never a panic.

use crate::reacher::{ACT, Plant, PlantState, ReacherModel, ReacherParams};
use crate::real::Fast32;
use crate::rng::SplitMix64;
use core::fmt;

/// The longest plan a [`Planner`] holds (steps of 20 ms).
pub const MAX_HORIZON: usize = 32;

/// XORed into a run's seed for its planner, so the perturbations are a stream of their own
/// (the firmware and `faultflow eval --plan` both seed theirs so).
pub const STREAM: u64 = 0x706c_616e;

/// How a tick plans.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PlanConfig {
    /// Command sequences rolled out per tick (at least 1; the first four are the kept plan,
    /// the proposal held, the plan led by the proposal, then perturbed plans).
    pub samples: u32,
    /// Steps per rollout (1 ..= [`MAX_HORIZON`]).
    pub horizon: u32,
    /// Half-width of the uniform offset added to a whole perturbed sequence (action units).
    pub noise: f32,
    /// Half-width of the uniform perturbation added to each command on top (action units).
    pub jitter: f32,
    /// MPPI temperature in cost units: smaller follows the best sequence more closely.
    pub temperature: f32,
    /// RK4 steps per 20 ms step in the rollouts: 0 integrates as the arm's model does (2 for
    /// the Reacher); 1 halves the cost for a small model error.
    pub substeps: u32,
    /// Weight of the final distance per episode step left after the rollout: the steps past
    /// the horizon are scored as if the arm stayed where the rollout ends.
    pub terminal: f32,
}

impl PlanConfig {
    /// The default: 16 sequences of 12 steps (192 plant steps a tick; 10 steps score 0.1
    /// better on the single faults and 0.5 worse with weak motors, gears 50). Offsets of std
    /// 0.4 with a per-step jitter of 0.05 (smooth sequences): on the desktop board, 9 faults,
    /// 5 seeds not used to choose them (5–9), episodes 5–25 after the fault, they beat the
    /// first choice (0.5, 0.1) on every fault by 0.05–0.23 and on the four magnitudes past
    /// them by 0–0.31; jitter 0.2 lost on every fault (`docs/results/planning/`).
    pub const DEFAULT: Self = Self {
        samples: 16,
        horizon: 12,
        noise: 0.4,
        jitter: 0.05,
        temperature: 0.05,
        substeps: 0,
        terminal: 1.0,
    };

    /// Plant steps one tick costs.
    pub fn plant_steps(&self) -> u32 {
        self.samples.saturating_mul(self.horizon)
    }

    /// Whether the settings can run.
    pub fn is_valid(&self) -> bool {
        self.samples >= 1
            && (1..=MAX_HORIZON as u32).contains(&self.horizon)
            && self.noise.is_finite()
            && self.noise >= 0.0
            && self.jitter.is_finite()
            && self.jitter >= 0.0
            && self.temperature.is_finite()
            && self.temperature > 0.0
            && self.terminal.is_finite()
            && self.terminal >= 0.0
            && self.substeps <= 8
    }
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Why a tick could not plan (the caller then acts on the proposal).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum PlanError {
    /// A [`PlanConfig`] field is out of range.
    InvalidConfig,
    /// The state or the proposal is not finite, or the model refused the state.
    BadState,
    /// Every rollout diverged or cost a non-finite amount.
    NoRollout,
}

impl fmt::Display for PlanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::InvalidConfig => "plan settings out of range",
            Self::BadState => "state or proposal not finite, or refused by the model",
            Self::NoRollout => "no rollout produced a finite cost",
        })
    }
}

impl core::error::Error for PlanError {}

/// What one tick's planning found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanOutcome {
    /// The command to send now.
    pub action: [f32; ACT],
    /// The lowest rollout cost seen.
    pub best_cost: f32,
    /// The cost of the proposal held for the horizon (`NaN` when it diverged).
    pub proposal_cost: f32,
    /// Rollouts that produced a finite cost.
    pub rollouts: u32,
}

/// A warm-started MPPI planner over the core's plant (see the module docs).
#[derive(Clone, Debug)]
pub struct Planner {
    plan: [[f32; ACT]; MAX_HORIZON],
    fresh: bool,
    rng: SplitMix64,
    /// The rollouts' model ([`Fast32`]: `f32` trigonometry) and the parameters it was built
    /// from; rebuilt when the caller's model (the identifier's `ĉ`) changes.
    model: Option<(ReacherParams, u32, ReacherModel<Fast32>)>,
}

impl Planner {
    /// A planner with no plan yet, drawing its perturbations from `seed`.
    pub const fn new(seed: u64) -> Self {
        Self {
            plan: [[0.0; ACT]; MAX_HORIZON],
            fresh: true,
            rng: SplitMix64::new(seed),
            model: None,
        }
    }

    /// Forgets the plan (an episode's start: the target moved, the kept plan is for another).
    pub fn reset(&mut self) {
        self.fresh = true;
    }

    /// The plan as it stands (its first `horizon` commands are meaningful).
    pub fn current(&self) -> &[[f32; ACT]; MAX_HORIZON] {
        &self.plan
    }

    /// Plans one tick from `state` on `model` with the policy's `proposal`, `steps_left`
    /// commands before the episode ends (this one included; rollouts stop there); commands
    /// are clipped to ±`model.ctrl_limit`. The plan is kept, shifted, for the next tick.
    pub fn plan(
        &mut self,
        cfg: &PlanConfig,
        model: &ReacherModel<f32>,
        state: PlantState<f32>,
        proposal: [f32; ACT],
        steps_left: u32,
    ) -> Result<PlanOutcome, PlanError> {
        if !cfg.is_valid() {
            return Err(PlanError::InvalidConfig);
        }
        let lim = model.ctrl_limit;
        if !proposal.iter().all(|x| x.is_finite()) || !lim.is_finite() || lim <= 0.0 {
            return Err(PlanError::BadState);
        }
        let proposal = proposal.map(|x| x.clamp(-lim, lim));
        let m = self.rollout_model(model, cfg.substeps)?;
        let fast = |x: [f32; 4]| x.map(Fast32);
        let start = PlantState {
            qpos: fast(state.qpos),
            qvel: fast(state.qvel),
        };
        let mut plant = Plant::new(m, start).map_err(|_| PlanError::BadState)?;
        let h = cfg.horizon.min(steps_left.max(1)) as usize;
        let terminal = cfg.terminal * steps_left.saturating_sub(h as u32) as f32;
        if self.fresh {
            self.plan = [proposal; MAX_HORIZON];
            self.fresh = false;
        }
        let nominal = self.plan;
        let mut seq = [[0.0f32; ACT]; MAX_HORIZON];
        // Online softmax: weights relative to the lowest cost so far, rescaled when it drops.
        let mut acc = [[0.0f32; ACT]; MAX_HORIZON];
        let (mut best, mut total, mut rollouts) = (f32::INFINITY, 0.0f32, 0u32);
        let mut proposal_cost = f32::NAN;
        for k in 0..cfg.samples {
            match k {
                0 => seq = nominal,
                1 => seq = [proposal; MAX_HORIZON],
                2 => {
                    seq = nominal;
                    seq[0] = proposal;
                }
                _ => {
                    // A sustained push (one offset for the whole sequence) and a jitter per step:
                    // independent noise alone averages out before the arm has moved.
                    let mut draw = || 2.0 * self.rng.unit_f32() - 1.0;
                    let offset = [draw() * cfg.noise, draw() * cfg.noise];
                    for (s, n) in seq.iter_mut().zip(&nominal).take(h) {
                        for ((x, m), o) in s.iter_mut().zip(n).zip(offset) {
                            let e = o + draw() * cfg.jitter;
                            *x = (m + e).clamp(-lim, lim);
                        }
                    }
                }
            }
            let Some(cost) = rollout(&mut plant, start, &seq[..h], terminal) else {
                continue;
            };
            if k == 1 {
                proposal_cost = cost;
            }
            rollouts += 1;
            if cost < best {
                let scale = libm::expf((cost - best) / cfg.temperature);
                total *= scale;
                for a in acc.iter_mut().take(h) {
                    for x in a.iter_mut() {
                        *x *= scale;
                    }
                }
                best = cost;
            }
            let w = libm::expf((best - cost) / cfg.temperature);
            total += w;
            for (a, s) in acc.iter_mut().zip(&seq).take(h) {
                for (x, u) in a.iter_mut().zip(s) {
                    *x += w * u;
                }
            }
        }
        if rollouts == 0 || total.is_nan() || total <= 0.0 {
            return Err(PlanError::NoRollout);
        }
        for (p, a) in self.plan.iter_mut().zip(&acc).take(h) {
            for (x, s) in p.iter_mut().zip(a) {
                *x = (s / total).clamp(-lim, lim);
            }
        }
        let action = self.plan[0];
        // Keep the rest for the next tick; the last command repeats.
        self.plan.copy_within(1..h, 0);
        Ok(PlanOutcome {
            action,
            best_cost: best,
            proposal_cost,
            rollouts,
        })
    }

    /// The rollouts' model for `model` (`substeps` as [`PlanConfig::substeps`]), built again
    /// only when its parameters or the substeps changed.
    fn rollout_model(
        &mut self,
        model: &ReacherModel<f32>,
        substeps: u32,
    ) -> Result<ReacherModel<Fast32>, PlanError> {
        if let Some((p, n, m)) = &self.model
            && *p == model.params
            && *n == substeps
        {
            return Ok(*m);
        }
        // Converted, not derived again from the parameters: the same constants (the reacher
        // model's `converting_an_f32_model_to_fast32_is_deriving_it_in_fast32`) without the f64
        // derivation, soft float on the M4F.
        let mut m: ReacherModel<Fast32> = model.convert();
        if substeps > 0 && substeps != m.frame_skip {
            // The same 20 ms in fewer, longer steps.
            m.h = m.h * Fast32(m.frame_skip as f32) / Fast32(substeps as f32);
            m.frame_skip = substeps;
        }
        self.model = Some((model.params, substeps, m));
        Ok(m)
    }
}

/// The cost of `seq` from `state`: the distance after each step plus `|u|²`, plus `terminal`
/// times the last distance; `None` when the plant refuses a step or the cost is not finite.
fn rollout(
    plant: &mut Plant<Fast32>,
    state: PlantState<Fast32>,
    seq: &[[f32; ACT]],
    terminal: f32,
) -> Option<f32> {
    plant.set_state(state).ok()?;
    let mut cost = 0.0f32;
    for u in seq {
        plant.step(u.map(Fast32)).ok()?;
        cost += plant.distance().0 + u[0] * u[0] + u[1] * u[1];
    }
    cost += terminal * plant.distance().0;
    cost.is_finite().then_some(cost)
}

#[cfg(test)]
mod tests;
