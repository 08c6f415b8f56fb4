//! A change detector over normalised prediction errors: a one-sided CUSUM.
//!
//! Each transition gives `z`, the squared prediction error divided by its expected size (1
//! on average while the model is right). The detector sums `min(z / b, cap) − drift` from
//! zero and alarms when the sum reaches `threshold`, where `b` is a slow average of the
//! capped `z` (at least 1): a model that is a little off everywhere (a tolerated alias, sensor
//! noise larger than configured) raises `b` instead of alarming forever, a sudden change does
//! not move `b` in time. The cap makes one outlier (a glitching sensor) unable to alarm alone:
//! with the defaults it takes two consecutive large errors.

/// The detector's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DetectConfig {
    /// Subtracted from every normalised error (a model that is right adds ≈ 1 − drift < 0).
    pub drift: f32,
    /// Largest contribution of one transition.
    pub cap: f32,
    /// The sum at which the detector alarms.
    pub threshold: f32,
    /// Rate of the slow baseline average.
    pub baseline_rate: f32,
    /// Transitions after an alarm during which no new alarm is raised (re-identification).
    pub refractory: u32,
}

impl DetectConfig {
    /// The defaults: two consecutive large errors alarm, a steady error of 1 never does.
    pub const DEFAULT: Self = Self {
        drift: 3.0,
        cap: 20.0,
        threshold: 30.0,
        baseline_rate: 0.002,
        refractory: 10,
    };
}

impl Default for DetectConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// CUSUM state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detector {
    sum: f32,
    baseline: f32,
    quiet: u32,
}

impl Default for Detector {
    fn default() -> Self {
        Self::new()
    }
}

impl Detector {
    /// No evidence yet.
    pub const fn new() -> Self {
        Self {
            sum: 0.0,
            baseline: 1.0,
            quiet: 0,
        }
    }

    /// The running sum (0 = nothing suspicious).
    pub fn sum(&self) -> f32 {
        self.sum
    }

    /// The slow baseline of normalised errors (≥ 1).
    pub fn baseline(&self) -> f32 {
        self.baseline
    }

    /// Adds one normalised error; true when it raises an alarm. A non-finite `z` counts as
    /// the cap (a prediction that failed is evidence of a change).
    pub fn push(&mut self, cfg: &DetectConfig, z: f32) -> bool {
        if self.quiet > 0 {
            self.quiet -= 1;
            return false;
        }
        let capped = if z.is_finite() {
            let z = z.max(0.0);
            self.baseline =
                (self.baseline + cfg.baseline_rate * (z.min(cfg.cap) - self.baseline)).max(1.0);
            (z / self.baseline).min(cfg.cap)
        } else {
            cfg.cap
        };
        self.sum = (self.sum + capped - cfg.drift).max(0.0);
        if self.sum >= cfg.threshold {
            self.sum = 0.0;
            self.quiet = cfg.refractory;
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quiet_under_the_model_alarms_on_a_step() {
        let cfg = DetectConfig::default();
        let mut d = Detector::new();
        let mut rng = crate::SplitMix64::new(3);
        // z of a right model: a χ²(2)/2 stand-in, mean 1.
        for _ in 0..100_000 {
            let u = rng.unit_f64().max(1e-12);
            assert!(!d.push(&cfg, (-u.ln()) as f32));
        }
        // One outlier alone does not alarm, two in a row do.
        assert!(!d.push(&cfg, 1e6));
        assert!(d.push(&cfg, 1e6));
        // Then the refractory period, then alarms again.
        for _ in 0..cfg.refractory {
            assert!(!d.push(&cfg, 1e6));
        }
        assert!(!d.push(&cfg, 1e6));
        assert!(d.push(&cfg, 1e6));
    }

    #[test]
    fn a_constant_small_mismatch_raises_the_baseline_not_alarms() {
        let cfg = DetectConfig::default();
        let mut d = Detector::new();
        let mut alarms = 0;
        for _ in 0..50_000 {
            alarms += u32::from(d.push(&cfg, 2.5));
        }
        assert_eq!(alarms, 0);
        // A steady 5 alarms at first, then the baseline absorbs it.
        let mut d = Detector::new();
        let mut first = None;
        for i in 0..50_000 {
            if d.push(&cfg, 5.0) && first.is_none() {
                first = Some(i);
            }
        }
        assert!(first.is_some_and(|i| (14..40).contains(&i)), "{first:?}");
        assert!(d.baseline() > 4.0, "{}", d.baseline());
        // A failed prediction counts in full, whatever the baseline.
        let mut d = Detector::new();
        assert!(!d.push(&cfg, f32::NAN));
        assert!(d.push(&cfg, f32::NAN));
    }
}
