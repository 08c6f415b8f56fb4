//! What the machine and this process use, from Linux's `/proc`: how busy all cores are,
//! this process's CPU seconds and peak memory. Benches report load beside their timings;
//! run folders record peak memory. Each reading is `None` where `/proc` is unavailable.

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

/// CPU seconds this process has used (user + system), from `/proc/self/stat`.
pub fn process_cpu_s() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = text.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // Fields 14 and 15 of stat(5) are the 12th and 13th after the command name.
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Peak resident memory of this process so far (MiB), from `/proc/self/status`.
pub fn peak_rss_mb() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
