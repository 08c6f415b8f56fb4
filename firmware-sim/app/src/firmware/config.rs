//! The firmware's configuration: [`FirmwareConfig`], its defaults and its check.

use crate::persist;
use crate::sensor::SensorLimits;
use faultflow_core::device::{ACTION, DeviceFlowNet, EPISODE_LEN};
use faultflow_core::finetune::FineTuneConfig;
use faultflow_core::identify::IdentifyConfig;
use faultflow_core::nn::AdamConfig;
use faultflow_core::plan::PlanConfig;
use faultflow_core::{ActionBox, FlowForm, SampleMode};

/// Largest [`FirmwareConfig::guard_window`].
pub const GUARD_MAX: usize = 16;

/// When the firmware fine-tunes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdaptWhen {
    /// Never (the unadapted baseline).
    Never,
    /// After a fault (announced or detected), once the identified model is seen not to
    /// explain the arm ([`FirmwareConfig::fallback`]): fine-tuning as the fallback for what
    /// the context cannot express. The default.
    Unexplained,
    /// From the fault (announced or detected) on: the study's on-device adaptation.
    AfterFault,
    /// Always (pre-training on the healthy arm with the very same loop).
    Always,
}

/// When the firmware plans (with [`FirmwareConfig::plan`] set).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanWhen {
    /// From the fault on (announced or detected): before it the policy is the healthy arm's
    /// specialist.
    AfterFault,
    /// Every tick.
    Always,
}

/// The fine-tuning fallback's trigger: after a fault, `episodes` episodes in a row whose
/// [`residual`](crate::EpisodeReport::residual) is at least `residual`. From then on the
/// firmware fine-tunes and no longer plans (the model it would plan on is the one that does
/// not explain the arm).
///
/// Why a residual: on the faults the identifier's context expresses, its model predicts the
/// arm to within the noise it is told to expect within an episode of the alarm, and planning
/// on it recovers what a host-adapted specialist does; fine-tuning adds nothing there
/// (`docs/results/planning/`) and costs the tick's time. What the context cannot express (a
/// drive that lags) leaves the residual high, and planning on that model does harm: then the
/// policy's own data is the only teacher left.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fallback {
    /// The mean normalised prediction error at and above which an episode counts as
    /// unexplained.
    pub residual: f32,
    /// Unexplained episodes in a row before fine-tuning starts (≥ 1).
    pub episodes: u32,
}

impl Fallback {
    /// The defaults (see [`FALLBACK_RESIDUAL_DEFAULT`]).
    pub const DEFAULT: Self = Self {
        residual: FALLBACK_RESIDUAL_DEFAULT,
        episodes: 5,
    };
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
    /// Watch for faults: the identifier fits the context `ĉ` to every transition and its
    /// change detector's alarm starts adaptation as the fault input would (which stays an
    /// optional hint). Off: only the fault input does.
    pub detect: bool,
    /// The identifier's and the detector's settings.
    pub identify: IdentifyConfig,
    /// Planning with the identified plant ([`faultflow_core::plan`]): the flow's action is
    /// the proposal, rollouts of the identifier's model under `ĉ` choose the command.
    /// `None` acts on the proposal. Needs [`detect`](Self::detect) (the model is the
    /// identifier's).
    pub plan: Option<PlanConfig>,
    /// When planning runs: after a fault (announced or detected), or always.
    pub plan_when: PlanWhen,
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
    /// When [`AdaptWhen::Unexplained`] starts fine-tuning.
    pub fallback: Fallback,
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
    ///
    /// [`Board::flash`]: crate::board::Board::flash
    /// [`persist`]: crate::persist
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

/// Fine-tuning FLOPs per tick: 1, i.e. one unit (one matched state, ≈ 450,000 FLOP at H 56;
/// a unit is never split). On the STM32F405 the tick that fine-tunes (the fallback, which
/// does not plan) then takes identification + selection + one unit, inside half the 20 ms
/// tick; the study loop's first budget, 500,000 (two units), took 12.9 ms. A step spans 201
/// ticks (four episodes): 40 updates in 200 episodes instead of 99.
pub const SLICE_FLOP_DEFAULT: u64 = 1;
/// [`Fallback::residual`]'s default, with [`Fallback::DEFAULT`]'s 5 episodes. Desktop board,
/// unannounced faults, 5 seeds, the identifier's residual per episode after the fault: on the
/// 9 study faults, 4 magnitudes past them and 3 progressive faults the highest 5-episode run
/// never stays above 7.1 (8.6 before the identifier's innovation gate; joint stops met episode after episode: the contact is the part of
/// the arm the model gets least right); a drive that lags one or two ticks, which no context
/// expresses, stays at 12–20 from its first episode (the detector's cap is 20).
pub const FALLBACK_RESIDUAL_DEFAULT: f32 = 12.0;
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
        detect: true,
        identify: IdentifyConfig::DEFAULT,
        plan: Some(PlanConfig::DEFAULT),
        plan_when: PlanWhen::Always,
        tick_us: 20_000,
        candidates: CANDIDATES_DEFAULT,
        mode: SampleMode::Argmax,
        refine: REFINE_DEFAULT,
        refine_width: 0.3,
        refine_mean: true,
        act_average: ACT_AVERAGE_DEFAULT,
        adapt: AdaptWhen::Unexplained,
        fallback: Fallback::DEFAULT,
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
            // A step spans four episodes at one unit a tick (201 slices): the episodes begun
            // while it runs evict only ones it does not read.
            spare_oldest: 4,
        },
        slice_flop: SLICE_FLOP_DEFAULT,
        slice_reserve_us: 1_000,
        step_interval_ticks: 0,
        min_episodes: faultflow_core::device::BATCH as u32,
        return_floor: -150.0,
        return_drop: f32::INFINITY,
        guard_window: 10,
        snapshot_every: 10,
        limits: SensorLimits::DEFAULT,
        max_rejections: 25,
        persist: true,
        persist_bytes_per_tick: PERSIST_BYTES_DEFAULT,
        persist_every: PERSIST_EVERY_DEFAULT,
    };

    /// The shipped policy as it left the host: [`DEFAULT`](Self::DEFAULT) without fine-tuning
    /// and without planning (the identifier still runs and may detect). What "frozen" means
    /// in every comparison.
    pub const FROZEN: Self = Self {
        adapt: AdaptWhen::Never,
        plan: None,
        ..Self::DEFAULT
    };

    pub(super) fn check(&self) -> Result<(), &'static str> {
        if let Some(p) = &self.plan {
            if !p.is_valid() {
                return Err("plan settings out of range");
            }
            if !self.detect {
                return Err("plan needs detect (it plans on the identifier's model)");
            }
        }
        if !(self.fallback.residual.is_finite() && self.fallback.residual > 0.0)
            || self.fallback.episodes == 0
        {
            return Err("fallback needs a positive residual and at least one episode");
        }
        if self.adapt == AdaptWhen::Unexplained && !self.detect {
            return Err("adapt Unexplained needs detect (the residual is the identifier's)");
        }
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
