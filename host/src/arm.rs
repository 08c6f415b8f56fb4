//! Arm files: any [`ReacherParams`] fields in JSON or TOML, the arm a user describes.
//!
//! Keys are the field names of [`ReacherParams`]; a missing key keeps gymnasium's value. The
//! `params` block of a MuJoCo reference file is an arm file too: it may name the fingertip
//! after the bend (`fingertip_pos_in_link1`) and the bend as `link1_bend_rad`. Unknown keys,
//! wrong types and non-physical values are one-line errors naming the key.
//!
//! ```toml
//! # heavy.toml: the study's structural XML, and one weak motor
//! link_radius = 0.1
//! gear = [150.0, 200.0]
//! joint_range = ["none", [-0.5, 0.5]]
//! ```

use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::ReacherParams;
use serde::{Deserialize, Deserializer};
use std::path::Path;

/// One joint's range: `[lo, hi]`, or unlimited (`null` in JSON, `"none"` in either).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum RangeEntry {
    /// Limited.
    Limits([f64; 2]),
    /// Unlimited (`null`).
    Null(()),
    /// Unlimited (`"none"`).
    Word(NoneWord),
}

/// The word `none`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoneWord {
    /// `"none"`.
    None,
}

impl RangeEntry {
    fn limits(self) -> Option<[f64; 2]> {
        match self {
            Self::Limits(r) => Some(r),
            Self::Null(()) | Self::Word(_) => None,
        }
    }
}

/// A present key with a `null` value is `Some(None)`, an absent one `None`.
fn present<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    T::deserialize(d).map(Some)
}

/// The kink: `[fraction, angle]`, or straight (`null` / `"none"`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum KinkEntry {
    /// Kinked.
    Kink([f64; 2]),
    /// Straight (`null`).
    Null(()),
    /// Straight (`"none"`).
    Word(NoneWord),
}

/// Any subset of the arm's parameters.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmFile {
    /// Per joint `[lo, hi]` or unlimited.
    pub joint_range: Option<[RangeEntry; 2]>,
    /// Joint damping (N·m·s/rad).
    pub damping: Option<[f64; 2]>,
    /// Joint armature (kg·m²).
    pub armature: Option<[f64; 2]>,
    /// Motor gear (N·m per unit control).
    pub gear: Option<[f64; 2]>,
    /// Control clip.
    pub ctrl_limit: Option<f64>,
    /// Link 0's length (m).
    pub link0_length: Option<f64>,
    /// Link 1's length (m).
    pub link1_length: Option<f64>,
    /// Both links' capsule radius (m).
    pub link_radius: Option<f64>,
    /// Fingertip sphere radius (m).
    pub fingertip_radius: Option<f64>,
    /// Fingertip in link 1's frame before the bend (m).
    pub fingertip_pos: Option<[f64; 2]>,
    /// Fingertip in link 1's frame after the bend (m), as reference files give it.
    pub fingertip_pos_in_link1: Option<[f64; 2]>,
    /// Bend of link 1 (rad).
    pub link1_bend: Option<f64>,
    /// Bend of link 1 (rad), as reference files name it.
    pub link1_bend_rad: Option<f64>,
    /// Kink of link 1: `[fraction, angle rad]` or straight.
    #[serde(default, deserialize_with = "present")]
    pub link1_kink: Option<KinkEntry>,
    /// Density (kg/m³).
    pub density: Option<f64>,
    /// Joint-limit solref.
    pub solref: Option<[f64; 2]>,
    /// Joint-limit solimp.
    pub solimp: Option<[f64; 5]>,
    /// Physics time step (s).
    pub timestep: Option<f64>,
    /// Physics steps per env step.
    pub frame_skip: Option<u32>,
}

impl ArmFile {
    /// Parses JSON, naming the key of a type error.
    pub fn from_json(text: &str) -> Result<Self> {
        let de = &mut serde_json::Deserializer::from_str(text);
        serde_path_to_error::deserialize(de).map_err(|e| anyhow!("{}", printable(&one_line(&e))))
    }

    /// Parses TOML, naming the key of a type error.
    pub fn from_toml(text: &str) -> Result<Self> {
        let at = |e: &toml::de::Error| match e.span() {
            Some(s) => {
                let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                format!("line {line}: {}", e.message())
            }
            None => e.message().to_string(),
        };
        let de = toml::Deserializer::parse(text).map_err(|e| anyhow!("{}", printable(&at(&e))))?;
        serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            anyhow!("{}", printable(&format!("{path}: {}", at(e.inner()))))
        })
    }

    /// Reads a `.json` or `.toml` file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read arm file {}", path.display()))?;
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let parsed = match ext.as_deref() {
            Some("json") => Self::from_json(&text),
            Some("toml") => Self::from_toml(&text),
            _ => bail!("arm file {} must end in .json or .toml", path.display()),
        };
        parsed.with_context(|| format!("arm file {}", path.display()))
    }

    /// `base` with this file's fields, checked to be a simulable arm.
    pub fn apply(&self, base: &ReacherParams) -> Result<ReacherParams> {
        let mut p = *base;
        if let Some(r) = self.joint_range {
            p.joint_range = r.map(RangeEntry::limits);
        }
        let set2 = |dst: &mut [f64; 2], v: Option<[f64; 2]>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        set2(&mut p.damping, self.damping);
        set2(&mut p.armature, self.armature);
        set2(&mut p.gear, self.gear);
        set2(&mut p.solref, self.solref);
        for (dst, v) in [
            (&mut p.ctrl_limit, self.ctrl_limit),
            (&mut p.link0_length, self.link0_length),
            (&mut p.link1_length, self.link1_length),
            (&mut p.link_radius, self.link_radius),
            (&mut p.fingertip_radius, self.fingertip_radius),
            (&mut p.density, self.density),
            (&mut p.timestep, self.timestep),
        ] {
            if let Some(v) = v {
                *dst = v;
            }
        }
        if let Some(v) = self.solimp {
            p.solimp = v;
        }
        if let Some(v) = self.frame_skip {
            p.frame_skip = v;
        }
        p.link1_bend = match (self.link1_bend, self.link1_bend_rad) {
            (Some(_), Some(_)) => bail!("give link1_bend or link1_bend_rad, not both"),
            (Some(b), None) | (None, Some(b)) => b,
            (None, None) => p.link1_bend,
        };
        if let Some(k) = self.link1_kink {
            p.link1_kink = match k {
                KinkEntry::Kink(k) => Some(k),
                KinkEntry::Null(()) | KinkEntry::Word(_) => None,
            };
        }
        match (self.fingertip_pos, self.fingertip_pos_in_link1) {
            (Some(_), Some(_)) => bail!("give fingertip_pos or fingertip_pos_in_link1, not both"),
            (Some(f), None) => p.fingertip_pos = f,
            (None, Some([x, y])) => {
                // After the bend in the file, before it in ours.
                let (s, c) = p.link1_bend.sin_cos();
                p.fingertip_pos = [c * x + s * y, -s * x + c * y];
            }
            (None, None) => {}
        }
        p.validate()
            .map_err(|e| anyhow!("not a simulable arm: {e}"))?;
        Ok(p)
    }
}

/// Control characters (a key may hold a newline) escaped, so an error stays one line.
fn printable(s: &str) -> String {
    s.chars()
        .flat_map(|c| {
            let esc: Vec<char> = if c.is_control() {
                c.escape_default().collect()
            } else {
                vec![c]
            };
            esc
        })
        .collect()
}

/// An error on one line (parsers may quote the input over several).
fn flat(e: &dyn std::fmt::Display) -> String {
    e.to_string()
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('|') && !l.chars().all(|c| c == '^'))
        .collect::<Vec<_>>()
        .join(" ")
}

fn one_line<E: std::fmt::Display>(e: &serde_path_to_error::Error<E>) -> String {
    let path = e.path().to_string();
    let inner = flat(e.inner());
    if path == "." || path.is_empty() {
        inner
    } else {
        format!("{path}: {inner}")
    }
}

/// The arm as an arm file (every key; reading it back gives the same arm).
pub fn to_json(p: &ReacherParams) -> serde_json::Value {
    serde_json::json!({
        "joint_range": p.joint_range,
        "damping": p.damping,
        "armature": p.armature,
        "gear": p.gear,
        "ctrl_limit": p.ctrl_limit,
        "link0_length": p.link0_length,
        "link1_length": p.link1_length,
        "link_radius": p.link_radius,
        "fingertip_radius": p.fingertip_radius,
        "fingertip_pos": p.fingertip_pos,
        "link1_bend": p.link1_bend,
        "link1_kink": p.link1_kink,
        "density": p.density,
        "solref": p.solref,
        "solimp": p.solimp,
        "timestep": p.timestep,
        "frame_skip": p.frame_skip,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: ReacherParams = ReacherParams::HEALTHY;

    #[test]
    fn json_and_toml_describe_the_same_arm() {
        let j = ArmFile::from_json(
            r#"{"link_radius": 0.1, "gear": [150, 200], "joint_range": [null, [-0.5, 0.5]],
                "link1_kink": [0.5, 1.5707963267948966], "frame_skip": 3}"#,
        )
        .unwrap()
        .apply(&H)
        .unwrap();
        let t = ArmFile::from_toml(
            "link_radius = 0.1\ngear = [150.0, 200.0]\njoint_range = [\"none\", [-0.5, 0.5]]\n\
             link1_kink = [0.5, 1.5707963267948966]\nframe_skip = 3\n",
        )
        .unwrap()
        .apply(&H)
        .unwrap();
        assert_eq!(j, t);
        assert_eq!(j.link_radius, 0.1);
        assert_eq!(j.gear, [150.0, 200.0]);
        assert_eq!(j.joint_range, [None, Some([-0.5, 0.5])]);
        assert_eq!(j.frame_skip, 3);
        // An empty file is the healthy arm; the full dump reads back as the same arm.
        assert_eq!(ArmFile::from_json("{}").unwrap().apply(&H).unwrap(), H);
        let dumped = to_json(&j).to_string();
        assert_eq!(ArmFile::from_json(&dumped).unwrap().apply(&H).unwrap(), j);
    }

    #[test]
    fn reference_params_blocks_are_arm_files() {
        let text = include_str!("../../tests/data/reacher/structural.json");
        let v: serde_json::Value = serde_json::from_str(text).unwrap();
        let p = ArmFile::from_json(&v["params"].to_string())
            .unwrap()
            .apply(&H)
            .unwrap();
        assert!((p.link1_bend - std::f64::consts::FRAC_PI_4).abs() < 1e-11);
        assert!((p.fingertip_pos[0] - 0.11).abs() < 1e-12 && p.fingertip_pos[1].abs() < 1e-12);
    }

    #[test]
    fn bad_files_name_the_key() {
        let err = |json: &str| {
            ArmFile::from_json(json)
                .and_then(|f| f.apply(&H))
                .unwrap_err()
                .to_string()
        };
        let e = err(r#"{"dampng": [1, 2]}"#);
        assert!(e.contains("unknown field `dampng`"), "{e}");
        let e = err(r#"{"damping": [1, "x"]}"#);
        assert!(e.starts_with("damping[1]: invalid type"), "{e}");
        let e = err(r#"{"link_radius": -0.1}"#);
        assert_eq!(
            e,
            "not a simulable arm: link_radius must be finite and positive"
        );
        let e = err(r#"{"joint_range": [null, [1, -1]]}"#);
        assert!(e.contains("range[1]"), "{e}");
        let e = err(r#"{"link1_bend": 1, "link1_bend_rad": 1}"#);
        assert!(e.contains("not both"), "{e}");
        let t = ArmFile::from_toml("density = nan\n")
            .unwrap()
            .apply(&H)
            .unwrap_err()
            .to_string();
        assert!(t.contains("density"), "{t}");
        let t = ArmFile::from_toml("gear = [1.0,\n")
            .unwrap_err()
            .to_string();
        assert_eq!(t.lines().count(), 1, "{t}");
    }
}
