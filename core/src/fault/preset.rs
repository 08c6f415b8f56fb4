//! The study's faults as its code has them: the fault XMLs of the authors' repository
//! (zahinsufiyan/Flow-Networks-Fault-Adaptation, `custom_gym_envs/envs/reacher/xml/`), which
//! differ from its text (see [`super::FaultKind`] for the text's four).

use super::edit::{Edit, Field, Value, Which};
use core::f64::consts::FRAC_PI_2;

/// One of the study's coded faults: a fixed list of edits sharing one severity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Preset {
    /// `ReacherEnv_v2_HipRom.xml`: joint 1's range ±0.5 rad (text: ±1).
    RomXml,
    /// `ReacherEnv_v3_Damping.xml`: damping 10 on both joints (text: joint 1 → 5).
    DampingXml,
    /// `ReacherEnv_v4_ActuatorFault.xml`: gear 50 on both motors (text: 100).
    ActuatorXml,
    /// `ReacherEnv_v5_StructDamage.xml`: both link capsules radius 0.1 (text: a 45° bend).
    StructuralXml,
    /// `ReacherEnv_v1_StructDamage2.xml`: link 1 L-shaped, half along, half at 90°.
    StructuralLXml,
}

const fn set(field: Field, value: Value) -> Edit {
    Edit { field, value }
}

const ROM: [Edit; 1] = [set(Field::Range(Which::One(1)), Value::Two([-0.5, 0.5]))];
const DAMPING: [Edit; 1] = [set(Field::Damping(Which::All), Value::Num(10.0))];
const ACTUATOR: [Edit; 1] = [set(Field::Gear(Which::All), Value::Num(50.0))];
const STRUCTURAL: [Edit; 1] = [set(Field::LinkRadius, Value::Num(0.1))];
const STRUCTURAL_L: [Edit; 1] = [set(Field::Kink, Value::Two([0.5, FRAC_PI_2]))];

impl Preset {
    /// All of them.
    pub const ALL: [Preset; 5] = [
        Self::RomXml,
        Self::DampingXml,
        Self::ActuatorXml,
        Self::StructuralXml,
        Self::StructuralLXml,
    ];

    /// The name in specs.
    pub const fn name(self) -> &'static str {
        match self {
            Self::RomXml => "rom-xml",
            Self::DampingXml => "damping-xml",
            Self::ActuatorXml => "actuator-xml",
            Self::StructuralXml => "structural-xml",
            Self::StructuralLXml => "structural-l-xml",
        }
    }

    /// What it changes, in words.
    pub const fn description(self) -> &'static str {
        match self {
            Self::RomXml => "the study's ROM XML: joint1 range [-3, 3] -> [-0.5, 0.5] rad",
            Self::DampingXml => "the study's damping XML: damping 1 -> 10 on both joints",
            Self::ActuatorXml => "the study's actuator XML: gear 200 -> 50 on both motors",
            Self::StructuralXml => {
                "the study's structural XML: both links radius 0.01 -> 0.1 m (heavy links)"
            }
            Self::StructuralLXml => {
                "the study's second structural XML: link1 L-shaped (0.05 m, then 0.05 m at 90°)"
            }
        }
    }

    /// Parses a name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The edits, applied in order at the preset's severity.
    pub const fn edits(self) -> &'static [Edit] {
        match self {
            Self::RomXml => &ROM,
            Self::DampingXml => &DAMPING,
            Self::ActuatorXml => &ACTUATOR,
            Self::StructuralXml => &STRUCTURAL,
            Self::StructuralLXml => &STRUCTURAL_L,
        }
    }
}
