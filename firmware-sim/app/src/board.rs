//! What the firmware needs from the hardware: the [`Board`] and where its log records go
//! (the readings it returns and their checks: [`crate::sensor`]).

use crate::event::Event;
use crate::persist::Flash;
use crate::sensor::{Rejection, SensorFrame};
use faultflow_core::device::ACTION;

/// Normalised motor command per joint, in `[-1, 1]` (torque = gear × command).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MotorCommand(pub [f32; ACTION]);

impl MotorCommand {
    /// No torque on either joint.
    pub const ZERO: Self = Self([0.0; 2]);
}

/// Where log records go (a UART, semihosting, a test's buffer).
pub trait LogSink {
    /// Takes one record. Must not block for long: it is called inside the control tick.
    fn log(&mut self, event: &Event);
}

/// Drops every record.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoLog;

impl LogSink for NoLog {
    fn log(&mut self, _event: &Event) {}
}

impl<F: FnMut(&Event)> LogSink for F {
    fn log(&mut self, event: &Event) {
        self(event)
    }
}

/// The hardware as the firmware sees it.
///
/// Per tick the firmware calls [`fault_announced`](Self::fault_announced),
/// [`read_sensors`](Self::read_sensors), [`write_motors`](Self::write_motors) exactly once
/// (zero torque when it cannot control), then [`wait_until`](Self::wait_until) the next tick.
/// After the last command of an episode ([`EPISODE_LEN`](faultflow_core::device::EPISODE_LEN)
/// ticks) it reads the sensors once more (the episode's final state) and calls
/// [`new_episode`](Self::new_episode); the reading after that is the next episode's first.
/// [`now_us`](Self::now_us) may be called any time, [`log`](Self::log) on events.
pub trait Board {
    /// Reads every sensor. `Err(Rejection::Unavailable)` when the read itself failed; the
    /// values are validated by the firmware, so a board passes them on raw.
    fn read_sensors(&mut self) -> Result<SensorFrame, Rejection>;
    /// Applies a command until the next call (zero-order hold). Always finite and in `[-1, 1]`.
    fn write_motors(&mut self, cmd: MotorCommand);
    /// Monotonic time in µs.
    fn now_us(&self) -> u64;
    /// Returns at `deadline_us` (at once when it has passed). A real board sleeps; a simulated
    /// one may jump its clock.
    fn wait_until(&mut self, deadline_us: u64);
    /// The read-only flash region holding the model blob (empty when nothing was flashed).
    fn model_blob(&self) -> &[u8];
    /// The fault input: true from the moment a fault is announced (latched by the firmware).
    fn fault_announced(&self) -> bool;
    /// An episode ended: the task sets a new target (in the simulator: the env resets).
    fn new_episode(&mut self);
    /// The log sink.
    fn log(&mut self, event: &Event);
    /// The two flash slots that keep adapted weights across a reboot
    /// ([`persist`](crate::persist)); `None` (the default) on a board without one, which then
    /// always boots the factory blob.
    fn flash(&mut self) -> Option<&mut dyn Flash> {
        None
    }
}
