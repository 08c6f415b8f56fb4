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
    /// `None` (healthy): link 1 is one straight capsule. `Some([f, a])`: two capsules, the
    /// first along x for `f · link1_length`, the second turned by `a` rad for the rest (the
    /// study authors' L-shaped link is `[0.5, π/2]`). Both turn with [`Self::link1_bend`].
    pub link1_kink: Option<[f64; 2]>,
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
        link1_kink: None,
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

    /// Checks that the parameters describe a simulable arm; the error names the field.
    pub fn validate(&self) -> Result<(), ParamError> {
        let positive = [
            ("armature[0]", self.armature[0]),
            ("armature[1]", self.armature[1]),
            ("link0_length", self.link0_length),
            ("link1_length", self.link1_length),
            ("link_radius", self.link_radius),
            ("fingertip_radius", self.fingertip_radius),
            ("density", self.density),
            ("timestep", self.timestep),
            ("ctrl_limit", self.ctrl_limit),
            ("solref[0]", self.solref[0]),
            ("solref[1]", self.solref[1]),
            ("solimp[2]", self.solimp[2]),
            ("solimp[4]", self.solimp[4]),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(ParamError::NotPositive(name));
            }
        }
        // A motor may be weak, dead (0) or wired backwards (< 0): all physical.
        let finite = [
            ("gear[0]", self.gear[0]),
            ("gear[1]", self.gear[1]),
            ("fingertip_pos[0]", self.fingertip_pos[0]),
            ("fingertip_pos[1]", self.fingertip_pos[1]),
            ("link1_bend", self.link1_bend),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                return Err(ParamError::NotFinite(name));
            }
        }
        for (name, v) in [
            ("damping[0]", self.damping[0]),
            ("damping[1]", self.damping[1]),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError::Negative(name));
            }
        }
        for (name, r) in [
            ("range[0]", self.joint_range[0]),
            ("range[1]", self.joint_range[1]),
        ] {
            if let Some([lo, hi]) = r
                && !(lo.is_finite() && hi.is_finite() && lo < hi)
            {
                return Err(ParamError::BadRange(name));
            }
        }
        if let Some([f, a]) = self.link1_kink
            && !(f > 0.0 && f < 1.0 && a.is_finite())
        {
            return Err(ParamError::BadKink);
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
    /// The named damping must be finite and ≥ 0.
    Negative(&'static str),
    /// The named joint range must be finite with lo < hi.
    BadRange(&'static str),
    /// `link1_kink` needs a fraction in (0, 1) and a finite angle.
    BadKink,
    /// solimp needs 0 < dmin ≤ dmax < 1 and 0 < midpoint < 1.
    BadSolimp,
    /// frame_skip must be in 1..=1000.
    BadFrameSkip,
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotPositive(n) => write!(f, "{n} must be finite and positive"),
            Self::NotFinite(n) => write!(f, "{n} must be finite"),
            Self::Negative(n) => write!(f, "{n} must be finite and not negative"),
            Self::BadRange(n) => write!(f, "{n} must be finite with lo < hi"),
            Self::BadKink => f.write_str("kink needs a fraction in (0, 1) and a finite angle"),
            Self::BadSolimp => f.write_str("solimp needs 0 < dmin <= dmax < 1 and 0 < mid < 1"),
            Self::BadFrameSkip => f.write_str("frame_skip must be between 1 and 1000"),
        }
    }
}

impl core::error::Error for ParamError {}
