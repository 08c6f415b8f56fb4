//! The study's Stage-3 protocol, the same for every algorithm: `faultflow adapt` evaluates at
//! step 0, periodically on fixed episodes and at the end on fresh ones, on the same episodes
//! whatever the algorithm; and every transfer that makes sense runs (none, params,
//! params+buffer; PPO has no buffer and refuses the last with a one-line error).

use faultflow_core::{ACT, OBS};
use faultflow_host::eval::{EVAL_SEED, Policy, evaluate};
use faultflow_host::run::config::RunConfig;
use faultflow_host::run::dir::{read_evals, read_final_eval};
use faultflow_host::train_loop::EvalProtocol;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn faultflow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_faultflow"))
        .args(args)
        .env("MATMUL_NUM_THREADS", "1")
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("run faultflow")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ff-protocol-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Tiny CFlowNet flags (reference form).
const CFN: &[&str] = &[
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
    "200",
];

/// The Stage-1 runs: each algorithm at a tiny size, 200 env steps (PPO: two rollouts).
fn sources(d: &Path) -> Vec<(&'static str, PathBuf)> {
    sources_of(d, &["cfn", "cfn-log", "td3", "ddpg", "sac", "ppo"])
}

/// The Stage-1 runs of [`sources`] named in `names`.
fn sources_of(d: &Path, names: &[&str]) -> Vec<(&'static str, PathBuf)> {
    let log = [
        "--preset",
        "device-log",
        "--hidden",
        "16",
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
        "200",
    ];
    let off = ["--hidden", "16,16", "--batch", "16", "--start-steps", "100"];
    let ppo = [
        "--hidden",
        "16,16",
        "--n-steps",
        "100",
        "--batch",
        "50",
        "--n-epochs",
        "1",
    ];
    let runs: Vec<(&str, &str, Vec<&str>)> = vec![
        ("cfn", "cfn", CFN.to_vec()),
        ("cfn-log", "cfn", log.to_vec()),
        ("td3", "td3", off.to_vec()),
        ("ddpg", "ddpg", off.to_vec()),
        ("sac", "sac", off.to_vec()),
        ("ppo", "ppo", ppo.to_vec()),
    ];
    runs.into_iter()
        .filter(|(name, _, _)| names.contains(name))
        .map(|(name, algo, flags)| {
            let out = d.join(name);
            let mut args = vec![
                "train",
                "--algo",
                algo,
                "--steps",
                "200",
                "--seed",
                "2",
                "--eval-every",
                "100",
                "--eval-episodes",
                "2",
                "--quiet",
                "--out",
                out.to_str().unwrap(),
            ];
            args.extend(flags);
            ok(&faultflow(&args));
            (name, out)
        })
        .collect()
}

/// Records the first observation of every episode it plays (an episode is 50 steps).
struct Starts(Vec<[f32; OBS]>, usize);

impl Policy for Starts {
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        if self.1.is_multiple_of(50) {
            self.0.push(*obs);
        }
        self.1 += 1;
        [0.0; ACT]
    }
}

/// Every transfer of every algorithm: step 0 evaluated, the periodic rows, the fresh final
/// episodes; the same evaluation episodes for all of them; PPO refuses params+buffer.
#[test]
fn every_algorithm_and_transfer_follows_one_protocol() {
    let d = tmp("all");
    let mut adapted = Vec::new();
    for (name, src) in sources(&d) {
        let transfers: &[&str] = if name == "ppo" {
            &["none", "params"]
        } else {
            &["none", "params", "params+buffer"]
        };
        for t in transfers {
            let out = d.join(format!("{name}-{}", t.replace('+', "_")));
            ok(&faultflow(&[
                "adapt",
                "--from",
                src.to_str().unwrap(),
                "--env",
                "rom",
                "--transfer",
                t,
                "--steps",
                "200",
                "--seed",
                "5",
                "--eval-every",
                "100",
                "--eval-episodes",
                "3",
                "--final-episodes",
                "4",
                "--quiet",
                "--out",
                out.to_str().unwrap(),
            ]));
            let rows = read_evals(&out).unwrap();
            let steps: Vec<u64> = rows.iter().map(|r| r.env_steps).collect();
            assert_eq!(steps, [0, 100, 200], "{name} {t}");
            assert!(rows.iter().all(|r| r.return_mean.is_finite()), "{name} {t}");
            let f = read_final_eval(&out).unwrap().expect("final_eval.json");
            assert_eq!(
                (
                    f.env_steps,
                    f.seed,
                    f.first_episode,
                    f.episodes,
                    f.returns.len()
                ),
                (200, EVAL_SEED, 3, 4, 4),
                "{name} {t}"
            );
            let cfg: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap())
                    .unwrap();
            assert_eq!(cfg["transfer"], *t, "{name}");
            adapted.push((format!("{name} {t}"), out));
        }
    }
    // A fresh learner starts where a fresh Stage-1 run of the same seed would, not at the
    // source's policy: its step-0 score differs from the transferred one's.
    let score0 = |dir: &Path| read_evals(dir).unwrap()[0].return_mean;
    assert_ne!(score0(&d.join("td3-none")), score0(&d.join("td3-params")));
    assert_eq!(
        score0(&d.join("td3-params")),
        score0(&d.join("td3-params_buffer")),
        "params and params+buffer start from the same networks"
    );

    // Identical evaluation episodes: every run's config resolves to the same evaluation env
    // and protocol, and playing it visits the same episode starts.
    let want = EvalProtocol {
        every: 100,
        episodes: 3,
        seed: EVAL_SEED,
        final_episodes: 4,
    };
    let mut first: Option<(String, Vec<[f32; OBS]>, Vec<f64>)> = None;
    for (what, dir) in &adapted {
        let (env, p) = RunConfig::read(dir).unwrap().evaluation().unwrap();
        assert_eq!(p, want, "{what}");
        let mut starts = Starts(Vec::new(), 0);
        let e = evaluate(&mut starts, &env, p.episodes + p.final_episodes, p.seed).unwrap();
        assert_eq!(starts.0.len(), 7);
        match &first {
            None => first = Some((what.clone(), starts.0, e.returns)),
            Some((w0, s0, r0)) => {
                assert_eq!(&starts.0, s0, "{what} and {w0} see other episodes");
                assert_eq!(&e.returns, r0, "{what} and {w0}");
            }
        }
    }

    // PPO keeps no buffer: refused on one line, before a run folder is made.
    let out = d.join("ppo-params_buffer");
    let o = faultflow(&[
        "adapt",
        "--from",
        d.join("ppo").to_str().unwrap(),
        "--env",
        "rom",
        "--transfer",
        "params+buffer",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("PPO") && err.contains("buffer"), "{err}");
    assert!(!out.exists());
    let _ = std::fs::remove_dir_all(d);
}

/// `adapt`'s defaults are the protocol: every 1,000 env steps on 20 episodes, from step 0,
/// and 100 fresh episodes at the end, for a CFlowNet and a baseline alike.
#[test]
fn adapt_defaults_are_the_stage3_protocol() {
    let d = tmp("defaults");
    let cfn = d.join("cfn");
    let mut args = vec![
        "train",
        "--steps",
        "100",
        "--eval-every",
        "100",
        "--eval-episodes",
        "1",
        "--quiet",
        "--out",
        cfn.to_str().unwrap(),
    ];
    args.extend_from_slice(CFN);
    ok(&faultflow(&args));
    let ppo = d.join("ppo");
    ok(&faultflow(&[
        "train",
        "--algo",
        "ppo",
        "--steps",
        "100",
        "--hidden",
        "16,16",
        "--n-steps",
        "100",
        "--batch",
        "50",
        "--n-epochs",
        "1",
        "--eval-every",
        "100",
        "--eval-episodes",
        "1",
        "--quiet",
        "--out",
        ppo.to_str().unwrap(),
    ]));
    for src in [&cfn, &ppo] {
        let out = src.with_extension("adapt");
        ok(&faultflow(&[
            "adapt",
            "--from",
            src.to_str().unwrap(),
            "--env",
            "damping",
            "--steps",
            "1000",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]));
        let rows = read_evals(&out).unwrap();
        let steps: Vec<u64> = rows.iter().map(|r| r.env_steps).collect();
        assert_eq!(steps, [0, 1000], "{}", out.display());
        let (_, p) = RunConfig::read(&out).unwrap().evaluation().unwrap();
        assert_eq!(p, EvalProtocol::STAGE3);
        assert_eq!((p.every, p.episodes, p.final_episodes), (1000, 20, 100));
        let f = read_final_eval(&out).unwrap().unwrap();
        assert_eq!((f.first_episode, f.episodes), (20, 100));
        // The Stage-1 run has no final evaluation unless asked.
        assert!(read_final_eval(src).unwrap().is_none());
    }
    let _ = std::fs::remove_dir_all(d);
}

/// evals.csv without the wall-clock column.
fn curve(dir: &Path) -> Vec<(u64, f64, f64, f64)> {
    read_evals(dir)
        .unwrap()
        .iter()
        .map(|r| (r.env_steps, r.return_mean, r.return_std, r.distance_mean))
        .collect()
}

/// A Stage-3 run stopped half-way and resumed gives the same step-0 row, curve and final
/// evaluation as one run straight through (CFlowNet and TD3).
#[test]
fn a_resumed_adapt_keeps_its_protocol() {
    let d = tmp("resume");
    let srcs = sources_of(&d, &["cfn", "td3"]);
    for (name, src) in srcs {
        let adapt = |out: &Path, steps: &str, resume: bool| {
            let mut args = vec![
                "adapt",
                "--from",
                src.to_str().unwrap(),
                "--env",
                "actuator",
                "--steps",
                steps,
                "--eval-every",
                "100",
                "--eval-episodes",
                "3",
                "--final-episodes",
                "4",
                "--quiet",
                "--out",
                out.to_str().unwrap(),
            ];
            if resume {
                args.push("--resume");
            }
            ok(&faultflow(&args));
        };
        let whole = d.join(format!("{name}-whole"));
        adapt(&whole, "300", false);
        let split = d.join(format!("{name}-split"));
        adapt(&split, "100", false);
        // A baseline's config records its budget: pretend the first leg asked for 300.
        let cfg_path = split.join("config.json");
        // (A hand edit would be refused as damage: re-seal it as faultflow writes it.)
        let text = std::fs::read_to_string(&cfg_path).unwrap();
        let mut cfg = faultflow_host::run::integrity::open_json("config", &text).unwrap();
        assert_eq!(cfg["steps"], 100);
        cfg["steps"] = 300.into();
        let sealed = faultflow_host::run::integrity::seal_json(&cfg).unwrap();
        std::fs::write(&cfg_path, sealed).unwrap();
        adapt(&split, "300", true);
        assert_eq!(curve(&whole), curve(&split), "{name}");
        assert_eq!(curve(&whole)[0].0, 0, "{name}");
        assert_eq!(curve(&whole).len(), 4, "{name}: 0, 100, 200, 300");
        assert_eq!(
            read_final_eval(&whole).unwrap(),
            read_final_eval(&split).unwrap(),
            "{name}"
        );
    }
    let _ = std::fs::remove_dir_all(d);
}

/// `--stop-at-return` ends a run at its first evaluation at or above the target (CFlowNet,
/// TD3, PPO), as if its budget were spent there: model, checkpoint and done record. A target
/// no run can meet trains the whole budget; a non-finite one is refused.
#[test]
fn stop_at_return_ends_at_the_first_evaluation_that_reaches_it() {
    let d = tmp("stop");
    let off = ["--hidden", "16,16", "--batch", "16", "--start-steps", "100"];
    let ppo = [
        "--hidden",
        "16,16",
        "--n-steps",
        "100",
        "--batch",
        "50",
        "--n-epochs",
        "1",
    ];
    let runs: [(&str, Vec<&str>); 3] = [
        ("cfn", CFN.to_vec()),
        ("td3", off.to_vec()),
        ("ppo", ppo.to_vec()),
    ];
    for (algo, flags) in runs {
        // The CFlowNet evaluates at step 0 too, so an easy target stops it there.
        let first = if algo == "cfn" { 0 } else { 100 };
        for (target, trained) in [("-1e9", first), ("1", 400)] {
            let out = d.join(format!("{algo}{target}"));
            let mut args = vec![
                "train",
                "--algo",
                algo,
                "--steps",
                "400",
                "--seed",
                "2",
                "--eval-every",
                "100",
                "--eval-episodes",
                "2",
                "--stop-at-return",
                target,
                "--quiet",
                "--out",
                out.to_str().unwrap(),
            ];
            args.extend(&flags);
            ok(&faultflow(&args));
            let done = faultflow_host::run::dir::read_done(&out).unwrap().unwrap();
            assert_eq!(done.env_steps, trained, "{algo} {target}");
            let last = curve(&out).last().copied().unwrap();
            assert_eq!(last.0, trained, "{algo} {target}");
            assert!(out.join("checkpoint.bin").exists());
        }
        let out = d.join(format!("{algo}-nan"));
        let mut args = vec![
            "train",
            "--algo",
            algo,
            "--steps",
            "400",
            "--stop-at-return",
        ];
        args.extend(["NaN", "--quiet", "--out", out.to_str().unwrap()]);
        args.extend(&flags);
        let o = faultflow(&args);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("--stop-at-return must be a finite return"),
            "{err}"
        );
    }
    std::fs::remove_dir_all(&d).unwrap();
}
