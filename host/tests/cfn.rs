//! CFlowNet runs through the `faultflow` binary: resume is bit-identical, transfer works,
//! bad input gives one-line errors, and a short seeded run learns something.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn faultflow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_faultflow"))
        .args(args)
        .env("MATMUL_NUM_THREADS", "1")
        .output()
        .expect("run faultflow")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("faultflow-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A tiny configuration: fast in a debug build, still the whole pipeline.
const TINY: &[&str] = &[
    "--quiet",
    "--hidden",
    "16",
    "--flow-actions",
    "3",
    "--explore-candidates",
    "16",
    "--eval-candidates",
    "16",
    "--batch-episodes",
    "2",
    "--buffer-episodes",
    "20",
    "--warmup-episodes",
    "2",
    "--pretrain-steps",
    "500",
    "--eval-every",
    "200",
    "--eval-episodes",
    "2",
    "--checkpoint-episodes",
    "3",
];

fn train(out: &Path, steps: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--out",
        out.to_str().unwrap(),
        "--steps",
        steps,
        "--seed",
        "3",
    ];
    args.extend_from_slice(TINY);
    args.extend_from_slice(extra);
    faultflow(&args)
}

/// evals.csv without the wall-clock column.
fn evals(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("evals.csv"))
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            format!("{},{},{},{}", f[0], f[2], f[3], f[4])
        })
        .collect()
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The device recipe's weight average is part of the checkpoint: a resumed `device-log` run
/// with `--ema` exports the same blob as one run straight through.
#[test]
fn resume_with_the_weight_average_is_bit_identical() {
    let log = ["--preset", "device-log", "--ema", "0.9"];
    let whole = tmp("ema-whole");
    ok(&train(&whole, "600", &log));
    let parts = tmp("ema-parts");
    ok(&train(&parts, "300", &log));
    ok(&train(&parts, "600", &[&log[..], &["--resume"]].concat()));
    assert_eq!(evals(&whole), evals(&parts));
    let m1 = std::fs::read(whole.join("model.ffpb")).unwrap();
    let m2 = std::fs::read(parts.join("model.ffpb")).unwrap();
    assert_eq!(m1, m2, "resumed model differs");
}

#[test]
fn resume_is_bit_identical() {
    let whole = tmp("whole");
    ok(&train(&whole, "600", &[]));
    let parts = tmp("parts");
    ok(&train(&parts, "300", &[]));
    ok(&train(&parts, "600", &["--resume"]));
    assert_eq!(evals(&whole), evals(&parts));
    assert_eq!(
        evals(&whole).len(),
        5,
        "header and evaluations at 0, 200, 400, 600"
    );
    let m1 = std::fs::read(whole.join("model.ffpb")).unwrap();
    let m2 = std::fs::read(parts.join("model.ffpb")).unwrap();
    assert_eq!(m1, m2, "resumed model differs");

    // Export writes the same blob; eval reads it.
    let out = whole.join("exported.ffpb");
    ok(&faultflow(&[
        "export",
        "--run",
        whole.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(std::fs::read(&out).unwrap(), m1);
    let o = faultflow(&[
        "eval",
        "--model",
        out.to_str().unwrap(),
        "--env",
        "rom",
        "--episodes",
        "3",
        "--json",
    ]);
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["returns"].as_array().unwrap().len(), 3);

    // Stage 3 from it, both transfer modes.
    for t in ["params", "params+buffer"] {
        let a = tmp(&format!("adapt-{t}"));
        let o = faultflow(&[
            "adapt",
            "--from",
            whole.to_str().unwrap(),
            "--transfer",
            t,
            "--env",
            "rom",
            "--out",
            a.to_str().unwrap(),
            "--steps",
            "200",
            "--eval-every",
            "200",
            "--eval-episodes",
            "2",
            "--seed",
            "1",
            "--quiet",
            "--hidden",
            "16",
            "--flow-actions",
            "3",
            "--explore-candidates",
            "16",
            "--eval-candidates",
            "16",
            "--batch-episodes",
            "2",
            "--buffer-episodes",
            "20",
        ]);
        ok(&o);
        assert_eq!(evals(&a).len(), 3, "{t}: header, step 0, step 200");
        let _ = std::fs::remove_dir_all(a);
    }
    // Resuming with another config is refused.
    let o = train(&parts, "600", &["--resume", "--flow-lr", "0.01"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("another config"), "{err}");
    let _ = std::fs::remove_dir_all(whole);
    let _ = std::fs::remove_dir_all(parts);
}

#[test]
fn bad_input_is_one_line_and_nonzero() {
    let d = tmp("bad");
    let junk = d.join("junk.ffpb");
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(&junk, b"FFPB not really a model").unwrap();
    let cases: Vec<Vec<String>> = vec![
        vec![
            "eval".into(),
            "--model".into(),
            d.join("missing.ffpb").display().to_string(),
        ],
        vec!["eval".into(), "--model".into(), junk.display().to_string()],
        vec![
            "train".into(),
            "--env".into(),
            "broken-arm".into(),
            "--out".into(),
            d.join("r").display().to_string(),
        ],
        vec![
            "train".into(),
            "--preset".into(),
            "huge".into(),
            "--out".into(),
            d.join("r2").display().to_string(),
        ],
        vec![
            "train".into(),
            "--reward".into(),
            "v5".into(),
            "--out".into(),
            d.join("r5").display().to_string(),
        ],
        vec![
            "train".into(),
            "--terminal-reward".into(),
            "exp:-1".into(),
            "--out".into(),
            d.join("r3").display().to_string(),
        ],
        vec![
            "adapt".into(),
            "--from".into(),
            d.join("nope").display().to_string(),
            "--out".into(),
            d.join("r4").display().to_string(),
        ],
    ];
    for c in cases {
        let args: Vec<&str> = c.iter().map(String::as_str).collect();
        let o = faultflow(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{c:?} succeeded");
        assert_eq!(err.trim().lines().count(), 1, "{c:?}: {err}");
        assert!(err.starts_with("error"), "{c:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(d);
}

/// The log-flow extensions train end to end and their model blob records the form: `eval`
/// of the blob reproduces the run's last evaluation exactly (the same policy, reading the
/// network and the time step as training did), `export` writes the same blob, and a
/// transfer that would read the network in another form is refused.
#[test]
fn log_flow_form_travels_in_the_blob_and_keeps_its_form_on_transfer() {
    let d = tmp("logflow");
    let src = d.join("s1");
    let form = [
        "--log-flow",
        "--residual",
        "--observed-parent",
        "--time-feature",
        "--step-beta",
        "2",
        "--terminal-reward",
        "exp:2",
    ];
    ok(&train(&src, "600", &form));
    let rows = evals(&src);
    assert!(rows.len() >= 3, "{rows:?}");
    for r in &rows[1..] {
        let ret: f64 = r.split(',').nth(1).unwrap().parse().unwrap();
        assert!(ret.is_finite() && ret < 0.0, "{r}");
    }
    let last: f64 = rows
        .last()
        .unwrap()
        .split(',')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let model = src.join("model.ffpb");
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("config.json")).unwrap()).unwrap();
    let eval_seed = cfg["eval_seed"].as_u64().unwrap().to_string();
    let o = faultflow(&[
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--episodes",
        "2",
        "--seed",
        &eval_seed,
        "--json",
    ]);
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let got = v["ret"]["mean"].as_f64().unwrap();
    assert!(
        (got - last).abs() < 1e-9,
        "blob eval {got}, run's last eval {last}"
    );

    let one_line_error = |o: &Output, needle: &str| {
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success());
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{err}");
    };
    let src_s = src.to_str().unwrap();
    let exported = d.join("m.ffpb");
    ok(&faultflow(&[
        "export",
        "--run",
        src_s,
        "--out",
        exported.to_str().unwrap(),
    ]));
    assert_eq!(
        std::fs::read(&exported).unwrap(),
        std::fs::read(&model).unwrap()
    );

    let adapt = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "adapt",
            "--from",
            src_s,
            "--env",
            "rom",
            "--transfer",
            "params+buffer",
            "--out",
            out.to_str().unwrap(),
            "--steps",
            "200",
        ];
        // TINY without the evaluation flags: adapt evaluates by its own protocol.
        let mut skip = false;
        for a in TINY {
            if skip {
                skip = false;
            } else if a.starts_with("--eval-every") || a.starts_with("--eval-episodes") {
                skip = true;
            } else {
                args.push(a);
            }
        }
        args.extend_from_slice(extra);
        faultflow(&args)
    };
    // Another preset would read the network in its (reference) form: refused.
    one_line_error(&adapt(&d.join("a0"), &["--preset", "device"]), "flow-form");
    // Without flow-form flags adapt keeps the source's form; repeating them is the same.
    ok(&adapt(&d.join("a1"), &form));
    assert!(evals(&d.join("a1")).len() >= 2);
    ok(&adapt(&d.join("a2"), &[]));
    let cfg = |dir: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(d.join(dir).join("config.json")).unwrap())
            .unwrap()
    };
    assert_eq!(cfg("a1"), cfg("a2"));
    assert_eq!(evals(&d.join("a1")), evals(&d.join("a2")));
    let _ = std::fs::remove_dir_all(d);
}

/// A learning regression for the log-flow form at a small size (H 32, 12k env steps, about
/// 30 s in a debug build): the greedy return must improve on the untrained flow's by 2 and
/// beat the zero-action policy's −11.4 (peers.md). Seeded, so a pass or fail is repeatable.
#[test]
fn log_flow_form_learns_on_a_small_network() {
    let d = tmp("logflow-learn");
    let o = faultflow(&[
        "train",
        "--out",
        d.to_str().unwrap(),
        "--seed",
        "1",
        "--steps",
        "12000",
        "--quiet",
        "--hidden",
        "32",
        "--batch-episodes",
        "8",
        "--explore-candidates",
        "64",
        "--eval-candidates",
        "64",
        "--pretrain-steps",
        "1000",
        "--eval-every",
        "2000",
        "--update-every",
        "1",
        "--log-flow",
        "--residual",
        "--observed-parent",
        "--time-feature",
        "--step-beta",
        "10",
        "--terminal-reward",
        "exp:10",
    ]);
    ok(&o);
    let ret: Vec<f64> = evals(&d)
        .iter()
        .skip(1)
        .map(|r| r.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(ret.len(), 7, "{ret:?}");
    let end = (ret[5] + ret[6]) / 2.0;
    assert!(
        end >= ret[0] + 2.0 && end >= -11.4,
        "returns {ret:?}: the last two evaluations average {end:.2}"
    );
    let _ = std::fs::remove_dir_all(d);
}
