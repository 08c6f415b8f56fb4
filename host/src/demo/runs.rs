//! The demo's runs through the firmware's own code path on the desktop board: the blob with
//! the firmware's defaults (it notices the fault, identifies the arm and plans on it), the
//! same with the arm's true model (the oracle), the study's fine-tuning loop (the old
//! adaptation), frozen, on the healthy arm, R\* frozen, and the open-loop zero and random
//! references, all on the same episodes.

use anyhow::{Result, anyhow};
use faultflow_core::{FaultSpec, SplitMix64};
use faultflow_firmware::board::MotorCommand;
use faultflow_firmware::{
    AdaptWhen, Event, Firmware, FirmwareConfig, SimBoard, SimEpisode, SimSetup, run_episodes_with,
};
use serde::Serialize;

/// The fixed healthy episodes every device blob is judged on (issue 13: 100 episodes, seed
/// 1000, the firmware's defaults).
pub const QUALITY_EPISODES: u32 = 100;
/// Their seed.
pub const QUALITY_SEED: u64 = 1000;

/// Per-episode dense returns of every run of one fault and seed, all on the same episodes.
#[derive(Debug)]
pub(super) struct Traces {
    pub(super) adapted: Vec<f32>,
    /// The defaults planning on the arm's true model (no identification error).
    pub(super) oracle: Vec<f32>,
    /// The study's loop: fine-tuning from the detected fault on, no planning.
    pub(super) fine_tune: Vec<f32>,
    pub(super) frozen: Vec<f32>,
    pub(super) healthy: Vec<f32>,
    pub(super) rstar: Option<Vec<f32>>,
    pub(super) zero: Vec<f32>,
    pub(super) random: Vec<f32>,
    pub(super) distance_adapted: Vec<f32>,
    pub(super) updates: u32,
    /// Ticks from the fault to the firmware's first alarm (defaults; `None`: never).
    pub(super) detection: Option<u32>,
    /// The defaults' fine-tuning fallback started.
    pub(super) fallback: bool,
}

/// The tick of the fault episode at which the fault is injected (unannounced).
pub(super) const FAULT_AT_TICK: u32 = 23;

/// The firmware's configurations the demo runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Run {
    /// The defaults: identification, planning, fine-tuning only as the fallback.
    Defaults,
    /// The study's on-device loop: fine-tuning from the fault on, no planning.
    FineTune,
    /// [`FirmwareConfig::FROZEN`]: neither fine-tuning nor planning.
    Frozen,
}

/// `run`'s configuration with `seed`.
pub(super) fn firmware_config(seed: u64, run: Run) -> FirmwareConfig {
    let base = match run {
        Run::Defaults => FirmwareConfig::DEFAULT,
        Run::FineTune => FirmwareConfig {
            adapt: AdaptWhen::AfterFault,
            plan: None,
            ..FirmwareConfig::DEFAULT
        },
        Run::Frozen => FirmwareConfig::FROZEN,
    };
    FirmwareConfig { seed, ..base }
}

/// What one firmware run did besides its episodes.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct RunInfo {
    /// Fine-tuning steps finished.
    pub(super) updates: u32,
    /// The first alarm: (episode, tick).
    pub(super) first_detection: Option<(u32, u32)>,
    /// The fine-tuning fallback started.
    pub(super) fallback: bool,
}

/// Episodes of one firmware run (returns, final distances) and what it did.
pub(super) fn firmware_run(
    blob: &[u8],
    setup: SimSetup,
    cfg: FirmwareConfig,
    episodes: u32,
) -> Result<(Vec<SimEpisode>, RunInfo)> {
    run_on_board(blob, setup, cfg, episodes, false)
}

/// [`firmware_run`]; with `oracle`, the firmware plans at every tick on the plant's own model
/// (healthy before the fault, faulted from its tick on, ramping with a progressive fault):
/// what identification could give at best.
fn run_on_board(
    blob: &[u8],
    setup: SimSetup,
    cfg: FirmwareConfig,
    episodes: u32,
    oracle: bool,
) -> Result<(Vec<SimEpisode>, RunInfo)> {
    let mut board =
        SimBoard::new(setup, blob, |_: &Event| {}).map_err(|e| anyhow!("simulator: {e}"))?;
    let mut fw = Box::new(Firmware::new(cfg));
    let mut eps = Vec::with_capacity(episodes as usize);
    let tell = |fw: &mut Firmware, b: &SimBoard<'_, _>| {
        if oracle {
            fw.set_plan_model(Some(*b.env().plant().model()));
        }
    };
    run_episodes_with(&mut fw, &mut board, episodes, tell, |e, _| eps.push(e))
        .map_err(|e| anyhow!("{} (seed {}): {e}", setup.fault, setup.seed))?;
    let info = RunInfo {
        updates: fw.counters().updates,
        first_detection: fw.first_detection(),
        fallback: fw.counters().fallback_episode > 0,
    };
    Ok((eps, info))
}

pub(super) fn open_loop(
    setup: SimSetup,
    episodes: u32,
    act: impl FnMut(&faultflow_firmware::SensorFrame) -> MotorCommand,
) -> Result<Vec<f32>> {
    let mut board =
        SimBoard::new(setup, &[], |_: &Event| {}).map_err(|e| anyhow!("simulator: {e}"))?;
    let mut r = Vec::with_capacity(episodes as usize);
    board.run_open_loop(episodes, act, |e| r.push(e.dense_return));
    Ok(r)
}

pub(super) fn returns(eps: &[SimEpisode]) -> Vec<f32> {
    eps.iter().map(|e| e.dense_return).collect()
}

/// The blob, frozen, on the healthy arm: the same episodes every fault of `seed` runs.
pub(super) fn healthy_trace(blob: &[u8], seed: u64, episodes: u32) -> Result<Vec<f32>> {
    let setup = SimSetup {
        seed,
        fault: FaultSpec::HEALTHY,
        fault_at_episode: None,
        nan_at_tick: None,
        drive_lag: 0,
        fault_at_tick: 0,
        announce: true,
    };
    let cfg = firmware_config(seed, Run::Frozen);
    Ok(returns(&firmware_run(blob, setup, cfg, episodes)?.0))
}

/// Every run of one fault and seed (`healthy`: that seed's [`healthy_trace`]).
pub(super) fn traces(
    blob: &[u8],
    rstar: Option<&[u8]>,
    fault: FaultSpec,
    seed: u64,
    healthy: (u32, &[f32]),
    after: u32,
) -> Result<Traces> {
    let (healthy, healthy_run) = healthy;
    let n = healthy + after;
    let setup = SimSetup {
        seed,
        fault,
        fault_at_episode: Some(healthy),
        nan_at_tick: None,
        drive_lag: 0,
        // Mid-episode and never announced: the firmware has to notice it.
        fault_at_tick: FAULT_AT_TICK,
        announce: false,
    };
    let (adapted, info) = firmware_run(blob, setup, firmware_config(seed, Run::Defaults), n)?;
    let (fine_tune, _) = firmware_run(blob, setup, firmware_config(seed, Run::FineTune), n)?;
    let frozen = firmware_run(blob, setup, firmware_config(seed, Run::Frozen), n)?.0;
    let oracle =
        returns(&run_on_board(blob, setup, firmware_config(seed, Run::Defaults), n, true)?.0);
    let rstar = rstar
        .map(|b| {
            firmware_run(b, setup, firmware_config(seed, Run::Frozen), n).map(|r| returns(&r.0))
        })
        .transpose()?;
    let len = faultflow_core::device::EPISODE_LEN as u32;
    let fault_tick = healthy * len + FAULT_AT_TICK;
    let detection = info
        .first_detection
        .map(|(e, t)| (e * len + t).saturating_sub(fault_tick));
    let zero = open_loop(setup, n, |_| MotorCommand::ZERO)?;
    let mut rng = SplitMix64::new(seed ^ 0x00D3_3D0A_11CE);
    let random = open_loop(setup, n, |_| {
        MotorCommand([2.0 * rng.unit_f32() - 1.0, 2.0 * rng.unit_f32() - 1.0])
    })?;
    Ok(Traces {
        distance_adapted: adapted.iter().map(|e| e.final_distance).collect(),
        adapted: returns(&adapted),
        oracle,
        fine_tune: returns(&fine_tune),
        frozen: returns(&frozen),
        healthy: healthy_run.to_vec(),
        rstar,
        zero,
        random,
        updates: info.updates,
        detection,
        fallback: info.fallback,
    })
}

/// The blob through the firmware's defaults on the healthy arm, [`QUALITY_EPISODES`] episodes
/// of seed [`QUALITY_SEED`]: mean return and mean final distance.
pub fn healthy_quality(blob: &[u8]) -> Result<Quality> {
    let setup = SimSetup {
        seed: QUALITY_SEED,
        fault: FaultSpec::HEALTHY,
        fault_at_episode: None,
        nan_at_tick: None,
        drive_lag: 0,
        fault_at_tick: 0,
        announce: true,
    };
    // The firmware's defaults on a healthy arm (no fault: nothing to fine-tune on).
    let cfg = FirmwareConfig {
        seed: QUALITY_SEED,
        ..FirmwareConfig::DEFAULT
    };
    let (eps, _) = firmware_run(blob, setup, cfg, QUALITY_EPISODES)?;
    Ok(Quality {
        episodes: QUALITY_EPISODES,
        seed: QUALITY_SEED,
        return_mean: mean(&returns(&eps)),
        distance_mean: mean(&eps.iter().map(|e| e.final_distance).collect::<Vec<_>>()),
    })
}

/// A blob's healthy quality on the firmware.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Quality {
    /// Episodes.
    pub episodes: u32,
    /// Their seed.
    pub seed: u64,
    /// Mean dense return.
    pub return_mean: f64,
    /// Mean final fingertip distance (m).
    pub distance_mean: f64,
}

/// The mean of `xs` in f64 (NaN for none).
pub(super) fn mean(xs: &[f32]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.iter().map(|&x| f64::from(x)).sum::<f64>() / xs.len() as f64
}
