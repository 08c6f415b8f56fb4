//! A sensor reading and how it is checked before the firmware uses it.
//!
//! ## What the board reports
//!
//! One [`SensorFrame`] per tick: both joint angles, both joint velocities, the target position
//! and the fingertip-minus-target vector, all in the arm's base frame, SI units. The firmware
//! builds the policy's 10-value observation from it exactly as
//! [`faultflow_core::Plant::observation`] does (same `f32` operations, so the numbers are
//! bit-identical on the simulated board).
//!
//! Why both the target *and* the fingertip offset, rather than computing the fingertip from the
//! angles: forward kinematics needs the arm's geometry, and a structural fault (a bent link)
//! changes exactly that. On a real arm the offset comes from an external measurement (e.g. the
//! camera that also gives the target), so it stays right when the arm is damaged; the
//! simulated board reads it from the plant, which models the damage.

use core::fmt;
use faultflow_core::{Observation, Real};

/// One reading of every sensor (raw: the firmware validates it before use).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SensorFrame {
    /// Joint angles `q0`, `q1` (rad).
    pub q: [f32; 2],
    /// Joint velocities (rad/s).
    pub qdot: [f32; 2],
    /// Target position (m).
    pub target: [f32; 2],
    /// Fingertip minus target (m).
    pub tip_minus_target: [f32; 2],
}

impl SensorFrame {
    /// The gymnasium `Reacher-v5` observation, built as `Plant::observation` builds it:
    /// `[cos q0, cos q1, sin q0, sin q1, target, qdot, tip − target]`.
    pub fn observation(&self) -> Observation<f32> {
        let (s0, c0) = Real::sin_cos(self.q[0]);
        let (s1, c1) = Real::sin_cos(self.q[1]);
        [
            c0,
            c1,
            s0,
            s1,
            self.target[0],
            self.target[1],
            self.qdot[0],
            self.qdot[1],
            self.tip_minus_target[0],
            self.tip_minus_target[1],
        ]
    }

    /// Fingertip-target distance (what the env's `reward_dist` is the negative of).
    pub fn distance(&self) -> f32 {
        Real::hypot(self.tip_minus_target[0], self.tip_minus_target[1])
    }
}

/// Which sensor a rejection is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Field {
    /// A joint angle.
    Angle,
    /// A joint velocity.
    Velocity,
    /// The target position.
    Target,
    /// The fingertip-minus-target vector.
    TipToTarget,
}

impl Field {
    /// Short name for logs.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Angle => "angle",
            Self::Velocity => "velocity",
            Self::Target => "target",
            Self::TipToTarget => "tip-target",
        }
    }
}

/// Why a sensor reading was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rejection {
    /// The board could not read its sensors (bus error, timeout).
    Unavailable,
    /// A value was NaN or infinite.
    NonFinite(Field),
    /// A value was finite but physically implausible (see [`SensorLimits`]).
    OutOfRange(Field),
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Unavailable => f.write_str("sensors unavailable"),
            Self::NonFinite(x) => write!(f, "non-finite {}", x.name()),
            Self::OutOfRange(x) => write!(f, "implausible {}", x.name()),
        }
    }
}

/// Plausibility bounds of a reading. They are far outside anything the arm can do, so they only
/// catch garbage (a stuck bus, a bit flip), never a hard but real motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorLimits {
    /// Largest |joint angle| (rad). Joint 0 is unlimited, so this is only a sanity bound.
    pub max_angle: f32,
    /// Largest |joint velocity| (rad/s); full torque against the healthy damping settles
    /// near 200 rad/s.
    pub max_velocity: f32,
    /// Largest |coordinate| of the target and of the fingertip offset (m); the arm reaches
    /// 0.21 m.
    pub max_position: f32,
}

impl Default for SensorLimits {
    fn default() -> Self {
        Self {
            max_angle: 1.0e4,
            max_velocity: 1.0e3,
            max_position: 1.0,
        }
    }
}

impl SensorLimits {
    /// Checks every value of `frame`; the first bad one decides the rejection.
    pub fn check(&self, frame: &SensorFrame) -> Result<(), Rejection> {
        let groups = [
            (Field::Angle, frame.q, self.max_angle),
            (Field::Velocity, frame.qdot, self.max_velocity),
            (Field::Target, frame.target, self.max_position),
            (
                Field::TipToTarget,
                frame.tip_minus_target,
                self.max_position,
            ),
        ];
        for (field, xs, max) in groups {
            for x in xs {
                if !x.is_finite() {
                    return Err(Rejection::NonFinite(field));
                }
                if Real::abs(x) > max {
                    return Err(Rejection::OutOfRange(field));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> SensorFrame {
        SensorFrame {
            q: [0.1, -0.2],
            qdot: [0.5, 1.0],
            target: [0.1, 0.05],
            tip_minus_target: [0.02, -0.03],
        }
    }

    #[test]
    fn good_frame_passes() {
        assert_eq!(SensorLimits::default().check(&frame()), Ok(()));
    }

    #[test]
    fn nan_inf_and_garbage_are_rejected_per_field() {
        let l = SensorLimits::default();
        let mut f = frame();
        f.qdot[1] = f32::NAN;
        assert_eq!(l.check(&f), Err(Rejection::NonFinite(Field::Velocity)));
        let mut f = frame();
        f.q[0] = f32::INFINITY;
        assert_eq!(l.check(&f), Err(Rejection::NonFinite(Field::Angle)));
        let mut f = frame();
        f.tip_minus_target[0] = f32::NEG_INFINITY;
        assert_eq!(l.check(&f), Err(Rejection::NonFinite(Field::TipToTarget)));
        let mut f = frame();
        f.target[1] = 3.0;
        assert_eq!(l.check(&f), Err(Rejection::OutOfRange(Field::Target)));
    }

    #[test]
    fn observation_layout() {
        let o = frame().observation();
        assert_eq!(o[0], Real::sin_cos(0.1f32).1);
        assert_eq!(o[3], Real::sin_cos(-0.2f32).0);
        assert_eq!(&o[4..], &[0.1, 0.05, 0.5, 1.0, 0.02, -0.03]);
    }
}
