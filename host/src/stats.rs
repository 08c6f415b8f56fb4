//! Small statistics: means, sample standard deviations and Student-t 95% intervals.

/// Two-sided 97.5% Student-t quantiles for 1..=30 degrees of freedom.
const T975: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
    2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
    2.052, 2.048, 2.045, 2.042,
];

/// The 97.5% quantile of Student's t with `dof` degrees of freedom (normal beyond 30).
pub fn t975(dof: usize) -> f64 {
    match dof {
        0 => f64::NAN,
        d if d <= 30 => T975[d - 1],
        // Cornish–Fisher expansion around the normal quantile; error < 1e-4 beyond 30.
        d => {
            let v = d as f64;
            1.959964 + 2.372_4 / v + 2.822_7 / (v * v)
        }
    }
}

/// Mean, sample standard deviation and 95% confidence half-width of a sample.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Number of values.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (n − 1); 0 for one value.
    pub std: f64,
    /// Half-width of the 95% t-interval for the mean; NaN for one value.
    pub ci95: f64,
}

/// The median of `xs` (NaN when empty).
pub fn median(xs: &[f64]) -> f64 {
    let mut v: Vec<f64> = xs.to_vec();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Summarises `xs` (NaN for an empty sample).
pub fn summarize(xs: &[f64]) -> Summary {
    let n = xs.len();
    if n == 0 {
        return Summary {
            n,
            mean: f64::NAN,
            std: f64::NAN,
            ci95: f64::NAN,
        };
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return Summary {
            n,
            mean,
            std: 0.0,
            ci95: f64::NAN,
        };
    }
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
    let std = var.sqrt();
    Summary {
        n,
        mean,
        std,
        ci95: t975(n - 1) * std / (n as f64).sqrt(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_summary() {
        let s = summarize(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert_eq!(s.mean, 5.0);
        assert!((s.std - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
        assert!((s.ci95 - 2.365 * s.std / 8f64.sqrt()).abs() < 1e-12);
        assert!(summarize(&[]).mean.is_nan());
        assert_eq!(summarize(&[3.0]).std, 0.0);
        assert!((t975(1000) - 1.962).abs() < 1e-3);
        assert!((t975(31) - 2.0395).abs() < 2e-4);
        assert!((t975(60) - 2.0003).abs() < 2e-4);
    }
}
