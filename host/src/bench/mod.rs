//! `faultflow bench`: throughput measurements reported as medians and minima over repeats,
//! with how busy the machine was, so contended figures are recognisable, and which machine
//! it was ([`machine`]), so figures from other hardware are too.

pub mod cfn;
pub mod core;
pub mod machine;
pub mod rl;
pub mod sim;
pub mod ttq;

use crate::usage::CpuSample;
use std::time::Instant;

/// Median and minimum of repeated timings, in seconds, plus the machine's load meanwhile.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Timing {
    /// Median seconds per repeat.
    pub median_s: f64,
    /// Fastest repeat.
    pub min_s: f64,
    /// Every repeat.
    pub samples_s: Vec<f64>,
    /// Busy fraction of all cores during the measurement (ours included); `null` if unknown.
    pub cpu_busy_fraction: Option<f64>,
    /// Busy fraction of the cores our `threads` did not use: load from other processes.
    pub other_cores_busy_fraction: Option<f64>,
    /// Threads the measured work used.
    pub threads: usize,
    /// Cores on this machine.
    pub cores: usize,
}

impl Timing {
    /// The timing of one of `n` operations each repeat did (every time divided by `n`).
    pub fn per(self, n: usize) -> Timing {
        let k = 1.0 / n as f64;
        Timing {
            median_s: self.median_s * k,
            min_s: self.min_s * k,
            samples_s: self.samples_s.iter().map(|x| x * k).collect(),
            ..self
        }
    }
}

/// `"37%"`, or `"unknown"` where `/proc/stat` was not readable.
pub fn busy(fraction: Option<f64>) -> String {
    fraction.map_or("unknown".into(), |b| format!("{:.0}%", 100.0 * b))
}

/// Runs `f` (which uses `threads` threads) once to warm up, then `repeats` times, timing each.
pub fn time_repeats(repeats: usize, threads: usize, mut f: impl FnMut()) -> Timing {
    f();
    let before = CpuSample::now();
    let mut samples: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    let after = CpuSample::now();
    let cpu_busy_fraction = before.zip(after).and_then(|(a, b)| a.busy_fraction(&b));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let other_cores_busy_fraction = cpu_busy_fraction.and_then(|b| {
        (cores > threads).then(|| {
            ((b * cores as f64 - threads as f64) / (cores - threads) as f64).clamp(0.0, 1.0)
        })
    });
    let raw = samples.clone();
    samples.sort_by(f64::total_cmp);
    let n = samples.len();
    let median_s = if n % 2 == 1 {
        samples[n / 2]
    } else {
        0.5 * (samples[n / 2 - 1] + samples[n / 2])
    };
    Timing {
        median_s,
        min_s: samples[0],
        samples_s: raw,
        cpu_busy_fraction,
        other_cores_busy_fraction,
        threads,
        cores,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_min() {
        let mut i = 0u64;
        let t = time_repeats(5, 1, || {
            i += 1;
            std::hint::black_box(i);
        });
        assert_eq!(t.samples_s.len(), 5);
        assert!(t.min_s <= t.median_s);
        if let Some(b) = t.cpu_busy_fraction {
            assert!((0.0..=1.0).contains(&b));
        }
    }
}
