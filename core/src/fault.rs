//! The fault catalog: the study's four machine faults as edits of [`ReacherParams`], with a
//! severity knob, any combination at once (coupled), and gradual onset (progressive).
//!
//! Spec syntax (also what [`FaultSpec`]'s `Display` writes):
//!
//! ```text
//! spec  := "normal" | fault ("+" fault)*
//! fault := kind ["@" severity] ["~" ramp_steps]
//! kind  := "rom" | "damping" | "actuator" | "structural"
//! ```
//!
//! Severity 1 (the default) is the study's preset, 0 is the healthy arm, and values between
//! or beyond interpolate or extrapolate the same edit (up to [`FaultKind::max_severity`]).
//! `~N` makes a fault progressive: its severity ramps linearly from 0 to the given value over
//! the first `N` env steps after onset. Examples: `rom`, `damping@0.5`, `rom+actuator`,
//! `structural@0.5~20000+damping`.

use crate::reacher::ReacherParams;
use core::fmt;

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

/// One fault with its severity and onset ramp.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Fault {
    /// Which fault.
    pub kind: FaultKind,
    /// How severe; 1 is the study's preset.
    pub severity: f64,
    /// Env steps over which severity ramps up from 0 (0 = abrupt).
    pub ramp_steps: u32,
}

impl Fault {
    /// The study's preset of `kind`, abrupt.
    pub const fn preset(kind: FaultKind) -> Self {
        Self {
            kind,
            severity: 1.0,
            ramp_steps: 0,
        }
    }

    /// Severity in effect `steps` env steps after onset.
    pub fn severity_at(&self, steps: u64) -> f64 {
        if self.ramp_steps == 0 || steps >= self.ramp_steps as u64 {
            self.severity
        } else {
            self.severity * steps as f64 / self.ramp_steps as f64
        }
    }
}

/// Any set of faults, each kind at most once; empty is the healthy arm.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FaultSpec {
    faults: [Option<Fault>; 4],
}

/// Why a fault spec was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SpecError {
    /// The spec is empty.
    Empty,
    /// A fault name is not one of `rom`, `damping`, `actuator`, `structural`.
    UnknownFault,
    /// A severity is not a number.
    BadSeverity,
    /// A severity is outside `[0, max_severity]` for its fault.
    SeverityOutOfRange(FaultKind),
    /// A ramp is not a whole number of steps.
    BadRamp,
    /// The same fault appears twice.
    Duplicate(FaultKind),
}

impl fmt::Display for SpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Empty => f.write_str("empty fault spec"),
            Self::UnknownFault => {
                f.write_str("unknown fault (expected normal, rom, damping, actuator or structural)")
            }
            Self::BadSeverity => f.write_str("severity after '@' is not a number"),
            Self::SeverityOutOfRange(k) => write!(
                f,
                "severity of {} must be between 0 and {}",
                k.name(),
                k.max_severity()
            ),
            Self::BadRamp => f.write_str("ramp after '~' must be a whole number of env steps"),
            Self::Duplicate(k) => write!(f, "fault {} given twice", k.name()),
        }
    }
}

impl core::error::Error for SpecError {}

impl FaultSpec {
    /// The healthy arm.
    pub const HEALTHY: Self = Self { faults: [None; 4] };

    /// The study's preset of one fault.
    pub const fn preset(kind: FaultKind) -> Self {
        let mut faults = [None; 4];
        faults[kind as usize] = Some(Fault::preset(kind));
        Self { faults }
    }

    /// Adds (or replaces) a fault, after checking its severity.
    pub fn with(mut self, fault: Fault) -> Result<Self, SpecError> {
        if !(fault.severity >= 0.0 && fault.severity <= fault.kind.max_severity()) {
            return Err(SpecError::SeverityOutOfRange(fault.kind));
        }
        self.faults[fault.kind as usize] = Some(fault);
        Ok(self)
    }

    /// Parses the syntax in the module docs.
    pub fn parse(spec: &str) -> Result<Self, SpecError> {
        let spec = spec.trim();
        if spec.is_empty() {
            return Err(SpecError::Empty);
        }
        if spec == "normal" || spec == "healthy" {
            return Ok(Self::HEALTHY);
        }
        let mut out = Self::HEALTHY;
        for part in spec.split('+') {
            let part = part.trim();
            let (head, ramp) = match part.split_once('~') {
                Some((h, r)) => (h, Some(r.trim())),
                None => (part, None),
            };
            let (name, sev) = match head.split_once('@') {
                Some((n, s)) => (n.trim(), Some(s.trim())),
                None => (head.trim(), None),
            };
            let kind = FaultKind::from_name(name).ok_or(SpecError::UnknownFault)?;
            if out.faults[kind as usize].is_some() {
                return Err(SpecError::Duplicate(kind));
            }
            let severity = match sev {
                Some(s) => s.parse::<f64>().map_err(|_| SpecError::BadSeverity)?,
                None => 1.0,
            };
            let ramp_steps = match ramp {
                Some(r) => r.parse::<u32>().map_err(|_| SpecError::BadRamp)?,
                None => 0,
            };
            out = out.with(Fault {
                kind,
                severity,
                ramp_steps,
            })?;
        }
        Ok(out)
    }

    /// The faults in the study's order.
    pub fn faults(&self) -> impl Iterator<Item = &Fault> {
        self.faults.iter().flatten()
    }

    /// True for the healthy arm.
    pub fn is_healthy(&self) -> bool {
        self.faults().next().is_none()
    }

    /// Env steps after onset until the parameters stop changing.
    pub fn settle_steps(&self) -> u64 {
        self.faults()
            .map(|f| f.ramp_steps as u64)
            .max()
            .unwrap_or(0)
    }

    /// The arm `steps` env steps after the faults' onset, starting from `base`.
    pub fn params_at(&self, base: &ReacherParams, steps: u64) -> ReacherParams {
        let mut p = *base;
        for f in self.faults() {
            f.kind.apply(&mut p, f.severity_at(steps));
        }
        p
    }
}

impl fmt::Display for FaultSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_healthy() {
            return f.write_str("normal");
        }
        for (i, x) in self.faults().enumerate() {
            if i > 0 {
                f.write_str("+")?;
            }
            f.write_str(x.kind.name())?;
            if x.severity != 1.0 {
                write!(f, "@{}", x.severity)?;
            }
            if x.ramp_steps != 0 {
                write!(f, "~{}", x.ramp_steps)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::string::ToString;

    const H: ReacherParams = ReacherParams::HEALTHY;

    #[test]
    fn presets_are_the_studys() {
        let p = FaultSpec::parse("rom").unwrap().params_at(&H, 0);
        assert_eq!(p.joint_range[1], Some([-1.0, 1.0]));
        let p = FaultSpec::parse("damping").unwrap().params_at(&H, 0);
        assert_eq!(p.damping, [1.0, 5.0]);
        let p = FaultSpec::parse("actuator").unwrap().params_at(&H, 0);
        assert_eq!(p.gear, [100.0, 100.0]);
        let p = FaultSpec::parse("structural").unwrap().params_at(&H, 0);
        assert_eq!(p.link1_bend, core::f64::consts::FRAC_PI_4);
        let f = p.fingertip_in_link1();
        assert!((f[0] - 0.0777817459305).abs() < 1e-12 && (f[1] - 0.0777817459305).abs() < 1e-12);
        assert_eq!(FaultSpec::parse("normal").unwrap().params_at(&H, 0), H);
    }

    #[test]
    fn severity_coupling_and_progression() {
        let s = FaultSpec::parse("damping@0.5 + actuator~100").unwrap();
        let p0 = s.params_at(&H, 0);
        assert_eq!(p0.damping[1], 3.0);
        assert_eq!(p0.gear, [200.0, 200.0]);
        let p50 = s.params_at(&H, 50);
        assert_eq!(p50.gear, [150.0, 150.0]);
        assert_eq!(s.params_at(&H, 1000).gear, [100.0, 100.0]);
        assert_eq!(s.settle_steps(), 100);
        assert_eq!(s.to_string(), "damping@0.5+actuator~100");
        assert_eq!(FaultSpec::parse(&s.to_string()).unwrap(), s);
        assert_eq!(FaultSpec::parse("rom@0").unwrap().params_at(&H, 0), H);
    }

    #[test]
    fn bad_specs_are_rejected() {
        assert_eq!(FaultSpec::parse(""), Err(SpecError::Empty));
        assert_eq!(FaultSpec::parse("romm"), Err(SpecError::UnknownFault));
        assert_eq!(FaultSpec::parse("rom+"), Err(SpecError::UnknownFault));
        assert_eq!(FaultSpec::parse("rom@x"), Err(SpecError::BadSeverity));
        assert_eq!(
            FaultSpec::parse("rom@nan"),
            Err(SpecError::SeverityOutOfRange(FaultKind::ReducedRange))
        );
        assert_eq!(
            FaultSpec::parse("rom@1.5"),
            Err(SpecError::SeverityOutOfRange(FaultKind::ReducedRange))
        );
        assert_eq!(
            FaultSpec::parse("damping@-1"),
            Err(SpecError::SeverityOutOfRange(FaultKind::IncreasedDamping))
        );
        assert_eq!(FaultSpec::parse("rom~-3"), Err(SpecError::BadRamp));
        assert_eq!(
            FaultSpec::parse("rom+rom@0.5"),
            Err(SpecError::Duplicate(FaultKind::ReducedRange))
        );
    }

    #[test]
    fn every_valid_severity_is_simulable() {
        for k in FaultKind::ALL {
            for i in 0..=10 {
                let f = Fault {
                    kind: k,
                    severity: k.max_severity() * i as f64 / 10.0,
                    ramp_steps: 0,
                };
                let p = FaultSpec::HEALTHY.with(f).unwrap().params_at(&H, 0);
                assert_eq!(p.validate(), Ok(()), "{k:?} {i}");
            }
        }
    }
}
