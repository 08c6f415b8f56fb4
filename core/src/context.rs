//! The fault context: a short vector `c` of the arm parameters that faults change, normalised,
//! which a conditioned policy takes beside the observation and the on-device identifier
//! estimates (RMA's "extrinsics", UP-OSI's physical parameters).
//!
//! # Layout ([`LAYOUT`] = 1, [`CTX`] = 12 components)
//!
//! | index | parameter | normalised as | healthy |
//! |---|---|---|---|
//! | 0, 1 | `gear[j]` (signed: a reversed motor is negative) | `gear / 200` | 1 |
//! | 2, 3 | `damping[j]` | `(log2(1 + d) − 1) / 2` | 0 |
//! | 4, 5 | joint 0's range `lo`, `hi` | `/ π`, unlimited ∓1 | −1, 1 |
//! | 6, 7 | joint 1's range `lo`, `hi` | `/ π`, unlimited ∓1 | −0.955, 0.955 |
//! | 8 | fingertip direction in link 1's frame (bend included) | `angle / (π/2)` | 0 |
//! | 9 | fingertip distance from joint 1 | `/ 0.11 − 1` | 0 |
//! | 10 | `link0_length` (joint 1's distance from joint 0) | `/ 0.1 − 1` | 0 |
//! | 11 | mass of both links | `ln(m / m_healthy) / ln 256` | 0 |
//!
//! These are the parameters that change what the arm does under a command *and* that the
//! plant's readings can tell apart: torque gains and damping from the velocity response,
//! ranges from where a joint stops, the fingertip vector and link 0 from the kinematics, the
//! link mass from the coupling and the inertia. Not in `c`, on purpose:
//!
//! - **armature** and **inertia** in general: `M·q̈ = gear·u − damping·q̇` identifies only
//!   `gear / M` and `damping / M`, so an armature edit shows as the gear and damping that act
//!   the same (the identifier's `ĉ` then differs from [`Context::of`] but the arm it describes
//!   moves the same; [`Context::arm`] keeps the base armature);
//! - **ctrl_limit**, **solref/solimp**, the **time step** and **frame skip**: not faults of
//!   a motor or a link, and the last two would change the task's clock;
//! - **link radius**, **density**, **link 1's length and kink** separately: they reach the
//!   dynamics only through the masses (index 11 holds their sum).
//!
//! [`Context::arm`] is the inverse used by the identifier: the arm on `base` whose context is
//! `c` (up to the aliases above), so `Context::of(&c.arm(&base)) == c` for every `c` inside
//! [`BOUNDS`] on the healthy base (a test checks it).

use crate::reacher::{ParamError, ReacherParams, inertia_of_capsule};
use core::f64::consts::{FRAC_PI_2, PI};

/// Components of the context.
pub const CTX: usize = 12;

/// Inputs of a conditioned network's state part: the (normalised, form-observed) observation
/// followed by the context.
pub const CONDITIONED_STATE: usize = crate::reacher::OBS + CTX;

/// The layout's identifier, stored in a conditioned blob: a firmware refuses a blob whose
/// context it does not compute.
pub const LAYOUT: u16 = 1;

/// Healthy motor gear (the normalisation of indices 0, 1).
const GEAR: f64 = 200.0;
/// Healthy fingertip distance from joint 1 (index 9).
const TIP: f64 = 0.11;
/// Healthy link 0 length (index 10).
const LINK0: f64 = 0.1;

/// Names of the components, in order (CSV headers, reports).
pub const NAMES: [&str; CTX] = [
    "gear0",
    "gear1",
    "damping0",
    "damping1",
    "range0_lo",
    "range0_hi",
    "range1_lo",
    "range1_hi",
    "tip_angle",
    "tip_distance",
    "link0_length",
    "link_mass",
];

/// The widest values each component may take: `[lo, hi]`. [`Context::arm`] and
/// [`Context::clamp`] keep every component inside; a blob's trained range lies within.
pub const BOUNDS: [[f32; 2]; CTX] = [
    [-2.0, 2.0],
    [-2.0, 2.0],
    [-0.5, 2.5],
    [-0.5, 2.5],
    [-1.0, 0.95],
    [-0.95, 1.0],
    [-1.0, 0.95],
    [-0.95, 1.0],
    [-2.0, 2.0],
    [-0.8, 2.0],
    [-0.8, 2.0],
    [-1.0, 1.5],
];

/// A fault context, normalised as in the module docs.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Context(pub [f32; CTX]);

/// Both links' mass (kg), link 1 with the fingertip, as the model computes them.
fn link_mass(p: &ReacherParams) -> f64 {
    let (m0, _) = inertia_of_capsule(p.link0_length, p.link_radius, p.density);
    let m1 = match p.link1_kink {
        None => inertia_of_capsule(p.link1_length, p.link_radius, p.density).0,
        Some([f, _]) => {
            inertia_of_capsule(f * p.link1_length, p.link_radius, p.density).0
                + inertia_of_capsule((1.0 - f) * p.link1_length, p.link_radius, p.density).0
        }
    };
    let rf = p.fingertip_radius;
    m0 + m1 + p.density * 4.0 / 3.0 * PI * rf * rf * rf
}

fn damping_code(d: f64) -> f64 {
    (libm::log2(1.0 + d.max(0.0)) - 1.0) / 2.0
}

fn damping_of_code(x: f64) -> f64 {
    (libm::exp2(2.0 * x + 1.0) - 1.0).max(0.0)
}

fn range_code(r: Option<[f64; 2]>) -> [f64; 2] {
    match r {
        None => [-1.0, 1.0],
        Some([lo, hi]) => [(lo / PI).clamp(-1.0, 1.0), (hi / PI).clamp(-1.0, 1.0)],
    }
}

impl Context {
    /// The healthy arm's context.
    pub fn healthy() -> Self {
        Self::of(&ReacherParams::HEALTHY)
    }

    /// The context of an arm (its "true c"), clamped to [`BOUNDS`].
    pub fn of(p: &ReacherParams) -> Self {
        let [fx, fy] = p.fingertip_in_link1();
        let r0 = range_code(p.joint_range[0]);
        let r1 = range_code(p.joint_range[1]);
        let healthy_mass = link_mass(&ReacherParams::HEALTHY);
        let c = [
            p.gear[0] / GEAR,
            p.gear[1] / GEAR,
            damping_code(p.damping[0]),
            damping_code(p.damping[1]),
            r0[0],
            r0[1],
            r1[0],
            r1[1],
            libm::atan2(fy, fx) / FRAC_PI_2,
            libm::hypot(fx, fy) / TIP - 1.0,
            p.link0_length / LINK0 - 1.0,
            libm::log(link_mass(p) / healthy_mass) / libm::log(256.0),
        ];
        let mut out = Self(c.map(|x| x as f32));
        out.clamp();
        out
    }

    /// Clamps every component into [`BOUNDS`] (a NaN becomes the healthy value); returns how
    /// many components were changed.
    pub fn clamp(&mut self) -> u32 {
        self.clamp_to(&BOUNDS)
    }

    /// Clamps every component into `bounds` (a blob's trained range); a NaN becomes the
    /// healthy value, or the middle of `bounds` when that is outside. Returns how many
    /// components were changed.
    pub fn clamp_to(&mut self, bounds: &[[f32; 2]; CTX]) -> u32 {
        let healthy = HEALTHY;
        let mut changed = 0;
        for ((x, &[lo, hi]), h) in self.0.iter_mut().zip(bounds).zip(healthy) {
            let y = if x.is_nan() {
                if (lo..=hi).contains(&h) {
                    h
                } else {
                    0.5 * (lo + hi)
                }
            } else {
                x.clamp(lo, hi)
            };
            // `!=` is true for NaN; a clamped value differs too.
            if y != *x {
                changed += 1;
            }
            *x = y;
        }
        changed
    }

    /// The arm on `base` with this context: gears, damping, ranges, the fingertip vector
    /// (as a bend of link 1 and the fingertip's distance along it), link 0's length and the links'
    /// density set so their mass is `c`'s; everything else is `base`'s. A range whose code
    /// reaches ±1 on both ends is unlimited. Components outside [`BOUNDS`] are clamped first.
    pub fn arm(&self, base: &ReacherParams) -> Result<ReacherParams, ParamError> {
        let mut c = *self;
        c.clamp();
        let x = c.0.map(f64::from);
        let mut p = *base;
        p.gear = [x[0] * GEAR, x[1] * GEAR];
        p.damping = [damping_of_code(x[2]), damping_of_code(x[3])];
        let range = |lo: f64, hi: f64| {
            if lo <= -1.0 && hi >= 1.0 {
                None
            } else {
                Some([lo * PI, hi * PI])
            }
        };
        p.joint_range = [range(x[4], x[5]), range(x[6], x[7])];
        let angle = x[8] * FRAC_PI_2;
        let dist = (x[9] + 1.0) * TIP;
        // As a bend: link 1 turns with its fingertip, as the study's structural fault does.
        p.link1_bend = angle;
        p.fingertip_pos = [dist, 0.0];
        p.link0_length = (x[10] + 1.0) * LINK0;
        // Mass is linear in density: scale it to the mass the context names.
        let want = link_mass(&ReacherParams::HEALTHY) * libm::exp(x[11] * libm::log(256.0));
        let at_base = link_mass(&p);
        if at_base > 0.0 && at_base.is_finite() {
            p.density *= want / at_base;
        }
        p.validate()?;
        Ok(p)
    }

    /// The components as `f64`.
    pub fn to_f64(&self) -> [f64; CTX] {
        self.0.map(f64::from)
    }
}

/// The healthy context, written out (what [`Context::healthy`] computes; a test checks).
const HEALTHY: [f32; CTX] = [
    1.0,
    1.0,
    0.0,
    0.0,
    -1.0,
    1.0,
    -0.954_929_7,
    0.954_929_7,
    0.0,
    0.0,
    0.0,
    0.0,
];

impl Default for Context {
    fn default() -> Self {
        Self(HEALTHY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault::FaultSpec;

    fn ctx(spec: &str) -> Context {
        let f = FaultSpec::parse(spec).unwrap();
        Context::of(&f.params_at(&ReacherParams::HEALTHY, u64::MAX))
    }

    #[test]
    fn healthy_is_the_written_constant() {
        let h = Context::healthy();
        for (a, b) in h.0.iter().zip(HEALTHY) {
            assert!((a - b).abs() < 1e-6, "{h:?}");
        }
        assert_eq!(Context::default().0, HEALTHY);
    }

    #[test]
    fn the_study_faults_move_their_own_components() {
        let h = Context::healthy().0;
        let moved = |spec: &str| -> std::vec::Vec<usize> {
            let c = ctx(spec).0;
            (0..CTX).filter(|&i| (c[i] - h[i]).abs() > 1e-4).collect()
        };
        assert_eq!(moved("rom"), [6, 7]);
        assert_eq!(moved("damping"), [3]);
        assert_eq!(moved("actuator"), [0, 1]);
        assert_eq!(moved("structural"), [8]);
        assert_eq!(moved("structural-xml"), [11]);
        assert_eq!(moved("gear[0]=-200"), [0]);
        let c = ctx("actuator-xml").0;
        assert!((c[0] - 0.25).abs() < 1e-6);
        let c = ctx("structural@2").0;
        assert!((c[8] - 1.0).abs() < 1e-6, "90° bend is 1: {c:?}");
        let c = ctx("rom").0;
        assert!((c[7] - 1.0 / PI as f32).abs() < 1e-6);
        // damping 5 codes as (log2 6 − 1)/2.
        let c = ctx("damping").0;
        assert!((c[3] - ((6f32).log2() - 1.0) / 2.0).abs() < 1e-6);
    }

    #[test]
    fn arm_is_the_inverse_on_the_healthy_base() {
        let base = ReacherParams::HEALTHY;
        for spec in [
            "normal",
            "rom",
            "rom-xml",
            "damping@3",
            "damping-xml",
            "actuator",
            "actuator-xml",
            "structural@0.9",
            "structural-xml",
            "gear[0]=-200",
            "range[0]=-1:2+link0_length=0.15",
            "fingertip_pos=0.08,0.02+density=3000",
            "rom+damping+actuator+structural",
        ] {
            let c = ctx(spec);
            let back = Context::of(&c.arm(&base).unwrap());
            for (i, name) in NAMES.iter().enumerate() {
                assert!(
                    (back.0[i] - c.0[i]).abs() < 2e-5,
                    "{spec}: component {name} {} -> {}",
                    c.0[i],
                    back.0[i]
                );
            }
        }
    }

    #[test]
    fn arm_moves_the_same_for_the_studys_faults() {
        // Faults made of fields the context holds come back as the same arm's dynamics.
        use crate::reacher::{Plant, PlantState, ReacherModel};
        let base = ReacherParams::HEALTHY;
        for spec in [
            "rom",
            "damping-xml",
            "actuator",
            "structural",
            "gear[1]=-100",
        ] {
            let truth = FaultSpec::parse(spec).unwrap().params_at(&base, 0);
            let rebuilt = Context::of(&truth).arm(&base).unwrap();
            let s = PlantState {
                qpos: [0.3, 0.9, 0.1, 0.1],
                qvel: [1.0, -2.0, 0.0, 0.0],
            };
            let mut a = Plant::new(ReacherModel::<f64>::new(&truth).unwrap(), s).unwrap();
            let mut b = Plant::new(ReacherModel::<f64>::new(&rebuilt).unwrap(), s).unwrap();
            for k in 0..100 {
                let u = [libm::sin(k as f64 * 0.3), libm::cos(k as f64 * 0.17)];
                a.step(u).unwrap();
                b.step(u).unwrap();
            }
            let (sa, sb) = (a.state(), b.state());
            for i in 0..2 {
                assert!((sa.qpos[i] - sb.qpos[i]).abs() < 1e-4, "{spec}");
                assert!((a.fingertip()[i] - b.fingertip()[i]).abs() < 1e-4, "{spec}");
            }
        }
    }

    #[test]
    fn clamp_counts_and_heals_nan() {
        let mut c = Context::healthy();
        assert_eq!(c.clamp(), 0);
        c.0[0] = f32::NAN;
        c.0[3] = 100.0;
        c.0[11] = f32::NEG_INFINITY;
        assert_eq!(c.clamp(), 3);
        assert_eq!(c.0[0], 1.0);
        assert_eq!(c.0[3], BOUNDS[3][1]);
        assert_eq!(c.0[11], BOUNDS[11][0]);
        let mut narrow = BOUNDS;
        narrow[0] = [0.2, 0.4];
        c.0[0] = f32::NAN;
        assert_eq!(c.clamp_to(&narrow), 1);
        assert!((c.0[0] - 0.3).abs() < 1e-7);
        assert!(c.arm(&ReacherParams::HEALTHY).is_ok());
    }
}
