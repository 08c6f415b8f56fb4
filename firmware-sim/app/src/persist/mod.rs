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
//! `format`: the slot format ([`SlotHeader`], [`SlotError`], the constants); `read`: the
//! boot's checks and load ([`validate`], [`scan`], [`newest`], [`load`], [`restore`]);
//! `flash`: the [`Flash`] trait, its RAM and power-cut models; `writer`: the incremental
//! [`SlotWriter`].

mod flash;
mod format;
mod read;
mod writer;

pub use flash::{Cut, CutFlash, Flash, FlashError, RamFlash, SLOTS};
pub use format::{
    COMMIT, DEVICE_SLOT_LEN, HEADER_LEN, MAGIC, SlotError, SlotHeader, VERSION, slot_bytes,
    write_steps,
};
pub use read::{Restore, load, newest, restore, scan, validate};
pub use writer::{SlotWriter, StartError, WriteProgress};

/// The RAM model of the device's two slots (32 KiB: on the desktop, not on the chip).
pub type DeviceFlash = RamFlash<DEVICE_SLOT_LEN>;
