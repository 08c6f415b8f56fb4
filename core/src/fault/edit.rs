//! Per-parameter edits: `field[index]=value`, any [`ReacherParams`] field a fault can change.
//!
//! ```text
//! edit  := field ["[" index "]"] "=" value
//! value := number | number "," number          per-joint fields, fingertip_pos, solref
//!        | lo ":" hi | "none"                   range (none = unlimited)
//!        | fraction ":" angle | "none"          kink (none = one straight capsule)
//! angle := number ["deg"]                       bend and kink angles; radians without "deg"
//! ```
//!
//! Without an index an edit sets every entry of an array field (`damping=10` is both joints);
//! `a,b` sets each entry of a two-entry field. At severity `s` an edit moves the parameter
//! from its current value `v` to `v + s·(target − v)`: `@0.5` is half-way, `~N` ramps it.
//! A limit or kink that the arm does not have yet appears whole as soon as `s > 0`.

use crate::reacher::ReacherParams;
use core::f64::consts::PI;
use core::fmt;

/// Which entries of an array field an edit sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Which {
    /// Every entry.
    All,
    /// One entry.
    One(u8),
}

/// A parameter an edit can set (the fields of [`ReacherParams`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Field {
    /// Joint range (`joint_range`).
    Range(Which),
    /// Joint damping.
    Damping(Which),
    /// Joint armature.
    Armature(Which),
    /// Motor gear.
    Gear(Which),
    /// Control clip.
    CtrlLimit,
    /// Link 0's length.
    Link0Length,
    /// Link 1's length.
    Link1Length,
    /// Both links' capsule radius.
    LinkRadius,
    /// Fingertip sphere radius.
    FingertipRadius,
    /// Fingertip position in link 1's frame before the bend.
    FingertipPos(Which),
    /// Bend of link 1 (`link1_bend`).
    Bend,
    /// Kink of link 1 (`link1_kink`).
    Kink,
    /// Density the masses come from.
    Density,
    /// Joint-limit solref.
    Solref(Which),
    /// Joint-limit solimp.
    Solimp(Which),
    /// Physics time step.
    Timestep,
    /// Physics steps per env step.
    FrameSkip,
}

/// A field's kind of value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Shape {
    /// One number per entry; `len` entries (1 = a scalar).
    Numbers { len: u8 },
    /// A joint range per entry.
    Range,
    /// `fraction:angle` or none.
    Kink,
}

/// The field names edits use, with the entry count of each (for messages and `--list`).
pub const FIELD_NAMES: [&str; 17] = [
    "range",
    "damping",
    "armature",
    "gear",
    "ctrl_limit",
    "link0_length",
    "link1_length",
    "link_radius",
    "fingertip_radius",
    "fingertip_pos",
    "bend",
    "kink",
    "density",
    "solref",
    "solimp",
    "timestep",
    "frame_skip",
];

impl Field {
    /// The name in edits (and `Display`).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Range(_) => "range",
            Self::Damping(_) => "damping",
            Self::Armature(_) => "armature",
            Self::Gear(_) => "gear",
            Self::CtrlLimit => "ctrl_limit",
            Self::Link0Length => "link0_length",
            Self::Link1Length => "link1_length",
            Self::LinkRadius => "link_radius",
            Self::FingertipRadius => "fingertip_radius",
            Self::FingertipPos(_) => "fingertip_pos",
            Self::Bend => "bend",
            Self::Kink => "kink",
            Self::Density => "density",
            Self::Solref(_) => "solref",
            Self::Solimp(_) => "solimp",
            Self::Timestep => "timestep",
            Self::FrameSkip => "frame_skip",
        }
    }

    /// What the value looks like, for error messages.
    pub const fn expects(self) -> &'static str {
        match self {
            Self::Range(_) => "range expects lo:hi (rad, lo < hi) or none",
            Self::Kink => "kink expects fraction:angle (angle in rad, or with deg) or none",
            Self::Bend => "bend expects a number (rad, or with deg)",
            Self::FrameSkip => "frame_skip expects a whole number from 1 to 1000",
            Self::Solimp(Which::All) => "solimp needs an index: solimp[0..4]=number",
            Self::Damping(Which::All)
            | Self::Armature(Which::All)
            | Self::Gear(Which::All)
            | Self::FingertipPos(Which::All)
            | Self::Solref(Which::All) => "expects a number, or two separated by a comma",
            _ => "expects a number",
        }
    }

    fn shape(self) -> Shape {
        match self {
            Self::Range(_) => Shape::Range,
            Self::Kink => Shape::Kink,
            Self::Damping(_)
            | Self::Armature(_)
            | Self::Gear(_)
            | Self::FingertipPos(_)
            | Self::Solref(_) => Shape::Numbers { len: 2 },
            Self::Solimp(_) => Shape::Numbers { len: 5 },
            _ => Shape::Numbers { len: 1 },
        }
    }

    /// Looks a field up by name (`link1_bend`, `link1_kink` and `joint_range` are aliases).
    pub fn from_name(name: &str, which: Which) -> Option<Self> {
        Some(match name {
            "range" | "joint_range" => Self::Range(which),
            "damping" => Self::Damping(which),
            "armature" => Self::Armature(which),
            "gear" => Self::Gear(which),
            "fingertip_pos" => Self::FingertipPos(which),
            "solref" => Self::Solref(which),
            "solimp" => Self::Solimp(which),
            _ => {
                if which != Which::All {
                    return None;
                }
                match name {
                    "ctrl_limit" => Self::CtrlLimit,
                    "link0_length" => Self::Link0Length,
                    "link1_length" => Self::Link1Length,
                    "link_radius" => Self::LinkRadius,
                    "fingertip_radius" => Self::FingertipRadius,
                    "bend" | "link1_bend" => Self::Bend,
                    "kink" | "link1_kink" => Self::Kink,
                    "density" => Self::Density,
                    "timestep" => Self::Timestep,
                    "frame_skip" => Self::FrameSkip,
                    _ => return None,
                }
            }
        })
    }

    /// Entries of this field (1 for scalars).
    pub fn entries(self) -> u8 {
        match self.shape() {
            Shape::Numbers { len } => len,
            Shape::Range => 2,
            Shape::Kink => 1,
        }
    }

    fn which(self) -> Which {
        match self {
            Self::Range(w)
            | Self::Damping(w)
            | Self::Armature(w)
            | Self::Gear(w)
            | Self::FingertipPos(w)
            | Self::Solref(w)
            | Self::Solimp(w) => w,
            _ => Which::All,
        }
    }

    /// Whether `@` and `~` mean something for this field.
    pub fn is_gradual(self) -> bool {
        self != Self::FrameSkip
    }
}

/// What an edit sets its field to.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Value {
    /// One number for every selected entry.
    Num(f64),
    /// Two numbers: one per entry, a range `lo:hi`, or a kink `fraction:angle`.
    Two([f64; 2]),
    /// No limit (range) or no kink.
    Off,
}

/// One parameter edit.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Edit {
    /// The field.
    pub field: Field,
    /// Its new value.
    pub value: Value,
}

/// Why an edit was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum EditError {
    /// No field of that name (or an index on a scalar field).
    UnknownField,
    /// The index is past the field's entries.
    BadIndex(Field),
    /// The value does not fit the field (message: [`Field::expects`]).
    BadValue(Field),
    /// A value is NaN or infinite.
    NotFinite,
}

impl fmt::Display for EditError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UnknownField => {
                f.write_str("unknown parameter (one of ")?;
                for (i, n) in FIELD_NAMES.iter().enumerate() {
                    if i > 0 {
                        f.write_str(", ")?;
                    }
                    f.write_str(n)?;
                }
                f.write_str(")")
            }
            Self::BadIndex(fl) => write!(
                f,
                "{} has {} entries: index 0 to {}",
                fl.name(),
                fl.entries(),
                fl.entries() - 1
            ),
            Self::BadValue(fl) => {
                let e = fl.expects();
                if e.starts_with("expects") {
                    write!(f, "{} {e}", fl.name())
                } else {
                    f.write_str(e)
                }
            }
            Self::NotFinite => f.write_str("values must be finite numbers"),
        }
    }
}

fn number(s: &str) -> Result<f64, EditError> {
    let v: f64 = s.trim().parse().map_err(|_| EditError::NotFinite)?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(EditError::NotFinite)
    }
}

fn angle(s: &str) -> Result<f64, EditError> {
    let s = s.trim();
    match s.strip_suffix("deg") {
        Some(d) => Ok(number(d)? * PI / 180.0),
        None => number(s),
    }
}

impl Edit {
    /// Parses `field[index]=value`.
    pub fn parse(text: &str) -> Result<Self, EditError> {
        let (lhs, rhs) = text.split_once('=').ok_or(EditError::UnknownField)?;
        let lhs = lhs.trim();
        let (name, which) = match lhs.split_once('[') {
            Some((n, rest)) => {
                let idx = rest.strip_suffix(']').ok_or(EditError::UnknownField)?;
                let i: u8 = idx.trim().parse().map_err(|_| EditError::UnknownField)?;
                (n.trim(), Which::One(i))
            }
            None => (lhs, Which::All),
        };
        let field = Field::from_name(name, which).ok_or(EditError::UnknownField)?;
        if let Which::One(i) = which
            && i >= field.entries()
        {
            return Err(EditError::BadIndex(field));
        }
        let rhs = rhs.trim();
        let bad = EditError::BadValue(field);
        let value = match field.shape() {
            Shape::Range | Shape::Kink if rhs == "none" => Value::Off,
            Shape::Range | Shape::Kink => {
                let (a, b) = rhs.split_once(':').ok_or(bad)?;
                let second = if field == Field::Kink {
                    angle(b)
                } else {
                    number(b)
                };
                Value::Two([number(a)?, second?])
            }
            Shape::Numbers { len } => match rhs.split_once(',') {
                Some((a, b)) if len == 2 && which == Which::All => {
                    Value::Two([number(a)?, number(b)?])
                }
                Some(_) => return Err(bad),
                None if field == Field::Bend => Value::Num(angle(rhs)?),
                None => Value::Num(number(rhs)?),
            },
        };
        if field == Field::Solimp(Which::All) {
            return Err(bad);
        }
        if field == Field::FrameSkip {
            match value {
                Value::Num(v) if (1.0..=1000.0).contains(&v) && v == libm::floor(v) => {}
                _ => return Err(bad),
            }
        }
        Ok(Self { field, value })
    }

    /// Applies the edit at severity `s` (1 = the value as written).
    pub fn apply(&self, p: &mut ReacherParams, s: f64) {
        // Exactly the target at s = 1, so an arm file read back as edits is the same arm.
        let lerp = |old: f64, new: f64| {
            if s == 1.0 { new } else { old + s * (new - old) }
        };
        let pick = |i: usize| -> Option<f64> {
            match self.value {
                Value::Num(v) => Some(v),
                Value::Two(v) => v.get(i).copied(),
                Value::Off => None,
            }
        };
        let entries = |which: Which, len: usize, mut set: &mut dyn FnMut(usize)| match which {
            Which::All => (0..len).for_each(&mut set),
            Which::One(i) => set(i as usize),
        };
        let field = self.field;
        match field {
            Field::Range(w) => entries(w, 2, &mut |j| {
                let Some(r) = p.joint_range.get_mut(j) else {
                    return;
                };
                *r = match (self.value, *r) {
                    _ if s <= 0.0 => *r,
                    (Value::Off, _) => None,
                    (Value::Two(t), Some(old)) => Some([lerp(old[0], t[0]), lerp(old[1], t[1])]),
                    (Value::Two(t), None) => Some(t),
                    (Value::Num(_), _) => *r,
                }
            }),
            Field::Kink => {
                p.link1_kink = match (self.value, p.link1_kink) {
                    _ if s <= 0.0 => p.link1_kink,
                    (Value::Off, _) => None,
                    (Value::Two(t), Some(old)) => Some([lerp(old[0], t[0]), lerp(old[1], t[1])]),
                    // A new kink grows from straight.
                    (Value::Two(t), None) => Some([t[0], lerp(0.0, t[1])]),
                    (Value::Num(_), k) => k,
                }
            }
            Field::FrameSkip => {
                if let (Some(v), true) = (pick(0), s > 0.0) {
                    p.frame_skip = v as u32;
                }
            }
            _ => {
                let w = field.which();
                let len = field.entries() as usize;
                entries(w, len, &mut |i| {
                    let v = match w {
                        Which::All => pick(i),
                        Which::One(_) => pick(0),
                    };
                    if let (Some(v), Some(x)) = (v, scalar_mut(p, field, i)) {
                        *x = lerp(*x, v);
                    }
                });
            }
        }
    }
}

/// The `i`-th number of a numeric field (`None` for range, kink and frame_skip).
fn scalar_mut(p: &mut ReacherParams, field: Field, i: usize) -> Option<&mut f64> {
    Some(match field {
        Field::Damping(_) => p.damping.get_mut(i)?,
        Field::Armature(_) => p.armature.get_mut(i)?,
        Field::Gear(_) => p.gear.get_mut(i)?,
        Field::FingertipPos(_) => p.fingertip_pos.get_mut(i)?,
        Field::Solref(_) => p.solref.get_mut(i)?,
        Field::Solimp(_) => p.solimp.get_mut(i)?,
        Field::CtrlLimit => &mut p.ctrl_limit,
        Field::Link0Length => &mut p.link0_length,
        Field::Link1Length => &mut p.link1_length,
        Field::LinkRadius => &mut p.link_radius,
        Field::FingertipRadius => &mut p.fingertip_radius,
        Field::Bend => &mut p.link1_bend,
        Field::Density => &mut p.density,
        Field::Timestep => &mut p.timestep,
        Field::Range(_) | Field::Kink | Field::FrameSkip => return None,
    })
}

impl fmt::Display for Edit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.field.name())?;
        if let Which::One(i) = self.field.which() {
            write!(f, "[{i}]")?;
        }
        f.write_str("=")?;
        let sep = match self.field {
            Field::Range(_) | Field::Kink => ":",
            _ => ",",
        };
        match self.value {
            Value::Off => f.write_str("none"),
            Value::Num(v) => write!(f, "{v}"),
            Value::Two([a, b]) => write!(f, "{a}{sep}{b}"),
        }
    }
}
