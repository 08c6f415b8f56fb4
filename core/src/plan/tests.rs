use super::*;
use crate::env::{EPISODE_LEN, EnvConfig, ReacherEnv};
use crate::fault::FaultSpec;
use crate::reacher::ReacherParams;

fn env_for(spec: &str, seed: u64) -> ReacherEnv<f32> {
    let cfg = EnvConfig {
        faults: FaultSpec::parse(spec).unwrap(),
        ..EnvConfig::default()
    };
    ReacherEnv::new(cfg, seed).unwrap()
}

fn model_of(spec: &str) -> ReacherModel<f32> {
    let p = FaultSpec::parse(spec)
        .unwrap()
        .params_at(&ReacherParams::HEALTHY, 0);
    ReacherModel::new(&p).unwrap()
}

fn left(env: &ReacherEnv<f32>) -> u32 {
    EPISODE_LEN as u32 - env.episode_step()
}

/// Dense return of one episode acting with `act(env, planner)`.
fn episode(
    spec: &str,
    seed: u64,
    mut act: impl FnMut(&ReacherEnv<f32>, &mut Planner) -> [f32; ACT],
) -> f32 {
    let mut env = env_for(spec, seed);
    env.reset();
    let mut planner = Planner::new(seed);
    let mut ret = 0.0;
    loop {
        let a = act(&env, &mut planner);
        let out = env.step(a).unwrap();
        ret += out.reward;
        if out.done {
            return ret;
        }
    }
}

#[test]
fn bad_settings_and_inputs_are_errors() {
    let m = model_of("normal");
    let s = env_for("normal", 1).plant().state();
    let mut p = Planner::new(1);
    for cfg in [
        PlanConfig {
            samples: 0,
            ..PlanConfig::DEFAULT
        },
        PlanConfig {
            horizon: 0,
            ..PlanConfig::DEFAULT
        },
        PlanConfig {
            horizon: MAX_HORIZON as u32 + 1,
            ..PlanConfig::DEFAULT
        },
        PlanConfig {
            temperature: 0.0,
            ..PlanConfig::DEFAULT
        },
        PlanConfig {
            noise: f32::NAN,
            ..PlanConfig::DEFAULT
        },
    ] {
        assert_eq!(
            p.plan(&cfg, &m, s, [0.0; 2], 50),
            Err(PlanError::InvalidConfig)
        );
    }
    let cfg = PlanConfig::DEFAULT;
    assert_eq!(
        p.plan(&cfg, &m, s, [f32::NAN, 0.0], 50),
        Err(PlanError::BadState)
    );
    let mut bad = s;
    bad.qvel[0] = f32::INFINITY;
    assert_eq!(
        p.plan(&cfg, &m, bad, [0.0; 2], 50),
        Err(PlanError::BadState)
    );
    // Huge proposals are clipped, not refused.
    let out = p.plan(&cfg, &m, s, [1e30, -1e30], 50).unwrap();
    assert!(out.action.iter().all(|x| x.abs() <= 1.0));
}

#[test]
fn the_plan_never_scores_worse_than_the_proposal_on_its_model() {
    let m = model_of("damping@2");
    for seed in 0..20 {
        let s = env_for("damping@2", seed).plant().state();
        let mut p = Planner::new(seed);
        let out = p
            .plan(&PlanConfig::DEFAULT, &m, s, [0.3, -0.2], 50)
            .unwrap();
        assert!(out.best_cost <= out.proposal_cost, "{out:?}");
        assert_eq!(out.rollouts, PlanConfig::DEFAULT.samples);
    }
}

#[test]
fn same_seed_same_commands() {
    let run = || {
        episode("actuator@1", 3, |env, p| {
            let m = *env.plant().model();
            p.plan(
                &PlanConfig::DEFAULT,
                &m,
                env.plant().state(),
                [0.0; 2],
                left(env),
            )
            .unwrap()
            .action
        })
    };
    assert_eq!(run().to_bits(), run().to_bits());
}

/// A planner given only a zero proposal reaches the target on arms where zero torque does
/// not, with the true model of each arm; with the healthy model on a reversed-motor arm it
/// does much worse: the model is what it plans with.
#[test]
fn planning_on_the_true_model_reaches_and_a_wrong_model_does_not() {
    let cfg = PlanConfig::DEFAULT;
    for spec in [
        "normal",
        "damping@2",
        "rom+damping+actuator+structural",
        "gear=-200",
    ] {
        let (mut planned, mut zero, mut wrong) = (0.0, 0.0, 0.0);
        for seed in 0..10 {
            planned += episode(spec, seed, |env, p| {
                let m = *env.plant().model();
                p.plan(&cfg, &m, env.plant().state(), [0.0; 2], left(env))
                    .unwrap()
                    .action
            });
            zero += episode(spec, seed, |_, _| [0.0; 2]);
            wrong += episode(spec, seed, |env, p| {
                p.plan(
                    &cfg,
                    &model_of("normal"),
                    env.plant().state(),
                    [0.0; 2],
                    left(env),
                )
                .unwrap()
                .action
            });
        }
        let (planned, zero, wrong) = (planned / 10.0, zero / 10.0, wrong / 10.0);
        std::println!("{spec}: planned {planned:.2} zero {zero:.2} healthy model {wrong:.2}");
        assert!(
            planned > zero + 2.0,
            "{spec}: planned {planned} zero {zero}"
        );
        if spec == "gear=-200" {
            assert!(
                planned > wrong + 2.0,
                "{spec}: planned {planned} wrong {wrong}"
            );
        }
    }
}
