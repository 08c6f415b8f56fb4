//! # faultflow-core
//!
//! Everything that must run on the microcontroller, with no heap and no `unsafe`:
//! the Reacher plant, the fault catalog and the episode environment around them, and the
//! CFlowNet policy that acts in it and keeps learning after a fault.
//!
//! Design goals are simplicity and robustness: static shapes, one implementation of each
//! piece shared by the desktop trainer and the firmware, and a `Result` for every input that
//! can be wrong.
//!
//! | module      | what                                                               |
//! |-------------|--------------------------------------------------------------------|
//! | [`real`]    | scalar of the plant (f32/f64 through libm)                          |
//! | [`rng`]     | seeded SplitMix64                                                   |
//! | [`reacher`], [`fault`], [`env`] | plant, faults, episodes                         |
//! | [`context`] | the fault context `c`: the arm parameters faults change, normalised |
//! | [`batch_env`] | `N` envs on one batched plant (vectorised, bit-identical per lane) |
//! | [`identify`] | `ĉ` from the arm's own transitions; the change detector       |
//! | [`math`]    | scalar of the networks; libm or `micromath`                         |
//! | [`nn`]      | dense layers, ReLU/softplus, Adam, the flow and retrieval networks  |
//! | [`form`]    | how a flow network is read and trained (reference, log-flow forms)  |
//! | [`plan`]    | MPPI on the identified plant: the flow proposes, the model scores   |
//! | [`sampler`] | streamed CFlowNet action selection                                  |
//! | [`replay`]  | ring of whole episodes                                              |
//! | [`finetune`] | the on-device fine-tuner: the flow-matching step, sliced           |
//! | [`bundle`]  | model blob: header, networks, CRC                                   |
//! | [`device`]  | default device configuration and its memory table                   |
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

#[cfg(any(test, feature = "std"))]
extern crate std;

pub mod batch_env;
pub mod bundle;
pub mod context;
pub mod device;
pub mod env;
pub mod fault;
pub mod finetune;
pub mod form;
pub mod identify;
pub mod math;
pub mod nn;
pub mod plan;
pub mod reacher;
pub mod real;
pub mod replay;
pub mod rng;
pub mod sampler;

pub use batch_env::{BatchEnv, BatchOutcome};
pub use bundle::{BundleError, PolicyBundle};
pub use context::{CTX, Context};
pub use device::{DeviceAdapter, DeviceBundle};
pub use env::{Observation, ReacherEnv, RewardConvention, RewardKind, StepOutcome};
pub use fault::{Change, Fault, FaultKind, FaultSpec, Preset, Targets};
pub use finetune::{FineTuneConfig, FineTuneError, FineTuner, SliceOutcome, StepStats};
pub use form::{CoreMath, ExpLn, FlowForm, FormError, dense_reward};
pub use math::Float;
pub use nn::{Adam, AdamConfig, FlowNet, Params, RetrievalNet};
pub use reacher::{ACT, BatchPlant, OBS, Plant, PlantError, ReacherModel, ReacherParams};
pub use real::Real;
pub use replay::{Episode, Replay, ReplayError};
pub use rng::SplitMix64;
pub use sampler::{ActionBox, SampleMode, SamplerError, select_action, select_action_in};
