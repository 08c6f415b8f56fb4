//! CFlowNets on the host: the batched flow-matching step and sampler (fast paths beside the
//! core's per-sample code), retrieval pre-training, the training loop with transfer,
//! evaluation and export.

pub mod cli;
pub mod episodes;
pub mod pretrain;
pub mod select;
pub mod step;
pub mod train;

/// The hidden widths a CFlowNet run can have (the networks are const-generic): 56 is the
/// device's flow network (the widest whose full adaptation state fits the chip).
pub const WIDTHS: [usize; 6] = [16, 32, 56, 64, 128, 256];

/// `$f::<H>(args…)` for the run-time width `$h`, one of [`WIDTHS`] (an error otherwise).
macro_rules! with_width {
    ($h:expr, $f:ident ( $($a:expr),* $(,)? )) => {
        match $h {
            16 => $f::<16>($($a),*),
            32 => $f::<32>($($a),*),
            56 => $f::<56>($($a),*),
            64 => $f::<64>($($a),*),
            128 => $f::<128>($($a),*),
            256 => $f::<256>($($a),*),
            h => anyhow::bail!(
                "unsupported hidden width {h} (built in: {:?})",
                $crate::cfn::WIDTHS
            ),
        }
    };
}
pub(crate) use with_width;
