//! Adapted weights that survive a reboot: two CRC-checked slots in NOR flash.
//!
//! # Slot format (version 1)
//!
//! A slot is one erasable unit (on the STM32F405: one flash **sector**, e.g. sectors 1 and 2,
//! 16 KiB each at `0x0800_4000` and `0x0800_8000`). It holds a [`HEADER_LEN`]-byte header
//! followed by the payload:
//!
//! | offset | field | |
//! |---|---|---|
//! | 0 | magic `u32` | [`MAGIC`] (`"FFws"`) |
//! | 4 | format version `u32` | [`VERSION`] |
//! | 8 | sequence number `u32` | 1 for the first write, +1 per write |
//! | 12 | payload length `u32` | bytes, `4 ×` the network's parameter count |
//! | 16 | payload CRC-32/ISCSI `u32` | |
//! | 20 | factory fingerprint `u32` | the factory blob's CRC: slots adapted from another blob are ignored |
//! | 24 | header CRC-32/ISCSI `u32` | over bytes 0..24 |
//! | 28 | commit word `u32` | [`COMMIT`], programmed last |
//! | 32 | payload | the network's parameters as little-endian `f32`, in [`Params::block`] order |
//!
//! Everything is little-endian. The payload is generic over any `P: Params<f32>`, so the
//! format does not change with the network's size (the length field and the fingerprint say
//! which network and which factory blob a slot belongs to).
//!
//! # Commit protocol
//!
//! A write goes to the slot that does **not** hold the newest valid copy (the older or the
//! invalid one), with sequence number `newest + 1`:
//!
//! 1. erase the slot (all bytes `0xFF`);
//! 2. program the payload, [`SlotWriter::step`] by step (a byte budget per call);
//! 3. read the payload back and compare its CRC with the CRC of the snapshot (a program that
//!    silently did not stick fails the write here);
//! 4. program header bytes 0..28;
//! 5. program the commit word.
//!
//! NOR flash can only clear bits, and every byte of [`COMMIT`] has a zero bit, so a commit
//! word is only ever read as [`COMMIT`] once all its bytes were fully programmed, i.e. after
//! everything before it. A power cut at any byte leaves the slot being written uncommitted
//! (and so invalid) while the other slot, which holds the newest valid copy, is never touched:
//! a reboot finds either the old newest copy (or none: the factory blob) or the new one.
//!
//! # Boot
//!
//! [`scan`] validates both slots (commit word, magic, version, header CRC, length, factory
//! fingerprint, payload CRC, every weight finite); [`newest`] takes the valid one with the
//! highest sequence number; [`load`] copies it (checking the CRC and finiteness again while
//! it copies). Sequence numbers are `u32` and never wrap: a write happens at most once per
//! snapshot (≥ 1 s of robot time, far less often with the default spacing), and the sector's
//! endurance (10,000 erase cycles on the STM32F4) runs out after ≈ 20,000 writes, ≈ 2^14.3,
//! long before 2^32; at `u32::MAX` [`SlotWriter::start`] refuses instead of wrapping.
//!
//! # Costs on the real chip (STM32F405 datasheet, "Flash memory programming" table)
//!
//! - Word (32-bit) programming: 16 µs typical, 100 µs maximum; a 6,052-byte slot is 1,513
//!   words, 24 ms typical, 151 ms worst case — spread over ticks by the byte budget
//!   ([`FirmwareConfig::persist_bytes_per_tick`](crate::FirmwareConfig::persist_bytes_per_tick)).
//! - Sector erase (x32 parallelism): 16 KiB 250 ms typical / 500 ms max (x8: 400 / 800 ms);
//!   64 KiB 550 / 1100 ms; 128 KiB 1 / 2 s. The F405 has a single flash bank: while an erase
//!   or a program runs, every flash read (instruction fetch included) stalls. On the chip the
//!   erase therefore needs the control loop to run from SRAM during it (or the erase to be
//!   started and polled — the `BSY` bit — from SRAM-resident code); this model's
//!   [`Flash::erase`] is synchronous and the writer spends one call on it.
//! - Endurance: 10 kcycles per sector (datasheet minimum); data retention 20 years at 85 °C
//!   (after 1 kcycle).
//!
//! # Programming granularity
//!
//! The STM32F4 programs bytes, half-words, words or double words (the `PSIZE` field, by supply
//! voltage). The [`Flash`] model programs bytes and counts power cuts per byte; the writer
//! issues programs in whole 4-byte words (its budget is rounded down to a multiple of 4), so
//! it also runs on a word-programming driver.
//!
//! # Where
//!
//! This module: the slot format, the boot's checks and load ([`validate`], [`scan`],
//! [`newest`], [`load`], [`restore`]); `flash`: the [`Flash`] trait, its RAM and power-cut
//! models; `writer`: the incremental [`SlotWriter`].

mod flash;
mod writer;

pub use flash::{Cut, CutFlash, Flash, FlashError, RamFlash};
pub use writer::{SlotWriter, StartError, WriteProgress};

use faultflow_core::Params;

/// Slots (two: one is always left intact while the other is written).
pub const SLOTS: usize = 2;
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
const COMMIT_AT: usize = 28;
/// Bytes covered by the header CRC.
const HEADER_CRC_AT: usize = 24;

/// Slot size of the device: one 16 KiB sector of the STM32F405 (sectors 1 to 3 are 16 KiB).
pub const DEVICE_SLOT_LEN: usize = 16 * 1024;

/// The RAM model of the device's two slots (32 KiB: on the desktop, not on the chip).
pub type DeviceFlash = RamFlash<DEVICE_SLOT_LEN>;

static CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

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

fn word(bytes: &[u8; HEADER_LEN], at: usize) -> u32 {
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

/// Reads the payload of `slot` word by word: CRC and finiteness of every weight; `out`, if
/// given, receives the weights in block order (it must have `payload_len / 4` scalars).
fn walk_payload<P: Params<f32>>(
    flash: &dyn Flash,
    slot: usize,
    h: &SlotHeader,
    mut out: Option<&mut P>,
) -> Result<(), SlotError> {
    let mut digest = CRC.digest();
    let mut at = HEADER_LEN;
    let mut idx = 0usize;
    let words = h.payload_len as usize / 4;
    let mut buf = [0u8; 64];
    while idx < words {
        let n = (words - idx).min(buf.len() / 4);
        let chunk = &mut buf[..4 * n];
        flash.read(slot, at, chunk).map_err(SlotError::Read)?;
        digest.update(chunk);
        for w in chunk.chunks_exact(4) {
            let v = f32::from_le_bytes([w[0], w[1], w[2], w[3]]);
            if !v.is_finite() {
                return Err(SlotError::NonFinite);
            }
            if let Some(p) = out.as_deref_mut()
                && !p.set(idx, v)
            {
                return Err(SlotError::Length);
            }
            idx += 1;
        }
        at += 4 * n;
    }
    if digest.finalize() != h.payload_crc {
        return Err(SlotError::PayloadCrc);
    }
    Ok(())
}

/// Validates slot `slot` for a network of `params` scalars adapted from the factory blob
/// with fingerprint `fingerprint`. Reads only; never panics on any content.
pub fn validate(
    flash: &dyn Flash,
    slot: usize,
    fingerprint: u32,
    params: usize,
) -> Result<SlotHeader, SlotError> {
    let mut raw = [0u8; HEADER_LEN];
    flash.read(slot, 0, &mut raw).map_err(SlotError::Read)?;
    let h = SlotHeader::decode(&raw)?;
    if h.fingerprint != fingerprint {
        return Err(SlotError::OtherFactory);
    }
    let want = params.checked_mul(4).and_then(|n| u32::try_from(n).ok());
    let fits = slot_bytes(h.payload_len as usize / 4) <= flash.slot_len();
    if want != Some(h.payload_len) || !fits {
        return Err(SlotError::Length);
    }
    walk_payload::<NoParams>(flash, slot, &h, None)?;
    Ok(h)
}

/// Both slots validated ([`validate`]).
pub fn scan(
    flash: &dyn Flash,
    fingerprint: u32,
    params: usize,
) -> [Result<SlotHeader, SlotError>; SLOTS] {
    [0, 1].map(|s| validate(flash, s, fingerprint, params))
}

/// The valid slot with the highest sequence number (the lower slot on a tie, which the
/// protocol never produces).
pub fn newest(scan: &[Result<SlotHeader, SlotError>; SLOTS]) -> Option<(usize, SlotHeader)> {
    let mut best: Option<(usize, SlotHeader)> = None;
    for (slot, r) in scan.iter().enumerate() {
        if let Ok(h) = r
            && best.is_none_or(|(_, b)| h.seq > b.seq)
        {
            best = Some((slot, *h));
        }
    }
    best
}

/// Copies a validated slot's weights into `out`, checking CRC and finiteness again as it
/// reads. On an error `out` may be partly written: the caller must restore it.
pub fn load<P: Params<f32>>(
    flash: &dyn Flash,
    slot: usize,
    h: &SlotHeader,
    out: &mut P,
) -> Result<(), SlotError> {
    if h.payload_len as usize != 4 * out.param_count() {
        return Err(SlotError::Length);
    }
    walk_payload(flash, slot, h, Some(out))
}

/// What [`restore`] found and did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Restore {
    /// Each slot's validation.
    pub slots: [Result<SlotHeader, SlotError>; SLOTS],
    /// The newest valid slot `(slot, seq)` (what a writer must not overwrite next).
    pub newest: Option<(u8, u32)>,
    /// The slot whose weights are now in the network, if any.
    pub loaded: Option<(u8, u32)>,
    /// The newest slot failed while being loaded (its contents changed after the scan).
    pub load_error: Option<SlotError>,
}

/// The boot sequence: validates both slots and, if one is valid, overlays the newest one's
/// weights on `net` (which holds the factory weights). `scratch` is written first, so `net`
/// is only changed by a complete, checked load; on return `scratch` is unspecified.
pub fn restore<P: Params<f32>>(
    flash: &dyn Flash,
    fingerprint: u32,
    net: &mut P,
    scratch: &mut P,
) -> Restore {
    let slots = scan(flash, fingerprint, net.param_count());
    let best = newest(&slots);
    let mut out = Restore {
        slots,
        newest: best.map(|(s, h)| (s as u8, h.seq)),
        loaded: None,
        load_error: None,
    };
    if let Some((slot, h)) = best {
        match load(flash, slot, &h, scratch) {
            Ok(()) => {
                net.copy_from(scratch);
                out.loaded = out.newest;
            }
            Err(e) => out.load_error = Some(e),
        }
    }
    out
}

/// A parameter set with no scalars (the type argument of a payload walk that stores nothing).
struct NoParams;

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
