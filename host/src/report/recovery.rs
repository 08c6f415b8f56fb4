//! The study's question in the report: per fault, how every arm (algorithm × transfer)
//! recovers ([`crate::metrics::recovery`]), the verdict ([`crate::metrics::verdict`]) and
//! their figures (y(t) with bands and T90, the forest plot of nAUC differences).
//!
//! Inputs per Stage-3 run: its curve (`evals.csv`, step 0 included), H = its Stage-1 run's
//! asymptote, R* = the fault's best seed-mean asymptote over arms (the final evaluations, on
//! the same fixed episodes as R(0), so y compares like with like), and its thread count
//! (`done.json`) for the CPU-minutes.
//!
//! The controls: every Stage-1 policy *frozen* (unadapted) and zero action, scored on the
//! same fresh episodes as the adapted policies' final evaluation (`final_eval.json`), so
//! "adapted − frozen" is paired by seed and by episode.

use super::data::{CellResult, Data};
use super::study;
use super::tables::Table;
use crate::metrics::bootstrap::{Bootstrap, Interval, mean_interval, paired_interval};
use crate::metrics::recovery::{Case, Recovery, RecoveryConfig, best_known, reached, recovery};
use crate::metrics::verdict::{
    ArmScores, FaultOutcome, FaultScores, Outcome, Rule, Verdict, decide,
};
use crate::plot::{self, Chart, Curve, Forest};
use crate::stats::summarize;
use crate::train_loop::Algo;
use anyhow::Result;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One finished Stage-3 run with its recovery.
pub(super) struct Run<'a> {
    pub(super) cell: &'a CellResult,
    pub(super) rec: Recovery,
    pub(super) final_return: f64,
}

/// Every run on one fault.
pub(super) struct FaultRuns<'a> {
    pub(super) fault: String,
    pub(super) best_known: Option<f64>,
    pub(super) runs: Vec<Run<'a>>,
    /// The frozen Stage-1 policy's mean return on the fresh final episodes, by (algo, seed).
    pub(super) frozen: Vec<(Key, f64)>,
    /// Zero action on those episodes.
    pub(super) zero: Option<f64>,
    /// Runs whose curve cannot be measured: (cell id, why).
    pub(super) errors: Vec<(String, String)>,
}

/// The recovery of every finished Stage-3 run, per fault in the plan's order.
pub(super) struct Recoveries<'a> {
    /// Its settings; `budgets[0]` is the verdict's budget.
    pub(super) cfg: RecoveryConfig,
    pub(super) faults: Vec<FaultRuns<'a>>,
}

/// Which faults a verdict is taken over.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Group {
    /// The study's four kinds (at any single severity, e.g. the pilot's).
    Kinds,
    /// The study's coded faults (presets).
    Coded,
    /// Anything else (coupled, progressive, edits).
    Other,
}

pub(super) fn group(fault: &str) -> Group {
    if study::FAULTS
        .iter()
        .any(|k| fault == *k || fault.strip_prefix(k).is_some_and(is_severity))
    {
        Group::Kinds
    } else if crate::pilot::CODED.contains(&fault) {
        Group::Coded
    } else {
        Group::Other
    }
}

/// `@S` with a number S.
fn is_severity(rest: &str) -> bool {
    rest.strip_prefix('@')
        .is_some_and(|s| s.parse::<f64>().is_ok())
}

/// The study's fault a name stands for at severity 1 (the study's figures are for those).
pub(super) fn study_fault(fault: &str) -> Option<&'static str> {
    let coded = match fault {
        "rom-xml" => Some("rom"),
        "damping-xml" => Some("damping"),
        "actuator-xml" => Some("actuator"),
        "structural-xml" | "structural-l-xml" => Some("structural"),
        _ => None,
    };
    coded.or_else(|| {
        study::FAULTS
            .iter()
            .copied()
            .find(|k| fault == *k || fault.strip_prefix(k) == Some("@1"))
    })
}

/// A run's final return: fresh episodes when it has them, else its asymptote.
pub(super) fn final_return(c: &CellResult) -> f64 {
    c.final_eval
        .as_ref()
        .map_or(c.metrics.asymptote, |f| f.return_mean)
}

/// H of (algo, seed): its Stage-1 run's asymptote (NaN when unfinished).
fn healthy(d: &Data, algo: Algo, seed: u64) -> f64 {
    d.normal(algo)
        .iter()
        .find(|c| c.cell.seed == seed)
        .map_or(f64::NAN, |c| c.metrics.asymptote)
}

pub(super) fn compute(d: &Data) -> Recoveries<'_> {
    let cfg = RecoveryConfig {
        budgets: d.plan.metrics.nauc_budgets.to_vec(),
        stay: 3,
        asymptote_evals: d.plan.metrics.asymptote_evals,
        min_gap: d.plan.metrics.min_gap,
    };
    let arms = d.arms();
    let faults = d
        .plan
        .faults
        .iter()
        .map(|fault| {
            let finals: Vec<f64> = arms
                .iter()
                .filter_map(|a| {
                    let xs: Vec<f64> = d
                        .stage3(a, fault)
                        .iter()
                        .map(|c| c.metrics.asymptote)
                        .filter(|x| x.is_finite())
                        .collect();
                    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
                })
                .collect();
            let r_star = best_known(&finals);
            let mut runs = Vec::new();
            let mut errors = Vec::new();
            for a in &arms {
                for c in d.stage3(a, fault) {
                    let h = healthy(d, c.cell.algo, c.cell.seed);
                    let threads = c.done.and_then(|dn| dn.threads).unwrap_or(1);
                    match recovery(&c.rows, h, r_star.unwrap_or(f64::NAN), threads, &cfg) {
                        Ok(rec) => runs.push(Run {
                            cell: c,
                            rec,
                            final_return: final_return(c),
                        }),
                        Err(e) => errors.push((c.cell.id.clone(), e.to_string())),
                    }
                }
            }
            let (frozen, zero) = controls(d, fault, &runs, &mut errors);
            FaultRuns {
                fault: fault.clone(),
                best_known: r_star,
                runs,
                frozen,
                zero,
                errors,
            }
        })
        .collect();
    Recoveries { cfg, faults }
}

/// (algorithm, seed).
type Key = (Algo, u64);

/// A frozen control to score: whose, on which episodes (seed, first, count), which model.
struct Job {
    key: Key,
    episodes: (u64, usize, usize),
    model: PathBuf,
}

/// The frozen and zero-action controls of one fault (see the module notes); failures are
/// noted in `errors` and leave the control out.
fn controls(
    d: &Data,
    fault: &str,
    runs: &[Run],
    errors: &mut Vec<(String, String)>,
) -> (Vec<(Key, f64)>, Option<f64>) {
    use rayon::prelude::*;
    // One job per (algo, seed) with a final evaluation: its episodes, its Stage-1 model.
    let mut jobs: Vec<Job> = Vec::new();
    for r in runs {
        let c = &r.cell.cell;
        let Some(f) = &r.cell.final_eval else {
            continue;
        };
        if jobs.iter().any(|j| j.key == (c.algo, c.seed)) {
            continue;
        }
        if let Some(s1) = d.normal(c.algo).iter().find(|s| s.cell.seed == c.seed) {
            jobs.push(Job {
                key: (c.algo, c.seed),
                episodes: (f.seed, f.first_episode, f.episodes),
                model: crate::pilot::model_of(&s1.cell.dir(&d.runs), c.algo),
            });
        }
    }
    let scored: Vec<Result<f64>> = jobs
        .par_iter()
        .map(|j| {
            let (seed, first, n) = j.episodes;
            crate::pilot::evaluate_file(&j.model, fault, first, n, seed).map(|e| e.ret.mean)
        })
        .collect();
    let mut frozen = Vec::new();
    for (j, v) in jobs.iter().zip(scored) {
        match v {
            Ok(v) => frozen.push((j.key, v)),
            Err(e) => errors.push((
                format!("{}/seed{}/normal", j.key.0.name(), j.key.1),
                format!("frozen control: {e:#}"),
            )),
        }
    }
    let zero = jobs.first().and_then(|j| {
        let (seed, first, n) = j.episodes;
        let cfg = faultflow_core::env::EnvConfig {
            faults: crate::env_name::parse_env(fault).ok()?,
            ..Default::default()
        };
        crate::eval::evaluate_from(&mut crate::eval::ZeroPolicy, &cfg, first, n, seed)
            .ok()
            .map(|e| e.ret.mean)
    });
    (frozen, zero)
}

impl<'a> FaultRuns<'a> {
    /// The frozen control of a run's (algo, seed).
    fn frozen_of(&self, r: &Run) -> Option<f64> {
        let k = (r.cell.cell.algo, r.cell.cell.seed);
        self.frozen.iter().find(|f| f.0 == k).map(|f| f.1)
    }

    /// The runs of one arm.
    fn arm(&self, algo: Algo, transfer: &str) -> Vec<&Run<'a>> {
        self.runs
            .iter()
            .filter(|r| {
                r.cell.cell.algo == algo && r.cell.cell.transfer.as_deref() == Some(transfer)
            })
            .collect()
    }

    /// The algorithms present, in the plan's order.
    fn algos(&self) -> Vec<Algo> {
        let mut v: Vec<Algo> = Vec::new();
        for (a, _) in self.arms() {
            if !v.contains(&a) {
                v.push(a);
            }
        }
        v
    }

    /// The arms present, in the plan's order.
    fn arms(&self) -> Vec<(Algo, String)> {
        let mut v: Vec<(Algo, String)> = Vec::new();
        for r in &self.runs {
            let k = (
                r.cell.cell.algo,
                r.cell.cell.transfer.clone().unwrap_or_default(),
            );
            if !v.contains(&k) {
                v.push(k);
            }
        }
        v
    }
}

fn boot() -> Bootstrap {
    Bootstrap::default()
}

/// `mean [lo, hi]` over the finite values (bootstrap over seeds), `x (1)`, or `–`.
fn fmt_iv(xs: &[f64], digits: usize) -> String {
    let v: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    match mean_interval(&v, &boot()) {
        None => "–".into(),
        Some(i) if i.degenerate() => format!("{:.*} (1)", digits, i.mean),
        Some(i) => format!(
            "{:.*} [{:.*}, {:.*}]",
            digits, i.mean, digits, i.lo, digits, i.hi
        ),
    }
}

/// Steps to a level over seeds: the mean of those that got there, `(k/n)`.
fn fmt_reach(xs: &[Option<u64>], undefined: usize) -> String {
    let n = xs.len();
    if undefined == n && n > 0 {
        return "nothing to recover".into();
    }
    let got: Vec<f64> = xs.iter().flatten().map(|&s| s as f64).collect();
    if got.is_empty() {
        return format!("not reached (0/{n})");
    }
    let m = got.iter().sum::<f64>() / got.len() as f64;
    format!("{} ({}/{n})", super::data::fmt_steps(m), got.len())
}

/// The `i`-th configured budget of a recovery (0 when absent, which no area has).
fn r_budget(rec: &Recovery, i: usize) -> u64 {
    rec.nauc.get(i).map_or(0, |a| a.budget)
}

/// `10k`-style label of the `i`-th budget.
fn budget_label(r: &Recoveries, i: usize) -> String {
    r.cfg.budgets.get(i).map_or("–".into(), |&b| {
        super::data::fmt_steps(b as f64)
            .replace(".0 k", "k")
            .replace(' ', "")
    })
}

/// The verdict's budget.
fn verdict_budget(r: &Recoveries) -> u64 {
    r.cfg.budgets.first().copied().unwrap_or(0)
}

/// The recovery table: one row per fault × algorithm × transfer.
pub(super) fn table(r: &Recoveries) -> Table {
    let mut rows = Vec::new();
    for f in &r.faults {
        let sf = study_fault(&f.fault);
        for (algo, t) in f.arms() {
            let runs = f.arm(algo, &t);
            let col = |g: &dyn Fn(&Run) -> f64| runs.iter().map(|r| g(r)).collect::<Vec<f64>>();
            let undefined = runs
                .iter()
                .filter(|r| r.rec.case != Case::Recovering)
                .count();
            let nauc = |i: usize| col(&|r| r.rec.nauc_at(r_budget(&r.rec, i)).unwrap_or(f64::NAN));
            rows.push(vec![
                f.fault.clone(),
                study::display_name(algo).to_string(),
                t.clone(),
                runs.len().to_string(),
                fmt_iv(&col(&|r| r.rec.healthy), 2),
                fmt_iv(&col(&|r| r.rec.start), 2),
                fmt_iv(&col(&|r| r.rec.drop), 2),
                f.best_known.map_or("–".into(), |x| format!("{x:.2}")),
                fmt_reach(
                    &runs.iter().map(|r| r.rec.t50).collect::<Vec<_>>(),
                    undefined,
                ),
                fmt_reach(
                    &runs.iter().map(|r| r.rec.t90).collect::<Vec<_>>(),
                    undefined,
                ),
                fmt_iv(&nauc(0), 2),
                fmt_iv(&nauc(1), 2),
                fmt_iv(&col(&|r| r.rec.asymptote), 2),
                fmt_iv(&col(&|r| r.final_return), 2),
                fmt_iv(&col(&|r| f.frozen_of(r).unwrap_or(f64::NAN)), 2),
                fmt_iv(
                    &col(&|r| r.final_return - f.frozen_of(r).unwrap_or(f64::NAN)),
                    2,
                ),
                f.zero.map_or("–".into(), |z| format!("{z:.2}")),
                fmt_iv(&col(&|r| r.rec.final_distance), 3),
                fmt_iv(&col(&|r| r.rec.cpu_minutes_t90.unwrap_or(f64::NAN)), 2),
                sf.and_then(|k| study::asymptote(algo, k))
                    .map_or("–".into(), |x| format!("{x:.1}")),
                sf.and_then(|k| study::converge_steps(algo, k))
                    .map_or("–".into(), super::data::fmt_steps),
            ]);
        }
    }
    Table {
        name: "recovery".into(),
        title: "Recovery after the fault".into(),
        note: format!(
            "Per fault, algorithm and transfer, over seeds: mean [95 % seed bootstrap \
             interval] (one seed: `(1)`). H: the Stage-1 run's asymptote; R(0): the return at \
             step 0 of Stage 3, before any update; drop = H − R(0); R*: the fault's best \
             seed-mean asymptote of any arm (on the same fixed episodes as R(0)); y(t) = \
             (R(t) − R(0)) / (R* − R(0)) (undefined, \"nothing to recover\", when \
             R* − R(0) ≤ {}); T50/T90: first evaluation where y ≥ 0.5/0.9 and stays \
             for {} evaluations (mean over the seeds that got there, got there / seeds); \
             nAUC: area under y over the first {}/{} env steps ÷ the budget (– where a run \
             is shorter); asymptote: mean of the final {} evaluations; final return: the \
             final policy on the fresh episodes of `final_eval.json` (100 in the shipped \
             sweeps); frozen: the Stage-1 policy, unadapted, on those same episodes, and \
             adapted − frozen its seed-paired difference; zero action: no torque on them; \
             CPU-min: wall time × threads from step 0 to T90. The study's columns: its \
             published asymptote and steps to converge at severity 1 (coded faults and \
             severity-1 kinds only).",
            r.cfg.min_gap,
            r.cfg.stay,
            budget_label(r, 0),
            budget_label(r, 1),
            r.cfg.asymptote_evals
        ),
        header: [
            "fault",
            "algorithm",
            "transfer",
            "seeds",
            "H",
            "R(0)",
            "drop",
            "R*",
            "T50",
            "T90",
            "nAUC A",
            "nAUC B",
            "asymptote",
            "final return (fresh episodes)",
            "frozen (same episodes)",
            "adapted − frozen",
            "zero action (same episodes)",
            "final distance (m)",
            "CPU-min to T90",
            "study asymptote",
            "study steps to converge",
        ]
        .map(String::from)
        .to_vec()
        .into_iter()
        .map(|h| match h.as_str() {
            "nAUC A" => format!("nAUC {}", budget_label(r, 0)),
            "nAUC B" => format!("nAUC {}", budget_label(r, 1)),
            _ => h,
        })
        .collect(),
        rows,
    }
}

/// One row per run: the numbers behind [`table`], for other tools (and the resume test).
pub(super) fn runs_table(r: &Recoveries) -> Table {
    let o = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.6}"));
    let mut rows = Vec::new();
    for f in &r.faults {
        for run in &f.runs {
            let c = &run.cell.cell;
            let rec = &run.rec;
            rows.push(vec![
                c.id.clone(),
                f.fault.clone(),
                c.algo.name().into(),
                c.transfer.clone().unwrap_or_default(),
                c.seed.to_string(),
                format!("{:?}", rec.case),
                format!("{:.6}", rec.healthy),
                format!("{:.6}", rec.start),
                format!("{:.6}", rec.drop),
                format!("{:.6}", rec.best_known),
                rec.t50.map_or(String::new(), |s| s.to_string()),
                rec.t90.map_or(String::new(), |s| s.to_string()),
                o(rec.nauc_at(r_budget(rec, 0))),
                o(rec.nauc_at(r_budget(rec, 1))),
                format!("{:.6}", rec.asymptote),
                format!("{:.6}", run.final_return),
                o(f.frozen_of(run)),
                format!("{:.6}", rec.final_distance),
                o(rec.cpu_minutes_t90),
            ]);
        }
    }
    Table {
        name: "recovery_runs".into(),
        title: "Recovery per run".into(),
        note: format!(
            "nauc_a, nauc_b: over the first {} and {} env steps",
            budget_label(r, 0),
            budget_label(r, 1)
        ),
        header: [
            "id",
            "fault",
            "algo",
            "transfer",
            "seed",
            "case",
            "healthy",
            "r0",
            "drop",
            "r_star",
            "t50",
            "t90",
            "nauc_a",
            "nauc_b",
            "asymptote",
            "final_return",
            "frozen_return",
            "final_distance",
            "cpu_min_t90",
        ]
        .map(String::from)
        .to_vec(),
        rows,
    }
}

/// The verdict over the faults of `group` (none when the sweep has none of them).
pub(super) fn verdict(rec: &Recoveries, group_of: Group) -> Option<Verdict> {
    let faults: Vec<FaultScores> = rec
        .faults
        .iter()
        .filter(|f| group(&f.fault) == group_of)
        .map(|f| FaultScores {
            fault: f.fault.clone(),
            arms: f
                .arms()
                .into_iter()
                .map(|(algo, t)| ArmScores {
                    scores: f
                        .arm(algo, &t)
                        .iter()
                        .map(|r| {
                            (
                                r.cell.cell.seed,
                                r.rec.nauc_at(verdict_budget(rec)).unwrap_or(f64::NAN),
                            )
                        })
                        .collect(),
                    algo,
                    transfer: t,
                })
                .collect(),
        })
        .collect();
    let rule = Rule {
        metric: format!("nAUC over the first {} env steps", budget_label(rec, 0)),
        ..Rule::default()
    };
    (!faults.is_empty()).then(|| decide(&faults, &rule))
}

fn fmt_diff(i: &Option<Interval>) -> String {
    match i {
        None => "–".into(),
        Some(i) if i.degenerate() => format!("{:+.2} (1 seed)", i.mean),
        Some(i) => format!("{:+.2} [{:+.2}, {:+.2}]", i.mean, i.lo, i.hi),
    }
}

/// The verdict as a heading, its rule, and a per-fault table.
pub(super) fn verdict_section(
    r: &Recoveries,
    v: &Verdict,
    what: &str,
    name: &str,
) -> (String, Table) {
    let b = budget_label(r, 0);
    let word = match v.outcome {
        Outcome::Supports => "supported",
        Outcome::Contradicts => "contradicted",
        Outcome::Inconclusive => "inconclusive",
    };
    let mut baselines: Vec<Algo> = Vec::new();
    for f in &v.faults {
        for c in &f.comparisons {
            if !baselines.contains(&c.algo) {
                baselines.push(c.algo);
            }
        }
    }
    let mut header = vec!["fault".to_string(), format!("CFlowNets best (nAUC {b})")];
    for b in &baselines {
        header.push(format!(
            "{} best; CFlowNets − {}",
            study::display_name(*b),
            study::display_name(*b)
        ));
    }
    header.push("outcome".into());
    let rows =
        v.faults
            .iter()
            .map(|f| {
                let mut r = vec![
                    f.fault.clone(),
                    f.proposed.as_ref().map_or("–".into(), |b| {
                        format!("{} {:.2} ({} seeds)", b.transfer, b.mean, b.seeds)
                    }),
                ];
                for b in &baselines {
                    r.push(
                        f.comparisons
                            .iter()
                            .find(|c| c.algo == *b)
                            .map_or("–".into(), |c| {
                                let best = c.best.as_ref().map_or("–".into(), |x| {
                                    format!("{} {:.2}", x.transfer, x.mean)
                                });
                                format!("{best}; {}", fmt_diff(&c.diff))
                            }),
                    );
                }
                r.push(
                    match f.outcome {
                        FaultOutcome::Ahead => "CFlowNets ahead",
                        FaultOutcome::Behind => "CFlowNets behind",
                        FaultOutcome::Neither => "neither",
                        FaultOutcome::NoData => "no data",
                    }
                    .into(),
                );
                r
            })
            .collect();
    let text = format!(
        "**\"{}\" on {what}: {word}.** CFlowNets ahead on {} and behind on {} of {} faults; \
         {} needed.\n\nThe rule: {}\n\n",
        v.claim,
        v.ahead,
        v.behind,
        v.faults.len(),
        v.needed,
        v.rule
    );
    let table = Table {
        name: name.into(),
        title: format!("Verdict on {what}, per fault"),
        note: format!(
            "Each algorithm's best transfer by mean nAUC over the first {b} env steps; \
             differences: mean [95 % seed-paired bootstrap interval]."
        ),
        header,
        rows,
    };
    (text, table)
}

/// Mean y over the seeds of `runs` at the evaluations all of them have, with a 95 % band.
fn mean_y(label: String, runs: &[&Run]) -> Option<(Curve, Vec<f64>)> {
    let runs: Vec<&&Run> = runs.iter().filter(|r| !r.rec.y.is_empty()).collect();
    let n = runs.iter().map(|r| r.rec.y.len()).min()?;
    let mut c = Curve {
        label: format!("{label} (n={})", runs.len()),
        ..Curve::default()
    };
    let mut ys = Vec::with_capacity(n);
    for i in 0..n {
        let x = runs[0].cell.rows[i].env_steps as f64;
        let v: Vec<f64> = runs.iter().map(|r| r.rec.y[i]).collect();
        let s = summarize(&v);
        c.points.push((x, s.mean));
        c.band.push((x, s.mean - s.ci95, s.mean + s.ci95));
        ys.push(s.mean);
    }
    Some((c, ys))
}

/// Per fault, a panel per algorithm with y(t) per transfer and the seed-mean curve's T90;
/// then the forest plot. Returns (file, caption) pairs.
pub(super) fn figures(
    r: &Recoveries,
    verdicts: &[&Verdict],
    out: &Path,
) -> Result<Vec<(PathBuf, String)>> {
    let mut written = Vec::new();
    for f in &r.faults {
        let charts: Vec<Chart> = f
            .algos()
            .iter()
            .map(|&a| {
                let mut curves = Vec::new();
                let mut markers = Vec::new();
                for (algo, t) in f.arms() {
                    if algo != a {
                        continue;
                    }
                    if let Some((c, ys)) = mean_y(t.clone(), &f.arm(algo, &t)) {
                        if let Some(i) = reached(&ys, 0.9, r.cfg.stay) {
                            markers.push((c.points[i].0, format!("T90 {t}")));
                        }
                        curves.push(c);
                    }
                }
                Chart {
                    title: format!("{} on {}", study::display_name(a), f.fault),
                    x_label: "env steps after the fault".into(),
                    y_label: "recovery y (mean, 95% CI over seeds)".into(),
                    curves,
                    markers,
                }
            })
            .filter(|c| !c.curves.is_empty())
            .collect();
        if charts.is_empty() {
            continue;
        }
        let p = out.join(format!(
            "recovery-{}.png",
            crate::sweep::spec::env_label(&f.fault)
        ));
        let rows = charts.len().div_ceil(2) as u32;
        plot::write_grid_png(&charts, 2, &p, (1200, 380 * rows.max(1)))?;
        written.push((
            p,
            format!(
                "Recovery y(t) on `{}` per algorithm and transfer (T90 of the seed-mean curve marked)",
                f.fault
            ),
        ));
    }
    // Forest: CFlowNets' best − each baseline's best; params+buffer − params per algorithm.
    let mut vs = Vec::new();
    for v in verdicts {
        for fv in &v.faults {
            for c in &fv.comparisons {
                if let Some(i) = c.diff {
                    vs.push((
                        format!("{}: CFN − {}", fv.fault, c.algo.name()),
                        i.mean,
                        i.lo,
                        i.hi,
                    ));
                }
            }
        }
    }
    let tr: Vec<_> = buffer_gains(r)
        .into_iter()
        .map(|(f, a, i)| (format!("{f}: {}", a.name()), i.mean, i.lo, i.hi))
        .collect();
    if !vs.is_empty() || !tr.is_empty() {
        let b = budget_label(r, 0);
        let p = out.join("forest.png");
        let n = vs.len().max(tr.len()).max(1) as u32;
        plot::write_forest_png(
            &[
                Forest {
                    title: format!("nAUC {b}: CFlowNets' best − baseline's best"),
                    x_label: "difference (95% seed-paired bootstrap)".into(),
                    rows: vs,
                },
                Forest {
                    title: format!("nAUC {b}: params+buffer − params"),
                    x_label: "difference (95% seed-paired bootstrap)".into(),
                    rows: tr,
                },
            ],
            &p,
            (1500, 120 + 22 * n),
        )?;
        written.push((
            p,
            format!(
                "Forest plot of nAUC (first {b} steps) differences: CFlowNets against each \
                 baseline (best transfers), and what the replay buffer adds to the parameters"
            ),
        ));
    }
    Ok(written)
}

/// `params+buffer` − `params` nAUC over `budget` steps of `algo` on `f`, paired by seed.
pub(super) fn buffer_gain(f: &FaultRuns, algo: Algo, budget: u64) -> Option<Interval> {
    let score = |t: &str| -> Vec<(u64, f64)> {
        f.arm(algo, t)
            .iter()
            .filter_map(|r| r.rec.nauc_at(budget).map(|x| (r.cell.cell.seed, x)))
            .collect()
    };
    let (pb, p) = (score("params+buffer"), score("params"));
    let pairs: Vec<(f64, f64)> = pb
        .iter()
        .filter_map(|(s, x)| p.iter().find(|(s2, _)| s2 == s).map(|(_, y)| (*x, *y)))
        .collect();
    paired_interval(&pairs, &boot())
}

/// [`buffer_gain`] on the verdict's budget for every fault and algorithm that has both
/// transfers, in the plan's order: (fault, algorithm, interval).
fn buffer_gains(r: &Recoveries) -> Vec<(String, Algo, Interval)> {
    r.faults
        .iter()
        .flat_map(|f| {
            f.algos().into_iter().filter_map(move |a| {
                buffer_gain(f, a, verdict_budget(r)).map(|i| (f.fault.clone(), a, i))
            })
        })
        .collect()
}

/// The buffer's gain per fault and algorithm as a table.
pub(super) fn buffer_table(r: &Recoveries) -> Table {
    let rows = buffer_gains(r)
        .into_iter()
        .map(|(f, a, i)| vec![f, study::display_name(a).into(), fmt_diff(&Some(i))])
        .collect();
    Table {
        name: "buffer".into(),
        title: "What the replay buffer adds: params+buffer − params".into(),
        note: format!(
            "nAUC over the first {} env steps, mean of the per-seed differences [95 % \
             seed-paired bootstrap interval]. The study: transferring the buffer helps early.",
            budget_label(r, 0)
        ),
        header: vec![
            "fault".into(),
            "algorithm".into(),
            format!("nAUC {} difference", budget_label(r, 0)),
        ],
        rows,
    }
}

/// Lines naming the runs that could not be measured.
pub(super) fn errors_text(r: &Recoveries) -> String {
    let mut s = String::new();
    for f in &r.faults {
        for (id, e) in &f.errors {
            let _ = writeln!(s, "- `{id}`: {e}");
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_and_study_faults() {
        assert_eq!(group("rom"), Group::Kinds);
        assert_eq!(group("damping@20"), Group::Kinds);
        assert_eq!(group("rom-xml"), Group::Coded);
        assert_eq!(group("rom+damping"), Group::Other);
        assert_eq!(group("structural~2000"), Group::Other);
        assert_eq!(study_fault("rom@1"), Some("rom"));
        assert_eq!(study_fault("rom@1.4"), None);
        assert_eq!(study_fault("structural-l-xml"), Some("structural"));
        assert_eq!(study_fault("damping"), Some("damping"));
    }
}
