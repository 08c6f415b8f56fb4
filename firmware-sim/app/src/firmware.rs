//! The control loop, the fault state machine, on-device adaptation with its divergence
//! guard, counters and safe mode.
//!
//! # One tick (20 ms of robot time)
//!
//! 1. Poll the fault input; on its rising edge latch it, keep or clear the replay ring
//!    ([`FirmwareConfig::keep_replay_on_fault`]: the study's `params+buffer` or `params`),
//!    snapshot the flow network as last-good and start adapting.
//! 2. Read and check the sensors ([`SensorLimits`]). A rejected reading is counted and
//!    logged, the motors get zero torque for this tick and the current episode is no
//!    longer recorded (its transition chain is broken). Too many in a row: safe mode.
//! 3. Complete the previous transition: dense reward `−d(s_t) − |a_t|²` for the episode
//!    return (the study's metric), and into the ring the **sparse** reward the fine-tuner
//!    trains on: 0, except `−d(s_{LEN−1})` on the last step (gym v2's pre-step distance,
//!    what the env reports as `reward_dist`).
//! 4. After the episode's last command: finish the episode (report, divergence guard),
//!    [`Board::new_episode`], read the first state of the next one.
//! 5. Select the action with the CFlowNet sampler, write it. Default: argmax over `M = 64`
//!    uniform candidates, then the flow-weighted mean of 32 more in a ±0.3 box around it
//!    ([`FirmwareConfig::refine`]), which scores better than argmax over 4096 candidates.
//! 6. Adaptation: one bounded slice of the sliced flow-matching step,
//!    [`FirmwareConfig::slice_flop`] FLOPs, when the board clock says there is time left.
//! 7. Persistence: a running flash write of the last-good copy programs
//!    [`FirmwareConfig::persist_bytes_per_tick`] more bytes, when there is time left
//!    (see [`persist`]).
//! 8. Wait for the next tick.
//!
//! # Persistence
//!
//! At boot the factory blob is loaded and verified, then the newest valid flash slot's flow
//! weights (if any, see [`persist`]) replace the factory flow network; every slot that is not
//! loaded is logged ([`Event::SlotRejected`]) and never causes safe mode. When the guard
//! refreshes the last-good copy, a write of it to the older slot starts (the first refresh
//! after boot, then at most every [`FirmwareConfig::persist_every`] episodes). The write reads
//! `last_good` as it programs; if `last_good` changes under it (the fault edge), it restarts.
//!
//! # Why the ring is not written while a step reads it
//!
//! A step reads `B` sampled episodes over many ticks (≈ 90 MFLOP in slices at H 56, about
//! two episodes). Starting an episode in a full ring evicts the oldest, which a running step
//! may be reading; the core would then abandon the step (`ReplayChanged`) and the work would
//! be lost. So minibatches leave out the ring's oldest episodes
//! ([`FineTuneConfig::spare_oldest`], 2 by default): the episodes recorded while a step runs
//! evict only episodes it does not read. An episode that would evict one it does read is not
//! recorded (counted in [`Counters::episodes_skipped`]; with the defaults it does not
//! happen), and a new step only starts on an episode's first tick.
//!
//! # Divergence guard
//!
//! The last-good copy is of the **flow network** (15,908 B at H 56), the one that acts; the
//! device has no retrieval network ([`faultflow_core::device::RETRIEVAL_HIDDEN`] = 0: the
//! observed-parent form never reads one). With a blob that carries one (another device
//! build), a retrieval network that ever holds a NaN or infinity gets its factory weights
//! back from the blob in flash (in place, no extra RAM).
//!
//! **Acting average** ([`FirmwareConfig::act_average`], on by default). While adapting, the
//! firmware acts with a Polyak average of the fine-tuned weights, and that average is what the
//! last-good buffer holds: every update folds the new weights into it, a snapshot only
//! schedules its flash write, and a rollback puts it back into the fine-tuned weights. When
//! the average itself fails (its flows overflow, or the return guard fires) the factory flow
//! weights are reloaded from the blob in flash into both. With the average off, last-good is
//! the snapshot described next.
//!
//! Rollback (restore last-good flow weights, reset the optimiser, abandon the step) when a
//! step's loss or gradient is non-finite, when the flow network produces a non-finite flow or
//! holds a non-finite weight, or when the mean dense return of the last
//! [`FirmwareConfig::guard_window`] episodes falls below [`FirmwareConfig::return_floor`].
//! The last-good copy is refreshed every [`FirmwareConfig::snapshot_every`] episodes while
//! the recent mean return is at or above the floor. Optionally
//! ([`FirmwareConfig::return_drop`]) the guard is relative: it keeps the weights of the best
//! recent mean since the fault and rolls back when the recent mean falls more than
//! `return_drop` below it.

use crate::blob::{self, BlobError, Target};
use crate::board::{Board, MotorCommand, Rejection, SensorLimits};
use crate::event::Event;
use crate::persist::{self, SlotWriter, WriteProgress};
use core::fmt;
use faultflow_core::bundle::ObsNorm;
use faultflow_core::device::{ACTION, DeviceFlowNet, DeviceRetrievalNet, EPISODE_LEN, STATE};
use faultflow_core::finetune::FineTuneConfig;
use faultflow_core::nn::AdamConfig;
use faultflow_core::{
    ActionBox, DeviceAdapter, DeviceBundle, FineTuneError, FlowForm, Params, SampleMode,
    SliceOutcome, SplitMix64, select_action_in,
};

/// Largest [`FirmwareConfig::guard_window`].
pub const GUARD_MAX: usize = 16;

/// When the firmware fine-tunes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdaptWhen {
    /// Never (the unadapted baseline).
    Never,
    /// From the fault announcement on (the study's on-device adaptation).
    AfterFault,
    /// Always (pre-training on the healthy arm with the very same loop).
    Always,
}

/// The terminal reward written into the ring (the only non-zero one; the fine-tuner's target
/// is `ln(1 + λ·max(0, reward_shift + r))`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StoredReward {
    /// `reward_dist` of the last step, `−d(s_{LEN−1})` (gym v2 pre-step distance): what the
    /// CFlowNets reference stores, and the study's sparse reward.
    SparseDist,
    /// The episode's mean dense reward `(1/LEN)·Σ (−d − |a|²)`: a recipe option that also
    /// charges the control cost the dense return charges (the sparse reward does not, which
    /// is one reason a CFlowNet learns saturating actions).
    MeanDense,
}

/// Everything that defines the firmware's behaviour apart from the blob.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirmwareConfig {
    /// Seed of every random draw (candidates, minibatches).
    pub seed: u64,
    /// Control period (µs); the env's is 20 ms.
    pub tick_us: u32,
    /// Candidates `M` per action selection; 0 takes the blob's `explore_candidates`.
    pub candidates: u32,
    /// How the action is picked from the candidates while controlling.
    pub mode: SampleMode,
    /// Argmax only: a local refinement, this many more candidates drawn in a box of
    /// half-width [`refine_width`](Self::refine_width) around the argmax, the better of the
    /// two acting (0: none). It buys the precision of a larger `M` for fewer evaluations.
    pub refine: u32,
    /// Half-width of the refinement box (clipped to the blob's action box).
    pub refine_width: f32,
    /// Act with the flow-weighted mean of the refinement's candidates (a soft argmax near
    /// the best action) instead of the better of the two argmaxes.
    pub refine_mean: bool,
    /// Act, while adapting, with a Polyak average of the fine-tuned flow weights instead of
    /// the weights themselves: after every update `last_good ← d·last_good + (1 − d)·flow`
    /// with this decay `d`, and the selection reads `last_good` (0: off, act with `flow`).
    ///
    /// Why: flow matching on the device's greedy episodes (a ring of 8, minibatches of 4,
    /// one update per two episodes) moves the raw weights off the host's Polyak-averaged blob
    /// into a fit of the last few episodes; on the healthy arm that alone costs ≈ 0.4 of
    /// return (final distance 4.2 → 5.7 cm) at lr 1e-4..1e-3, and the average of those
    /// weights does not (desktop board, 3 seeds: −0.4 → ≈ 0 at 0.995). The host exports an
    /// average for the same reason. It needs no new buffer: the average lives in the
    /// last-good copy, which is then both the restore point of the guard and what is
    /// persisted (module docs, "Divergence guard").
    pub act_average: f32,
    /// When to fine-tune.
    pub adapt: AdaptWhen,
    /// Keep the ring's pre-fault episodes at the announcement (`params+buffer`) or clear it
    /// (`params`).
    pub keep_replay_on_fault: bool,
    /// What the ring stores as the terminal reward.
    pub stored_reward: StoredReward,
    /// Fine-tuning hyperparameters (its action box and flow form are replaced by the blob's at
    /// boot: the loss must train the network in the form it is read in).
    pub fine_tune: FineTuneConfig<f32, ACTION>,
    /// Fine-tuning FLOPs per tick (at least one work unit runs per slice).
    pub slice_flop: u64,
    /// Skip a slice when less than this many µs are left before the tick's deadline.
    pub slice_reserve_us: u32,
    /// When a step may start: 0 = only on an episode's first tick (the device: see the
    /// module docs); `k > 0` = on every `k`-th tick of an episode (desktop pre-training with an
    /// unbounded slice, e.g. `k = 7` for the reference's one update per 7 env steps).
    pub step_interval_ticks: u32,
    /// Complete episodes in the ring before a step may start.
    pub min_episodes: u32,
    /// Roll back when the mean dense return of the last `guard_window` episodes is below.
    pub return_floor: f32,
    /// Relative guard: roll back when the recent mean return falls more than this below the
    /// best recent mean since the fault, and refresh last-good only at a new best (keeps the
    /// best weights seen). `f32::INFINITY` turns it off (then last-good is refreshed every
    /// [`snapshot_every`](Self::snapshot_every) episodes above the floor).
    pub return_drop: f32,
    /// Episodes averaged by the return guard (1..=[`GUARD_MAX`]).
    pub guard_window: u32,
    /// Refresh the last-good copy every this many episodes (when the return is above floor).
    pub snapshot_every: u32,
    /// Plausibility bounds of sensor readings.
    pub limits: SensorLimits,
    /// Consecutive rejected readings before safe mode.
    pub max_rejections: u32,
    /// Keep the last-good flow network in the board's flash ([`Board::flash`], two slots,
    /// see [`persist`]) and boot the newest valid slot. Off: flash is neither read nor written.
    pub persist: bool,
    /// Bytes a running flash write programs per tick, in the tick's idle time (rounded down to
    /// whole 32-bit words). A write must fit in one episode (checked at boot), so that the
    /// next snapshot, at an episode's end, never lands on a running write.
    pub persist_bytes_per_tick: u32,
    /// Episodes between the starts of two flash writes (0: every snapshot). The first
    /// snapshot after boot is always written. Flash wears: see [`PERSIST_EVERY_DEFAULT`].
    pub persist_every: u32,
}

/// Default flash budget per tick: 512 B = 128 words, 2.0 ms typical and 12.8 ms worst case
/// of programming on the STM32F405 (16 / 100 µs per word), 32 ticks per write of the
/// device's flow network (H 56: 15.9 KB; a write must fit in one 50-tick episode).
pub const PERSIST_BYTES_DEFAULT: u32 = 512;
/// Default spacing of flash writes: 500 episodes (500 s of robot time). A sector endures
/// 10,000 erase cycles (STM32F4 datasheet minimum) and the two slots alternate, so the
/// flash lasts ≈ 20,000 writes ≈ 116 days of continuous adaptation at this spacing (at one
/// write per 10-episode snapshot it would be ≈ 2.3 days).
pub const PERSIST_EVERY_DEFAULT: u32 = 500;

/// Firmware defaults for the STM32F405 (see the crate README for how they were measured).
pub const SLICE_FLOP_DEFAULT: u64 = 500_000;
/// Candidates per action selection on the device.
pub const CANDIDATES_DEFAULT: u32 = 64;
/// Decay of the acting Polyak average ([`FirmwareConfig::act_average`]): at one update per
/// two episodes, a time constant of 200 updates (400 episodes). Healthy arm, desktop board,
/// 3 seeds, episodes 150–200 after the announcement: 0.98 −0.21/−0.02/−0.47 against the
/// frozen blob, 0.99 −0.14/+0.06/−0.14, 0.995 −0.04/+0.13/+0.03 (raw weights:
/// −0.40/−0.38/−0.46).
pub const ACT_AVERAGE_DEFAULT: f32 = 0.995;
/// Adam step size of on-device fine-tuning. With the acting average, the fine-tuned weights
/// may move faster than PyTorch's 1e-3: at 0.995, 3e-3 wins back most of what 1e-3 loses on
/// the four combined faults (+1.05 against +0.68; raw weights at 1e-3: +1.28) while the
/// healthy arm stays at −0.01/+0.13/−0.08.
pub const ADAPT_LR_DEFAULT: f32 = 3e-3;
/// Candidates of the local refinement around the argmax on the device. On the shipped blob
/// (100 episodes, `faultflow eval --refine`; `docs/results/device/readout-h56.csv`) the
/// argmax of 64 refined by the argmax of 32 in ±0.15 scores −5.03, the argmax of 4096 −4.96;
/// the flow-weighted mean of 32 in ±0.3 (the default) −4.84.
pub const REFINE_DEFAULT: u32 = 32;

impl FirmwareConfig {
    /// The default: `M = 64` proportional sampling, adapt after the fault keeping the ring,
    /// PyTorch Adam at lr [`ADAPT_LR_DEFAULT`] (gradient clipped to norm 10), acting with the
    /// [`ACT_AVERAGE_DEFAULT`] Polyak average of the fine-tuned weights,
    /// [`SLICE_FLOP_DEFAULT`] FLOPs per tick, floor −150 over 10 episodes (below what
    /// saturating both motors all episode scores, so it only fires on a real collapse).
    pub const DEFAULT: Self = Self {
        seed: 0,
        tick_us: 20_000,
        candidates: CANDIDATES_DEFAULT,
        mode: SampleMode::Argmax,
        refine: REFINE_DEFAULT,
        refine_width: 0.3,
        refine_mean: true,
        act_average: ACT_AVERAGE_DEFAULT,
        adapt: AdaptWhen::AfterFault,
        keep_replay_on_fault: true,
        stored_reward: StoredReward::SparseDist,
        fine_tune: FineTuneConfig {
            flow_adam: AdamConfig {
                lr: ADAPT_LR_DEFAULT,
                clip_norm: Some(10.0),
                ..AdamConfig::DEFAULT
            },
            retrieval_adam: AdamConfig {
                lr: ADAPT_LR_DEFAULT,
                clip_norm: Some(10.0),
                ..AdamConfig::DEFAULT
            },
            actions: ActionBox {
                lo: [-1.0; ACTION],
                hi: [1.0; ACTION],
            },
            reward_shift: 1.0,
            train_flow: true,
            train_retrieval: true,
            form: FlowForm::REFERENCE,
            // A step spans about two episodes at this budget (H 56: 99 slices).
            spare_oldest: 2,
        },
        slice_flop: SLICE_FLOP_DEFAULT,
        slice_reserve_us: 1_000,
        step_interval_ticks: 0,
        min_episodes: faultflow_core::device::BATCH as u32,
        return_floor: -150.0,
        return_drop: f32::INFINITY,
        guard_window: 10,
        snapshot_every: 10,
        limits: SensorLimits {
            max_angle: 1.0e4,
            max_velocity: 1.0e3,
            max_position: 1.0,
        },
        max_rejections: 25,
        persist: true,
        persist_bytes_per_tick: PERSIST_BYTES_DEFAULT,
        persist_every: PERSIST_EVERY_DEFAULT,
    };

    fn check(&self) -> Result<(), &'static str> {
        if self.tick_us == 0 {
            return Err("tick_us is 0");
        }
        if self.slice_flop == 0 {
            return Err("slice_flop is 0");
        }
        if self.guard_window == 0 || self.guard_window as usize > GUARD_MAX {
            return Err("guard_window out of 1..=16");
        }
        if !self.return_floor.is_finite() && self.return_floor != f32::NEG_INFINITY {
            return Err("return_floor is NaN or +inf");
        }
        if self.return_drop.is_nan() {
            return Err("return_drop is NaN");
        }
        if !self.fine_tune.reward_shift.is_finite() {
            return Err("reward_shift is not finite");
        }
        if !(0.0..1.0).contains(&self.act_average) {
            return Err("act_average must be in [0, 1)");
        }
        if self.refine > 0 && !(self.refine_width.is_finite() && self.refine_width > 0.0) {
            return Err("refine_width must be positive");
        }
        if self.persist
            && persist::write_steps(DeviceFlowNet::PARAMS, self.persist_bytes_per_tick as usize)
                >= EPISODE_LEN
        {
            return Err("persist_bytes_per_tick too small: a flash write must fit in an episode");
        }
        Ok(())
    }
}

impl Default for FirmwareConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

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
}

impl Counters {
    /// All zero (a fresh boot).
    pub const ZERO: Self = Self {
        ticks: 0,
        rejected_readings: 0,
        non_finite_readings: 0,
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
    };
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
}

/// What one tick did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickReport {
    /// The command written.
    pub command: MotorCommand,
    /// Set on the tick an episode ended.
    pub episode: Option<EpisodeReport>,
}

/// The firmware: the adaptation state, the last-good copy and the loop's bookkeeping.
/// About 100 KB; [`Firmware::new`] is `const` so a device puts it in a `static`.
pub struct Firmware {
    cfg: FirmwareConfig,
    adapter: DeviceAdapter,
    last_good: DeviceFlowNet,
    obs_norm: ObsNorm<STATE>,
    actions: ActionBox<f32, ACTION>,
    candidates: u32,
    mode: Mode,
    rng: SplitMix64,
    counters: Counters,
    fault_latched: bool,
    /// Commands sent in the current episode.
    t: usize,
    episode: u32,
    recording: bool,
    prev_action: [f32; ACTION],
    prev_distance: f32,
    have_prev: bool,
    ep_return: f32,
    recent: [f32; GUARD_MAX],
    recent_len: usize,
    recent_head: usize,
    /// Best recent mean return since the fault (the relative guard's reference).
    best_recent: f32,
    rejections_in_row: u32,
    deadline_us: u64,
    /// The incremental flash writer (writes `last_good`).
    persist: SlotWriter,
    /// Episode at which the last flash write started (since boot).
    last_persist_episode: Option<u32>,
    boot_source: BootSource,
}

impl Firmware {
    /// Not booted; call [`boot`](Self::boot).
    pub const fn new(cfg: FirmwareConfig) -> Self {
        Self {
            cfg,
            adapter: DeviceAdapter::new(),
            last_good: DeviceFlowNet::zeroed(),
            obs_norm: ObsNorm::IDENTITY,
            actions: ActionBox {
                lo: [-1.0; ACTION],
                hi: [1.0; ACTION],
            },
            candidates: 1,
            mode: Mode::Off,
            rng: SplitMix64::new(cfg.seed),
            counters: Counters::ZERO,
            fault_latched: false,
            t: 0,
            episode: 0,
            recording: false,
            prev_action: [0.0; ACTION],
            prev_distance: 0.0,
            have_prev: false,
            ep_return: 0.0,
            recent: [0.0; GUARD_MAX],
            recent_len: 0,
            recent_head: 0,
            best_recent: f32::NEG_INFINITY,
            rejections_in_row: 0,
            deadline_us: 0,
            persist: SlotWriter::new(),
            last_persist_episode: None,
            boot_source: BootSource::Factory,
        }
    }

    /// Loads and verifies the blob. On any error the firmware enters safe mode, logs why and
    /// returns the reason; it never panics.
    pub fn boot<B: Board>(&mut self, board: &mut B) -> Result<(), SafeReason> {
        self.reset_bookkeeping();
        self.rng = SplitMix64::new(self.cfg.seed);
        if let Err(e) = self.cfg.check() {
            return Err(self.enter_safe(board, SafeReason::Config(e)));
        }
        let a = &mut self.adapter;
        let info = match blob::load_into(
            board.model_blob(),
            &mut a.flow,
            &mut a.retrieval,
            Target::Both,
        ) {
            Ok(info) => info,
            Err(e) => return Err(self.enter_safe(board, SafeReason::Blob(e))),
        };
        a.tuner.reset();
        a.replay.clear();
        self.obs_norm = info.obs_norm;
        self.actions = info.sampler.action_box();
        // The loss must train the network in the form it is read in; the sampler and the
        // observation read the same `fine_tune.form`.
        self.cfg.fine_tune.actions = self.actions;
        self.cfg.fine_tune.form = info.form;
        self.candidates = if self.cfg.candidates == 0 {
            info.sampler.explore_candidates
        } else {
            self.cfg.candidates
        };
        self.restore(board);
        self.last_good.copy_from(&self.adapter.flow);
        self.mode = if self.cfg.adapt == AdaptWhen::Always {
            Mode::Adapting
        } else {
            Mode::Control
        };
        self.deadline_us = board.now_us() + u64::from(self.cfg.tick_us);
        board.log(&Event::Booted {
            flow_params: DeviceFlowNet::PARAMS as u32,
            retrieval_params: DeviceRetrievalNet::PARAMS as u32,
            candidates: self.candidates,
            slice_flop: self.cfg.slice_flop,
            from: self.boot_source,
        });
        Ok(())
    }

    /// Overlays the newest valid flash slot's flow weights on the factory ones just loaded
    /// (when persistence is on and the board has flash). Invalid slots are logged and skipped;
    /// nothing here can enter safe mode. Runs in `boot`, after `reset_bookkeeping` (which
    /// set the boot source to the factory blob and cleared the write schedule).
    fn restore<B: Board>(&mut self, board: &mut B) {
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
    fn last_good_changed<B: Board>(&mut self, board: &mut B, write: bool) {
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
    fn persist_step<B: Board>(&mut self, board: &mut B) {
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

    fn enter_safe<B: Board>(&mut self, board: &mut B, why: SafeReason) -> SafeReason {
        self.mode = Mode::Safe(why);
        board.write_motors(MotorCommand::ZERO);
        board.log(&Event::SafeMode(why));
        why
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The configuration in use.
    pub fn config(&self) -> &FirmwareConfig {
        &self.cfg
    }

    /// Replaces the configuration; it takes effect at the next [`boot`](Self::boot) (which
    /// re-reads the blob and starts from a fresh state, as after a reset). Lets one static
    /// firmware run twice, e.g. frozen then adapting.
    pub fn set_config(&mut self, cfg: FirmwareConfig) {
        self.cfg = cfg;
        self.mode = Mode::Off;
    }

    /// The loop's state as after a reset (a boot on a real chip starts from `.data`; a second
    /// `boot` of the same value must too): counters, episode and fault state, guard window,
    /// a running flash write.
    fn reset_bookkeeping(&mut self) {
        self.counters = Counters::ZERO;
        self.fault_latched = false;
        self.t = 0;
        self.episode = 0;
        self.recording = false;
        self.have_prev = false;
        self.ep_return = 0.0;
        self.recent_len = 0;
        self.recent_head = 0;
        self.best_recent = f32::NEG_INFINITY;
        self.rejections_in_row = 0;
        self.persist = SlotWriter::new();
        self.last_persist_episode = None;
        self.boot_source = BootSource::Factory;
    }

    /// The adaptation state (networks, ring, optimiser).
    pub fn adapter(&self) -> &DeviceAdapter {
        &self.adapter
    }

    /// Mutable adaptation state: for cost measurements on the device and for tests that
    /// poison the weights. The firmware re-checks the weights every tick, so nothing written
    /// here can make it panic.
    pub fn adapter_mut(&mut self) -> &mut DeviceAdapter {
        &mut self.adapter
    }

    /// The last-good copy of the flow network.
    pub fn last_good(&self) -> &DeviceFlowNet {
        &self.last_good
    }

    /// Candidates per selection in use.
    pub fn candidates(&self) -> u32 {
        self.candidates
    }

    /// The action box in use.
    pub fn action_box(&self) -> &ActionBox<f32, ACTION> {
        &self.actions
    }

    /// The current networks as a bundle (to export a blob trained with this loop).
    pub fn export_bundle(&self, sampler: faultflow_core::bundle::SamplerParams) -> DeviceBundle {
        DeviceBundle {
            sampler,
            form: self.cfg.fine_tune.form,
            flow: self.adapter.flow.clone(),
            retrieval: self.adapter.retrieval.clone(),
            obs_norm: self.obs_norm,
        }
    }

    /// Runs one tick (see the module docs). In safe mode (or before boot) it writes zero
    /// torque and waits.
    pub fn tick<B: Board>(&mut self, board: &mut B) -> TickReport {
        self.counters.ticks += 1;
        let deadline = self.deadline_us;
        self.deadline_us = deadline + u64::from(self.cfg.tick_us);
        let mut report = TickReport {
            command: MotorCommand::ZERO,
            episode: None,
        };
        if !matches!(self.mode, Mode::Control | Mode::Adapting) {
            board.write_motors(MotorCommand::ZERO);
            board.wait_until(deadline);
            return report;
        }
        self.poll_fault(board);
        let mut obs = self.read(board);
        if let Some((o, d)) = obs {
            self.complete_transition(&o, d);
        }
        if self.t == EPISODE_LEN {
            report.episode = Some(self.finish_episode(board));
            board.new_episode();
            self.poll_fault(board);
            obs = self.read(board);
        }
        let Some((o, d)) = obs else {
            // No usable state: zero torque, and the episode is no longer recorded.
            self.recording = false;
            self.have_prev = false;
            self.t += 1;
            self.finish_tick(board, MotorCommand::ZERO, deadline);
            return report;
        };
        if self.t == 0 {
            self.begin_episode(&o);
        }
        let cmd = match self.select(board, &o) {
            Some(a) => {
                self.prev_action = a;
                self.prev_distance = d;
                self.have_prev = true;
                MotorCommand(a)
            }
            None => {
                self.counters.failed_selections += 1;
                self.recording = false;
                self.have_prev = false;
                MotorCommand::ZERO
            }
        };
        self.t += 1;
        report.command = cmd;
        // The command goes out before the slice: adaptation only uses the time left.
        board.write_motors(cmd);
        if self.mode == Mode::Adapting {
            if board.now_us() + u64::from(self.cfg.slice_reserve_us) <= deadline {
                self.adapt_slice(board);
            } else {
                self.counters.late_slices += 1;
            }
        }
        // A running flash write gets the idle time that is left (it programs from the
        // last-good copy, which only changes at episode ends and the fault edge).
        if self.persist.busy() && board.now_us() + u64::from(self.cfg.slice_reserve_us) <= deadline
        {
            self.persist_step(board);
        }
        self.finish_tick_wait(board, deadline);
        report
    }

    fn finish_tick<B: Board>(&mut self, board: &mut B, cmd: MotorCommand, deadline: u64) {
        board.write_motors(cmd);
        self.finish_tick_wait(board, deadline);
    }

    fn finish_tick_wait<B: Board>(&mut self, board: &mut B, deadline: u64) {
        if board.now_us() > deadline {
            self.counters.overruns += 1;
        }
        board.wait_until(deadline);
    }

    fn poll_fault<B: Board>(&mut self, board: &mut B) {
        if self.fault_latched || !board.fault_announced() {
            return;
        }
        self.fault_latched = true;
        let a = &mut self.adapter;
        // A fresh optimiser for the new dynamics; a step in progress is abandoned.
        a.tuner.reset();
        if !self.cfg.keep_replay_on_fault {
            a.replay.clear();
            self.recording = false;
        }
        if a.flow.all_finite() {
            self.last_good.copy_from(&a.flow);
            self.last_good_changed(board, false);
        }
        let a = &mut self.adapter;
        self.recent_len = 0;
        self.best_recent = f32::NEG_INFINITY;
        if self.cfg.adapt != AdaptWhen::Never {
            self.mode = Mode::Adapting;
        }
        board.log(&Event::FaultAnnounced {
            episode: self.episode,
            replay_kept: a.replay.len() as u32,
        });
    }

    /// Reads and checks the sensors; the normalised observation and the distance.
    fn read<B: Board>(&mut self, board: &mut B) -> Option<([f32; STATE], f32)> {
        let frame = board
            .read_sensors()
            .and_then(|f| self.cfg.limits.check(&f).map(|()| f));
        match frame {
            Ok(f) => {
                self.rejections_in_row = 0;
                let mut o = [0.0; STATE];
                self.obs_norm.apply(&f.observation(), &mut o);
                // `t` is this state's index in the episode: 0 after a boundary, `LEN` for the last.
                self.cfg.fine_tune.form.observe(&mut o, self.t, EPISODE_LEN);
                let d = f.distance();
                if o.iter().all(|x| x.is_finite()) && d.is_finite() {
                    return Some((o, d));
                }
                self.reject(board, Rejection::Unavailable);
                None
            }
            Err(r) => {
                self.reject(board, r);
                None
            }
        }
    }

    fn reject<B: Board>(&mut self, board: &mut B, r: Rejection) {
        self.counters.rejected_readings += 1;
        if matches!(r, Rejection::NonFinite(_)) {
            self.counters.non_finite_readings += 1;
        }
        self.rejections_in_row += 1;
        board.log(&Event::SensorRejected(r));
        if self.rejections_in_row >= self.cfg.max_rejections {
            self.enter_safe(board, SafeReason::Sensors(r));
        }
    }

    /// Closes transition `t − 1` with its next state `o`.
    fn complete_transition(&mut self, o: &[f32; STATE], d: f32) {
        if self.t == 0 || !self.have_prev {
            return;
        }
        let a = self.prev_action;
        self.ep_return += -self.prev_distance - (a[0] * a[0] + a[1] * a[1]);
        if self.recording {
            let r = match (self.t == EPISODE_LEN, self.cfg.stored_reward) {
                (false, _) => 0.0,
                (true, StoredReward::SparseDist) => -self.prev_distance,
                (true, StoredReward::MeanDense) => self.ep_return / EPISODE_LEN as f32,
            };
            match self.adapter.replay.record(&a, r, o) {
                Ok(true) => self.counters.episodes_recorded += 1,
                Ok(false) => {}
                Err(_) => self.recording = false,
            }
        }
        self.prev_distance = d;
    }

    fn begin_episode(&mut self, o: &[f32; STATE]) {
        self.ep_return = 0.0;
        let a = &mut self.adapter;
        let evicts_read = a.replay.next_evicted().is_some_and(|h| a.tuner.reads(h));
        if evicts_read {
            self.counters.episodes_skipped += 1;
            self.recording = false;
        } else {
            self.recording = a.replay.begin_episode(o).is_ok();
        }
    }

    fn finish_episode<B: Board>(&mut self, board: &mut B) -> EpisodeReport {
        let report = EpisodeReport {
            index: self.episode,
            dense_return: self.ep_return,
            final_distance: self.prev_distance,
            updates: self.counters.updates,
            rollbacks: self.counters.rollbacks,
            after_fault: self.fault_latched,
        };
        board.log(&Event::Episode(report));
        self.episode += 1;
        self.t = 0;
        self.have_prev = false;
        self.recording = false;
        if self.mode == Mode::Adapting {
            self.guard_return(board, report.dense_return);
        }
        report
    }

    fn guard_return<B: Board>(&mut self, board: &mut B, ret: f32) {
        let w = self.cfg.guard_window as usize;
        if let Some(slot) = self.recent.get_mut(self.recent_head) {
            *slot = ret;
        }
        self.recent_head = (self.recent_head + 1) % w;
        self.recent_len = (self.recent_len + 1).min(w);
        if self.recent_len < w {
            return;
        }
        let mean = self.recent.iter().take(w).sum::<f32>() / w as f32;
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
    fn averaging(&self) -> bool {
        self.cfg.act_average > 0.0 && self.mode == Mode::Adapting
    }

    /// `last_good ← d·last_good + (1 − d)·flow` (the acting average), after an update.
    fn update_average<B: Board>(&mut self, board: &mut B) {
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
    fn reload_factory<B: Board>(&mut self, board: &mut B) {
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

    fn rollback<B: Board>(&mut self, board: &mut B, cause: RollbackCause) {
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
        self.recent_len = 0;
        self.counters.rollbacks += 1;
        board.log(&Event::RolledBack {
            cause,
            count: self.counters.rollbacks,
        });
    }

    /// The action for `o`, retrying once after a rollback if the flow network is broken.
    fn select<B: Board>(&mut self, board: &mut B, o: &[f32; STATE]) -> Option<[f32; ACTION]> {
        for attempt in 0..2 {
            let averaging = self.averaging();
            let a = &mut self.adapter;
            let net = if averaging { &self.last_good } else { &a.flow };
            match select_action_in(
                &self.cfg.fine_tune.form,
                net,
                &mut a.sampler,
                o,
                &self.actions,
                self.candidates,
                self.cfg.mode,
                &mut self.rng,
            ) {
                Ok(first) => {
                    let sel = if self.cfg.refine > 0 && self.cfg.mode == SampleMode::Argmax {
                        let near = self.actions.around(&first.action, self.cfg.refine_width);
                        match select_action_in(
                            &self.cfg.fine_tune.form,
                            net,
                            &mut a.sampler,
                            o,
                            &near,
                            self.cfg.refine,
                            SampleMode::Argmax,
                            &mut self.rng,
                        ) {
                            Ok(r) if self.cfg.refine_mean => faultflow_core::sampler::Selection {
                                action: r.mean,
                                ..r
                            },
                            Ok(r) if r.flow > first.flow => r,
                            _ => first,
                        }
                    } else {
                        first
                    };
                    let [x, y] = sel.action;
                    if x.is_finite() && y.is_finite() {
                        return Some([x.clamp(-1.0, 1.0), y.clamp(-1.0, 1.0)]);
                    }
                    return None;
                }
                Err(faultflow_core::SamplerError::NonFiniteFlow) if attempt == 0 => {
                    if averaging {
                        self.reload_factory(board);
                    }
                    self.rollback(board, RollbackCause::NonFiniteWeights);
                    if !self.last_good.all_finite() {
                        self.enter_safe(board, SafeReason::Policy);
                        return None;
                    }
                }
                Err(_) => return None,
            }
        }
        None
    }

    fn adapt_slice<B: Board>(&mut self, board: &mut B) {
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
