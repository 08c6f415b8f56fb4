//! The flash as the slots see it: the [`Flash`] trait (NOR semantics), its RAM model
//! [`RamFlash`], and the power-cut model [`CutFlash`] that the commit protocol is tested on.

use faultflow_core::SplitMix64;

/// Slots (two: one is always left intact while the other is written).
pub const SLOTS: usize = 2;

/// A flash operation that failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlashError {
    /// Slot number or byte range outside the flash.
    OutOfRange,
    /// A program would have to set a bit (NOR programming only clears bits: erase first).
    NotErased,
    /// Power was lost during the operation (the model's power cut).
    PowerLost,
    /// The read-back payload does not match what was programmed.
    Verify,
    /// The flash controller reported an error (write protection, programming sequence).
    Device,
}

impl core::fmt::Display for FlashError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::OutOfRange => "out of range",
            Self::NotErased => "program over programmed bits",
            Self::PowerLost => "power lost",
            Self::Verify => "read-back mismatch",
            Self::Device => "flash controller error",
        })
    }
}

/// NOR flash with [`SLOTS`] erasable slots of [`slot_len`](Self::slot_len) bytes each.
///
/// Semantics the firmware relies on (and [`RamFlash`] enforces): an erase sets every byte of
/// the slot to `0xFF`; a program can only clear bits — programming a byte whose current
/// value lacks a bit the new value has is [`FlashError::NotErased`] — and programs bytes in
/// address order; a read returns what is stored. A program that returned `Ok` has stuck
/// (the writer still verifies the payload by reading it back).
pub trait Flash {
    /// Bytes per slot (one erase unit).
    fn slot_len(&self) -> usize;
    /// Reads `buf.len()` bytes of slot `slot` from `offset`.
    fn read(&self, slot: usize, offset: usize, buf: &mut [u8]) -> Result<(), FlashError>;
    /// Erases slot `slot` (every byte `0xFF`).
    fn erase(&mut self, slot: usize) -> Result<(), FlashError>;
    /// Programs `bytes` into slot `slot` from `offset` (clears bits only).
    fn program(&mut self, slot: usize, offset: usize, bytes: &[u8]) -> Result<(), FlashError>;
}

impl<F: Flash + ?Sized> Flash for &mut F {
    fn slot_len(&self) -> usize {
        (**self).slot_len()
    }
    fn read(&self, slot: usize, offset: usize, buf: &mut [u8]) -> Result<(), FlashError> {
        (**self).read(slot, offset, buf)
    }
    fn erase(&mut self, slot: usize) -> Result<(), FlashError> {
        (**self).erase(slot)
    }
    fn program(&mut self, slot: usize, offset: usize, bytes: &[u8]) -> Result<(), FlashError> {
        (**self).program(slot, offset, bytes)
    }
}

/// A RAM model of two NOR slots of `N` bytes each (fresh: erased). Used by the desktop board
/// and the tests; `N = 16 * 1024` models two 16 KiB sectors of the STM32F405.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RamFlash<const N: usize> {
    slots: [[u8; N]; SLOTS],
}

impl<const N: usize> Default for RamFlash<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> RamFlash<N> {
    /// Both slots erased.
    pub const fn new() -> Self {
        Self {
            slots: [[0xFF; N]; SLOTS],
        }
    }

    /// The raw contents of slot `slot` (empty when out of range).
    pub fn slot(&self, slot: usize) -> &[u8] {
        self.slots.get(slot).map_or(&[], |s| s.as_slice())
    }

    /// Raw access to slot `slot`, bypassing NOR semantics (tests corrupt slots with it; the
    /// desktop runner loads a saved image with it).
    pub fn slot_mut(&mut self, slot: usize) -> &mut [u8] {
        self.slots
            .get_mut(slot)
            .map_or(&mut [], |s| s.as_mut_slice())
    }

    fn range(&self, slot: usize, offset: usize, len: usize) -> Result<(usize, usize), FlashError> {
        let end = offset.checked_add(len).ok_or(FlashError::OutOfRange)?;
        if slot >= SLOTS || end > N {
            return Err(FlashError::OutOfRange);
        }
        Ok((offset, end))
    }
}

impl<const N: usize> Flash for RamFlash<N> {
    fn slot_len(&self) -> usize {
        N
    }

    fn read(&self, slot: usize, offset: usize, buf: &mut [u8]) -> Result<(), FlashError> {
        let (a, b) = self.range(slot, offset, buf.len())?;
        buf.copy_from_slice(&self.slots[slot][a..b]);
        Ok(())
    }

    fn erase(&mut self, slot: usize) -> Result<(), FlashError> {
        self.slots
            .get_mut(slot)
            .ok_or(FlashError::OutOfRange)?
            .fill(0xFF);
        Ok(())
    }

    fn program(&mut self, slot: usize, offset: usize, bytes: &[u8]) -> Result<(), FlashError> {
        let (a, b) = self.range(slot, offset, bytes.len())?;
        let cells = &mut self.slots[slot][a..b];
        // Checked first: a refused program changes nothing.
        if cells.iter().zip(bytes).any(|(&c, &v)| v & !c != 0) {
            return Err(FlashError::NotErased);
        }
        for (c, &v) in cells.iter_mut().zip(bytes) {
            *c &= v;
        }
        Ok(())
    }
}

/// What happens at a [`CutFlash`]'s cut.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cut {
    /// The operation at the cut does nothing and fails; so does everything after it.
    Clean,
    /// The byte being programmed at the cut gets a random subset of the bits it was clearing
    /// (a cut erase sets random bits of the slot); then the operation fails, as does
    /// everything after it.
    Partial,
    /// From the cut on, erases and programs report success but change nothing (a flash that
    /// lost its programming voltage without telling).
    Silent,
}

/// A flash that loses power after `budget` steps: an erase is one step, each programmed byte
/// one step. Reads keep working (they are how the test inspects the image after the cut).
#[derive(Clone, Debug)]
pub struct CutFlash<F: Flash> {
    /// The flash behind the cut.
    pub inner: F,
    budget: u64,
    mode: Cut,
    rng: SplitMix64,
    /// Steps done so far.
    pub steps: u64,
}

impl<F: Flash> CutFlash<F> {
    /// `budget` steps succeed; the next one is cut as `mode` says. `seed` drives the
    /// partial bits.
    pub fn new(inner: F, budget: u64, mode: Cut, seed: u64) -> Self {
        Self {
            inner,
            budget,
            mode,
            rng: SplitMix64::new(seed),
            steps: 0,
        }
    }

    /// True once the cut happened.
    pub fn is_cut(&self) -> bool {
        self.steps > self.budget
    }

    fn random_byte(&mut self) -> u8 {
        self.rng.next().to_le_bytes()[0]
    }
}

impl<F: Flash> Flash for CutFlash<F> {
    fn slot_len(&self) -> usize {
        self.inner.slot_len()
    }

    fn read(&self, slot: usize, offset: usize, buf: &mut [u8]) -> Result<(), FlashError> {
        self.inner.read(slot, offset, buf)
    }

    fn erase(&mut self, slot: usize) -> Result<(), FlashError> {
        if self.steps < self.budget {
            self.steps += 1;
            return self.inner.erase(slot);
        }
        let first = self.steps == self.budget;
        self.steps = self.budget + 1;
        match self.mode {
            Cut::Silent => Ok(()),
            Cut::Clean => Err(FlashError::PowerLost),
            Cut::Partial => {
                if first {
                    // A partial erase: random bits of the slot went to 1. NOR cannot set
                    // bits by programming, so the model saves the image, erases and
                    // programs the damaged image back (this is the model, not the protocol).
                    let mut saved = SavedSlot::new();
                    let n = self.inner.slot_len().min(SAVED_MAX);
                    if self.inner.read(slot, 0, &mut saved.bytes[..n]).is_ok() {
                        for i in 0..n {
                            saved.bytes[i] |= self.random_byte() & self.random_byte();
                        }
                        saved.len = n;
                    }
                    let _ = self.inner.erase(slot);
                    let _ = self.inner.program(slot, 0, &saved.bytes[..saved.len]);
                }
                Err(FlashError::PowerLost)
            }
        }
    }

    fn program(&mut self, slot: usize, offset: usize, bytes: &[u8]) -> Result<(), FlashError> {
        let left = self.budget.saturating_sub(self.steps);
        if (bytes.len() as u64) <= left {
            self.steps += bytes.len() as u64;
            return self.inner.program(slot, offset, bytes);
        }
        let ok = left as usize;
        let first = self.steps <= self.budget;
        self.steps = self.budget + 1;
        if ok > 0 {
            self.inner.program(slot, offset, &bytes[..ok])?;
        }
        match self.mode {
            Cut::Silent => Ok(()),
            Cut::Clean => Err(FlashError::PowerLost),
            Cut::Partial => {
                if first && let Some(&v) = bytes.get(ok) {
                    // Some of the bits this byte clears were cleared.
                    let cleared = !v & self.random_byte();
                    let _ = self.inner.program(slot, offset + ok, &[!cleared]);
                }
                Err(FlashError::PowerLost)
            }
        }
    }
}

/// A slot image held while a partial erase is simulated (no alloc: fixed capacity, large
/// enough for a 16 KiB sector; anything beyond is left erased).
struct SavedSlot {
    bytes: [u8; SAVED_MAX],
    len: usize,
}

const SAVED_MAX: usize = 16 * 1024;

impl SavedSlot {
    fn new() -> Self {
        Self {
            bytes: [0xFF; SAVED_MAX],
            len: 0,
        }
    }
}
