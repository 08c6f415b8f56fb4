//! The default warm-up of the baselines at short budgets, and the warning of a run that can
//! never update. Its own test binary: it spawns `faultflow` processes, which must not run
//! beside the in-process resume tests of `rl.rs` (a child forked while a run folder is locked
//! briefly holds that lock too).

mod common;

use common::{faultflow, tmp};

/// `start_steps` of the run folder `d`'s `config.json`.
fn start_steps_of(d: &std::path::Path) -> u64 {
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("config.json")).unwrap()).unwrap();
    cfg["hyper"]["td3"]["common"]["start_steps"]
        .as_u64()
        .unwrap()
}

#[test]
fn default_warm_up_fits_the_budget_and_idle_runs_are_flagged() {
    let d = tmp("warmup", "warmup");
    let run = |dir: &str, extra: &[&str]| {
        let out = d.join(dir).display().to_string();
        let mut args = vec![
            "train",
            "--algo",
            "td3",
            "--steps",
            "600",
            "--hidden",
            "16,16",
            "--batch",
            "32",
            "--eval-every",
            "300",
            "--eval-episodes",
            "2",
            "--quiet",
            "--out",
        ];
        args.push(&out);
        args.extend_from_slice(extra);
        let o = faultflow(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let rets: Vec<String> = std::fs::read_to_string(d.join(dir).join("evals.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(2).unwrap().to_string())
            .collect();
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        (
            String::from_utf8_lossy(&o.stderr).into_owned(),
            stdout,
            rets,
        )
    };
    // Defaults: a tenth of a 600-step run is random, the rest updates (60..600: 540 updates).
    let (err, stdout, rets) = run("short", &[]);
    assert_eq!(start_steps_of(&d.join("short")), 60);
    assert!(!err.contains("warning"), "{err}");
    assert!(stdout.contains("600 env steps, 540 updates"), "{stdout}");
    assert_ne!(rets[0], rets[1], "the policy changed between evaluations");
    // A warm-up as long as the run: it still runs, and says on one line that it never updates.
    let (err, stdout, rets) = run("idle", &["--start-steps", "600"]);
    assert!(
        err.starts_with("warning: --start-steps 600 is not below --steps 600"),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(stdout.contains("0 updates"), "{stdout}");
    assert_eq!(rets[0], rets[1]);
    // Adapt: a transfer acts with the Stage-1 policy from step 0; without one, the default
    // warm-up of the adapt budget (not the Stage-1 run's).
    let from = d.join("short").display().to_string();
    for (transfer, want) in [("params", 0), ("none", 40)] {
        let out = d.join(format!("adapt-{transfer}"));
        let out_s = out.display().to_string();
        let o = faultflow(&[
            "adapt",
            "--from",
            &from,
            "--env",
            "rom",
            "--transfer",
            transfer,
            "--steps",
            "400",
            "--quiet",
            "--out",
            &out_s,
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(start_steps_of(&out), want, "--transfer {transfer}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}
