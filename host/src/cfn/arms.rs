//! The arms a run trains on when every episode brings a fresh one ([`CfnConfig::arms`]): a
//! seeded distribution over fault specs, drawn from a stream of the run's seed and the episode
//! index, so a resumed run draws the same arms.
//!
//! # The study distribution (`--arms study`)
//!
//! | share | family | what |
//! |---|---|---|
//! | 15 % | `healthy` | the healthy arm |
//! | 35 % | `rom`, `damping`, `actuator`, `structural` | one of the study's four kinds ([`FaultKind::ALL`]), uniform, at a severity uniform in its training range: rom 0–1.2 (joint 1 ±3 → ±0.6 rad), damping 0–5 (joint 1 damping 1 → 21), actuator 0–1.6 (gears 200 → 40), structural 0–2.5 (a bend of 0–112.5°) |
//! | 15 % | `rom-xml`, `damping-xml`, `actuator-xml` | one of the study's coded presets, uniform, at a severity uniform in 0–1 |
//! | 15 % | `combo` | 2–4 distinct kinds (as many as remain), each at a severity uniform in its range |
//! | 20 % | `edits` | per-parameter edits, one group forced and each other with probability 0.3: both gears `200·U(0.15, 1.5)`, each reversed with probability 0.05; both dampings `U(0, 15)`; joint 1's range `[U(−3, −0.15), U(0.15, 3)]` (it always holds the start angles); a bend `U(−90°, 90°)`; the link radius `U(0.01, 0.1)` (up to the study's structural-xml); the density `1000·U(0.5, 3)` |
//!
//! `--leave-out FAMILY` removes one of the four fault families everywhere it appears: its
//! kind (alone and in combinations), its preset, and its edits (`rom`: range edits;
//! `damping`: damping edits; `actuator`: gear edits; `structural`: bends, radius and density
//! edits — structural-xml's mass change). The shares of the mixture stay; a family with
//! nothing left (the presets without two of them, say) is drawn from what remains.
//!
//! Every draw is checked ([`FaultSpec::check`]) and its context lies inside
//! [`faultflow_core::context::BOUNDS`] unclamped (the tests draw many and check both).
//!
//! [`CfnConfig::arms`]: super::config::CfnConfig::arms

use anyhow::{Result, anyhow, bail};
use faultflow_core::fault::{
    Change, Edit, Fault, FaultKind, FaultSpec, Field, Preset, Value, Which,
};
use faultflow_core::{ReacherParams, SplitMix64};
use serde::{Deserialize, Serialize};

/// A fault family: what `--leave-out` removes (the study's four kinds).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Family {
    /// Range of motion: the `rom` kind, `rom-xml`, range edits.
    Rom,
    /// Damping: the `damping` kind, `damping-xml`, damping edits.
    Damping,
    /// Actuators: the `actuator` kind, `actuator-xml`, gear edits.
    Actuator,
    /// Structure: the `structural` kind, bends, link radius and density edits.
    Structural,
}

impl Family {
    /// The kind of the family.
    pub fn kind(self) -> FaultKind {
        match self {
            Self::Rom => FaultKind::ReducedRange,
            Self::Damping => FaultKind::IncreasedDamping,
            Self::Actuator => FaultKind::ActuatorDamage,
            Self::Structural => FaultKind::StructuralDamage,
        }
    }

    /// The family's name (its kind's).
    pub fn name(self) -> &'static str {
        self.kind().name()
    }
}

/// Where a run's training arms come from (`--arms`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmDistribution {
    /// The study distribution (module docs), without `leave_out`'s family when set.
    Study {
        /// The family left out of training (an out-of-distribution test).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        leave_out: Option<Family>,
    },
    /// One of these env names, uniformly (`--arms "normal;gear[0]=-200"`).
    Uniform(Vec<String>),
}

impl ArmDistribution {
    /// `--arms` syntax: `study`, `none` (no distribution: `None`), or env names separated by
    /// `;`; `leave_out` applies to `study` only.
    pub fn parse(s: &str, leave_out: Option<Family>) -> Result<Option<Self>> {
        let d = match s.trim() {
            "none" => None,
            "study" => Some(Self::Study { leave_out }),
            list => {
                let envs: Vec<String> = list.split(';').map(|e| e.trim().to_string()).collect();
                if envs.iter().any(String::is_empty) {
                    bail!("invalid --arms {s:?}: expected study, none or ENV;ENV;...");
                }
                Some(Self::Uniform(envs))
            }
        };
        if leave_out.is_some() && !matches!(d, Some(Self::Study { .. })) {
            bail!("--leave-out needs --arms study");
        }
        if let Some(d) = &d {
            ArmSampler::new(d)?;
        }
        Ok(d)
    }

    /// The family left out, if any.
    pub fn leave_out(&self) -> Option<Family> {
        match self {
            Self::Study { leave_out } => *leave_out,
            Self::Uniform(_) => None,
        }
    }
}

impl std::fmt::Display for ArmDistribution {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Study { leave_out: None } => f.write_str("study"),
            Self::Study { leave_out: Some(l) } => write!(f, "study without {}", l.name()),
            Self::Uniform(envs) => f.write_str(&envs.join(";")),
        }
    }
}

/// One training arm: its faults (on the healthy arm) and the family it was drawn from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmDraw {
    /// The faults of the arm.
    pub faults: FaultSpec,
    /// Its family in the mixture (`healthy`, a kind or preset name, `combo`, `edits`; for a
    /// uniform list the env name's index, as `env0`, `env1`, ...).
    pub family: &'static str,
}

/// The stream episode `episode` of a run seeded `seed` draws its arm from: its own fork of the
/// episode's stream (forks 0 and 1 are the actions' and the start state's).
pub fn arm_stream(seed: u64, episode: u64) -> SplitMix64 {
    SplitMix64::new(seed).fork(1000 + episode).fork(2)
}

/// A distribution ready to draw from (a uniform list parsed once).
#[derive(Clone, Debug)]
pub struct ArmSampler {
    dist: ArmDistribution,
    uniform: Vec<FaultSpec>,
}

/// Training range of each kind's severity (module docs).
fn kind_range(k: FaultKind) -> f64 {
    match k {
        FaultKind::ReducedRange => 1.2,
        FaultKind::IncreasedDamping => 5.0,
        FaultKind::ActuatorDamage => 1.6,
        FaultKind::StructuralDamage => 2.5,
    }
}

/// The family whose kind `k` is.
fn family_of(k: FaultKind) -> Family {
    match k {
        FaultKind::ReducedRange => Family::Rom,
        FaultKind::IncreasedDamping => Family::Damping,
        FaultKind::ActuatorDamage => Family::Actuator,
        FaultKind::StructuralDamage => Family::Structural,
    }
}

const PRESETS: [(Preset, Family); 3] = [
    (Preset::RomXml, Family::Rom),
    (Preset::DampingXml, Family::Damping),
    (Preset::ActuatorXml, Family::Actuator),
];

/// The edit groups of the `edits` family, with the family each belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Group {
    Gear,
    Damping,
    Range,
    Bend,
    Radius,
    Density,
}

const GROUPS: [(Group, Family); 6] = [
    (Group::Gear, Family::Actuator),
    (Group::Damping, Family::Damping),
    (Group::Range, Family::Rom),
    (Group::Bend, Family::Structural),
    (Group::Radius, Family::Structural),
    (Group::Density, Family::Structural),
];

/// Redraws before a distribution is declared broken (a draw fails [`FaultSpec::check`]).
const MAX_TRIES: u32 = 100;

fn set(field: Field, value: Value) -> Fault {
    Fault::abrupt(Change::Set(Edit { field, value }))
}

fn push(spec: FaultSpec, f: Fault) -> Result<FaultSpec> {
    spec.with(f)
        .map_err(|e| anyhow!("arm distribution: cannot add {}: {e}", f.change))
}

impl ArmSampler {
    /// Checks and prepares `dist` (every env name of a uniform list must parse).
    pub fn new(dist: &ArmDistribution) -> Result<Self> {
        let uniform = match dist {
            ArmDistribution::Study { .. } => Vec::new(),
            ArmDistribution::Uniform(envs) => {
                if envs.is_empty() || envs.len() > 100 {
                    bail!("--arms takes 1 to 100 env names");
                }
                envs.iter()
                    .map(|e| crate::env_name::parse_env(e))
                    .collect::<Result<_>>()?
            }
        };
        Ok(Self {
            dist: dist.clone(),
            uniform,
        })
    }

    /// The arm of episode `episode` of a run seeded `seed`.
    pub fn draw_for(&self, seed: u64, episode: u64) -> Result<ArmDraw> {
        self.draw(&mut arm_stream(seed, episode))
    }

    /// An arm from `rng`; a draw that is not a simulable arm is redrawn (none is, by
    /// construction; the tests check).
    pub fn draw(&self, rng: &mut SplitMix64) -> Result<ArmDraw> {
        for _ in 0..MAX_TRIES {
            let d = self.draw_once(rng)?;
            if d.faults.check(&ReacherParams::HEALTHY).is_ok() {
                return Ok(d);
            }
        }
        bail!(
            "arm distribution {}: no simulable arm in {MAX_TRIES} draws",
            self.dist
        )
    }

    fn draw_once(&self, rng: &mut SplitMix64) -> Result<ArmDraw> {
        let leave_out = match &self.dist {
            ArmDistribution::Study { leave_out } => *leave_out,
            ArmDistribution::Uniform(_) => {
                const NAMES: [&str; 8] = [
                    "env0", "env1", "env2", "env3", "env4", "env5", "env6", "env7",
                ];
                let i = rng.below(self.uniform.len() as u64) as usize;
                return Ok(ArmDraw {
                    faults: self.uniform[i],
                    family: NAMES.get(i).copied().unwrap_or("env"),
                });
            }
        };
        let kinds: Vec<FaultKind> = FaultKind::ALL
            .into_iter()
            .filter(|&k| Some(family_of(k)) != leave_out)
            .collect();
        let presets: Vec<Preset> = PRESETS
            .iter()
            .filter(|(_, f)| Some(*f) != leave_out)
            .map(|(p, _)| *p)
            .collect();
        let groups: Vec<Group> = GROUPS
            .iter()
            .filter(|(_, f)| Some(*f) != leave_out)
            .map(|(g, _)| *g)
            .collect();
        let kind_at = |k: FaultKind, rng: &mut SplitMix64| Fault {
            change: Change::Kind(k),
            severity: rng.uniform(0.0, kind_range(k)),
            ramp_steps: 0,
        };
        let u = rng.below(100);
        let mut spec = FaultSpec::HEALTHY;
        let family = if u < 15 {
            "healthy"
        } else if u < 50 {
            let k = kinds[rng.below(kinds.len() as u64) as usize];
            spec = push(spec, kind_at(k, rng))?;
            k.name()
        } else if u < 65 && !presets.is_empty() {
            let p = presets[rng.below(presets.len() as u64) as usize];
            spec = push(
                spec,
                Fault {
                    change: Change::Preset(p),
                    severity: rng.uniform(0.0, 1.0),
                    ramp_steps: 0,
                },
            )?;
            p.name()
        } else if u < 80 {
            // 2..=min(4, kinds) distinct kinds, in a random order.
            let n = 2 + rng.below((kinds.len() - 1) as u64) as usize;
            let mut pool = kinds.clone();
            for _ in 0..n {
                let k = pool.swap_remove(rng.below(pool.len() as u64) as usize);
                spec = push(spec, kind_at(k, rng))?;
            }
            "combo"
        } else {
            let forced = rng.below(groups.len() as u64) as usize;
            for (i, &g) in groups.iter().enumerate() {
                if i == forced || rng.below(10) < 3 {
                    spec = edit_group(spec, g, rng)?;
                }
            }
            "edits"
        };
        Ok(ArmDraw {
            faults: spec,
            family,
        })
    }
}

/// `spec` with the edits of group `g` drawn from `rng` (module docs).
fn edit_group(mut spec: FaultSpec, g: Group, rng: &mut SplitMix64) -> Result<FaultSpec> {
    let one = |j: u8| Which::One(j);
    match g {
        Group::Gear => {
            for j in 0..2 {
                let mut gear = 200.0 * rng.uniform(0.15, 1.5);
                if rng.below(20) == 0 {
                    gear = -gear;
                }
                spec = push(spec, set(Field::Gear(one(j)), Value::Num(gear)))?;
            }
        }
        Group::Damping => {
            for j in 0..2 {
                let d = rng.uniform(0.0, 15.0);
                spec = push(spec, set(Field::Damping(one(j)), Value::Num(d)))?;
            }
        }
        Group::Range => {
            let lo = rng.uniform(-3.0, -0.15);
            let hi = rng.uniform(0.15, 3.0);
            spec = push(spec, set(Field::Range(one(1)), Value::Two([lo, hi])))?;
        }
        Group::Bend => {
            let a = rng.uniform(-1.0, 1.0) * core::f64::consts::FRAC_PI_2;
            spec = push(spec, set(Field::Bend, Value::Num(a)))?;
        }
        Group::Radius => {
            let r = rng.uniform(0.01, 0.1);
            spec = push(spec, set(Field::LinkRadius, Value::Num(r)))?;
        }
        Group::Density => {
            let d = 1000.0 * rng.uniform(0.5, 3.0);
            spec = push(spec, set(Field::Density, Value::Num(d)))?;
        }
    }
    Ok(spec)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::context::{BOUNDS, CTX, Context};
    use std::collections::BTreeMap;

    fn study(leave_out: Option<Family>) -> ArmSampler {
        ArmSampler::new(&ArmDistribution::Study { leave_out }).unwrap()
    }

    /// The context of a draw's arm, and whether it lies inside BOUNDS without clamping: a
    /// clamped component sits exactly on its bound, which only joint 0's unlimited range
    /// (indices 4, 5: ∓1) does legitimately.
    fn inside(d: &ArmDraw) -> (Context, bool) {
        let c = Context::of(&d.faults.params_at(&ReacherParams::HEALTHY, 0));
        let ok = (0..CTX).all(|i| {
            let [lo, hi] = BOUNDS[i];
            let x = c.0[i];
            if i == 4 || i == 5 {
                (lo..=hi).contains(&x)
            } else {
                lo < x && x < hi
            }
        });
        (c, ok)
    }

    /// Draws are a function of the seed and the episode; every first draw is a simulable arm
    /// inside BOUNDS; the mixture's shares are as documented.
    #[test]
    fn the_study_distribution_is_deterministic_valid_and_inside_bounds() {
        let s = study(None);
        let n = 20_000u64;
        let mut families: BTreeMap<&str, u64> = BTreeMap::new();
        let mut reversed = 0;
        for e in 0..n {
            let d = s.draw_once(&mut arm_stream(7, e)).unwrap();
            assert!(
                d.faults.check(&ReacherParams::HEALTHY).is_ok(),
                "episode {e}: {} ({}) is not simulable",
                d.faults,
                d.family
            );
            let (c, ok) = inside(&d);
            assert!(ok, "episode {e}: {} has c {:?} on a bound", d.faults, c.0);
            reversed += (c.0[0] < 0.0 || c.0[1] < 0.0) as u64;
            *families.entry(d.family).or_default() += 1;
            assert_eq!(
                s.draw_for(7, e).unwrap(),
                d,
                "episode {e} draws again the same"
            );
        }
        // Another seed, other arms.
        let other: Vec<_> = (0..50).map(|e| s.draw_for(8, e).unwrap().faults).collect();
        let same: Vec<_> = (0..50).map(|e| s.draw_for(7, e).unwrap().faults).collect();
        assert_ne!(other, same);
        let share = |f: &[&str]| {
            f.iter()
                .map(|k| families.get(k).copied().unwrap_or(0))
                .sum::<u64>() as f64
                / n as f64
        };
        assert!((share(&["healthy"]) - 0.15).abs() < 0.015, "{families:?}");
        let kinds = ["rom", "damping", "actuator", "structural"];
        assert!((share(&kinds) - 0.35).abs() < 0.02, "{families:?}");
        assert!((share(&["rom-xml", "damping-xml", "actuator-xml"]) - 0.15).abs() < 0.015);
        assert!((share(&["combo"]) - 0.15).abs() < 0.015, "{families:?}");
        assert!((share(&["edits"]) - 0.20).abs() < 0.015, "{families:?}");
        assert!(reversed > 20, "reversed motors drawn {reversed} times");
    }

    /// Leaving a family out removes every draw that changes its parameters.
    #[test]
    fn leave_out_removes_its_family() {
        let h = Context::healthy().0;
        // The components each family moves.
        let moved: [(Family, &[usize]); 4] = [
            (Family::Rom, &[6, 7]),
            (Family::Damping, &[2, 3]),
            (Family::Actuator, &[0, 1]),
            (Family::Structural, &[8, 11]),
        ];
        for (family, comps) in moved {
            let s = study(Some(family));
            let mut others_moved = 0;
            for e in 0..5000 {
                let d = s.draw_for(3, e).unwrap();
                assert_ne!(d.family, family.name());
                assert!(!d.family.starts_with(&format!("{}-", family.name())));
                let (c, ok) = inside(&d);
                assert!(ok);
                for &i in comps {
                    assert!(
                        (c.0[i] - h[i]).abs() < 1e-6,
                        "{} left out, {} ({}) moves {}",
                        family.name(),
                        d.faults,
                        d.family,
                        faultflow_core::context::NAMES[i]
                    );
                }
                others_moved += (c.0 != h) as u32;
            }
            assert!(others_moved > 3000, "{others_moved}");
        }
    }

    #[test]
    fn parses_the_flag() {
        assert_eq!(ArmDistribution::parse("none", None).unwrap(), None);
        assert_eq!(
            ArmDistribution::parse("study", Some(Family::Rom)).unwrap(),
            Some(ArmDistribution::Study {
                leave_out: Some(Family::Rom)
            })
        );
        let two = ArmDistribution::parse("normal; gear[0]=-200", None)
            .unwrap()
            .unwrap();
        assert_eq!(
            two,
            ArmDistribution::Uniform(vec!["normal".into(), "gear[0]=-200".into()])
        );
        let s = ArmSampler::new(&two).unwrap();
        let draws: Vec<_> = (0..200).map(|e| s.draw_for(1, e).unwrap()).collect();
        let reversed = draws.iter().filter(|d| d.family == "env1").count();
        assert!((70..130).contains(&reversed), "{reversed}");
        assert!(ArmDistribution::parse("normal;;rom", None).is_err());
        assert!(ArmDistribution::parse("normal;bogus", None).is_err());
        assert!(ArmDistribution::parse("rom", Some(Family::Rom)).is_err());
    }
}
