//! The robot as data.

use core::fmt;

/// Every physical and numerical parameter of the Reacher arm (SI units, double precision).
///
/// [`ReacherParams::HEALTHY`] is gymnasium's `reacher.xml`; faults are edits of these fields
/// (see [`crate::fault`]).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ReacherParams {
    /// Per arm joint, `[lo, hi]` in rad, or `None` when unlimited.
    pub joint_range: [Option<[f64; 2]>; 2],
    /// Viscous damping per joint (N·m·s/rad).
    pub damping: [f64; 2],
    /// Rotor inertia added to each joint's diagonal (kg·m²).
    pub armature: [f64; 2],
    /// Motor gear: torque = gear · ctrl (N·m).
    pub gear: [f64; 2],
    /// Controls are clipped to `[-ctrl_limit, ctrl_limit]`.
    pub ctrl_limit: f64,
    /// Length of link 0; body 1 sits at its end (m).
    pub link0_length: f64,
    /// Length of link 1 (m).
    pub link1_length: f64,
    /// Radius of both capsule links (m).
    pub link_radius: f64,
    /// Radius of the fingertip sphere (m).
    pub fingertip_radius: f64,
    /// Fingertip position in link 1's frame *before* the bend (m); `(0.11, 0)` healthy.
    pub fingertip_pos: [f64; 2],
    /// Rotation of link 1 and the fingertip about joint 1's axis (rad); 0 healthy.
    pub link1_bend: f64,
    /// Density the masses are computed from (kg/m³).
    pub density: f64,
    /// Joint-limit `solref` = (time constant s, damping ratio).
    pub solref: [f64; 2],
    /// Joint-limit `solimp` = (dmin, dmax, width, midpoint, power).
    pub solimp: [f64; 5],
    /// Physics time step (s).
    pub timestep: f64,
    /// Physics steps per env step.
    pub frame_skip: u32,
}

impl ReacherParams {
    /// gymnasium 1.4.0's `reacher.xml` (`Reacher-v5`), the study's healthy arm.
    pub const HEALTHY: Self = Self {
        joint_range: [None, Some([-3.0, 3.0])],
        damping: [1.0, 1.0],
        armature: [1.0, 1.0],
        gear: [200.0, 200.0],
        ctrl_limit: 1.0,
        link0_length: 0.1,
        link1_length: 0.1,
        link_radius: 0.01,
        fingertip_radius: 0.01,
        fingertip_pos: [0.11, 0.0],
        link1_bend: 0.0,
        density: 1000.0,
        solref: [0.02, 1.0],
        solimp: [0.9, 0.95, 0.001, 0.5, 2.0],
        timestep: 0.01,
        frame_skip: 2,
    };

    /// The fingertip position in link 1's frame after the bend.
    pub fn fingertip_in_link1(&self) -> [f64; 2] {
        let (s, c) = libm::sincos(self.link1_bend);
        let [x, y] = self.fingertip_pos;
        [c * x - s * y, s * x + c * y]
    }

    /// Checks that the parameters describe a simulable arm.
    pub fn validate(&self) -> Result<(), ParamError> {
        let positive = [
            ("armature", self.armature[0]),
            ("armature", self.armature[1]),
            ("link0_length", self.link0_length),
            ("link1_length", self.link1_length),
            ("link_radius", self.link_radius),
            ("fingertip_radius", self.fingertip_radius),
            ("density", self.density),
            ("timestep", self.timestep),
            ("ctrl_limit", self.ctrl_limit),
            ("solref time constant", self.solref[0]),
            ("solref damping ratio", self.solref[1]),
            ("solimp width", self.solimp[2]),
            ("solimp power", self.solimp[4]),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(ParamError::NotPositive(name));
            }
        }
        let finite = [
            ("damping", self.damping[0]),
            ("damping", self.damping[1]),
            ("gear", self.gear[0]),
            ("gear", self.gear[1]),
            ("fingertip_pos", self.fingertip_pos[0]),
            ("fingertip_pos", self.fingertip_pos[1]),
            ("link1_bend", self.link1_bend),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                return Err(ParamError::NotFinite(name));
            }
        }
        if self.damping[0] < 0.0 || self.damping[1] < 0.0 {
            return Err(ParamError::NegativeDamping);
        }
        for r in self.joint_range.iter().flatten() {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] < r[1]) {
                return Err(ParamError::BadRange);
            }
        }
        let [dmin, dmax, _, mid, _] = self.solimp;
        if !(dmin > 0.0 && dmin <= dmax && dmax < 1.0 && mid > 0.0 && mid < 1.0) {
            return Err(ParamError::BadSolimp);
        }
        if self.frame_skip == 0 || self.frame_skip > 1000 {
            return Err(ParamError::BadFrameSkip);
        }
        Ok(())
    }
}

impl Default for ReacherParams {
    fn default() -> Self {
        Self::HEALTHY
    }
}

/// Why a [`ReacherParams`] value cannot be simulated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ParamError {
    /// The named parameter must be finite and > 0.
    NotPositive(&'static str),
    /// The named parameter must be finite.
    NotFinite(&'static str),
    /// Damping must be ≥ 0.
    NegativeDamping,
    /// A joint range must be finite with lo < hi.
    BadRange,
    /// solimp needs 0 < dmin ≤ dmax < 1 and 0 < midpoint < 1.
    BadSolimp,
    /// frame_skip must be in 1..=1000.
    BadFrameSkip,
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotPositive(n) => write!(f, "parameter {n} must be finite and positive"),
            Self::NotFinite(n) => write!(f, "parameter {n} must be finite"),
            Self::NegativeDamping => f.write_str("damping must not be negative"),
            Self::BadRange => f.write_str("a joint range must be finite with lo < hi"),
            Self::BadSolimp => f.write_str("solimp needs 0 < dmin <= dmax < 1 and 0 < mid < 1"),
            Self::BadFrameSkip => f.write_str("frame_skip must be between 1 and 1000"),
        }
    }
}

impl core::error::Error for ParamError {}
