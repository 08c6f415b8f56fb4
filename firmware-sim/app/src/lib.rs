//! # faultflow-firmware
//!
//! The controller that runs on the microcontroller: it loads and verifies the model blob
//! (a `DeviceBundle`), runs the arm at the env's rate (one command per 20 ms tick, 50-tick
//! episodes) with the CFlowNet policy of `faultflow-core`, rejects bad sensor readings,
//! falls back to a zero-torque safe mode when it cannot control, and — after a fault is
//! announced — records episodes and fine-tunes the networks on-device in bounded slices,
//! guarded against divergence.
//!
//! Everything here is `no_std`, allocation-free and `unsafe`-free, and runs unchanged on the
//! desktop (with [`sim::SimBoard`]) and on the Cortex-M4F (`firmware-sim/cortex-m`).
//!
//! - [`board`]: what the firmware needs from the hardware ([`Board`]) and its log sink.
//! - [`sensor`]: a sensor reading and its checks.
//! - [`blob`]: the model blob in flash, loaded into the networks in place.
//! - [`firmware`]: the control loop, fault state machine, adaptation, guard, safe mode.
//! - [`status`]: the firmware's mode, counters and reasons (boot source, rollback, safe mode).
//! - [`event`]: log records.
//! - [`persist`]: adapted weights in two CRC-checked flash slots (survive a reboot).
//! - [`sim`]: a board that plays the robot with the Reacher simulator.
//! - [`fault_injector`]: sensor, clock and actuator faults around any board.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

#[cfg(test)]
extern crate std;

pub mod blob;
pub mod board;
pub mod event;
pub mod fault_injector;
pub mod firmware;
pub mod persist;
pub mod sensor;
pub mod sim;
pub mod status;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_detect;
#[cfg(test)]
mod tests_injected;
#[cfg(test)]
mod tests_persist;

pub use blob::BlobError;
pub use board::{Board, LogSink, MotorCommand};
pub use event::{EpisodeReport, Event};
pub use firmware::{
    AdaptWhen, Fallback, Firmware, FirmwareConfig, PlanWhen, StoredReward, TickReport,
};
pub use persist::{Flash, FlashError, RamFlash, SlotError};
pub use sensor::{Field, Rejection, SensorFrame, SensorLimits};
pub use sim::{RunError, SimBoard, SimEpisode, SimSetup, run_episodes, run_episodes_with};
pub use status::{BootSource, Counters, Mode, RollbackCause, SafeReason};
