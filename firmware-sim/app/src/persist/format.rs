//! The slot format: its constants, the header and why a slot is refused.

use super::flash::FlashError;
use faultflow_core::Params;

/// Header bytes before the payload.
pub const HEADER_LEN: usize = 32;
/// First word of a header.
pub const MAGIC: u32 = u32::from_le_bytes(*b"FFws");
/// Slot format version.
pub const VERSION: u32 = 1;
/// The commit word: programmed last; no byte is `0xFF`, so a partly programmed commit word
/// never reads as this value.
pub const COMMIT: u32 = 0x5AFE_C0DE;
/// Offset of the commit word in the header.
pub(super) const COMMIT_AT: usize = 28;
/// Bytes covered by the header CRC.
pub(super) const HEADER_CRC_AT: usize = 24;

/// Slot size of the device: one 16 KiB sector of the STM32F405 (sectors 1 to 3 are 16 KiB).
pub const DEVICE_SLOT_LEN: usize = 16 * 1024;

pub(super) static CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// The size of a slot holding a network of `params` parameters.
pub const fn slot_bytes(params: usize) -> usize {
    HEADER_LEN + 4 * params
}

/// Calls of [`SlotWriter::step`] a write of `params` scalars takes with `budget` bytes per
/// call: the erase, the payload, the read-back, the header, the commit word.
pub const fn write_steps(params: usize, budget: usize) -> usize {
    let b = if budget & !3 > 4 { budget & !3 } else { 4 };
    1 + (4 * params).div_ceil(b) + 1 + (COMMIT_AT).div_ceil(b) + 1
}

/// Why a slot was not loaded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlotError {
    /// No committed header (erased, or a write that did not finish).
    Empty,
    /// The commit word is neither erased nor [`COMMIT`].
    Uncommitted,
    /// Not a slot header.
    BadMagic,
    /// A format version this firmware does not read.
    BadVersion,
    /// The header CRC does not match.
    HeaderCrc,
    /// The payload is not this network's size (or does not fit the slot).
    Length,
    /// Adapted from another factory blob.
    OtherFactory,
    /// The payload CRC does not match.
    PayloadCrc,
    /// A weight is NaN or infinite.
    NonFinite,
    /// The flash could not be read.
    Read(FlashError),
}

impl core::fmt::Display for SlotError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Empty => f.write_str("empty"),
            Self::Uncommitted => f.write_str("not committed"),
            Self::BadMagic => f.write_str("bad magic"),
            Self::BadVersion => f.write_str("unknown format version"),
            Self::HeaderCrc => f.write_str("header CRC mismatch"),
            Self::Length => f.write_str("wrong payload length"),
            Self::OtherFactory => f.write_str("adapted from another factory blob"),
            Self::PayloadCrc => f.write_str("payload CRC mismatch"),
            Self::NonFinite => f.write_str("non-finite weight"),
            Self::Read(e) => write!(f, "read failed: {e}"),
        }
    }
}

/// A slot header's variable fields.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlotHeader {
    /// Sequence number (higher = newer).
    pub seq: u32,
    /// Payload bytes.
    pub payload_len: u32,
    /// CRC-32/ISCSI of the payload.
    pub payload_crc: u32,
    /// The factory blob's fingerprint ([`crate::blob::fingerprint`]).
    pub fingerprint: u32,
}

pub(super) fn word(bytes: &[u8; HEADER_LEN], at: usize) -> u32 {
    let mut w = [0u8; 4];
    w.copy_from_slice(&bytes[at..at + 4]);
    u32::from_le_bytes(w)
}

impl SlotHeader {
    /// The header as stored (magic, version, fields, header CRC, commit word).
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut h = [0u8; HEADER_LEN];
        let fields = [
            MAGIC,
            VERSION,
            self.seq,
            self.payload_len,
            self.payload_crc,
            self.fingerprint,
        ];
        for (i, w) in fields.iter().enumerate() {
            h[4 * i..4 * i + 4].copy_from_slice(&w.to_le_bytes());
        }
        let crc = CRC.checksum(&h[..HEADER_CRC_AT]);
        h[HEADER_CRC_AT..COMMIT_AT].copy_from_slice(&crc.to_le_bytes());
        h[COMMIT_AT..].copy_from_slice(&COMMIT.to_le_bytes());
        h
    }

    /// Parses and checks a stored header (commit word, magic, version, header CRC).
    pub fn decode(h: &[u8; HEADER_LEN]) -> Result<Self, SlotError> {
        match word(h, COMMIT_AT) {
            COMMIT => {}
            u32::MAX => return Err(SlotError::Empty),
            _ => return Err(SlotError::Uncommitted),
        }
        if word(h, 0) != MAGIC {
            return Err(SlotError::BadMagic);
        }
        if word(h, 4) != VERSION {
            return Err(SlotError::BadVersion);
        }
        if word(h, HEADER_CRC_AT) != CRC.checksum(&h[..HEADER_CRC_AT]) {
            return Err(SlotError::HeaderCrc);
        }
        Ok(Self {
            seq: word(h, 8),
            payload_len: word(h, 12),
            payload_crc: word(h, 16),
            fingerprint: word(h, 20),
        })
    }
}

/// A parameter set with no scalars (the type argument of a payload walk that stores nothing).
pub(super) struct NoParams;

impl Params<f32> for NoParams {
    const BLOCKS: usize = 0;
    fn zeroed() -> Self {
        Self
    }
    fn block(&self, _i: usize) -> &[f32] {
        &[]
    }
    fn block_mut(&mut self, _i: usize) -> &mut [f32] {
        &mut []
    }
}
