//! `faultflow demo` through the firmware: the shipped blob's quality on the fixed healthy
//! episodes, and a short seeded demo whose adapted policy must beat the frozen one.

use faultflow_host::cfn::cli::CfnArgs;
use faultflow_host::demo::{Demo, SHIPPED_BLOB, healthy_quality, run};

fn dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("ff-demo-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Issue 13's bar for the chip, measured the way the issue says: the firmware's defaults,
/// 100 fixed healthy episodes (seed 1000). Fails when the blob, the read-out or the
/// firmware's selection regresses.
#[test]
fn shipped_blob_reaches_sac_level_on_the_firmware() {
    let q = healthy_quality(SHIPPED_BLOB).expect("quality");
    assert_eq!((q.episodes, q.seed), (100, 1000));
    assert!(q.return_mean >= -5.5, "return {:.3}", q.return_mean);
    assert!(q.distance_mean <= 0.045, "distance {:.4}", q.distance_mean);
}

#[test]
fn demo_adapts_on_the_firmware_and_writes_its_files() {
    let out = dir("short");
    let d = Demo {
        out: out.clone(),
        blob: None,
        train_steps: 0,
        cfn: CfnArgs::default(),
        faults: vec!["rom+damping+actuator+structural".into()],
        seeds: 1,
        healthy: 5,
        after: 80,
        rstar: Vec::new(),
        quiet: true,
    };
    let report = run(&d).expect("demo");
    let r = &report.faults[0];
    // The fault hurts, R* (the host's policy for this arm) is known for the shipped blob and
    // is better than frozen; the firmware notices the unannounced fault within a second,
    // identifies the arm and, planning on it, wins most of it back within 20 s, as the oracle
    // (the true arm) does; the identified model explains the arm, so the fine-tuning
    // fallback never starts.
    assert!(r.frozen < r.healthy - 1.0, "{r:?}");
    let rstar = r.rstar.expect("R* for the shipped blob");
    assert!(rstar > r.frozen + 1.0, "{r:?}");
    assert!(r.adapted > r.frozen + 0.3, "{r:?}");
    assert!(r.oracle > r.frozen + 0.3, "{r:?}");
    assert!(r.y_early.is_some_and(|y| y > 0.5), "{r:?}");
    assert!(r.detection.is_some_and(|d| d <= 50.0), "{r:?}");
    assert_eq!((r.fallback, r.updates), (0, 0), "{r:?}");
    // The references: doing nothing beats flailing (uniform torques pay the control cost).
    assert!(r.zero > r.random + 10.0, "{r:?}");
    assert_eq!(r.better_seeds, Some(1));
    for f in ["demo.csv", "demo.json", "episodes.csv", "demo.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let episodes = std::fs::read_to_string(out.join("episodes.csv")).expect("episodes.csv");
    assert_eq!(episodes.lines().count(), 1 + 85);
    // Same inputs, same numbers.
    let again = run(&Demo {
        out: dir("again"),
        ..d
    })
    .expect("demo again");
    assert_eq!(
        serde_json::to_string(&again).expect("json"),
        serde_json::to_string(&report).expect("json")
    );
}

#[test]
fn demo_refuses_a_bad_blob_and_an_unknown_fault() {
    let out = dir("bad");
    std::fs::create_dir_all(&out).expect("dir");
    let bad = out.join("bad.ffpb");
    std::fs::write(&bad, &SHIPPED_BLOB[..100]).expect("write");
    let d = Demo {
        out: out.clone(),
        blob: Some(bad),
        train_steps: 0,
        cfn: CfnArgs::default(),
        faults: vec!["rom".into()],
        seeds: 1,
        healthy: 2,
        after: 4,
        rstar: Vec::new(),
        quiet: true,
    };
    let e = run(&d).expect_err("truncated blob").to_string();
    assert!(e.contains("not a device blob"), "{e}");
    let e = run(&Demo {
        blob: None,
        faults: vec!["gremlins".into()],
        ..d
    })
    .expect_err("unknown fault")
    .to_string();
    assert!(e.contains("gremlins"), "{e}");
}
