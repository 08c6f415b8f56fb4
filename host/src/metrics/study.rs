//! The study's metrics, computed from a run's evaluation curve (`evals.csv`).
//!
//! - **asymptotic performance**: the mean return over the final `n` evaluations (the study:
//!   20), then averaged over seeds;
//! - **convergence step**: the env steps of the first evaluation that *closes* a window of
//!   `w` evaluations (the study: 20) whose population variance of the eval returns is below a
//!   stated threshold — the first point at which a plateau can be known; `None` when no full
//!   window qualifies. Read this way, the earliest possible convergence at the study's
//!   spacing is 20 × 5,000 = 0.10 M steps, which is what the study reports for CFlowNets on
//!   two faults;
//! - **execution time per 1 M env steps**: wall seconds of training × 10⁶ / env steps;
//! - **peak memory**: the run's peak resident set (`done.json`, see [`crate::run::dir::Done`]);
//! - **retention**: fault asymptotic ÷ normal asymptotic × 100 %, the study's ratio. Returns
//!   here are negative (costs), so 100 % is "as good as healthy" and *more* than 100 % means the
//!   fault costs return.

use crate::run::dir::EvalRow;

/// Settings of the curve metrics (a sweep file's `[metrics]` table).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricConfig {
    /// Evaluations averaged for the asymptote (the final ones).
    pub asymptote_evals: usize,
    /// Window length (evaluations) of the convergence test.
    pub window: usize,
    /// Variance threshold (return², population variance over the window).
    pub variance_threshold: f64,
    /// Budgets (env steps) of the recovery's normalised areas; the verdict uses the first.
    pub nauc_budgets: [u64; 2],
    /// Smallest R* − R(0) (return units) with something to recover (below it y is
    /// undefined): 0.5, about the 95 % half-width of a 20-episode evaluation's mean here.
    pub min_gap: f64,
}

impl Default for MetricConfig {
    fn default() -> Self {
        MetricConfig {
            asymptote_evals: 20,
            window: 20,
            variance_threshold: 1.0,
            nauc_budgets: [10_000, 20_000],
            min_gap: 0.5,
        }
    }
}

/// Mean return over the final `n` evaluations (all of them when there are fewer); NaN for
/// an empty curve.
pub fn asymptote(rows: &[EvalRow], n: usize) -> f64 {
    let n = n.max(1).min(rows.len());
    if n == 0 {
        return f64::NAN;
    }
    rows[rows.len() - n..]
        .iter()
        .map(|r| r.return_mean)
        .sum::<f64>()
        / n as f64
}

/// Population variance of `xs`.
fn variance(xs: impl Iterator<Item = f64> + Clone) -> f64 {
    let (n, s) = xs.clone().fold((0usize, 0.0), |(n, s), x| (n + 1, s + x));
    let m = s / n as f64;
    xs.map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64
}

/// The first evaluation that closes a window of `window` evaluations with variance below
/// `threshold`: its index in `rows`.
pub fn convergence_index(rows: &[EvalRow], window: usize, threshold: f64) -> Option<usize> {
    let w = window.max(1);
    if rows.len() < w {
        return None;
    }
    (0..=rows.len() - w)
        .find(|&i| {
            let v = variance(rows[i..i + w].iter().map(|r| r.return_mean));
            v.is_finite() && v < threshold
        })
        .map(|i| i + w - 1)
}

/// What one run's curve gives.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CurveMetrics {
    /// Mean return over the final evaluations.
    pub asymptote: f64,
    /// How many evaluations the asymptote averaged (fewer than asked when the run is short).
    pub asymptote_evals: usize,
    /// Env steps at convergence.
    pub converged_step: Option<u64>,
    /// Wall seconds of training at convergence.
    pub converged_wall_s: Option<f64>,
}

/// The curve metrics of one run.
pub fn curve_metrics(rows: &[EvalRow], cfg: &MetricConfig) -> CurveMetrics {
    let i = convergence_index(rows, cfg.window, cfg.variance_threshold);
    CurveMetrics {
        asymptote: asymptote(rows, cfg.asymptote_evals),
        asymptote_evals: cfg.asymptote_evals.max(1).min(rows.len()),
        converged_step: i.map(|i| rows[i].env_steps),
        converged_wall_s: i.map(|i| rows[i].wall_s),
    }
}

/// Wall seconds per 10⁶ env steps.
pub fn seconds_per_million(wall_s: f64, env_steps: u64) -> f64 {
    if env_steps == 0 {
        return f64::NAN;
    }
    wall_s * 1e6 / env_steps as f64
}

/// Retention (%): `fault` asymptote ÷ `normal` asymptote × 100.
pub fn retention(fault: f64, normal: f64) -> f64 {
    if normal == 0.0 {
        return f64::NAN;
    }
    100.0 * fault / normal
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(returns: &[f64], every: u64) -> Vec<EvalRow> {
        returns
            .iter()
            .enumerate()
            .map(|(i, &r)| EvalRow {
                env_steps: (i as u64 + 1) * every,
                wall_s: (i + 1) as f64 * 2.0,
                return_mean: r,
                return_std: 0.0,
                distance_mean: 0.0,
            })
            .collect()
    }

    /// Rises from −50 by 5 per evaluation to −10 (evaluation 8), then stays within ±0.5.
    fn plateau() -> Vec<f64> {
        let mut r: Vec<f64> = (0..8).map(|i| -50.0 + 5.0 * i as f64).collect();
        r.extend((0..40).map(|i| -10.0 + if i % 2 == 0 { 0.5 } else { -0.5 }));
        r
    }

    #[test]
    fn known_plateau_gives_known_step_and_asymptote() {
        let rows = curve(&plateau(), 5000);
        // A window of 20 on the plateau has variance 0.25; the one that also holds −15
        // (index 7) has 1.44, the one holding −20 and −15 has 5.9.
        // The first flat window is evaluations 8..=27 (0-based): converged at the 28th.
        let m = curve_metrics(&rows, &MetricConfig::default());
        assert_eq!(m.converged_step, Some(28 * 5000));
        assert_eq!(m.converged_wall_s, Some(56.0));
        assert!((m.asymptote - -10.0).abs() < 1e-12);
        assert_eq!(m.asymptote_evals, 20);
        // A looser threshold admits the window that still holds the last rising point.
        let loose = MetricConfig {
            variance_threshold: 2.0,
            ..MetricConfig::default()
        };
        assert_eq!(curve_metrics(&rows, &loose).converged_step, Some(27 * 5000));
        // A curve flat from its first evaluation converges when its first window closes:
        // 20 evaluations every 5,000 steps is the study's 0.10 M.
        let flat = curve(&[-5.0; 30], 5000);
        assert_eq!(
            curve_metrics(&flat, &MetricConfig::default()).converged_step,
            Some(100_000)
        );
    }

    #[test]
    fn no_plateau_does_not_converge() {
        // A steady climb never has a flat window; a short run has no full window.
        let rows = curve(&(0..60).map(|i| i as f64).collect::<Vec<_>>(), 1000);
        assert_eq!(convergence_index(&rows, 20, 1.0), None);
        let rows = curve(&[-5.0; 10], 1000);
        assert_eq!(convergence_index(&rows, 20, 1.0), None);
        assert_eq!(convergence_index(&rows, 10, 1.0), Some(9));
        // NaN returns never count as flat.
        let rows = curve(&[f64::NAN; 25], 1000);
        assert_eq!(convergence_index(&rows, 20, 1.0), None);
    }

    #[test]
    fn asymptote_uses_the_final_evaluations() {
        let rows = curve(&[-100.0, -100.0, -4.0, -6.0], 1);
        assert_eq!(asymptote(&rows, 2), -5.0);
        // Fewer evaluations than asked: all of them.
        assert_eq!(asymptote(&rows, 20), -52.5);
        assert_eq!(
            curve_metrics(&rows, &MetricConfig::default()).asymptote_evals,
            4
        );
        assert!(asymptote(&[], 20).is_nan());
    }

    #[test]
    fn time_and_retention() {
        assert_eq!(seconds_per_million(30.0, 10_000), 3000.0);
        assert!(seconds_per_million(1.0, 0).is_nan());
        // Healthy −4, faulted −5: 125 % (the fault costs a quarter more).
        assert_eq!(retention(-5.0, -4.0), 125.0);
        assert!(retention(-5.0, 0.0).is_nan());
    }
}
