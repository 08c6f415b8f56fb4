//! The control loop, the fault state machine, on-device adaptation with its divergence
//! guard, counters and safe mode.
//!
//! # One tick (20 ms of robot time)
//!
//! 1. Poll the fault input (an optional hint); on its rising edge latch the fault, keep or
//!    clear the replay ring ([`FirmwareConfig::keep_replay_on_fault`]: the study's
//!    `params+buffer` or `params`), snapshot the flow network as last-good and start adapting.
//!    The firmware does not need the input: with [`FirmwareConfig::detect`] (the default)
//!    every reading closes the transition from the last one under the command sent after it,
//!    the identifier ([`faultflow_core::identify`]) fits the fault context `ĉ` to it, and its
//!    change detector's alarm latches the fault the same way ([`Event::FaultDetected`]).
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
//!    [`FirmwareConfig::slice_flop`] FLOPs (one matched state by default), when the board
//!    clock says there is time left. By default ([`AdaptWhen::Unexplained`]) fine-tuning is
//!    the fallback: it starts only when, after a fault, the identifier's model keeps leaving
//!    a residual it cannot explain ([`Fallback`]), and planning stops then.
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
//! A step reads `B` sampled episodes over many ticks (≈ 90 MFLOP at H 56, 201 one-state
//! slices: about four episodes). Starting an episode in a full ring evicts the oldest, which a running step
//! may be reading; the core would then abandon the step (`ReplayChanged`) and the work would
//! be lost. So minibatches leave out the ring's oldest episodes
//! ([`FineTuneConfig::spare_oldest`], 4 by default): the episodes recorded while a step runs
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
//!
//! # Where
//!
//! This module: the [`Firmware`] value, its boot and its tick (sensing, transitions, episodes,
//! action selection); `config`: [`FirmwareConfig`] and the defaults; `adapt`: the fine-tuning
//! slices and the divergence guard; `slots`: the boot overlay from flash and the write
//! schedule. The state it reports ([`Mode`], [`Counters`], the reasons) is in [`crate::status`].
//!
//! [`SensorLimits`]: crate::sensor::SensorLimits
//! [`persist`]: crate::persist
//! [`FineTuneConfig::spare_oldest`]: faultflow_core::finetune::FineTuneConfig::spare_oldest

mod adapt;
mod config;
mod slots;
#[cfg(test)]
mod tests;

pub use config::*;

use adapt::ReturnWindow;

use crate::blob::{self, Target};
use crate::board::{Board, MotorCommand};
use crate::event::{EpisodeReport, Event};
use crate::persist::SlotWriter;
use crate::sensor::{ReadingHistory, Rejection};

/// A command above this on some joint drives the arm (a stuck sensor can only show then).
const DRIVEN: f32 = 0.05;
use crate::status::{BootSource, Counters, Mode, RollbackCause, SafeReason};
use faultflow_core::bundle::ObsNorm;
use faultflow_core::device::{ACTION, DeviceFlowNet, DeviceRetrievalNet, EPISODE_LEN, STATE};
use faultflow_core::identify::{Identifier, Reading};
use faultflow_core::plan::Planner;
use faultflow_core::reacher::{PlantState, ReacherModel};
use faultflow_core::{
    ActionBox, DeviceAdapter, DeviceBundle, Params, SampleMode, SplitMix64, select_action_in,
};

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
    /// Returns of the episodes the guard judges.
    recent: ReturnWindow,
    /// Best recent mean return since the fault (the relative guard's reference).
    best_recent: f32,
    rejections_in_row: u32,
    /// Recent readings, for the stuck and jump checks.
    history: ReadingHistory,
    /// Whether the last command drove a motor (a stuck sensor shows only then).
    driven: bool,
    deadline_us: u64,
    /// The incremental flash writer (writes `last_good`).
    persist: SlotWriter,
    /// Episode at which the last flash write started (since boot).
    last_persist_episode: Option<u32>,
    boot_source: BootSource,
    /// The identifier of the arm (built at boot on the healthy arm; `None` before, or with
    /// [`FirmwareConfig::detect`] off).
    identifier: Option<Identifier>,
    /// The last reading and the command sent after it: the next reading closes the
    /// transition (`None` after an episode boundary or a rejected reading).
    last_reading: Option<(Reading, [f32; ACTION])>,
    /// The first alarm after boot: (episode, tick).
    first_detection: Option<(u32, u32)>,
    /// The planner over the identifier's model ([`FirmwareConfig::plan`]).
    planner: Planner,
    /// The target of the last accepted reading (the planner's cost reads it).
    target: [f32; 2],
    /// This episode's capped normalised errors: sum and count ([`EpisodeReport::residual`]).
    residual: (f32, u32),
    /// Unexplained episodes in a row since the fault ([`Fallback`]).
    unexplained: u32,
    /// A model to plan on instead of the identifier's ([`Firmware::set_plan_model`]).
    plan_model: Option<ReacherModel<f32>>,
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
            recent: ReturnWindow::new(),
            best_recent: f32::NEG_INFINITY,
            rejections_in_row: 0,
            history: ReadingHistory::new(),
            driven: false,
            deadline_us: 0,
            persist: SlotWriter::new(),
            last_persist_episode: None,
            boot_source: BootSource::Factory,
            identifier: None,
            last_reading: None,
            first_detection: None,
            planner: Planner::new(cfg.seed ^ faultflow_core::plan::STREAM),
            target: [0.0; 2],
            residual: (0.0, 0),
            unexplained: 0,
            plan_model: None,
        }
    }

    /// Loads and verifies the blob. On any error the firmware enters safe mode, logs why and
    /// returns the reason; it never panics.
    pub fn boot<B: Board>(&mut self, board: &mut B) -> Result<(), SafeReason> {
        self.reset_bookkeeping();
        self.rng = SplitMix64::new(self.cfg.seed);
        self.planner = Planner::new(self.cfg.seed ^ faultflow_core::plan::STREAM);
        if let Err(e) = self.cfg.check() {
            return Err(self.boot_safe(board, SafeReason::Config(e)));
        }
        let a = &mut self.adapter;
        let info = match blob::load_into(
            board.model_blob(),
            &mut a.flow,
            &mut a.retrieval,
            Target::Both,
        ) {
            Ok(info) => info,
            Err(e) => return Err(self.boot_safe(board, SafeReason::Blob(e))),
        };
        a.tuner.reset();
        a.replay.clear();
        // The factory arm is the healthy one; the identifier starts from its context.
        self.identifier = if self.cfg.detect {
            Identifier::new(
                faultflow_core::ReacherParams::HEALTHY,
                faultflow_core::Context::healthy(),
                &self.cfg.identify,
            )
            .ok()
        } else {
            None
        };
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

    /// Safe mode from boot: the motors stop now (boot is not a tick, nothing else writes).
    fn boot_safe<B: Board>(&mut self, board: &mut B, why: SafeReason) -> SafeReason {
        board.write_motors(MotorCommand::ZERO);
        self.enter_safe(board, why)
    }

    /// Safe mode from inside a tick, which then writes its one command: zero (the `Board`
    /// contract is one write a tick; on a simulated board a second write is a second step).
    fn enter_safe<B: Board>(&mut self, board: &mut B, why: SafeReason) -> SafeReason {
        self.mode = Mode::Safe(why);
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
    /// a running flash write, the reading history.
    fn reset_bookkeeping(&mut self) {
        self.counters = Counters::ZERO;
        self.fault_latched = false;
        self.t = 0;
        self.episode = 0;
        self.recording = false;
        self.have_prev = false;
        self.ep_return = 0.0;
        self.recent = ReturnWindow::new();
        self.best_recent = f32::NEG_INFINITY;
        self.rejections_in_row = 0;
        self.history = ReadingHistory::new();
        self.driven = false;
        self.persist = SlotWriter::new();
        self.last_persist_episode = None;
        self.boot_source = BootSource::Factory;
        self.last_reading = None;
        self.first_detection = None;
        self.residual = (0.0, 0);
        self.unexplained = 0;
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

    /// The identifier (its `ĉ`, counters and detector), when detection is on.
    pub fn identifier(&self) -> Option<&Identifier> {
        self.identifier.as_ref()
    }

    /// Plans on `model` instead of the identifier's from now on (`None`: the identifier's
    /// again; a boot keeps it). For comparisons on a simulator, which knows the arm: the
    /// oracle that plans without identification error. A real board has no model to give.
    pub fn set_plan_model(&mut self, model: Option<ReacherModel<f32>>) {
        self.plan_model = model;
    }

    /// The first alarm of the change detector since boot: (episode, tick of the episode).
    pub fn first_detection(&self) -> Option<(u32, u32)> {
        self.first_detection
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
            context: None,
        }
    }

    /// Runs one tick (see the module docs). In safe mode (or before boot) it writes zero
    /// torque and waits.
    pub fn tick<B: Board>(&mut self, board: &mut B) -> TickReport {
        self.counters.ticks += 1;
        self.resync_clock(board);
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
        if let Some((o, d, r)) = obs {
            self.complete_transition(&o, d);
            self.identify(board, &r);
        }
        if self.t == EPISODE_LEN {
            report.episode = Some(self.finish_episode(board));
            board.new_episode();
            // The task moved the arm and the target: nothing to judge the next reading by.
            self.history.clear();
            self.last_reading = None;
            self.poll_fault(board);
            obs = self.read(board);
            if let Some((_, _, r)) = obs {
                self.identify(board, &r);
            }
        }
        let Some((o, d, reading)) = obs else {
            // No usable state: zero torque, and the episode is no longer recorded.
            self.recording = false;
            self.have_prev = false;
            self.driven = false;
            self.last_reading = None;
            self.t += 1;
            self.finish_tick(board, MotorCommand::ZERO, deadline);
            return report;
        };
        if self.t == 0 {
            self.begin_episode(&o);
            self.planner.reset();
        }
        let cmd = match self.select(board, &o).map(|a| self.plan(&reading, a)) {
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
        self.last_reading = Some((reading, cmd.0));
        self.driven = cmd.0.iter().any(|c| faultflow_core::Real::abs(*c) > DRIVEN);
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

    /// A clock that jumped (forward past two ticks, or backwards) resets the schedule to now:
    /// no burst of catch-up ticks, no long sleep with the last command held.
    fn resync_clock<B: Board>(&mut self, board: &mut B) {
        let now = board.now_us();
        let tick = u64::from(self.cfg.tick_us);
        let due = self.deadline_us;
        if now > due.saturating_add(tick) || now.saturating_add(2 * tick) < due {
            self.counters.clock_resyncs += 1;
            board.log(&Event::ClockResync {
                late_us: now as i64 - due.saturating_sub(tick) as i64,
            });
            self.deadline_us = now + tick;
        }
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
        let replay_kept = self.latch_fault(board);
        board.log(&Event::FaultAnnounced {
            episode: self.episode,
            replay_kept,
        });
    }

    /// A fault, announced or detected: a fresh optimiser for the new dynamics (a step in
    /// progress is abandoned), the ring kept or cleared, last-good snapshotted, adaptation
    /// on. Returns the episodes kept in the ring.
    fn latch_fault<B: Board>(&mut self, board: &mut B) -> u32 {
        self.fault_latched = true;
        let a = &mut self.adapter;
        a.tuner.reset();
        if !self.cfg.keep_replay_on_fault {
            a.replay.clear();
            self.recording = false;
        }
        if a.flow.all_finite() {
            self.last_good.copy_from(&a.flow);
            self.last_good_changed(board, false);
        }
        self.recent.clear();
        self.best_recent = f32::NEG_INFINITY;
        self.unexplained = 0;
        if self.cfg.adapt == AdaptWhen::AfterFault {
            self.mode = Mode::Adapting;
        }
        self.adapter.replay.len() as u32
    }

    /// Feeds the reading to the identifier: with the last reading and the command sent after
    /// it, a transition; else (an episode's first reading, after a gap) the geometry only. An
    /// alarm latches the fault.
    fn identify<B: Board>(&mut self, board: &mut B, r: &Reading) {
        let Some(id) = self.identifier.as_mut() else {
            return;
        };
        let cfg = &self.cfg.identify;
        let last = self.last_reading.take();
        let up = id.read(cfg, last.as_ref().map(|(p, u)| (p, *u)), r);
        if last.is_some() && !up.stop {
            // A failed prediction counts as the cap, as the detector counts it.
            let cap = cfg.detect.cap;
            let z = if up.z.is_finite() {
                up.z.clamp(0.0, cap)
            } else {
                cap
            };
            self.residual.0 += z;
            self.residual.1 += 1;
        }
        if !up.alarm {
            return;
        }
        let count = id.counters().alarms;
        let tick = self.t as u32;
        self.first_detection.get_or_insert((self.episode, tick));
        board.log(&Event::FaultDetected {
            episode: self.episode,
            tick,
            count,
        });
        if !self.fault_latched {
            self.latch_fault(board);
        }
    }

    /// Reads and checks the sensors; the normalised observation, the distance and the
    /// reading as the identifier takes it.
    fn read<B: Board>(&mut self, board: &mut B) -> Option<([f32; STATE], f32, Reading)> {
        let dt = self.cfg.tick_us as f32 * 1e-6;
        let (limits, driven) = (self.cfg.limits, self.driven);
        let frame = board
            .read_sensors()
            .and_then(|f| limits.check(&f).map(|()| f))
            .inspect_err(|_| self.history.missed())
            .and_then(|f| self.history.check(&limits, &f, driven, dt).map(|()| f));
        match frame {
            Ok(f) => {
                let mut o = [0.0; STATE];
                self.obs_norm.apply(&f.observation(), &mut o);
                // `t` is this state's index in the episode: 0 after a boundary, `LEN` for the last.
                self.cfg.fine_tune.form.observe(&mut o, self.t, EPISODE_LEN);
                let d = f.distance();
                if o.iter().all(|x| x.is_finite()) && d.is_finite() {
                    // Only a reading the policy can use ends a run of rejections: one whose
                    // observation overflows every tick must still reach safe mode.
                    self.rejections_in_row = 0;
                    self.target = f.target;
                    let tip = [
                        f.tip_minus_target[0] + f.target[0],
                        f.tip_minus_target[1] + f.target[1],
                    ];
                    return Some((
                        o,
                        d,
                        Reading {
                            q: f.q,
                            v: f.qdot,
                            tip,
                        },
                    ));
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
        match r {
            Rejection::NonFinite(_) => self.counters.non_finite_readings += 1,
            Rejection::Stuck => self.counters.stuck_readings += 1,
            Rejection::Jump(_) => self.counters.jump_readings += 1,
            Rejection::Unavailable | Rejection::OutOfRange(_) => {}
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
        let (sum, n) = core::mem::take(&mut self.residual);
        let report = EpisodeReport {
            index: self.episode,
            dense_return: self.ep_return,
            final_distance: self.prev_distance,
            updates: self.counters.updates,
            rollbacks: self.counters.rollbacks,
            after_fault: self.fault_latched,
            residual: if n > 0 { sum / n as f32 } else { 0.0 },
        };
        board.log(&Event::Episode(report));
        self.judge_residual(board, &report);
        self.episode += 1;
        self.t = 0;
        self.have_prev = false;
        self.recording = false;
        if self.mode == Mode::Adapting {
            self.guard_return(board, report.dense_return);
        }
        report
    }

    /// The fallback's trigger ([`Fallback`]): after a fault, fine-tuning starts once the
    /// identified model has left `episodes` episodes in a row unexplained. Alarms do not
    /// reset the count: a model that cannot explain the arm keeps re-identifying.
    fn judge_residual<B: Board>(&mut self, board: &mut B, report: &EpisodeReport) {
        if self.cfg.adapt != AdaptWhen::Unexplained
            || !self.fault_latched
            || self.mode != Mode::Control
        {
            return;
        }
        let fb = self.cfg.fallback;
        self.unexplained = if report.residual >= fb.residual {
            self.unexplained + 1
        } else {
            0
        };
        if self.unexplained >= fb.episodes {
            self.mode = Mode::Adapting;
            self.counters.fallback_episode = report.index + 1;
            board.log(&Event::FineTuneStarted {
                episode: report.index,
                residual: report.residual,
            });
        }
    }

    /// The command for the policy's `proposal`: the planner's on the identifier's model when
    /// planning is on and engaged, else the proposal (also when planning fails, counted).
    fn plan(&mut self, r: &Reading, proposal: [f32; ACTION]) -> [f32; ACTION] {
        let (Some(cfg), Some(id)) = (&self.cfg.plan, &self.identifier) else {
            return proposal;
        };
        if self.cfg.plan_when == PlanWhen::AfterFault && !self.fault_latched {
            return proposal;
        }
        // The fallback runs because this model does not explain the arm: not planned on.
        if self.counters.fallback_episode > 0 {
            return proposal;
        }
        let state = PlantState {
            qpos: [r.q[0], r.q[1], self.target[0], self.target[1]],
            qvel: [r.v[0], r.v[1], 0.0, 0.0],
        };
        let left = EPISODE_LEN.saturating_sub(self.t) as u32;
        let model = self.plan_model.as_ref().unwrap_or(id.model());
        match self.planner.plan(cfg, model, state, proposal, left) {
            Ok(out) => {
                self.counters.planned_ticks += 1;
                out.action
            }
            Err(_) => {
                self.counters.plan_failures += 1;
                proposal
            }
        }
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
}
