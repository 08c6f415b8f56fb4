//! Conditioned baselines (`--arms`, `--context` for td3, ddpg and sac): the actor reads
//! `[obs, c]`, the config round-trips and is absent from unconditioned runs, a conditioned
//! run resumes bit-identically, and `eval` feeds `c` to a conditioned actor and refuses
//! `--context` for an unconditioned one.

mod common;

use common::{faultflow, tmp};
use faultflow_core::context::{CONDITIONED_STATE, LAYOUT};
use faultflow_core::env::RewardConvention;
use faultflow_host::cfn::arms::{ArmDistribution, Family};
use faultflow_host::cfn::conditioned::ContextFeed;
use faultflow_host::cfn::policy::{ContextSource, ReadoutOpts};
use faultflow_host::env_name::RewardArg;
use faultflow_host::rl::mlp::Mlp;
use faultflow_host::rl::{self, ActorExport, HyperArgs, RunSpec};
use faultflow_host::train_loop::Algo;
use std::path::Path;
use std::process::Output;

fn fails_with(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "succeeded");
    assert!(err.contains(needle), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// A tiny off-policy run of `steps` env steps on the study's arms, fed `context`.
fn spec(algo: Algo, steps: u64, context: Option<ContextFeed>) -> RunSpec {
    let hyper = HyperArgs {
        hidden: Some("16,16".into()),
        batch: Some(32),
        start_steps: Some(100),
        ..HyperArgs::default()
    };
    RunSpec {
        algo,
        env: "normal".into(),
        reward: RewardArg::V2,
        seed: 4,
        steps,
        eval_every: 100,
        eval_episodes: 3,
        eval_seed: 1000,
        final_episodes: 0,
        hyper: hyper.resolve(algo, steps).unwrap(),
        from: None,
        transfer: None,
        faultflow_version: "test".into(),
        stop_at_return: None,
        arms: Some(ArmDistribution::Study { leave_out: None }),
        context,
    }
}

fn model(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("model.json")).unwrap();
    faultflow_host::run::integrity::open_json("model", &text).unwrap()
}

fn eval(dir: &Path, env: &str, context: Option<ContextSource>) -> anyhow::Result<f64> {
    let opts = ReadoutOpts {
        context,
        ..ReadoutOpts::default()
    };
    let m = dir.join("model.json");
    let (_, e) = faultflow_host::run::model_file::evaluate(
        &m,
        env,
        RewardConvention::V2Prestep,
        0,
        4,
        1000,
        opts,
    )?;
    Ok(e.ret.mean)
}

#[test]
fn the_config_round_trips_and_is_absent_when_unset() {
    let mut s = spec(Algo::Sac, 1000, Some(ContextFeed::Robust));
    s.arms = Some(ArmDistribution::Study {
        leave_out: Some(Family::Structural),
    });
    let v = serde_json::to_value(&s).unwrap();
    assert_eq!(v["context"], "robust");
    assert_eq!(v["arms"]["study"]["leave_out"], "structural");
    assert_eq!(RunSpec::from_json(Path::new("x"), v).unwrap(), s);
    let plain = RunSpec {
        arms: None,
        context: None,
        ..s
    };
    let v = serde_json::to_value(&plain).unwrap();
    let o = v.as_object().unwrap();
    assert!(!o.contains_key("arms") && !o.contains_key("context"), "{v}");
    assert_eq!(RunSpec::from_json(Path::new("x"), v).unwrap(), plain);
}

#[test]
fn a_conditioned_actor_reads_obs_and_c_and_eval_feeds_it() {
    let d = tmp("rlctx", "sac");
    let s = spec(Algo::Sac, 300, Some(ContextFeed::True));
    rl::train(&s, &d, false, true).unwrap();
    let m = model(&d);
    // The actor's first layer takes the observation and c: 22 inputs, not 10.
    assert_eq!(m["context"]["layout"], LAYOUT);
    let conditioned = serde_json::from_value::<ActorExport<Mlp<CONDITIONED_STATE, 16, 16, 4>>>;
    assert!(conditioned(m.clone()).is_ok());
    assert!(serde_json::from_value::<ActorExport<Mlp<10, 16, 16, 4>>>(m.clone()).is_err());
    // The range is the hull of the arms the 6 episodes drew, not all of BOUNDS.
    let bounds: Vec<[f32; 2]> = serde_json::from_value(m["context"]["bounds"].clone()).unwrap();
    assert!(bounds.iter().any(|b| b[0] < b[1]));
    assert_ne!(bounds, faultflow_core::context::BOUNDS.to_vec());
    // Told the bent arm's c or the healthy one, the actor acts differently.
    let oracle = eval(&d, "structural@2", Some(ContextSource::Oracle)).unwrap();
    let default = eval(&d, "structural@2", None).unwrap();
    let healthy = eval(&d, "structural@2", Some(ContextSource::Healthy)).unwrap();
    assert_eq!(oracle, default, "the oracle is the default");
    assert_ne!(oracle, healthy);
    // On the healthy arm both contexts are the healthy one.
    assert_eq!(
        eval(&d, "normal", Some(ContextSource::Oracle)).unwrap(),
        eval(&d, "normal", Some(ContextSource::Healthy)).unwrap()
    );
    // The exported file is the run's own.
    let e = d.join("exported.json");
    rl::export(&s, &d, &e).unwrap();
    assert_eq!(
        std::fs::read(&e).unwrap(),
        std::fs::read(d.join("model.json")).unwrap()
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn an_unconditioned_actor_refuses_context_and_has_no_context_section() {
    let d = tmp("rlctx", "plain");
    // Over the arms, without a context: an unconditioned network (10 inputs).
    let s = spec(Algo::Td3, 200, None);
    rl::train(&s, &d, false, true).unwrap();
    let m = model(&d);
    assert!(m.get("context").is_none(), "{m}");
    assert!(serde_json::from_value::<ActorExport<Mlp<10, 16, 16, 2>>>(m).is_ok());
    let err = eval(&d, "normal", Some(ContextSource::Healthy))
        .unwrap_err()
        .to_string();
    assert!(err.contains("unconditioned"), "{err}");
    assert!(eval(&d, "normal", None).is_ok());
    let m = d.join("model.json").display().to_string();
    let o = faultflow(&[
        "eval",
        "--model",
        &m,
        "--context",
        "oracle",
        "--episodes",
        "2",
    ]);
    fails_with(&o, "unconditioned");
    let o = faultflow(&["eval", "--model", &m, "--context-noise", "0.1"]);
    fails_with(&o, "--context-noise");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn conditioned_runs_resume_bit_identically() {
    for (algo, name) in [(Algo::Sac, "sac"), (Algo::Ddpg, "ddpg")] {
        let d = tmp("rlctx", &format!("resume-{name}"));
        let s = spec(algo, 400, Some(ContextFeed::Noisy(0.05)));
        rl::train(&s, &d.join("whole"), false, true).unwrap();
        let first = RunSpec {
            steps: 200,
            ..s.clone()
        };
        let split = d.join("split");
        rl::train(&first, &split, false, true).unwrap();
        // The first leg as the requested run: its steps rewritten and re-sealed, resumed.
        let text = std::fs::read_to_string(split.join("config.json")).unwrap();
        let mut cfg = faultflow_host::run::integrity::open_json("config", &text).unwrap();
        cfg["steps"] = s.steps.into();
        let sealed = faultflow_host::run::integrity::seal_json(&cfg).unwrap();
        std::fs::write(split.join("config.json"), sealed).unwrap();
        rl::train(&s, &split, true, true).unwrap();
        let evals = |p: &Path| {
            std::fs::read_to_string(p.join("evals.csv"))
                .unwrap()
                .lines()
                .map(|l| {
                    let f: Vec<&str> = l.split(',').collect();
                    format!("{},{},{},{}", f[0], f[2], f[3], f[4])
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(evals(&d.join("whole")), evals(&split), "{name}");
        assert_eq!(evals(&split).len(), 5, "{name}");
        let bytes = |p: &Path| std::fs::read(p.join("model.json")).unwrap();
        assert_eq!(bytes(&d.join("whole")), bytes(&split), "{name}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}

#[test]
fn where_conditioning_is_not_built_it_is_refused() {
    let d = tmp("rlctx", "refused");
    let out = d.display().to_string();
    let o = faultflow(&[
        "train",
        "--algo",
        "ppo",
        "--context",
        "true",
        "--steps",
        "100",
        "--out",
        &out,
    ]);
    fails_with(&o, "off-policy");
    let o = faultflow(&[
        "train",
        "--algo",
        "sac",
        "--leave-out",
        "rom",
        "--steps",
        "100",
        "--out",
        &out,
    ]);
    fails_with(&o, "--leave-out needs --arms study");
    let o = faultflow(&[
        "train",
        "--algo",
        "sac",
        "--context",
        "oracle",
        "--steps",
        "100",
        "--out",
        &out,
    ]);
    fails_with(&o, "--context");
    // A conditioned run cannot be adapted (yet).
    let s = spec(Algo::Sac, 100, Some(ContextFeed::True));
    rl::train(&s, &d, false, true).unwrap();
    let ad = d.join("adapt").display().to_string();
    let o = faultflow(&[
        "adapt", "--from", &out, "--env", "rom", "--steps", "100", "--quiet", "--out", &ad,
    ]);
    fails_with(&o, "not built");
    std::fs::remove_dir_all(&d).unwrap();
}
