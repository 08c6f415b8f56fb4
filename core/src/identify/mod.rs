//! On-device identification: the fault context `ĉ` estimated from the arm's own readings and
//! commands, and a detector that notices when the arm changed — no one announces a fault.
//!
//! The plant in [`crate::reacher`] is exact, so the identifier fits *it*: the model of the
//! current `ĉ` ([`Context::arm`] on the base arm) predicts every transition (reading,
//! command, next reading), and what it gets wrong drives three estimators:
//!
//! - **dynamics** (`gear`, `damping`: context indices 0–3): an extended Kalman filter over
//!   `θ = (gear/200, damping/10)`, in which the next joint velocities are nearly linear, so
//!   the Jacobian by finite differences (one perturbed plant step per parameter) and a 2×2
//!   innovation solve per transition converge in a few transitions once the covariance is
//!   opened, without the overshoot a filter in the context's logarithmic damping code has;
//!   a small process noise lets it follow a fault that develops;
//! - **geometry** (fingertip direction and distance, link 0: indices 8–10): recursive least
//!   squares on the fingertip readings ([`kinematics`]);
//! - **ranges** (indices 4–7): stops at one place ([`limits`]).
//!
//! The **detector** ([`detect`]) is a CUSUM over the normalised prediction error of the
//! velocities and the fingertip. On an alarm the identifier re-opens its covariance and
//! forgets its geometry and stop evidence, so the next transitions decide; `ĉ` itself starts
//! from where it was (a fault keeps most of the arm).
//!
//! Cost per transition on the device: 1 + 4 plant steps (f32), the model rebuilt once from
//! `ĉ` (f64, soft float on the Cortex-M4F), a 5×5 covariance update; measured in QEMU by the
//! firmware (see its README).

pub mod detect;
pub mod kinematics;
pub mod limits;

pub use detect::{DetectConfig, Detector};
pub use kinematics::Kinematics;
pub use limits::{LimitEvidence, LimitNews};

use crate::context::{CTX, Context, damping_code, damping_of_code};
use crate::reacher::{ParamError, Plant, PlantState, ReacherModel, ReacherParams};
use crate::real::Fast32;
use core::f64::consts::PI;

/// The context components the dynamics filter estimates: gears and damping. (The link
/// mass, index 11, stays at its starting value: next to the armature a link's mass moves
/// the arm like a weaker motor and more damping, and a filter that also holds it wanders
/// along that alias; the gears and damping it then finds act the same.)
pub const DYN: [usize; 4] = [0, 1, 2, 3];
const N: usize = DYN.len();
/// Change of a `ĉ` component (context units) below which the model is not rebuilt.
pub const REBUILD: f32 = 1e-5;
/// Innovations beyond this (normalised, two degrees of freedom; after an alarm has opened the
/// covariance) are kept out of the dynamics fit: no gear or damping explains them, a joint
/// stop the range estimate does not know yet does, and fitting one drives the gears to
/// their bounds.
pub const GATE: f64 = 100.0;

/// One reading of the arm as the identifier needs it (the firmware's sensor frame).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Reading {
    /// Joint angles (rad).
    pub q: [f32; 2],
    /// Joint velocities (rad/s).
    pub v: [f32; 2],
    /// Fingertip position (m).
    pub tip: [f32; 2],
}

impl Reading {
    /// What a simulated arm's sensors read: its angles, velocities and fingertip.
    pub fn of(plant: &Plant<f32>) -> Self {
        let s = plant.state();
        Self {
            q: [s.qpos[0], s.qpos[1]],
            v: [s.qvel[0], s.qvel[1]],
            tip: plant.fingertip(),
        }
    }
}

/// The identifier's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct IdentifyConfig {
    /// Expected error of a velocity prediction under the right model (rad/s): sensor noise
    /// and what the model leaves out.
    pub sigma_v: f32,
    /// Expected error of a fingertip prediction (m).
    pub sigma_tip: f32,
    /// Standard deviation of `θ = (gear0, gear1)/200, (damping0, damping1)/10` when
    /// (re-)opened.
    pub prior_std: [f32; N],
    /// Drift of `θ` allowed per transition: how fast a developing fault is followed.
    pub process_std: f32,
    /// Forgetting factor of the geometry's least squares per reading.
    pub kin_lambda: f32,
    /// Ridge of the geometry's least squares toward its current estimate.
    pub kin_ridge: f32,
    /// The change detector.
    pub detect: DetectConfig,
}

impl IdentifyConfig {
    /// The defaults (what the firmware runs).
    pub const DEFAULT: Self = Self {
        sigma_v: 1e-2,
        sigma_tip: 1e-3,
        prior_std: [1.0, 1.0, 1.0, 1.0],
        process_std: 1e-4,
        kin_lambda: 0.995,
        kin_ridge: 1e-4,
        detect: DetectConfig::DEFAULT,
    };
}

impl Default for IdentifyConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// What one transition did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Update {
    /// The detector alarmed on this transition (and the identifier re-opened).
    pub alarm: bool,
    /// The normalised prediction error (≈ 1 under the right model).
    pub z: f32,
    /// A joint range moved.
    pub limit: bool,
    /// A joint was at a stop (the transition stayed out of the dynamics fit: its error says
    /// how the stop was met, not whether the model is right).
    pub stop: bool,
}

/// Counters of an identifier.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct IdentifyCounters {
    /// Transitions judged.
    pub transitions: u32,
    /// Alarms raised.
    pub alarms: u32,
    /// Transitions kept out of the dynamics fit as stops.
    pub stops: u32,
    /// Range changes.
    pub limits: u32,
    /// Predictions that failed (non-finite) or models that could not be built from `ĉ`.
    pub failures: u32,
}

/// The identifier: the estimate `ĉ`, its model and the three estimators' state.
#[derive(Clone, Debug)]
pub struct Identifier {
    base: ReacherParams,
    ctx: Context,
    /// `(gear0, gear1)/200, (damping0, damping1)/10`, the filter's state (`ĉ`'s indices 0–3).
    theta: [f64; N],
    model: ReacherModel<f32>,
    /// The `ĉ` the model was built from: the build (f64, soft float on the chip) is most of
    /// a transition's cost, and `ĉ` settles.
    built_from: Context,
    /// Covariance of the [`DYN`] components (f64: the innovation of a nearly rank-one
    /// Jacobian cancels in f32).
    p: [[f64; N]; N],
    kin: Kinematics,
    stops: LimitEvidence,
    detector: Detector,
    counters: IdentifyCounters,
}

/// Kinematics `(L0, fx, fy)` of a context.
fn kin_of(c: &Context) -> [f32; 3] {
    let x = c.to_f64();
    let angle = x[8] * core::f64::consts::FRAC_PI_2;
    let dist = (x[9] + 1.0) * 0.11;
    let (s, co) = libm::sincos(angle);
    [
        ((x[10] + 1.0) * 0.1) as f32,
        (dist * co) as f32,
        (dist * s) as f32,
    ]
}

/// One plant step from `r` under `u` with `model`; the next `(q, v)`.
///
/// The step runs in [`Fast32`]: `libm`'s `sincosf` evaluates in `f64`, soft float on the
/// M4F, and five steps a transition made them half its cost. The `f32` trigonometry's error
/// (below `1e-6`) is far under the readings' noise the filter assumes.
fn predict(model: &ReacherModel<Fast32>, r: &Reading, u: [f32; 2]) -> Option<([f32; 2], [f32; 2])> {
    let f = |x: [f32; 4]| x.map(Fast32);
    let state = PlantState {
        qpos: f([r.q[0], r.q[1], 0.0, 0.0]),
        qvel: f([r.v[0], r.v[1], 0.0, 0.0]),
    };
    let mut p = Plant::new(*model, state).ok()?;
    p.step(u.map(Fast32)).ok()?;
    let s = p.state();
    Some(([s.qpos[0].0, s.qpos[1].0], [s.qvel[0].0, s.qvel[1].0]))
}

/// `∂v_next/∂c` for the [`DYN`] components of `m`'s arm, by one perturbed plant step each.
fn jacobian(m: &ReacherModel<Fast32>, prev: &Reading, u: [f32; 2], v0: [f32; 2]) -> [[f64; N]; 2] {
    let mut jac = [[0.0; N]; 2];
    for (k, &ci) in DYN.iter().enumerate() {
        let mut pm = *m;
        // The perturbation and d(physical)/d(context) for each component.
        let (delta, per_unit) = if ci < 2 {
            pm.gear[ci] += Fast32(2.0);
            (2.0, 200.0)
        } else {
            pm.damping[ci - 2] += Fast32(0.1);
            (0.1, 10.0)
        };
        if let Some((_, v1)) = predict(&pm, prev, u) {
            for i in 0..2 {
                let d = f64::from(v1[i] - v0[i]) / delta * per_unit;
                jac[i][k] = if d.is_finite() { d } else { 0.0 };
            }
        }
    }
    jac
}

impl Identifier {
    /// An identifier of arms built on `base`, starting from `start` (the healthy context for
    /// a factory device) with its covariance open.
    pub fn new(
        base: ReacherParams,
        start: Context,
        cfg: &IdentifyConfig,
    ) -> Result<Self, ParamError> {
        let mut ctx = start;
        ctx.clamp();
        let p = ctx.arm(&base)?;
        let model = ReacherModel::new(&p)?;
        let theta = [
            p.gear[0] / 200.0,
            p.gear[1] / 200.0,
            p.damping[0] / 10.0,
            p.damping[1] / 10.0,
        ];
        let mut id = Self {
            base,
            ctx,
            theta,
            model,
            built_from: ctx,
            p: [[0.0; N]; N],
            kin: Kinematics::new(kin_of(&ctx)),
            stops: LimitEvidence::new(),
            detector: Detector::new(),
            counters: IdentifyCounters::default(),
        };
        id.open(cfg);
        Ok(id)
    }

    /// The estimate `ĉ` (inside [`crate::context::BOUNDS`]).
    pub fn context(&self) -> Context {
        self.ctx
    }

    /// The model of `ĉ`.
    pub fn model(&self) -> &ReacherModel<f32> {
        &self.model
    }

    /// The counters.
    pub fn counters(&self) -> &IdentifyCounters {
        &self.counters
    }

    /// The joint-limit evidence (recent stops, where the joints moved freely).
    pub fn limit_evidence(&self) -> &LimitEvidence {
        &self.stops
    }

    /// The detector (its sum shows how close an alarm is).
    pub fn detector(&self) -> &Detector {
        &self.detector
    }

    /// Re-identifies from the next transitions: opens the dynamics covariance, forgets the
    /// geometry's evidence and the stops. What an alarm does; a firmware told of a fault
    /// (an optional hint) may call it too.
    pub fn open(&mut self, cfg: &IdentifyConfig) {
        self.p = [[0.0; N]; N];
        for (i, &s) in cfg.prior_std.iter().enumerate() {
            self.p[i][i] = f64::from(s) * f64::from(s);
        }
        self.kin.forget(0.0);
        self.stops.clear();
    }

    /// A reading without a transition before it (an episode's first, or after a gap):
    /// only the geometry learns from it.
    pub fn observe(&mut self, cfg: &IdentifyConfig, r: &Reading) {
        if r.q.iter().chain(&r.tip).all(|x| x.is_finite()) {
            self.kin.push(r.q, r.tip, cfg.kin_lambda, cfg.kin_ridge);
            self.sync_kinematics();
        }
    }

    /// The next reading `r`, with the last reading and the command sent after it when both
    /// are known (`None` at an episode's first reading or after a gap): a
    /// [`transition`](Self::transition), else an [`observe`](Self::observe) (no alarm).
    pub fn read(
        &mut self,
        cfg: &IdentifyConfig,
        last: Option<(&Reading, [f32; 2])>,
        r: &Reading,
    ) -> Update {
        match last {
            Some((prev, u)) => self.transition(cfg, prev, u, r),
            None => {
                self.observe(cfg, r);
                Update::default()
            }
        }
    }

    /// One transition: `prev`, the command `u` that was applied (as sent; the plant clips it),
    /// `next`.
    pub fn transition(
        &mut self,
        cfg: &IdentifyConfig,
        prev: &Reading,
        u: [f32; 2],
        next: &Reading,
    ) -> Update {
        self.counters.transitions += 1;
        let mut up = Update::default();
        let finite = |r: &Reading| r.q.iter().chain(&r.v).chain(&r.tip).all(|x| x.is_finite());
        if !(finite(prev) && finite(next) && u.iter().all(|x| x.is_finite())) {
            return up;
        }
        // Converted once: the prediction and the Jacobian's four steps share it.
        let fast = self.model.convert::<Fast32>();
        let Some((_, pred_v)) = predict(&fast, prev, u) else {
            self.counters.failures += 1;
            up.z = f32::NAN;
            up.alarm = self.alarm(cfg, f32::NAN);
            return up;
        };
        let r = [next.v[0] - pred_v[0], next.v[1] - pred_v[1]];
        let jac = jacobian(&fast, prev, u, pred_v);
        let var_v = f64::from(cfg.sigma_v) * f64::from(cfg.sigma_v);
        let r64 = r.map(f64::from);
        let mut s_inv = self.innovation(&jac, var_v);
        // The normalised innovation: the detector's evidence, and the gate's.
        let mut e64 = s_inv.map(|s| quad(&s, r64));
        let e_dyn = match e64 {
            Some(e) => e as f32,
            None => {
                // No usable innovation: no evidence either way.
                self.counters.failures += 1;
                0.0
            }
        };
        let tip = self.kin.predict(next.q);
        let (dx, dy) = (next.tip[0] - tip[0], next.tip[1] - tip[1]);
        let e_kin = (dx * dx + dy * dy) / (cfg.sigma_tip * cfg.sigma_tip);
        up.z = (e_dyn + e_kin) / 4.0;
        up.alarm = self.alarm(cfg, up.z);
        if up.alarm {
            // The alarm re-opened the covariance: the update and the gate use the opened one.
            s_inv = self.innovation(&jac, var_v);
            e64 = s_inv.map(|s| quad(&s, r64));
        }

        // Ranges first: a stop at the frontier of where the joint moved stays out of the
        // dynamics fit.
        let mut stopped = false;
        for j in 0..2 {
            match self.stops.push(j, pred_v[j], next.v[j], next.q[j]) {
                LimitNews::None => self.grow_range(j, next.q[j], r[j], &mut up),
                LimitNews::Stop => stopped = true,
                LimitNews::Limit { upper, at } => {
                    stopped = true;
                    self.set_limit(j, upper, at, &mut up);
                }
            }
        }
        up.stop = stopped;
        if stopped {
            self.counters.stops += 1;
        } else if let (Some(s_inv), Some(e)) = (s_inv, e64)
            && e <= GATE
        {
            self.kalman(cfg, &jac, &s_inv, r64);
        }
        self.kin
            .push(next.q, next.tip, cfg.kin_lambda, cfg.kin_ridge);
        self.sync_kinematics();
        self.rebuild();
        up
    }

    fn alarm(&mut self, cfg: &IdentifyConfig, z: f32) -> bool {
        let alarm = self.detector.push(&cfg.detect, z);
        if alarm {
            self.counters.alarms += 1;
            self.open(cfg);
        }
        alarm
    }

    /// `(J P Jᵀ + σ²I)⁻¹`.
    fn innovation(&self, jac: &[[f64; N]; 2], var: f64) -> Option<[[f64; 2]; 2]> {
        let pj = p_jt(&self.p, jac);
        let mut s = [[0.0; 2]; 2];
        for i in 0..2 {
            for k in 0..2 {
                s[i][k] = (0..N).map(|n| jac[i][n] * pj[n][k]).sum::<f64>();
            }
            s[i][i] += var;
        }
        let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
        if !(det.is_finite() && det > 0.0) {
            return None;
        }
        Some([
            [s[1][1] / det, -s[0][1] / det],
            [-s[1][0] / det, s[0][0] / det],
        ])
    }

    fn kalman(
        &mut self,
        cfg: &IdentifyConfig,
        jac: &[[f64; N]; 2],
        s_inv: &[[f64; 2]; 2],
        r: [f64; 2],
    ) {
        let pj = p_jt(&self.p, jac);
        // K = P Jᵀ S⁻¹ (N × 2).
        let mut gain = [[0.0f64; 2]; N];
        for (g, row) in gain.iter_mut().zip(&pj) {
            for k in 0..2 {
                g[k] = row[0] * s_inv[0][k] + row[1] * s_inv[1][k];
            }
        }
        let mut theta = self.theta;
        for (t, g) in theta.iter_mut().zip(&gain) {
            *t += g[0] * r[0] + g[1] * r[1];
        }
        if !theta.iter().all(|x| x.is_finite()) {
            self.counters.failures += 1;
            return;
        }
        // Into the context's bounds, and θ back from what was kept.
        let mut c = self.ctx;
        c.0[0] = theta[0] as f32;
        c.0[1] = theta[1] as f32;
        c.0[2] = damping_code(10.0 * theta[2]) as f32;
        c.0[3] = damping_code(10.0 * theta[3]) as f32;
        c.clamp();
        let decode = |x: f32| damping_of_code(f64::from(x)) / 10.0;
        theta = [
            f64::from(c.0[0]),
            f64::from(c.0[1]),
            decode(c.0[2]),
            decode(c.0[3]),
        ];
        // P ← P − K (J P) + Q, symmetrised.
        let mut p = self.p;
        for i in 0..N {
            for k in 0..N {
                p[i][k] -= gain[i][0] * pj[k][0] + gain[i][1] * pj[k][1];
            }
        }
        let q = f64::from(cfg.process_std) * f64::from(cfg.process_std);
        let t = p;
        for (i, row) in p.iter_mut().enumerate() {
            for (k, x) in row.iter_mut().enumerate() {
                *x = 0.5 * (t[i][k] + t[k][i]);
            }
            row[i] = row[i].max(0.0) + q;
        }
        if p.iter().flatten().all(|x| x.is_finite()) {
            self.p = p;
            self.ctx = c;
            self.theta = theta;
        }
    }

    fn sync_kinematics(&mut self) {
        let [l0, fx, fy] = self.kin.estimate();
        let c = &mut self.ctx.0;
        c[8] = libm::atan2f(fy, fx) / core::f32::consts::FRAC_PI_2;
        c[9] = libm::hypotf(fx, fy) / 0.11 - 1.0;
        c[10] = l0 / 0.1 - 1.0;
        self.ctx.clamp();
    }

    /// The range code of joint `j`, `[lo, hi]` in rad (±π when unlimited).
    fn range(&self, j: usize) -> [f32; 2] {
        let pi = PI as f32;
        [self.ctx.0[4 + 2 * j] * pi, self.ctx.0[5 + 2 * j] * pi]
    }

    fn set_range(&mut self, j: usize, lo: f32, hi: f32, up: &mut Update) {
        let pi = PI as f32;
        let (lo, hi) = ((lo / pi).clamp(-1.0, 1.0), (hi / pi).clamp(-1.0, 1.0));
        let c = &mut self.ctx.0;
        if (c[4 + 2 * j], c[5 + 2 * j]) != (lo, hi) {
            c[4 + 2 * j] = lo;
            c[5 + 2 * j] = hi;
            self.ctx.clamp();
            self.counters.limits += 1;
            up.limit = true;
        }
    }

    fn set_limit(&mut self, j: usize, upper: bool, at: f32, up: &mut Update) {
        let [lo, hi] = self.range(j);
        // Keep the range open: a limit never crosses the other end.
        let gap = 0.1;
        if upper {
            self.set_range(j, lo.min(at - gap), at, up);
        } else {
            self.set_range(j, at, hi.max(at + gap), up);
        }
    }

    /// The joint is at `q`, its velocity `r` faster outward than predicted: a range the
    /// joint went past *without the push-back the model expected* moves out to it. (A soft
    /// limit lets a fast joint in by a tenth of a radian; the right model predicts that, so
    /// the position alone says nothing.)
    fn grow_range(&mut self, j: usize, q: f32, r: f32, up: &mut Update) {
        self.stops.moved_past(j, q);
        let [lo, hi] = self.range(j);
        let (margin, surprise) = (0.02, 0.1);
        if q > hi + margin && r > surprise {
            self.set_range(j, lo, q, up);
        } else if q < lo - margin && r < -surprise {
            self.set_range(j, q, hi, up);
        }
    }

    /// The model of `ĉ` once it has moved by more than [`REBUILD`] in some component (kept
    /// as it was when `ĉ` describes no simulable arm).
    fn rebuild(&mut self) {
        if worst_error(&self.ctx, &self.built_from).1 <= REBUILD {
            return;
        }
        self.built_from = self.ctx;
        // Mostly the drive moved (the filter, the range evidence): `rederive` keeps the mass
        // properties then.
        let built = self
            .ctx
            .arm(&self.base)
            .and_then(|p| self.model.rederive(&p));
        match built {
            Ok(m) => self.model = m,
            Err(_) => self.counters.failures += 1,
        }
    }
}

/// `P Jᵀ` (N × 2).
fn p_jt(p: &[[f64; N]; N], jac: &[[f64; N]; 2]) -> [[f64; 2]; N] {
    let mut out = [[0.0; 2]; N];
    for (o, row) in out.iter_mut().zip(p) {
        for k in 0..2 {
            o[k] = (0..N).map(|n| row[n] * jac[k][n]).sum::<f64>();
        }
    }
    out
}

fn quad(m: &[[f64; 2]; 2], r: [f64; 2]) -> f64 {
    r[0] * (m[0][0] * r[0] + m[0][1] * r[1]) + r[1] * (m[1][0] * r[0] + m[1][1] * r[1])
}

/// Largest per-component error of `a` against `b`, and which component.
pub fn worst_error(a: &Context, b: &Context) -> (usize, f32) {
    (0..CTX)
        .map(|i| (i, (a.0[i] - b.0[i]).abs()))
        .fold((0, 0.0), |acc, x| if x.1 > acc.1 { x } else { acc })
}

#[cfg(test)]
mod tests;
