//! The firmware's state as it reports it: its [`Mode`] (and why it is in safe mode), its
//! [`Counters`], where its flow weights came from at boot, why the guard rolled back. Shared
//! by the firmware, its log records ([`crate::event`]) and the boards; it needs only the
//! blob's and the sensors' errors, so no module it serves is imported here.

use crate::blob::BlobError;
use crate::sensor::Rejection;
use core::fmt;

/// Why the firmware is in safe mode (zero torque on every tick until reset).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SafeReason {
    /// The model blob did not load.
    Blob(BlobError),
    /// The configuration is invalid.
    Config(&'static str),
    /// Too many consecutive sensor readings were rejected.
    Sensors(Rejection),
    /// The networks are broken and could not be restored.
    Policy,
}

impl fmt::Display for SafeReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Blob(e) => write!(f, "model blob refused: {e}"),
            Self::Config(e) => write!(f, "invalid configuration: {e}"),
            Self::Sensors(r) => write!(f, "sensors keep failing: {r}"),
            Self::Policy => f.write_str("networks are not finite and could not be restored"),
        }
    }
}

/// Why the divergence guard fired.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RollbackCause {
    /// A step's loss became NaN or infinite.
    NonFiniteLoss,
    /// A step's gradient became NaN or infinite.
    NonFiniteGradient,
    /// The flow network holds or produces a NaN or infinity.
    NonFiniteWeights,
    /// The recent mean return fell below the floor.
    ReturnCollapse,
    /// The recent mean return fell more than `return_drop` below the best since the fault.
    ReturnDrop,
}

impl fmt::Display for RollbackCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::NonFiniteLoss => "non-finite loss",
            Self::NonFiniteGradient => "non-finite gradient",
            Self::NonFiniteWeights => "non-finite flow network",
            Self::ReturnCollapse => "recent return below floor",
            Self::ReturnDrop => "recent return dropped below the best",
        })
    }
}

/// Where the flow network's weights came from at boot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BootSource {
    /// The factory blob (no valid flash slot, no flash, or persistence off).
    Factory,
    /// A flash slot written by an earlier run.
    Slot {
        /// The slot.
        slot: u8,
        /// Its sequence number.
        seq: u32,
    },
}

impl fmt::Display for BootSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Factory => f.write_str("the factory blob"),
            Self::Slot { slot, seq } => write!(f, "flash slot {slot} (seq {seq})"),
        }
    }
}

/// What the firmware is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Not booted yet.
    Off,
    /// Controlling with the loaded networks.
    Control,
    /// Controlling and fine-tuning.
    Adapting,
    /// Zero torque.
    Safe(SafeReason),
}

/// Event counters (everything the firmware counts, for logs and tests).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Ticks run.
    pub ticks: u64,
    /// Sensor readings rejected.
    pub rejected_readings: u32,
    /// Of which NaN or infinite.
    pub non_finite_readings: u32,
    /// Of which stuck (unchanged while the motors drove the arm).
    pub stuck_readings: u32,
    /// Of which jumps (angles further than the velocities allow).
    pub jump_readings: u32,
    /// Times the clock jumped and the tick schedule was reset to it.
    pub clock_resyncs: u32,
    /// Ticks where no action could be selected (zero torque was sent).
    pub failed_selections: u32,
    /// Completed fine-tuning updates.
    pub updates: u32,
    /// Divergence-guard rollbacks.
    pub rollbacks: u32,
    /// Of which for a collapsed (or, with the relative guard, dropped) return.
    pub collapse_rollbacks: u32,
    /// Retrieval network reloaded from the blob.
    pub retrieval_reloads: u32,
    /// Steps abandoned for other reasons (e.g. a sampled episode overwritten).
    pub tune_errors: u32,
    /// Episodes recorded into the ring.
    pub episodes_recorded: u32,
    /// Episodes not recorded because a running step reads the slot they would evict.
    pub episodes_skipped: u32,
    /// Slices skipped because the tick had too little time left.
    pub late_slices: u32,
    /// Ticks that ended after their deadline.
    pub overruns: u32,
    /// Flash slots found invalid at boot (not counting empty ones).
    pub slots_invalid: u32,
    /// Flash writes committed.
    pub persist_writes: u32,
    /// Flash writes abandoned or refused.
    pub persist_failures: u32,
    /// Flash writes begun again because the last-good copy changed under them.
    pub persist_restarts: u32,
    /// Ticks whose command the planner chose.
    pub planned_ticks: u32,
    /// Ticks the planner could not plan (the proposal was sent).
    pub plan_failures: u32,
    /// The first episode fine-tuned by the fallback ([`AdaptWhen::Unexplained`]); 0 while it
    /// has not started.
    ///
    /// [`AdaptWhen::Unexplained`]: crate::AdaptWhen::Unexplained
    pub fallback_episode: u32,
}

impl Counters {
    /// All zero (a fresh boot).
    pub const ZERO: Self = Self {
        ticks: 0,
        rejected_readings: 0,
        non_finite_readings: 0,
        stuck_readings: 0,
        jump_readings: 0,
        clock_resyncs: 0,
        failed_selections: 0,
        updates: 0,
        rollbacks: 0,
        collapse_rollbacks: 0,
        retrieval_reloads: 0,
        tune_errors: 0,
        episodes_recorded: 0,
        episodes_skipped: 0,
        late_slices: 0,
        overruns: 0,
        slots_invalid: 0,
        persist_writes: 0,
        persist_failures: 0,
        persist_restarts: 0,
        planned_ticks: 0,
        plan_failures: 0,
        fallback_episode: 0,
    };
}
