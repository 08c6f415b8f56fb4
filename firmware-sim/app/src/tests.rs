//! Whole-firmware tests on the simulated board: safe mode on a corrupt blob, sensor
//! rejection, the divergence guard, and the adaptation loop doing real updates.

use crate::blob::BlobError;
use crate::board::{Board, MotorCommand};
use crate::event::Event;
use crate::firmware::{AdaptWhen, Firmware, FirmwareConfig};
use crate::sensor::Rejection;
use crate::sim::{SimBoard, SimSetup};
use crate::status::{Mode, SafeReason};
use faultflow_core::bundle::{ObsNorm, SamplerParams};
use faultflow_core::device::{DeviceFlowNet, DeviceRetrievalNet, EPISODE_LEN};
use faultflow_core::{BundleError, DeviceBundle, FaultSpec, Params, SplitMix64};
use std::boxed::Box;
use std::vec;
use std::vec::Vec;

pub(crate) fn blob(seed: u64) -> Vec<u8> {
    blob_in(seed, faultflow_core::FlowForm::LOG_RESIDUAL)
}

fn blob_in(seed: u64, form: faultflow_core::FlowForm) -> Vec<u8> {
    let mut rng = SplitMix64::new(seed);
    let mut b = DeviceBundle {
        sampler: SamplerParams::DEFAULT,
        form,
        flow: DeviceFlowNet::zeroed(),
        retrieval: DeviceRetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: None,
    };
    b.flow.init(&mut rng);
    b.retrieval.init(&mut rng);
    let mut buf = vec![0u8; DeviceBundle::MAX_ENCODED_LEN];
    let n = b.encode(&mut buf).expect("encode");
    buf.truncate(n);
    buf
}

/// The flow network of blob `b` as the firmware loads it at boot (what a factory reload or
/// a boot without a valid flash slot must give back).
pub(crate) fn factory_flow(b: &[u8]) -> DeviceFlowNet {
    let mut flow = DeviceFlowNet::zeroed();
    let mut retr = DeviceRetrievalNet::zeroed();
    crate::blob::load_into(b, &mut flow, &mut retr, crate::blob::Target::Both).expect("load");
    flow
}

pub(crate) fn setup(fault_at: Option<u32>) -> SimSetup {
    SimSetup {
        seed: 3,
        fault: FaultSpec::parse("actuator").expect("spec"),
        fault_at_episode: fault_at,
        nan_at_tick: None,
        drive_lag: 0,
        fault_at_tick: 0,
        announce: true,
    }
}

/// A firmware on the heap (it is ≈ 100 KB; test threads have small stacks).
pub(crate) fn firmware(cfg: FirmwareConfig) -> Box<Firmware> {
    Box::new(Firmware::new(cfg))
}

/// The study's on-device loop: the defaults, fine-tuning from the fault on (not only as the
/// fallback), what the tests of the fine-tuning machinery run.
pub(crate) const STUDY: FirmwareConfig = FirmwareConfig {
    adapt: AdaptWhen::AfterFault,
    ..FirmwareConfig::DEFAULT
};

/// [`STUDY`] finishing a whole fine-tuning step in one tick, so tests need few ticks.
pub(crate) fn fast_cfg() -> FirmwareConfig {
    FirmwareConfig {
        slice_flop: u64::MAX,
        candidates: 16,
        ..STUDY
    }
}

#[test]
fn corrupt_blob_boots_into_safe_mode_without_panic() {
    let good = blob(1);
    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 0x01;
    type Check = fn(&SafeReason) -> bool;
    let cases: [(&[u8], Check); 4] = [
        (&[], |r| matches!(r, SafeReason::Blob(BlobError::Missing))),
        (&flipped, |r| {
            matches!(
                r,
                SafeReason::Blob(BlobError::Bundle(BundleError::CrcMismatch { .. }))
            )
        }),
        (&good[..good.len() - 3], |r| {
            matches!(
                r,
                SafeReason::Blob(BlobError::Bundle(BundleError::Truncated))
            )
        }),
        (b"ELF\x7f not a bundle at all", |r| {
            matches!(
                r,
                SafeReason::Blob(BlobError::Bundle(BundleError::BadMagic))
            )
        }),
    ];
    for (bytes, expected) in cases {
        let mut logged_safe = false;
        let mut board = SimBoard::new(setup(None), bytes, |e: &Event| {
            if matches!(e, Event::SafeMode(_)) {
                logged_safe = true;
            }
        })
        .expect("board");
        let mut fw = firmware(FirmwareConfig::DEFAULT);
        let why = fw.boot(&mut board).expect_err("corrupt blob accepted");
        assert!(expected(&why), "{why:?}");
        assert_eq!(fw.mode(), Mode::Safe(why));
        for _ in 0..3 * EPISODE_LEN {
            assert_eq!(fw.tick(&mut board).command, MotorCommand::ZERO);
        }
        assert!(logged_safe);
    }
    // The good blob boots.
    let mut board = SimBoard::new(setup(None), &good, |_: &Event| {}).expect("board");
    let mut fw = firmware(FirmwareConfig::DEFAULT);
    fw.boot(&mut board).expect("good blob refused");
    assert_eq!(fw.mode(), Mode::Control);
}

#[test]
fn nan_sensor_reading_is_rejected_and_counted() {
    let b = blob(2);
    let mut rejections = Vec::new();
    let s = SimSetup {
        nan_at_tick: Some(7),
        drive_lag: 0,
        ..setup(None)
    };
    let mut board = SimBoard::new(s, &b, |e: &Event| {
        if let Event::SensorRejected(r) = e {
            rejections.push(*r);
        }
    })
    .expect("board");
    let mut fw = firmware(fast_cfg());
    fw.boot(&mut board).expect("boot");
    let mut commands = Vec::new();
    for _ in 0..=2 * EPISODE_LEN {
        commands.push(fw.tick(&mut board).command);
    }
    let c = *fw.counters();
    assert_eq!(c.rejected_readings, 1);
    assert_eq!(c.non_finite_readings, 1);
    // The bad tick got zero torque; control went on around it.
    assert_eq!(commands[7], MotorCommand::ZERO);
    assert!(commands[8] != MotorCommand::ZERO && commands[6] != MotorCommand::ZERO);
    assert_eq!(fw.mode(), Mode::Control);
    // The broken episode is not recorded; the second one is.
    assert_eq!(c.episodes_recorded, 1);
    assert_eq!(
        rejections,
        [Rejection::NonFinite(crate::sensor::Field::Angle)]
    );
}

/// Runs until the firmware has adapted for `ticks` after a fault at episode 4.
fn run_adapting(
    cfg: FirmwareConfig,
    b: &[u8],
    mut poison: impl FnMut(&mut Firmware, u64),
) -> Box<Firmware> {
    let mut board = SimBoard::new(setup(Some(4)), b, |_: &Event| {}).expect("board");
    let mut fw = firmware(cfg);
    fw.boot(&mut board).expect("boot");
    for tick in 0..(7 * EPISODE_LEN) as u64 {
        poison(&mut fw, tick);
        fw.tick(&mut board);
    }
    fw
}

#[test]
fn adaptation_runs_real_updates() {
    let b = blob(4);
    let fw = run_adapting(fast_cfg(), &b, |_, _| {});
    let c = *fw.counters();
    assert_eq!(fw.mode(), Mode::Adapting);
    // Episodes 4, 5, 6 start a step each (one tick per step with this budget).
    assert_eq!(c.updates, 3, "{c:?}");
    assert_eq!(c.rollbacks, 0);
    let mut fresh = DeviceFlowNet::zeroed();
    let mut retr = DeviceRetrievalNet::zeroed();
    crate::blob::load_into(&b, &mut fresh, &mut retr, crate::blob::Target::Both).expect("load");
    assert_ne!(&fresh, &fw.adapter().flow, "weights did not move");
    assert!(fw.adapter().flow.all_finite());
}

/// A blob in the log-flow form: the firmware reads and fine-tunes the network in that form
/// (taken from the blob, not the config), and the ring holds the observations with the time
/// step in place of the target, as the host trainer stores them.
#[test]
fn log_flow_blob_adapts_in_its_form() {
    use faultflow_core::FlowForm;
    let b = blob_in(4, FlowForm::LOG_RESIDUAL);
    let fw = run_adapting(fast_cfg(), &b, |_, _| {});
    assert_eq!(fw.config().fine_tune.form, FlowForm::LOG_RESIDUAL);
    let c = *fw.counters();
    assert_eq!(fw.mode(), Mode::Adapting);
    assert_eq!(c.updates, 3, "{c:?}");
    assert_eq!(
        c.rollbacks + c.failed_selections + c.tune_errors,
        0,
        "{c:?}"
    );
    let mut fresh = DeviceFlowNet::zeroed();
    let mut retr = DeviceRetrievalNet::zeroed();
    crate::blob::load_into(&b, &mut fresh, &mut retr, crate::blob::Target::Both).expect("load");
    assert_ne!(&fresh, &fw.adapter().flow, "weights did not move");
    assert!(fw.adapter().flow.all_finite());
    let ring = &fw.adapter().replay;
    assert!(!ring.is_empty());
    let ep = ring.get(0).expect("an episode");
    for t in [0, 1, 25, EPISODE_LEN] {
        let s = ep.state(t).expect("state");
        let want = 2.0 * t as f32 / EPISODE_LEN as f32 - 1.0;
        assert_eq!((s[4], s[5]), (want, 0.0), "t {t}");
    }
    // The same seed in another form acts differently: the form is really used.
    let sharper = FlowForm {
        step_beta: 30.0,
        terminal_beta: 30.0,
        ..FlowForm::LOG_RESIDUAL
    };
    let other = run_adapting(fast_cfg(), &blob_in(4, sharper), |_, _| {});
    assert_ne!(other.adapter().flow, fw.adapter().flow);
}

#[test]
fn no_adaptation_before_the_fault_or_when_disabled() {
    let b = blob(4);
    let cfg = FirmwareConfig {
        adapt: AdaptWhen::Never,
        ..fast_cfg()
    };
    let fw = run_adapting(cfg, &b, |_, _| {});
    assert_eq!(fw.counters().updates, 0);
    assert_eq!(fw.mode(), Mode::Control);
}

#[test]
fn guard_restores_last_good_after_poisoned_weights() {
    let b = blob(5);
    // At the first tick after the fault (episode 4 starts at tick 200) the flow network is
    // poisoned with a NaN; the guard must put the pre-fault weights back.
    let poison_at = (5 * EPISODE_LEN) as u64 + 10;
    let mut before = None;
    let fw = run_adapting(fast_cfg(), &b, |fw, tick| {
        if tick == poison_at {
            before = Some(fw.last_good().clone());
            fw.adapter_mut().flow.set(17, f32::NAN);
        }
    });
    let c = *fw.counters();
    assert!(c.rollbacks >= 1, "{c:?}");
    assert!(fw.adapter().flow.all_finite());
    assert_eq!(fw.mode(), Mode::Adapting);
    // No update went through the poisoned weights: the flow net is the last-good copy plus
    // whatever clean updates followed.
    assert_eq!(before.as_ref(), Some(fw.last_good()));
}

#[test]
fn guard_catches_a_huge_learning_rate() {
    let b = blob(6);
    let mut cfg = fast_cfg();
    cfg.fine_tune.flow_adam.lr = 1.0e30;
    cfg.fine_tune.flow_adam.clip_norm = None;
    cfg.fine_tune.retrieval_adam.lr = 1.0e30;
    cfg.fine_tune.retrieval_adam.clip_norm = None;
    let mut fw = run_adapting(cfg, &b, |_, _| {});
    let c = *fw.counters();
    assert!(c.rollbacks >= 1, "{c:?}");
    assert!(fw.adapter().flow.all_finite() && fw.adapter().retrieval.all_finite());
    assert_ne!(fw.mode(), Mode::Safe(SafeReason::Policy));
    // An lr of 1e30 leaves finite weights near ±1e30 whose flows overflow; the guard must
    // have put sane weights back, so the acting network still scores actions finitely.
    let flow = &fw.adapter().flow;
    let max_abs = (0..7)
        .flat_map(|i| flow.block(i).iter())
        .fold(0.0f32, |m, x| m.max(x.abs()));
    assert!(max_abs < 1.0e3, "flow weights blew up: max |w| = {max_abs}");
    let a = fw.adapter_mut();
    let sel = faultflow_core::select_action(
        &a.flow,
        &mut a.sampler,
        &[1.0, 1.0, 0.0, 0.0, 0.1, 0.05, 0.0, 0.0, 0.02, -0.03],
        &faultflow_core::ActionBox::uniform(-1.0, 1.0),
        64,
        faultflow_core::SampleMode::Argmax,
        &mut SplitMix64::new(0),
    );
    assert!(sel.is_ok(), "{sel:?}");
}

/// The adapting firmware acts with a Polyak average of the fine-tuned weights kept in the
/// last-good copy: it moves from the blob's network by a fraction of what the fine-tuned
/// weights moved, and the guard's return collapse puts the factory weights back into it.
#[test]
fn acting_average_lags_the_fine_tuned_weights() {
    let b = blob(7);
    let mut fresh = DeviceFlowNet::zeroed();
    let mut retr = DeviceRetrievalNet::zeroed();
    crate::blob::load_into(&b, &mut fresh, &mut retr, crate::blob::Target::Both).expect("load");
    let dist = |x: &DeviceFlowNet| -> f64 {
        (0..DeviceFlowNet::BLOCKS)
            .flat_map(|i| x.block(i).iter().zip(fresh.block(i)))
            .map(|(a, b)| f64::from(a - b).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    let fw = run_adapting(fast_cfg(), &b, |_, _| {});
    assert!(fw.counters().updates >= 2, "{:?}", fw.counters());
    let (raw, avg) = (dist(&fw.adapter().flow), dist(fw.last_good()));
    assert!(
        avg > 0.0 && avg < 0.1 * raw,
        "average {avg}, fine-tuned {raw}"
    );

    // With an unreachable floor every full window is a collapse; the average is reset to the
    // factory net each time, so it stays within one update's share of it.
    let cfg = FirmwareConfig {
        return_floor: 1.0,
        guard_window: 1,
        ..fast_cfg()
    };
    let fw = run_adapting(cfg, &b, |_, _| {});
    assert!(fw.counters().collapse_rollbacks >= 1, "{:?}", fw.counters());
    assert!(dist(fw.last_good()) <= dist(&fw.adapter().flow) + 1e-12);
}

#[test]
fn guard_rolls_back_when_the_return_collapses() {
    let b = blob(7);
    let cfg = FirmwareConfig {
        // Unreachable floor: every full window counts as a collapse.
        return_floor: 1.0,
        guard_window: 2,
        // The guard of the raw weights (with the acting average, last-good moves every update).
        act_average: 0.0,
        ..fast_cfg()
    };
    let fw = run_adapting(cfg, &b, |_, _| {});
    let c = *fw.counters();
    // Fault at episode 4; episodes 4..=6 end after it; windows of 2 → one rollback at 5.
    assert_eq!(c.collapse_rollbacks, 1, "{c:?}");
    // With the floor never met no snapshot was taken: last-good is still the blob's net.
    let mut fresh = DeviceFlowNet::zeroed();
    let mut retr = DeviceRetrievalNet::zeroed();
    crate::blob::load_into(&b, &mut fresh, &mut retr, crate::blob::Target::Both).expect("load");
    assert_eq!(&fresh, fw.last_good());
}

#[test]
fn relative_guard_keeps_the_best_window() {
    let b = blob(7);
    let cfg = FirmwareConfig {
        // Any window below the best + 1e9 counts as a drop: the second full window after the
        // first (which sets the best and snapshots) must roll back.
        return_drop: -1.0e9,
        guard_window: 2,
        // The guard of the raw weights (with the acting average, last-good moves every update).
        act_average: 0.0,
        ..fast_cfg()
    };
    let mut board = SimBoard::new(setup(Some(4)), &b, |_: &Event| {}).expect("board");
    let mut fw = firmware(cfg);
    fw.boot(&mut board).expect("boot");
    let mut at_first_window = None;
    for tick in 0..(9 * EPISODE_LEN) as u64 {
        fw.tick(&mut board);
        if tick == (6 * EPISODE_LEN) as u64 {
            // Episodes 4 and 5 ended: the first window set the best and took a snapshot.
            at_first_window = Some(fw.last_good().clone());
            assert_eq!(fw.counters().collapse_rollbacks, 0);
        }
    }
    let c = *fw.counters();
    assert_eq!(c.collapse_rollbacks, 1, "{c:?}");
    assert_eq!(at_first_window.as_ref(), Some(fw.last_good()));
}

#[test]
fn clearing_the_ring_on_fault_matches_params_mode() {
    let b = blob(8);
    for keep in [false, true] {
        let mut kept = None;
        let mut board = SimBoard::new(setup(Some(4)), &b, |e: &Event| {
            if let Event::FaultAnnounced { replay_kept, .. } = e {
                kept = Some(*replay_kept);
            }
        })
        .expect("board");
        let mut fw = firmware(FirmwareConfig {
            keep_replay_on_fault: keep,
            adapt: AdaptWhen::Never,
            ..fast_cfg()
        });
        fw.boot(&mut board).expect("boot");
        for _ in 0..5 * EPISODE_LEN {
            fw.tick(&mut board);
        }
        let expect = if keep { 4 } else { 0 };
        assert_eq!(kept, Some(expect));
        assert_eq!(fw.adapter().replay.len(), expect as usize);
    }
}

#[test]
fn board_trait_is_object_safe_enough_for_a_log_closure() {
    // The firmware only needs `Board` generically; this checks the sim board's clock jumps.
    let b = blob(9);
    let mut board = SimBoard::new(setup(None), &b, |_: &Event| {}).expect("board");
    board.wait_until(40_000);
    assert_eq!(board.now_us(), 40_000);
    board.wait_until(10);
    assert_eq!(board.now_us(), 40_000);
}

/// A second `boot` of the same firmware starts afresh, as after a reset: on a new board with
/// the same episodes it adapts exactly as the first run did (the QEMU run boots one static
/// firmware twice, frozen then adapting).
#[test]
fn a_second_boot_starts_afresh() {
    let b = blob(4);
    let once = run_adapting(fast_cfg(), &b, |_, _| {});
    let mut fw = firmware(FirmwareConfig {
        adapt: crate::AdaptWhen::Never,
        ..fast_cfg()
    });
    let mut board = SimBoard::new(setup(Some(4)), &b, |_: &Event| {}).expect("board");
    fw.boot(&mut board).expect("boot");
    for _ in 0..(7 * EPISODE_LEN) {
        fw.tick(&mut board);
    }
    assert_eq!(fw.counters().updates, 0, "frozen");
    fw.set_config(fast_cfg());
    let mut board = SimBoard::new(setup(Some(4)), &b, |_: &Event| {}).expect("board");
    fw.boot(&mut board).expect("boot");
    for _ in 0..(7 * EPISODE_LEN) {
        fw.tick(&mut board);
    }
    assert_eq!(fw.counters(), once.counters());
    assert_eq!(fw.adapter().flow, once.adapter().flow);
}

/// `run_episodes` hands over every episode the board finished, in order, with the counters
/// after it; the open-loop player sees the same episodes (zero action through the firmware's
/// safe mode and through `run_open_loop` score the same).
#[test]
fn run_episodes_and_open_loop_see_the_same_episodes() {
    use crate::sim::{RunError, run_episodes};
    let b = blob(7);
    let s = setup(Some(2));
    let mut board = SimBoard::new(s, &b, |_: &Event| {}).expect("board");
    let mut fw = firmware(FirmwareConfig {
        adapt: AdaptWhen::Never,
        ..fast_cfg()
    });
    let mut seen = Vec::new();
    run_episodes(&mut fw, &mut board, 4, |e, c| seen.push((e, c.ticks))).expect("run");
    assert_eq!(
        seen.iter().map(|(e, _)| e.index).collect::<Vec<_>>(),
        [0, 1, 2, 3]
    );
    assert_eq!(
        seen.iter().map(|(e, _)| e.faulted).collect::<Vec<_>>(),
        [false, false, true, true]
    );
    assert!(
        seen.windows(2).all(|w| w[0].1 < w[1].1),
        "counters after each episode"
    );

    // A corrupt blob: the run stops with the firmware's reason, no episode is reported.
    let mut bad = b.clone();
    bad[10] ^= 0xFF;
    let mut board = SimBoard::new(s, &bad, |_: &Event| {}).expect("board");
    let mut fw = firmware(fast_cfg());
    let mut n = 0;
    let r = run_episodes(&mut fw, &mut board, 3, |_, _| n += 1);
    assert!(
        matches!(r, Err(RunError::Safe(SafeReason::Blob(_)))),
        "{r:?}"
    );
    assert_eq!(n, 0);

    // Zero action open loop = the env stepped with zeros on the same reset draws.
    let mut board = SimBoard::new(s, &b, |_: &Event| {}).expect("board");
    let mut zero = Vec::new();
    board.run_open_loop(3, |_| MotorCommand::ZERO, |e| zero.push(e));
    let mut env = faultflow_core::ReacherEnv::<f32>::new(Default::default(), s.seed).expect("env");
    for (i, e) in zero.iter().enumerate() {
        if i == 2 {
            env.inject(s.fault).expect("inject");
        }
        let mut ret = 0.0f32;
        for _ in 0..EPISODE_LEN {
            let o = env.step([0.0, 0.0]).expect("step");
            ret += o.reward_dist + o.reward_ctrl;
        }
        env.reset();
        assert_eq!(e.index, i as u32);
        assert_eq!(e.dense_return, ret, "episode {i}");
        assert_eq!(e.faulted, i >= 2);
    }
}
