//! Crash tests: `train`, `adapt` (every transfer) and a small `sweep` are killed at seeded
//! random moments (SIGKILL) and inside their atomic writes (checkpoints among them, through
//! the `FAULTFLOW_EXIT_IN_WRITE` hook), resumed each time, and must end with artifacts
//! byte-identical to an uninterrupted run's.

use faultflow_core::SplitMix64;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_faultflow")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ff-crash-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The deterministic content of a finished run folder: the model, the final evaluation and
/// the curve without its wall-clock column (and the config when `config`: a sweep's names
/// its source run's folder, which differs between the two sweeps), as (name, FNV hash).
fn artifacts_of(dir: &Path, config: bool) -> Vec<(String, u64)> {
    let hash = |b: &[u8]| {
        b.iter().fold(0xcbf29ce484222325u64, |h, &x| {
            (h ^ x as u64).wrapping_mul(0x100000001b3)
        })
    };
    let mut out = Vec::new();
    let names: &[&str] = if config {
        &["config.json", "model.json", "final_eval.json"]
    } else {
        &["model.json", "final_eval.json"]
    };
    for name in names {
        if let Ok(b) = std::fs::read(dir.join(name)) {
            out.push((name.to_string(), hash(&b)));
        }
    }
    let evals = std::fs::read_to_string(dir.join("evals.csv")).expect("evals.csv");
    let no_wall: String = evals
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(1);
            f.join(",") + "\n"
        })
        .collect();
    out.push(("evals.csv".into(), hash(no_wall.as_bytes())));
    assert!(
        dir.join("done.json").exists(),
        "{} unfinished",
        dir.display()
    );
    out
}

fn artifacts(dir: &Path) -> Vec<(String, u64)> {
    artifacts_of(dir, true)
}

/// What one interruption did.
enum Kill {
    /// SIGKILL after this long, while it was still running.
    Timed(Duration),
    /// Exited inside its N-th atomic write.
    InWrite(u64),
}

/// Runs `args` to completion through interruptions: first the in-write exits listed, then
/// `timed` kills after seeded delays, then once more uninterrupted. The delays are fractions
/// of `whole`, an uninterrupted run's time, adding up to under 90 % of it, so every kill
/// lands while the run is still going however fast the machine is (fixed delays of up to
/// 420 ms missed most runs once one took half a second). Returns the kills that landed and
/// how long the last, uninterrupted part took.
fn run_through_kills(
    args: &[String],
    in_writes: &[u64],
    timed: usize,
    seed: u64,
    whole: Duration,
) -> (Vec<Kill>, Duration) {
    let mut landed = Vec::new();
    let mut rng = SplitMix64::new(seed);
    for &n in in_writes {
        let st = Command::new(bin())
            .args(args)
            .env("FAULTFLOW_EXIT_IN_WRITE", n.to_string())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .unwrap();
        if st.code() == Some(137) {
            landed.push(Kill::InWrite(n));
        }
    }
    for _ in 0..timed {
        let share = 0.02 + rng.uniform(0.0, 0.88) / timed as f64;
        let delay = whole.mul_f64(share);
        let mut child = Command::new(bin())
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t = Instant::now();
        let mut finished = false;
        while t.elapsed() < delay {
            if child.try_wait().unwrap().is_some() {
                finished = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        if !finished {
            // An already exited child makes kill fail; wait reaps it either way.
            let _ = child.kill();
        }
        let status = child.wait().unwrap();
        if std::os::unix::process::ExitStatusExt::signal(&status) == Some(9) {
            landed.push(Kill::Timed(delay));
        }
    }
    let t = Instant::now();
    let st = Command::new(bin())
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&st.stderr)
    );
    (landed, t.elapsed())
}

impl std::fmt::Debug for Kill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Kill::Timed(d) => write!(f, "killed after {} ms", d.as_millis()),
            Kill::InWrite(n) => write!(f, "exited in write {n}"),
        }
    }
}

fn s(xs: &[&str]) -> Vec<String> {
    xs.iter().map(|x| x.to_string()).collect()
}

#[test]
fn killed_runs_resume_to_identical_artifacts() {
    let d = tmp("runs");
    let train = |out: &Path| {
        s(&[
            "train",
            "--algo",
            "td3",
            "--steps",
            "4000",
            "--eval-every",
            "250",
            "--eval-episodes",
            "2",
            "--hidden",
            "16,16",
            "--start-steps",
            "500",
            "--quiet",
            "--resume",
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let whole = d.join("train-whole");
    let (_, took) = run_through_kills(&train(&whole), &[], 0, 0, Duration::ZERO);
    let cut = d.join("train-cut");
    let (mut kills, _) = run_through_kills(&train(&cut), &[2, 5, 9, 14], 6, 1, took);
    assert_eq!(artifacts(&whole), artifacts(&cut), "train");
    for (i, t) in ["none", "params", "params+buffer"].iter().enumerate() {
        let adapt = |out: &Path| {
            s(&[
                "adapt",
                "--from",
                whole.to_str().unwrap(),
                "--env",
                "actuator",
                "--transfer",
                t,
                "--steps",
                "2000",
                "--eval-every",
                "250",
                "--eval-episodes",
                "2",
                "--final-episodes",
                "5",
                "--quiet",
                "--resume",
                "--out",
                out.to_str().unwrap(),
            ])
        };
        let a = d.join(format!("adapt-{i}-whole"));
        let (_, took) = run_through_kills(&adapt(&a), &[], 0, 0, Duration::ZERO);
        let b = d.join(format!("adapt-{i}-cut"));
        let (cut, _) = run_through_kills(&adapt(&b), &[3, 7], 3, 10 + i as u64, took);
        kills.extend(cut);
        assert_eq!(artifacts(&a), artifacts(&b), "adapt {t}");
    }
    let in_write = kills
        .iter()
        .filter(|k| matches!(k, Kill::InWrite(_)))
        .count();
    eprintln!(
        "{} interruptions ({in_write} inside a write): {kills:?}",
        kills.len()
    );
    assert!(kills.len() >= 16, "{kills:?}");
    assert!(in_write >= 8, "{kills:?}");
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn a_killed_sweep_resumes_to_the_same_runs() {
    let d = tmp("sweep");
    let toml = |out: &Path| {
        format!(
            r#"
name = "crash"
out = "{}"
algos = ["td3"]
seeds = [0]
normal = "normal"
faults = ["actuator"]
transfers = ["params", "params+buffer"]
[eval]
every = 250
episodes = 2
final_episodes = 5
[stage1]
steps = 1500
[stage3]
steps = 1000
[algo.td3]
train_args = ["--hidden", "16,16", "--start-steps", "300"]
"#,
            out.display()
        )
    };
    let mut kills = Vec::new();
    let mut outs = Vec::new();
    let mut took = Duration::ZERO;
    for (k, name) in [(false, "whole"), (true, "cut")] {
        let out = d.join(name);
        let file = d.join(format!("{name}.toml"));
        std::fs::write(&file, toml(&out)).unwrap();
        let args = s(&["sweep", file.to_str().unwrap(), "--jobs", "1"]);
        if k {
            kills = run_through_kills(&args, &[], 5, 7, took).0;
        } else {
            took = run_through_kills(&args, &[], 0, 0, Duration::ZERO).1;
        }
        outs.push(out);
    }
    eprintln!("sweep: {} interruptions: {kills:?}", kills.len());
    assert!(kills.len() >= 3, "{kills:?}");
    for cell in [
        "td3/seed0/normal",
        "td3/seed0/actuator-params",
        "td3/seed0/actuator-params_buffer",
    ] {
        assert_eq!(
            artifacts_of(&outs[0].join(cell), false),
            artifacts_of(&outs[1].join(cell), false),
            "{cell}"
        );
    }
    let _ = std::fs::remove_dir_all(d);
}
