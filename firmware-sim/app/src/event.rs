//! Log records. Small `Copy` values so a sink can print or drop them inside a tick without
//! allocating; `Display` gives one human-readable line each.

use crate::persist::{FlashError, SlotError, StartError};
use crate::sensor::Rejection;
use crate::status::{BootSource, RollbackCause, SafeReason};
use core::fmt;
use faultflow_core::FineTuneError;

/// Something the firmware reports.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    /// The blob was verified and the networks loaded.
    Booted {
        /// Parameters of the flow network.
        flow_params: u32,
        /// Parameters of the retrieval network.
        retrieval_params: u32,
        /// Candidates `M` per action selection.
        candidates: u32,
        /// Fine-tuning FLOPs per tick.
        slice_flop: u64,
        /// Where the flow network's weights came from.
        from: BootSource,
    },
    /// A flash slot was not loaded at boot (never fatal: the other slot or the factory blob
    /// is used).
    SlotRejected {
        /// The slot.
        slot: u8,
        /// Why.
        reason: SlotError,
    },
    /// The flow network was restored from a flash slot at boot.
    Restored {
        /// The slot.
        slot: u8,
        /// Its sequence number.
        seq: u32,
    },
    /// A write of the last-good flow network to flash began.
    PersistStarted {
        /// The slot being written.
        slot: u8,
        /// The sequence number it will get.
        seq: u32,
    },
    /// A flash write could not start (nothing was written).
    PersistRefused(StartError),
    /// The last-good copy changed under a running write: the write began again.
    PersistRestarted,
    /// A slot write completed and is committed.
    Persisted {
        /// The slot.
        slot: u8,
        /// Its sequence number.
        seq: u32,
    },
    /// A slot write was abandoned (that slot is invalid; the other is intact).
    PersistFailed {
        /// The slot.
        slot: u8,
        /// Why.
        error: FlashError,
    },
    /// The firmware entered safe mode (zero torque from now on).
    SafeMode(SafeReason),
    /// A sensor reading was not used (zero torque this tick).
    SensorRejected(Rejection),
    /// The clock was this far from the tick's start (µs; negative: it went back), so the
    /// tick schedule restarted from it.
    ClockResync {
        /// Clock minus the tick's scheduled start.
        late_us: i64,
    },
    /// The fault input went high.
    FaultAnnounced {
        /// Episode (0-based) during which it was seen.
        episode: u32,
        /// Episodes kept in the replay ring (0 when it was cleared).
        replay_kept: u32,
    },
    /// The firmware's change detector alarmed: the arm no longer moves as its model of it
    /// says (no one announced anything).
    FaultDetected {
        /// Episode (0-based) of the alarm.
        episode: u32,
        /// Command of that episode after which the alarming reading came.
        tick: u32,
        /// Alarms so far.
        count: u32,
    },
    /// The fine-tuning fallback started: after a fault, the identified model still left
    /// this much unexplained ([`FirmwareConfig::fallback`]).
    ///
    /// [`FirmwareConfig::fallback`]: crate::FirmwareConfig::fallback
    FineTuneStarted {
        /// Episode (0-based) after which it started.
        episode: u32,
        /// That episode's [`EpisodeReport::residual`].
        residual: f32,
    },
    /// An episode ended.
    Episode(EpisodeReport),
    /// A fine-tuning update completed.
    Update {
        /// Updates so far.
        count: u32,
        /// Flow-matching loss before the update.
        flow_loss: f32,
        /// Retrieval MSE before the update.
        retrieval_loss: f32,
    },
    /// The divergence guard restored the last-good flow network.
    RolledBack {
        /// Why.
        cause: RollbackCause,
        /// Rollbacks so far.
        count: u32,
    },
    /// The last-good copy was refreshed from the current flow network.
    Snapshot {
        /// Episode after which it was taken.
        episode: u32,
    },
    /// A fine-tuning step failed for a reason that is not divergence (it is retried).
    TuneError(FineTuneError),
}

impl fmt::Display for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Booted {
                flow_params,
                retrieval_params,
                candidates,
                slice_flop,
                from,
            } => write!(
                f,
                "boot: blob ok, flow {flow_params} + retrieval {retrieval_params} params, \
                 M = {candidates}, {slice_flop} fine-tuning FLOP/tick, flow weights from {from}"
            ),
            Self::SlotRejected { slot, reason } => {
                write!(f, "flash slot {slot} not loaded: {reason}")
            }
            Self::Restored { slot, seq } => {
                write!(
                    f,
                    "flow network restored from flash slot {slot} (seq {seq})"
                )
            }
            Self::PersistStarted { slot, seq } => {
                write!(
                    f,
                    "writing last-good weights to flash slot {slot} (seq {seq})"
                )
            }
            Self::PersistRefused(e) => write!(f, "flash write not started: {e}"),
            Self::PersistRestarted => {
                f.write_str("last-good weights changed during a flash write: write restarted")
            }
            Self::Persisted { slot, seq } => {
                write!(
                    f,
                    "last-good weights committed to flash slot {slot} (seq {seq})"
                )
            }
            Self::PersistFailed { slot, error } => {
                write!(f, "flash write of slot {slot} abandoned: {error}")
            }
            Self::SafeMode(r) => write!(f, "SAFE MODE (zero torque): {r}"),
            Self::SensorRejected(r) => write!(f, "sensor reading rejected: {r}"),
            Self::ClockResync { late_us } => {
                write!(f, "clock jumped by {late_us} us; tick schedule restarted")
            }
            Self::FaultAnnounced {
                episode,
                replay_kept,
            } => write!(
                f,
                "fault announced in episode {episode}; adapting, {replay_kept} episodes kept"
            ),
            Self::FaultDetected {
                episode,
                tick,
                count,
            } => write!(
                f,
                "fault detected in episode {episode} at tick {tick} (alarm {count}): \
                 the arm moves unlike its model"
            ),
            Self::FineTuneStarted { episode, residual } => write!(
                f,
                "fine-tuning fallback started after episode {episode}: the identified model \
                 leaves a residual of {residual:.2}"
            ),
            Self::Episode(e) => write!(
                f,
                "episode {} return {:.3} final distance {:.4} residual {:.2} updates {} \
                 rollbacks {}",
                e.index, e.dense_return, e.final_distance, e.residual, e.updates, e.rollbacks
            ),
            Self::Update {
                count,
                flow_loss,
                retrieval_loss,
            } => write!(
                f,
                "update {count}: flow loss {flow_loss:.4e}, retrieval loss {retrieval_loss:.4e}"
            ),
            Self::RolledBack { cause, count } => {
                write!(
                    f,
                    "divergence guard: {cause}; last-good weights restored ({count} so far)"
                )
            }
            Self::Snapshot { episode } => {
                write!(f, "last-good weights refreshed after episode {episode}")
            }
            Self::TuneError(e) => write!(f, "fine-tuning step abandoned: {e}"),
        }
    }
}

/// The end of one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeReport {
    /// Episode number since boot (0-based).
    pub index: u32,
    /// Dense return `Σ (−d(s_t) − |a_t|²)` of the commands sent.
    pub dense_return: f32,
    /// Fingertip-target distance at the end.
    pub final_distance: f32,
    /// Fine-tuning updates so far.
    pub updates: u32,
    /// Rollbacks so far.
    pub rollbacks: u32,
    /// True when the fault had been announced before this episode ended.
    pub after_fault: bool,
    /// The identifier's mean normalised prediction error over the episode's transitions
    /// (each capped at the detector's cap): ≈ 1 while its model explains the arm, 0 when it
    /// judged none (detection off). What decides the fine-tuning fallback.
    pub residual: f32,
}
