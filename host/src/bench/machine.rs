//! Which machine a bench ran on: its CPU, the vector units the kernels can use, what the
//! binary was built for, and when the machine booted. Speed figures compare only on the same
//! hardware, and a restart can bring other hardware with no load figure showing it: this
//! workplace's machine came back from one as an AMD EPYC with AVX2 where it had been a Xeon
//! with AVX-512, 1.6× to 3× slower (docs/speed.md). Every bench report carries this record.

use std::fmt;

/// The vector extensions the host kernels (ours, `gemm`'s) choose between, widest first.
const FEATURES: [&str; 4] = ["avx512f", "avx2", "fma", "sse4.2"];

/// Where a measurement ran.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Machine {
    /// The CPU's `model name` in `/proc/cpuinfo` (`None` where it is unreadable).
    pub cpu: Option<String>,
    /// Cores this process may use.
    pub cores: usize,
    /// Of [`FEATURES`], those the CPU has (detected at run time).
    pub cpu_features: Vec<&'static str>,
    /// Of [`FEATURES`], those the binary was compiled to use everywhere (`-C target-cpu`).
    pub built_for: Vec<&'static str>,
    /// When the machine booted, seconds since the Unix epoch (`/proc/stat` `btime`): two
    /// reports with different boot times may not come from the same hardware.
    pub booted_unix_s: Option<u64>,
}

impl Machine {
    /// Reads this machine.
    pub fn now() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").ok();
        let stat = std::fs::read_to_string("/proc/stat").ok();
        Self {
            cpu: cpuinfo.as_deref().and_then(cpu_model),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_features: FEATURES.into_iter().filter(|f| detected(f)).collect(),
            built_for: BUILT_FOR
                .into_iter()
                .filter_map(|(f, on)| on.then_some(f))
                .collect(),
            booted_unix_s: stat.as_deref().and_then(boot_time),
        }
    }
}

impl fmt::Display for Machine {
    /// `machine: AMD EPYC, 2 cores, avx2 fma sse4.2 (binary: avx2 fma sse4.2), booted
    /// 2026-12-17 10:51 UTC`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let cpu = self.cpu.as_deref().unwrap_or("unknown CPU");
        write!(
            f,
            "machine: {cpu}, {} cores, {} (binary: {}), booted ",
            self.cores,
            list(&self.cpu_features),
            list(&self.built_for)
        )?;
        match self.booted_unix_s {
            Some(t) => write!(f, "{} UTC", utc_minute(t)),
            None => f.write_str("unknown"),
        }
    }
}

fn list(v: &[&str]) -> String {
    if v.is_empty() {
        "none of avx512f/avx2/fma/sse4.2".into()
    } else {
        v.join(" ")
    }
}

/// The first `model name` line's value.
fn cpu_model(cpuinfo: &str) -> Option<String> {
    cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
        .filter(|v| !v.is_empty())
}

/// `btime` of `/proc/stat`.
fn boot_time(stat: &str) -> Option<u64> {
    stat.lines()
        .find_map(|l| l.strip_prefix("btime "))
        .and_then(|v| v.trim().parse().ok())
}

/// `YYYY-MM-DD HH:MM` of Unix time `t` in UTC (the civil calendar from days since 1970).
fn utc_minute(t: u64) -> String {
    let (days, secs) = ((t / 86_400) as i64, t % 86_400);
    // Days since 0000-03-01 in 400-year eras of 146,097 days; March-based months put the
    // leap day last.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02}",
        secs / 3600,
        secs % 3600 / 60
    )
}

/// A report with the machine it ran on, as one JSON object: the report's keys and `machine`.
#[derive(serde::Serialize)]
pub struct Stamped<'a, R: serde::Serialize> {
    /// The bench's report.
    #[serde(flatten)]
    pub report: &'a R,
    /// Where it ran.
    pub machine: Machine,
}

#[cfg(target_arch = "x86_64")]
fn detected(feature: &str) -> bool {
    match feature {
        "avx512f" => std::arch::is_x86_feature_detected!("avx512f"),
        "avx2" => std::arch::is_x86_feature_detected!("avx2"),
        "fma" => std::arch::is_x86_feature_detected!("fma"),
        "sse4.2" => std::arch::is_x86_feature_detected!("sse4.2"),
        _ => false,
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn detected(_: &str) -> bool {
    false
}

/// Of [`FEATURES`], whether the build enables each (`cfg!` is a constant per target CPU).
/// A table rather than a `match`: with every feature on (an AVX-512 build) or off, a
/// `match` of constants reads to clippy as `matches!`, and the lint verdict would follow the
/// CPU that builds (`.ci/run` lints under two target CPUs to keep it so).
const BUILT_FOR: [(&str, bool); 4] = [
    ("avx512f", cfg!(target_feature = "avx512f")),
    ("avx2", cfg!(target_feature = "avx2")),
    ("fma", cfg!(target_feature = "fma")),
    ("sse4.2", cfg!(target_feature = "sse4.2")),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_cpu_model_and_boot_time() {
        let cpuinfo = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\n\
                       processor\t: 1\nmodel name\t: AMD EPYC\n";
        assert_eq!(cpu_model(cpuinfo).as_deref(), Some("AMD EPYC"));
        assert_eq!(cpu_model("processor : 0\nmodel name :  \n"), None);
        assert_eq!(cpu_model(""), None);
        let stat = "cpu  1 2 3 4\nintr 5\nbtime 1797504672\nprocesses 9\n";
        assert_eq!(boot_time(stat), Some(1_797_504_672));
        assert_eq!(boot_time("btime x\n"), None);
    }

    #[test]
    fn utc_dates() {
        assert_eq!(utc_minute(0), "1970-01-01 00:00");
        // 2000-02-29 (a leap day of a century year) 12:34, and 2026-12-17 10:51.
        assert_eq!(utc_minute(951_827_640), "2000-02-29 12:34");
        assert_eq!(utc_minute(1_797_504_672), "2026-12-17 10:51");
        assert_eq!(utc_minute(1_709_251_199), "2024-02-29 23:59");
        assert_eq!(utc_minute(1_709_251_200), "2024-03-01 00:00");
    }

    #[test]
    fn this_machine_reads_consistently() {
        let m = Machine::now();
        assert!(m.cores >= 1);
        // What the binary runs here, the CPU has (else it would not have started).
        for f in &m.built_for {
            if cfg!(target_arch = "x86_64") {
                assert!(m.cpu_features.contains(f), "built for {f}, CPU lacks it");
            }
        }
        assert!(m.to_string().starts_with("machine: "));
        let built_names: Vec<_> = BUILT_FOR.iter().map(|&(f, _)| f).collect();
        assert_eq!(built_names, FEATURES, "one list of features, in one order");
    }
}
