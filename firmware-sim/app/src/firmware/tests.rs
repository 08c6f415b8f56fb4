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

// --- The guard -----------------------------------------------------------------------------

/// Everything written since command `from` was zero torque.
fn all_zero<B>(b: &Writes<B>, from: usize) -> bool {
    b.cmds[from..].iter().all(|c| *c == MotorCommand::ZERO)
}

/// A flow network gone NaN while controlling: the selection rolls back to last-good and acts
/// on it in the same tick.
#[test]
fn a_nan_network_is_rolled_back_and_the_tick_still_acts() {
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    let mut fw = firmware(FirmwareConfig::DEFAULT);
    fw.boot(&mut b).expect("boot");
    fw.tick(&mut b);
    fw.adapter_mut().flow.fill(f32::NAN);
    let cmd = fw.tick(&mut b).command;
    let c = *fw.counters();
    assert_eq!((c.rollbacks, c.failed_selections), (1, 0), "{c:?}");
    assert!(log.borrow().contains(&Event::RolledBack {
        cause: RollbackCause::NonFiniteWeights,
        count: 1
    }));
    assert_eq!(&fw.adapter().flow, &factory_flow(SHIPPED));
    assert!(cmd.0.iter().all(|x| x.is_finite()) && cmd != MotorCommand::ZERO);
    assert_eq!(b.cmds.last(), Some(&cmd));
    assert_eq!(fw.mode(), Mode::Control);
}

/// While adapting the firmware acts with the average in last-good; when that one is broken
/// the factory weights come back from the blob into both copies.
#[test]
fn a_nan_acting_average_is_replaced_by_the_factory_weights() {
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    // Always: adapting from boot (the ring is empty, so no step runs in these ticks).
    let mut fw = firmware(FirmwareConfig {
        adapt: AdaptWhen::Always,
        ..FirmwareConfig::DEFAULT
    });
    fw.boot(&mut b).expect("boot");
    assert!(fw.averaging());
    fw.last_good.fill(f32::NAN);
    // The fine-tuned weights differ from the factory's: the reload must overwrite them too.
    fw.adapter_mut().flow.set(0, 0.5);
    let cmd = fw.tick(&mut b).command;
    let factory = factory_flow(SHIPPED);
    assert_eq!(fw.last_good(), &factory);
    assert_eq!(&fw.adapter().flow, &factory);
    let c = *fw.counters();
    assert_eq!(
        (c.rollbacks, c.failed_selections, c.updates),
        (1, 0, 0),
        "{c:?}"
    );
    assert!(cmd.0.iter().all(|x| x.is_finite()) && cmd != MotorCommand::ZERO);
    assert_eq!(fw.mode(), Mode::Adapting);
}

/// Nothing finite to roll back to: safe mode, zero torque from that tick on.
#[test]
fn a_nan_network_without_a_good_copy_enters_safe_mode() {
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    let mut fw = firmware(FirmwareConfig::DEFAULT);
    fw.boot(&mut b).expect("boot");
    // A command went out before: safe mode must not hold it.
    assert_ne!(fw.tick(&mut b).command, MotorCommand::ZERO);
    fw.adapter_mut().flow.fill(f32::NAN);
    fw.last_good.fill(f32::NAN);
    let from = b.cmds.len();
    assert_eq!(fw.tick(&mut b).command, MotorCommand::ZERO);
    assert_eq!(fw.mode(), Mode::Safe(SafeReason::Policy));
    assert!(log.borrow().contains(&Event::SafeMode(SafeReason::Policy)));
    let c = *fw.counters();
    assert_eq!((c.rollbacks, c.failed_selections), (1, 1), "{c:?}");
    // That tick wrote once, zero torque.
    assert_eq!(b.cmds.len() - from, 1);
    assert!(all_zero(&b, from));
    ticks_stay_safe(&mut fw, &mut b, SafeReason::Policy);
}

/// The return guard: a NaN episode return counts as a collapse (a NaN compares false with
/// the floor, so it must be caught explicitly) and restores last-good.
#[test]
fn a_nan_return_rolls_back_as_a_collapse() {
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    let mut fw = firmware(FirmwareConfig {
        guard_window: 1,
        act_average: 0.0,
        ..FirmwareConfig::DEFAULT
    });
    fw.boot(&mut b).expect("boot");
    fw.guard_return(&mut b, -5.0);
    assert_eq!(fw.counters().rollbacks, 0);
    // Fine-tuning moved the weights; the collapse must put last-good back.
    fw.adapter_mut().flow.set(0, 0.5);
    fw.guard_return(&mut b, f32::NAN);
    let c = *fw.counters();
    assert_eq!((c.rollbacks, c.collapse_rollbacks), (1, 1), "{c:?}");
    assert_eq!(
        log.borrow().last(),
        Some(&Event::RolledBack {
            cause: RollbackCause::ReturnCollapse,
            count: 1
        })
    );
    assert_eq!(&fw.adapter().flow, fw.last_good());
    assert_eq!(&fw.adapter().flow, &factory_flow(SHIPPED));
}

/// A NaN reading is refused before the identifier and the policy see it: the identifier
/// judges two transitions fewer (the one into it and the one out of it), the policy never
/// fails on it, the tick sends zero torque.
#[test]
fn a_nan_reading_reaches_neither_the_identifier_nor_the_policy() {
    let run = |nan_at_tick| {
        let log = RefCell::new(Vec::new());
        let s = SimSetup {
            nan_at_tick,
            ..healthy()
        };
        let mut b = board(s, SHIPPED, &log);
        let mut fw = firmware(FirmwareConfig::DEFAULT);
        fw.boot(&mut b).expect("boot");
        let cmds: Vec<_> = (0..20).map(|_| fw.tick(&mut b).command).collect();
        let id = *fw.identifier().expect("detect").counters();
        (cmds, id, *fw.counters(), b.cmds)
    };
    let (_, clean, _, _) = run(None);
    let (cmds, id, c, written) = run(Some(7));
    assert_eq!(id.transitions + 2, clean.transitions);
    assert_eq!((id.failures, id.alarms), (0, 0));
    assert_eq!((c.rejected_readings, c.non_finite_readings), (1, 1));
    assert_eq!((c.failed_selections, c.rollbacks), (0, 0), "{c:?}");
    assert_eq!(cmds[7], MotorCommand::ZERO);
    assert_eq!(written[7], MotorCommand::ZERO);
    assert!(cmds[6] != MotorCommand::ZERO && cmds[8] != MotorCommand::ZERO);
}

/// A reading that passes the sensor bounds but whose normalised observation is not finite
/// (an extreme `obs_norm`) is refused the same way (zero torque, counted as unavailable, not
/// fed to the identifier or the policy), and `max_rejections` of them in a row are safe mode
/// like any other run of bad readings (the run used to be reset by the raw frame passing its
/// checks, so the arm sat at zero torque every tick with the mode saying `Control`).
#[test]
fn a_non_finite_observation_is_refused_every_tick() {
    let log = RefCell::new(Vec::new());
    let mut b = board(healthy(), SHIPPED, &log);
    let max = 3;
    let mut fw = firmware(FirmwareConfig {
        max_rejections: max,
        ..FirmwareConfig::DEFAULT
    });
    fw.boot(&mut b).expect("boot");
    fw.tick(&mut b);
    let transitions = fw.identifier().expect("detect").counters().transitions;
    let norm = fw.obs_norm;
    fw.obs_norm.mean = [-3.0e38; STATE];
    fw.obs_norm.scale = [10.0; STATE];
    let from = b.cmds.len();
    let n = 3 * max;
    for _ in 0..n {
        assert_eq!(fw.tick(&mut b).command, MotorCommand::ZERO);
    }
    // One write a tick, the safe-mode tick's included.
    assert_eq!(b.cmds.len() - from, n as usize);
    assert!(all_zero(&b, from));
    let c = *fw.counters();
    // Safe mode after `max`: no reading after it.
    assert_eq!(
        (c.rejected_readings, c.non_finite_readings),
        (max, 0),
        "{c:?}"
    );
    assert_eq!((c.failed_selections, c.rollbacks), (0, 0), "{c:?}");
    assert_eq!(
        fw.identifier().expect("detect").counters().transitions,
        transitions
    );
    assert_eq!(
        count(&log, |e| *e
            == Event::SensorRejected(Rejection::Unavailable)),
        max as usize
    );
    assert_eq!(
        fw.mode(),
        Mode::Safe(SafeReason::Sensors(Rejection::Unavailable))
    );
    // Safe mode holds until a boot, however sane the normalisation is again.
    fw.obs_norm = norm;
    assert_eq!(fw.tick(&mut b).command, MotorCommand::ZERO);
    assert!(matches!(fw.mode(), Mode::Safe(_)));
}

// --- Safe mode -----------------------------------------------------------------------------

/// Checks the ticks after safe mode was entered: zero torque written exactly once a tick, no
/// sensor read, no fault polled, nothing counted but the tick, the schedule kept.
fn ticks_stay_safe<B: Board>(fw: &mut Firmware, b: &mut Writes<B>, why: SafeReason) {
    let before = *fw.counters();
    let (writes, reads, t0) = (b.cmds.len(), b.reads, b.now_us());
    // Poisoned weights change nothing here: safe mode does not touch them.
    fw.adapter_mut().flow.fill(f32::NAN);
    let n = 2 * EPISODE_LEN + 1;
    for _ in 0..n {
        let r = fw.tick(b);
        assert_eq!((r.command, r.episode), (MotorCommand::ZERO, None));
    }
    assert_eq!(fw.mode(), Mode::Safe(why));
    assert_eq!(b.cmds.len() - writes, n);
    assert!(all_zero(b, writes));
    assert_eq!(b.reads, reads, "safe mode read the sensors");
    assert!(!fw.fault_latched, "safe mode polled the fault input");
    let tick = u64::from(fw.cfg.tick_us);
    assert!(
        b.now_us() - t0 >= (n as u64 - 1) * tick,
        "safe mode stopped waiting"
    );
    let after = *fw.counters();
    assert_eq!(
        after,
        Counters {
            ticks: before.ticks + n as u64,
            ..before
        }
    );
}

/// A refused blob or configuration boots into safe mode with zero torque, and ticks stay
/// there (the board announces a fault all along: safe mode does not react to it).
#[test]
fn a_refused_blob_or_config_boots_into_safe_mode() {
    let mut flipped = SHIPPED.to_vec();
    flipped[SHIPPED.len() / 2] ^= 0x10;
    let bad_cfg = FirmwareConfig {
        tick_us: 0,
        ..FirmwareConfig::DEFAULT
    };
    let crc = |r: &SafeReason| {
        matches!(
            r,
            SafeReason::Blob(BlobError::Bundle(BundleError::CrcMismatch { .. }))
        )
    };
    type Check = fn(&SafeReason) -> bool;
    let cases: [(&[u8], FirmwareConfig, Check); 3] = [
        (&flipped, FirmwareConfig::DEFAULT, crc),
        (&[], FirmwareConfig::DEFAULT, |r| {
            *r == SafeReason::Blob(BlobError::Missing)
        }),
        (SHIPPED, bad_cfg, |r| {
            *r == SafeReason::Config("tick_us is 0")
        }),
    ];
    for (blob, cfg, expected) in cases {
        let log = RefCell::new(Vec::new());
        let mut b = board(announcing(), blob, &log);
        let mut fw = firmware(cfg);
        let why = fw.boot(&mut b).expect_err("refused input booted");
        assert!(expected(&why), "{why:?}");
        assert_eq!(fw.mode(), Mode::Safe(why));
        assert_eq!(b.cmds, [MotorCommand::ZERO], "boot must stop the motors");
        assert_eq!(*log.borrow(), [Event::SafeMode(why)]);
        ticks_stay_safe(&mut fw, &mut b, why);
        assert_eq!(log.borrow().len(), 1, "{:?}", log.borrow());
    }
}

/// Sensors that keep failing are safe mode; readings that come back do not leave it (safe
/// mode reads nothing), only a boot does.
#[test]
fn safe_mode_is_kept_until_a_boot() {
    use crate::fault_injector::{FaultInjector, InjectedFaults};
    let log = RefCell::new(Vec::new());
    let max = 3;
    // The first `max` readings are lost, every later one is fine.
    let faults = InjectedFaults {
        drop_every: Some(1),
        intermittent: Some((u64::from(max), u64::MAX / 2)),
        ..InjectedFaults::default()
    };
    let sim = SimBoard::new(healthy(), SHIPPED, |e: &Event| log.borrow_mut().push(*e));
    let mut b = Writes::new(FaultInjector::new(sim.expect("board"), faults));
    let mut fw = firmware(FirmwareConfig {
        max_rejections: max,
        ..FirmwareConfig::DEFAULT
    });
    fw.boot(&mut b).expect("boot");
    for _ in 0..max {
        assert_eq!(fw.tick(&mut b).command, MotorCommand::ZERO);
    }
    let why = SafeReason::Sensors(Rejection::Unavailable);
    assert_eq!(fw.mode(), Mode::Safe(why));
    assert_eq!(fw.counters().rejected_readings, max);
    // One write a tick (boot writes none when it succeeds), all zero.
    assert_eq!(b.cmds.len(), max as usize);
    assert!(all_zero(&b, 0));
    ticks_stay_safe(&mut fw, &mut b, why);
    assert_eq!(b.inner.reads(), u64::from(max));
    // A boot starts afresh and controls again.
    fw.boot(&mut b).expect("boot");
    assert_eq!(fw.mode(), Mode::Control);
    assert_eq!(fw.counters().rejected_readings, 0);
    assert_ne!(fw.tick(&mut b).command, MotorCommand::ZERO);
}

/// Before its first boot the firmware is off: zero torque, no reading, no panic.
#[test]
fn an_unbooted_firmware_writes_zero_torque() {
    let log = RefCell::new(Vec::new());
    let mut b = board(announcing(), SHIPPED, &log);
    let mut fw = firmware(FirmwareConfig::DEFAULT);
    for _ in 0..3 {
        assert_eq!(fw.tick(&mut b).command, MotorCommand::ZERO);
    }
    assert_eq!(fw.mode(), Mode::Off);
    assert_eq!((b.cmds.len(), b.reads), (3, 0));
    assert!(all_zero(&b, 0) && log.borrow().is_empty() && !fw.fault_latched);
}
