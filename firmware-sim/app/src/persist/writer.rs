//! Writing a slot a few bytes per tick: [`SlotWriter`] runs the commit protocol (module
//! docs of [`super`]) in steps, within a byte budget each.

use super::flash::{Flash, FlashError};
use super::format::{COMMIT_AT, CRC, HEADER_LEN, NoParams, SlotHeader, slot_bytes};
use super::read::walk_payload;
use faultflow_core::Params;

/// Why a write could not start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StartError {
    /// A write is in progress.
    Busy,
    /// The newest slot's sequence number is `u32::MAX` (never reached in practice).
    SequenceExhausted,
    /// The snapshot does not fit a slot.
    TooLarge,
}

impl core::fmt::Display for StartError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Busy => "a write is in progress",
            Self::SequenceExhausted => "sequence numbers exhausted",
            Self::TooLarge => "the network does not fit a slot",
        })
    }
}

/// What a [`SlotWriter::step`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WriteProgress {
    /// Nothing to do.
    Idle,
    /// Still writing.
    Running,
    /// The slot is committed.
    Done {
        /// The slot written.
        slot: u8,
        /// Its sequence number.
        seq: u32,
    },
    /// The write was abandoned (the slot is left invalid; the other is intact).
    Failed {
        /// The slot that was being written.
        slot: u8,
        /// Why.
        error: FlashError,
    },
}

enum Job {
    Idle,
    Erase,
    Payload {
        offset: usize,
        crc: crc::Digest<'static, u32>,
    },
    Verify {
        crc: u32,
    },
    Header {
        bytes: [u8; HEADER_LEN],
        offset: usize,
    },
}

/// The incremental slot writer: [`start`](Self::start) once, then [`step`](Self::step) once
/// per tick with that tick's byte budget until it is done. The snapshot passed to every step
/// must be the same (call [`restart`](Self::restart) when it changes). Holds no copy of the
/// weights: ≈ 100 bytes.
pub struct SlotWriter {
    job: Job,
    slot: u8,
    seq: u32,
    fingerprint: u32,
    newest: Option<(u8, u32)>,
}

impl Default for SlotWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl SlotWriter {
    /// Idle, no slot known.
    pub const fn new() -> Self {
        Self {
            job: Job::Idle,
            slot: 0,
            seq: 0,
            fingerprint: 0,
            newest: None,
        }
    }

    /// Forgets any write and sets what the boot found: the factory fingerprint and the
    /// newest valid slot `(slot, seq)`.
    pub fn reset(&mut self, fingerprint: u32, newest: Option<(u8, u32)>) {
        self.job = Job::Idle;
        self.fingerprint = fingerprint;
        self.newest = newest;
    }

    /// The newest committed slot `(slot, seq)` known to the writer.
    pub fn newest(&self) -> Option<(u8, u32)> {
        self.newest
    }

    /// True while a write is in progress.
    pub fn busy(&self) -> bool {
        !matches!(self.job, Job::Idle)
    }

    /// Starts writing a snapshot of `params` scalars into the slot that does not hold the
    /// newest copy. Returns that slot and the sequence number it will get.
    pub fn start(&mut self, flash: &dyn Flash, params: usize) -> Result<(u8, u32), StartError> {
        if self.busy() {
            return Err(StartError::Busy);
        }
        if slot_bytes(params) > flash.slot_len() || u32::try_from(4 * params).is_err() {
            return Err(StartError::TooLarge);
        }
        let (slot, seq) = match self.newest {
            None => (0, 1),
            Some((s, q)) => (
                1 - s.min(1),
                q.checked_add(1).ok_or(StartError::SequenceExhausted)?,
            ),
        };
        self.slot = slot;
        self.seq = seq;
        self.job = Job::Erase;
        Ok((slot, seq))
    }

    /// Begins the running write again from the erase (the snapshot changed under it).
    pub fn restart(&mut self) {
        if self.busy() {
            self.job = Job::Erase;
        }
    }

    /// Abandons the running write (the slot is left invalid).
    pub fn abort(&mut self) {
        self.job = Job::Idle;
    }

    /// Does at most `budget` bytes of work (rounded down to whole words, at least one word;
    /// the erase and the read-back are one step each).
    pub fn step<P: Params<f32>>(
        &mut self,
        flash: &mut dyn Flash,
        snapshot: &P,
        budget: usize,
    ) -> WriteProgress {
        let slot = self.slot;
        let s = usize::from(slot);
        let budget = (budget & !3).max(4);
        let len = 4 * snapshot.param_count();
        let fail = |w: &mut Self, error| {
            w.job = Job::Idle;
            // The slot may have been erased: it is no longer a valid copy.
            if w.newest.is_some_and(|(n, _)| n == slot) {
                w.newest = None;
            }
            WriteProgress::Failed { slot, error }
        };
        match &mut self.job {
            Job::Idle => return WriteProgress::Idle,
            Job::Erase => {
                if let Err(e) = flash.erase(s) {
                    return fail(self, e);
                }
                self.job = Job::Payload {
                    offset: 0,
                    crc: CRC.digest(),
                };
            }
            Job::Payload { offset, crc } => {
                let end = (*offset + budget).min(len);
                let mut buf = [0u8; 64];
                while *offset < end {
                    let n = (end - *offset).min(buf.len());
                    let chunk = &mut buf[..n];
                    for (k, w) in chunk.chunks_exact_mut(4).enumerate() {
                        let v = snapshot.get(*offset / 4 + k).unwrap_or(f32::NAN);
                        w.copy_from_slice(&v.to_le_bytes());
                    }
                    if let Err(e) = flash.program(s, HEADER_LEN + *offset, chunk) {
                        return fail(self, e);
                    }
                    crc.update(chunk);
                    *offset += n;
                }
                if *offset >= len {
                    let crc = crc.clone().finalize();
                    self.job = Job::Verify { crc };
                }
            }
            Job::Verify { crc } => {
                let h = SlotHeader {
                    seq: self.seq,
                    payload_len: len as u32,
                    payload_crc: *crc,
                    fingerprint: self.fingerprint,
                };
                // Read back; a weight that is not finite in the snapshot is refused here too
                // (the boot would refuse the slot anyway).
                if walk_payload::<NoParams>(flash, s, &h, None).is_err() {
                    return fail(self, FlashError::Verify);
                }
                self.job = Job::Header {
                    bytes: h.encode(),
                    offset: 0,
                };
            }
            Job::Header { bytes, offset } => {
                // Bytes 0..28 first, the commit word in a program of its own, last.
                let stop = if *offset < COMMIT_AT {
                    COMMIT_AT
                } else {
                    HEADER_LEN
                };
                let end = (*offset + budget).min(stop);
                let chunk = &bytes[*offset..end];
                if let Err(e) = flash.program(s, *offset, chunk) {
                    return fail(self, e);
                }
                *offset = end;
                if end == HEADER_LEN {
                    self.job = Job::Idle;
                    self.newest = Some((slot, self.seq));
                    return WriteProgress::Done {
                        slot,
                        seq: self.seq,
                    };
                }
            }
        }
        WriteProgress::Running
    }

    /// Runs a whole write synchronously (tests, tools): `start` then `step` until done. A
    /// refused start is reported as [`FlashError::OutOfRange`].
    pub fn write_all<P: Params<f32>>(
        &mut self,
        flash: &mut dyn Flash,
        snapshot: &P,
        budget: usize,
    ) -> Result<(u8, u32), FlashError> {
        self.start(flash, snapshot.param_count())
            .map_err(|_| FlashError::OutOfRange)?;
        loop {
            match self.step(flash, snapshot, budget) {
                WriteProgress::Running => {}
                WriteProgress::Done { slot, seq } => return Ok((slot, seq)),
                WriteProgress::Failed { error, .. } => return Err(error),
                WriteProgress::Idle => return Err(FlashError::Device),
            }
        }
    }
}
