//! Fault-conditioned CFlowNet runs through the `faultflow` binary: a run over a distribution
//! of arms resumes bit-identically and exports a version-4 blob that `eval` reads with either
//! context, and a small seeded run learns to use the context.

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
    let d = std::env::temp_dir().join(format!("faultflow-ctx-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn ok(o: &Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn fails_with(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success(),
        "succeeded: {}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(err.contains(needle), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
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

/// The device recipe's form at a tiny size, conditioned (with a noisy context), over the
/// study's arms.
const TINY_CTX: &[&str] = &[
    "--quiet",
    "--preset",
    "device-ctx",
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
    "--eval-every",
    "500",
    "--eval-episodes",
    "2",
    "--checkpoint-episodes",
    "7",
    "--seed",
    "5",
    // The noisy feed: its draws must resume bit-identically too.
    "--context",
    "noisy:0.05",
];

fn train(out: &Path, steps: &str, extra: &[&str]) -> Output {
    let mut args = vec!["train", "--out", out.to_str().unwrap(), "--steps", steps];
    args.extend_from_slice(TINY_CTX);
    args.extend_from_slice(extra);
    faultflow(&args)
}

fn eval_json(model: &Path, env: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "eval",
        "--model",
        model.to_str().unwrap(),
        "--env",
        env,
        "--episodes",
        "3",
        "--json",
    ];
    args.extend_from_slice(extra);
    serde_json::from_str(&ok(&faultflow(&args))).unwrap()
}

/// A conditioned run over the study's arms (2,000 env steps, 40 arms) checkpoints and
/// resumes to the same evaluations, arms and blob; the blob is version 4 with the range the
/// arms span, `export` writes it again, `eval` reads it with the oracle and the healthy
/// context, and a context option is refused for an unconditioned model.
#[test]
fn conditioned_run_resumes_bit_identically_and_exports_version_4() {
    let whole = tmp("whole");
    ok(&train(&whole, "2000", &[]));
    let parts = tmp("parts");
    ok(&train(&parts, "1000", &[]));
    ok(&train(&parts, "2000", &["--resume"]));
    assert_eq!(evals(&whole), evals(&parts));
    assert_eq!(
        evals(&whole).len(),
        6,
        "header and evaluations at 0, 500, ..., 2000"
    );
    for f in ["model.ffpb", "arms.csv", "train_stats.json"] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(parts.join(f)).unwrap(),
            "{f} differs after a resume"
        );
    }
    let config = std::fs::read_to_string(whole.join("config.json")).unwrap();
    assert!(
        config.contains("\"arms\"") && config.contains("\"noisy\""),
        "{config}"
    );

    // The arms: one per episode, from several families, every one a valid env name.
    let arms = std::fs::read_to_string(whole.join("arms.csv")).unwrap();
    let rows: Vec<&str> = arms.lines().skip(1).collect();
    assert_eq!(rows.len(), 40);
    let families: std::collections::BTreeSet<&str> =
        rows.iter().map(|r| r.split(',').nth(1).unwrap()).collect();
    assert!(families.len() >= 4, "{families:?}");
    let first_env = rows[0].split_once(",\"").unwrap().1.trim_end_matches('"');
    ok(&faultflow(&["env", first_env]));

    // The blob: version 4, conditioned (state 22), its range inside BOUNDS and wider than a
    // point where the arms differ (the gears: actuator faults and gear edits).
    let model = whole.join("model.ffpb");
    let blob = std::fs::read(&model).unwrap();
    type Any = faultflow_core::PolicyBundle<22, 2, 16, 0>;
    let (h, _) = Any::peek_header(&blob).unwrap();
    assert_eq!((h.version, h.dims.state), (4, 22));
    let ctx = h.context.expect("a conditioned blob records its context");
    assert_eq!(ctx.layout, faultflow_core::context::LAYOUT);
    assert!(ctx.is_valid());
    assert!(
        ctx.bounds[0][0] < 0.9 && ctx.bounds[0][1] >= 1.0,
        "{:?}",
        ctx.bounds
    );
    // The unconditioned loader refuses it by its context.
    assert!(matches!(
        faultflow_core::DeviceBundle::decode(&blob),
        Err(faultflow_core::BundleError::ContextMismatch { .. })
    ));
    let out = whole.join("exported.ffpb");
    ok(&faultflow(&[
        "export",
        "--run",
        whole.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(std::fs::read(&out).unwrap(), blob);
    ok(&faultflow(&["check", model.to_str().unwrap()]));

    // eval: the oracle by default; the run folder names its model.
    let oracle = eval_json(&model, "gear=-200", &[]);
    assert_eq!(
        oracle,
        eval_json(&whole, "gear=-200", &["--context", "oracle"])
    );
    let healthy = eval_json(&model, "gear=-200", &["--context", "healthy"]);
    assert_ne!(
        oracle["returns"], healthy["returns"],
        "the context changes the actions"
    );
    // An identification error moves the actions, deterministically.
    let noisy = eval_json(&model, "gear=-200", &["--context-noise", "0.2"]);
    assert_ne!(oracle["returns"], noisy["returns"]);
    assert_eq!(
        noisy,
        eval_json(&model, "gear=-200", &["--context-noise", "0.2"])
    );
    // On the healthy arm the two are the same context.
    assert_eq!(
        eval_json(&model, "normal", &[])["returns"],
        eval_json(&model, "normal", &["--context", "healthy"])["returns"]
    );

    // A context option for an unconditioned model is refused on one line.
    let plain = tmp("plain");
    ok(&faultflow(&[
        "train",
        "--out",
        plain.to_str().unwrap(),
        "--steps",
        "100",
        "--quiet",
        "--preset",
        "device-log",
        "--hidden",
        "16",
        "--eval-candidates",
        "8",
        "--explore-candidates",
        "8",
        "--eval-every",
        "100",
        "--eval-episodes",
        "1",
    ]));
    let o = faultflow(&[
        "eval",
        "--model",
        plain.join("model.ffpb").to_str().unwrap(),
        "--context",
        "healthy",
    ]);
    fails_with(&o, "unconditioned");
    let o = faultflow(&[
        "eval",
        "--model",
        plain.join("model.ffpb").to_str().unwrap(),
        "--context-noise",
        "0.1",
    ]);
    fails_with(&o, "unconditioned");
    // An unconditioned source cannot be adapted into a conditioned run.
    let a = tmp("adapt");
    let o = faultflow(&[
        "adapt",
        "--from",
        plain.to_str().unwrap(),
        "--env",
        "rom",
        "--out",
        a.to_str().unwrap(),
        "--steps",
        "100",
        "--context",
        "true",
        "--quiet",
    ]);
    fails_with(&o, "--context");
    // Bad flags.
    let bad = tmp("bad");
    fails_with(&train(&bad, "100", &["--context", "noisy:-1"]), "SIGMA");
    fails_with(
        &train(&bad, "100", &["--arms", "none", "--leave-out", "rom"]),
        "--leave-out",
    );
    let o = faultflow(&[
        "train",
        "--out",
        bad.to_str().unwrap(),
        "--preset",
        "device",
        "--context",
        "true",
    ]);
    fails_with(&o, "--observed-parent");
    for d in [whole, parts, plain, a, bad] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A learning test that can fail: on two arms whose right actions differ in sign (healthy,
/// and both motors reversed), a small conditioned run (H 32, K 3, 30,000 env steps, seeded)
/// must act better on the reversed arm when told its context than when told the healthy one,
/// and beat the zero-action policy (−11.4, peers.md) there. Measured in a release build at
/// seeds 1–6: with the oracle −10.34 to −8.56, the gap to the healthy context 1.89 to 5.49
/// (this seed: −8.56 against −14.05); the thresholds below pass at all six.
#[test]
fn the_context_tells_a_reversed_arm_from_a_healthy_one() {
    let d = tmp("learn");
    ok(&faultflow(&[
        "train",
        "--out",
        d.to_str().unwrap(),
        "--quiet",
        "--seed",
        "2",
        "--steps",
        "30000",
        "--preset",
        "device-log",
        "--arms",
        "normal;gear=-200",
        "--context",
        "true",
        "--hidden",
        "32",
        "--flow-actions",
        "3",
        "--explore-candidates",
        "32",
        "--eval-candidates",
        "32",
        "--batch-episodes",
        "8",
        "--warmup-episodes",
        "4",
        "--step-beta",
        "10",
        "--terminal-reward",
        "exp:10",
        "--update-every",
        "2",
        "--eval-every",
        "30000",
        "--eval-episodes",
        "2",
    ]));
    let model = d.join("model.ffpb");
    let ret = |context: &str| -> f64 {
        let v: serde_json::Value = serde_json::from_str(&ok(&faultflow(&[
            "eval",
            "--model",
            model.to_str().unwrap(),
            "--env",
            "gear=-200",
            "--episodes",
            "50",
            "--candidates",
            "128",
            "--context",
            context,
            "--json",
        ])))
        .unwrap();
        v["ret"]["mean"].as_f64().unwrap()
    };
    let (oracle, healthy) = (ret("oracle"), ret("healthy"));
    println!("reversed arm: oracle {oracle:.2}, healthy context {healthy:.2}");
    assert!(
        oracle >= healthy + 1.5,
        "told its context {oracle:.2}, told healthy {healthy:.2}: the context does not help"
    );
    assert!(
        oracle >= -10.5,
        "told its context {oracle:.2}: not better than zero torque (−11.4) by 0.9"
    );
    let _ = std::fs::remove_dir_all(d);
}
