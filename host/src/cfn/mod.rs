//! CFlowNets on the host: the batched flow-matching step and sampler (fast paths beside the
//! core's per-sample code), retrieval pre-training, the training loop with transfer,
//! evaluation and export. Their networks' widths are [`crate::width::CFN`].
//!
//! - [`config`]: a run's hyperparameters and presets; [`cli`]: the flags that make one;
//! - [`arms`]: the distributions of training arms; [`conditioned`]: the fault context a
//!   conditioned network's state carries;
//! - [`step`]: the batched flow-matching step; [`select`]: the batched sampler;
//! - [`episodes`]: the run's episode ring (the core's, on the heap); [`pretrain`]: the
//!   retrieval network's pre-training;
//! - [`agent`]: the networks, optimisers and checkpointed state; [`policy`]: read-outs,
//!   evaluation and decoding of blobs; [`train`](mod@train): the loop, resume and export.

pub mod agent;
pub mod arms;
pub mod cli;
pub mod conditioned;
pub mod config;
pub mod episodes;
pub mod policy;
pub mod pretrain;
pub mod select;
pub mod step;
pub mod train;
