//! The boot's checks and load: which slot is valid and newest, and its weights.

use super::flash::{Flash, SLOTS};
use super::format::{CRC, HEADER_LEN, NoParams, SlotError, SlotHeader, slot_bytes};
use faultflow_core::Params;

/// Reads the payload of `slot` word by word: CRC and finiteness of every weight; `out`, if
/// given, receives the weights in block order (it must have `payload_len / 4` scalars).
pub(super) fn walk_payload<P: Params<f32>>(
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
