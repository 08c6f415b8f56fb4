//! Hostile input to the file parsers a user feeds faultflow: sweep files, MuJoCo reference
//! files and exported actors. A seeded stream of mutated inputs (≥ 100,000 per parser); each
//! must parse or be refused with a one-line error — never a panic, never a hang. (Env names
//! and arm files: `env_parsers.rs`; blobs: the firmware's `fuzz_blob.rs`; checkpoints and
//! configs: their checksums, `cli.rs`'s `damaged_run_files_are_caught`.)

use faultflow_core::SplitMix64;
use faultflow_host::reference::{ReferenceFile, check_file};
use faultflow_host::sweep::SweepFile;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::{Duration, Instant};

/// Mutates bytes: flips, deletions, insertions of structural characters, duplicated runs.
fn mutate(rng: &mut SplitMix64, seed: &[u8]) -> Vec<u8> {
    const BYTES: &[u8] = b"{}[]\",:=.-+0123456789eE \n#tnfalsrue\x00\xff";
    let mut s = seed.to_vec();
    for _ in 0..1 + rng.below(3) {
        let n = s.len().max(1) as u64;
        let i = rng.below(n) as usize;
        match rng.below(5) {
            0 if !s.is_empty() => s[i] ^= 1 << rng.below(8),
            1 if !s.is_empty() => {
                let len = (1 + rng.below(8) as usize).min(s.len() - i);
                s.drain(i..i + len);
            }
            2 => s.insert(
                i.min(s.len()),
                BYTES[rng.below(BYTES.len() as u64) as usize],
            ),
            3 if !s.is_empty() => {
                let len = (1 + rng.below(16) as usize).min(s.len() - i);
                let run: Vec<u8> = s[i..i + len].to_vec();
                s.splice(i..i, run);
            }
            _ => s.truncate(i),
        }
    }
    s
}

fn hammer(name: &str, seeds: &[String], n: usize, seed: u64, check: impl Fn(&str) -> bool) {
    let mut rng = SplitMix64::new(seed);
    let (mut accepted, mut slowest) = (0, Duration::ZERO);
    for i in 0..n {
        let base = seeds[i % seeds.len()].as_bytes();
        let input = String::from_utf8_lossy(&mutate(&mut rng, base)).into_owned();
        let t = Instant::now();
        let ok = catch_unwind(AssertUnwindSafe(|| check(&input)))
            .unwrap_or_else(|_| panic!("{name}: input {i} panicked:\n{input}"));
        slowest = slowest.max(t.elapsed());
        accepted += ok as usize;
    }
    eprintln!("{name}: {n} inputs, {accepted} accepted, slowest {slowest:?}");
    assert!(slowest < Duration::from_secs(2), "{name}: {slowest:?}");
}

fn one_line(e: &anyhow::Error) -> bool {
    let m = format!("{e:#}");
    !m.is_empty() && !m.contains('\n')
}

#[test]
fn sweep_files_never_panic() {
    let seeds: Vec<String> = [
        include_str!("../../experiments/quick.toml"),
        include_str!("../../experiments/paper.toml"),
        include_str!("../../experiments/cfn-flow.toml"),
        include_str!("../../experiments/faults.toml"),
        include_str!("../../experiments/faults-paper.toml"),
    ]
    .map(String::from)
    .to_vec();
    hammer(
        "sweep files",
        &seeds,
        100_000,
        19,
        |text| match SweepFile::parse(text) {
            Ok(_) => true,
            Err(e) => {
                assert!(one_line(&e), "{e:#}");
                false
            }
        },
    );
}

/// A reference file cut to one short case, so each input is small.
fn small_reference() -> String {
    let mut v: serde_json::Value =
        serde_json::from_str(include_str!("../../tests/data/reacher/rom.json")).unwrap();
    v["cases"] = serde_json::Value::Array(vec![v["cases"][4].clone()]);
    let case = &mut v["cases"][0];
    let keep = 3;
    let cut = |x: &mut serde_json::Value| {
        if let Some(a) = x.as_array_mut() {
            a.truncate(keep);
        }
    };
    cut(&mut case["actions"]);
    for k in case["steps"].as_object_mut().unwrap().values_mut() {
        cut(k);
    }
    v["probes"] = serde_json::Value::Array(vec![v["probes"][0].clone()]);
    v["xml"] = "".into();
    v["sim"]["n_steps"] = keep.into();
    v.to_string()
}

#[test]
fn reference_files_never_panic() {
    let seeds = vec![small_reference()];
    let f = ReferenceFile::parse(&seeds[0], "small").unwrap();
    check_file::<f64>(&f, "small").unwrap();
    hammer(
        "reference files",
        &seeds,
        100_000,
        20,
        |text| match ReferenceFile::parse(text, "r").and_then(|f| check_file::<f64>(&f, "r")) {
            Ok(_) => true,
            Err(e) => {
                assert!(one_line(&e), "{e:#}");
                false
            }
        },
    );
}

#[test]
fn exported_actors_never_panic() {
    let sealed = include_str!("data/actor-td3-16.json").to_string();
    // Unsealed too, so mutations reach the structure behind the checksum.
    let v = faultflow_host::run::integrity::open_json("a", &sealed).unwrap();
    let plain = serde_json::to_string(&v).unwrap();
    faultflow_host::rl::parse_model("a", &plain).unwrap();
    hammer(
        "actors",
        &[sealed, plain],
        100_000,
        21,
        |text| match faultflow_host::rl::parse_model("a", text) {
            Ok(_) => true,
            Err(e) => {
                assert!(one_line(&e), "{e:#}");
                false
            }
        },
    );
}

/// Checkpoints: mutated whole (the checksum must catch them) and mutated behind a recomputed
/// checksum (the decoder itself must refuse them or decode something, never panic).
#[test]
fn checkpoints_never_panic() {
    use faultflow_host::run::config::RunConfig;
    use faultflow_host::run::dir::CHECKPOINT_MAGIC;
    use faultflow_host::run::integrity::{open_bytes, seal_bytes};
    let dir = std::env::temp_dir().join(format!("ff-hostile-ck-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_faultflow"))
        .args([
            "train",
            "--algo",
            "td3",
            "--steps",
            "300",
            "--eval-every",
            "300",
            "--eval-episodes",
            "1",
            "--hidden",
            "16,16",
            "--start-steps",
            "100",
            "--buffer-size",
            "300",
            "--quiet",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let Ok(RunConfig::Rl(spec)) = RunConfig::read(&dir) else {
        panic!("not an RL run");
    };
    let sealed = std::fs::read(dir.join("checkpoint.bin")).unwrap();
    let body = open_bytes("ck", &sealed, CHECKPOINT_MAGIC)
        .unwrap()
        .unwrap()
        .to_vec();
    faultflow_host::rl::actor_from_checkpoint(&spec, "ck", &sealed).unwrap();
    let mut rng = SplitMix64::new(22);
    let (mut decoded, mut slowest) = (0, Duration::ZERO);
    let n = 100_000;
    for i in 0..n {
        let resealed = i % 2 == 0;
        let bytes = if resealed {
            seal_bytes(CHECKPOINT_MAGIC, &mutate(&mut rng, &body))
        } else {
            mutate(&mut rng, &sealed)
        };
        let t = Instant::now();
        let r = catch_unwind(AssertUnwindSafe(|| {
            faultflow_host::rl::actor_from_checkpoint(&spec, "ck", &bytes)
        }))
        .unwrap_or_else(|_| panic!("checkpoint input {i} panicked"));
        slowest = slowest.max(t.elapsed());
        match r {
            Ok(_) => {
                assert!(resealed, "input {i}: a damaged checkpoint was accepted");
                decoded += 1;
            }
            Err(e) => assert!(one_line(&e), "{e:#}"),
        }
    }
    eprintln!("checkpoints: {n} inputs, {decoded} decoded, slowest {slowest:?}");
    assert!(slowest < Duration::from_secs(2));
    let _ = std::fs::remove_dir_all(&dir);
}
