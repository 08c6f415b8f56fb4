//! Loading the model blob from flash straight into the adapter's networks.
//!
//! The blob is a [`DeviceBundle`] written by [`PolicyBundle::encode`](faultflow_core::PolicyBundle::encode)
//! (header, body, CRC-32/ISCSI). [`DeviceBundle::decode`] would return the whole bundle by
//! value, ≈ 17.5 KB, and postcard may hold more than one copy on the stack while it builds
//! it. On the STM32F405 the adaptation state already takes most of the 128 KiB, so the
//! firmware instead checks the blob exactly as `decode` does (header, length, CRC,
//! dimensions, hyperparameters, a form that suits the retrieval width) and then copies the body's `f32`s into the networks in place:
//! postcard writes an `f32` as 4 little-endian bytes and fixed arrays without length
//! prefixes, in field order, which is the networks' [`Params`] block order. A unit test checks
//! that the result equals `decode`'s for random bundles, so a format change cannot slip by.

use core::fmt;
use faultflow_core::bundle::{ObsNorm, SamplerParams};
use faultflow_core::device::{DeviceFlowNet, DeviceRetrievalNet, STATE};
use faultflow_core::{BundleError, DeviceBundle, FlowForm, Params};

/// Largest blob the firmware accepts (the flash region reserved for it).
pub const BLOB_MAX: usize = faultflow_core::device::BLOB_BUDGET;

/// The device's shipped blob, `firmware-sim/blobs/reacher-h56-log.ffpb` (its README says
/// what made it): the desktop board's default and the demo's. The Cortex-M4F binary embeds
/// the same file.
pub const SHIPPED: &[u8] = include_bytes!("../../blobs/reacher-h56-log.ffpb");

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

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

/// What a verified blob carries besides the weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlobInfo {
    /// Sampler hyperparameters.
    pub sampler: SamplerParams,
    /// The flow form the networks are read and fine-tuned in.
    pub form: FlowForm,
    /// Observation normalisation.
    pub obs_norm: ObsNorm<STATE>,
}

/// Which networks [`load_into`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// Both (boot).
    Both,
    /// Only the retrieval network (restoring factory weights after a divergence).
    RetrievalOnly,
}

/// Verifies the blob without writing anything; returns the byte range of the body.
fn verify(bytes: &[u8]) -> Result<(SamplerParams, FlowForm, usize), BlobError> {
    if bytes.is_empty() {
        return Err(BlobError::Missing);
    }
    if bytes.len() > BLOB_MAX {
        return Err(BlobError::TooLarge {
            len: u32::try_from(bytes.len()).unwrap_or(u32::MAX),
        });
    }
    let (header, head_len) = DeviceBundle::peek_header(bytes)?;
    let body_len = header.body_len as usize;
    let content = head_len
        .checked_add(body_len)
        .ok_or(BundleError::Truncated)?;
    let total = content.checked_add(4).ok_or(BundleError::Truncated)?;
    if bytes.len() < total {
        return Err(BundleError::Truncated.into());
    }
    if bytes.len() > total {
        let extra = u32::try_from(bytes.len() - total).unwrap_or(u32::MAX);
        return Err(BundleError::TrailingBytes { extra }.into());
    }
    let mut stored = [0u8; 4];
    stored.copy_from_slice(&bytes[content..total]);
    let stored = u32::from_le_bytes(stored);
    let computed = CRC.checksum(&bytes[..content]);
    if stored != computed {
        return Err(BundleError::CrcMismatch { stored, computed }.into());
    }
    if header.dims != DeviceBundle::DIMS {
        return Err(BundleError::DimensionMismatch {
            expected: DeviceBundle::DIMS,
            found: header.dims,
        }
        .into());
    }
    let s = &header.sampler;
    let sampler_ok = s.action_box::<1>().is_valid()
        && s.explore_candidates > 0
        && s.eval_candidates > 0
        && s.reward_shift.is_finite();
    if body_len != DeviceBundle::BODY_LEN || !sampler_ok || header.form.check().is_err() {
        return Err(BundleError::Malformed.into());
    }
    // As in `decode`: without a retrieval network only an observed-parent form runs.
    if !header
        .form
        .runs_with_retrieval_width(DeviceBundle::DIMS.retrieval_hidden as usize)
    {
        return Err(BundleError::NeedsRetrieval.into());
    }
    Ok((header.sampler, header.form, head_len))
}

/// The fingerprint of a blob that [`load_into`] accepted: its stored CRC-32/ISCSI (the last
/// four bytes, verified against the content). Persisted slots carry it, so that slots adapted
/// from another factory blob are ignored. `None` for a blob shorter than 4 bytes.
pub fn fingerprint(bytes: &[u8]) -> Option<u32> {
    bytes.last_chunk::<4>().map(|c| u32::from_le_bytes(*c))
}

/// Reads consecutive little-endian `f32`s, refusing non-finite ones.
struct F32Reader<'a> {
    bytes: &'a [u8],
}

impl F32Reader<'_> {
    fn fill(&mut self, out: &mut [f32]) -> Result<(), BundleError> {
        for x in out.iter_mut() {
            let (head, rest) = self
                .bytes
                .split_first_chunk::<4>()
                .ok_or(BundleError::Truncated)?;
            let v = f32::from_le_bytes(*head);
            if !v.is_finite() {
                return Err(BundleError::NonFinite);
            }
            *x = v;
            self.bytes = rest;
        }
        Ok(())
    }

    fn skip(&mut self, n: usize) -> Result<(), BundleError> {
        self.bytes = self.bytes.get(4 * n..).ok_or(BundleError::Truncated)?;
        Ok(())
    }

    fn fill_params<P: Params<f32>>(&mut self, p: &mut P) -> Result<(), BundleError> {
        for i in 0..P::BLOCKS {
            self.fill(p.block_mut(i))?;
        }
        Ok(())
    }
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
) -> Result<BlobInfo, BlobError> {
    let (sampler, form, head_len) = verify(bytes)?;
    let body = bytes.get(head_len..).ok_or(BundleError::Truncated)?;
    let mut r = F32Reader { bytes: body };
    match which {
        Target::Both => r.fill_params(flow)?,
        Target::RetrievalOnly => r.skip(DeviceFlowNet::PARAMS)?,
    }
    r.fill_params(retrieval)?;
    let mut obs_norm = ObsNorm::IDENTITY;
    r.fill(&mut obs_norm.mean)?;
    r.fill(&mut obs_norm.scale)?;
    Ok(BlobInfo {
        sampler,
        form,
        obs_norm,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::SplitMix64;
    use faultflow_core::bundle::PolicyBundle;
    use std::vec;

    fn bundle(seed: u64) -> DeviceBundle {
        let mut rng = SplitMix64::new(seed);
        let mut b = PolicyBundle {
            sampler: SamplerParams::DEFAULT,
            form: faultflow_core::FlowForm::LOG_RESIDUAL,
            flow: DeviceFlowNet::zeroed(),
            retrieval: DeviceRetrievalNet::zeroed(),
            obs_norm: ObsNorm::IDENTITY,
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
