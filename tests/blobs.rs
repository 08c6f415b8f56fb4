//! The model blobs checked in for the firmware load with this build: the version-1 blob (no
//! flow form in its header) as the reference form, the `device-log` blob in its log-flow
//! form, and both act on the simulated arm (the log-flow one beats the zero-action policy).

use faultflow_core::env::{EnvConfig, ReacherEnv};
use faultflow_core::sampler::{SampleMode, SamplerScratch, select_action_in};
use faultflow_core::{DeviceBundle, FlowForm, SplitMix64};

const V1: &[u8] = include_bytes!("../firmware-sim/blobs/reacher-h32.ffpb");
const LOG: &[u8] = include_bytes!("../firmware-sim/blobs/reacher-h32-log.ffpb");

/// Mean dense return of the blob's argmax policy over `episodes` seeded episodes.
fn greedy_return(b: &DeviceBundle, episodes: usize) -> f64 {
    let mut env = ReacherEnv::<f64>::new(EnvConfig::default(), 7).expect("env");
    let mut scratch = SamplerScratch::new();
    let mut rng = SplitMix64::new(8);
    let mut total = 0.0;
    for ep in 0..episodes {
        let mut obs = if ep == 0 {
            env.plant().observation()
        } else {
            env.reset()
        };
        for t in 0..50 {
            let mut o = obs.map(|x| x as f32);
            b.form.observe(&mut o, t, 50);
            let sel = select_action_in(
                &b.form,
                &b.flow,
                &mut scratch,
                &o,
                &b.sampler.action_box(),
                b.sampler.eval_candidates,
                SampleMode::Argmax,
                &mut rng,
            )
            .expect("select");
            let out = env.step(sel.action.map(f64::from)).expect("step");
            total += out.reward;
            obs = out.obs;
        }
    }
    total / episodes as f64
}

#[test]
fn checked_in_blobs_load_in_their_forms() {
    let (h1, _) = DeviceBundle::peek_header(V1).expect("v1 header");
    assert_eq!(h1.version, 1);
    let v1 = DeviceBundle::decode(V1).expect("v1 blob");
    assert_eq!(v1.form, FlowForm::REFERENCE);

    let (h2, _) = DeviceBundle::peek_header(LOG).expect("log header");
    assert_eq!(h2.version, 2);
    let log = DeviceBundle::decode(LOG).expect("log blob");
    assert!(log.form.log_flow && log.form.residual && log.form.time_feature);
    assert_eq!(log.form.log_scale(), 30.0);

    // The zero-action policy scores about −11.4 (peers.md); the log-flow blob must beat it
    // (the reference blob, trained with the reference recipe, does not: about −66).
    let r1 = greedy_return(&v1, 10);
    let r2 = greedy_return(&log, 10);
    println!("greedy return over 10 episodes: v1 reference blob {r1:.2}, log-flow blob {r2:.2}");
    assert!(r1.is_finite());
    assert!(r2 > -10.0, "log-flow blob {r2}");
}
