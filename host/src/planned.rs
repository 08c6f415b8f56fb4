//! Any policy with the device's identification and planning around it, on the host.
//!
//! [`Planned`] is what the firmware does each tick, for any [`Policy`] (a CFlowNet blob, a
//! baseline's actor): the arm's reading closes the transition from the last one under the
//! command sent, the core's [`Identifier`] fits `ĉ` to it, and the core's [`Planner`] rolls
//! the policy's proposal and its perturbations through the identifier's model (or, with
//! [`PlanModel::Oracle`], the arm's true model: planning without identification error). The
//! same core code as the chip's, so `faultflow eval --plan` asks on the host what the
//! planner buys each policy: the study's question with the same identified plant for all.

use crate::eval::Policy;
use faultflow_core::context::Context;
use faultflow_core::env::EPISODE_LEN;
use faultflow_core::identify::{Identifier, IdentifyConfig, Reading};
use faultflow_core::plan::{PlanConfig, Planner};
use faultflow_core::reacher::PlantState;
use faultflow_core::{ACT, OBS, ReacherModel, ReacherParams};

/// Which model the rollouts use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
pub enum PlanModel {
    /// The identifier's, fitted online from the arm's own transitions (the device's).
    Identified,
    /// The arm's true model (an upper bound: no identification error).
    Oracle,
}

/// Planning settings for an evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanEval {
    /// The planner's settings (the firmware's default unless changed).
    pub plan: PlanConfig,
    /// Which model it plans on.
    pub model: PlanModel,
    /// Seed of the planner's perturbations.
    pub seed: u64,
}

/// A policy whose actions are proposals to the planner (see the module docs).
pub struct Planned<'a> {
    inner: &'a mut dyn Policy,
    cfg: PlanEval,
    id_cfg: IdentifyConfig,
    identifier: Identifier,
    planner: Planner,
    /// The true model of the arm (with [`PlanModel::Oracle`]), updated by `see_arm`.
    truth: Option<ReacherModel<f32>>,
    state: Option<(PlantState<f32>, [f32; 2])>,
    last: Option<(Reading, [f32; ACT])>,
    t: usize,
    /// Ticks the planner could not plan (the proposal was sent).
    pub failures: u64,
}

impl<'a> Planned<'a> {
    /// Wraps `inner`; the identifier starts from the healthy arm, as the firmware's does.
    pub fn new(inner: &'a mut dyn Policy, cfg: PlanEval) -> anyhow::Result<Self> {
        let id_cfg = IdentifyConfig::DEFAULT;
        let identifier = Identifier::new(ReacherParams::HEALTHY, Context::healthy(), &id_cfg)
            .map_err(|e| anyhow::anyhow!("identifier: {e:?}"))?;
        if !cfg.plan.is_valid() {
            anyhow::bail!("plan settings out of range: {:?}", cfg.plan);
        }
        Ok(Self {
            inner,
            cfg,
            id_cfg,
            identifier,
            planner: Planner::new(cfg.seed),
            truth: None,
            state: None,
            last: None,
            t: 0,
            failures: 0,
        })
    }

    /// The identifier (its `ĉ` and counters).
    pub fn identifier(&self) -> &Identifier {
        &self.identifier
    }
}

impl Policy for Planned<'_> {
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        let proposal = self.inner.act(obs);
        let t = self.t % EPISODE_LEN;
        self.t += 1;
        let Some((state, tip)) = self.state.take() else {
            return proposal;
        };
        let reading = Reading {
            q: [state.qpos[0], state.qpos[1]],
            v: [state.qvel[0], state.qvel[1]],
            tip,
        };
        // An episode's first reading closes no transition (the task moved the arm).
        let last = self.last.take().filter(|_| t > 0);
        self.identifier
            .read(&self.id_cfg, last.as_ref().map(|(p, u)| (p, *u)), &reading);
        if t == 0 {
            self.planner.reset();
        }
        let model = match (self.cfg.model, &self.truth) {
            (PlanModel::Oracle, Some(m)) => m,
            _ => self.identifier.model(),
        };
        let left = (EPISODE_LEN - t) as u32;
        let a = match self
            .planner
            .plan(&self.cfg.plan, model, state, proposal, left)
        {
            Ok(out) => out.action,
            Err(_) => {
                self.failures += 1;
                proposal
            }
        };
        self.last = Some((reading, a));
        a
    }

    fn wants_arm(&self) -> bool {
        self.cfg.model == PlanModel::Oracle || self.inner.wants_arm()
    }

    fn see_arm(&mut self, arm: &ReacherParams) {
        if self.cfg.model == PlanModel::Oracle {
            self.truth = ReacherModel::new(arm).ok();
        }
        if self.inner.wants_arm() {
            self.inner.see_arm(arm);
        }
    }

    fn wants_state(&self) -> bool {
        true
    }

    fn see_state(&mut self, state: &PlantState<f64>, tip: [f64; 2]) {
        self.state = Some((
            PlantState {
                qpos: state.qpos.map(|x| x as f32),
                qvel: state.qvel.map(|x| x as f32),
            },
            tip.map(|x| x as f32),
        ));
    }
}

/// [`crate::eval::evaluate_from`] of `policy`, planned around when `plan` is given.
pub fn evaluate_with(
    policy: &mut dyn Policy,
    plan: Option<PlanEval>,
    cfg: &faultflow_core::env::EnvConfig,
    first: usize,
    episodes: usize,
    seed: u64,
) -> anyhow::Result<crate::eval::Evaluation> {
    match plan {
        None => crate::eval::evaluate_from(policy, cfg, first, episodes, seed),
        Some(p) => {
            let mut planned = Planned::new(policy, p)?;
            crate::eval::evaluate_from(&mut planned, cfg, first, episodes, seed)
        }
    }
}
