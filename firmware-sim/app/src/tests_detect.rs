//! The firmware notices a fault by itself: faults injected mid-episode and never announced
//! are detected by the identifier's change detector (and start the study's adaptation); the
//! healthy arm raises no alarm; fine-tuning as the fallback starts only on what the
//! identified model cannot explain.

use crate::board::Board;
use crate::event::Event;
use crate::firmware::{Firmware, FirmwareConfig};
use crate::sim::{SimBoard, SimSetup, run_episodes};
use crate::status::Mode;
use faultflow_core::FaultSpec;
use faultflow_core::device::EPISODE_LEN;
use std::boxed::Box;
use std::vec::Vec;

fn unannounced(spec: &str, seed: u64, at_tick: u32) -> SimSetup {
    SimSetup {
        seed,
        fault: FaultSpec::parse(spec).expect("spec"),
        fault_at_episode: Some(2),
        nan_at_tick: None,
        drive_lag: 0,
        fault_at_tick: at_tick,
        announce: false,
    }
}

/// Runs `episodes` episodes; the firmware's `FaultDetected` events as (episode, tick), the
/// mode at the end, and whether the board ever raised the fault input.
fn run(setup: SimSetup, cfg: FirmwareConfig, episodes: u32) -> (Vec<(u32, u32)>, Mode, bool) {
    let mut alarms = Vec::new();
    let mut fw = Box::new(Firmware::new(cfg));
    let mut board = SimBoard::new(setup, crate::blob::SHIPPED, |e: &Event| {
        if let Event::FaultDetected { episode, tick, .. } = e {
            alarms.push((*episode, *tick));
        }
    })
    .expect("board");
    run_episodes(&mut fw, &mut board, episodes, |_, _| {}).expect("runs");
    let announced = board.fault_announced();
    assert_eq!(fw.first_detection(), alarms.first().copied());
    (alarms, fw.mode(), announced)
}

#[test]
fn an_unannounced_fault_is_detected_mid_episode_and_starts_adaptation() {
    for (spec, at) in [("actuator", 17), ("damping@2", 30), ("structural@0.9", 5)] {
        let (alarms, mode, announced) = run(unannounced(spec, 4, at), crate::tests::STUDY, 4);
        assert!(!announced);
        let &(ep, tick) = alarms
            .first()
            .unwrap_or_else(|| panic!("{spec}: not detected"));
        // Detected in the fault's episode (2), within 50 ticks of the injection.
        let after = (ep as usize * EPISODE_LEN + tick as usize) - (2 * EPISODE_LEN + at as usize);
        assert!(
            ep >= 2 && after <= 50,
            "{spec}: detected at episode {ep} tick {tick}"
        );
        assert_eq!(mode, Mode::Adapting, "{spec}");
    }
}

#[test]
fn the_healthy_arm_raises_no_alarm_and_detection_can_be_off() {
    let healthy = SimSetup {
        fault_at_episode: None,
        ..unannounced("actuator", 7, 0)
    };
    let (alarms, mode, _) = run(healthy, FirmwareConfig::DEFAULT, 20);
    assert!(alarms.is_empty(), "{alarms:?}");
    assert_eq!(mode, Mode::Control);
    // Off: a fault nobody announces is not noticed.
    let off = FirmwareConfig {
        detect: false,
        plan: None,
        ..crate::tests::STUDY
    };
    let (alarms, mode, _) = run(unannounced("actuator", 4, 17), off, 4);
    assert!(alarms.is_empty());
    assert_eq!(mode, Mode::Control);
}

/// Runs `episodes` episodes with the defaults; the fallback's start events and the counters.
fn run_fallback(setup: SimSetup, episodes: u32) -> (Vec<(u32, f32)>, Vec<f32>, Firmware) {
    let mut started = Vec::new();
    let mut residuals = Vec::new();
    let mut fw = Firmware::new(FirmwareConfig::DEFAULT);
    let mut board = SimBoard::new(setup, crate::blob::SHIPPED, |e: &Event| match e {
        Event::FineTuneStarted { episode, residual } => started.push((*episode, *residual)),
        Event::Episode(r) => residuals.push(r.residual),
        _ => {}
    })
    .expect("board");
    run_episodes(&mut fw, &mut board, episodes, |_, _| {}).expect("runs");
    (started, residuals, fw)
}

/// The defaults on a fault the context expresses: detected, planned on, never fine-tuned (the
/// identified model explains the arm: its residual falls back under the threshold).
#[test]
fn an_explained_fault_never_starts_the_fine_tuning_fallback() {
    for (spec, at) in [("damping@2", 30), ("rom+damping+actuator+structural", 12)] {
        let (started, residuals, fw) = run_fallback(unannounced(spec, 4, at), 10);
        assert!(fw.first_detection().is_some(), "{spec}: not detected");
        assert!(started.is_empty(), "{spec}: {started:?}");
        assert_eq!(fw.mode(), Mode::Control, "{spec}");
        let c = fw.counters();
        assert_eq!((c.updates, c.fallback_episode), (0, 0), "{spec}");
        assert!(c.planned_ticks > 0);
        // Healthy episodes are explained to the noise (0 with exact readings).
        assert!(
            residuals[..2].iter().all(|z| *z < 1.0),
            "{spec}: {residuals:?}"
        );
    }
}

/// A drive that lags a tick: no context expresses it, the residual stays high, and after
/// five such episodes the firmware stops planning on the model and fine-tunes.
#[test]
fn a_lagging_drive_starts_the_fallback_and_stops_planning() {
    let setup = SimSetup {
        drive_lag: 1,
        ..unannounced("normal", 4, 20)
    };
    let (started, residuals, fw) = run_fallback(setup, 12);
    assert!(fw.first_detection().is_some(), "the lag was not noticed");
    // The lag comes at tick 20 of episode 2 (its residual is partly healthy): episodes 3..=7
    // are unexplained, the fallback starts after 7.
    assert!(residuals[..2].iter().all(|r| *r < 1.0), "{residuals:?}");
    assert!(residuals[3..8].iter().all(|r| *r >= 12.0), "{residuals:?}");
    assert_eq!(started.len(), 1, "{started:?}");
    let (ep, z) = started[0];
    assert_eq!(ep, 7, "{residuals:?}");
    assert!(z >= FirmwareConfig::DEFAULT.fallback.residual);
    let c = *fw.counters();
    assert_eq!(c.fallback_episode, 8);
    assert_eq!(fw.mode(), Mode::Adapting);
    assert!(c.updates > 0, "{c:?}");
    // Planned every tick until the fallback (the defaults plan always), never after.
    assert_eq!(c.planned_ticks, 8 * EPISODE_LEN as u32, "{c:?}");
}

/// The fallback's settings are checked at boot: a bad one is a safe-mode reason, not a panic.
#[test]
fn bad_fallback_settings_are_refused_at_boot() {
    use crate::firmware::{AdaptWhen, Fallback};
    for cfg in [
        FirmwareConfig {
            fallback: Fallback {
                residual: f32::NAN,
                ..Fallback::DEFAULT
            },
            ..FirmwareConfig::DEFAULT
        },
        FirmwareConfig {
            fallback: Fallback {
                episodes: 0,
                ..Fallback::DEFAULT
            },
            ..FirmwareConfig::DEFAULT
        },
        FirmwareConfig {
            detect: false,
            plan: None,
            adapt: AdaptWhen::Unexplained,
            ..FirmwareConfig::DEFAULT
        },
    ] {
        let mut fw = Firmware::new(cfg);
        let mut board = SimBoard::new(
            unannounced("normal", 1, 0),
            crate::blob::SHIPPED,
            |_: &Event| {},
        )
        .expect("board");
        assert!(fw.boot(&mut board).is_err());
        assert!(matches!(fw.mode(), Mode::Safe(_)));
    }
}
