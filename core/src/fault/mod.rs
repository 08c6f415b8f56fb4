//! The fault catalog: any change of the arm a user can describe, as edits of
//! [`ReacherParams`] applied left to right, each with a severity and an optional onset ramp.
//!
//! Spec syntax (also what [`FaultSpec`]'s `Display` writes):
//!
//! ```text
//! spec    := "normal" | item ("+" item)*
//! item    := change ["@" severity] ["~" ramp_steps] | "targets=" ("reachable" | "gymnasium")
//! change  := kind | preset | edit
//! kind    := "rom" | "damping" | "actuator" | "structural"      the study's text
//! preset  := "rom-xml" | "damping-xml" | "actuator-xml"         the study's code
//!          | "structural-xml" | "structural-l-xml"
//! edit    := field ["[" index "]"] "=" value                    see `edit`
//! ```
//!
//! - [`FaultKind`]: the text's four faults; severity 1 (the default) is the study's preset, 0
//!   the healthy arm, values between or beyond scale the same edit (up to its
//!   [`FaultKind::max_severity`]). These names resolve exactly as before edits existed.
//! - [`Preset`]: the faults as the authors' XML files have them.
//! - [`Edit`]: one parameter, e.g. `gear[0]=150`, `damping=10`, `range[1]=-0.5:0.5`,
//!   `link_radius=0.1`, `bend=-30deg`; at severity `s` it moves the parameter `s` of the way
//!   from its current value to the one written.
//! - `~N` makes an item progressive: its severity ramps linearly from 0 over the first `N` env
//!   steps after onset.
//! - `targets=reachable` draws gymnasium's targets but redraws those the faulted arm cannot
//!   reach (see [`crate::reacher::reach`]); the default is gymnasium's draw.
//!
//! Examples: `rom`, `damping@0.5`, `rom+actuator`, `structural@0.5~20000+damping`,
//! `gear[0]=150+damping=10@0.5`, `rom-xml+targets=reachable`.

mod edit;
mod kind;
mod preset;

pub use edit::{Edit, EditError, FIELD_NAMES, Field, Value, Which};
pub use kind::FaultKind;
pub use preset::Preset;

use crate::reacher::{ParamError, ReacherParams};
use core::fmt;

/// Most items one spec holds.
pub const MAX_FAULTS: usize = 16;

/// Largest severity of a preset or an edit (a kind has its own [`FaultKind::max_severity`]).
pub const MAX_EDIT_SEVERITY: f64 = 100.0;

/// What one item of a spec changes.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Change {
    /// One of the study's text faults.
    Kind(FaultKind),
    /// One of the study's coded faults.
    Preset(Preset),
    /// One parameter.
    Set(Edit),
}

impl Change {
    /// The largest severity this change takes.
    pub fn max_severity(&self) -> f64 {
        match self {
            Self::Kind(k) => k.max_severity(),
            _ => MAX_EDIT_SEVERITY,
        }
    }

    /// Applies the change at severity `s`.
    pub fn apply(&self, p: &mut ReacherParams, s: f64) {
        match self {
            Self::Kind(k) => k.apply(p, s),
            Self::Preset(pr) => pr.edits().iter().for_each(|e| e.apply(p, s)),
            Self::Set(e) => e.apply(p, s),
        }
    }
}

/// One item with its severity and onset ramp.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Fault {
    /// What changes.
    pub change: Change,
    /// How severe; 1 is the change as named or written.
    pub severity: f64,
    /// Env steps over which severity ramps up from 0 (0 = abrupt).
    pub ramp_steps: u32,
}

impl Fault {
    /// The study's preset of `kind`, abrupt.
    pub const fn preset(kind: FaultKind) -> Self {
        Self::abrupt(Change::Kind(kind))
    }

    /// `change` at severity 1, abrupt.
    pub const fn abrupt(change: Change) -> Self {
        Self {
            change,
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

/// Where episode targets come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Targets {
    /// gymnasium's draw: uniform in the disc of radius 0.2, whatever the arm can reach.
    #[default]
    Gymnasium,
    /// gymnasium's draw, redrawn until the arm can reach the target.
    Reachable,
}

/// Any list of faults, applied left to right; empty is the healthy arm.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FaultSpec {
    faults: [Option<Fault>; MAX_FAULTS],
    targets: Targets,
}

impl Default for FaultSpec {
    fn default() -> Self {
        Self::HEALTHY
    }
}

/// Why a spec was rejected: the reason and where (`span` is a byte range of the input).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SpecError {
    /// The reason.
    pub reason: Reason,
    /// Byte range of the offending item in the parsed text.
    pub span: (usize, usize),
}

/// What is wrong with a spec.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Reason {
    /// The spec (or an item) is empty.
    Empty,
    /// Not a fault name.
    UnknownFault,
    /// A malformed edit.
    Edit(EditError),
    /// A severity is not a number.
    BadSeverity,
    /// A severity is outside `[0, max]`.
    SeverityOutOfRange(f64),
    /// A ramp is not a whole number of steps.
    BadRamp,
    /// `@` or `~` on a field that cannot change gradually.
    NotGradual(Field),
    /// The same kind or preset twice, or `targets` twice.
    Duplicate,
    /// More than [`MAX_FAULTS`] items.
    TooMany,
    /// `targets=` is neither `reachable` nor `gymnasium`.
    BadTargets,
    /// The resulting arm cannot be simulated.
    Params(ParamError),
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Empty => f.write_str("empty fault spec or item"),
            Self::UnknownFault => f.write_str(
                "unknown fault (normal, rom, damping, actuator, structural, rom-xml, \
                 damping-xml, actuator-xml, structural-xml, structural-l-xml, or FIELD=VALUE)",
            ),
            Self::Edit(e) => write!(f, "{e}"),
            Self::BadSeverity => f.write_str("severity after '@' is not a number"),
            Self::SeverityOutOfRange(max) => write!(f, "severity must be between 0 and {max}"),
            Self::BadRamp => f.write_str("ramp after '~' must be a whole number of env steps"),
            Self::NotGradual(fl) => write!(f, "{} takes no '@' or '~'", fl.name()),
            Self::Duplicate => f.write_str("given twice"),
            Self::TooMany => write!(f, "more than {MAX_FAULTS} items"),
            Self::BadTargets => f.write_str("targets must be reachable or gymnasium"),
            Self::Params(e) => write!(f, "not a simulable arm: {e}"),
        }
    }
}

impl fmt::Display for SpecError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} (at bytes {}..{})",
            self.reason, self.span.0, self.span.1
        )
    }
}

impl core::error::Error for SpecError {}

impl SpecError {
    /// The error with the offending item quoted from `spec` (the text that was parsed).
    pub fn in_context<'a>(&'a self, spec: &'a str) -> impl fmt::Display + 'a {
        InContext { e: self, spec }
    }
}

struct InContext<'a> {
    e: &'a SpecError,
    spec: &'a str,
}

impl fmt::Display for InContext<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.spec.get(self.e.span.0..self.e.span.1) {
            Some(item) if !item.trim().is_empty() && item.len() < self.spec.len() => {
                write!(f, "{:?}: {}", item.trim(), self.e.reason)
            }
            _ => write!(f, "{}", self.e.reason),
        }
    }
}

/// Splits at `+` except inside an exponent (`1e+3`), giving byte ranges.
fn items(spec: &str) -> impl Iterator<Item = (usize, usize)> + '_ {
    let b = spec.as_bytes();
    let mut start = 0;
    let mut i = 0;
    core::iter::from_fn(move || {
        if start > b.len() {
            return None;
        }
        while i < b.len() {
            let exponent = i >= 2
                && matches!(b[i - 1], b'e' | b'E')
                && (b[i - 2].is_ascii_digit() || b[i - 2] == b'.');
            if b[i] == b'+' && !exponent {
                let item = (start, i);
                i += 1;
                start = i;
                return Some(item);
            }
            i += 1;
        }
        let item = (start, b.len());
        start = b.len() + 1;
        Some(item)
    })
}

impl FaultSpec {
    /// The healthy arm, gymnasium's targets.
    pub const HEALTHY: Self = Self {
        faults: [None; MAX_FAULTS],
        targets: Targets::Gymnasium,
    };

    /// The study's preset of one fault.
    pub const fn preset(kind: FaultKind) -> Self {
        let mut faults = [None; MAX_FAULTS];
        faults[0] = Some(Fault::preset(kind));
        Self {
            faults,
            targets: Targets::Gymnasium,
        }
    }

    /// Appends a fault after checking its severity, duplicates and capacity.
    pub fn with(mut self, fault: Fault) -> Result<Self, Reason> {
        let max = fault.change.max_severity();
        if !(fault.severity >= 0.0 && fault.severity <= max) {
            return Err(Reason::SeverityOutOfRange(max));
        }
        if let Change::Set(e) = fault.change
            && !e.field.is_gradual()
            && (fault.severity != 1.0 || fault.ramp_steps != 0)
        {
            return Err(Reason::NotGradual(e.field));
        }
        let named = |c: &Change| !matches!(c, Change::Set(_));
        if named(&fault.change) && self.faults().any(|f| f.change == fault.change) {
            return Err(Reason::Duplicate);
        }
        let slot = self
            .faults
            .iter_mut()
            .find(|f| f.is_none())
            .ok_or(Reason::TooMany)?;
        *slot = Some(fault);
        Ok(self)
    }

    /// The same faults with `targets`.
    pub const fn with_targets(mut self, targets: Targets) -> Self {
        self.targets = targets;
        self
    }

    /// Parses the syntax in the module docs and checks the arm it makes from the healthy one.
    pub fn parse(spec: &str) -> Result<Self, SpecError> {
        let whole = (0, spec.len());
        if spec.trim().is_empty() {
            return Err(SpecError {
                reason: Reason::Empty,
                span: whole,
            });
        }
        let mut out = Self::HEALTHY;
        let mut targets_given = false;
        for span in items(spec) {
            let err = |reason| SpecError { reason, span };
            let item = spec.get(span.0..span.1).unwrap_or("").trim();
            if item.is_empty() {
                return Err(err(Reason::Empty));
            }
            if item == "normal" || item == "healthy" {
                continue;
            }
            if let Some(t) = item.strip_prefix("targets") {
                let t = t.trim_start();
                if let Some(v) = t.strip_prefix('=') {
                    if targets_given {
                        return Err(err(Reason::Duplicate));
                    }
                    targets_given = true;
                    out.targets = match v.trim() {
                        "reachable" => Targets::Reachable,
                        "gymnasium" => Targets::Gymnasium,
                        _ => return Err(err(Reason::BadTargets)),
                    };
                    continue;
                }
            }
            let (head, ramp) = match item.split_once('~') {
                Some((h, r)) => (h, Some(r.trim())),
                None => (item, None),
            };
            let (body, sev) = match head.split_once('@') {
                Some((b, s)) => (b.trim(), Some(s.trim())),
                None => (head.trim(), None),
            };
            let change = if body.contains('=') {
                Change::Set(Edit::parse(body).map_err(|e| err(Reason::Edit(e)))?)
            } else if let Some(k) = FaultKind::from_name(body) {
                Change::Kind(k)
            } else if let Some(p) = Preset::from_name(body) {
                Change::Preset(p)
            } else {
                return Err(err(Reason::UnknownFault));
            };
            let severity = match sev {
                Some(s) => s.parse::<f64>().map_err(|_| err(Reason::BadSeverity))?,
                None => 1.0,
            };
            let ramp_steps = match ramp {
                Some(r) => r.parse::<u32>().map_err(|_| err(Reason::BadRamp))?,
                None => 0,
            };
            out = out
                .with(Fault {
                    change,
                    severity,
                    ramp_steps,
                })
                .map_err(err)?;
        }
        out.check(&ReacherParams::HEALTHY).map_err(|e| SpecError {
            reason: Reason::Params(e),
            span: whole,
        })?;
        Ok(out)
    }

    /// Checks that the arm is simulable from `base` at onset and once settled.
    pub fn check(&self, base: &ReacherParams) -> Result<(), ParamError> {
        self.params_at(base, 0).validate()?;
        self.params_at(base, self.settle_steps()).validate()
    }

    /// The edits that turn `base` into `target`, so that `params_at(base, 0) == target`
    /// (how an arm file becomes a spec).
    pub fn between(base: &ReacherParams, target: &ReacherParams) -> Result<Self, Reason> {
        target.validate().map_err(Reason::Params)?;
        let mut out = Self::HEALTHY;
        let mut set = |field, value| -> Result<(), Reason> {
            out = out.with(Fault::abrupt(Change::Set(Edit { field, value })))?;
            Ok(())
        };
        type Ctor = fn(Which) -> Field;
        let pairs: [(Ctor, [f64; 2], [f64; 2]); 5] = [
            (Field::Damping, base.damping, target.damping),
            (Field::Armature, base.armature, target.armature),
            (Field::Gear, base.gear, target.gear),
            (
                Field::FingertipPos,
                base.fingertip_pos,
                target.fingertip_pos,
            ),
            (Field::Solref, base.solref, target.solref),
        ];
        for (field, a, b) in pairs {
            match (a[0] != b[0], a[1] != b[1]) {
                (true, true) => set(field(Which::All), Value::Two(b))?,
                (true, false) => set(field(Which::One(0)), Value::Num(b[0]))?,
                (false, true) => set(field(Which::One(1)), Value::Num(b[1]))?,
                (false, false) => {}
            }
        }
        for j in 0..2 {
            if base.joint_range[j] != target.joint_range[j] {
                let v = target.joint_range[j].map_or(Value::Off, Value::Two);
                set(Field::Range(Which::One(j as u8)), v)?;
            }
        }
        let scalars = [
            (Field::CtrlLimit, base.ctrl_limit, target.ctrl_limit),
            (Field::Link0Length, base.link0_length, target.link0_length),
            (Field::Link1Length, base.link1_length, target.link1_length),
            (Field::LinkRadius, base.link_radius, target.link_radius),
            (
                Field::FingertipRadius,
                base.fingertip_radius,
                target.fingertip_radius,
            ),
            (Field::Bend, base.link1_bend, target.link1_bend),
            (Field::Density, base.density, target.density),
            (Field::Timestep, base.timestep, target.timestep),
            (
                Field::FrameSkip,
                base.frame_skip as f64,
                target.frame_skip as f64,
            ),
        ];
        for (field, a, b) in scalars {
            if a != b {
                set(field, Value::Num(b))?;
            }
        }
        if base.link1_kink != target.link1_kink {
            set(
                Field::Kink,
                target.link1_kink.map_or(Value::Off, Value::Two),
            )?;
        }
        for i in 0..5 {
            if base.solimp[i] != target.solimp[i] {
                set(
                    Field::Solimp(Which::One(i as u8)),
                    Value::Num(target.solimp[i]),
                )?;
            }
        }
        Ok(out)
    }

    /// The items in the order they apply.
    pub fn faults(&self) -> impl Iterator<Item = &Fault> {
        self.faults.iter().flatten()
    }

    /// Where targets come from.
    pub fn targets(&self) -> Targets {
        self.targets
    }

    /// True for the healthy arm (whatever the targets).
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
            f.change.apply(&mut p, f.severity_at(steps));
        }
        p
    }
}

impl fmt::Display for Change {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Kind(k) => f.write_str(k.name()),
            Self::Preset(p) => f.write_str(p.name()),
            Self::Set(e) => write!(f, "{e}"),
        }
    }
}

impl fmt::Display for FaultSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let reachable = self.targets == Targets::Reachable;
        if self.is_healthy() && !reachable {
            return f.write_str("normal");
        }
        for (i, x) in self.faults().enumerate() {
            if i > 0 {
                f.write_str("+")?;
            }
            write!(f, "{}", x.change)?;
            if x.severity != 1.0 {
                write!(f, "@{}", x.severity)?;
            }
            if x.ramp_steps != 0 {
                write!(f, "~{}", x.ramp_steps)?;
            }
        }
        if reachable {
            if !self.is_healthy() {
                f.write_str("+")?;
            }
            f.write_str("targets=reachable")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
