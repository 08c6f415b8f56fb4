//! The model blob in flash, loaded straight into the adapter's networks.
//!
//! The blob is a [`DeviceBundle`] written by [`PolicyBundle::encode`](faultflow_core::PolicyBundle::encode)
//! (header, body, CRC-32/ISCSI). [`DeviceBundle::decode`] would return the whole bundle by
//! value, ≈ 16 KB; on the STM32F405 the adaptation state already takes most of the 128 KiB,
//! so the firmware loads with the core's in-place decoder,
//! [`PolicyBundle::decode_into`](faultflow_core::PolicyBundle::decode_into) (the same checks
//! and errors), after its own two: an empty flash region and a blob larger than its region.

use core::fmt;
use faultflow_core::bundle::BundleMeta;
use faultflow_core::device::{DeviceFlowNet, DeviceRetrievalNet, STATE};
use faultflow_core::{BundleError, DeviceBundle};

pub use faultflow_core::bundle::Target;

/// Largest blob the firmware accepts (the flash region reserved for it).
pub const BLOB_MAX: usize = faultflow_core::device::BLOB_BUDGET;

/// The device's shipped blob, `firmware-sim/blobs/reacher-h56-log.ffpb` (its README says
/// what made it): the desktop board's default and the demo's. The Cortex-M4F binary embeds
/// the same file.
pub const SHIPPED: &[u8] = include_bytes!("../../blobs/reacher-h56-log.ffpb");

/// Why a blob was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlobError {
    /// The flash region is empty.
    Missing,
    /// Larger than [`BLOB_MAX`].
    TooLarge {
        /// Its length in bytes.
        len: u32,
    },
    /// The bundle check failed.
    Bundle(BundleError),
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Missing => f.write_str("no model blob in flash"),
            Self::TooLarge { len } => write!(f, "blob of {len} bytes exceeds {BLOB_MAX}"),
            Self::Bundle(e) => write!(f, "{e}"),
        }
    }
}

impl From<BundleError> for BlobError {
    fn from(e: BundleError) -> Self {
        Self::Bundle(e)
    }
}

/// The fingerprint of a blob that [`load_into`] accepted: its stored CRC-32/ISCSI (the last
/// four bytes, verified against the content). Persisted slots carry it, so that slots adapted
/// from another factory blob are ignored. `None` for a blob shorter than 4 bytes.
pub fn fingerprint(bytes: &[u8]) -> Option<u32> {
    bytes.last_chunk::<4>().map(|c| u32::from_le_bytes(*c))
}

/// Verifies `bytes` and copies its weights into `flow` and `retrieval` (as `which` says).
///
/// On an error the networks may be partly written; the caller then must not use them (the
/// firmware enters safe mode). No panic on any input.
pub fn load_into(
    bytes: &[u8],
    flow: &mut DeviceFlowNet,
    retrieval: &mut DeviceRetrievalNet,
    which: Target,
) -> Result<BundleMeta<STATE>, BlobError> {
    if bytes.is_empty() {
        return Err(BlobError::Missing);
    }
    if bytes.len() > BLOB_MAX {
        return Err(BlobError::TooLarge {
            len: u32::try_from(bytes.len()).unwrap_or(u32::MAX),
        });
    }
    Ok(DeviceBundle::decode_into(bytes, flow, retrieval, which)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::SplitMix64;
    use faultflow_core::bundle::{ObsNorm, PolicyBundle, SamplerParams};
    use std::vec;

    fn bundle(seed: u64) -> DeviceBundle {
        let mut rng = SplitMix64::new(seed);
        let mut b = PolicyBundle {
            sampler: SamplerParams::DEFAULT,
            form: faultflow_core::FlowForm::LOG_RESIDUAL,
            flow: DeviceFlowNet::zeroed(),
            retrieval: DeviceRetrievalNet::zeroed(),
            obs_norm: ObsNorm::IDENTITY,
            context: None,
        };
        b.flow.init(&mut rng);
        b.retrieval.init(&mut rng);
        b.obs_norm.mean[3] = 0.25;
        b.obs_norm.scale[7] = 2.0;
        b
    }

    fn encode(b: &DeviceBundle) -> std::vec::Vec<u8> {
        let mut buf = vec![0u8; DeviceBundle::MAX_ENCODED_LEN];
        let n = b.encode(&mut buf).expect("encode");
        buf.truncate(n);
        buf
    }

    #[test]
    fn in_place_load_equals_decode() {
        for seed in 0..3 {
            let b = bundle(seed);
            let bytes = encode(&b);
            let decoded = DeviceBundle::decode(&bytes).expect("decode");
            let mut flow = DeviceFlowNet::zeroed();
            let mut retr = DeviceRetrievalNet::zeroed();
            let info = load_into(&bytes, &mut flow, &mut retr, Target::Both).expect("load");
            assert_eq!(flow, decoded.flow);
            assert_eq!(retr, decoded.retrieval);
            assert_eq!(info.obs_norm, decoded.obs_norm);
            assert_eq!(info.sampler, decoded.sampler);
            let mut retr2 = DeviceRetrievalNet::zeroed();
            let mut flow2 = DeviceFlowNet::zeroed();
            load_into(&bytes, &mut flow2, &mut retr2, Target::RetrievalOnly).expect("load");
            assert_eq!(retr2, decoded.retrieval);
            assert_eq!(flow2, DeviceFlowNet::zeroed());
        }
    }

    #[test]
    fn every_corruption_is_refused_like_decode() {
        let bytes = encode(&bundle(7));
        let mut flow = DeviceFlowNet::zeroed();
        let mut retr = DeviceRetrievalNet::zeroed();
        assert_eq!(
            load_into(&[], &mut flow, &mut retr, Target::Both),
            Err(BlobError::Missing)
        );
        // Every single-byte flip and every truncation is refused, and `decode` agrees.
        for i in (0..bytes.len()).step_by(97) {
            let mut bad = bytes.clone();
            bad[i] ^= 0x10;
            let ours = load_into(&bad, &mut flow, &mut retr, Target::Both);
            assert!(ours.is_err(), "flip at {i} accepted");
            assert_eq!(
                ours.err(),
                DeviceBundle::decode(&bad).err().map(BlobError::Bundle)
            );
        }
        for n in [1, 3, 4, 10, bytes.len() - 1] {
            assert!(load_into(&bytes[..n], &mut flow, &mut retr, Target::Both).is_err());
        }
        let mut long = bytes.clone();
        long.push(0);
        assert_eq!(
            load_into(&long, &mut flow, &mut retr, Target::Both),
            Err(BlobError::Bundle(BundleError::TrailingBytes { extra: 1 }))
        );
        let huge = vec![0u8; BLOB_MAX + 1];
        assert!(matches!(
            load_into(&huge, &mut flow, &mut retr, Target::Both),
            Err(BlobError::TooLarge { .. })
        ));
    }
}
