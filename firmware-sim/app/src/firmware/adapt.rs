//! Adaptation: one slice of the fine-tuning step per tick, and the divergence guard around it
//! (module docs of [`super`], "Divergence guard"): the return window, rollbacks, the acting
//! average and the factory reload.

use super::Firmware;
use super::config::GUARD_MAX;
use crate::blob::{self, Target};
use crate::board::Board;
use crate::event::Event;
use crate::status::{Mode, RollbackCause, SafeReason};
use faultflow_core::device::DeviceFlowNet;
use faultflow_core::{FineTuneError, Params, SliceOutcome};
use heapless::HistoryBuf;

/// The divergence guard's window: the returns of the episodes since the fault or the last
/// rollback (the newest [`GUARD_MAX`]), and how many were written since boot.
pub(super) struct ReturnWindow {
    returns: HistoryBuf<f32, GUARD_MAX>,
    written: u32,
}

impl ReturnWindow {
    /// Empty, as at boot.
    pub(super) const fn new() -> Self {
        Self {
            returns: HistoryBuf::new(),
            written: 0,
        }
    }

    /// Judges afresh: the next mean needs new returns (the count since boot stays).
    pub(super) fn clear(&mut self) {
        self.returns.clear();
    }

    /// The return of the episode that just ended.
    pub(super) fn push(&mut self, ret: f32) {
        self.returns.write(ret);
        self.written = self.written.wrapping_add(1);
    }

    /// The mean of the newest `w` returns (`w` in `1..=GUARD_MAX`), once there are `w`.
    ///
    /// They are summed in the order of the `w`-slot ring this window replaced (the return
    /// written `n`-th since boot in slot `n mod w`, slots in order), so the means, and what
    /// the guard decides from them, are bit for bit the same.
    pub(super) fn mean(&self, w: usize) -> Option<f32> {
        let len = self.returns.len();
        if w == 0 || len < w {
            return None;
        }
        let last = self.returns.oldest_ordered().skip(len - w);
        // Position of slot 0 among the last `w`, oldest first.
        let s = (w - self.written as usize % w) % w;
        let sum = last.clone().skip(s).chain(last.take(s)).sum::<f32>();
        Some(sum / w as f32)
    }
}

impl Firmware {
    pub(super) fn guard_return<B: Board>(&mut self, board: &mut B, ret: f32) {
        self.recent.push(ret);
        let Some(mean) = self.recent.mean(self.cfg.guard_window as usize) else {
            return;
        };
        let relative = self.cfg.return_drop.is_finite();
        // NaN mean (a NaN return) counts as a collapse too.
        let cause = if mean.is_nan() || mean < self.cfg.return_floor {
            Some(RollbackCause::ReturnCollapse)
        } else if relative && mean < self.best_recent - self.cfg.return_drop {
            Some(RollbackCause::ReturnDrop)
        } else {
            None
        };
        if let Some(cause) = cause {
            self.counters.collapse_rollbacks += 1;
            self.rollback(board, cause);
            return;
        }
        let snapshot = if relative {
            mean > self.best_recent
        } else {
            self.episode.is_multiple_of(self.cfg.snapshot_every.max(1))
        };
        if snapshot && self.adapter.flow.all_finite() {
            self.best_recent = self.best_recent.max(mean);
            // With the acting average, last-good *is* the average (kept up to date by every
            // update); a snapshot then only schedules its persistence.
            if !self.averaging() {
                self.last_good.copy_from(&self.adapter.flow);
            }
            board.log(&Event::Snapshot {
                episode: self.episode,
            });
            self.last_good_changed(board, true);
        }
    }

    /// True when the selection acts with the Polyak average in `last_good`.
    pub(super) fn averaging(&self) -> bool {
        self.cfg.act_average > 0.0 && self.mode == Mode::Adapting
    }

    /// `last_good ← d·last_good + (1 − d)·flow` (the acting average), after an update.
    pub(super) fn update_average<B: Board>(&mut self, board: &mut B) {
        let d = self.cfg.act_average;
        for i in 0..DeviceFlowNet::BLOCKS {
            let src = self.adapter.flow.block(i);
            for (g, x) in self.last_good.block_mut(i).iter_mut().zip(src) {
                *g = d * *g + (1.0 - d) * *x;
            }
        }
        // A running flash write of the old average starts over with the new one.
        self.last_good_changed(board, false);
    }

    /// The acting average itself failed (it scored badly, or its flows overflow): the factory
    /// flow weights from the blob in flash go back into it (and into the fine-tuned ones).
    pub(super) fn reload_factory<B: Board>(&mut self, board: &mut B) {
        let a = &mut self.adapter;
        if blob::load_into(
            board.model_blob(),
            &mut a.flow,
            &mut a.retrieval,
            Target::Both,
        )
        .is_ok()
        {
            self.last_good.copy_from(&self.adapter.flow);
            self.last_good_changed(board, false);
        } else {
            self.enter_safe(board, SafeReason::Policy);
        }
    }

    pub(super) fn rollback<B: Board>(&mut self, board: &mut B, cause: RollbackCause) {
        let returns = matches!(
            cause,
            RollbackCause::ReturnCollapse | RollbackCause::ReturnDrop
        );
        if returns && self.averaging() {
            self.reload_factory(board);
        }
        let a = &mut self.adapter;
        a.flow.copy_from(&self.last_good);
        a.tuner.reset();
        if !a.retrieval.all_finite() {
            self.counters.retrieval_reloads += 1;
            if blob::load_into(
                board.model_blob(),
                &mut a.flow,
                &mut a.retrieval,
                Target::RetrievalOnly,
            )
            .is_err()
            {
                self.enter_safe(board, SafeReason::Policy);
            }
        }
        // Judge the restored weights on fresh episodes only.
        self.recent.clear();
        self.counters.rollbacks += 1;
        board.log(&Event::RolledBack {
            cause,
            count: self.counters.rollbacks,
        });
    }

    pub(super) fn adapt_slice<B: Board>(&mut self, board: &mut B) {
        let a = &mut self.adapter;
        if !a.tuner.in_progress() {
            // Steps start on an episode's first tick (see the module docs), or every k ticks.
            let k = self.cfg.step_interval_ticks as usize;
            let start = if k == 0 {
                self.t == 1
            } else {
                self.t.saturating_sub(1).is_multiple_of(k)
            };
            if !start || a.replay.len() < self.cfg.min_episodes.max(1) as usize {
                return;
            }
            if let Err(e) = a.tuner.begin(&self.cfg.fine_tune, &a.replay, &mut self.rng) {
                self.counters.tune_errors += 1;
                board.log(&Event::TuneError(e));
                return;
            }
        }
        let result = a.tuner.run_slice(
            &self.cfg.fine_tune,
            &mut a.flow,
            &mut a.retrieval,
            &a.replay,
            self.cfg.slice_flop,
        );
        match result {
            Ok(SliceOutcome::Running { .. }) => {}
            Ok(SliceOutcome::Done(stats)) => {
                self.counters.updates += 1;
                board.log(&Event::Update {
                    count: self.counters.updates,
                    flow_loss: stats.flow_loss,
                    retrieval_loss: stats.retrieval_loss,
                });
                if !self.adapter.flow.all_finite() {
                    self.rollback(board, RollbackCause::NonFiniteWeights);
                } else if !self.adapter.retrieval.all_finite() {
                    // The acting network is fine; only the retrieval one needs its factory
                    // weights back.
                    self.rollback(board, RollbackCause::NonFiniteWeights);
                } else if self.cfg.act_average > 0.0 {
                    self.update_average(board);
                }
            }
            Err(FineTuneError::NonFiniteLoss) => self.rollback(board, RollbackCause::NonFiniteLoss),
            Err(FineTuneError::Optimiser(_)) => {
                self.rollback(board, RollbackCause::NonFiniteGradient)
            }
            Err(e) => {
                self.counters.tune_errors += 1;
                board.log(&Event::TuneError(e));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::SplitMix64;

    /// The ring the window replaced, as it was: `w` slots, a head that only a boot resets.
    struct OldRing {
        recent: [f32; GUARD_MAX],
        len: usize,
        head: usize,
    }

    impl OldRing {
        fn push(&mut self, ret: f32, w: usize) -> Option<f32> {
            self.recent[self.head] = ret;
            self.head = (self.head + 1) % w;
            self.len = (self.len + 1).min(w);
            (self.len == w).then(|| self.recent.iter().take(w).sum::<f32>() / w as f32)
        }
    }

    #[test]
    fn means_are_the_old_rings_bit_for_bit() {
        let mut rng = SplitMix64::new(16);
        for w in 1..=GUARD_MAX {
            let mut old = OldRing {
                recent: [0.0; GUARD_MAX],
                len: 0,
                head: 0,
            };
            let mut new = ReturnWindow::new();
            for i in 0..400 {
                // Returns of very different sizes, so the summation order shows in the bits.
                let r = (rng.unit_f32() - 0.5) * [1e-3, 1.0, 1e4][i % 3];
                new.push(r);
                let (a, b) = (old.push(r, w), new.mean(w));
                assert_eq!(
                    a.map(f32::to_bits),
                    b.map(f32::to_bits),
                    "w {w}, return {i}"
                );
                if rng.below(23) == 0 {
                    // A rollback or the fault: judge afresh.
                    old.len = 0;
                    new.clear();
                }
            }
        }
    }
}
