//! Sensor, clock and actuator faults around any [`Board`]: the hardware going wrong in the
//! ways a real arm's does, for testing what the firmware does about it.
//!
//! [`FaultInjector`] wraps a board and passes every call through, except where an
//! [`InjectedFaults`] entry says otherwise. Readings and ticks are counted from 0 (one reading
//! per tick in control). Everything is deterministic: the same faults on the same board give
//! the same run.

use crate::board::{Board, MotorCommand};
use crate::event::Event;
use crate::persist::Flash;
use crate::sensor::{Rejection, SensorFrame};

/// Readings `from .. from + len`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// First reading.
    pub from: u64,
    /// Readings.
    pub len: u64,
}

impl Window {
    fn contains(&self, i: u64) -> bool {
        i >= self.from && i - self.from < self.len
    }
}

/// Every `every`-th reading (from reading `every − 1`), joint 1's angle reads `by` rad off.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spikes {
    /// Period in readings (≥ 1).
    pub every: u64,
    /// Offset added to the angle (rad).
    pub by: f32,
}

/// Every `every`-th tick the board wakes `by_us` late.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Late {
    /// Period in ticks (≥ 1).
    pub every: u64,
    /// How late (µs).
    pub by_us: u64,
}

/// What goes wrong, and when.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct InjectedFaults {
    /// The readings freeze at the window's first one (a sensor or bus that stopped updating).
    pub stuck: Option<Window>,
    /// Periodic angle spikes.
    pub spikes: Option<Spikes>,
    /// Every this-many-th reading fails (a lost frame, a bus timeout).
    pub drop_every: Option<u64>,
    /// Late wake-ups.
    pub late: Option<Late>,
    /// At this tick the clock jumps by this much (µs; negative: back).
    pub clock_jump: Option<(u64, i64)>,
    /// This joint's motor is wired backwards (its command acts with the opposite sign).
    pub reversed_motor: Option<usize>,
    /// The sensor faults (stuck, spikes, drops) act only in the first `on` readings of every
    /// `on + off` (a loose connector: the fault comes and goes).
    pub intermittent: Option<(u64, u64)>,
}

/// A board with [`InjectedFaults`].
pub struct FaultInjector<B> {
    inner: B,
    faults: InjectedFaults,
    reads: u64,
    ticks: u64,
    frozen: Option<SensorFrame>,
    /// Clock offset from the inner board's (µs).
    offset: i64,
    /// `wait_until` calls whose deadline had already passed (a burst of catch-up ticks).
    already_due: u64,
    /// Longest single wait (µs of the inner board's clock).
    longest_wait_us: u64,
}

impl<B: Board> FaultInjector<B> {
    /// Wraps `inner`.
    pub fn new(inner: B, faults: InjectedFaults) -> Self {
        Self {
            inner,
            faults,
            reads: 0,
            ticks: 0,
            frozen: None,
            offset: 0,
            already_due: 0,
            longest_wait_us: 0,
        }
    }

    /// The wrapped board.
    pub fn inner(&self) -> &B {
        &self.inner
    }

    /// The wrapped board, mutable.
    pub fn inner_mut(&mut self) -> &mut B {
        &mut self.inner
    }

    /// `wait_until` calls that returned at once because their deadline had passed.
    pub fn already_due(&self) -> u64 {
        self.already_due
    }

    /// Sensor readings so far.
    pub fn reads(&self) -> u64 {
        self.reads
    }

    /// The longest single wait so far (µs).
    pub fn longest_wait_us(&self) -> u64 {
        self.longest_wait_us
    }

    fn sensor_faults_on(&self, i: u64) -> bool {
        match self.faults.intermittent {
            Some((on, off)) if on + off > 0 => i % (on + off) < on,
            _ => true,
        }
    }
}

impl<B: Board> Board for FaultInjector<B> {
    fn read_sensors(&mut self) -> Result<SensorFrame, Rejection> {
        let i = self.reads;
        self.reads += 1;
        let read = self.inner.read_sensors();
        if !self.sensor_faults_on(i) {
            self.frozen = None;
            return read;
        }
        let f = &self.faults;
        if f.drop_every
            .is_some_and(|k| k > 0 && (i + 1).is_multiple_of(k))
        {
            return Err(Rejection::Unavailable);
        }
        let mut frame = read?;
        match f.stuck {
            Some(w) if w.contains(i) => frame = *self.frozen.get_or_insert(frame),
            _ => self.frozen = None,
        }
        if let Some(s) = f.spikes
            && s.every > 0
            && (i + 1).is_multiple_of(s.every)
        {
            frame.q[1] += s.by;
        }
        Ok(frame)
    }

    fn write_motors(&mut self, mut cmd: MotorCommand) {
        if let Some(j) = self.faults.reversed_motor
            && let Some(c) = cmd.0.get_mut(j)
        {
            *c = -*c;
        }
        self.inner.write_motors(cmd);
    }

    fn now_us(&self) -> u64 {
        self.inner.now_us().saturating_add_signed(self.offset)
    }

    fn wait_until(&mut self, deadline_us: u64) {
        let t = self.ticks;
        self.ticks += 1;
        let now = self.now_us();
        if deadline_us <= now {
            self.already_due += 1;
        }
        let late = match self.faults.late {
            Some(l) if l.every > 0 && (t + 1).is_multiple_of(l.every) => l.by_us,
            _ => 0,
        };
        let before = self.inner.now_us();
        let inner_deadline = deadline_us
            .saturating_add(late)
            .saturating_add_signed(-self.offset);
        self.inner.wait_until(inner_deadline);
        let waited = self.inner.now_us().saturating_sub(before);
        self.longest_wait_us = self.longest_wait_us.max(waited);
        // The jump happens as this tick ends: the next tick starts on the jumped clock.
        if let Some((at, by)) = self.faults.clock_jump
            && at == t
        {
            self.offset = self.offset.saturating_add(by);
        }
    }

    fn model_blob(&self) -> &[u8] {
        self.inner.model_blob()
    }

    fn fault_announced(&self) -> bool {
        self.inner.fault_announced()
    }

    fn new_episode(&mut self) {
        self.inner.new_episode();
    }

    fn log(&mut self, event: &Event) {
        self.inner.log(event);
    }

    fn flash(&mut self) -> Option<&mut dyn Flash> {
        self.inner.flash()
    }
}
