//! How one Stage-3 run recovers from its fault, from its evaluation curve.
//!
//! A Stage-3 run starts from a policy trained on the healthy arm (Stage 1) and adapts it on the
//! faulted arm. Its first evaluation is at env step 0, before any adaptation: that is R(0).
//! Given H, the healthy return (e.g. the Stage-1 run's asymptote), and R*, the fault's
//! best-known return ([`best_known`]), [`recovery`] gives:
//!
//! - **drop** H − R(0): what the fault costs the unadapted policy;
//! - **recovery** y(t) = (R(t) − R(0)) / (R* − R(0)) at every evaluation: 0 at step 0, 1 at the
//!   best-known return;
//! - **T50, T90**: the env steps of the first evaluation where y ≥ 0.5 (0.9) and stays so for
//!   `stay` evaluations in a row, that one included (default 3); `None` when no such run of
//!   evaluations exists. The time is the evaluation's own step, not interpolated between
//!   evaluations; a crossing in the last `stay − 1` evaluations is not confirmed and does not
//!   count;
//! - **nAUC(B)**: ∫₀ᴮ y dt / B by the trapezoid rule over the evaluation points, y linearly
//!   interpolated at B; 1 is "recovered at once", 0 "never moved". `None` when the curve ends
//!   before B (no guess at what it would have done), when a y it needs is NaN, or when B = 0;
//! - **asymptote**: the mean return of the final evaluations ([`super::study::asymptote`]);
//! - **final distance**: the last evaluation's mean final fingertip distance;
//! - **CPU-minutes to T90**: (wall seconds at T90 − wall seconds at step 0) × threads / 60.
//!   Runs record wall-clock seconds only (`EvalRow::wall_s`, evaluations included), so this is
//!   the CPU time the run was *given* (its thread count, e.g. cores ÷ jobs in a sweep) up to
//!   T90, an upper bound on the CPU time it used.
//!
//! **y is not clipped**, neither in the curve nor in the area. A policy that gets worse than
//! R(0) has y < 0 and that must count against it (docs/results.md has CFlowNets ending below
//! their step-0 return on two faults); and clipping would turn zero-mean evaluation noise into
//! a bias: a flat curve jittering ±0.1 around y = 0 has nAUC ≈ 0 unclipped but ≈ 0.05 clipped
//! at 0, as if it had recovered a little. y above 1 (a run beating the best-known level for a
//! while) is kept for the same reason. The area stays linear in the returns.
//!
//! **Nothing to recover**: when R* − R(0) ≤ `min_gap` (default 0: exactly when R* ≤ R(0)),
//! y is undefined — a fault with no drop, or a run that starts at the best level anyone
//! reached. Then [`Case::NothingToRecover`], no y, and T50, T90, nAUC and CPU-minutes are
//! `None`, never ±inf. A small positive `min_gap` (return units) keeps a gap of evaluation
//! noise from being blown up into a y curve. A NaN R(0) or R* gives [`Case::NotFinite`], the
//! same `None`s.
//!
//! A curve without a step-0 evaluation, an empty one, or one whose env steps do not increase
//! is refused with a [`CurveError`].

use super::study::asymptote;
use crate::run::dir::EvalRow;
use std::fmt;

/// Settings of the recovery metrics.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecoveryConfig {
    /// Budgets B (env steps) of the normalised areas (the 10k and 20k).
    pub budgets: Vec<u64>,
    /// Evaluations in a row y must stay at a level for T50/T90 to count (0 is read as 1).
    pub stay: usize,
    /// Evaluations averaged for the asymptote (the final ones).
    pub asymptote_evals: usize,
    /// Smallest R* − R(0) (return units) with something to recover.
    pub min_gap: f64,
}

impl Default for RecoveryConfig {
    fn default() -> Self {
        RecoveryConfig {
            budgets: vec![10_000, 20_000],
            stay: 3,
            asymptote_evals: 20,
            min_gap: 0.0,
        }
    }
}

/// Whether a run has something to recover, which decides whether y is defined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Case {
    /// R* − R(0) > `min_gap`: y and everything built on it are defined.
    Recovering,
    /// R* − R(0) ≤ `min_gap`: no drop to recover from; y undefined.
    NothingToRecover,
    /// R(0) or R* is NaN or infinite; y undefined.
    NotFinite,
}

/// Why a curve cannot be measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CurveError {
    /// No evaluations at all.
    Empty,
    /// The first evaluation is not at env step 0.
    NoStepZero {
        /// Env steps of the first evaluation.
        first: u64,
    },
    /// An evaluation's env steps are not above the previous one's.
    NotIncreasing {
        /// Its index in the curve.
        row: usize,
        /// Its env steps.
        env_steps: u64,
    },
}

impl fmt::Display for CurveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CurveError::Empty => write!(f, "the curve has no evaluations"),
            CurveError::NoStepZero { first } => write!(
                f,
                "the curve's first evaluation is at {first} env steps, not 0 (recovery needs the step-0 evaluation)"
            ),
            CurveError::NotIncreasing { row, env_steps } => write!(
                f,
                "evaluation {} (at {env_steps} env steps) does not come after the one before it",
                row + 1
            ),
        }
    }
}

impl std::error::Error for CurveError {}

/// The normalised area under y up to one budget.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Area {
    /// The budget B (env steps).
    pub budget: u64,
    /// ∫₀ᴮ y dt / B; `None` when undefined (see the module notes).
    pub value: Option<f64>,
}

/// What one Stage-3 curve gives.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Recovery {
    /// Whether y is defined.
    pub case: Case,
    /// H, the healthy return (as given).
    pub healthy: f64,
    /// R(0), the return at step 0.
    pub start: f64,
    /// H − R(0).
    pub drop: f64,
    /// R*, the fault's best-known return (as given).
    pub best_known: f64,
    /// y at every evaluation, in the curve's order; empty unless [`Case::Recovering`].
    pub y: Vec<f64>,
    /// Env steps at T50.
    pub t50: Option<u64>,
    /// Env steps at T90.
    pub t90: Option<u64>,
    /// nAUC per configured budget, in the configuration's order.
    pub nauc: Vec<Area>,
    /// Mean return of the final evaluations (NaN if one of them is NaN).
    pub asymptote: f64,
    /// The last evaluation's mean final fingertip distance (m).
    pub final_distance: f64,
    /// CPU-minutes (wall × threads) from step 0 to T90.
    pub cpu_minutes_t90: Option<f64>,
}

impl Recovery {
    /// nAUC for `budget` (`None` when undefined or not configured).
    pub fn nauc_at(&self, budget: u64) -> Option<f64> {
        self.nauc
            .iter()
            .find(|a| a.budget == budget)
            .and_then(|a| a.value)
    }
}

/// The fault's best-known return R*: the best (largest; returns are negative costs) of the
/// finite `finals`, `None` when there is none. Pass one final return per arm (algorithm ×
/// transfer) on the fault — its seed-mean asymptote — so that R* is a level an arm reaches,
/// not one lucky seed's.
pub fn best_known(finals: &[f64]) -> Option<f64> {
    finals
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .reduce(f64::max)
}

/// The recovery metrics of one Stage-3 curve, with H = `healthy`, R* = `best_known` and the
/// run's thread count `threads` (0 is read as 1) for the CPU-minutes.
pub fn recovery(
    rows: &[EvalRow],
    healthy: f64,
    best_known: f64,
    threads: usize,
    cfg: &RecoveryConfig,
) -> Result<Recovery, CurveError> {
    check(rows)?;
    let start = rows[0].return_mean;
    let gap = best_known - start;
    let case = if !(start.is_finite() && best_known.is_finite()) {
        Case::NotFinite
    } else if gap <= cfg.min_gap {
        Case::NothingToRecover
    } else {
        Case::Recovering
    };
    let y: Vec<f64> = match case {
        Case::Recovering => rows.iter().map(|r| (r.return_mean - start) / gap).collect(),
        _ => Vec::new(),
    };
    let stay = cfg.stay.max(1);
    let i90 = reached(&y, 0.9, stay);
    let last = &rows[rows.len() - 1];
    Ok(Recovery {
        case,
        healthy,
        start,
        drop: healthy - start,
        best_known,
        t50: reached(&y, 0.5, stay).map(|i| rows[i].env_steps),
        t90: i90.map(|i| rows[i].env_steps),
        nauc: cfg
            .budgets
            .iter()
            .map(|&budget| Area {
                budget,
                value: area(rows, &y, budget),
            })
            .collect(),
        asymptote: asymptote(rows, cfg.asymptote_evals),
        final_distance: last.distance_mean,
        cpu_minutes_t90: i90
            .map(|i| (rows[i].wall_s - rows[0].wall_s) * threads.max(1) as f64 / 60.0)
            .filter(|m| m.is_finite()),
        y,
    })
}

/// A curve starts at step 0 and its env steps increase.
fn check(rows: &[EvalRow]) -> Result<(), CurveError> {
    let first = rows.first().ok_or(CurveError::Empty)?;
    if first.env_steps != 0 {
        return Err(CurveError::NoStepZero {
            first: first.env_steps,
        });
    }
    match rows
        .windows(2)
        .position(|w| w[1].env_steps <= w[0].env_steps)
    {
        Some(i) => Err(CurveError::NotIncreasing {
            row: i + 1,
            env_steps: rows[i + 1].env_steps,
        }),
        None => Ok(()),
    }
}

/// Index of the first evaluation from which y ≥ `level` for `stay` evaluations in a row (NaN
/// never reaches a level).
pub fn reached(y: &[f64], level: f64, stay: usize) -> Option<usize> {
    if y.len() < stay {
        return None;
    }
    (0..=y.len() - stay).find(|&i| y[i..i + stay].iter().all(|&v| v >= level))
}

/// ∫₀ᴮ y dt / B over a checked curve (first row at step 0): trapezoids between evaluations,
/// y interpolated linearly at B.
fn area(rows: &[EvalRow], y: &[f64], budget: u64) -> Option<f64> {
    if budget == 0 || y.len() != rows.len() {
        return None;
    }
    let b = budget as f64;
    let mut sum = 0.0;
    for i in 1..rows.len() {
        let (t0, t1) = (rows[i - 1].env_steps as f64, rows[i].env_steps as f64);
        let (y0, y1) = (y[i - 1], y[i]);
        if !(y0.is_finite() && y1.is_finite()) {
            return None;
        }
        if t1 >= b {
            // The previous point is before B (or this would have ended there).
            let yb = y0 + (y1 - y0) * (b - t0) / (t1 - t0);
            return Some((sum + 0.5 * (y0 + yb) * (b - t0)) / b);
        }
        sum += 0.5 * (y0 + y1) * (t1 - t0);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A curve from (env steps, return) points; 1 wall second per 1,000 steps, distance
    /// 0.01 × the evaluation's index.
    fn curve(points: &[(u64, f64)]) -> Vec<EvalRow> {
        points
            .iter()
            .enumerate()
            .map(|(i, &(t, r))| EvalRow {
                env_steps: t,
                wall_s: t as f64 / 1000.0,
                return_mean: r,
                return_std: 0.0,
                distance_mean: 0.01 * i as f64,
            })
            .collect()
    }

    /// Returns `r` at env steps 0, `every`, 2 × `every`, ...
    fn every(every: u64, r: &[f64]) -> Vec<EvalRow> {
        let p: Vec<(u64, f64)> = r
            .iter()
            .enumerate()
            .map(|(i, &r)| (i as u64 * every, r))
            .collect();
        curve(&p)
    }

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    #[test]
    fn linear_recovery_over_10k_steps() {
        // R(0) = −20, R* = −10, one return unit per 1,000 steps up to −10 at 10k, then flat to
        // 20k: y(t) = min(t / 10k, 1), exactly k / 10 at evaluation k.
        let r: Vec<f64> = (0..=20).map(|k| -20.0 + f64::from(k.min(10))).collect();
        let rows = every(1000, &r);
        let m = recovery(&rows, -8.0, -10.0, 2, &RecoveryConfig::default()).unwrap();
        assert_eq!(m.case, Case::Recovering);
        assert_eq!((m.start, m.drop, m.best_known), (-20.0, 12.0, -10.0));
        assert_eq!(m.y.len(), 21);
        assert_eq!((m.y[0], m.y[5], m.y[20]), (0.0, 0.5, 1.0));
        // y = 0.5 first at 5,000 and 0.9 at 9,000, and it only rises after.
        assert_eq!((m.t50, m.t90), (Some(5000), Some(9000)));
        // ∫₀¹⁰ᵏ t/10k dt / 10k = 1/2; over 20k: (5,000 + 10,000) / 20,000 = 3/4.
        assert!(close(m.nauc_at(10_000), 0.5));
        assert!(close(m.nauc_at(20_000), 0.75));
        assert_eq!(m.nauc_at(5_000), None, "not configured");
        // The last 20 evaluations: −19..−10 (sum −145) and ten at −10: −245 / 20.
        assert_eq!(m.asymptote, -245.0 / 20.0);
        assert_eq!(m.final_distance, 0.2);
        // T90 at 9 wall seconds, 2 threads: 18 CPU-seconds = 0.3 CPU-minutes.
        assert!(close(m.cpu_minutes_t90, 0.3));
    }

    #[test]
    fn step_recovery() {
        // y = 0 up to 3,000, 1 from 4,000: the trapezoid between them holds 500 step-units,
        // then 6,000 to 10k and 16,000 to 20k.
        let r: Vec<f64> = (0..=20)
            .map(|k| if k < 4 { -20.0 } else { -10.0 })
            .collect();
        let m = recovery(&every(1000, &r), -8.0, -10.0, 1, &RecoveryConfig::default()).unwrap();
        assert_eq!((m.t50, m.t90), (Some(4000), Some(4000)));
        assert!(close(m.nauc_at(10_000), 6500.0 / 10_000.0));
        assert!(close(m.nauc_at(20_000), 16_500.0 / 20_000.0));
        assert!(close(m.cpu_minutes_t90, 4.0 / 60.0));
    }

    #[test]
    fn area_interpolates_at_the_budget_and_needs_the_whole_budget() {
        // Evaluations every 4,000 steps, y = t / 10k = 0, 0.4, 0.8, 1.2 (y above 1 is kept):
        // interpolated 1.0 at 10k, so the area is exactly that of the line, 1/2. The curve
        // ends at 12k, so nAUC(20k) is undefined.
        let m = recovery(
            &every(4000, &[-20.0, -16.0, -12.0, -8.0]),
            -8.0,
            -10.0,
            1,
            &RecoveryConfig::default(),
        )
        .unwrap();
        assert!(close(m.nauc_at(10_000), 0.5));
        assert_eq!(m.nauc_at(20_000), None);
        // 0.8 and 1.2 are not three evaluations at 0.9: T90 unconfirmed; T50 from 0.8 on is
        // only two evaluations too.
        assert_eq!((m.t50, m.t90), (None, None));
        let one = RecoveryConfig {
            stay: 1,
            ..RecoveryConfig::default()
        };
        let m = recovery(
            &every(4000, &[-20.0, -16.0, -12.0, -8.0]),
            -8.0,
            -10.0,
            1,
            &one,
        );
        assert_eq!(m.map(|m| (m.t50, m.t90)), Ok((Some(8000), Some(12000))));
        // A budget of 0 has no area.
        let zero = RecoveryConfig {
            budgets: vec![0],
            ..RecoveryConfig::default()
        };
        let m = recovery(&every(4000, &[-20.0, -16.0]), -8.0, -10.0, 1, &zero).unwrap();
        assert_eq!(m.nauc_at(0), None);
    }

    #[test]
    fn dips_do_not_count_as_reaching_a_level() {
        // R(0) = 0, R* = 20, so y = R / 20:
        //   k: 0    1    2    3    4    5    6     7     8    9     10    11    12   13
        //   y: 0    0.6  0.3  0.6  0.6  0.6  0.95  0.95  0.4  0.95  0.95  0.95  1    1
        // 0.6 at 1,000 falls back at 2,000; the first three in a row at ≥ 0.5 start at 3,000.
        // 0.95 at 6,000 and 7,000 falls to 0.4 at 8,000; three in a row ≥ 0.9 start at 9,000.
        let r = [
            0.0, 12.0, 6.0, 12.0, 12.0, 12.0, 19.0, 19.0, 8.0, 19.0, 19.0, 19.0, 20.0, 20.0,
        ];
        let rows = every(1000, &r);
        let m = recovery(&rows, 20.0, 20.0, 1, &RecoveryConfig::default()).unwrap();
        assert_eq!((m.t50, m.t90), (Some(3000), Some(9000)));
        // First crossings, as `stay = 1` reads them.
        let one = RecoveryConfig {
            stay: 1,
            ..RecoveryConfig::default()
        };
        let m = recovery(&rows, 20.0, 20.0, 1, &one).unwrap();
        assert_eq!((m.t50, m.t90), (Some(1000), Some(6000)));
        // A level reached in the last two evaluations only is not confirmed.
        let rows = every(1000, &[0.0, 0.0, 0.0, 20.0, 20.0]);
        let m = recovery(&rows, 20.0, 20.0, 1, &RecoveryConfig::default()).unwrap();
        assert_eq!((m.t50, m.t90, m.cpu_minutes_t90), (None, None, None));
    }

    #[test]
    fn a_curve_that_never_recovers() {
        // Jitter of ±1 return unit (y = ±0.1) around R(0): y = 0, 0.1, −0.1, 0.1, ..., −0.1 at
        // 10k. Only the first trapezoid (0 → 0.1: 50 step-units) does not cancel: 50 / 10k.
        let r: Vec<f64> = (0..=20)
            .map(|k| match k {
                0 => -20.0,
                k if k % 2 == 1 => -19.0,
                _ => -21.0,
            })
            .collect();
        let m = recovery(&every(1000, &r), -8.0, -10.0, 1, &RecoveryConfig::default()).unwrap();
        assert_eq!(m.case, Case::Recovering);
        assert_eq!((m.t50, m.t90, m.cpu_minutes_t90), (None, None, None));
        assert!(close(m.nauc_at(10_000), 0.005));
        assert!(m.nauc_at(20_000).is_some_and(|a| a.abs() < 0.01));
        // Getting steadily worse, one unit per 1,000 steps: y = −t/10k, nAUC(10k) = −1/2 (not
        // clipped to 0: worse than doing nothing).
        let r: Vec<f64> = (0..=10).map(|k| -20.0 - f64::from(k)).collect();
        let m = recovery(&every(1000, &r), -8.0, -10.0, 1, &RecoveryConfig::default()).unwrap();
        assert!(close(m.nauc_at(10_000), -0.5));
    }

    #[test]
    fn nothing_to_recover() {
        // A fault with no drop: R(0) = H, and the best anyone reached is no better.
        let rows = every(1000, &[-5.0, -5.5, -5.0, -6.0]);
        for r_star in [-5.0, -6.0] {
            let m = recovery(&rows, -5.0, r_star, 1, &RecoveryConfig::default()).unwrap();
            assert_eq!(m.case, Case::NothingToRecover);
            assert_eq!(m.drop, 0.0);
            assert!(m.y.is_empty());
            assert_eq!((m.t50, m.t90, m.cpu_minutes_t90), (None, None, None));
            assert!(m.nauc.iter().all(|a| a.value.is_none()));
            // What needs no y is still there.
            assert_eq!(m.asymptote, -5.375);
            assert_eq!(m.final_distance, 0.03);
        }
        // A gap of 0.1 is something to recover by default, nothing with min_gap 0.5.
        let m = recovery(&rows, -5.0, -4.9, 1, &RecoveryConfig::default()).unwrap();
        assert_eq!(m.case, Case::Recovering);
        let noise = RecoveryConfig {
            min_gap: 0.5,
            ..RecoveryConfig::default()
        };
        let m = recovery(&rows, -5.0, -4.9, 1, &noise).unwrap();
        assert_eq!(m.case, Case::NothingToRecover);
    }

    #[test]
    fn nan_returns() {
        let linear: Vec<f64> = (0..=20).map(|k| -20.0 + f64::from(k.min(10))).collect();
        // A NaN step-0 return or R*: y undefined.
        let mut r = linear.clone();
        r[0] = f64::NAN;
        let m = recovery(&every(1000, &r), -8.0, -10.0, 1, &RecoveryConfig::default()).unwrap();
        assert_eq!(m.case, Case::NotFinite);
        assert!(m.y.is_empty() && m.t90.is_none() && m.nauc_at(10_000).is_none());
        let m = recovery(
            &every(1000, &linear),
            -8.0,
            f64::NAN,
            1,
            &RecoveryConfig::default(),
        )
        .unwrap();
        assert_eq!(m.case, Case::NotFinite);
        // A NaN evaluation at 15k: the 10k area and T50/T90 do not need it, the 20k area does;
        // the asymptote averages it (NaN, as the study's metrics).
        let mut r = linear;
        r[15] = f64::NAN;
        let m = recovery(&every(1000, &r), -8.0, -10.0, 1, &RecoveryConfig::default()).unwrap();
        assert_eq!((m.t50, m.t90), (Some(5000), Some(9000)));
        assert!(close(m.nauc_at(10_000), 0.5));
        assert_eq!(m.nauc_at(20_000), None);
        assert!(m.asymptote.is_nan());
        // A NaN inside a window breaks it: 1 at 3,000, NaN at 4,000, then 1 from 5,000.
        let r = [0.0, 0.0, 0.0, 20.0, f64::NAN, 20.0, 20.0, 20.0];
        let m = recovery(&every(1000, &r), 20.0, 20.0, 1, &RecoveryConfig::default()).unwrap();
        assert_eq!(m.t90, Some(5000));
    }

    #[test]
    fn malformed_curves_are_refused() {
        let cfg = RecoveryConfig::default();
        assert_eq!(recovery(&[], -8.0, -10.0, 1, &cfg), Err(CurveError::Empty));
        let late = curve(&[(250, -20.0), (500, -15.0)]);
        let e = recovery(&late, -8.0, -10.0, 1, &cfg).unwrap_err();
        assert_eq!(e, CurveError::NoStepZero { first: 250 });
        assert!(e.to_string().contains("at 250 env steps"));
        let back = curve(&[(0, -20.0), (500, -15.0), (500, -14.0)]);
        let e = recovery(&back, -8.0, -10.0, 1, &cfg).unwrap_err();
        assert_eq!(
            e,
            CurveError::NotIncreasing {
                row: 2,
                env_steps: 500
            }
        );
        assert!(!e.to_string().contains('\n'));
        // A single step-0 evaluation is a curve: nothing reached, no area.
        let m = recovery(&curve(&[(0, -20.0)]), -8.0, -10.0, 1, &cfg).unwrap();
        assert_eq!((m.t50, m.nauc_at(10_000)), (None, None));
        assert_eq!(m.y, vec![0.0]);
    }

    #[test]
    fn best_known_is_the_best_finite_final() {
        assert_eq!(best_known(&[-12.0, -9.5, f64::NAN, -11.0]), Some(-9.5));
        assert_eq!(best_known(&[f64::NAN, f64::INFINITY]), None);
        assert_eq!(best_known(&[]), None);
    }
}
