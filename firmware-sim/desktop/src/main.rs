//! Desktop board for the faultflow firmware: the firmware (unchanged, `no_std`) controls the
//! simulated Reacher arm; a fault is injected and announced at a chosen episode; the firmware
//! adapts on-device with the per-tick compute budget of the Cortex-M4F. The same pre-fault
//! policy is also run without adaptation (the baseline) on the same seeds and episodes.
//!
//! Writes `returns.csv` (per-episode dense returns of both runs), `returns.png` and
//! `summary.json` to `--out`.

use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, ValueEnum};
use faultflow_core::bundle::{ObsNorm, SamplerParams};
use faultflow_core::device::{DeviceFlowNet, DeviceRetrievalNet, EPISODE_LEN};
use faultflow_core::plan::PlanConfig;
use faultflow_core::{DeviceBundle, FaultSpec, SampleMode, SplitMix64};
use faultflow_firmware::firmware::{CANDIDATES_DEFAULT, SLICE_FLOP_DEFAULT};
use faultflow_firmware::persist::{DEVICE_SLOT_LEN, DeviceFlash, SLOTS};
use faultflow_firmware::{
    AdaptWhen, BootSource, Event, Firmware, FirmwareConfig, Flash, Mode, PlanWhen, RollbackCause,
    SimBoard, SimSetup, SlotError, StoredReward, run_episodes,
};
use std::fs;
use std::path::{Path, PathBuf};

mod plot;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum ReplayOnFault {
    /// Keep the pre-fault episodes in the ring (the study's `params+buffer`).
    Keep,
    /// Clear the ring at the announcement (the study's `params`).
    Clear,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Reward {
    /// `reward_dist` of the last step (the CFlowNets reference, the study).
    SparseDist,
    /// The episode's mean dense reward (charges the control cost too).
    MeanDense,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Mode_ {
    /// Sample a candidate with probability ∝ F (what the device does while adapting).
    Proportional,
    /// The candidate with the largest F.
    Argmax,
}

/// Run the faultflow firmware on a simulated Reacher arm: healthy episodes, an announced
/// fault, then on-device adaptation at the Cortex-M4F's compute budget; compare with the
/// same policy unadapted.
#[derive(Parser, Debug)]
#[command(name = "faultflow-firmware-desktop", version)]
struct Cli {
    /// Model blob (a DeviceBundle, e.g. from `faultflow export`). Default: the device's
    /// shipped blob, `firmware-sim/blobs/reacher-h56-log.ffpb` (built in; the one the QEMU
    /// binary embeds).
    #[arg(long, value_name = "FILE", conflicts_with = "pretrain")]
    blob: Option<PathBuf>,
    /// Instead of a blob, pre-train one on the healthy arm with the firmware's own loop, in
    /// the device's log-flow form (see --pretrain-episodes).
    #[arg(long)]
    pretrain: bool,
    /// Fault to inject, as an env name: `normal | ITEM[@SEV][~RAMP](+...)` with the study's
    /// kinds (rom, damping, actuator, structural), its coded presets (rom-xml, damping-xml,
    /// actuator-xml, structural-xml, structural-l-xml) or parameter edits (`gear[0]=150`,
    /// `damping=10`, `range[1]=-0.5:0.5`, `link_radius=0.1`, `bend=-30deg`), and
    /// `targets=reachable`; e.g. `rom`, `damping@0.5`, `actuator~5000`, `gear[0]=150+rom`.
    /// `faultflow env --list` lists them all; `faultflow env ARM.toml` prints the edits an
    /// arm file stands for.
    #[arg(long, default_value = "rom", value_name = "SPEC")]
    fault: String,
    /// Episode (0-based) in which the fault is injected (at its start unless --fault-at-tick).
    #[arg(long, default_value_t = 20, value_name = "N")]
    fault_at_episode: u32,
    /// Commands into that episode after which the fault comes in (0: at its start; 1–49:
    /// mid-episode, as a real fault does).
    #[arg(long, default_value_t = 0, value_name = "TICKS")]
    fault_at_tick: u32,
    /// Do not raise the board's fault input: the firmware's own detector must notice the
    /// fault (its alarms are logged as "fault detected").
    #[arg(long)]
    unannounced: bool,
    /// Episodes in the whole run (healthy + after the fault).
    #[arg(long, default_value_t = 420, value_name = "N")]
    episodes: u32,
    /// Seed of the env draws and of the firmware (candidates, minibatches).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory (created).
    #[arg(long, default_value = "runs/firmware-desktop", value_name = "DIR")]
    out: PathBuf,
    /// Replay ring at the fault: keep (params+buffer) or clear (params).
    #[arg(long, value_enum, default_value_t = ReplayOnFault::Keep)]
    replay: ReplayOnFault,
    /// Candidate actions per selection (M).
    #[arg(long, default_value_t = CANDIDATES_DEFAULT, value_name = "M")]
    candidates: u32,
    /// How the acting action is picked from the candidates.
    #[arg(long, value_enum, default_value_t = Mode_::Argmax)]
    mode: Mode_,
    /// Argmax: local refinement with this many more candidates around the argmax (0: none).
    #[arg(long, default_value_t = FirmwareConfig::DEFAULT.refine, value_name = "M2")]
    refine: u32,
    /// Half-width of the refinement box.
    #[arg(long, default_value_t = FirmwareConfig::DEFAULT.refine_width, value_name = "W")]
    refine_width: f32,
    /// What the refinement acts with: the flow-weighted mean of its candidates, or the
    /// better of the two argmaxes.
    #[arg(long, value_enum, default_value_t = if FirmwareConfig::DEFAULT.refine_mean { RefineReadout::Mean } else { RefineReadout::Argmax })]
    refine_readout: RefineReadout,
    /// Fine-tuning FLOPs per 20 ms tick (default: what the Cortex-M4F does in the time a
    /// tick leaves after action selection, measured under QEMU; see the README).
    #[arg(long, default_value_t = SLICE_FLOP_DEFAULT, value_name = "FLOP")]
    slice_flop: u64,
    /// Terminal reward stored in the replay ring (pre-training and adaptation).
    #[arg(long, value_enum, default_value_t = Reward::SparseDist)]
    reward: Reward,
    /// Adam learning rate of both networks during adaptation.
    #[arg(long, default_value_t = FirmwareConfig::DEFAULT.fine_tune.flow_adam.lr, value_name = "LR")]
    lr: f32,
    /// Decay of the Polyak average of the fine-tuned weights the adapting firmware acts with
    /// (0: act with the fine-tuned weights themselves).
    #[arg(long, default_value_t = FirmwareConfig::DEFAULT.act_average, value_name = "D")]
    act_average: f32,
    /// Divergence guard: roll back when the mean return of the last 10 episodes is below.
    #[arg(long, default_value_t = FirmwareConfig::DEFAULT.return_floor, allow_negative_numbers = true)]
    return_floor: f32,
    /// Relative divergence guard: roll back to the best weights since the fault when the
    /// 10-episode mean return falls more than this below the best 10-episode mean (off when
    /// not given).
    #[arg(long, value_name = "RETURN")]
    return_drop: Option<f32>,
    /// Skip the unadapted baseline run.
    #[arg(long)]
    no_baseline: bool,
    /// Episodes of pre-training on the healthy arm when no --blob is given.
    #[arg(long, default_value_t = 300, value_name = "N")]
    pretrain_episodes: u32,
    /// Fine-tuning updates per pre-training episode (desktop compute, not the chip's).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pretrain_updates: u32,
    /// Write the blob that was used (pre-trained or given) to this file.
    #[arg(long, value_name = "FILE")]
    save_blob: Option<PathBuf>,
    /// Flash image of the two weight slots (2 × 16 KiB), kept across runs: the adapted run
    /// boots the newest valid slot in it (if any, and if it was adapted from the same blob)
    /// and writes its last-good weights back into it. Created (erased) when missing.
    #[arg(long, value_name = "FILE")]
    flash: Option<PathBuf>,
    /// Episodes between two flash writes (the first snapshot after boot is always written).
    #[arg(long, default_value_t = FirmwareConfig::DEFAULT.persist_every, value_name = "N")]
    persist_every: u32,
    /// Do not plan in the adapted run. By default (the firmware's) the flow's action is a
    /// proposal and MPPI rollouts of the identifier's model under ĉ choose the command; the
    /// frozen baseline never plans.
    #[arg(long)]
    no_plan: bool,
    /// Plan only after the fault (announced or detected), not every tick.
    #[arg(long)]
    plan_after_fault: bool,
    /// Rollouts per tick.
    #[arg(long, default_value_t = PlanConfig::DEFAULT.samples, value_name = "K")]
    plan_samples: u32,
    /// Steps per rollout
    #[arg(long, default_value_t = PlanConfig::DEFAULT.horizon, value_name = "H")]
    plan_horizon: u32,
    /// Half-width of a rollout's sustained offset
    #[arg(long, default_value_t = PlanConfig::DEFAULT.noise, value_name = "W")]
    plan_noise: f32,
    /// Half-width of the per-step jitter
    #[arg(long, default_value_t = PlanConfig::DEFAULT.jitter, value_name = "W")]
    plan_jitter: f32,
    /// MPPI temperature, cost units
    #[arg(long, default_value_t = PlanConfig::DEFAULT.temperature, value_name = "T")]
    plan_temperature: f32,
    /// Weight of a rollout's final distance
    #[arg(long, default_value_t = PlanConfig::DEFAULT.terminal, value_name = "W")]
    plan_terminal: f32,
    /// RK4 steps per 20 ms in the rollouts (0: the arm's own, 2; 1 halves the cost).
    #[arg(long, default_value_t = PlanConfig::DEFAULT.substeps, value_name = "N")]
    plan_substeps: u32,
    /// No fine-tuning in the adapted run (identification and planning only): the same as
    /// `--fine-tune never`.
    #[arg(long)]
    no_fine_tune: bool,
    /// When the adapted run fine-tunes: `unexplained` (the firmware's default: after a fault,
    /// once the identified model leaves 5 episodes in a row with a mean normalised prediction
    /// error ≥ --fallback-residual; planning stops then), `after-fault` (from the fault on,
    /// the study's on-device adaptation) or `never`.
    #[arg(long, value_enum, default_value_t = FineTune::Unexplained)]
    fine_tune: FineTune,
    /// The fallback's residual threshold (`--fine-tune unexplained`).
    #[arg(long, default_value_t = FirmwareConfig::DEFAULT.fallback.residual, value_name = "Z")]
    fallback_residual: f32,
    /// With the fault, the drive applies the command sent this many ticks earlier (0–4: a
    /// bus latency no arm edit expresses; `--fault normal --drive-lag 1` is the lag alone).
    #[arg(long, default_value_t = 0, value_name = "TICKS",
          value_parser = clap::value_parser!(u8).range(0..=faultflow_firmware::sim::MAX_DRIVE_LAG as i64))]
    drive_lag: u8,
}

/// What the local refinement acts with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum RefineReadout {
    /// The flow-weighted mean of the refinement's candidates.
    Mean,
    /// The better of the first argmax and the refinement's.
    Argmax,
}

/// `--fine-tune`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum FineTune {
    Unexplained,
    AfterFault,
    Never,
}

/// One run's per-episode record.
#[derive(Clone, Copy, Debug, Default)]
struct Row {
    ret: f32,
    /// Fingertip–target distance after the episode's last step (m).
    distance: f32,
    updates: u32,
    rollbacks: u32,
    /// The identifier's mean normalised prediction error over the episode.
    residual: f32,
}

struct RunOut {
    rows: Vec<Row>,
    final_mode: Mode,
    counters: faultflow_firmware::Counters,
    booted_from: BootSource,
}

fn config(cli: &Cli, adapt: AdaptWhen) -> FirmwareConfig {
    let mut cfg = FirmwareConfig {
        seed: cli.seed,
        candidates: cli.candidates,
        mode: match cli.mode {
            Mode_::Proportional => SampleMode::Proportional,
            Mode_::Argmax => SampleMode::Argmax,
        },
        refine: cli.refine,
        refine_width: cli.refine_width,
        refine_mean: cli.refine_readout == RefineReadout::Mean,
        act_average: cli.act_average,
        adapt,
        keep_replay_on_fault: cli.replay == ReplayOnFault::Keep,
        stored_reward: match cli.reward {
            Reward::SparseDist => StoredReward::SparseDist,
            Reward::MeanDense => StoredReward::MeanDense,
        },
        slice_flop: cli.slice_flop,
        return_floor: cli.return_floor,
        return_drop: cli.return_drop.unwrap_or(f32::INFINITY),
        persist_every: cli.persist_every,
        ..FirmwareConfig::DEFAULT
    };
    cfg.fine_tune.flow_adam.lr = cli.lr;
    cfg.fine_tune.retrieval_adam.lr = cli.lr;
    cfg
}

/// The adapted run's configuration: fine-tuning as --fine-tune says (never with
/// --no-fine-tune), the planner unless --no-plan.
fn adapted_config(cli: &Cli) -> FirmwareConfig {
    let adapt = match (cli.no_fine_tune, cli.fine_tune) {
        (true, _) | (false, FineTune::Never) => AdaptWhen::Never,
        (false, FineTune::Unexplained) => AdaptWhen::Unexplained,
        (false, FineTune::AfterFault) => AdaptWhen::AfterFault,
    };
    FirmwareConfig {
        fallback: faultflow_firmware::Fallback {
            residual: cli.fallback_residual,
            ..FirmwareConfig::DEFAULT.fallback
        },
        plan: (!cli.no_plan).then_some(PlanConfig {
            samples: cli.plan_samples,
            horizon: cli.plan_horizon,
            noise: cli.plan_noise,
            jitter: cli.plan_jitter,
            temperature: cli.plan_temperature,
            terminal: cli.plan_terminal,
            substeps: cli.plan_substeps,
        }),
        plan_when: if cli.plan_after_fault {
            PlanWhen::AfterFault
        } else {
            PlanWhen::Always
        },
        ..config(cli, adapt)
    }
}

/// Runs the firmware on a fresh simulated board for `episodes` episodes (with the flash
/// slots in `flash`, if given).
fn run(
    cfg: FirmwareConfig,
    setup: SimSetup,
    blob: &[u8],
    episodes: u32,
    fw_out: Option<&mut Option<Box<Firmware>>>,
    flash: Option<&mut DeviceFlash>,
) -> Result<RunOut> {
    let residuals = std::cell::RefCell::new(Vec::with_capacity(episodes as usize));
    let board = SimBoard::new(setup, blob, |e: &Event| {
        if let Event::Episode(r) = e {
            residuals.borrow_mut().push(r.residual);
        }
        // Return-guard rollbacks are counted in the summary; only the unusual ones are shown.
        let shown = match e {
            Event::SafeMode(_)
            | Event::FineTuneStarted { .. }
            | Event::Restored { .. }
            | Event::Persisted { .. }
            | Event::PersistFailed { .. } => true,
            // The first alarm only: a fault being re-identified alarms again.
            Event::FaultDetected { count, .. } => *count == 1,
            Event::SlotRejected { reason, .. } => *reason != SlotError::Empty,
            Event::RolledBack { cause, .. } => !matches!(
                cause,
                RollbackCause::ReturnDrop | RollbackCause::ReturnCollapse
            ),
            _ => false,
        };
        if shown {
            eprintln!("firmware: {e}");
        }
    })
    .map_err(|e| anyhow!("simulator: {e}"))?;
    let mut out = match flash {
        Some(f) => drive(cfg, board.with_flash(f), episodes, fw_out),
        None => drive(cfg, board, episodes, fw_out),
    }?;
    for (row, z) in out.rows.iter_mut().zip(residuals.into_inner()) {
        row.residual = z;
    }
    Ok(out)
}

fn drive<L: FnMut(&Event), F: Flash>(
    cfg: FirmwareConfig,
    mut board: SimBoard<'_, L, F>,
    episodes: u32,
    fw_out: Option<&mut Option<Box<Firmware>>>,
) -> Result<RunOut> {
    let mut fw = Box::new(Firmware::new(cfg));
    let mut rows = Vec::with_capacity(episodes as usize);
    run_episodes(&mut fw, &mut board, episodes, |sim, c| {
        rows.push(Row {
            ret: sim.dense_return,
            distance: sim.final_distance,
            updates: c.updates,
            rollbacks: c.rollbacks,
            residual: 0.0,
        })
    })
    .map_err(|e| anyhow!("{e}"))?;
    let out = RunOut {
        rows,
        final_mode: fw.mode(),
        counters: *fw.counters(),
        booted_from: fw.boot_source(),
    };
    if let Some(slot) = fw_out {
        *slot = Some(fw);
    }
    Ok(out)
}

fn encode(b: &DeviceBundle) -> Result<Vec<u8>> {
    let mut buf = vec![0u8; DeviceBundle::MAX_ENCODED_LEN];
    let n = b
        .encode(&mut buf)
        .map_err(|e| anyhow!("encode blob: {e}"))?;
    buf.truncate(n);
    Ok(buf)
}

/// Pre-trains a blob on the healthy arm with the firmware's own loop.
fn pretrain(cli: &Cli) -> Result<Vec<u8>> {
    let mut rng = SplitMix64::new(cli.seed ^ 0x005E_ED0F_B10B);
    let mut init = DeviceBundle {
        sampler: SamplerParams {
            explore_candidates: cli.candidates,
            eval_candidates: cli.candidates,
            mode: SampleMode::Proportional,
            ..SamplerParams::DEFAULT
        },
        // The host's `device-log` form: the device has no retrieval network, so it needs the
        // observed parent.
        form: faultflow_core::FlowForm {
            step_beta: 30.0,
            terminal_beta: 30.0,
            ..faultflow_core::FlowForm::LOG_RESIDUAL
        },
        flow: DeviceFlowNet::zeroed(),
        retrieval: DeviceRetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: None,
    };
    init.flow.init(&mut rng);
    init.retrieval.init(&mut rng);
    let blob0 = encode(&init)?;
    type Tuner = faultflow_core::device::DeviceFineTuner;
    // One update per episode: a step sliced over the episode, as a device with 50× the
    // chip's compute would run it. More: whole steps every EPISODE_LEN / N ticks.
    let n = cli.pretrain_updates.max(1);
    let (per_tick, interval) = if n == 1 {
        (
            Tuner::step_flop_in(true, true, false).div_ceil(EPISODE_LEN as u64 - 2),
            0,
        )
    } else {
        (u64::MAX, (EPISODE_LEN as u32).div_ceil(n))
    };
    let cfg = FirmwareConfig {
        slice_flop: per_tick,
        step_interval_ticks: interval,
        adapt: AdaptWhen::Always,
        // Pre-training acts with the weights it trains (the exported blob is those weights).
        act_average: 0.0,
        ..config(cli, AdaptWhen::Always)
    };
    let setup = SimSetup {
        seed: cli.seed.wrapping_add(1_000_003),
        fault: FaultSpec::HEALTHY,
        fault_at_episode: None,
        nan_at_tick: None,
        drive_lag: 0,
        fault_at_tick: 0,
        announce: true,
    };
    let mut fw = None;
    let out = run(
        cfg,
        setup,
        &blob0,
        cli.pretrain_episodes,
        Some(&mut fw),
        None,
    )?;
    let fw = fw.ok_or_else(|| anyhow!("pre-training produced no firmware"))?;
    let n = out.rows.len();
    let last = mean(out.rows.iter().rev().take(10).map(|r| r.ret));
    eprintln!(
        "pre-trained on the healthy arm: {n} episodes, {} updates, {} rollbacks, last-10 return {last:.2}",
        out.counters.updates, out.counters.rollbacks
    );
    encode(&fw.export_bundle(init.sampler))
}

/// Reads a flash image (both slots back to back); erased when the file does not exist.
fn read_flash(path: &Path) -> Result<Box<DeviceFlash>> {
    let mut flash = Box::new(DeviceFlash::new());
    if !path.exists() {
        return Ok(flash);
    }
    let bytes = fs::read(path).with_context(|| format!("read flash image {}", path.display()))?;
    if bytes.len() != SLOTS * DEVICE_SLOT_LEN {
        bail!(
            "flash image {} has {} bytes, expected {}",
            path.display(),
            bytes.len(),
            SLOTS * DEVICE_SLOT_LEN
        );
    }
    for (s, chunk) in bytes.chunks_exact(DEVICE_SLOT_LEN).enumerate() {
        flash.slot_mut(s).copy_from_slice(chunk);
    }
    Ok(flash)
}

fn write_flash(path: &Path, flash: &DeviceFlash) -> Result<()> {
    let mut bytes = Vec::with_capacity(SLOTS * DEVICE_SLOT_LEN);
    for s in 0..SLOTS {
        bytes.extend_from_slice(flash.slot(s));
    }
    fs::write(path, bytes).with_context(|| format!("write flash image {}", path.display()))
}

fn mean(xs: impl Iterator<Item = f32>) -> f64 {
    let (s, n) = xs.fold((0.0f64, 0usize), |(s, n), x| (s + f64::from(x), n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

fn write_csv(path: &Path, fault_at: u32, a: &[Row], b: Option<&[Row]>) -> Result<()> {
    let mut s = String::from(
        "episode,phase,return_adapted,return_unadapted,updates,rollbacks,distance_adapted,distance_unadapted,residual_adapted\n",
    );
    for (i, r) in a.iter().enumerate() {
        let phase = if (i as u32) < fault_at {
            "healthy"
        } else {
            "fault"
        };
        let other = b.and_then(|b| b.get(i));
        let u = other.map(|r| format!("{:.6}", r.ret)).unwrap_or_default();
        let ud = other
            .map(|r| format!("{:.6}", r.distance))
            .unwrap_or_default();
        s.push_str(&format!(
            "{i},{phase},{:.6},{u},{},{},{:.6},{ud},{:.4}\n",
            r.ret, r.updates, r.rollbacks, r.distance, r.residual
        ));
    }
    fs::write(path, s).with_context(|| format!("write {}", path.display()))
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let cli = Cli::try_parse().unwrap_or_else(|e| {
        use clap::error::ErrorKind;
        match e.kind() {
            ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => e.exit(),
            _ => {
                // One line: the first line of clap's message.
                let msg = e.to_string();
                let first = msg
                    .lines()
                    .next()
                    .unwrap_or("invalid arguments")
                    .to_string();
                eprintln!("{first} (see --help)");
                std::process::exit(2);
            }
        }
    });
    let fault = FaultSpec::parse(&cli.fault)
        .map_err(|e| anyhow!("--fault {:?}: {}", cli.fault, e.in_context(&cli.fault)))?;
    if cli.fault_at_tick as usize >= faultflow_core::device::EPISODE_LEN {
        bail!(
            "--fault-at-tick {} must be below the episode length {}",
            cli.fault_at_tick,
            faultflow_core::device::EPISODE_LEN
        );
    }
    if cli.episodes == 0 || cli.fault_at_episode >= cli.episodes {
        bail!(
            "--fault-at-episode ({}) must be below --episodes ({})",
            cli.fault_at_episode,
            cli.episodes
        );
    }
    if cli.candidates == 0 || cli.slice_flop == 0 {
        bail!("--candidates and --slice-flop must be positive");
    }
    let blob = match &cli.blob {
        Some(p) => fs::read(p).with_context(|| format!("read blob {}", p.display()))?,
        None if cli.pretrain => pretrain(&cli)?,
        None => faultflow_firmware::blob::SHIPPED.to_vec(),
    };
    // Check the blob up front so a bad file gives a clear one-line error.
    DeviceBundle::decode(&blob).map_err(|e| anyhow!("blob: {e}"))?;
    if let Some(p) = &cli.save_blob {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir)?;
        }
        fs::write(p, &blob).with_context(|| format!("write {}", p.display()))?;
    }
    fs::create_dir_all(&cli.out).with_context(|| format!("create {}", cli.out.display()))?;
    let setup = SimSetup {
        seed: cli.seed,
        fault,
        fault_at_episode: Some(cli.fault_at_episode),
        nan_at_tick: None,
        drive_lag: cli.drive_lag,
        fault_at_tick: cli.fault_at_tick,
        announce: !cli.unannounced,
    };
    let mut flash = cli.flash.as_deref().map(read_flash).transpose()?;
    let adapted = run(
        adapted_config(&cli),
        setup,
        &blob,
        cli.episodes,
        None,
        flash.as_deref_mut(),
    )?;
    if let (Some(p), Some(f)) = (&cli.flash, &flash) {
        write_flash(p, f)?;
    }
    let baseline = if cli.no_baseline {
        None
    } else {
        Some(run(
            // Frozen: the blob as shipped, neither fine-tuned nor planning.
            FirmwareConfig {
                plan: None,
                ..config(&cli, AdaptWhen::Never)
            },
            setup,
            &blob,
            cli.episodes,
            None,
            None,
        )?)
    };
    let f = cli.fault_at_episode as usize;
    let last10 = |rows: &[Row]| mean(rows.iter().rev().take(10).map(|r| r.ret));
    let pre = mean(adapted.rows[f.saturating_sub(10)..f].iter().map(|r| r.ret));
    let first = mean(
        adapted.rows[f..(f + 10).min(adapted.rows.len())]
            .iter()
            .map(|r| r.ret),
    );
    let a10 = last10(&adapted.rows);
    let b10 = baseline.as_ref().map(|b| last10(&b.rows));
    write_csv(
        &cli.out.join("returns.csv"),
        cli.fault_at_episode,
        &adapted.rows,
        baseline.as_ref().map(|b| b.rows.as_slice()),
    )?;
    plot::returns_png(
        &cli.out.join("returns.png"),
        &format!("{} (seed {}), fault at episode {}", cli.fault, cli.seed, f),
        f,
        &adapted.rows.iter().map(|r| r.ret).collect::<Vec<_>>(),
        baseline
            .as_ref()
            .map(|b| b.rows.iter().map(|r| r.ret).collect::<Vec<_>>())
            .as_deref(),
    )?;
    let c = adapted.counters;
    let json = format!(
        "{{\"fault\": \"{}\", \"seed\": {}, \"episodes\": {}, \"fault_at_episode\": {}, \
         \"slice_flop\": {}, \"candidates\": {}, \"replay\": \"{:?}\", \
         \"return_before_fault\": {:.4}, \"return_after_fault\": {:.4}, \
         \"adapted_last10\": {:.4}, \"unadapted_last10\": {}, \"updates\": {}, \
         \"rollbacks\": {}, \"episodes_recorded\": {}, \"episodes_skipped\": {}, \"mode\": \"{:?}\", \
         \"booted_from\": \"{}\", \"flash_writes\": {}, \"planned_ticks\": {}, \
         \"fallback_episode\": {}}}",
        cli.fault,
        cli.seed,
        cli.episodes,
        f,
        cli.slice_flop,
        cli.candidates,
        cli.replay,
        pre,
        first,
        a10,
        b10.map(|x| format!("{x:.4}"))
            .unwrap_or_else(|| "null".into()),
        c.updates,
        c.rollbacks,
        c.episodes_recorded,
        c.episodes_skipped,
        adapted.final_mode,
        adapted.booted_from,
        c.persist_writes,
        c.planned_ticks,
        // The first fine-tuned episode of the fallback, `null` when it never started.
        if c.fallback_episode > 0 {
            c.fallback_episode.to_string()
        } else {
            "null".into()
        },
    );
    fs::write(cli.out.join("summary.json"), format!("{json}\n"))?;
    println!("{json}");
    Ok(())
}
