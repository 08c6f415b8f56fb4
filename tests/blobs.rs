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

/// Mean dense return of the argmax policy (M candidates) over `episodes` seeded episodes of
/// `cfg`; a conditioned network (`S` = 10 + `c.len()`) reads the context `c` after the
/// observation at every step, an unconditioned one gets `c = []`.
fn greedy_return<const S: usize, const H: usize>(
    flow: &FlowNet<f32, S, 2, H>,
    form: &FlowForm,
    c: &[f32],
    cfg: &EnvConfig,
    m: u32,
    episodes: usize,
) -> f64 {
    assert_eq!(S, 10 + c.len(), "state width");
    let mut env = ReacherEnv::<f64>::new(*cfg, 7).expect("env");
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
            let mut s = [0.0f32; S];
            s[..10].copy_from_slice(&o);
            s[10..].copy_from_slice(c);
            let sel = select_action_in(
                form,
                flow,
                &mut scratch,
                &s,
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
    let r1 = greedy_return(&v1.flow, &v1.form, &[], &EnvConfig::default(), 256, 10);
    let r2 = greedy_return(
        &log32.flow,
        &log32.form,
        &[],
        &EnvConfig::default(),
        256,
        10,
    );
    let r3 = greedy_return(&dev.flow, &dev.form, &[], &EnvConfig::default(), 256, 10);
    println!(
        "greedy return over 10 episodes: v1 reference blob {r1:.2}, H 32 log-flow blob {r2:.2}, \
         device blob {r3:.2}"
    );
    assert!(r1.is_finite());
    assert!(r2 > -10.0, "H 32 log-flow blob {r2}");
    assert!(r3 > -10.0, "device blob {r3}");
}

/// The conditioned blobs of `docs/results/conditioned/` (format 4, state 22: the observation
/// and the fault context) load as the core's conditioned bundle, are refused by the device's
/// unconditioned type for their context, and act on the arm through the core's sampler with
/// the arm's context, clamped to the range each was trained on: what a firmware does with
/// them. The robust one's range is the healthy point (it was always told the healthy arm).
#[test]
fn conditioned_blobs_load_in_the_core_and_act() {
    use faultflow_core::ReacherParams;
    use faultflow_core::context::{CONDITIONED_STATE, Context, LAYOUT};
    type Conditioned = PolicyBundle<CONDITIONED_STATE, 2, 56, 0>;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/results/conditioned");
    let mut seen = 0;
    // The preset's run (the true context), the noisy-context and the robust comparisons.
    for name in [
        "device-ctx-s0.ffpb",
        "device-ctx-noisy-s0.ffpb",
        "device-ctx-robust-s0.ffpb",
    ] {
        let blob = std::fs::read(dir.join(name)).expect(name);
        seen += 1;
        let (h, _) = Conditioned::peek_header(&blob).expect("header");
        assert_eq!((h.version, h.dims.state), (4, 22), "{name}");
        let b = Box::new(Conditioned::decode(&blob).expect(name));
        let ctx = b.context.expect("a conditioned blob has a context");
        assert_eq!(ctx.layout, LAYOUT);
        assert!(matches!(
            DeviceBundle::decode(&blob),
            Err(BundleError::ContextMismatch {
                expected: None,
                found: Some(LAYOUT)
            })
        ));
        let healthy = Context::healthy().0;
        if name.contains("robust") {
            assert!(
                ctx.bounds
                    .iter()
                    .zip(&healthy)
                    .all(|(b, h)| b[0] == *h && b[1] == *h)
            );
        } else {
            // Trained over the study's arms: reversed and weak motors, bends, heavy links.
            assert!(
                ctx.bounds[0][0] < 0.0 && ctx.bounds[0][1] > 1.0,
                "{:?}",
                ctx.bounds
            );
            assert!(ctx.bounds[8][0] < 0.0 && ctx.bounds[8][1] > 1.0);
            assert!(ctx.bounds[11][1] > 1.0);
        }
        // Acting on the study's actuator fault with its context.
        let faults = faultflow_core::FaultSpec::parse("actuator").unwrap();
        let cfg = EnvConfig {
            faults,
            ..EnvConfig::default()
        };
        let mut c = Context::of(&faults.params_at(&ReacherParams::HEALTHY, 0));
        c.clamp_to(&ctx.bounds);
        let r = greedy_return(&b.flow, &b.form, &c.0, &cfg, 256, 10);
        println!("{name}: greedy return on actuator over 10 episodes {r:.2}");
        assert!(r > -11.4, "{name}: {r} is not better than zero torque");
    }
    assert_eq!(seen, 3);
}
