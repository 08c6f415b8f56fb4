//! The demo's runs through the firmware's own code path on the desktop board: the blob
//! adapting after the fault, frozen, on the healthy arm, R\* frozen, and the open-loop
//! zero and random references, all on the same episodes.

use anyhow::{Result, anyhow};
use faultflow_core::{FaultSpec, SplitMix64};
use faultflow_firmware::board::MotorCommand;
use faultflow_firmware::{
    AdaptWhen, Event, Firmware, FirmwareConfig, SimBoard, SimEpisode, SimSetup, run_episodes,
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
    pub(super) adapted_params: Vec<f32>,
    pub(super) frozen: Vec<f32>,
    pub(super) healthy: Vec<f32>,
    pub(super) rstar: Option<Vec<f32>>,
    pub(super) zero: Vec<f32>,
    pub(super) random: Vec<f32>,
    pub(super) distance_adapted: Vec<f32>,
    pub(super) updates: u32,
}

/// The tick of the fault episode at which the fault is injected (unannounced).
pub(super) const FAULT_AT_TICK: u32 = 23;

/// The firmware's defaults with `seed`, adapting after the fault or never. Planning on the
/// identified plant (a default) stays on when adapting; a run that never adapts is the frozen
/// reference ([`FirmwareConfig::FROZEN`]: no planning either).
pub(super) fn firmware_config(seed: u64, adapt: AdaptWhen, keep_replay: bool) -> FirmwareConfig {
    let base = if adapt == AdaptWhen::Never {
        FirmwareConfig::FROZEN
    } else {
        FirmwareConfig::DEFAULT
    };
    FirmwareConfig {
        seed,
        adapt,
        keep_replay_on_fault: keep_replay,
        ..base
    }
}

/// Episodes of one firmware run (returns, final distances, fine-tuning steps).
pub(super) fn firmware_run(
    blob: &[u8],
    setup: SimSetup,
    cfg: FirmwareConfig,
    episodes: u32,
) -> Result<(Vec<SimEpisode>, u32)> {
    let mut board =
        SimBoard::new(setup, blob, |_: &Event| {}).map_err(|e| anyhow!("simulator: {e}"))?;
    let mut fw = Box::new(Firmware::new(cfg));
    let mut eps = Vec::with_capacity(episodes as usize);
    run_episodes(&mut fw, &mut board, episodes, |e, _| eps.push(e))
        .map_err(|e| anyhow!("{} (seed {}): {e}", setup.fault, setup.seed))?;
    Ok((eps, fw.counters().updates))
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
        fault_at_tick: 0,
        announce: true,
    };
    let cfg = firmware_config(seed, AdaptWhen::Never, true);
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
        // Mid-episode and never announced: the firmware has to notice it.
        fault_at_tick: FAULT_AT_TICK,
        announce: false,
    };
    let (adapted, updates) = firmware_run(
        blob,
        setup,
        firmware_config(seed, AdaptWhen::AfterFault, true),
        n,
    )?;
    let (adapted_params, _) = firmware_run(
        blob,
        setup,
        firmware_config(seed, AdaptWhen::AfterFault, false),
        n,
    )?;
    let frozen = firmware_run(
        blob,
        setup,
        firmware_config(seed, AdaptWhen::Never, true),
        n,
    )?
    .0;
    let rstar = rstar
        .map(|b| {
            firmware_run(b, setup, firmware_config(seed, AdaptWhen::Never, true), n)
                .map(|r| returns(&r.0))
        })
        .transpose()?;
    let zero = open_loop(setup, n, |_| MotorCommand::ZERO)?;
    let mut rng = SplitMix64::new(seed ^ 0x00D3_3D0A_11CE);
    let random = open_loop(setup, n, |_| {
        MotorCommand([2.0 * rng.unit_f32() - 1.0, 2.0 * rng.unit_f32() - 1.0])
    })?;
    Ok(Traces {
        distance_adapted: adapted.iter().map(|e| e.final_distance).collect(),
        adapted: returns(&adapted),
        adapted_params: returns(&adapted_params),
        frozen: returns(&frozen),
        healthy: healthy_run.to_vec(),
        rstar,
        zero,
        random,
        updates,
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
