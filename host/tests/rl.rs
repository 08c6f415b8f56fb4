//! The baselines end to end: bad input, resume checks, bit-identical resume, determinism and
//! a small learning regression (TD3 must improve on its starting policy).

mod common;

use common::{faultflow, tmp};
use faultflow_host::env_name::RewardArg;
use faultflow_host::rl::{self, HyperArgs, RunSpec};
use faultflow_host::train_loop::{Algo, RunSummary};
use std::path::PathBuf;

fn spec(algo: Algo, steps: u64, hyper: HyperArgs, eval_every: u64) -> RunSpec {
    RunSpec {
        algo,
        env: "normal".into(),
        reward: RewardArg::V2,
        seed: 3,
        steps,
        eval_every,
        eval_episodes: 5,
        eval_seed: 1000,
        final_episodes: 0,
        hyper: hyper.resolve(algo, steps).unwrap(),
        from: None,
        transfer: None,
        faultflow_version: "test".into(),
        stop_at_return: None,
        arms: None,
        context: None,
    }
}

fn tiny_off() -> HyperArgs {
    HyperArgs {
        hidden: Some("16,16".into()),
        batch: Some(32),
        start_steps: Some(100),
        ..HyperArgs::default()
    }
}

#[test]
fn bad_input_is_a_one_line_error() {
    let o = faultflow(&["train", "--algo", "a2c", "--out", "x"]);
    assert!(!o.status.success());
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.starts_with("error: ") && err.contains("a2c"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // cfn takes one width for both networks.
    let o = faultflow(&["train", "--algo", "cfn", "--hidden", "64,64", "--out", "x"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("error: ") && err.contains("one width"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    let d = tmp("rl", "badenv");
    let out = d.display().to_string();
    let o = faultflow(&["train", "--algo", "td3", "--env", "broken", "--out", &out]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("invalid env"), "{err}");
    let o = faultflow(&["train", "--algo", "td3", "--hidden", "7,7", "--out", &out]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not built in"));
    let o = faultflow(&["eval", "--model", "/nonexistent/model.json"]);
    assert!(!o.status.success());
}

#[test]
fn resume_with_another_config_is_refused_and_adapt_eval_export_work() {
    let d = tmp("rl", "cli");
    let out = d.display().to_string();
    let base = [
        "train",
        "--algo",
        "td3",
        "--steps",
        "200",
        "--hidden",
        "16,16",
        "--batch",
        "32",
        "--start-steps",
        "100",
        "--eval-every",
        "100",
        "--eval-episodes",
        "2",
        "--quiet",
        "--out",
    ];
    let mut args: Vec<&str> = base.to_vec();
    args.push(&out);
    let o = faultflow(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(d.join("evals.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    // Same folder without --resume, and with another seed: refused.
    let o = faultflow(&args);
    assert!(!o.status.success());
    let mut other = args.clone();
    other.extend(["--resume", "--seed", "9"]);
    let o = faultflow(&other);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("error: checkpoint is from another config"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1);
    // Same config with --resume: a finished run stays finished.
    let mut same = args.clone();
    same.push("--resume");
    assert!(faultflow(&same).status.success());
    // Adapt to rom with params+buffer, evaluate and export.
    let ad = d.join("adapt");
    let ad_s = ad.display().to_string();
    let o = faultflow(&[
        "adapt",
        "--from",
        &out,
        "--env",
        "rom",
        "--transfer",
        "params+buffer",
        "--steps",
        "100",
        "--quiet",
        "--out",
        &ad_s,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ad.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["env"], "rom");
    assert_eq!(cfg["transfer"], "params+buffer");
    let m = ad.join("model.json").display().to_string();
    let o = faultflow(&["eval", "--model", &m, "--env", "rom", "--episodes", "3"]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("95% CI"));
    let e = d.join("exported.json").display().to_string();
    assert!(
        faultflow(&["export", "--run", &out, "--out", &e])
            .status
            .success()
    );
    let o = faultflow(&["eval", "--model", &e, "--episodes", "2"]);
    assert!(o.status.success());
    std::fs::remove_dir_all(&d).unwrap();
}

/// Runs `spec` to `mid` env steps, then resumes to the end; and runs it in one go. Both must
/// give the same evaluations and the same final checkpoint state.
fn resume_is_bit_identical(spec: RunSpec, mid: u64, name: &str) {
    let d = tmp("rl", name);
    let whole = rl::train(&spec, &d.join("whole"), false, true).unwrap();
    let again = rl::train(&spec, &d.join("again"), false, true).unwrap();
    let first = RunSpec {
        steps: mid,
        ..spec.clone()
    };
    let split = d.join("split");
    rl::train(&first, &split, false, true).unwrap();
    // Pretend the first leg was the requested run: rewrite its steps and resume.
    // (Re-sealed as faultflow writes it: a hand edit would be refused as damage.)
    let text = std::fs::read_to_string(split.join("config.json")).unwrap();
    let mut cfg = faultflow_host::run::integrity::open_json("config", &text).unwrap();
    assert_eq!(cfg["steps"], mid);
    cfg["steps"] = spec.steps.into();
    let sealed = faultflow_host::run::integrity::seal_json(&cfg).unwrap();
    std::fs::write(split.join("config.json"), sealed).unwrap();
    let resumed = rl::train(&spec, &split, true, true).unwrap();
    let key = |s: &RunSummary| {
        s.evals
            .iter()
            .map(|r| (r.env_steps, r.return_mean, r.distance_mean))
            .collect::<Vec<_>>()
    };
    assert_eq!(key(&whole), key(&again), "same seed, same numbers");
    assert_eq!(
        key(&whole),
        key(&resumed),
        "resume continues bit-identically"
    );
    let model = |p: &PathBuf| std::fs::read(p.join("model.json")).unwrap();
    assert_eq!(model(&d.join("whole")), model(&split));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn off_policy_resume_and_determinism() {
    resume_is_bit_identical(spec(Algo::Td3, 400, tiny_off(), 100), 200, "td3");
    resume_is_bit_identical(spec(Algo::Sac, 300, tiny_off(), 100), 200, "sac");
}

#[test]
fn ppo_resume_mid_rollout_and_determinism() {
    let h = HyperArgs {
        hidden: Some("16,16".into()),
        n_steps: Some(64),
        batch: Some(16),
        n_epochs: Some(2),
        no_lr_decay: true,
        ..HyperArgs::default()
    };
    // The first leg ends at 150 env steps, mid-rollout (rollouts of 64): the checkpoint
    // carries the partial rollout.
    resume_is_bit_identical(spec(Algo::Ppo, 300, h, 50), 150, "ppo");
}

#[test]
fn td3_learns_on_a_small_network() {
    // TD3 with 32-32 networks, batch 64, 500 random steps, 4,000 env steps, evaluated every
    // 500 on 10 fixed episodes: the last evaluation must beat the first (after 500 steps) by
    // 5 and the best must reach −10 (random actions score about −42, zero torque −11.4;
    // measured: −34.2 first, −9.0 best, −11.4 last). A sign error in the actor gradient drives
    // the policy to saturated actions (about −2 per step, returns below −40).
    let h = HyperArgs {
        hidden: Some("32,32".into()),
        batch: Some(64),
        start_steps: Some(500),
        ..HyperArgs::default()
    };
    let mut s = spec(Algo::Td3, 4000, h, 500);
    s.eval_episodes = 10;
    let d = tmp("rl", "learn");
    let r = rl::train(&s, &d, false, true).unwrap();
    let rets: Vec<f64> = r.evals.iter().map(|e| e.return_mean).collect();
    eprintln!("td3 small: {rets:?}");
    let (first, last) = (rets[0], rets[rets.len() - 1]);
    let best = rets.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(
        last > first + 5.0 && best > -10.0,
        "first {first}, last {last}, best {best}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}
