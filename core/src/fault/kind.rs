//! The study's four faults as its text describes them, each scaled by a severity.

use crate::reacher::ReacherParams;

/// One of the study's faults.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FaultKind {
    /// Reduced range of motion: joint 1's range shrinks, ±3 → ±1 rad at severity 1.
    ReducedRange,
    /// Increased damping: joint 1's damping grows, 1 → 5 at severity 1.
    IncreasedDamping,
    /// Actuator damage: both motors' gear drops, 200 → 100 at severity 1.
    ActuatorDamage,
    /// Structural damage: link 1 and the fingertip bend about joint 1's axis, 45° at severity 1.
    StructuralDamage,
}

impl FaultKind {
    /// All four, in the study's order.
    pub const ALL: [FaultKind; 4] = [
        Self::ReducedRange,
        Self::IncreasedDamping,
        Self::ActuatorDamage,
        Self::StructuralDamage,
    ];

    /// The name used in specs and env names.
    pub const fn name(self) -> &'static str {
        match self {
            Self::ReducedRange => "rom",
            Self::IncreasedDamping => "damping",
            Self::ActuatorDamage => "actuator",
            Self::StructuralDamage => "structural",
        }
    }

    /// The study's description.
    pub const fn description(self) -> &'static str {
        match self {
            Self::ReducedRange => "reduced range of motion: joint1 range [-3, 3] -> [-1, 1] rad",
            Self::IncreasedDamping => "increased damping: joint1 damping 1 -> 5",
            Self::ActuatorDamage => "actuator damage: gear 200 -> 100 on both motors",
            Self::StructuralDamage => "structural damage: link1 bent 45 degrees about joint1",
        }
    }

    /// Parses a name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The largest severity that still describes a simulable arm.
    pub const fn max_severity(self) -> f64 {
        match self {
            Self::ReducedRange => 1.4,
            Self::IncreasedDamping => 20.0,
            Self::ActuatorDamage => 1.9,
            Self::StructuralDamage => 4.0,
        }
    }

    /// Applies this fault at `severity` to `p` (relative to `p`'s own values).
    pub fn apply(self, p: &mut ReacherParams, severity: f64) {
        match self {
            Self::ReducedRange => {
                if let Some(r) = p.joint_range[1].as_mut() {
                    let scale = 1.0 - severity * 2.0 / 3.0;
                    *r = [r[0] * scale, r[1] * scale];
                }
            }
            Self::IncreasedDamping => p.damping[1] *= 1.0 + 4.0 * severity,
            Self::ActuatorDamage => {
                let scale = 1.0 - 0.5 * severity;
                p.gear = [p.gear[0] * scale, p.gear[1] * scale];
            }
            Self::StructuralDamage => p.link1_bend += severity * core::f64::consts::FRAC_PI_4,
        }
    }
}
