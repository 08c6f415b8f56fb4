//! CFlowNets on the host: the batched flow-matching step and sampler (fast paths beside the
//! core's per-sample code), retrieval pre-training, the training loop with transfer,
//! evaluation and export. Their networks' widths are [`crate::width::CFN`].

pub mod cli;
pub mod episodes;
pub mod pretrain;
pub mod select;
pub mod step;
pub mod train;
