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
    /// The same angles and velocities again and again while the motors were driven: a sensor
    /// or bus that stopped updating.
    Stuck,
    /// The angles moved further than the velocities allow since the last good reading (a
    /// spike, a glitch, a bit flip that stayed in range).
    Jump(Field),
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Unavailable => f.write_str("sensors unavailable"),
            Self::NonFinite(x) => write!(f, "non-finite {}", x.name()),
            Self::OutOfRange(x) => write!(f, "implausible {}", x.name()),
            Self::Stuck => f.write_str("sensors stuck (unchanged while driven)"),
            Self::Jump(x) => write!(f, "{} jumped further than its velocity allows", x.name()),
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
    /// Largest gap (rad per tick since the last good reading) between an angle and where the
    /// velocities put it. The trapezoid rule's error is about a·dt²/8: 0.1 rad for the
    /// hardest joint-limit bounce seen, so 0.3 rad only catches what no motion does.
    pub max_jump: f32,
    /// This many identical readings in a row while the motors are driven mean stuck sensors.
    pub stuck_readings: u32,
}

impl SensorLimits {
    /// The firmware's defaults.
    pub const DEFAULT: Self = Self {
        max_angle: 1.0e4,
        max_velocity: 1.0e3,
        max_position: 1.0,
        max_jump: 0.3,
        stuck_readings: 3,
    };
}

impl Default for SensorLimits {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Ticks after which the last good reading is too old to judge a jump against.
pub const MAX_REFERENCE_AGE: u32 = 10;

/// What the firmware remembers of recent readings, to catch faults no single reading shows:
/// a stuck sensor (the same values while the motors drive the arm) and a jump (angles that
/// moved further than the velocities allow since the last good reading).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReadingHistory {
    last_good: Option<SensorFrame>,
    /// Ticks since `last_good`.
    age: u32,
    last_raw: Option<([f32; 2], [f32; 2])>,
    /// Identical readings in a row while driven.
    same: u32,
}

impl ReadingHistory {
    /// No history (boot).
    pub const fn new() -> Self {
        Self {
            last_good: None,
            age: 0,
            last_raw: None,
            same: 0,
        }
    }

    /// Forgets everything: an episode boundary moves the arm and the target at once.
    pub fn clear(&mut self) {
        *self = Self::new();
    }

    /// A tick without a usable reading: the last good one ages.
    pub fn missed(&mut self) {
        self.age = self.age.saturating_add(1);
        if self.age > MAX_REFERENCE_AGE {
            self.last_good = None;
        }
    }

    /// Checks `frame` (already within `limits`' bounds) against the history; `driven` says
    /// whether the previous command moved a motor, `dt` is the tick (s). Accepted readings
    /// become the reference; a rejected one ages it.
    pub fn check(
        &mut self,
        limits: &SensorLimits,
        frame: &SensorFrame,
        driven: bool,
        dt: f32,
    ) -> Result<(), Rejection> {
        let raw = (frame.q, frame.qdot);
        if self.last_raw == Some(raw) {
            // Undriven, an arm at rest may read the same; only driven repeats count.
            if driven {
                self.same += 1;
            }
        } else {
            self.same = 0;
        }
        self.last_raw = Some(raw);
        if self.same + 1 >= limits.stuck_readings.max(2) {
            self.missed();
            return Err(Rejection::Stuck);
        }
        if let Some(prev) = self.last_good {
            let age = self.age.max(1) as f32;
            for j in 0..2 {
                let moved = dt * age * 0.5 * (prev.qdot[j] + frame.qdot[j]);
                let gap = Real::abs(frame.q[j] - (prev.q[j] + moved));
                // NaN-safe: a gap that is not provably small is a jump.
                if gap.is_nan() || gap > limits.max_jump * age {
                    self.missed();
                    return Err(Rejection::Jump(Field::Angle));
                }
            }
        }
        self.last_good = Some(*frame);
        self.age = 1;
        Ok(())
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
    fn stuck_readings_are_caught_only_while_driven() {
        let l = SensorLimits::DEFAULT;
        let mut h = ReadingHistory::new();
        let f = frame();
        // At rest and undriven, the same reading is fine.
        for _ in 0..10 {
            assert_eq!(h.check(&l, &f, false, 0.02), Ok(()));
        }
        let mut h = ReadingHistory::new();
        assert_eq!(h.check(&l, &f, true, 0.02), Ok(()));
        assert_eq!(h.check(&l, &f, true, 0.02), Ok(()));
        assert_eq!(h.check(&l, &f, true, 0.02), Err(Rejection::Stuck));
        // Still the same, now undriven (the firmware sent zero torque): still stuck.
        assert_eq!(h.check(&l, &f, false, 0.02), Err(Rejection::Stuck));
        // A fresh reading ends it.
        let mut g = f;
        g.q[0] += 0.001;
        assert_eq!(h.check(&l, &g, true, 0.02), Ok(()));
    }

    #[test]
    fn jumps_beyond_the_velocities_are_caught() {
        let l = SensorLimits::DEFAULT;
        let mut h = ReadingHistory::new();
        let f = frame();
        assert_eq!(h.check(&l, &f, true, 0.02), Ok(()));
        // Where the velocities put it: accepted.
        let mut g = f;
        g.q = [f.q[0] + 0.02 * 0.5, f.q[1] + 0.02 * 1.0];
        assert_eq!(h.check(&l, &g, true, 0.02), Ok(()));
        // A 1 rad spike: rejected, and judged against the last good reading after it.
        let mut spike = g;
        spike.q[1] += 1.0;
        assert_eq!(
            h.check(&l, &spike, true, 0.02),
            Err(Rejection::Jump(Field::Angle))
        );
        let mut back = g;
        back.q = [g.q[0] + 0.04 * 0.5, g.q[1] + 0.04 * 1.0];
        assert_eq!(h.check(&l, &back, true, 0.02), Ok(()));
        // A NaN-free but absurd gap after a long outage is accepted once the reference is stale.
        for _ in 0..=MAX_REFERENCE_AGE {
            h.missed();
        }
        let mut far = back;
        far.q[0] += 3.0;
        assert_eq!(h.check(&l, &far, true, 0.02), Ok(()));
    }

    #[test]
    fn observation_layout() {
        let o = frame().observation();
        assert_eq!(o[0], Real::sin_cos(0.1f32).1);
        assert_eq!(o[3], Real::sin_cos(-0.2f32).0);
        assert_eq!(&o[4..], &[0.1, 0.05, 0.5, 1.0, 0.02, -0.03]);
    }
}
