//! State and time stepping of the arm: MuJoCo's RK4 with the soft joint limit at every stage.

use super::model::ReacherModel;
use crate::real::Real;
use core::fmt;

/// Length of an observation ([`Plant::observation`], gymnasium's Reacher layout).
pub const OBS: usize = 10;
/// Length of an action: the two joint torques [`Plant::step`] takes.
pub const ACT: usize = 2;

/// The full MuJoCo state: `qpos`, `qvel` in MuJoCo's order (joint0, joint1, target_x, target_y).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PlantState<R> {
    /// Joint angles (rad) and target position (m).
    pub qpos: [R; 4],
    /// Joint velocities (rad/s) and target velocity (always 0 here).
    pub qvel: [R; 4],
}

/// The generalized forces and accelerations of one evaluation (MuJoCo's names).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Forces<R> {
    /// Coriolis and centrifugal forces `c(q, v)`.
    pub qfrc_bias: [R; 2],
    /// Damping forces `-damping ∘ v`.
    pub qfrc_passive: [R; 2],
    /// Motor torques `gear ∘ ctrl`.
    pub qfrc_actuator: [R; 2],
    /// Joint-limit forces `Jᵀ f`.
    pub qfrc_constraint: [R; 2],
    /// Acceleration without the limit.
    pub qacc_smooth: [R; 2],
    /// Acceleration with the limit.
    pub qacc: [R; 2],
}

/// Why the plant refused a call. The plant's state is unchanged after any error.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum PlantError {
    /// A control value was NaN or infinite; the step was not taken.
    NonFiniteControl,
    /// A state value was NaN or infinite.
    NonFiniteState,
    /// The integration produced a non-finite state; the step was undone.
    Diverged,
}

impl fmt::Display for PlantError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::NonFiniteControl => "control is NaN or infinite; step refused",
            Self::NonFiniteState => "state is NaN or infinite",
            Self::Diverged => "integration diverged; step undone",
        })
    }
}

impl core::error::Error for PlantError {}

/// The simulated arm.
#[derive(Clone, Debug)]
pub struct Plant<R> {
    model: ReacherModel<R>,
    q: [R; 2],
    v: [R; 2],
    target: [R; 2],
    /// Fingertip position MuJoCo holds in its data: after a step, the kinematics of the last
    /// RK4 stage (what gymnasium's observation and reward read), after `set_state` of `q`.
    tip: [R; 2],
}

#[inline]
fn all_finite<R: Real>(xs: &[R]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

impl<R: Real> Plant<R> {
    /// A plant at `state`.
    pub fn new(model: ReacherModel<R>, state: PlantState<R>) -> Result<Self, PlantError> {
        let mut p = Self {
            model,
            q: [R::ZERO; 2],
            v: [R::ZERO; 2],
            target: [R::ZERO; 2],
            tip: [R::ZERO; 2],
        };
        p.set_state(state)?;
        Ok(p)
    }

    /// The model being simulated.
    pub fn model(&self) -> &ReacherModel<R> {
        &self.model
    }

    /// Replaces the model (e.g. as a progressive fault develops), keeping the state.
    pub fn set_model(&mut self, model: ReacherModel<R>) {
        self.model = model;
    }

    /// Sets the state as `mj_forward` would: positions are the kinematics of `qpos`.
    /// The target's velocity is ignored (it never moves).
    pub fn set_state(&mut self, s: PlantState<R>) -> Result<(), PlantError> {
        if !all_finite(&s.qpos) || !all_finite(&s.qvel[..2]) {
            return Err(PlantError::NonFiniteState);
        }
        self.q = [s.qpos[0], s.qpos[1]];
        self.v = [s.qvel[0], s.qvel[1]];
        self.target = [s.qpos[2], s.qpos[3]];
        self.tip = self.forward_kinematics(self.q);
        Ok(())
    }

    /// A plant holding exactly these values, the fingertip included (which `set_state` would
    /// recompute from `q`): how the batched plant hands a lane back as a scalar plant.
    pub(crate) fn from_parts(
        model: ReacherModel<R>,
        q: [R; 2],
        v: [R; 2],
        target: [R; 2],
        tip: [R; 2],
    ) -> Self {
        Self {
            model,
            q,
            v,
            target,
            tip,
        }
    }

    /// The current state.
    pub fn state(&self) -> PlantState<R> {
        PlantState {
            qpos: [self.q[0], self.q[1], self.target[0], self.target[1]],
            qvel: [self.v[0], self.v[1], R::ZERO, R::ZERO],
        }
    }

    /// Fingertip position as MuJoCo's data holds it (see the field doc).
    pub fn fingertip(&self) -> [R; 2] {
        self.tip
    }

    /// Target position.
    pub fn target(&self) -> [R; 2] {
        self.target
    }

    /// Distance from fingertip to target (the negative of gymnasium's `reward_dist`).
    pub fn distance(&self) -> R {
        (self.tip[0] - self.target[0]).hypot(self.tip[1] - self.target[1])
    }

    /// Fingertip position for joint angles `q`: `R(q0)·(p1 + R(q1)·pf)`.
    #[inline]
    pub fn forward_kinematics(&self, q: [R; 2]) -> [R; 2] {
        let m = &self.model;
        let (s1, c1) = q[1].sin_cos();
        let [fx, fy] = m.fingertip;
        let x = m.p1[0] + c1 * fx - s1 * fy;
        let y = m.p1[1] + s1 * fx + c1 * fy;
        let (s0, c0) = q[0].sin_cos();
        [c0 * x - s0 * y, s0 * x + c0 * y]
    }

    /// gymnasium `Reacher-v5` observation: `[cos q0, cos q1, sin q0, sin q1, target_x,
    /// target_y, v0, v1, tip_x − target_x, tip_y − target_y]`.
    pub fn observation(&self) -> [R; OBS] {
        let (s0, c0) = self.q[0].sin_cos();
        let (s1, c1) = self.q[1].sin_cos();
        [
            c0,
            c1,
            s0,
            s1,
            self.target[0],
            self.target[1],
            self.v[0],
            self.v[1],
            self.tip[0] - self.target[0],
            self.tip[1] - self.target[1],
        ]
    }

    /// All forces and accelerations at `(q, v)` under motor torques `tau = gear ∘ ctrl`.
    #[inline]
    pub fn forces(&self, q: [R; 2], v: [R; 2], tau: [R; 2]) -> Forces<R> {
        let m = &self.model;
        let two = R::ONE + R::ONE;
        let (g, dg) = m.coupling(q[1]);
        let m00 = m.m00 + two * m.m1 * g;
        let m01 = m.m01 + m.m1 * g;
        let m11 = m.m11;
        let bias = [
            m.m1 * dg * (two * v[0] * v[1] + v[1] * v[1]),
            -(m.m1 * dg * v[0] * v[0]),
        ];
        let passive = [-(m.damping[0] * v[0]), -(m.damping[1] * v[1])];
        let f = [tau[0] + passive[0] - bias[0], tau[1] + passive[1] - bias[1]];
        let inv_det = R::ONE / (m00 * m11 - m01 * m01);
        let minv = [
            [m11 * inv_det, -(m01 * inv_det)],
            [-(m01 * inv_det), m00 * inv_det],
        ];
        let acc_smooth = [
            minv[0][0] * f[0] + minv[0][1] * f[1],
            minv[1][0] * f[0] + minv[1][1] * f[1],
        ];
        let fc = limit_forces(m, q, v, &minv, acc_smooth);
        let acc = [
            acc_smooth[0] + minv[0][0] * fc[0] + minv[0][1] * fc[1],
            acc_smooth[1] + minv[1][0] * fc[0] + minv[1][1] * fc[1],
        ];
        Forces {
            qfrc_bias: bias,
            qfrc_passive: passive,
            qfrc_actuator: tau,
            qfrc_constraint: fc,
            qacc_smooth: acc_smooth,
            qacc: acc,
        }
    }

    #[inline]
    fn accel(&self, q: [R; 2], v: [R; 2], tau: [R; 2]) -> [R; 2] {
        self.forces(q, v, tau).qacc
    }

    /// One env step: `frame_skip` RK4 steps with `ctrl` (clipped) held constant.
    ///
    /// A NaN or infinite control is refused with [`PlantError::NonFiniteControl`]; if the
    /// integration ever produced a non-finite state the step is undone ([`PlantError::Diverged`]).
    pub fn step(&mut self, ctrl: [R; ACT]) -> Result<(), PlantError> {
        if !all_finite(&ctrl) {
            return Err(PlantError::NonFiniteControl);
        }
        let m = &self.model;
        let lim = m.ctrl_limit;
        let tau = [
            m.gear[0] * ctrl[0].clamp(-lim, lim),
            m.gear[1] * ctrl[1].clamp(-lim, lim),
        ];
        let h = m.h;
        let two = R::ONE + R::ONE;
        let half_h = h / two;
        let sixth_h = h / R::from_f64(6.0);
        let (mut q, mut v) = (self.q, self.v);
        let mut stage_q = q;
        for _ in 0..m.frame_skip {
            let a0 = self.accel(q, v, tau);
            let q1 = [q[0] + half_h * v[0], q[1] + half_h * v[1]];
            let v1 = [v[0] + half_h * a0[0], v[1] + half_h * a0[1]];
            let a1 = self.accel(q1, v1, tau);
            let q2 = [q[0] + half_h * v1[0], q[1] + half_h * v1[1]];
            let v2 = [v[0] + half_h * a1[0], v[1] + half_h * a1[1]];
            let a2 = self.accel(q2, v2, tau);
            let q3 = [q[0] + h * v2[0], q[1] + h * v2[1]];
            let v3 = [v[0] + h * a2[0], v[1] + h * a2[1]];
            let a3 = self.accel(q3, v3, tau);
            stage_q = q3;
            for i in 0..2 {
                let dq = v[i] + two * v1[i] + two * v2[i] + v3[i];
                let dv = a0[i] + two * a1[i] + two * a2[i] + a3[i];
                q[i] += sixth_h * dq;
                v[i] += sixth_h * dv;
            }
        }
        if !all_finite(&q) || !all_finite(&v) {
            return Err(PlantError::Diverged);
        }
        self.q = q;
        self.v = v;
        self.tip = self.forward_kinematics(stage_q);
        Ok(())
    }
}

/// Joint-space limit forces: MuJoCo's soft constraint, solved exactly for the (at most
/// one per joint) active rows by enumerating the active sets of the convex problem.
#[inline]
pub(super) fn limit_forces<R: Real>(
    m: &ReacherModel<R>,
    q: [R; 2],
    v: [R; 2],
    minv: &[[R; 2]; 2],
    acc: [R; 2],
) -> [R; 2] {
    // Rows: (joint, J, aref − J·a_smooth, R).
    let mut rows: [(usize, R, R, R); 2] = [(0, R::ZERO, R::ZERO, R::ZERO); 2];
    let mut n = 0;
    for j in 0..2 {
        let Some(lim) = m.limits[j] else { continue };
        let (dist, jac) = if q[j] < lim.lo {
            (q[j] - lim.lo, R::ONE)
        } else if q[j] > lim.hi {
            (lim.hi - q[j], -R::ONE)
        } else {
            continue;
        };
        let imp = impedance(m, dist.abs());
        let aref = -(m.damping_b * jac * v[j]) - m.stiffness * imp * dist;
        let reg = (R::ONE - imp) / imp * lim.invweight0;
        rows[n] = (j, jac, aref - jac * acc[j], reg);
        n += 1;
    }
    let mut fc = [R::ZERO; 2];
    match n {
        0 => {}
        1 => {
            let (j, jac, b, reg) = rows[0];
            let f = (b / (minv[j][j] + reg)).max(R::ZERO);
            fc[j] = jac * f;
        }
        _ => {
            let (j0, s0, b0, r0) = rows[0];
            let (j1, s1, b1, r1) = rows[1];
            let a00 = minv[j0][j0] + r0;
            let a11 = minv[j1][j1] + r1;
            let a01 = s0 * s1 * minv[j0][j1];
            let det = a00 * a11 - a01 * a01;
            let f0 = (a11 * b0 - a01 * b1) / det;
            let f1 = (a00 * b1 - a01 * b0) / det;
            let (f0, f1) = if f0 >= R::ZERO && f1 >= R::ZERO {
                (f0, f1)
            } else {
                let g0 = (b0 / a00).max(R::ZERO);
                let g1 = (b1 / a11).max(R::ZERO);
                if g0 > R::ZERO && b1 - a01 * g0 <= R::ZERO {
                    (g0, R::ZERO)
                } else if g1 > R::ZERO && b0 - a01 * g1 <= R::ZERO {
                    (R::ZERO, g1)
                } else {
                    (R::ZERO, R::ZERO)
                }
            };
            fc[j0] = s0 * f0;
            fc[j1] = s1 * f1;
        }
    }
    fc
}

/// MuJoCo's constraint impedance for a violation of `depth` ≥ 0.
#[inline]
fn impedance<R: Real>(m: &ReacherModel<R>, depth: R) -> R {
    let [dmin, dmax, width, mid, power] = m.solimp;
    let x = depth / width;
    if x >= R::ONE {
        return dmax;
    }
    let y = if x <= mid {
        x.powf(power) / mid.powf(power - R::ONE)
    } else {
        R::ONE - (R::ONE - x).powf(power) / (R::ONE - mid).powf(power - R::ONE)
    };
    dmin + y * (dmax - dmin)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reacher::ReacherParams;

    fn plant() -> Plant<f64> {
        let model = ReacherModel::new(&ReacherParams::HEALTHY).unwrap();
        let s = PlantState {
            qpos: [0.05, -0.02, 0.1, 0.05],
            qvel: [0.001, 0.0, 0.0, 0.0],
        };
        Plant::new(model, s).unwrap()
    }

    #[test]
    fn nan_control_is_refused_and_state_kept() {
        let mut p = plant();
        let before = p.state();
        assert_eq!(p.step([f64::NAN, 0.0]), Err(PlantError::NonFiniteControl));
        assert_eq!(
            p.step([0.0, f64::INFINITY]),
            Err(PlantError::NonFiniteControl)
        );
        assert_eq!(p.state(), before);
        assert!(p.step([0.3, -0.2]).is_ok());
        assert_ne!(p.state(), before);
    }

    #[test]
    fn nan_state_is_refused() {
        let mut p = plant();
        let before = p.state();
        let mut s = before;
        s.qvel[1] = f64::NAN;
        assert_eq!(p.set_state(s), Err(PlantError::NonFiniteState));
        assert_eq!(p.state(), before);
    }

    #[test]
    fn controls_are_clipped() {
        let mut a = plant();
        let mut b = plant();
        a.step([1.0, -1.0]).unwrap();
        b.step([7.0, -3.0]).unwrap();
        assert_eq!(a.state(), b.state());
    }

    #[test]
    fn energy_decays_without_input() {
        // Damping only removes energy: kinetic energy ½vᵀMv must not grow with zero torque.
        let mut p = plant();
        let mut s = p.state();
        s.qvel = [3.0, -2.0, 0.0, 0.0];
        p.set_state(s).unwrap();
        let ke = |p: &Plant<f64>| {
            let st = p.state();
            let m = p.model().mass_matrix(st.qpos[1]);
            let v = [st.qvel[0], st.qvel[1]];
            0.5 * (m[0][0] * v[0] * v[0] + 2.0 * m[0][1] * v[0] * v[1] + m[1][1] * v[1] * v[1])
        };
        let mut last = ke(&p);
        for _ in 0..150 {
            p.step([0.0, 0.0]).unwrap();
            let e = ke(&p);
            assert!(e <= last * (1.0 + 1e-9), "{e} > {last}");
            last = e;
        }
        assert!(last < 0.1);
    }
}
