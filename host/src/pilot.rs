//! The severity pilot (`faultflow pilot`): how much each fault costs every Stage-1 policy of a
//! sweep before any adaptation, across a grid of severities, and the smallest severity per
//! fault kind at which *every* algorithm's median drop reaches a threshold.
//!
//! Why: a comparison of who recovers fastest means nothing on a fault that costs nothing. The
//! pilot picks, per kind, the mildest severity that hurts all of them (the rule: the
//! median over seeds of H − R(0) ≥ 5 return units for every algorithm), from the sweep's own
//! Stage-1 policies, before Stage 3 runs on it.
//!
//! Each policy is evaluated on the healthy arm and on every faulted arm over the *same*
//! episodes (the evaluation stream of one seed, [`crate::eval`]), so each drop is paired:
//! H and R(0) differ only by the fault. CFlowNet blobs use their own evaluation read-out
//! (argmax over the blob's candidates), as Stage 3's step-0 evaluation does.

use crate::cfn::policy::ReadoutOpts;
use crate::env_name::parse_env;
use crate::eval::Evaluation;
use crate::sweep::read_plan;
use crate::train_loop::Algo;
use anyhow::{Context, Result, bail};
use faultflow_core::env::RewardConvention;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The default severity grid of each of the study's four fault kinds (each kind's documented
/// range, `faultflow env --list`, from severity 1 up to its maximum).
pub fn default_grid() -> Vec<(String, Vec<f64>)> {
    vec![
        ("rom".into(), vec![1.0, 1.2, 1.3, 1.4]),
        ("damping".into(), vec![1.0, 2.0, 4.0, 8.0, 12.0, 16.0, 20.0]),
        ("actuator".into(), vec![1.0, 1.25, 1.5, 1.75, 1.9]),
        ("structural".into(), vec![1.0, 1.5, 2.0, 3.0, 4.0]),
    ]
}

/// The study's coded faults, measured at full severity beside the grid.
pub const CODED: [&str; 5] = [
    "rom-xml",
    "damping-xml",
    "actuator-xml",
    "structural-xml",
    "structural-l-xml",
];

/// What the pilot measures.
#[derive(Clone, Debug)]
pub struct PilotConfig {
    /// Fault kinds with their severities (ascending).
    pub grid: Vec<(String, Vec<f64>)>,
    /// More env names measured as they are (no choice made for them).
    pub extra: Vec<String>,
    /// Episodes per evaluation.
    pub episodes: usize,
    /// Seed of the evaluation episodes.
    pub seed: u64,
    /// The drop (return units) every algorithm's median must reach.
    pub min_drop: f64,
}

impl Default for PilotConfig {
    fn default() -> Self {
        PilotConfig {
            grid: default_grid(),
            extra: CODED.iter().map(|s| s.to_string()).collect(),
            episodes: 100,
            seed: crate::eval::EVAL_SEED,
            min_drop: 5.0,
        }
    }
}

/// One policy on one env.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PilotRow {
    /// The policy's algorithm.
    pub algo: Algo,
    /// Its Stage-1 seed.
    pub seed: u64,
    /// The env measured.
    pub env: String,
    /// The fault kind when the env is a grid point.
    pub kind: Option<String>,
    /// Its severity when the env is a grid point.
    pub severity: Option<f64>,
    /// The policy's mean return on the healthy arm (same episodes).
    pub healthy: f64,
    /// Its mean return on `env`.
    pub ret: f64,
    /// `healthy − ret`.
    pub drop: f64,
    /// Mean final fingertip distance on `env` (m).
    pub distance: f64,
}

/// The choice for one kind.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Choice {
    /// The fault kind.
    pub kind: String,
    /// The smallest severity where every algorithm's median drop ≥ the threshold (`None`:
    /// no severity of the grid hurts them all).
    pub severity: Option<f64>,
    /// The env name to put in a sweep file: `KIND@S` at that severity, or, when none
    /// qualified, at the one that comes closest (the largest smallest-median drop).
    pub env: String,
    /// Per algorithm, the median drop at `env`.
    pub medians: Vec<(Algo, f64)>,
}

/// The pilot's result.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Pilot {
    /// Every measurement.
    pub rows: Vec<PilotRow>,
    /// One choice per kind of the grid.
    pub choices: Vec<Choice>,
    /// The threshold used.
    pub min_drop: f64,
    /// Episodes per evaluation.
    pub episodes: usize,
    /// Seed of the episodes.
    pub seed: u64,
}

/// The env name of a grid point.
pub fn grid_env(kind: &str, severity: f64) -> String {
    format!("{kind}@{severity}")
}

/// Evaluates an exported policy file (a CFlowNet blob or a baseline's `model.json`) on
/// episodes `first..first + episodes` of the evaluation stream of `seed`.
pub fn evaluate_file(
    model: &Path,
    env: &str,
    first: usize,
    episodes: usize,
    seed: u64,
) -> Result<Evaluation> {
    let (_, ev) = crate::run::model_file::evaluate(
        model,
        env,
        RewardConvention::default(),
        first,
        episodes,
        seed,
        ReadoutOpts::default(),
    )?;
    Ok(ev)
}

/// The exported policy of a finished run folder.
pub fn model_of(dir: &Path, algo: Algo) -> PathBuf {
    match algo {
        Algo::Cfn => dir.join("model.ffpb"),
        _ => dir.join("model.json"),
    }
}

/// Runs the pilot on the finished Stage-1 cells of the sweep in `runs` (in parallel over
/// policies × envs on rayon's pool).
pub fn run(runs: &Path, cfg: &PilotConfig) -> Result<Pilot> {
    if cfg.episodes == 0 {
        bail!("--episodes must be positive");
    }
    if !cfg.min_drop.is_finite() {
        bail!("--min-drop must be finite");
    }
    let mut envs: Vec<(String, Option<(String, f64)>)> = Vec::new();
    for (kind, sevs) in &cfg.grid {
        if sevs.is_empty() {
            bail!("{kind}: no severities");
        }
        for &s in sevs {
            let e = grid_env(kind, s);
            parse_env(&e).with_context(|| format!("pilot grid point {e}"))?;
            envs.push((e, Some((kind.clone(), s))));
        }
    }
    for e in &cfg.extra {
        parse_env(e).with_context(|| format!("pilot env {e}"))?;
        envs.push((e.clone(), None));
    }
    let plan = read_plan(runs)?;
    let mut policies = Vec::new();
    for c in plan.cells.iter().filter(|c| c.stage == 1) {
        if !c.is_done(runs) {
            continue;
        }
        policies.push((c.algo, c.seed, model_of(&c.dir(runs), c.algo)));
    }
    if policies.is_empty() {
        bail!(
            "{}: no finished Stage-1 run (run `faultflow sweep FILE --stage 1` first)",
            runs.display()
        );
    }
    let healthy: Vec<f64> = policies
        .par_iter()
        .map(|(_, _, m)| {
            evaluate_file(m, &plan.normal, 0, cfg.episodes, cfg.seed).map(|e| e.ret.mean)
        })
        .collect::<Result<_>>()?;
    let jobs: Vec<(usize, usize)> = (0..policies.len())
        .flat_map(|p| (0..envs.len()).map(move |e| (p, e)))
        .collect();
    let rows: Vec<PilotRow> = jobs
        .par_iter()
        .map(|&(p, e)| {
            let (algo, seed, model) = &policies[p];
            let (env, point) = &envs[e];
            let ev = evaluate_file(model, env, 0, cfg.episodes, cfg.seed)?;
            Ok(PilotRow {
                algo: *algo,
                seed: *seed,
                env: env.clone(),
                kind: point.as_ref().map(|p| p.0.clone()),
                severity: point.as_ref().map(|p| p.1),
                healthy: healthy[p],
                ret: ev.ret.mean,
                drop: healthy[p] - ev.ret.mean,
                distance: ev.distance.mean,
            })
        })
        .collect::<Result<_>>()?;
    let choices = cfg
        .grid
        .iter()
        .map(|(kind, sevs)| choose(&rows, kind, sevs, cfg.min_drop))
        .collect();
    Ok(Pilot {
        rows,
        choices,
        min_drop: cfg.min_drop,
        episodes: cfg.episodes,
        seed: cfg.seed,
    })
}

/// The file the pilot's data is kept in, inside its output folder.
pub const FILE: &str = "pilot.json";

/// Writes `pilot.json`, `pilot.csv` (one row per policy × env), `pilot.md` (the table of
/// median drops) and `drop-vs-severity.png` into `out`.
pub fn write(p: &Pilot, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut files = Vec::new();
    let f = out.join(FILE);
    crate::run::atomic::write_json(&f, p)?;
    files.push(f);
    let mut csv = String::from("algo,seed,env,kind,severity,healthy,return,drop,distance\n");
    for r in &p.rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{:.4},{:.4},{:.4},{:.4}\n",
            r.algo.name(),
            r.seed,
            r.env,
            r.kind.as_deref().unwrap_or(""),
            r.severity.map_or(String::new(), |s| s.to_string()),
            r.healthy,
            r.ret,
            r.drop,
            r.distance
        ));
    }
    let f = out.join("pilot.csv");
    crate::run::atomic::write(&f, csv.as_bytes())?;
    files.push(f);
    let f = out.join("pilot.md");
    crate::run::atomic::write(&f, markdown(p).as_bytes())?;
    files.push(f);
    let f = out.join("drop-vs-severity.png");
    figure(p, &f)?;
    files.push(f);
    Ok(files)
}

/// Reads a pilot written by [`write`] from `dir`.
pub fn read(dir: &Path) -> Result<Pilot> {
    let f = dir.join(FILE);
    let text =
        std::fs::read_to_string(&f).with_context(|| format!("cannot read {}", f.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a pilot file", f.display()))
}

/// The algorithms of `rows` in first-seen order.
fn algos_of(rows: &[PilotRow]) -> Vec<Algo> {
    let mut algos: Vec<Algo> = Vec::new();
    for r in rows {
        if !algos.contains(&r.algo) {
            algos.push(r.algo);
        }
    }
    algos
}

/// The pilot as Markdown: per env, each algorithm's median drop (over its seeds) and the
/// range over seeds, the chosen severities marked.
pub fn markdown(p: &Pilot) -> String {
    use std::fmt::Write as _;
    let algos = algos_of(&p.rows);
    let mut envs: Vec<&str> = Vec::new();
    for r in &p.rows {
        if !envs.contains(&r.env.as_str()) {
            envs.push(&r.env);
        }
    }
    let mut s = format!(
        "Drop H − R(0) of every Stage-1 policy, unadapted: its mean return on the healthy arm \
         minus that on the faulted arm, both over the same {} episodes (seed {}). Cells: median \
         over seeds [smallest, largest]. **Bold**: the severity picked per kind, the smallest \
         where every algorithm's median drop is ≥ {}.\n\n| env |",
        p.episodes, p.seed, p.min_drop
    );
    for a in &algos {
        let _ = write!(s, " {} |", a.name());
    }
    let _ = write!(s, "\n|---|{}\n", "---|".repeat(algos.len()));
    for e in envs {
        let chosen = p.choices.iter().any(|c| c.severity.is_some() && c.env == e);
        let name = if chosen {
            format!("**{e}**")
        } else {
            e.to_string()
        };
        let _ = write!(s, "| {name} |");
        for &a in &algos {
            let d: Vec<f64> = p
                .rows
                .iter()
                .filter(|r| r.algo == a && r.env == e)
                .map(|r| r.drop)
                .collect();
            if d.is_empty() {
                s.push_str(" – |");
                continue;
            }
            let lo = d.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let _ = write!(s, " {:.2} [{lo:.2}, {hi:.2}] |", median(&d));
        }
        s.push('\n');
    }
    s.push('\n');
    for c in &p.choices {
        match c.severity {
            Some(v) => {
                let _ = writeln!(s, "- {}: severity {v} (`{}`)", c.kind, c.env);
            }
            None => {
                let _ = writeln!(
                    s,
                    "- {}: no severity of the grid drops every algorithm's median by {}; the \
                     closest is `{}` (its smallest median drop, {:.2}, is the largest of the grid)",
                    c.kind,
                    p.min_drop,
                    c.env,
                    c.medians.iter().map(|m| m.1).fold(f64::INFINITY, f64::min)
                );
            }
        }
    }
    s
}

/// Median drop vs severity, one panel per kind, one curve per algorithm; the chosen
/// severity marked.
pub fn figure(p: &Pilot, path: &Path) -> Result<()> {
    use crate::plot::{Chart, Curve, write_grid_png};
    let algos = algos_of(&p.rows);
    let charts: Vec<Chart> = p
        .choices
        .iter()
        .map(|c| {
            let mut sevs: Vec<f64> = p
                .rows
                .iter()
                .filter(|r| r.kind.as_deref() == Some(c.kind.as_str()))
                .filter_map(|r| r.severity)
                .collect();
            sevs.sort_by(f64::total_cmp);
            sevs.dedup();
            let curves = algos
                .iter()
                .map(|&a| Curve {
                    label: a.name().to_string(),
                    points: sevs
                        .iter()
                        .filter_map(|&sv| {
                            let m = medians_on(&p.rows, &grid_env(&c.kind, sv));
                            m.iter().find(|x| x.0 == a).map(|x| (sv, x.1))
                        })
                        .collect(),
                    band: Vec::new(),
                })
                .collect();
            Chart {
                title: format!("{}: median drop H − R(0)", c.kind),
                x_label: "severity".into(),
                y_label: "drop (return units)".into(),
                curves,
                markers: match c.severity {
                    Some(v) => vec![(v, format!("picked {v}"))],
                    // None reached the threshold: mark the closest, which the sweep may use.
                    None => c
                        .env
                        .rsplit_once('@')
                        .and_then(|(_, s)| s.parse::<f64>().ok())
                        .map(|v| vec![(v, format!("closest {v} (none ≥ {})", p.min_drop))])
                        .unwrap_or_default(),
                },
            }
        })
        .collect();
    let rows = charts.len().div_ceil(2).max(1) as u32;
    write_grid_png(&charts, 2, path, (1200, 420 * rows))
}

/// Per algorithm, a median drop.
pub type Medians = Vec<(Algo, f64)>;

pub use crate::stats::median;

/// Per algorithm (in first-seen order), the median drop of `rows` on `env`.
pub fn medians_on(rows: &[PilotRow], env: &str) -> Vec<(Algo, f64)> {
    algos_of(rows)
        .into_iter()
        .filter_map(|a| {
            let d: Vec<f64> = rows
                .iter()
                .filter(|r| r.algo == a && r.env == env)
                .map(|r| r.drop)
                .collect();
            (!d.is_empty()).then(|| (a, median(&d)))
        })
        .collect()
}

/// The smallest severity of `sevs` where every algorithm's median drop ≥ `min_drop` (a NaN
/// median never qualifies). When none qualifies, the severity that comes closest: the one
/// whose smallest median drop over algorithms is largest (the smaller severity on a tie), with
/// `severity: None` to say the threshold was not met.
pub fn choose(rows: &[PilotRow], kind: &str, sevs: &[f64], min_drop: f64) -> Choice {
    let mut sorted = sevs.to_vec();
    sorted.sort_by(f64::total_cmp);
    let worst = |m: &[(Algo, f64)]| {
        m.iter().map(|x| x.1).fold(f64::INFINITY, |a, b| {
            if b.is_nan() {
                f64::NEG_INFINITY
            } else {
                a.min(b)
            }
        })
    };
    // (severity, its smallest median drop, the medians).
    let mut closest: Option<(f64, f64, Medians)> = None;
    for &s in &sorted {
        let env = grid_env(kind, s);
        let m = medians_on(rows, &env);
        if m.is_empty() {
            continue;
        }
        let w = worst(&m);
        if w >= min_drop {
            return Choice {
                kind: kind.into(),
                severity: Some(s),
                env,
                medians: m,
            };
        }
        if closest.as_ref().is_none_or(|c| w > c.1) {
            closest = Some((s, w, m));
        }
    }
    let (s, _, medians) = closest.unwrap_or((sorted.last().copied().unwrap_or(1.0), 0.0, vec![]));
    Choice {
        kind: kind.into(),
        severity: None,
        env: grid_env(kind, s),
        medians,
    }
}

/// Parses `KIND=S1,S2,...` (a `--grid` value).
pub fn parse_grid_entry(s: &str) -> Result<(String, Vec<f64>)> {
    let (kind, list) = s
        .split_once('=')
        .with_context(|| format!("--grid {s}: expected KIND=S1,S2,... (e.g. rom=1,1.2,1.4)"))?;
    let sevs = list
        .split(',')
        .map(|x| {
            let v: f64 = x
                .trim()
                .parse()
                .with_context(|| format!("--grid {s}: {x:?} is not a number"))?;
            if !(v.is_finite() && v >= 0.0) {
                bail!("--grid {s}: severity {v} must be finite and ≥ 0");
            }
            Ok(v)
        })
        .collect::<Result<Vec<f64>>>()?;
    parse_env(&grid_env(kind, sevs[0])).with_context(|| format!("--grid {s}"))?;
    Ok((kind.to_string(), sevs))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(algo: Algo, seed: u64, kind: &str, s: f64, drop: f64) -> PilotRow {
        PilotRow {
            algo,
            seed,
            env: grid_env(kind, s),
            kind: Some(kind.into()),
            severity: Some(s),
            healthy: -5.0,
            ret: -5.0 - drop,
            drop,
            distance: 0.1,
        }
    }

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn picks_the_smallest_severity_that_hurts_every_algorithm() {
        let mut rows = Vec::new();
        for seed in 0..3 {
            // TD3 is hurt from severity 1, SAC only from 2 (its seed 2 an outlier at 1).
            rows.push(row(Algo::Td3, seed, "rom", 1.0, 6.0));
            rows.push(row(Algo::Td3, seed, "rom", 2.0, 9.0));
            let sac1 = if seed == 2 { 8.0 } else { 1.0 };
            rows.push(row(Algo::Sac, seed, "rom", 1.0, sac1));
            rows.push(row(Algo::Sac, seed, "rom", 2.0, 5.0));
        }
        let c = choose(&rows, "rom", &[2.0, 1.0], 5.0);
        assert_eq!(c.severity, Some(2.0));
        assert_eq!(c.env, "rom@2");
        assert_eq!(c.medians, vec![(Algo::Td3, 9.0), (Algo::Sac, 5.0)]);
    }

    #[test]
    fn no_severity_that_hurts_all_takes_the_closest() {
        // At 4 SAC's drop falls again (as structural damage's does past 3): 3 comes closest.
        let rows = vec![
            row(Algo::Td3, 0, "damping", 1.0, 0.5),
            row(Algo::Sac, 0, "damping", 1.0, 0.2),
            row(Algo::Td3, 0, "damping", 3.0, 2.0),
            row(Algo::Sac, 0, "damping", 3.0, 1.8),
            row(Algo::Td3, 0, "damping", 4.0, 4.0),
            row(Algo::Sac, 0, "damping", 4.0, 1.5),
        ];
        let c = choose(&rows, "damping", &[1.0, 3.0, 4.0], 5.0);
        assert_eq!(c.severity, None);
        assert_eq!(c.env, "damping@3");
        assert_eq!(c.medians, vec![(Algo::Td3, 2.0), (Algo::Sac, 1.8)]);
    }

    #[test]
    fn nan_drop_never_qualifies() {
        let rows = vec![row(Algo::Ppo, 0, "rom", 1.0, f64::NAN)];
        assert_eq!(choose(&rows, "rom", &[1.0], 5.0).severity, None);
    }

    #[test]
    fn grid_entries_parse_or_say_why() {
        assert_eq!(
            parse_grid_entry("rom=1, 1.2").unwrap(),
            ("rom".to_string(), vec![1.0, 1.2])
        );
        for bad in ["rom", "rom=x", "rom=-1", "nosuch=1"] {
            assert!(parse_grid_entry(bad).is_err(), "{bad}");
        }
    }
}
