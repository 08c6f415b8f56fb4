//! The model blobs checked in for the firmware load with this build: the device's blob
//! (format 3, H 56, no retrieval network) in its log-flow form, and the two earlier H 32 blobs
//! (format 1, read as the reference form; format 2, the `device-log` form) as the H 32
//! bundles they are — and the device type refuses those with a dimension error. All act on
//! the simulated arm.

use faultflow_core::bundle::{BundleError, PolicyBundle};
use faultflow_core::env::{EnvConfig, ReacherEnv};
use faultflow_core::nn::FlowNet;
use faultflow_core::sampler::{SampleMode, SamplerScratch, select_action_in};
use faultflow_core::{DeviceBundle, FlowForm, SplitMix64};

const V1: &[u8] = include_bytes!("../firmware-sim/blobs/reacher-h32.ffpb");
const LOG32: &[u8] = include_bytes!("../firmware-sim/blobs/reacher-h32-log.ffpb");
const DEVICE: &[u8] = include_bytes!("../firmware-sim/blobs/reacher-h56-log.ffpb");

type H32 = PolicyBundle<10, 2, 32, 32>;

/// Mean dense return of the argmax policy (M candidates) over `episodes` seeded episodes.
fn greedy_return<const H: usize>(
    flow: &FlowNet<f32, 10, 2, H>,
    form: &FlowForm,
    m: u32,
    episodes: usize,
) -> f64 {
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
            form.observe(&mut o, t, 50);
            let sel = select_action_in(
                form,
                flow,
                &mut scratch,
                &o,
                &faultflow_core::sampler::ActionBox::uniform(-1.0, 1.0),
                m,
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
    let (h1, _) = H32::peek_header(V1).expect("v1 header");
    assert_eq!(h1.version, 1);
    let v1 = H32::decode(V1).expect("v1 blob");
    assert_eq!(v1.form, FlowForm::REFERENCE);

    let (h2, _) = H32::peek_header(LOG32).expect("v2 header");
    assert_eq!(h2.version, 2);
    let log32 = H32::decode(LOG32).expect("v2 blob");
    assert!(log32.form.log_flow && log32.form.residual && log32.form.time_feature);
    assert_eq!(log32.form.log_scale(), 30.0);

    let (h3, _) = DeviceBundle::peek_header(DEVICE).expect("device header");
    // The device blob is unconditioned: the version this build still writes for one.
    assert_eq!(
        h3.version,
        faultflow_core::bundle::FORMAT_VERSION_UNCONDITIONED
    );
    assert_eq!(h3.version, DeviceBundle::VERSION);
    assert_eq!((h3.dims.hidden, h3.dims.retrieval_hidden), (56, 0));
    let dev = DeviceBundle::decode(DEVICE).expect("device blob");
    assert!(dev.form.observed_parent && dev.form.log_flow && dev.form.residual);

    // The device type refuses the H 32 blobs with a clear dimension error.
    for old in [V1, LOG32] {
        match DeviceBundle::decode(old) {
            Err(BundleError::DimensionMismatch { found, .. }) => assert_eq!(found.hidden, 32),
            r => panic!("an H 32 blob must not load on the device: {r:?}"),
        }
    }

    // The zero-action policy scores about −11.4 (peers.md); the log-flow blobs must beat it
    // (the reference blob, trained with the reference recipe, does not: about −66).
    let r1 = greedy_return(&v1.flow, &v1.form, 256, 10);
    let r2 = greedy_return(&log32.flow, &log32.form, 256, 10);
    let r3 = greedy_return(&dev.flow, &dev.form, 256, 10);
    println!(
        "greedy return over 10 episodes: v1 reference blob {r1:.2}, H 32 log-flow blob {r2:.2}, \
         device blob {r3:.2}"
    );
    assert!(r1.is_finite());
    assert!(r2 > -10.0, "H 32 log-flow blob {r2}");
    assert!(r3 > -10.0, "device blob {r3}");
}
