//! Unit tests of the fault state machine, the guard and safe mode, driven through their
//! smallest entry points (`identify`, `poll_fault`, `judge_residual`, `plan`, `select`,
//! `guard_return`) where the code allows, else through a few ticks on the simulated board.
//! Whole-run behaviour lives in `crate::tests*`.

use super::*;
use crate::blob::{BlobError, SHIPPED};
use crate::sensor::{Rejection, SensorFrame};
use crate::sim::{SimBoard, SimSetup, run_episodes};
use crate::tests::{factory_flow, firmware, setup};
use core::cell::RefCell;
use faultflow_core::BundleError;
use std::boxed::Box;
use std::vec::Vec;

/// Collects every command written and counts the sensor reads, around any board: what the
/// motors really got, not only what `tick` reports.
struct Writes<B> {
    inner: B,
    cmds: Vec<MotorCommand>,
    reads: u32,
}

impl<B> Writes<B> {
    fn new(inner: B) -> Self {
        Self {
            inner,
            cmds: Vec::new(),
            reads: 0,
        }
    }
}

impl<B: Board> Board for Writes<B> {
    fn read_sensors(&mut self) -> Result<SensorFrame, Rejection> {
        self.reads += 1;
        self.inner.read_sensors()
    }
    fn write_motors(&mut self, cmd: MotorCommand) {
        self.cmds.push(cmd);
        self.inner.write_motors(cmd);
    }
    fn now_us(&self) -> u64 {
        self.inner.now_us()
    }
    fn wait_until(&mut self, deadline_us: u64) {
        self.inner.wait_until(deadline_us);
    }
    fn model_blob(&self) -> &[u8] {
        self.inner.model_blob()
    }
    fn fault_announced(&self) -> bool {
        self.inner.fault_announced()
    }
    fn new_episode(&mut self) {
        self.inner.new_episode();
    }
    fn log(&mut self, event: &Event) {
        self.inner.log(event);
    }
}

/// A simulated board logging into `log` (a `RefCell`, so the test reads it while the board
/// lives).
fn board<'a>(
    s: SimSetup,
    blob: &'a [u8],
    log: &'a RefCell<Vec<Event>>,
) -> Writes<SimBoard<'a, impl FnMut(&Event) + 'a>> {
    Writes::new(SimBoard::new(s, blob, |e: &Event| log.borrow_mut().push(*e)).expect("board"))
}

/// The healthy arm, never faulted, never announcing.
fn healthy() -> SimSetup {
    setup(None)
}

/// A board whose fault input is high from boot on (fault at episode 0, tick 0).
fn announcing() -> SimSetup {
    setup(Some(0))
}

fn count(log: &RefCell<Vec<Event>>, f: impl Fn(&Event) -> bool) -> usize {
    log.borrow().iter().filter(|e| f(e)).count()
}

/// The arm at rest at `q` (the healthy geometry's fingertip).
fn at_rest(q: [f32; 2]) -> Reading {
    let (l0, l1) = (0.1f32, 0.11f32);
    let (s0, c0) = faultflow_core::Real::sin_cos(q[0]);
    let (s01, c01) = faultflow_core::Real::sin_cos(q[0] + q[1]);
    Reading {
        q,
        v: [0.0; 2],
        tip: [l0 * c0 + l1 * c01, l0 * s0 + l1 * s01],
    }
}

/// Closes one transition in which the arm, at rest under zero torque, starts moving (a
/// drive that runs away by itself): what the healthy model cannot explain.
fn runaway_transition<B: Board>(fw: &mut Firmware, b: &mut B) {
    let rest = at_rest([0.3, 0.4]);
    let moving = Reading {
        v: [1.0, -1.0],
        ..rest
    };
    fw.last_reading = Some((rest, [0.0, 0.0]));
    fw.identify(b, &moving);
}

fn report(index: u32, residual: f32) -> EpisodeReport {
    EpisodeReport {
        index,
        dense_return: -5.0,
        final_distance: 0.05,
        updates: 0,
        rollbacks: 0,
        after_fault: true,
        residual,
    }
}

// --- The fault state machine ---------------------------------------------------------------

#[test]
fn a_healthy_run_never_latches_a_fault() {
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    let mut fw = firmware(FirmwareConfig::DEFAULT);
    run_episodes(&mut fw, &mut b.inner, 3, |_, _| {}).expect("runs");
    assert!(!fw.fault_latched);
    assert_eq!(fw.first_detection(), None);
    assert_eq!(fw.mode(), Mode::Control);
    let id = fw.identifier().expect("detect is on");
    assert_eq!(id.counters().alarms, 0);
    // Every reading after an episode's first closed a transition the identifier judged.
    assert_eq!(id.counters().transitions, 3 * EPISODE_LEN as u32);
    let latching = |e: &Event| {
        matches!(
            e,
            Event::FaultDetected { .. }
                | Event::FaultAnnounced { .. }
                | Event::FineTuneStarted { .. }
        )
    };
    assert_eq!(count(&log, latching), 0, "{:?}", log.borrow());
    let episodes: Vec<EpisodeReport> = log
        .borrow()
        .iter()
        .filter_map(|e| match e {
            Event::Episode(r) => Some(*r),
            _ => None,
        })
        .collect();
    assert_eq!(episodes.len(), 3);
    // The healthy arm is explained to well under the fallback's threshold.
    assert!(
        episodes.iter().all(|r| !r.after_fault && r.residual < 1.0),
        "{episodes:?}"
    );
    assert_eq!(
        (fw.counters().fallback_episode, fw.counters().updates),
        (0, 0)
    );
}

/// Two transitions nobody's model explains alarm the change detector (its cap makes one
/// alone unable to); the alarm latches the fault, with or without the fault input, and what
/// the latch starts depends on `adapt`.
#[test]
fn an_unannounced_fault_is_detected_and_latched() {
    for (adapt, mode) in [
        (AdaptWhen::Unexplained, Mode::Control),
        (AdaptWhen::AfterFault, Mode::Adapting),
        (AdaptWhen::Never, Mode::Control),
    ] {
        let log = RefCell::new(Vec::new());
        let mut b = board(healthy(), SHIPPED, &log);
        let mut fw = firmware(FirmwareConfig {
            adapt,
            ..FirmwareConfig::DEFAULT
        });
        fw.boot(&mut b).expect("boot");
        runaway_transition(&mut fw, &mut b);
        assert!(!fw.fault_latched, "{adapt:?}: one outlier latched");
        assert_eq!(count(&log, |e| matches!(e, Event::FaultDetected { .. })), 0);
        runaway_transition(&mut fw, &mut b);
        assert!(fw.fault_latched, "{adapt:?}");
        assert_eq!(fw.mode(), mode, "{adapt:?}");
        assert_eq!(fw.first_detection(), Some((0, 0)));
        assert_eq!(fw.identifier().expect("detect").counters().alarms, 1);
        assert_eq!(
            log.borrow().last(),
            Some(&Event::FaultDetected {
                episode: 0,
                tick: 0,
                count: 1
            })
        );
        // Detected, not announced.
        assert_eq!(
            count(&log, |e| matches!(e, Event::FaultAnnounced { .. })),
            0
        );
        // The latch snapshotted the acting network as last-good.
        assert_eq!(fw.last_good(), &fw.adapter().flow);
        // Each unexplained transition counts into the episode's residual at the cap.
        let cap = fw.cfg.identify.detect.cap;
        assert_eq!(fw.residual, (2.0 * cap, 2));
    }
}

/// A second alarm after the latch is logged but does not latch again: the fallback's count
/// of unexplained episodes survives re-identification.
#[test]
fn a_later_alarm_does_not_latch_again() {
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    let mut fw = firmware(FirmwareConfig::DEFAULT);
    fw.boot(&mut b).expect("boot");
    for _ in 0..2 {
        runaway_transition(&mut fw, &mut b);
    }
    assert!(fw.fault_latched);
    fw.unexplained = 3;
    let refractory = fw.cfg.identify.detect.refractory;
    for _ in 0..refractory + 2 {
        runaway_transition(&mut fw, &mut b);
    }
    assert_eq!(fw.identifier().expect("detect").counters().alarms, 2);
    assert_eq!(
        log.borrow().last(),
        Some(&Event::FaultDetected {
            episode: 0,
            tick: 0,
            count: 2
        })
    );
    assert_eq!(fw.unexplained, 3, "a re-alarm reset the fallback's count");
    assert_eq!(fw.first_detection(), Some((0, 0)));
    assert_eq!(fw.mode(), Mode::Control);
}

/// The fault input is a hint: its rising edge latches at the next poll (the first tick), with
/// detection off too, and is logged once.
#[test]
fn an_announced_fault_latches_at_once() {
    for detect in [true, false] {
        let log = RefCell::new(Vec::new());
        let mut b = board(announcing(), SHIPPED, &log);
        let mut fw = firmware(FirmwareConfig {
            detect,
            plan: detect.then_some(faultflow_core::plan::PlanConfig::DEFAULT),
            adapt: AdaptWhen::AfterFault,
            ..FirmwareConfig::DEFAULT
        });
        fw.boot(&mut b).expect("boot");
        assert!(!fw.fault_latched, "latched before any tick");
        fw.tick(&mut b);
        assert!(fw.fault_latched, "detect {detect}");
        assert_eq!(fw.mode(), Mode::Adapting);
        let announced = |e: &Event| matches!(e, Event::FaultAnnounced { .. });
        assert!(log.borrow().contains(&Event::FaultAnnounced {
            episode: 0,
            replay_kept: 0
        }));
        // The input stays high; the latch holds and logs nothing more.
        fw.poll_fault(&mut b);
        for _ in 0..5 {
            fw.tick(&mut b);
        }
        assert_eq!(count(&log, announced), 1);
        assert_eq!(fw.first_detection(), None, "detect {detect}: an alarm too");
    }
}

/// Boots the defaults (fallback on) on the healthy board; `latch` latches a fault as a
/// detection would.
fn booted_for_fallback<B: Board>(cfg: FirmwareConfig, b: &mut B, latch: bool) -> Box<Firmware> {
    let mut fw = firmware(cfg);
    fw.boot(b).expect("boot");
    if latch {
        fw.latch_fault(b);
    }
    fw
}

/// The fallback's rule: after a fault, `episodes` episodes in a row at or above `residual`;
/// one explained episode starts the count again; it starts once.
#[test]
fn the_fallback_starts_only_after_enough_unexplained_episodes_in_a_row() {
    let fb = Fallback::DEFAULT;
    let (hi, lo) = (fb.residual, fb.residual - 0.01);
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    let started = |e: &Event| matches!(e, Event::FineTuneStarted { .. });

    // Before any fault nothing counts, however unexplained.
    let mut fw = booted_for_fallback(FirmwareConfig::DEFAULT, &mut b, false);
    for i in 0..2 * fb.episodes {
        fw.judge_residual(&mut b, &report(i, 2.0 * hi));
    }
    assert_eq!((fw.unexplained, fw.mode()), (0, Mode::Control));

    let mut fw = booted_for_fallback(FirmwareConfig::DEFAULT, &mut b, true);
    assert_eq!(fw.mode(), Mode::Control, "Unexplained adapts at the latch");
    let mut i = 0;
    let mut judge = |fw: &mut Firmware, b: &mut _, z: f32| {
        fw.judge_residual(b, &report(i, z));
        i += 1;
    };
    for _ in 1..fb.episodes {
        judge(&mut fw, &mut b, hi);
    }
    assert_eq!(fw.unexplained, fb.episodes - 1);
    // Just under the threshold is explained: the run is broken.
    judge(&mut fw, &mut b, lo);
    assert_eq!(fw.unexplained, 0);
    for _ in 1..fb.episodes {
        judge(&mut fw, &mut b, hi);
    }
    assert_eq!((fw.mode(), count(&log, started)), (Mode::Control, 0));
    // Exactly at the threshold counts (≥).
    judge(&mut fw, &mut b, hi);
    let last = 2 * fb.episodes - 1;
    assert_eq!(fw.mode(), Mode::Adapting);
    assert_eq!(fw.counters().fallback_episode, last + 1);
    assert_eq!(
        log.borrow().last(),
        Some(&Event::FineTuneStarted {
            episode: last,
            residual: hi
        })
    );
    // Started: later episodes change nothing.
    for _ in 0..fb.episodes {
        judge(&mut fw, &mut b, 2.0 * hi);
    }
    assert_eq!(count(&log, started), 1);
    assert_eq!(fw.counters().fallback_episode, last + 1);
}

/// Only `Unexplained` has a fallback: `AfterFault` adapts from the latch, `Never` never.
#[test]
fn after_fault_and_never_ignore_the_residual() {
    for (adapt, mode) in [
        (AdaptWhen::AfterFault, Mode::Adapting),
        (AdaptWhen::Never, Mode::Control),
    ] {
        let log = RefCell::new(Vec::new());
        let mut b = board(healthy(), SHIPPED, &log);
        let cfg = FirmwareConfig {
            adapt,
            ..FirmwareConfig::DEFAULT
        };
        let mut fw = booted_for_fallback(cfg, &mut b, false);
        assert_eq!(fw.mode(), Mode::Control, "{adapt:?} before the fault");
        fw.latch_fault(&mut b);
        assert_eq!(fw.mode(), mode, "{adapt:?} at the fault");
        for i in 0..3 * Fallback::DEFAULT.episodes {
            fw.judge_residual(&mut b, &report(i, 20.0));
        }
        assert_eq!(fw.mode(), mode, "{adapt:?}");
        assert_eq!(fw.counters().fallback_episode, 0);
        assert_eq!(fw.unexplained, 0);
        assert_eq!(
            count(&log, |e| matches!(e, Event::FineTuneStarted { .. })),
            0
        );
    }
}

/// `PlanWhen::AfterFault` plans from the latch on; the fallback's start stops planning (the
/// model that does not explain the arm is not planned on).
#[test]
fn planning_starts_at_the_fault_and_stops_at_the_fallback() {
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    let cfg = FirmwareConfig {
        plan_when: PlanWhen::AfterFault,
        ..FirmwareConfig::DEFAULT
    };
    let mut fw = booted_for_fallback(cfg, &mut b, false);
    let r = at_rest([0.3, 0.4]);
    fw.target = [0.1, 0.1];
    let proposal = [0.25, -0.5];
    assert_eq!(fw.plan(&r, proposal), proposal, "planned before the fault");
    assert_eq!(fw.counters().planned_ticks, 0);

    fw.latch_fault(&mut b);
    let planned = fw.plan(&r, proposal);
    assert_eq!(fw.counters().planned_ticks, 1);
    assert!(planned.iter().all(|x| x.is_finite() && x.abs() <= 1.0));

    for i in 0..Fallback::DEFAULT.episodes {
        fw.judge_residual(&mut b, &report(i, 20.0));
    }
    assert_eq!(fw.mode(), Mode::Adapting);
    assert_eq!(
        fw.plan(&r, proposal),
        proposal,
        "planned after the fallback"
    );
    assert_eq!(fw.counters().planned_ticks, 1);
    assert_eq!(fw.counters().plan_failures, 0);
}
