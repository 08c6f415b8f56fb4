//! The firmware under sensor, clock and actuator faults ([`FaultInjector`] around the
//! simulated board, the shipped blob): for each fault, the behaviour it must show.
//! The table in `firmware-sim/README.md` lists them with these tests' names.

use crate::event::Event;
use crate::fault_injector::{FaultInjector, InjectedFaults, Late, Spikes, Window};
use crate::firmware::{Firmware, FirmwareConfig};
use crate::sensor::Rejection;
use crate::sim::{SimBoard, SimSetup};
use crate::status::{Counters, Mode, SafeReason};
use faultflow_core::FaultSpec;
use faultflow_core::device::EPISODE_LEN;
use std::boxed::Box;
use std::vec::Vec;

const SHIPPED: &[u8] = include_bytes!("../../blobs/reacher-h56-log.ffpb");

struct Outcome {
    returns: Vec<f32>,
    counters: Counters,
    mode: Mode,
    already_due: u64,
    longest_wait_us: u64,
    /// Sensor readings the board served (one per tick, one more at each episode's end).
    reads: u64,
}

/// Runs the shipped blob for `episodes` episodes (or until safe mode) with `faults` injected;
/// `fault` is announced (and injected into the plant) at `fault_at`.
fn run(
    faults: InjectedFaults,
    fault: &str,
    fault_at: Option<u32>,
    episodes: u32,
    cfg: FirmwareConfig,
) -> Outcome {
    let setup = SimSetup {
        seed: 11,
        fault: FaultSpec::parse(fault).expect("spec"),
        fault_at_episode: fault_at,
        nan_at_tick: None,
        drive_lag: 0,
        fault_at_tick: 0,
        announce: true,
    };
    let board = SimBoard::new(setup, SHIPPED, |_: &Event| {}).expect("board");
    let mut board = FaultInjector::new(board, faults);
    let mut fw = Box::new(Firmware::new(cfg));
    fw.boot(&mut board).expect("boot");
    let mut returns = Vec::new();
    let max_ticks = u64::from(episodes) * (EPISODE_LEN as u64 + 1) * 2;
    for _ in 0..max_ticks {
        let r = fw.tick(&mut board);
        if r.episode.is_some()
            && let Some(e) = board.inner_mut().take_finished()
        {
            returns.push(e.dense_return);
        }
        if returns.len() as u32 >= episodes || matches!(fw.mode(), Mode::Safe(_)) {
            break;
        }
    }
    Outcome {
        returns,
        counters: *fw.counters(),
        mode: fw.mode(),
        already_due: board.already_due(),
        longest_wait_us: board.longest_wait_us(),
        reads: board.reads(),
    }
}

fn healthy(faults: InjectedFaults, episodes: u32) -> Outcome {
    run(faults, "normal", None, episodes, FirmwareConfig::DEFAULT)
}

fn mean(xs: &[f32]) -> f32 {
    xs.iter().sum::<f32>() / xs.len() as f32
}

#[test]
fn a_briefly_stuck_sensor_is_rejected_then_control_resumes() {
    let clean = healthy(InjectedFaults::default(), 8);
    assert_eq!(clean.counters.rejected_readings, 0, "no false alarms");
    assert_eq!(clean.counters.jump_readings, 0);
    let faults = InjectedFaults {
        stuck: Some(Window { from: 210, len: 12 }),
        ..InjectedFaults::default()
    };
    let o = healthy(faults, 8);
    assert_eq!(o.mode, Mode::Control);
    assert_eq!(o.returns.len(), 8);
    // The first two frozen readings look like a slow arm; the rest are caught.
    assert!(o.counters.stuck_readings >= 9, "{:?}", o.counters);
    assert_eq!(o.counters.rejected_readings, o.counters.stuck_readings);
    // Episodes without the fault are untouched.
    assert_eq!(o.returns[..4], clean.returns[..4]);
}

#[test]
fn a_sensor_stuck_for_good_puts_the_firmware_in_safe_mode() {
    let faults = InjectedFaults {
        stuck: Some(Window {
            from: 120,
            len: 10_000,
        }),
        ..InjectedFaults::default()
    };
    let o = healthy(faults, 8);
    assert_eq!(o.mode, Mode::Safe(SafeReason::Sensors(Rejection::Stuck)));
    // Safe mode needs max_rejections in a row. A repeat counts only while driven, and the
    // planner holds an arm that reads as resting at its target with commands below the
    // driven threshold, so an episode boundary (which clears the history) may come first:
    // more stuck readings in all than the run of them that ends it.
    let need = FirmwareConfig::DEFAULT.max_rejections;
    assert!(o.counters.stuck_readings >= need, "{:?}", o.counters);
    assert!(o.counters.stuck_readings <= 2 * need, "{:?}", o.counters);
}

#[test]
fn angle_spikes_are_rejected_and_counted_and_control_goes_on() {
    let faults = InjectedFaults {
        spikes: Some(Spikes { every: 7, by: 1.0 }),
        ..InjectedFaults::default()
    };
    let o = healthy(faults, 10);
    assert_eq!(o.mode, Mode::Control);
    assert_eq!(o.returns.len(), 10);
    let spikes = (o.reads / 7) as u32;
    // A spike on an episode's first reading has nothing to be judged by (accepted), and the
    // true reading after it then is the jump: either way, one rejection per spike.
    assert!(
        o.counters.jump_readings + 2 >= spikes && o.counters.jump_readings <= spikes + 2,
        "{} jumps for {spikes} spikes",
        o.counters.jump_readings
    );
    assert!(o.returns.iter().all(|r| r.is_finite()));
}

#[test]
fn dropped_readings_are_counted_and_control_goes_on() {
    let faults = InjectedFaults {
        drop_every: Some(5),
        ..InjectedFaults::default()
    };
    let clean = healthy(InjectedFaults::default(), 10);
    let o = healthy(faults, 10);
    assert_eq!(o.mode, Mode::Control);
    assert_eq!(o.counters.rejected_readings, (o.reads / 5) as u32);
    // One tick in five without torque costs some return, not the task.
    assert!(mean(&o.returns) > mean(&clean.returns) - 3.0);
}

#[test]
fn late_wakeups_keep_the_schedule_and_long_ones_resync() {
    let short = InjectedFaults {
        late: Some(Late {
            every: 10,
            by_us: 5_000,
        }),
        ..InjectedFaults::default()
    };
    let o = healthy(short, 4);
    assert_eq!(o.mode, Mode::Control);
    assert_eq!(o.counters.clock_resyncs, 0);
    let long = InjectedFaults {
        late: Some(Late {
            every: 50,
            by_us: 70_000,
        }),
        ..InjectedFaults::default()
    };
    let o = healthy(long, 4);
    assert_eq!(o.mode, Mode::Control);
    assert!(o.counters.clock_resyncs >= 3, "{:?}", o.counters);
    // No burst of catch-up ticks after a late wake-up.
    assert!(o.already_due <= u64::from(o.counters.clock_resyncs));
}

#[test]
fn a_clock_that_jumps_resyncs_without_a_burst_or_a_long_sleep() {
    for by in [1_000_000i64, -1_000_000] {
        let faults = InjectedFaults {
            clock_jump: Some((300, by)),
            ..InjectedFaults::default()
        };
        let o = healthy(faults, 8);
        assert_eq!(o.mode, Mode::Control, "{by}");
        assert_eq!(o.counters.clock_resyncs, 1, "{by}");
        // Forward: without the resync, 50 ticks would run back to back.
        assert!(o.already_due <= 1, "{by}: {} ticks ran late", o.already_due);
        // Backward: without it, the firmware would sleep a second holding its command.
        let tick = u64::from(FirmwareConfig::DEFAULT.tick_us);
        assert!(o.longest_wait_us <= tick, "{by}: {} us", o.longest_wait_us);
    }
}

#[test]
fn an_intermittent_fault_is_rejected_only_while_present() {
    let faults = InjectedFaults {
        drop_every: Some(2),
        intermittent: Some((20, 80)),
        ..InjectedFaults::default()
    };
    let o = healthy(faults, 10);
    assert_eq!(o.mode, Mode::Control);
    // Readings 0–19 of every 100 are faulty, every second of those dropped; the rest pass.
    let expected = (0..o.reads)
        .filter(|i| i % 100 < 20 && (i + 1) % 2 == 0)
        .count() as u32;
    assert_eq!(o.counters.rejected_readings, expected, "{:?}", o.counters);
}

#[test]
fn a_motor_wired_backwards_adapting_never_ends_worse_than_frozen() {
    // The physical fault (joint 0's torque reversed), announced at episode 5; adapting and
    // frozen firmware on the same episodes.
    let fault = "gear[0]=-200";
    let episodes = 45;
    let frozen_cfg = FirmwareConfig::FROZEN;
    let frozen = run(
        InjectedFaults::default(),
        fault,
        Some(5),
        episodes,
        frozen_cfg,
    );
    let adapted = run(
        InjectedFaults::default(),
        fault,
        Some(5),
        episodes,
        crate::tests::STUDY,
    );
    assert_eq!(adapted.mode, Mode::Adapting);
    assert!(adapted.counters.updates > 0);
    let tail = |o: &Outcome| mean(&o.returns[episodes as usize - 20..]);
    let (a, f) = (tail(&adapted), tail(&frozen));
    std::eprintln!(
        "reversed motor: healthy {:.2}, last 20 frozen {f:.2}, adapted {a:.2}, {} updates, {} rollbacks",
        mean(&frozen.returns[..5]),
        adapted.counters.updates,
        adapted.counters.rollbacks
    );
    // The guard's job: adapting may fail to win anything back, but must not lose more than
    // episode noise (the relative guard is off by default; the floor catches collapse).
    assert!(a >= f - 1.0, "adapted {a} frozen {f}");
    // The fault hurts: the frozen policy does much worse than healthy.
    assert!(f < mean(&frozen.returns[..5]) - 3.0, "frozen {f}");
}
