//! A board that plays the robot with the Reacher simulator (`f32` plant, as on the device).
//! Used by the desktop runner, by the Cortex-M4F binary (the plant runs on the emulated chip)
//! and by the tests.
//!
//! The fault is injected at a chosen tick of a chosen episode and, if the setup says so,
//! announced from then on (the study assumes detection and diagnosis happen elsewhere; the
//! firmware's identifier does not need it). The clock is logical: it jumps to
//! each deadline, so the firmware's time checks see the tick start; the compute realism of a
//! tick comes from [`FirmwareConfig::slice_flop`](crate::FirmwareConfig::slice_flop), derived
//! from instruction counts measured on the emulated chip (see the README).

use crate::board::{Board, MotorCommand};
use crate::event::Event;
use crate::firmware::Firmware;
use crate::persist::{Flash, FlashError};
use crate::sensor::{Rejection, SensorFrame};
use crate::status::{Counters, Mode, SafeReason};
use core::fmt;
use faultflow_core::device::EPISODE_LEN;
use faultflow_core::env::{EnvConfig, EnvError};
use faultflow_core::{FaultSpec, ReacherEnv};

/// What the simulated board does besides the plant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimSetup {
    /// Seed of the env's reset draws (targets, start states).
    pub seed: u64,
    /// The fault to inject (healthy: no injection).
    pub fault: FaultSpec,
    /// Episode (0-based) in which the fault is injected; `None`: never.
    pub fault_at_episode: Option<u32>,
    /// Commands of that episode after which the fault comes in (0 = at its start; from 1 to
    /// `EPISODE_LEN − 1`: mid-episode, as a real fault does; larger: never).
    pub fault_at_tick: u32,
    /// Whether the board raises the fault input from the injection on (the study's
    /// assumption). Without it the firmware must notice the fault itself.
    pub announce: bool,
    /// Replace every reading of this tick number (counted from 0) by a NaN angle, to test
    /// the firmware's sensor checks.
    pub nan_at_tick: Option<u64>,
    /// From the injection on, the motors apply the command sent this many ticks earlier (a
    /// drive bus with latency; at most [`MAX_DRIVE_LAG`], 0: none). A fault no arm edit
    /// expresses: the identifier's context cannot explain it.
    pub drive_lag: u8,
}

/// Largest [`SimSetup::drive_lag`].
pub const MAX_DRIVE_LAG: usize = 4;

/// Dense return of an episode as the env computed it (the ground truth the CSV reports).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SimEpisode {
    /// Episode index.
    pub index: u32,
    /// `Σ reward_dist + reward_ctrl` from the env.
    pub dense_return: f32,
    /// Distance after the last step.
    pub final_distance: f32,
    /// True when the fault was active during this episode.
    pub faulted: bool,
}

/// A board without persistent storage (the default flash type of [`SimBoard`]): it cannot be
/// constructed, so `Option<NoFlash>` is always `None`.
#[derive(Clone, Copy, Debug)]
pub enum NoFlash {}

impl Flash for NoFlash {
    fn slot_len(&self) -> usize {
        match *self {}
    }
    fn read(&self, _slot: usize, _offset: usize, _buf: &mut [u8]) -> Result<(), FlashError> {
        match *self {}
    }
    fn erase(&mut self, _slot: usize) -> Result<(), FlashError> {
        match *self {}
    }
    fn program(&mut self, _slot: usize, _offset: usize, _bytes: &[u8]) -> Result<(), FlashError> {
        match *self {}
    }
}

/// The simulated robot, optionally with flash slots `F` for persisted weights (a
/// [`RamFlash`](crate::persist::RamFlash), or a [`CutFlash`](crate::persist::CutFlash) to
/// cut power during a write; attach it with [`SimBoard::with_flash`]).
pub struct SimBoard<'b, L: FnMut(&Event), F: Flash = NoFlash> {
    env: ReacherEnv<f32>,
    setup: SimSetup,
    blob: &'b [u8],
    log: L,
    now_us: u64,
    ticks: u64,
    episode: u32,
    /// Ticks of the current episode so far.
    ep_ticks: u32,
    injected: bool,
    ep_return: f32,
    last_distance: f32,
    finished: Option<SimEpisode>,
    env_errors: u32,
    flash: Option<F>,
    /// The last commands sent, newest first ([`SimSetup::drive_lag`]).
    sent: [[f32; 2]; MAX_DRIVE_LAG],
}

impl<'b, L: FnMut(&Event)> SimBoard<'b, L, NoFlash> {
    /// A board with the healthy arm, the blob in its "flash" and a log sink. Fails only if
    /// the healthy arm's parameters were not simulable.
    pub fn new(setup: SimSetup, blob: &'b [u8], log: L) -> Result<Self, EnvError> {
        let env = ReacherEnv::new(EnvConfig::default(), setup.seed)?;
        let mut b = Self {
            env,
            setup,
            blob,
            log,
            now_us: 0,
            ticks: 0,
            episode: 0,
            ep_ticks: 0,
            injected: false,
            ep_return: 0.0,
            last_distance: 0.0,
            finished: None,
            env_errors: 0,
            flash: None,
            sent: [[0.0; 2]; MAX_DRIVE_LAG],
        };
        b.maybe_inject();
        Ok(b)
    }
}

impl<'b, L: FnMut(&Event), F: Flash> SimBoard<'b, L, F> {
    /// The same board with `flash` as its persistent store.
    pub fn with_flash<G: Flash>(self, flash: G) -> SimBoard<'b, L, G> {
        SimBoard {
            env: self.env,
            setup: self.setup,
            blob: self.blob,
            log: self.log,
            now_us: self.now_us,
            ticks: self.ticks,
            episode: self.episode,
            ep_ticks: self.ep_ticks,
            injected: self.injected,
            ep_return: self.ep_return,
            last_distance: self.last_distance,
            finished: self.finished,
            env_errors: self.env_errors,
            flash: Some(flash),
            sent: self.sent,
        }
    }

    /// The flash, if any.
    pub fn flash_ref(&self) -> Option<&F> {
        self.flash.as_ref()
    }

    /// The flash, mutable (tests swap its contents, e.g. to "reboot" after a cut).
    pub fn flash_mut(&mut self) -> Option<&mut F> {
        self.flash.as_mut()
    }

    fn maybe_inject(&mut self) {
        let due = self.setup.fault_at_episode == Some(self.episode)
            && self.ep_ticks == self.setup.fault_at_tick;
        if due && !self.injected {
            if self.env.inject(self.setup.fault).is_err() {
                self.env_errors += 1;
            }
            self.injected = true;
        }
    }

    /// True once the fault is in the plant (announced or not).
    pub fn fault_injected(&self) -> bool {
        self.injected
    }

    /// Board ticks (commands) since boot.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// The episode that ended at the last [`Board::new_episode`], once.
    pub fn take_finished(&mut self) -> Option<SimEpisode> {
        self.finished.take()
    }

    /// The env (plant state, faults).
    pub fn env(&self) -> &ReacherEnv<f32> {
        &self.env
    }

    /// Steps the env refused (a faulted model that is not simulable, a step past the end).
    pub fn env_errors(&self) -> u32 {
        self.env_errors
    }

    /// Replaces the blob (e.g. to boot a corrupted one).
    pub fn set_blob(&mut self, blob: &'b [u8]) {
        self.blob = blob;
    }

    /// Plays `episodes` episodes with a fixed policy instead of the firmware (`act` maps the
    /// readings to a command): the reference lines (zero action, random action) on exactly
    /// the episodes, and at exactly the fault edge, the firmware sees. Each finished episode
    /// goes to `each`.
    pub fn run_open_loop(
        &mut self,
        episodes: u32,
        mut act: impl FnMut(&SensorFrame) -> MotorCommand,
        mut each: impl FnMut(SimEpisode),
    ) {
        for _ in 0..episodes {
            for _ in 0..EPISODE_LEN {
                // The plant's own state: never rejected (no NaN injection on this path).
                let cmd = match self.read_sensors() {
                    Ok(f) => act(&f),
                    Err(_) => MotorCommand::ZERO,
                };
                self.write_motors(cmd);
            }
            self.new_episode();
            if let Some(e) = self.take_finished() {
                each(e);
            }
        }
    }
}

/// Why [`run_episodes`] stopped early.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunError {
    /// The firmware refused to boot or went to safe mode.
    Safe(SafeReason),
    /// The firmware ticked twice an episode's length without finishing one.
    Stalled,
}

impl fmt::Display for RunError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Safe(r) => write!(f, "firmware in safe mode: {r}"),
            Self::Stalled => f.write_str("firmware stopped finishing episodes"),
        }
    }
}

/// Boots `fw` on `board` and ticks it until `episodes` episodes have ended, handing each
/// finished episode and the firmware's counters after it to `each`: the one loop the desktop
/// board, the demo and the tests drive the firmware with.
pub fn run_episodes<L: FnMut(&Event), F: Flash>(
    fw: &mut Firmware,
    board: &mut SimBoard<'_, L, F>,
    episodes: u32,
    each: impl FnMut(SimEpisode, &Counters),
) -> Result<(), RunError> {
    run_episodes_with(fw, board, episodes, |_, _| {}, each)
}

/// [`run_episodes`], calling `before_tick` with the firmware and the board before every tick
/// (a comparison that tells the firmware what the simulator knows, e.g.
/// [`Firmware::set_plan_model`]).
pub fn run_episodes_with<L: FnMut(&Event), F: Flash>(
    fw: &mut Firmware,
    board: &mut SimBoard<'_, L, F>,
    episodes: u32,
    mut before_tick: impl FnMut(&mut Firmware, &SimBoard<'_, L, F>),
    mut each: impl FnMut(SimEpisode, &Counters),
) -> Result<(), RunError> {
    fw.boot(board).map_err(RunError::Safe)?;
    let mut done = 0u32;
    let mut idle = 0u64;
    while done < episodes {
        before_tick(fw, board);
        let r = fw.tick(board);
        idle += 1;
        if r.episode.is_some()
            && let Some(e) = board.take_finished()
        {
            each(e, fw.counters());
            done += 1;
            idle = 0;
        }
        if let Mode::Safe(why) = fw.mode() {
            return Err(RunError::Safe(why));
        }
        if idle > 2 * (EPISODE_LEN as u64 + 1) {
            return Err(RunError::Stalled);
        }
    }
    Ok(())
}

impl<L: FnMut(&Event), F: Flash> Board for SimBoard<'_, L, F> {
    fn read_sensors(&mut self) -> Result<SensorFrame, Rejection> {
        let p = self.env.plant();
        let s = p.state();
        let tip = p.fingertip();
        let target = p.target();
        let mut f = SensorFrame {
            q: [s.qpos[0], s.qpos[1]],
            qdot: [s.qvel[0], s.qvel[1]],
            target,
            tip_minus_target: [tip[0] - target[0], tip[1] - target[1]],
        };
        if self.setup.nan_at_tick == Some(self.ticks) {
            f.q[0] = f32::NAN;
        }
        Ok(f)
    }

    fn write_motors(&mut self, cmd: MotorCommand) {
        let lag = usize::from(self.setup.drive_lag).min(MAX_DRIVE_LAG);
        let applied = if self.injected && lag > 0 {
            self.sent[lag - 1]
        } else {
            cmd.0
        };
        self.sent.copy_within(0..MAX_DRIVE_LAG - 1, 1);
        self.sent[0] = cmd.0;
        match self.env.step(applied) {
            Ok(o) => {
                self.ep_return += o.reward_dist + o.reward_ctrl;
                self.last_distance = o.distance;
            }
            Err(_) => self.env_errors += 1,
        }
        self.ticks += 1;
        self.ep_ticks += 1;
        self.maybe_inject();
    }

    fn now_us(&self) -> u64 {
        self.now_us
    }

    fn wait_until(&mut self, deadline_us: u64) {
        self.now_us = self.now_us.max(deadline_us);
    }

    fn model_blob(&self) -> &[u8] {
        self.blob
    }

    fn fault_announced(&self) -> bool {
        self.setup.announce && self.injected
    }

    fn new_episode(&mut self) {
        self.finished = Some(SimEpisode {
            index: self.episode,
            dense_return: self.ep_return,
            final_distance: self.last_distance,
            faulted: self.injected,
        });
        self.ep_return = 0.0;
        self.episode += 1;
        self.ep_ticks = 0;
        self.env.reset();
        self.maybe_inject();
    }

    fn log(&mut self, event: &Event) {
        (self.log)(event)
    }

    fn flash(&mut self) -> Option<&mut dyn Flash> {
        self.flash.as_mut().map(|f| f as &mut dyn Flash)
    }
}
