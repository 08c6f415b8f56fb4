//! `faultflow bench`: throughput measurements reported as medians and minima over repeats,
//! with how busy the machine was, so contended figures are recognisable.

pub mod cfn;
pub mod core;
pub mod rl;
pub mod sim;

use std::time::Instant;

/// Aggregate CPU counters from `/proc/stat` (all cores).
#[derive(Clone, Copy, Debug)]
pub struct CpuSample {
    busy: u64,
    total: u64,
}

impl CpuSample {
    /// Reads `/proc/stat`; `None` where it does not exist.
    pub fn now() -> Option<Self> {
        let text = std::fs::read_to_string("/proc/stat").ok()?;
        let line = text.lines().find(|l| l.starts_with("cpu "))?;
        let v: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .filter_map(|x| x.parse().ok())
            .collect();
        if v.len() < 4 {
            return None;
        }
        // idle + iowait are the idle columns.
        let idle = v[3] + v.get(4).copied().unwrap_or(0);
        let total: u64 = v.iter().take(8).sum();
        Some(Self {
            busy: total - idle,
            total,
        })
    }

    /// Fraction of all cores' time that was busy between `self` and `later`.
    pub fn busy_fraction(&self, later: &CpuSample) -> Option<f64> {
        let dt = later.total.checked_sub(self.total)?;
        let db = later.busy.checked_sub(self.busy)?;
        (dt > 0).then(|| db as f64 / dt as f64)
    }
}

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

/// Peak resident memory of this process so far (MiB), from `/proc/self/status`.
pub fn peak_rss_mb() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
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
