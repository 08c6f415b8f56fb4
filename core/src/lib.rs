//! # faultflow-core
//!
//! Everything that must run on the microcontroller, with no heap and no `unsafe`:
//! the Reacher plant, the fault catalog and the episode environment around them.
//!
//! Design goals are simplicity and robustness: static shapes, one implementation of each
//! piece shared by the desktop trainer and the firmware, and a `Result` for every input that
//! can be wrong.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

#[cfg(test)]
extern crate std;

pub mod env;
pub mod fault;
pub mod reacher;
pub mod real;
pub mod rng;

pub use env::{Observation, ReacherEnv, RewardConvention, RewardKind, StepOutcome};
pub use fault::{Fault, FaultKind, FaultSpec};
pub use reacher::{Plant, PlantError, ReacherModel, ReacherParams};
pub use real::Real;
pub use rng::SplitMix64;
