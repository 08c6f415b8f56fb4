//! The identifier on the core's own env: healthy arms raise no alarm, faults are noticed
//! within a second and identified.

use super::*;
use crate::env::{EnvConfig, ReacherEnv};
use crate::fault::FaultSpec;
use crate::rng::SplitMix64;

fn reading(env: &ReacherEnv<f32>) -> Reading {
    Reading::of(env.plant())
}

/// What a run of the identifier on an arm gave.
struct Run {
    /// Tick of the first alarm after the fault (counted from the fault), if any.
    detected: Option<u64>,
    /// Alarms before the fault.
    false_alarms: u32,
    ctx: Context,
    id: Identifier,
}

/// `episodes` episodes of smoothly random commands (a new command every 5 steps), the fault
/// injected at `fault_at` env steps (mid-episode).
fn run(spec: &str, episodes: u64, fault_at: u64, seed: u64) -> Run {
    let cfg = IdentifyConfig::default();
    let mut env = ReacherEnv::<f32>::new(EnvConfig::default(), seed).unwrap();
    let mut id = Identifier::new(ReacherParams::HEALTHY, Context::healthy(), &cfg).unwrap();
    let mut rng = SplitMix64::new(seed ^ 77);
    let fault = FaultSpec::parse(spec).unwrap();
    let (mut detected, mut false_alarms, mut step) = (None, 0, 0u64);
    let mut u = [0.0f32; 2];
    for _ in 0..episodes {
        env.reset();
        let mut prev = reading(&env);
        id.observe(&cfg, &prev);
        for t in 0..50 {
            if step == fault_at {
                env.inject(fault).unwrap();
            }
            if t % 5 == 0 {
                u = [
                    rng.unit_f64() as f32 * 2.0 - 1.0,
                    rng.unit_f64() as f32 * 2.0 - 1.0,
                ];
            }
            env.step(u).unwrap();
            let next = reading(&env);
            let up = id.transition(&cfg, &prev, u, &next);
            if up.alarm {
                if step < fault_at {
                    false_alarms += 1;
                } else if detected.is_none() {
                    detected = Some(step - fault_at);
                }
            }
            prev = next;
            step += 1;
        }
    }
    Run {
        detected,
        false_alarms,
        ctx: id.context(),
        id,
    }
}

fn truth(spec: &str) -> Context {
    let f = FaultSpec::parse(spec).unwrap();
    Context::of(&f.params_at(&ReacherParams::HEALTHY, u64::MAX))
}

#[test]
fn healthy_arm_no_alarm_and_the_healthy_context() {
    for seed in 0..3 {
        let r = run("normal", 40, u64::MAX, seed);
        assert_eq!(r.false_alarms, 0, "seed {seed}: {:?}", r.id.counters());
        let (i, e) = worst_error(&r.ctx, &Context::healthy());
        assert!(
            e < 0.02,
            "seed {seed}: {} off by {e}",
            crate::context::NAMES[i]
        );
    }
}

#[test]
fn faults_are_noticed_within_a_second_and_identified() {
    // (spec, components that must come back within `tol`).
    let cases: [(&str, &[usize], f32); 6] = [
        ("actuator", &[0, 1], 0.02),
        ("damping@2", &[3], 0.05),
        ("gear[0]=-200", &[0], 0.02),
        ("structural@0.9", &[8, 9], 0.01),
        ("damping-xml+actuator-xml", &[0, 1, 2, 3], 0.05),
        ("rom", &[6, 7], 0.05),
    ];
    for (spec, comps, tol) in cases {
        let r = run(spec, 12, 75, 5);
        assert_eq!(r.false_alarms, 0, "{spec}");
        let d = r.detected.unwrap_or(u64::MAX);
        assert!(d <= 50, "{spec}: detected after {d} ticks");
        let t = truth(spec);
        for &i in comps {
            let e = (r.ctx.0[i] - t.0[i]).abs();
            assert!(
                e < tol,
                "{spec}: {} is {} not {} ({:?})",
                crate::context::NAMES[i],
                r.ctx.0[i],
                t.0[i],
                r.id.counters()
            );
        }
    }
}

#[test]
fn garbage_in_never_panics_and_never_leaves_bounds() {
    let cfg = IdentifyConfig::default();
    let mut id = Identifier::new(ReacherParams::HEALTHY, Context::healthy(), &cfg).unwrap();
    let mut rng = SplitMix64::new(9);
    let val = |rng: &mut SplitMix64| match rng.below(6) {
        0 => f32::NAN,
        1 => f32::INFINITY,
        2 => -1e30,
        3 => 1e30,
        _ => (rng.unit_f64() as f32 - 0.5) * 100.0,
    };
    for _ in 0..3000 {
        let mut r = || Reading {
            q: [val(&mut rng), val(&mut rng)],
            v: [val(&mut rng), val(&mut rng)],
            tip: [val(&mut rng), val(&mut rng)],
        };
        let (a, b) = (r(), r());
        let u = [val(&mut rng), val(&mut rng)];
        id.transition(&cfg, &a, u, &b);
        id.observe(&cfg, &b);
        let c = id.context();
        for (x, [lo, hi]) in c.0.iter().zip(crate::context::BOUNDS) {
            assert!(x.is_finite() && *x >= lo && *x <= hi, "{c:?}");
        }
        assert!(c.arm(&ReacherParams::HEALTHY).is_ok());
    }
}
