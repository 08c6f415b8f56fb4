//! The RL baselines of the study: TD3, DDPG, SAC and PPO on the Reacher arm, trained on the
//! dense reward, evaluated greedily like the CFlowNet runs, in the same run-folder layout
//! ([`crate::run`]).
//!
//! - [`hyper`]: the hyperparameter flags and each algorithm's resolved values;
//!   [`spec`]: what a run's `config.json` records;
//! - [`mlp`]: two-hidden-layer networks over the core's `Dense`, batched through the kernels;
//! - [`buffer`]: transition replay; [`noise`]: checkpoint-proof random streams;
//! - [`gaussian`]: squashed and plain Gaussian policies with their gradients;
//! - [`td3`] (with [`twin`] critics), [`ddpg`], [`sac`] with the loop in [`offpolicy`];
//!   [`ppo`]; [`loop_config`]: what both loops need;
//! - [`actor`]: the exported actor (`model.json`) and loading it as a policy;
//!   [`context`]: conditioned learners (`--arms`, `--context`), their evaluated context and
//!   its export;
//! - [`train`](mod@train): `train`, `adapt` and `export` of a run folder; [`warmup`]: the
//!   default warm-up and runs that would never update.

// Per-dimension math over small fixed arrays reads clearest with index loops.
#![allow(clippy::needless_range_loop)]

pub mod actor;
pub mod buffer;
pub mod context;
pub mod ddpg;
pub mod gaussian;
pub mod hyper;
pub mod loop_config;
pub mod mlp;
pub mod noise;
pub mod offpolicy;
pub mod ppo;
pub mod sac;
pub mod spec;
pub mod td3;
pub mod train;
pub mod twin;
pub mod warmup;

pub use actor::{
    ACTOR_FORMAT, ActorExport, Exportable, ExportedPolicy, model_from_bytes, model_from_bytes_with,
    parse_model, parse_model_with,
};
pub use hyper::{Hyper, HyperArgs, OffCommon};
pub use loop_config::{LoopConfig, fast_forward_env};
pub use sac::sac_defaults;
pub use spec::RunSpec;
pub use td3::td3_defaults;
pub use train::{actor_from_checkpoint, adapt, export, train};
