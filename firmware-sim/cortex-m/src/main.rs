//! The faultflow firmware on an STM32F405 (Cortex-M4F, QEMU `netduinoplus2`).
//!
//! The robot is simulated on the chip itself ([`SimBoard`], `f32` plant); its simulation
//! time is *not* charged to the firmware's ticks (the board clock pauses while the plant
//! steps). The run, twice on the same episodes: boot from the blob in flash, [`HEALTHY`]
//! healthy episodes, then [`FAULT`] (a fault that hurts the frozen policy) is announced; the
//! first pass keeps the policy frozen (the reference), the second adapts on-device for the
//! remaining episodes. Afterwards it measures, with SysTick under `-icount shift=0` (one guest
//! instruction = 1 ns of virtual time, so SysTick counts are instruction counts times its
//! clock), one action selection, one fine-tuning slice and one whole fine-tuning step.
//!
//! Output is semihosting text; the last line starts with `RESULT ` and holds JSON fields
//! that `tools/qemu-firmware.sh` merges with the section sizes. Exit status 0 when the run
//! behaved as expected (normal build: booted, never in safe mode, finite weights; with the
//! `corrupt-blob` feature: safe mode with a blob error and zero torque), 1 otherwise
//! (panics exit 1 too, through `panic-semihosting`).
#![no_std]
#![no_main]
#![forbid(unsafe_code)]

use core::cell::Cell;
use cortex_m::peripheral::SYST;
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use faultflow_core::device::{ACTION, EPISODE_LEN, HIDDEN, STATE};
use faultflow_core::identify::{Identifier, Reading};
use faultflow_core::sampler::select_flop;
use faultflow_core::{FaultSpec, Params, SampleMode, SliceOutcome, SplitMix64, select_action_in};
use faultflow_firmware::board::{Board, MotorCommand};
use faultflow_firmware::sensor::{Rejection, SensorFrame};
use faultflow_firmware::{
    AdaptWhen, Event, Firmware, FirmwareConfig, Mode, SafeReason, SimBoard, SimSetup,
};
use panic_semihosting as _;

/// The model blob: the host's `device-log` preset exported by `faultflow train` (see
/// `firmware-sim/blobs/README.md`).
const BLOB_BYTES: &[u8; BLOB_LEN] = include_bytes!("../../blobs/reacher-h56-log.ffpb");
/// Its length: the size of a `DeviceBundle` blob (postcard header + 4 bytes per weight +
/// CRC) — a blob of any other size is a compile error here.
const BLOB_LEN: usize = 16_077;
#[cfg(not(feature = "corrupt-blob"))]
static BLOB: &[u8] = BLOB_BYTES;

/// The blob with one byte flipped in the middle of the weights (CRC must catch it).
#[cfg(feature = "corrupt-blob")]
static CORRUPT: [u8; BLOB_LEN] = corrupt();

#[cfg(feature = "corrupt-blob")]
const fn corrupt() -> [u8; BLOB_LEN] {
    let mut out = [0u8; BLOB_LEN];
    let mut i = 0;
    while i < BLOB_LEN {
        out[i] = BLOB_BYTES[i];
        i += 1;
    }
    out[BLOB_LEN / 2] ^= 0x01;
    out
}

/// R* of the default fault: the shipped blob's training run adapted on the host to all four
/// faults at 1 (`docs/results/device/rstar/`), run frozen on the same episodes for `y`.
static RSTAR_ALL: &[u8] = include_bytes!("../../../docs/results/device/rstar/all1.ffpb");
/// The fault `RSTAR_ALL` was made for.
const RSTAR_FAULT: &str = "rom+damping+actuator+structural";

fn flash_blob() -> &'static [u8] {
    #[cfg(feature = "corrupt-blob")]
    {
        &CORRUPT
    }
    #[cfg(not(feature = "corrupt-blob"))]
    {
        BLOB
    }
}

/// Healthy episodes before the fault.
const HEALTHY: u32 = 10;
/// Episodes in the whole run (100 after the fault).
const EPISODES: u32 = 110;
/// Commands into the first faulted episode after which the fault comes in, unannounced: the
/// firmware's detector must notice it.
const FAULT_AT_TICK: u32 = 23;
/// The fault injected after the healthy episodes, set at build time by `FAULTFLOW_FAULT`
/// (any env name: kinds, presets, edits, e.g. `FAULTFLOW_FAULT=damping-xml
/// tools/qemu-firmware.sh`). The default, all four at the study's severity 1, costs the
/// frozen device policy half its healthy return on the desktop board (`faultflow demo`,
/// `docs/results/device/`); CI runs the default and requires recovery on it.
const FAULT: &str = match option_env!("FAULTFLOW_FAULT") {
    Some(f) => f,
    None => "rom+damping+actuator+structural",
};
/// Episodes at the end of the run that measure the adapted (and the frozen) policy.
const LAST: usize = 30;
/// Seed of the run.
const SEED: u64 = 0;
/// End of RAM, where the main stack starts (memory.x).
const RAM_END: u32 = 0x2002_0000;
/// Core clock assumed for time estimates (the STM32F405's maximum).
const CPU_HZ: u64 = 168_000_000;

/// SysTick as a 64-bit counter (24-bit down-counter polled often enough never to wrap
/// twice between two polls: every tick polls it, and a tick is far below 2^24 counts).
struct Clock {
    last: Cell<u32>,
    total: Cell<u64>,
    /// SysTick counts per million guest instructions under `-icount shift=0`, measured at
    /// start-up with `cortex_m::asm::delay` (2 instructions per loop iteration).
    counts_per_minsn: Cell<u64>,
}

impl Clock {
    fn new(syst: &mut SYST) -> Self {
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(0x00FF_FFFF);
        syst.clear_current();
        syst.enable_counter();
        // Right after enabling, the current value reads 0: wait for the first real count.
        while SYST::get_current() == 0 {}
        Self {
            last: Cell::new(SYST::get_current()),
            total: Cell::new(0),
            counts_per_minsn: Cell::new(1),
        }
    }

    fn counts(&self) -> u64 {
        let now = SYST::get_current();
        let elapsed = self.last.get().wrapping_sub(now) & 0x00FF_FFFF;
        self.last.set(now);
        self.total.set(self.total.get() + u64::from(elapsed));
        self.total.get()
    }

    fn instructions(&self) -> u64 {
        let k = self.counts_per_minsn.get().max(1);
        self.counts() * 1_000_000 / k
    }
}

/// The chip's board: the simulated robot plus a clock that models a 168 MHz core running
/// one instruction per cycle, paused while the plant (which a real robot does not need)
/// is simulated.
struct ChipBoard<'c, L: FnMut(&Event)> {
    sim: SimBoard<'static, L>,
    clock: &'c Clock,
    /// Instructions charged to the firmware since the last tick start.
    base_insn: Cell<u64>,
    excluded: Cell<u64>,
    base_us: u64,
    /// Lowest main stack pointer seen in any board call (a lower bound of the stack peak).
    min_sp: Cell<u32>,
    /// The most instructions charged to one tick (its busy time), over ticks without and
    /// with a running flash write.
    max_tick: Cell<u64>,
    max_persist_tick: Cell<u64>,
    /// Instructions charged to the last tick.
    last_tick: Cell<u64>,
    /// Ticks (without a flash write) busier than half the tick, and the last of them.
    ticks_over_half: Cell<u32>,
    last_over_half: Cell<u64>,
}

impl<L: FnMut(&Event)> ChipBoard<'_, L> {
    fn note_sp(&self) {
        self.min_sp
            .set(self.min_sp.get().min(cortex_m::register::msp::read()));
    }

    fn charged_insn(&self) -> u64 {
        self.clock
            .instructions()
            .saturating_sub(self.base_insn.get() + self.excluded.get())
    }
}

impl<L: FnMut(&Event)> Board for ChipBoard<'_, L> {
    fn read_sensors(&mut self) -> Result<SensorFrame, Rejection> {
        self.note_sp();
        let t0 = self.clock.instructions();
        let r = self.sim.read_sensors();
        let dt = self.clock.instructions().saturating_sub(t0);
        self.excluded.set(self.excluded.get() + dt);
        r
    }

    fn write_motors(&mut self, cmd: MotorCommand) {
        self.note_sp();
        let t0 = self.clock.instructions();
        self.sim.write_motors(cmd);
        let dt = self.clock.instructions().saturating_sub(t0);
        self.excluded.set(self.excluded.get() + dt);
    }

    fn now_us(&self) -> u64 {
        self.base_us + self.charged_insn() * 1_000_000 / CPU_HZ
    }

    fn wait_until(&mut self, deadline_us: u64) {
        // Nothing to wait for in an emulator: jump the logical clock (like the desktop
        // board) and start charging the next tick from here.
        self.last_tick.set(self.charged_insn());
        self.base_us = self.now_us().max(deadline_us);
        self.base_insn.set(self.clock.instructions());
        self.excluded.set(0);
    }

    fn model_blob(&self) -> &[u8] {
        self.sim.model_blob()
    }

    fn fault_announced(&self) -> bool {
        self.sim.fault_announced()
    }

    fn new_episode(&mut self) {
        self.note_sp();
        let t0 = self.clock.instructions();
        self.sim.new_episode();
        let dt = self.clock.instructions().saturating_sub(t0);
        self.excluded.set(self.excluded.get() + dt);
    }

    fn log(&mut self, event: &Event) {
        // Not charged: here a log line is text formatted for semihosting; on the device it is
        // a defmt frame (a few words copied to a buffer), not the firmware's compute.
        self.note_sp();
        let t0 = self.clock.instructions();
        self.sim.log(event);
        let dt = self.clock.instructions().saturating_sub(t0);
        self.excluded.set(self.excluded.get() + dt);
    }
}

fn log_event(e: &Event) {
    match e {
        // Per-update lines would dominate the log; episodes carry the update count.
        Event::Update { .. } | Event::Snapshot { .. } => {}
        _ => hprintln!("{}", e),
    }
}

/// Half of `cfg`'s tick in instructions (one a cycle): the busy time a tick may take.
fn half_tick(cfg: &FirmwareConfig) -> u64 {
    CPU_HZ * u64::from(cfg.tick_us) / 2_000_000
}

/// Runs the firmware until `out` holds one dense return per episode, recording the busiest
/// ticks on the board.
fn run_episodes<L: FnMut(&Event)>(
    fw: &mut Firmware,
    board: &mut ChipBoard<'_, L>,
    out: &mut [f32],
) {
    let half = half_tick(fw.config());
    let mut done = 0usize;
    while done < out.len() {
        let persisting = fw.persisting();
        let report = fw.tick(board);
        let max = if persisting || fw.persisting() {
            &board.max_persist_tick
        } else {
            &board.max_tick
        };
        let busy = board.last_tick.get();
        max.set(max.get().max(busy));
        if !persisting && busy > half {
            board.ticks_over_half.set(board.ticks_over_half.get() + 1);
            board.last_over_half.set(fw.counters().ticks);
        }
        if let Some(ep) = report.episode {
            if let Some(r) = out.get_mut(ep.index as usize) {
                *r = ep.dense_return;
            }
            done += 1;
        }
    }
}

/// A number for the JSON line, or `null`.
struct Shown(Option<f32>);

impl core::fmt::Display for Shown {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.0 {
            Some(x) => write!(f, "{x:.3}"),
            None => f.write_str("null"),
        }
    }
}

fn mean(xs: &[f32], lo: usize, hi: usize) -> f32 {
    let s = xs.get(lo..hi.min(xs.len())).unwrap_or(&[]);
    if s.is_empty() {
        0.0
    } else {
        s.iter().sum::<f32>() / s.len() as f32
    }
}

fn finish(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    #[allow(clippy::empty_loop)]
    loop {}
}

#[entry]
fn main() -> ! {
    // cortex-m-rt turns these into `&'static mut` (safe: `main` runs once), placed in .bss.
    static mut FIRMWARE: Firmware = Firmware::new(FirmwareConfig {
        seed: SEED,
        ..FirmwareConfig::DEFAULT
    });
    static mut RETURNS: [f32; EPISODES as usize] = [0.0; EPISODES as usize];
    static mut FROZEN: [f32; EPISODES as usize] = [0.0; EPISODES as usize];
    static mut RSTAR: [f32; EPISODES as usize] = [0.0; EPISODES as usize];
    let fw: &'static mut Firmware = FIRMWARE;
    let returns: &'static mut [f32; EPISODES as usize] = RETURNS;
    let frozen: &'static mut [f32; EPISODES as usize] = FROZEN;
    let rstar: &'static mut [f32; EPISODES as usize] = RSTAR;
    let mut have_rstar = false;

    let Some(mut cp) = cortex_m::Peripherals::take() else {
        finish(false)
    };
    let clock = Clock::new(&mut cp.SYST);
    // Calibrate: `delay(n)` runs n + 1 iterations of `subs; bne`.
    let c0 = clock.counts();
    cortex_m::asm::delay(1_000_000);
    let dc = clock.counts() - c0;
    clock
        .counts_per_minsn
        .set((dc * 1_000_000 / 2_000_002).max(1));
    hprintln!(
        "faultflow firmware on Cortex-M4F: SysTick {} counts per 1e6 instructions",
        clock.counts_per_minsn.get()
    );

    let setup = SimSetup {
        seed: SEED,
        fault: match FaultSpec::parse(FAULT) {
            Ok(f) => f,
            Err(e) => {
                hprintln!("FAULTFLOW_FAULT {:?}: {}", FAULT, e.reason);
                finish(false)
            }
        },
        fault_at_episode: Some(HEALTHY),
        nan_at_tick: None,
        drive_lag: 0,
        fault_at_tick: FAULT_AT_TICK,
        announce: false,
    };
    let board_with = |blob: &'static [u8]| {
        let Ok(sim) = SimBoard::new(setup, blob, log_event) else {
            finish(false)
        };
        ChipBoard {
            sim,
            clock: &clock,
            base_insn: Cell::new(clock.instructions()),
            excluded: Cell::new(0),
            base_us: 0,
            min_sp: Cell::new(u32::MAX),
            max_tick: Cell::new(0),
            max_persist_tick: Cell::new(0),
            last_tick: Cell::new(0),
            ticks_over_half: Cell::new(0),
            last_over_half: Cell::new(0),
        }
    };
    let new_board = || board_with(flash_blob());

    // The reference: the same blob and episodes, frozen (never adapted, no planning).
    let adapting = *fw.config();
    if !cfg!(feature = "corrupt-blob") {
        fw.set_config(FirmwareConfig {
            adapt: AdaptWhen::Never,
            plan: None,
            ..adapting
        });
        let mut board = new_board();
        if fw.boot(&mut board).is_err() {
            hprintln!("RESULT \"safe_mode\": true, \"frozen_run\": true");
            finish(false);
        }
        run_episodes(fw, &mut board, frozen);
        // R*, frozen the same way, when this build's fault is the one it was made for.
        if FAULT == RSTAR_FAULT {
            let mut board = board_with(RSTAR_ALL);
            if fw.boot(&mut board).is_ok() {
                run_episodes(fw, &mut board, rstar);
                have_rstar = true;
            }
        }
        fw.set_config(adapting);
    }

    let mut board = new_board();
    let booted = fw.boot(&mut board);
    if cfg!(feature = "corrupt-blob") {
        // Expected: safe mode, zero torque for a whole episode, no panic.
        let mut all_zero = true;
        for _ in 0..EPISODE_LEN {
            all_zero &= fw.tick(&mut board).command == MotorCommand::ZERO;
        }
        let safe = matches!(fw.mode(), Mode::Safe(SafeReason::Blob(_)));
        hprintln!(
            "RESULT \"corrupt_blob\": true, \"safe_mode\": {}, \"zero_torque\": {}",
            safe,
            all_zero
        );
        finish(booted.is_err() && safe && all_zero);
    }
    if booted.is_err() {
        hprintln!("RESULT \"safe_mode\": true");
        finish(false);
    }

    // The run itself.
    let t_run = clock.instructions();
    run_episodes(fw, &mut board, returns);
    let run_insn = clock.instructions() - t_run;

    // Cost of one action selection as the firmware acts: argmax over M, then the refinement
    // around it (mean of 20).
    let m = fw.candidates();
    let refine = adapting.refine;
    let obs = [1.0, 1.0, 0.0, 0.0, 0.1, 0.05, 0.0, 0.0, 0.02, -0.03];
    let abox = *fw.action_box();
    let mut rng = SplitMix64::new(1);
    let t0 = clock.instructions();
    let mut sink = 0.0f32;
    let form = fw.config().fine_tune.form;
    for _ in 0..20 {
        let a = fw.adapter_mut();
        if let Ok(s) = select_action_in(
            &form,
            &a.flow,
            &mut a.sampler,
            &obs,
            &abox,
            m,
            adapting.mode,
            &mut rng,
        ) {
            sink += s.action[0];
            if refine > 0 {
                let near = abox.around(&s.action, adapting.refine_width);
                if let Ok(r) = select_action_in(
                    &form,
                    &a.flow,
                    &mut a.sampler,
                    &obs,
                    &near,
                    refine,
                    SampleMode::Argmax,
                    &mut rng,
                ) {
                    sink += r.action[0] + r.mean[0];
                }
            }
        }
    }
    let select_insn = (clock.instructions() - t0) / 20;

    // The detector's first alarm, in ticks from the injection (the run's alarms and the
    // identifier's state are read before the measurements below touch anything).
    let detection_tick = fw.first_detection().map_or(-1, |(ep, tick)| {
        (ep as i64 - HEALTHY as i64) * EPISODE_LEN as i64 + tick as i64 - FAULT_AT_TICK as i64
    });
    let alarms = fw.identifier().map_or(0, |id| id.counters().alarms);
    // Cost of one transition as the firmware runs it in steady state: a fresh identifier of
    // the healthy arm fed the healthy plant's own transitions (an alarm or a moving ĉ costs
    // more: the model is rebuilt in f64; `run_instructions` has the run's real mix).
    let id_insn = {
        let idc = fw.config().identify;
        let healthy = faultflow_core::ReacherParams::HEALTHY;
        let model = faultflow_core::ReacherModel::<f32>::new(&healthy);
        let id = Identifier::new(healthy, faultflow_core::Context::healthy(), &idc);
        match (model, id) {
            (Ok(model), Ok(mut id)) => {
                let state = faultflow_core::reacher::PlantState {
                    qpos: [0.3, -0.4, 0.1, 0.1],
                    qvel: [1.2, -0.7, 0.0, 0.0],
                };
                let mut plant = faultflow_core::Plant::new(model, state).ok();
                let mut total = 0u64;
                let mut n = 0u64;
                for k in 0..40 {
                    let Some(p) = plant.as_mut() else { break };
                    let prev = Reading::of(p);
                    let u = [0.3 * faultflow_core::Real::sin_cos(k as f32 * 0.7).0, -0.2];
                    if p.step(u).is_err() {
                        break;
                    }
                    let next = Reading::of(p);
                    let t0 = clock.instructions();
                    sink += id.transition(&idc, &prev, u, &next).z.min(1.0);
                    // The first transitions settle the filter; count the rest.
                    if k >= 20 {
                        total += clock.instructions() - t0;
                        n += 1;
                    }
                }
                total / n.max(1)
            }
            _ => 0,
        }
    };

    // Cost of one tick's planning at the firmware's settings, on the healthy model from a
    // moving state (`samples × horizon` plant steps; the mean over 10 ticks of one episode;
    // 0 when planning is off).
    let plan_cfg = adapting.plan;
    let plan_insn = {
        let healthy = faultflow_core::ReacherParams::HEALTHY;
        match (plan_cfg, faultflow_core::ReacherModel::<f32>::new(&healthy)) {
            (Some(plan_cfg), Ok(model)) => {
                let mut planner = faultflow_core::plan::Planner::new(7);
                let mut state = faultflow_core::reacher::PlantState {
                    qpos: [0.3, -0.4, 0.1, 0.1],
                    qvel: [1.2, -0.7, 0.0, 0.0],
                };
                let t0 = clock.instructions();
                for k in 0..10u32 {
                    if let Ok(out) = planner.plan(&plan_cfg, &model, state, [0.1, -0.1], 50 - k) {
                        sink += out.action[0];
                        state.qvel[0] += 0.01 * out.action[0];
                    }
                }
                (clock.instructions() - t0) / 10
            }
            _ => 0,
        }
    };

    // Cost of one fine-tuning slice and of one whole step, on the ring the run filled.
    let cfg = *fw.config();
    let a = fw.adapter_mut();
    a.tuner.reset();
    let mut slices = 0u64;
    let (mut first_slice, mut max_slice) = (0u64, 0u64);
    let (mut step_insn, mut ok_step) = (0u64, false);
    if a.tuner.begin(&cfg.fine_tune, &a.replay, &mut rng).is_ok() {
        let t0 = clock.instructions();
        loop {
            let s0 = clock.instructions();
            let r = a.tuner.run_slice(
                &cfg.fine_tune,
                &mut a.flow,
                &mut a.retrieval,
                &a.replay,
                cfg.slice_flop,
            );
            let dt = clock.instructions() - s0;
            if slices == 0 {
                first_slice = dt;
            }
            max_slice = max_slice.max(dt);
            slices += 1;
            match r {
                Ok(SliceOutcome::Running { .. }) => {}
                Ok(SliceOutcome::Done(_)) => {
                    ok_step = true;
                    break;
                }
                Err(_) => break,
            }
        }
        step_insn = clock.instructions() - t0;
    }
    type Tuner = faultflow_core::device::DeviceFineTuner;
    // The blob's form decides the step's work (the observed parent alone: no retrieval passes).
    let step_flop = Tuner::step_flop_in(fw.config().fine_tune.form.observed_parent, true, true);
    let sel_flop =
        select_flop::<STATE, ACTION, HIDDEN>(m) + select_flop::<STATE, ACTION, HIDDEN>(refine);
    let c = *fw.counters();
    let finite = fw.adapter().flow.all_finite() && fw.adapter().retrieval.all_finite();
    let h = HEALTHY as usize;
    let n = EPISODES as usize;
    // What adaptation must show (issue 13): the adapted policy's last episodes beat both the
    // first episodes after the fault and the frozen policy on the same episodes. The run is
    // deterministic (`-icount`, seeded), so a change that breaks on-device learning fails it.
    let after_fault = mean(returns, h, h + 10);
    let adapted = mean(returns, n - LAST, n);
    let frozen_last = mean(frozen, n - LAST, n);
    // y against R* on the same episodes (issue 32: recovers means y >= 0.8); without R* (a
    // build for another fault) the old test: better than right after the fault and frozen.
    let y = have_rstar.then(|| {
        let r = mean(rstar, n - LAST, n);
        (adapted - frozen_last) / (r - frozen_last)
    });
    let recovers = match y {
        Some(y) => y >= 0.8,
        None => adapted > after_fault && adapted > frozen_last,
    };
    // Half the tick to spare (issue 32): a planning tick (identification, selection, planning)
    // and a fine-tuning tick (the fallback: identification, selection, one slice, no
    // planning) each fit in half of it.
    let half_tick = half_tick(&adapting);
    let plan_tick = id_insn + select_insn + plan_insn;
    let fallback_tick = id_insn + select_insn + max_slice;
    let max_tick = board.max_tick.get();
    // A flash write takes the idle time a tick leaves (up to `slice_reserve_us` before the
    // deadline, by design): those ticks are only held to the deadline (overruns).
    let max_persist_tick = board.max_persist_tick.get();
    // And the run's busiest tick without a flash write (`max_tick_instructions`): the ticks
    // where the identifier derives its model again (f64 mass properties, soft float, about
    // 47,000 instructions more) fit in half too since its predictions run in `Fast32`.
    let fits = plan_tick <= half_tick && fallback_tick <= half_tick && max_tick <= half_tick;
    // The fault came in unannounced: adapting at all needs the detector.
    let ok = finite
        && fits
        && detection_tick >= 0
        && ok_step
        && !matches!(fw.mode(), Mode::Safe(_))
        && sink.is_finite()
        && c.overruns == 0
        && recovers;
    hprintln!(
        "RESULT \"episodes\": {}, \"fault\": \"{}\", \"fault_at_episode\": {}, \
         \"fault_at_tick\": {}, \"announced\": false, \"detection_tick\": {}, \
         \"alarms\": {}, \"identify_instructions\": {}, \
         \"plan_samples\": {}, \"plan_horizon\": {}, \"plan_instructions\": {}, \
         \"half_tick_instructions\": {}, \"plan_tick_instructions\": {}, \
         \"fallback_tick_instructions\": {}, \"max_tick_instructions\": {}, \
         \"max_persist_tick_instructions\": {}, \"ticks_over_half\": {}, \"last_over_half\": {}, \
         \"fallback_episode\": {}, \
         \"return_before_fault\": {:.3}, \"return_after_fault\": {:.3}, \
         \"return_after_adaptation\": {:.3}, \"return_frozen_after_fault\": {:.3}, \
         \"return_frozen_same_episodes\": {:.3}, \"return_rstar_same_episodes\": {}, \"y\": {}, \
         \"last_episodes\": {}, \"recovers\": {}, \
         \"refine\": {}, \"updates\": {}, \"rollbacks\": {}, \
         \"late_slices\": {}, \"overruns\": {}, \"episodes_recorded\": {}, \
         \"episodes_skipped\": {}, \"candidates\": {}, \"select_flop\": {}, \
         \"select_instructions\": {}, \"slice_flop\": {}, \"slice_instructions\": {}, \"max_slice_instructions\": {}, \
         \"step_flop\": {}, \"step_instructions\": {}, \"step_slices\": {}, \
         \"run_instructions\": {}, \"stack_seen_bytes\": {}, \"systick_counts_per_1e6_instructions\": {}",
        n,
        FAULT,
        h,
        FAULT_AT_TICK,
        detection_tick,
        alarms,
        id_insn,
        plan_cfg.map_or(0, |p| p.samples),
        plan_cfg.map_or(0, |p| p.horizon),
        plan_insn,
        half_tick,
        plan_tick,
        fallback_tick,
        max_tick,
        max_persist_tick,
        board.ticks_over_half.get(),
        board.last_over_half.get(),
        c.fallback_episode,
        mean(returns, h.saturating_sub(10), h),
        after_fault,
        adapted,
        mean(frozen, h, h + 10),
        frozen_last,
        Shown(have_rstar.then(|| mean(rstar, n - LAST, n))),
        Shown(y),
        LAST,
        recovers,
        refine,
        c.updates,
        c.rollbacks,
        c.late_slices,
        c.overruns,
        c.episodes_recorded,
        c.episodes_skipped,
        m,
        sel_flop,
        select_insn,
        cfg.slice_flop,
        first_slice,
        max_slice,
        step_flop,
        step_insn,
        slices,
        run_insn,
        RAM_END.saturating_sub(board.min_sp.get()),
        clock.counts_per_minsn.get()
    );
    finish(ok)
}
