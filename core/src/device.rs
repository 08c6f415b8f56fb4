//! The default on-device configuration, the complete adaptation state as one value, and
//! its memory table.
//!
//! # Choosing the sizes
//!
//! Budget: 96 KiB of the STM32F405's 128 KiB main SRAM for all adaptation state (the rest is
//! stack, plant, drivers), and a model blob of at most 64 KiB of its 1 MiB flash.
//!
//! The study's H = 256 is far out of reach: weights, gradient and two Adam moments are 16
//! bytes per parameter, and at H = 256 the flow network alone has ≈ 69 k parameters.
//!
//! **No retrieval network** (`RETRIEVAL_HIDDEN = 0`). The device runs the log-flow form with
//! the observed parent ([`crate::form`]): a state's inflow is the edge the episode took into
//! it, so the retrieval network `G` is never read. At H = 32 it took 2 858 of 4 363
//! parameters (45.7 KB with its gradient and moments); the host measured that flow width is
//! what limits the policy (H 32 → 64 halves the final distance, 0.09 → 0.05 m). So that
//! memory goes to the flow network: **H = 56**, 3 977 parameters, 63.6 KB with full f32 Adam
//! state, plus a 15.9 KB last-good copy in the firmware. H = 64 (5 057 parameters, 80.9 KB +
//! 20.2 KB) would not fit the chip's 128 KiB with the ring and a 16 KiB stack; 56 is the
//! widest multiple of 8 that does.
//!
//! An episode stores its 51 observations once (`s'_t = s_{t+1}`), 50 actions and 50
//! rewards: 660 `f32` = 2 640 B. **8 episodes** (400 transitions, 21.1 KB); a ring that small
//! also turns over within 8 episodes after a fault, so adaptation trains on post-fault data
//! quickly. Minibatches of **B = 4** episodes, **K = 15** uniform actions per state (so
//! λ = 16); the fine-tuning scratch (2K actions, one trace) is small because the backward pass
//! recomputes activations instead of storing them. See the memory test
//! (`tests/memory_budget.rs`) for the table, computed with `size_of` of these very types.

use crate::bundle::PolicyBundle;
use crate::finetune::FineTuner;
use crate::math::Float;
use crate::nn::{Adam, FlowNet, RetrievalNet};
use crate::replay::Replay;
use crate::sampler::SamplerScratch;
use core::mem::size_of;

/// State size (the Reacher observation's).
pub const STATE: usize = crate::OBS;
/// Action size (the Reacher action's).
pub const ACTION: usize = crate::ACT;
/// Hidden width of the flow network on the device.
pub const HIDDEN: usize = 56;
/// Hidden width of the retrieval network on the device (0: none; the observed-parent form
/// does not read one).
pub const RETRIEVAL_HIDDEN: usize = 0;
/// Steps per episode (the env's).
pub const EPISODE_LEN: usize = crate::env::EPISODE_LEN;
/// Episodes in the replay ring.
pub const REPLAY_EPISODES: usize = 8;
/// Episodes per fine-tuning minibatch.
pub const BATCH: usize = 4;
/// Uniform actions per state in the flow-matching loss.
pub const FLOW_ACTIONS: usize = 15;
/// Candidates per action selection (a run-time choice; this is the benchmarked default).
pub const SELECT_CANDIDATES: u32 = 256;
/// Bytes allowed for [`DeviceAdapter`].
pub const ADAPTATION_BUDGET: usize = 96 * 1024;
/// Bytes allowed for an encoded [`DeviceBundle`].
pub const BLOB_BUDGET: usize = 64 * 1024;

/// Everything a device needs to act and to keep learning: both networks, the replay ring,
/// the sampler scratch and the fine-tuner (gradients, Adam moments, scratch).
#[derive(Clone, Debug)]
pub struct Adapter<
    T,
    const S: usize,
    const A: usize,
    const H: usize,
    const HR: usize,
    const LEN: usize,
    const CAP: usize,
    const B: usize,
    const K: usize,
> {
    /// Edge-flow network.
    pub flow: FlowNet<T, S, A, H>,
    /// Retrieval network.
    pub retrieval: RetrievalNet<T, S, A, HR>,
    /// Recent episodes.
    pub replay: Replay<T, S, A, LEN, CAP>,
    /// Scratch of `select_action`.
    pub sampler: SamplerScratch<T, A, H>,
    /// Fine-tuning state.
    pub tuner: FineTuner<T, S, A, H, HR, LEN, B, K>,
}

impl<
    T: Float,
    const S: usize,
    const A: usize,
    const H: usize,
    const HR: usize,
    const LEN: usize,
    const CAP: usize,
    const B: usize,
    const K: usize,
> Adapter<T, S, A, H, HR, LEN, CAP, B, K>
{
    /// All zero (networks included: load or initialise them before use). `const`, so a
    /// firmware can put the adapter in a `static`.
    pub const fn new() -> Self {
        Self {
            flow: FlowNet::zeroed(),
            retrieval: RetrievalNet::zeroed(),
            replay: Replay::new(),
            sampler: SamplerScratch::new(),
            tuner: FineTuner::new(),
        }
    }
}

impl<
    T: Float,
    const S: usize,
    const A: usize,
    const H: usize,
    const HR: usize,
    const LEN: usize,
    const CAP: usize,
    const B: usize,
    const K: usize,
> Default for Adapter<T, S, A, H, HR, LEN, CAP, B, K>
{
    fn default() -> Self {
        Self::new()
    }
}

impl<
    const S: usize,
    const A: usize,
    const H: usize,
    const HR: usize,
    const LEN: usize,
    const CAP: usize,
    const B: usize,
    const K: usize,
> Adapter<f32, S, A, H, HR, LEN, CAP, B, K>
{
    /// Copies the networks of a loaded bundle in (and resets the optimiser state).
    pub fn load(&mut self, bundle: &PolicyBundle<S, A, H, HR>) {
        self.flow.clone_from(&bundle.flow);
        self.retrieval.clone_from(&bundle.retrieval);
        self.tuner.reset();
    }
}

/// The default device flow network.
pub type DeviceFlowNet = FlowNet<f32, STATE, ACTION, HIDDEN>;
/// The default device retrieval network.
pub type DeviceRetrievalNet = RetrievalNet<f32, STATE, ACTION, RETRIEVAL_HIDDEN>;
/// The default device replay ring.
pub type DeviceReplay = Replay<f32, STATE, ACTION, EPISODE_LEN, REPLAY_EPISODES>;
/// The default device fine-tuner.
pub type DeviceFineTuner =
    FineTuner<f32, STATE, ACTION, HIDDEN, RETRIEVAL_HIDDEN, EPISODE_LEN, BATCH, FLOW_ACTIONS>;
/// The default device sampler scratch.
pub type DeviceSamplerScratch = SamplerScratch<f32, ACTION, HIDDEN>;
/// The complete default on-device adaptation state.
pub type DeviceAdapter = Adapter<
    f32,
    STATE,
    ACTION,
    HIDDEN,
    RETRIEVAL_HIDDEN,
    EPISODE_LEN,
    REPLAY_EPISODES,
    BATCH,
    FLOW_ACTIONS,
>;
/// The default device model.
pub type DeviceBundle = PolicyBundle<STATE, ACTION, HIDDEN, RETRIEVAL_HIDDEN>;

/// One row of the memory table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MemoryLine {
    /// Component.
    pub name: &'static str,
    /// Bytes.
    pub bytes: usize,
}

/// Bytes of each component of [`DeviceAdapter`], from `size_of` of the real types. The rows
/// add up to `size_of::<DeviceAdapter>()` (the last row is whatever the fine-tuner holds
/// besides gradients and moments, padding included).
pub fn memory_table() -> [MemoryLine; 9] {
    let line = |name, bytes| MemoryLine { name, bytes };
    let flow = size_of::<DeviceFlowNet>();
    let retr = size_of::<DeviceRetrievalNet>();
    let flow_adam = size_of::<Adam<f32, DeviceFlowNet>>();
    let retr_adam = size_of::<Adam<f32, DeviceRetrievalNet>>();
    let tuner = size_of::<DeviceFineTuner>();
    let parts = [
        line("flow net weights", flow),
        line("retrieval net weights", retr),
        line("flow net gradient", flow),
        line("retrieval net gradient", retr),
        line("flow net Adam moments", flow_adam),
        line("retrieval net Adam moments", retr_adam),
        line("replay ring", size_of::<DeviceReplay>()),
        line("sampler scratch", size_of::<DeviceSamplerScratch>()),
        line(
            "fine-tuning scratch",
            tuner.saturating_sub(flow + retr + flow_adam + retr_adam),
        ),
    ];
    let sum: usize = parts.iter().map(|l| l.bytes).sum();
    // Any padding between the adapter's fields goes to the scratch row.
    let mut parts = parts;
    parts[8].bytes += size_of::<DeviceAdapter>().saturating_sub(sum);
    parts
}
