//! The firmware's side of persistence (module docs of [`super`], "Persistence"): which
//! flash slot it boots, and when and how it writes the last-good copy.

use super::Firmware;
use crate::blob;
use crate::board::Board;
use crate::event::Event;
use crate::persist::{self, WriteProgress};
use crate::status::BootSource;
use faultflow_core::device::DeviceFlowNet;

impl Firmware {
    /// Overlays the newest valid flash slot's flow weights on the factory ones just loaded
    /// (when persistence is on and the board has flash). Invalid slots are logged and skipped;
    /// nothing here can enter safe mode. Runs in `boot`, after `reset_bookkeeping` (which
    /// set the boot source to the factory blob and cleared the write schedule).
    pub(super) fn restore<B: Board>(&mut self, board: &mut B) {
        let fingerprint = blob::fingerprint(board.model_blob()).unwrap_or(0);
        self.persist.reset(fingerprint, None);
        if !self.cfg.persist {
            return;
        }
        // Into the last-good buffer first: the acting network only changes on success (the
        // caller then copies the acting network into last-good).
        let a = &mut self.adapter;
        let Some(r) = board
            .flash()
            .map(|f| persist::restore(f, fingerprint, &mut a.flow, &mut self.last_good))
        else {
            return;
        };
        self.persist.reset(fingerprint, r.newest);
        for (slot, v) in r.slots.iter().enumerate() {
            if let Err(reason) = v {
                if *reason != persist::SlotError::Empty {
                    self.counters.slots_invalid += 1;
                }
                board.log(&Event::SlotRejected {
                    slot: slot as u8,
                    reason: *reason,
                });
            }
        }
        if let (Some((slot, _)), Some(reason)) = (r.newest, r.load_error) {
            // It changed between the scan and the load (an unstable read): the factory
            // weights stay.
            self.counters.slots_invalid += 1;
            board.log(&Event::SlotRejected { slot, reason });
        }
        if let Some((slot, seq)) = r.loaded {
            self.boot_source = BootSource::Slot { slot, seq };
            board.log(&Event::Restored { slot, seq });
        }
    }

    /// Where the flow weights came from at boot.
    pub fn boot_source(&self) -> BootSource {
        self.boot_source
    }

    /// True while a flash write is in progress.
    pub fn persisting(&self) -> bool {
        self.persist.busy()
    }

    /// The last-good copy changed: a running flash write begins again (it must write one
    /// consistent snapshot); with `write`, a new write starts if persistence allows it.
    pub(super) fn last_good_changed<B: Board>(&mut self, board: &mut B, write: bool) {
        if self.persist.busy() {
            self.persist.restart();
            self.counters.persist_restarts += 1;
            board.log(&Event::PersistRestarted);
            return;
        }
        if !write || !self.cfg.persist {
            return;
        }
        if let Some(e) = self.last_persist_episode
            && self.episode.saturating_sub(e) < self.cfg.persist_every
        {
            return;
        }
        let Some(started) = board
            .flash()
            .map(|f| self.persist.start(f, DeviceFlowNet::PARAMS))
        else {
            return;
        };
        self.last_persist_episode = Some(self.episode);
        match started {
            Ok((slot, seq)) => board.log(&Event::PersistStarted { slot, seq }),
            Err(e) => {
                self.counters.persist_failures += 1;
                board.log(&Event::PersistRefused(e));
            }
        }
    }

    /// One tick's share of a running flash write.
    pub(super) fn persist_step<B: Board>(&mut self, board: &mut B) {
        let budget = self.cfg.persist_bytes_per_tick as usize;
        let progress = match board.flash() {
            Some(f) => self.persist.step(f, &self.last_good, budget),
            None => {
                self.persist.abort();
                return;
            }
        };
        match progress {
            WriteProgress::Done { slot, seq } => {
                self.counters.persist_writes += 1;
                board.log(&Event::Persisted { slot, seq });
            }
            WriteProgress::Failed { slot, error } => {
                self.counters.persist_failures += 1;
                board.log(&Event::PersistFailed { slot, error });
            }
            WriteProgress::Idle | WriteProgress::Running => {}
        }
    }
}
