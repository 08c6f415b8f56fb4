//! The `faultflow` binary as a user runs it: exit codes, tables, JSON and one-line errors.

mod common;

use common::faultflow;
use std::path::PathBuf;
use std::process::{Command, Output};

fn data(p: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data")
        .join(p)
        .display()
        .to_string()
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn sim_check_passes_on_bundled_and_named_files() {
    let o = faultflow(&["sim-check"]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{out}{err}");
    assert!(
        out.contains("110 checks over 10 files: 110 passed, 0 failed"),
        "{out}"
    );
    let files: Vec<String> = ["normal", "rom", "damping", "actuator", "structural"]
        .iter()
        .map(|v| data(&format!("reacher/{v}.json")))
        .collect();
    let mut args = vec!["sim-check", "--precision", "f64"];
    args.extend(files.iter().map(String::as_str));
    let o = faultflow(&args);
    assert!(o.status.success());
    assert!(
        text(&o)
            .0
            .contains("25 checks over 5 files: 25 passed, 0 failed")
    );
    let r = data("reacher/rom.json");
    let o = faultflow(&["sim-check", "--reference", &r, "--json"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 10);
}

#[test]
fn sim_check_fails_on_a_variant_we_do_not_simulate_right() {
    // Claim the file's arm has gear 190: our replay then disagrees with MuJoCo's data.
    let text_in = std::fs::read_to_string(data("reacher/normal.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text_in).unwrap();
    v["params"]["gear"] = serde_json::json!([190.0, 200.0]);
    let path = std::env::temp_dir().join(format!("ff-wrong-{}.json", std::process::id()));
    std::fs::write(&path, v.to_string()).unwrap();
    let o = faultflow(&["sim-check", path.to_str().unwrap()]);
    let _ = std::fs::remove_file(&path);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).0.contains("FAIL (qpos"), "{}", text(&o).0);
}

#[test]
fn bad_input_gives_one_line_errors() {
    let path = std::env::temp_dir().join(format!("ff-trunc-{}.json", std::process::id()));
    let t = std::fs::read_to_string(data("reacher/normal.json")).unwrap();
    std::fs::write(&path, &t[..1000]).unwrap();
    for args in [
        vec!["sim-check", path.to_str().unwrap()],
        vec!["sim-check", "/nonexistent/file.json"],
        vec!["env", "rom@7"],
        vec!["env", "lasers"],
        vec!["env", "gear[2]=1"],
        vec!["env", "rom+damping=x"],
        vec!["env", "link_radius=-1"],
        vec!["env", "range[1]=1:-1"],
        vec!["env", "/nonexistent/arm.toml"],
        vec!["train", "--env", "dampng=3", "--steps", "10"],
    ] {
        let o = faultflow(&args);
        let (_, err) = text(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.starts_with("error: ") && err.trim_end().lines().count() == 1,
            "{args:?}: {err}"
        );
    }
    let _ = std::fs::remove_file(&path);
    let o = faultflow(&["sim-check", "--precision", "f16"]);
    assert!(!o.status.success());
    assert!(text(&o).1.contains("f16"));
}

#[test]
fn env_lists_and_resolves_every_kind_of_fault() {
    let o = faultflow(&["env", "--list"]);
    let (out, _) = text(&o);
    assert!(o.status.success());
    for name in [
        "rom",
        "structural",
        "rom-xml",
        "structural-l-xml",
        "link_radius",
        "kink",
    ] {
        assert!(out.contains(name), "{name} missing from --list");
    }
    let o = faultflow(&["env", "damping-xml+gear[0]=150+targets=reachable"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["damping"], serde_json::json!([10.0, 10.0]));
    assert_eq!(v["gear"], serde_json::json!([150.0, 200.0]));
    assert_eq!(v["targets"], "reachable");
    assert!(v["reachable_fraction"].as_f64().unwrap() > 0.99);
    // An arm file is an item like any other, and what `env` prints is an arm file.
    let dir = std::env::temp_dir().join(format!("ff-arm-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let arm = dir.join("arm.json");
    std::fs::write(&arm, v["params"].to_string()).unwrap();
    let spec = format!("{}+rom", arm.display());
    let o = faultflow(&["env", &spec]);
    assert!(o.status.success(), "{}", text(&o).1);
    let w: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(w["env"], "damping=10,10+gear[0]=150+rom");
    assert_eq!(w["joint_range"][1], serde_json::json!([-1.0, 1.0]));
    let o = faultflow(&["env", "rom-xml"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let f = v["reachable_fraction"].as_f64().unwrap();
    assert!((f - 0.0641).abs() < 1e-3, "{f}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn env_shows_resolved_parameters() {
    let o = faultflow(&["env", "rom+actuator@0.5~100", "--after", "50"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["joint_range"][1], serde_json::json!([-1.0, 1.0]));
    assert_eq!(v["gear"], serde_json::json!([175.0, 175.0]));
    assert_eq!(v["settle_steps"], 100);
}

#[test]
fn bench_sim_json_has_the_rate() {
    let o = faultflow(&[
        "bench",
        "sim",
        "--json",
        "--steps",
        "20000",
        "--repeats",
        "3",
        "--no-gymnasium",
    ]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rate = v["env_steps_per_s"].as_f64().unwrap();
    assert!(rate.is_finite() && rate > 0.0);
    assert_eq!(v["timing_f64"]["samples_s"].as_array().unwrap().len(), 3);
    // Which machine: the figures compare only on the same hardware.
    assert!(
        v["machine"]["cores"].as_u64().is_some_and(|n| n >= 1),
        "{v}"
    );
    assert!(v["machine"]["built_for"].is_array(), "{v}");
}

#[test]
fn help_explains_env_names() {
    let o = faultflow(&["--help"]);
    let (out, _) = text(&o);
    assert!(out.contains("sim-check") && out.contains("structural") && out.contains("~RAMP"));
}

#[test]
fn bench_core_prints_the_documented_keys() {
    let o = faultflow(&[
        "bench",
        "core",
        "--json",
        "--repeats",
        "1",
        "--candidates",
        "32",
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    for k in [
        "select_us",
        "finetune_step_ms",
        "select_flop",
        "finetune_flop",
    ] {
        assert!(
            v[k].as_f64().is_some_and(|x| x > 0.0),
            "{k} missing in {out}"
        );
    }
    let o = faultflow(&["bench", "core", "--candidates", "0"]);
    let (_, err) = text(&o);
    assert!(!o.status.success());
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// The device's shipped blob (H 56, no retrieval network) evaluates with each read-out; the
/// refinement reads it better than the plain argmax over as many candidates; bad read-out
/// flags are one-line errors.
#[test]
fn eval_reads_the_device_blob_with_each_read_out() {
    let blob = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../firmware-sim/blobs/reacher-h56-log.ffpb")
        .display()
        .to_string();
    let ret = |extra: &[&str]| -> f64 {
        let mut args = vec!["eval", "--model", &blob, "--episodes", "20", "--json"];
        args.extend_from_slice(extra);
        let o = faultflow(&args);
        let (out, err) = text(&o);
        assert!(o.status.success(), "{extra:?}: {err}");
        let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
        v["ret"]["mean"].as_f64().expect("mean return")
    };
    let plain = ret(&["--candidates", "96"]);
    let refined = ret(&[
        "--candidates",
        "64",
        "--refine",
        "32",
        "--refine-width",
        "0.3",
        "--readout",
        "mean",
    ]);
    let argmax_refined = ret(&["--candidates", "64", "--refine", "32"]);
    println!("argmax 96 {plain:.2}, mean-refined {refined:.2}, argmax-refined {argmax_refined:.2}");
    // The device blob is better than doing nothing (about −11.4) with any of them.
    for r in [plain, refined, argmax_refined] {
        assert!(r > -8.0, "{r}");
    }
    assert!(
        refined > plain,
        "the mean refinement reads better: {refined} vs {plain}"
    );
    for bad in [
        &["--candidates", "0"][..],
        &["--refine", "8", "--refine-width", "0"][..],
    ] {
        let mut args = vec!["eval", "--model", &blob, "--episodes", "2"];
        args.extend_from_slice(bad);
        let o = faultflow(&args);
        let (_, err) = text(&o);
        assert!(!o.status.success(), "{bad:?} accepted");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}

/// `faultflow … | head`: stdout closed by the reader before the result is printed is a quiet
/// exit (SIGPIPE's status), not a panic.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_faultflow"))
        .args([
            "bench",
            "sim",
            "--steps",
            "200000",
            "--repeats",
            "1",
            "--no-gymnasium",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run faultflow");
    drop(child.stdout.take());
    let o = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        matches!(o.status.code(), Some(0) | Some(141)),
        "{:?}: {err}",
        o.status
    );
}

/// Every run file that carries a checksum catches a flipped bit (every bit of the config and
/// of the actor, sampled bits of the checkpoint), `train --resume` refuses a damaged
/// checkpoint with a one-line error that says how to go on, and `faultflow check` reports it.
#[test]
fn damaged_run_files_are_caught() {
    use faultflow_host::run::integrity::{open_bytes, open_json};
    let dir = std::env::temp_dir().join(format!("ff-damage-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("run");
    let o = faultflow(&[
        "train",
        "--algo",
        "td3",
        "--steps",
        "600",
        "--eval-every",
        "300",
        "--eval-episodes",
        "2",
        "--hidden",
        "16,16",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let o = faultflow(&["check", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o).0);
    for name in ["config.json", "model.json"] {
        let t = std::fs::read(out.join(name)).unwrap();
        assert!(open_json(name, std::str::from_utf8(&t).unwrap()).is_ok());
        for bit in 0..t.len() * 8 {
            let mut b = t.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            let read = std::str::from_utf8(&b).ok().map(|s| open_json(name, s));
            assert!(!matches!(read, Some(Ok(_))), "{name}: bit {bit} undetected");
        }
    }
    let ck = std::fs::read(out.join("checkpoint.bin")).unwrap();
    let magic = faultflow_host::run::dir::CHECKPOINT_MAGIC;
    let step = (ck.len() * 8 / 4000).max(1);
    for bit in (0..ck.len() * 8).step_by(step) {
        let mut b = ck.clone();
        b[bit / 8] ^= 1 << (bit % 8);
        assert!(
            !matches!(open_bytes("ck", &b, magic), Ok(Some(_))),
            "checkpoint bit {bit} undetected"
        );
    }
    // A damaged checkpoint: resume refuses it on one line and names the previous one.
    let mut b = ck.clone();
    let mid = b.len() / 2;
    b[mid] ^= 0x10;
    std::fs::write(out.join("checkpoint.bin"), &b).unwrap();
    std::fs::remove_file(out.join("done.json")).unwrap();
    let o = faultflow(&[
        "train",
        "--algo",
        "td3",
        "--steps",
        "600",
        "--eval-every",
        "300",
        "--eval-episodes",
        "2",
        "--hidden",
        "16,16",
        "--quiet",
        "--resume",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("is damaged (checksum mismatch)"), "{err}");
    assert!(err.contains("checkpoint.prev.bin"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    let o = faultflow(&["check", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o).0.contains("checkpoint.bin  DAMAGED"),
        "{}",
        text(&o).0
    );
    let _ = std::fs::remove_dir_all(&dir);
}
