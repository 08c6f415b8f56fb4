//! Percentile-bootstrap intervals of a mean over seeds, plain and seed-paired.
//!
//! A metric measured once per seed gives one value per seed. [`mean_interval`] resamples those
//! values with replacement (`resamples` times, default 10,000), takes each resample's mean and
//! reports the 2.5th and 97.5th percentiles of those means (for `level` 0.95; percentiles by
//! linear interpolation between the sorted means, position q × (resamples − 1)).
//! [`paired_interval`] does the same for the per-seed differences a − b of two methods run on
//! the same seeds: it resamples *seeds*, keeping each seed's pair together, so what the seeds
//! share (the same Stage-1 seed, the same evaluation episodes) cancels in the difference.
//!
//! Deterministic: the resampling draws come from SplitMix64 seeded with `seed`, so the same
//! values and settings give the same interval.
//!
//! Small samples: with one value the interval is that value, `[x, x]`, and says nothing about
//! the spread between seeds ([`Interval::degenerate`]); with none there is no interval. With
//! few seeds (under about 10) the percentile bootstrap is narrower than a Student-t interval
//! (it ignores the n/(n − 1) variance factor and the t tails), so read such intervals as
//! optimistic.

use faultflow_core::SplitMix64;

/// Settings of the bootstrap.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bootstrap {
    /// Resamples drawn (0 is read as 1).
    pub resamples: usize,
    /// Coverage of the interval, in (0, 1).
    pub level: f64,
    /// Seed of the resampling draws.
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Bootstrap {
            resamples: 10_000,
            level: 0.95,
            seed: 0,
        }
    }
}

/// A mean with its bootstrap interval.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Interval {
    /// Values (seeds) behind it.
    pub n: usize,
    /// Their mean.
    pub mean: f64,
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Interval {
    /// Fewer than two values: the interval is the single value and measures no spread.
    pub fn degenerate(&self) -> bool {
        self.n < 2
    }

    /// The whole interval is above 0 (and it is not degenerate).
    pub fn above_zero(&self) -> bool {
        !self.degenerate() && self.lo > 0.0
    }

    /// The whole interval is below 0 (and it is not degenerate).
    pub fn below_zero(&self) -> bool {
        !self.degenerate() && self.hi < 0.0
    }
}

/// The bootstrap interval of the mean of `xs`; `None` when `xs` is empty or holds a NaN or
/// infinite value (drop those first: which to drop is the caller's call).
pub fn mean_interval(xs: &[f64], cfg: &Bootstrap) -> Option<Interval> {
    if xs.is_empty() || xs.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Some(Interval {
            n,
            mean,
            lo: mean,
            hi: mean,
        });
    }
    let mut rng = SplitMix64::new(cfg.seed);
    let mut means: Vec<f64> = (0..cfg.resamples.max(1))
        .map(|_| resample_mean(xs, &mut rng))
        .collect();
    means.sort_by(f64::total_cmp);
    let tail = ((1.0 - cfg.level) / 2.0).clamp(0.0, 0.5);
    Some(Interval {
        n,
        mean,
        lo: percentile(&means, tail),
        hi: percentile(&means, 1.0 - tail),
    })
}

/// The bootstrap interval of the mean of a − b over seed-paired values `(a, b)` (one pair per
/// seed); `None` as for [`mean_interval`].
pub fn paired_interval(pairs: &[(f64, f64)], cfg: &Bootstrap) -> Option<Interval> {
    let d: Vec<f64> = pairs.iter().map(|&(a, b)| a - b).collect();
    mean_interval(&d, cfg)
}

/// The mean of `xs.len()` values drawn from `xs` with replacement.
fn resample_mean(xs: &[f64], rng: &mut SplitMix64) -> f64 {
    let n = xs.len();
    (0..n)
        .map(|_| xs[rng.below(n as u64) as usize])
        .sum::<f64>()
        / n as f64
}

/// The `q`-quantile (0 ≤ q ≤ 1) of sorted, non-empty `xs`, interpolated linearly.
fn percentile(xs: &[f64], q: f64) -> f64 {
    let pos = q * (xs.len() - 1) as f64;
    let i = pos.floor() as usize;
    match xs.get(i + 1) {
        Some(&next) => xs[i] + (next - xs[i]) * (pos - i as f64),
        None => xs[i],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::summarize;

    fn cfg() -> Bootstrap {
        Bootstrap::default()
    }

    #[test]
    fn known_answers() {
        // Identical methods: every resampled difference is 0.
        let b = [3.0, -1.0, 7.0, 2.0, 5.0];
        let same: Vec<(f64, f64)> = b.iter().map(|&x| (x, x)).collect();
        let i = paired_interval(&same, &cfg()).unwrap();
        assert_eq!((i.n, i.mean, i.lo, i.hi), (5, 0.0, 0.0, 0.0));
        assert!(!i.above_zero() && !i.below_zero());
        // A = B + 1 on every seed: the difference is exactly 1, however B spreads.
        let plus: Vec<(f64, f64)> = b.iter().map(|&x| (x + 1.0, x)).collect();
        let i = paired_interval(&plus, &cfg()).unwrap();
        assert_eq!((i.mean, i.lo, i.hi), (1.0, 1.0, 1.0));
        assert!(i.above_zero());
        // Two values 0 and 1: resampled means are 0, 1/2 or 1 with chances 1/4, 1/2, 1/4, so
        // the 2.5th percentile of 10,000 of them is 0 and the 97.5th is 1.
        let i = mean_interval(&[0.0, 1.0], &cfg()).unwrap();
        assert_eq!((i.mean, i.lo, i.hi), (0.5, 0.0, 1.0));
    }

    #[test]
    fn close_to_the_t_interval_on_a_larger_sample() {
        // 20 values spread evenly; the bootstrap's half-width is near the t-interval's (a
        // little narrower: no n/(n − 1), z not t).
        let xs: Vec<f64> = (0..20).map(|i| f64::from(i) * 0.5 - 3.0).collect();
        let t = summarize(&xs);
        let i = mean_interval(&xs, &cfg()).unwrap();
        assert_eq!(i.mean, t.mean);
        let half = (i.hi - i.lo) / 2.0;
        assert!(
            half > 0.8 * t.ci95 && half < 1.05 * t.ci95,
            "{half} vs {}",
            t.ci95
        );
        assert!(((i.hi + i.lo) / 2.0 - t.mean).abs() < 0.1 * t.ci95);
    }

    #[test]
    fn pairing_removes_what_seeds_share() {
        // B spreads widely over seeds, A = B + 1 ± 0.1: unpaired, the two means' intervals
        // overlap; paired, the difference is clearly above 0.
        let b = [-30.0, -10.0, -22.0, -5.0, -16.0, -27.0];
        let a: Vec<f64> = b
            .iter()
            .enumerate()
            .map(|(i, &x)| x + 1.0 + if i % 2 == 0 { 0.1 } else { -0.1 })
            .collect();
        let ia = mean_interval(&a, &cfg()).unwrap();
        let ib = mean_interval(&b, &cfg()).unwrap();
        assert!(ia.lo < ib.hi, "{ia:?} {ib:?}");
        let pairs: Vec<(f64, f64)> = a.iter().copied().zip(b).collect();
        let d = paired_interval(&pairs, &cfg()).unwrap();
        assert!(d.lo > 0.8 && d.hi < 1.2 && d.above_zero(), "{d:?}");
    }

    #[test]
    fn deterministic() {
        let xs = [1.0, 4.0, 2.5, 9.0, -3.0, 0.5];
        let i = mean_interval(&xs, &cfg()).unwrap();
        assert_eq!(mean_interval(&xs, &cfg()), Some(i));
        let other = Bootstrap {
            seed: 1,
            ..Bootstrap::default()
        };
        let j = mean_interval(&xs, &other).unwrap();
        assert_ne!((i.lo, i.hi), (j.lo, j.hi));
        assert_eq!(i.mean, j.mean);
    }

    #[test]
    fn small_and_bad_samples() {
        assert_eq!(mean_interval(&[], &cfg()), None);
        assert_eq!(paired_interval(&[], &cfg()), None);
        // One seed: the value itself, flagged degenerate, never "excluding 0".
        let i = paired_interval(&[(5.0, 2.0)], &cfg()).unwrap();
        assert_eq!((i.n, i.mean, i.lo, i.hi), (1, 3.0, 3.0, 3.0));
        assert!(i.degenerate() && !i.above_zero());
        assert_eq!(mean_interval(&[1.0, f64::NAN], &cfg()), None);
        assert_eq!(paired_interval(&[(1.0, f64::INFINITY)], &cfg()), None);
        // One resample: both ends are that resample's mean.
        let one = Bootstrap {
            resamples: 0,
            ..Bootstrap::default()
        };
        let i = mean_interval(&[0.0, 1.0, 2.0], &one).unwrap();
        assert_eq!(i.lo, i.hi);
    }
}
