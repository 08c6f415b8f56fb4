//! Constants the dynamics need, derived once from [`ReacherParams`].

use super::params::{ParamError, ReacherParams};
use crate::real::Real;
use core::f64::consts::PI;

/// Mass and z-inertia about the centre of a capsule of half-length `L/2`, radius `r`, lying
/// along x, computed as MuJoCo does for `inertiafromgeom` (cylinder plus two hemispheres).
pub fn inertia_of_capsule(length: f64, radius: f64, density: f64) -> (f64, f64) {
    let cylinder = density * PI * radius * radius * length;
    let spheres = density * 4.0 / 3.0 * PI * radius * radius * radius;
    let r2 = radius * radius;
    let perpendicular = cylinder * (3.0 * r2 + length * length) / 12.0
        + spheres * (2.0 * r2 / 5.0 + length * length / 4.0 + 3.0 * length * radius / 8.0);
    (cylinder + spheres, perpendicular)
}

/// One joint's limit: the range and the joint's `dof_invweight0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimit<R> {
    /// Lower bound (rad).
    pub lo: R,
    /// Upper bound (rad).
    pub hi: R,
    /// The joint's inverse inertia at the reference pose (MuJoCo's `dof_invweight0`).
    pub invweight0: R,
}

/// The arm's dynamics constants in the plant's scalar type `R`.
///
/// Link 0 is body0; link 1 is body1 with the fingertip welded to it. The closed-form mass
/// matrix is `M00 = m00 + 2·m1·g`, `M01 = m01 + m1·g`, `M11 = m11` with
/// `g(q1) = p1 · R(q1)·c1` (see the reference README).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReacherModel<R> {
    /// The parameters this model was derived from.
    pub params: ReacherParams,
    /// Mass of link 1 plus fingertip (kg).
    pub m1: R,
    /// Constant part of M00.
    pub m00: R,
    /// Constant part of M01.
    pub m01: R,
    /// M11 (constant).
    pub m11: R,
    /// Body 1's origin in body 0's frame.
    pub p1: [R; 2],
    /// Link 1's centre of mass in body 1's frame.
    pub c1: [R; 2],
    /// Fingertip position in body 1's frame (after the bend).
    pub fingertip: [R; 2],
    /// Motor gears.
    pub gear: [R; 2],
    /// Joint damping.
    pub damping: [R; 2],
    /// Control clip.
    pub ctrl_limit: R,
    /// Joint limits, `None` when unlimited.
    pub limits: [Option<JointLimit<R>>; 2],
    /// solimp (dmin, dmax, width, midpoint, power).
    pub solimp: [R; 5],
    /// Constraint stiffness K = 1/(dmax²·τ²·ζ²).
    pub stiffness: R,
    /// Constraint damping B = 2/(dmax·τ).
    pub damping_b: R,
    /// Physics time step h.
    pub h: R,
    /// Physics steps per env step.
    pub frame_skip: u32,
}

/// Mass properties in f64 (shared by the model and `invweight0`).
struct MassProps {
    m0: f64,
    c0: [f64; 2],
    i0: f64,
    m1: f64,
    c1: [f64; 2],
    i1: f64,
    p1: [f64; 2],
}

fn mass_props(p: &ReacherParams) -> MassProps {
    let (m0, i0) = inertia_of_capsule(p.link0_length, p.link_radius, p.density);
    let c0 = [p.link0_length / 2.0, 0.0];
    let (s, c) = libm::sincos(p.link1_bend);
    let turn = |v: [f64; 2]| [c * v[0] - s * v[1], s * v[0] + c * v[1]];
    // Link 1's capsules as (mass, z-inertia about their centre, centre in body 1's frame).
    let mut parts = [(0.0, 0.0, [0.0; 2]); 2];
    let n = match p.link1_kink {
        None => {
            let (ml, il) = inertia_of_capsule(p.link1_length, p.link_radius, p.density);
            let half = p.link1_length / 2.0;
            parts[0] = (ml, il, [c * half, s * half]);
            1
        }
        Some([f, a]) => {
            let (la, lb) = (f * p.link1_length, (1.0 - f) * p.link1_length);
            let (sa, ca) = libm::sincos(a);
            let (ma, ia) = inertia_of_capsule(la, p.link_radius, p.density);
            let (mb, ib) = inertia_of_capsule(lb, p.link_radius, p.density);
            parts[0] = (ma, ia, turn([la / 2.0, 0.0]));
            parts[1] = (mb, ib, turn([la + ca * lb / 2.0, sa * lb / 2.0]));
            2
        }
    };
    let parts = &parts[..n];
    let rf = p.fingertip_radius;
    let mf = p.density * 4.0 / 3.0 * PI * rf * rf * rf;
    let i_f = 0.4 * mf * rf * rf;
    let pf = p.fingertip_in_link1();
    // Sums in this order keep the one-capsule arm bit-identical to its closed form.
    let m1 = parts.iter().fold(0.0, |acc, &(m, _, _)| acc + m) + mf;
    let moment = |k: usize| parts.iter().fold(0.0, |acc, &(m, _, at)| acc + m * at[k]);
    let c1 = [(moment(0) + mf * pf[0]) / m1, (moment(1) + mf * pf[1]) / m1];
    let d2 = |a: [f64; 2]| {
        let (dx, dy) = (a[0] - c1[0], a[1] - c1[1]);
        dx * dx + dy * dy
    };
    let i1 = parts
        .iter()
        .fold(0.0, |acc, &(m, i, at)| acc + i + m * d2(at))
        + i_f
        + mf * d2(pf);
    MassProps {
        m0,
        c0,
        i0,
        m1,
        c1,
        i1,
        p1: [p.link0_length, 0.0],
    }
}

/// The 2×2 arm mass matrix at joint-1 angle `q1` (f64, for the constants).
fn mass_matrix_f64(mp: &MassProps, arm: [f64; 2], q1: f64) -> [[f64; 2]; 2] {
    let (s, c) = libm::sincos(q1);
    let rc = [c * mp.c1[0] - s * mp.c1[1], s * mp.c1[0] + c * mp.c1[1]];
    let g = mp.p1[0] * rc[0] + mp.p1[1] * rc[1];
    let c1sq = mp.c1[0] * mp.c1[0] + mp.c1[1] * mp.c1[1];
    let p1sq = mp.p1[0] * mp.p1[0] + mp.p1[1] * mp.p1[1];
    let c0sq = mp.c0[0] * mp.c0[0] + mp.c0[1] * mp.c0[1];
    let m00 = mp.i0 + mp.m0 * c0sq + mp.i1 + mp.m1 * (p1sq + c1sq + 2.0 * g) + arm[0];
    let m01 = mp.i1 + mp.m1 * (c1sq + g);
    let m11 = mp.i1 + mp.m1 * c1sq + arm[1];
    [[m00, m01], [m01, m11]]
}

impl<R: Real> ReacherModel<R> {
    /// Derives the model; fails when the parameters are not simulable.
    pub fn new(params: &ReacherParams) -> Result<Self, ParamError> {
        params.validate()?;
        let mp = mass_props(params);
        let c1sq = mp.c1[0] * mp.c1[0] + mp.c1[1] * mp.c1[1];
        let p1sq = mp.p1[0] * mp.p1[0] + mp.p1[1] * mp.p1[1];
        let c0sq = mp.c0[0] * mp.c0[0] + mp.c0[1] * mp.c0[1];
        // dof_invweight0: diagonal of M⁻¹ at the reference pose q = 0.
        let m = mass_matrix_f64(&mp, params.armature, 0.0);
        let det = m[0][0] * m[1][1] - m[0][1] * m[0][1];
        let invw = [m[1][1] / det, m[0][0] / det];
        let mut limits = [None, None];
        for (j, lim) in limits.iter_mut().enumerate() {
            if let Some([lo, hi]) = params.joint_range[j] {
                *lim = Some(JointLimit {
                    lo: R::from_f64(lo),
                    hi: R::from_f64(hi),
                    invweight0: R::from_f64(invw[j]),
                });
            }
        }
        let dmax = params.solimp[1];
        // MuJoCo raises the time constant to at least two physics steps.
        let tc = params.solref[0].max(2.0 * params.timestep);
        let zeta = params.solref[1];
        let r = R::from_f64;
        let pf = params.fingertip_in_link1();
        Ok(Self {
            params: *params,
            m1: r(mp.m1),
            m00: r(mp.i0 + mp.m0 * c0sq + mp.i1 + mp.m1 * (p1sq + c1sq) + params.armature[0]),
            m01: r(mp.i1 + mp.m1 * c1sq),
            m11: r(mp.i1 + mp.m1 * c1sq + params.armature[1]),
            p1: [r(mp.p1[0]), r(mp.p1[1])],
            c1: [r(mp.c1[0]), r(mp.c1[1])],
            fingertip: [r(pf[0]), r(pf[1])],
            gear: [r(params.gear[0]), r(params.gear[1])],
            damping: [r(params.damping[0]), r(params.damping[1])],
            ctrl_limit: r(params.ctrl_limit),
            limits,
            solimp: params.solimp.map(r),
            stiffness: r(1.0 / (dmax * dmax * tc * tc * zeta * zeta)),
            damping_b: r(2.0 / (dmax * tc)),
            h: r(params.timestep),
            frame_skip: params.frame_skip,
        })
    }

    /// The model of `p`: [`new`](Self::new)'s, reusing this model's mass properties when `p`
    /// differs from its parameters only in the gears, dampings and ranges (and no joint gains
    /// or loses a limit). Those constants are the parameters themselves; the mass properties
    /// (f64, soft float on the M4F) are most of a derivation, and an identifier refitting the
    /// drive moves only these.
    pub fn rederive(&self, p: &ReacherParams) -> Result<Self, ParamError> {
        let same_body = ReacherParams {
            gear: self.params.gear,
            damping: self.params.damping,
            joint_range: self.params.joint_range,
            ..*p
        } == self.params;
        if !same_body {
            return Self::new(p);
        }
        p.validate()?;
        let mut m = *self;
        for (lim, range) in m.limits.iter_mut().zip(p.joint_range) {
            match (lim, range) {
                (Some(l), Some([lo, hi])) => {
                    l.lo = R::from_f64(lo);
                    l.hi = R::from_f64(hi);
                }
                (None, None) => {}
                _ => return Self::new(p),
            }
        }
        m.gear = p.gear.map(R::from_f64);
        m.damping = p.damping.map(R::from_f64);
        m.params = *p;
        Ok(m)
    }

    /// The same model in another scalar type, each constant converted (`f64` in between):
    /// what [`new`](Self::new) in that type gives whenever `R → f64 → S` rounds as
    /// `f64 → S` does (`f32` to [`Fast32`](crate::real::Fast32), both `f32`: bit for bit),
    /// without the `f64` derivation (soft float on the M4F).
    pub fn convert<S: Real>(&self) -> ReacherModel<S> {
        let c = |x: R| S::from_f64(x.to_f64());
        let c2 = |x: [R; 2]| x.map(c);
        ReacherModel {
            params: self.params,
            m1: c(self.m1),
            m00: c(self.m00),
            m01: c(self.m01),
            m11: c(self.m11),
            p1: c2(self.p1),
            c1: c2(self.c1),
            fingertip: c2(self.fingertip),
            gear: c2(self.gear),
            damping: c2(self.damping),
            ctrl_limit: c(self.ctrl_limit),
            limits: self.limits.map(|l| {
                l.map(|l| JointLimit {
                    lo: c(l.lo),
                    hi: c(l.hi),
                    invweight0: c(l.invweight0),
                })
            }),
            solimp: self.solimp.map(c),
            stiffness: c(self.stiffness),
            damping_b: c(self.damping_b),
            h: c(self.h),
            frame_skip: self.frame_skip,
        }
    }

    /// The arm mass matrix at joint-1 angle `q1`.
    pub fn mass_matrix(&self, q1: R) -> [[R; 2]; 2] {
        let g = self.coupling(q1).0;
        let two = R::ONE + R::ONE;
        let m01 = self.m01 + self.m1 * g;
        [[self.m00 + two * self.m1 * g, m01], [m01, self.m11]]
    }

    /// `(g, dg/dq1)` with `g(q1) = p1 · R(q1)·c1`.
    #[inline]
    pub fn coupling(&self, q1: R) -> (R, R) {
        let (s, c) = q1.sin_cos();
        let [cx, cy] = self.c1;
        let [px, py] = self.p1;
        let g = px * (c * cx - s * cy) + py * (s * cx + c * cy);
        let dg = px * (-s * cx - c * cy) + py * (c * cx - s * cy);
        (g, dg)
    }

    /// Link masses, centres and z-inertias `(m0, c0, I0, m1, c1, I1)` in f64, for tests.
    pub fn mass_properties(&self) -> (f64, [f64; 2], f64, f64, [f64; 2], f64) {
        let mp = mass_props(&self.params);
        (mp.m0, mp.c0, mp.i0, mp.m1, mp.c1, mp.i1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The identifier rederives its model as the drive is refitted: the result must be `new`'s,
    /// constant for constant, whether the mass properties are reused or not.
    #[test]
    fn a_rederived_model_is_the_derived_one() {
        let base = ReacherModel::<f32>::new(&ReacherParams::HEALTHY).unwrap();
        let mut p = ReacherParams::HEALTHY;
        p.gear = [-150.0, 60.0];
        p.damping = [3.0, 0.2];
        p.joint_range[1] = Some([-1.2, 0.7]);
        let mut body = p;
        body.link0_length = 0.12;
        let mut limit = p;
        limit.joint_range[0] = Some([-1.0, 1.0]);
        for q in [p, body, limit] {
            assert_eq!(
                base.rederive(&q).unwrap(),
                ReacherModel::<f32>::new(&q).unwrap()
            );
        }
        let mut bad = p;
        bad.damping[0] = -1.0;
        assert!(base.rederive(&bad).is_err());
    }

    /// The planner converts the identifier's `f32` model instead of deriving it again: the
    /// two must be the same model, constant for constant, on any arm.
    #[test]
    fn converting_an_f32_model_to_fast32_is_deriving_it_in_fast32() {
        use crate::FaultSpec;
        use crate::real::Fast32;
        for spec in [
            "normal",
            "rom+damping+actuator+structural",
            "gear[0]=-200",
            "damping-xml+actuator-xml",
            "structural@2",
            "density=3000",
        ] {
            let f = FaultSpec::parse(spec).unwrap();
            let p = f.params_at(&ReacherParams::HEALTHY, u64::MAX);
            let derived = ReacherModel::<Fast32>::new(&p).unwrap();
            let converted = ReacherModel::<f32>::new(&p).unwrap().convert::<Fast32>();
            assert_eq!(converted, derived, "{spec}");
        }
    }

    #[test]
    fn healthy_mass_properties_match_reference_readme() {
        let m = ReacherModel::<f64>::new(&ReacherParams::HEALTHY).unwrap();
        let (m0, c0, i0, m1, c1, i1) = m.mass_properties();
        let close = |a: f64, b: f64, rel: f64| (a - b).abs() <= rel * b.abs();
        assert!(close(m0, 0.0356047167, 1e-8));
        assert!(close(c0[0], 0.05, 1e-12) && c0[1] == 0.0);
        assert!(close(i0, 3.91756604e-5, 1e-8));
        assert!(close(m1, 0.0397935069, 1e-8));
        assert!(close(c1[0], 0.0563157895, 1e-9) && c1[1] == 0.0);
        assert!(close(i1, 5.28355257e-5, 1e-8));
        let invw = m.limits[1].unwrap().invweight0;
        assert!((invw - 0.99982115496).abs() < 1e-11, "{invw}");
    }

    #[test]
    fn invalid_params_are_rejected() {
        let mut p = ReacherParams::HEALTHY;
        p.armature[0] = 0.0;
        assert_eq!(
            ReacherModel::<f64>::new(&p),
            Err(ParamError::NotPositive("armature[0]"))
        );
        let mut p = ReacherParams::HEALTHY;
        p.joint_range[1] = Some([1.0, -1.0]);
        assert_eq!(
            ReacherModel::<f64>::new(&p),
            Err(ParamError::BadRange("range[1]"))
        );
        let mut p = ReacherParams::HEALTHY;
        p.gear[1] = f64::NAN;
        assert_eq!(
            ReacherModel::<f64>::new(&p),
            Err(ParamError::NotFinite("gear[1]"))
        );
    }
}
