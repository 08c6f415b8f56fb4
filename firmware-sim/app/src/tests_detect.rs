//! The firmware notices a fault by itself: faults injected mid-episode and never announced
//! are detected by the identifier's change detector and start adaptation; the healthy arm
//! raises no alarm.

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
        let (alarms, mode, announced) = run(unannounced(spec, 4, at), FirmwareConfig::DEFAULT, 4);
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
        ..FirmwareConfig::DEFAULT
    };
    let (alarms, mode, _) = run(unannounced("actuator", 4, 17), off, 4);
    assert!(alarms.is_empty());
    assert_eq!(mode, Mode::Control);
}
