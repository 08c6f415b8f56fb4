//! MuJoCo reference data (`reacher-reference/1`, see `tests/data/reacher/README.md`) and the
//! replay that checks our simulator against it.

use crate::arm::ArmFile;
use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::env::{EnvConfig, ReacherEnv, RewardConvention};
use faultflow_core::reacher::{PlantState, ReacherParams};
use faultflow_core::{FaultSpec, OBS, Real};
use serde::Deserialize;
use std::path::Path;

/// The format tag this reader understands.
pub const FORMAT: &str = "reacher-reference/1";

/// The files shipped with the repository, embedded so `faultflow sim-check` works from any
/// directory: the study's five variants as its text has them (`tests/data/reacher/`) and its
/// faults as its code has them (`tests/data/reacher-xml/`).
pub const BUNDLED: [(&str, &str); 10] = [
    (
        "normal.json",
        include_str!("../../tests/data/reacher/normal.json"),
    ),
    (
        "rom.json",
        include_str!("../../tests/data/reacher/rom.json"),
    ),
    (
        "damping.json",
        include_str!("../../tests/data/reacher/damping.json"),
    ),
    (
        "actuator.json",
        include_str!("../../tests/data/reacher/actuator.json"),
    ),
    (
        "structural.json",
        include_str!("../../tests/data/reacher/structural.json"),
    ),
    (
        "rom-xml.json",
        include_str!("../../tests/data/reacher-xml/rom-xml.json"),
    ),
    (
        "damping-xml.json",
        include_str!("../../tests/data/reacher-xml/damping-xml.json"),
    ),
    (
        "actuator-xml.json",
        include_str!("../../tests/data/reacher-xml/actuator-xml.json"),
    ),
    (
        "structural-xml.json",
        include_str!("../../tests/data/reacher-xml/structural-xml.json"),
    ),
    (
        "structural-l-xml.json",
        include_str!("../../tests/data/reacher-xml/structural-l-xml.json"),
    ),
];

/// Simulator settings of a file.
#[derive(Debug, Clone, Deserialize)]
pub struct Sim {
    /// Physics time step (s).
    pub timestep: f64,
    /// Physics steps per env step.
    pub frame_skip: u32,
    /// Env steps per case.
    pub n_steps: usize,
    /// MuJoCo integrator name.
    pub integrator: String,
    /// Control clip range.
    pub ctrl_clip: [f64; 2],
}

/// Compiled constants used beyond `params` (optional in the file).
#[derive(Debug, Clone, Deserialize, Default)]
pub struct FileModel {
    /// Per joint solref.
    #[serde(default)]
    pub jnt_solref: Vec<[f64; 2]>,
    /// Per joint solimp.
    #[serde(default)]
    pub jnt_solimp: Vec<[f64; 5]>,
    /// Per dof inverse inertia at qpos0.
    #[serde(default)]
    pub dof_invweight0: Vec<f64>,
}

/// One `mj_forward` evaluation.
#[derive(Debug, Clone, Deserialize)]
pub struct Probe {
    /// qpos.
    pub qpos: [f64; 4],
    /// qvel.
    pub qvel: [f64; 4],
    /// ctrl.
    pub ctrl: [f64; 2],
    /// Arm mass matrix.
    #[serde(rename = "M_arm")]
    pub m_arm: [[f64; 2]; 2],
    /// Coriolis/centrifugal.
    pub qfrc_bias: [f64; 2],
    /// Damping.
    pub qfrc_passive: [f64; 2],
    /// Motors.
    pub qfrc_actuator: [f64; 2],
    /// Joint limit.
    pub qfrc_constraint: [f64; 2],
    /// Unconstrained acceleration.
    pub qacc_smooth: [f64; 2],
    /// Acceleration.
    pub qacc: [f64; 2],
    /// Fingertip position.
    pub fingertip_xy: [f64; 2],
}

/// Initial state of a case.
#[derive(Debug, Clone, Deserialize)]
pub struct Initial {
    /// qpos.
    pub qpos: [f64; 4],
    /// qvel.
    pub qvel: [f64; 4],
    /// Observation.
    pub obs: [f64; OBS],
    /// `reward_dist` at the initial state.
    pub reward_dist: f64,
}

/// Recorded outputs per env step.
#[derive(Debug, Clone, Deserialize)]
pub struct Steps {
    /// qpos after each step.
    pub qpos: Vec<[f64; 4]>,
    /// qvel after each step.
    pub qvel: Vec<[f64; 4]>,
    /// Observation after each step.
    pub obs: Vec<[f64; OBS]>,
    /// Fingertip positions used by obs and reward.
    pub fingertip_xy: Vec<[f64; 2]>,
    /// Post-step `reward_dist` (v5).
    pub reward_dist: Vec<f64>,
    /// Pre-step `reward_dist` (v2).
    pub reward_dist_prestep: Vec<f64>,
    /// Control cost.
    pub reward_ctrl: Vec<f64>,
}

/// One recorded case.
#[derive(Debug, Clone, Deserialize)]
pub struct Case {
    /// Case name.
    pub name: String,
    /// Initial state.
    pub initial: Initial,
    /// Action per env step.
    pub actions: Vec<[f64; 2]>,
    /// Outputs per env step.
    pub steps: Steps,
}

/// A whole reference file.
#[derive(Debug, Clone, Deserialize)]
pub struct ReferenceFile {
    /// Variant name.
    pub variant: String,
    /// Simulator settings.
    pub sim: Sim,
    /// Variant parameters.
    pub params: ArmFile,
    /// Compiled constants (optional).
    #[serde(default)]
    pub model: FileModel,
    /// Single evaluations (optional).
    #[serde(default)]
    pub probes: Vec<Probe>,
    /// Recorded cases.
    pub cases: Vec<Case>,
}

impl ReferenceFile {
    /// Parses and validates a file's text; `name` is used in error messages.
    pub fn parse(text: &str, name: &str) -> Result<Self> {
        let value: serde_json::Value =
            serde_json::from_str(text).with_context(|| format!("{name}: not valid JSON"))?;
        match value.get("format").and_then(|f| f.as_str()) {
            Some(FORMAT) => {}
            Some(other) => bail!("{name}: unsupported format {other:?} (expected {FORMAT:?})"),
            None => bail!("{name}: not a Reacher reference file (no \"format\" field)"),
        }
        let file: ReferenceFile = serde_json::from_value(value)
            .map_err(|e| anyhow!("{name}: malformed reference file: {e}"))?;
        file.validate()
            .with_context(|| format!("{name}: malformed reference file"))?;
        Ok(file)
    }

    /// Reads and parses a file from disk.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    fn validate(&self) -> Result<()> {
        if self.sim.integrator != "RK4" {
            bail!(
                "integrator {:?} is not simulated (only RK4)",
                self.sim.integrator
            );
        }
        if self.sim.ctrl_clip[0] != -self.sim.ctrl_clip[1] {
            bail!("only symmetric control clips are simulated");
        }
        if self.cases.is_empty() {
            bail!("no cases");
        }
        for c in &self.cases {
            let n = c.actions.len();
            let s = &c.steps;
            let lens = [
                s.qpos.len(),
                s.qvel.len(),
                s.obs.len(),
                s.fingertip_xy.len(),
                s.reward_dist.len(),
                s.reward_dist_prestep.len(),
                s.reward_ctrl.len(),
            ];
            if n == 0 || lens.iter().any(|&l| l != n) {
                bail!(
                    "case {}: {n} actions but step arrays of lengths {lens:?}",
                    c.name
                );
            }
        }
        Ok(())
    }

    /// The variant as our simulator's parameters (link geometry otherwise healthy).
    pub fn reacher_params(&self) -> Result<ReacherParams> {
        // The simulator settings and compiled solver constants first, then every field of
        // `params` (an arm file: unknown fields were refused when the file was read).
        let mut r = ReacherParams::HEALTHY;
        let [lo, hi] = self.sim.ctrl_clip;
        if lo != -hi {
            bail!("sim.ctrl_clip {:?} is not symmetric", self.sim.ctrl_clip);
        }
        r.ctrl_limit = hi;
        r.timestep = self.sim.timestep;
        r.frame_skip = self.sim.frame_skip;
        if let (Some(solref), Some(solimp)) =
            (self.model.jnt_solref.get(1), self.model.jnt_solimp.get(1))
        {
            r.solref = *solref;
            r.solimp = *solimp;
        }
        let r = self.params.apply(&r).context("params")?;
        if r.ctrl_limit != hi {
            bail!(
                "params.ctrl_limit {} disagrees with sim.ctrl_clip",
                r.ctrl_limit
            );
        }
        Ok(r)
    }
}

/// Max absolute errors of one case.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CaseErrors {
    /// Arm joint angles (rad).
    pub qpos: f64,
    /// Arm joint velocities (rad/s).
    pub qvel: f64,
    /// Observation (all 10, including the initial one).
    pub obs: f64,
    /// Fingertip position used by obs and reward (m).
    pub fingertip: f64,
    /// `reward_dist`, v2 convention (pre-step).
    pub reward_dist_v2: f64,
    /// `reward_dist`, v5 convention (post-step).
    pub reward_dist_v5: f64,
    /// Total dense reward, v5 convention.
    pub reward: f64,
}

impl CaseErrors {
    fn merge(&mut self, o: &CaseErrors) {
        self.qpos = self.qpos.max(o.qpos);
        self.qvel = self.qvel.max(o.qvel);
        self.obs = self.obs.max(o.obs);
        self.fingertip = self.fingertip.max(o.fingertip);
        self.reward_dist_v2 = self.reward_dist_v2.max(o.reward_dist_v2);
        self.reward_dist_v5 = self.reward_dist_v5.max(o.reward_dist_v5);
        self.reward = self.reward.max(o.reward);
    }
}

/// Pass/fail bounds on [`CaseErrors`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Gate {
    /// Name, for reports.
    pub name: &'static str,
    /// qpos bound (rad).
    pub qpos: f64,
    /// qvel bound (rad/s).
    pub qvel: f64,
    /// obs bound.
    pub obs: f64,
    /// fingertip bound (m).
    pub fingertip: f64,
    /// reward_dist bound, both conventions, and the total reward.
    pub reward: f64,
}

impl Gate {
    /// Double precision: the project's gate (issue "Reacher simulator").
    pub const F64: Gate = Gate {
        name: "f64",
        qpos: 1e-6,
        qvel: 1e-5,
        obs: 1e-5,
        fingertip: 1e-6,
        reward: 1e-6,
    };
    /// Single precision: the reference README's "faithful, f32" gate.
    pub const F32: Gate = Gate {
        name: "f32",
        qpos: 1e-3,
        qvel: 1e-2,
        obs: 1e-2,
        fingertip: 1e-4,
        reward: 1e-4,
    };

    /// The names of the quantities that exceed this gate.
    pub fn violations(&self, e: &CaseErrors) -> Vec<&'static str> {
        let checks = [
            ("qpos", e.qpos, self.qpos),
            ("qvel", e.qvel, self.qvel),
            ("obs", e.obs, self.obs),
            ("fingertip", e.fingertip, self.fingertip),
            ("reward_dist_v2", e.reward_dist_v2, self.reward),
            ("reward_dist_v5", e.reward_dist_v5, self.reward),
            ("reward", e.reward, self.reward),
        ];
        checks
            .iter()
            // NaN errors fail too.
            .filter(|(_, err, bound)| err.is_nan() || err > bound)
            .map(|(n, _, _)| *n)
            .collect()
    }
}

fn max_abs(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        // NaN propagates so a NaN output never looks like a match.
        .fold(0.0, |m, d| {
            if d.is_nan() || m.is_nan() {
                f64::NAN
            } else {
                m.max(d)
            }
        })
}

/// Replays one case in scalar type `R` through the env under both reward conventions.
pub fn replay_case<R: Real>(params: &ReacherParams, case: &Case) -> Result<CaseErrors> {
    let mut errs = CaseErrors::default();
    for convention in [RewardConvention::V2Prestep, RewardConvention::V5] {
        let cfg = EnvConfig {
            base: *params,
            faults: FaultSpec::HEALTHY,
            convention,
            episode_len: case.actions.len() as u32,
            ..EnvConfig::default()
        };
        let mut env = ReacherEnv::<R>::new(cfg, 0)?;
        let f = R::from_f64;
        let init = &case.initial;
        let state = PlantState {
            qpos: init.qpos.map(f),
            qvel: init.qvel.map(f),
        };
        let obs0 = env.reset_to(state)?.map(R::to_f64);
        let mut e = CaseErrors {
            obs: max_abs(&obs0, &init.obs),
            ..CaseErrors::default()
        };
        for (k, action) in case.actions.iter().enumerate() {
            let out = env
                .step(action.map(f))
                .with_context(|| format!("case {}: step {k}", case.name))?;
            let s = env.plant().state();
            let qpos = s.qpos.map(R::to_f64);
            let qvel = s.qvel.map(R::to_f64);
            let tip = env.plant().fingertip().map(R::to_f64);
            let steps = &case.steps;
            let step_err = CaseErrors {
                qpos: max_abs(&qpos, &steps.qpos[k]),
                qvel: max_abs(&qvel, &steps.qvel[k]),
                obs: max_abs(&out.obs.map(R::to_f64), &steps.obs[k]),
                fingertip: max_abs(&tip, &steps.fingertip_xy[k]),
                reward_dist_v2: 0.0,
                reward_dist_v5: 0.0,
                reward: 0.0,
            };
            e.merge(&step_err);
            let rd = out.reward_dist.to_f64();
            match convention {
                RewardConvention::V2Prestep => {
                    e.reward_dist_v2 = e
                        .reward_dist_v2
                        .max(max_abs(&[rd], &[steps.reward_dist_prestep[k]]));
                }
                RewardConvention::V5 => {
                    e.reward_dist_v5 = e
                        .reward_dist_v5
                        .max(max_abs(&[rd], &[steps.reward_dist[k]]));
                    let want = steps.reward_dist[k] + steps.reward_ctrl[k];
                    e.reward = e.reward.max(max_abs(&[out.reward.to_f64()], &[want]));
                }
            }
        }
        errs.merge(&e);
    }
    Ok(errs)
}

/// Result of checking one file.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FileReport {
    /// File name.
    pub file: String,
    /// Variant name.
    pub variant: String,
    /// Per case: name and errors.
    pub cases: Vec<(String, CaseErrors)>,
}

/// Replays every case of a file in scalar type `R`.
pub fn check_file<R: Real>(file: &ReferenceFile, name: &str) -> Result<FileReport> {
    let params = file.reacher_params().with_context(|| name.to_string())?;
    let cases = file
        .cases
        .iter()
        .map(|c| Ok((c.name.clone(), replay_case::<R>(&params, c)?)))
        .collect::<Result<Vec<_>>>()
        .with_context(|| name.to_string())?;
    Ok(FileReport {
        file: name.to_string(),
        variant: file.variant.clone(),
        cases,
    })
}
