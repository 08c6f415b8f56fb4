//! `faultflow bench sim`: env steps per second of our simulator, one thread, against
//! gymnasium + MuJoCo measured in the same run when Python has them.

use super::{Timing, time_repeats};
use anyhow::Result;
use faultflow_core::env::{EnvConfig, ReacherEnv};
use faultflow_core::{BatchEnv, BatchOutcome};
use faultflow_core::{Real, SplitMix64};
use serde::Serialize;
use std::fmt;
use std::process::Command;

/// gymnasium `Reacher-v5` `env.step` rate on this kind of machine, from
/// `../shared/reference/peers.md` (35,000–40,000): the yardstick when Python is unavailable.
pub const PEERS_GYMNASIUM_STEPS_PER_S: f64 = 38_000.0;

/// Steps `env` `steps` times with uniform random actions, resetting every episode.
fn run_env<R: Real>(env: &mut ReacherEnv<R>, rng: &mut SplitMix64, steps: u64) -> f64 {
    let mut acc = 0.0;
    for _ in 0..steps {
        let a = [
            R::from_f64(rng.uniform(-1.0, 1.0)),
            R::from_f64(rng.uniform(-1.0, 1.0)),
        ];
        match env.step(a) {
            Ok(out) => {
                acc += out.reward.to_f64();
                if out.done {
                    env.reset();
                }
            }
            Err(_) => {
                env.reset();
            }
        }
    }
    acc
}

/// Lanes of the batched simulator `bench sim` times (one AVX-512 register of f64).
pub const BATCH_LANES: usize = 8;

/// [`run_env`] on `N` envs stepped together: `steps` env steps in all, same actions' law.
/// Each step is a full env step of every lane (plant, observation, reward, counters), its
/// outcome read from the batch's lane arrays.
fn run_batch<const N: usize>(env: &mut BatchEnv<N>, rng: &mut SplitMix64, steps: u64) -> f64 {
    let mut acc = 0.0;
    let mut out = BatchOutcome::default();
    for _ in 0..steps / N as u64 {
        let a: [[f64; 2]; N] =
            std::array::from_fn(|_| [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)]);
        env.step_into(&a, &[true; N], &mut out);
        for l in 0..N {
            match out.result[l] {
                Some(Ok(())) => {
                    acc += out.reward[l];
                    if out.done[l] {
                        env.reset(l);
                    }
                }
                _ => {
                    env.reset(l);
                }
            }
        }
        // The observations are part of the step's work: keep the compiler from dropping them.
        std::hint::black_box(&out.obs);
    }
    acc
}

fn bench_batch<const N: usize>(steps: u64, repeats: usize) -> Result<Timing> {
    let seeds = std::array::from_fn(|l| l as u64);
    let mut env = BatchEnv::<N>::new(&[EnvConfig::default(); N], &seeds)?;
    let mut rng = SplitMix64::new(1);
    Ok(time_repeats(repeats, 1, || {
        std::hint::black_box(run_batch(&mut env, &mut rng, steps));
    }))
}

fn bench_env<R: Real>(steps: u64, repeats: usize) -> Result<Timing> {
    let mut env = ReacherEnv::<R>::new(EnvConfig::default(), 0)?;
    let mut rng = SplitMix64::new(1);
    Ok(time_repeats(repeats, 1, || {
        std::hint::black_box(run_env(&mut env, &mut rng, steps));
    }))
}

/// The machine's speed now: million env steps per second of the one-env f64 plant on one
/// thread (this bench's loop, 300,000 steps, best of 3; about 0.2 s). This
/// machine's speed has drifted by up to 2× within twenty minutes, outside the VM and
/// invisible to the load figures (a change of hardware shows in the report's `machine`
/// instead); benches that compare runs made minutes apart record it beside each run.
pub fn speed_probe() -> Option<f64> {
    const STEPS: u64 = 300_000;
    let t = bench_env::<f64>(STEPS, 3).ok()?;
    Some(STEPS as f64 / 1e6 / t.min_s.max(1e-9))
}

const GYM_SCRIPT: &str = r#"
import sys, time
import numpy as np, gymnasium as gym, mujoco
n, repeats = int(sys.argv[1]), int(sys.argv[2])
env = gym.make("Reacher-v5")
env.reset(seed=0)
acts = np.random.default_rng(0).uniform(-1, 1, (n, 2))
def run():
    t = time.perf_counter()
    for i in range(n):
        _, _, term, trunc, _ = env.step(acts[i])
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t)
run()
gym_rates = sorted(run() for _ in range(repeats))
m, d = env.unwrapped.model, env.unwrapped.data
def raw():
    t = time.perf_counter()
    for i in range(n):
        d.ctrl[:] = acts[i]
        mujoco.mj_step(m, d)
        mujoco.mj_step(m, d)
    return n / (time.perf_counter() - t)
raw_rates = sorted(raw() for _ in range(repeats))
print(gym_rates[len(gym_rates) // 2], max(gym_rates), raw_rates[len(raw_rates) // 2], mujoco.__version__, gym.__version__)
"#;

/// gymnasium and raw MuJoCo rates (median, best, raw median, versions), if Python has them.
fn bench_gymnasium(steps: u64, repeats: usize) -> Option<(f64, f64, f64, String, String)> {
    let out = Command::new("python3")
        .args(["-c", GYM_SCRIPT, &steps.to_string(), &repeats.to_string()])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let f: Vec<&str> = text.split_whitespace().collect();
    if f.len() < 5 {
        return None;
    }
    Some((
        f[0].parse().ok()?,
        f[1].parse().ok()?,
        f[2].parse().ok()?,
        f[3].to_string(),
        f[4].to_string(),
    ))
}

/// What to run (`faultflow bench sim`'s flags).
#[derive(Clone, Debug, clap::Args)]
pub struct SimBench {
    /// Env steps per repeat.
    #[arg(long, default_value_t = 2_000_000)]
    pub steps: u64,
    /// Repeats; the median and minimum are reported.
    #[arg(long, default_value_t = 7)]
    pub repeats: usize,
    /// Skip timing gymnasium + MuJoCo through python3 (the peers.md figure is used).
    #[arg(long)]
    pub no_gymnasium: bool,
    /// Env steps per gymnasium repeat.
    #[arg(long, default_value_t = 50_000)]
    pub gymnasium_steps: u64,
}

/// gymnasium + MuJoCo's rates: measured in this run, or the peers.md yardstick.
#[derive(Clone, Debug, Serialize)]
pub struct GymnasiumRate {
    /// `env.step` rate of `Reacher-v5` (median of repeats).
    pub env_steps_per_s: f64,
    /// Fastest repeat (measured runs only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub best_env_steps_per_s: Option<f64>,
    /// Two raw `mj_step`s (one env step's physics) without the Python env around them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub raw_mj_step_x2_per_s: Option<f64>,
    /// `mujoco.__version__`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mujoco_version: Option<String>,
    /// `gymnasium.__version__`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gymnasium_version: Option<String>,
    /// Env steps per repeat.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
    /// Whether the figure was measured here (else it is [`PEERS_GYMNASIUM_STEPS_PER_S`]).
    pub measured_in_this_run: bool,
}

/// What `bench sim` measured (`--json` prints it; `Display` prints the table).
#[derive(Clone, Debug, Serialize)]
pub struct SimReport {
    /// `"sim"`.
    pub bench: &'static str,
    /// Threads of the simulator runs.
    pub threads: usize,
    /// Env steps per repeat.
    pub steps_per_repeat: u64,
    /// Repeats.
    pub repeats: usize,
    /// f64 env steps per second (median repeat).
    pub env_steps_per_s: f64,
    /// f64, fastest repeat.
    pub env_steps_per_s_best: f64,
    /// f32, median repeat.
    pub env_steps_per_s_f32: f64,
    /// f32, fastest repeat.
    pub env_steps_per_s_f32_best: f64,
    /// f64 on the batched plant ([`BATCH_LANES`] envs stepped together), median repeat.
    pub env_steps_per_s_batched: f64,
    /// Batched, fastest repeat.
    pub env_steps_per_s_batched_best: f64,
    /// Envs per batch.
    pub batch_lanes: usize,
    /// The f64 timings.
    pub timing_f64: Timing,
    /// The batched f64 timings.
    pub timing_batched: Timing,
    /// The f32 timings.
    pub timing_f32: Timing,
    /// The yardstick.
    pub gymnasium: GymnasiumRate,
    /// Our f64 median over gymnasium's median.
    pub ratio_vs_gymnasium: f64,
    /// Where gymnasium's figure comes from.
    pub ratio_basis: &'static str,
}

/// Runs the benchmark.
pub fn run(o: &SimBench) -> Result<SimReport> {
    if o.steps == 0 {
        anyhow::bail!("--steps must be positive");
    }
    let t64 = bench_env::<f64>(o.steps, o.repeats)?;
    let t32 = bench_env::<f32>(o.steps, o.repeats)?;
    let tb = bench_batch::<BATCH_LANES>(o.steps, o.repeats)?;
    let rate = |t: &Timing| o.steps as f64 / t.median_s;
    let best = |t: &Timing| o.steps as f64 / t.min_s;
    let ours = rate(&t64);
    let gym = if !o.no_gymnasium {
        bench_gymnasium(o.gymnasium_steps, 3)
    } else {
        None
    };
    let (gymnasium, ratio_basis) = match gym {
        Some((median, max, raw, mj, gv)) => (
            GymnasiumRate {
                env_steps_per_s: median,
                best_env_steps_per_s: Some(max),
                raw_mj_step_x2_per_s: Some(raw),
                mujoco_version: Some(mj),
                gymnasium_version: Some(gv),
                steps: Some(o.gymnasium_steps),
                measured_in_this_run: true,
            },
            "gymnasium measured in this run",
        ),
        None => (
            GymnasiumRate {
                env_steps_per_s: PEERS_GYMNASIUM_STEPS_PER_S,
                best_env_steps_per_s: None,
                raw_mj_step_x2_per_s: None,
                mujoco_version: None,
                gymnasium_version: None,
                steps: None,
                measured_in_this_run: false,
            },
            "gymnasium figure from peers.md",
        ),
    };
    Ok(SimReport {
        bench: "sim",
        threads: 1,
        steps_per_repeat: o.steps,
        repeats: o.repeats,
        env_steps_per_s: ours,
        env_steps_per_s_best: best(&t64),
        env_steps_per_s_f32: rate(&t32),
        env_steps_per_s_f32_best: best(&t32),
        env_steps_per_s_batched: rate(&tb),
        env_steps_per_s_batched_best: best(&tb),
        batch_lanes: BATCH_LANES,
        timing_batched: tb,
        ratio_vs_gymnasium: ours / gymnasium.env_steps_per_s,
        timing_f64: t64,
        timing_f32: t32,
        gymnasium,
        ratio_basis,
    })
}

impl fmt::Display for SimReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "simulator            env steps/s (median)   best")?;
        writeln!(
            f,
            "faultflow f64        {:>20.0} {:>10.0}",
            self.env_steps_per_s, self.env_steps_per_s_best
        )?;
        writeln!(
            f,
            "faultflow f32        {:>20.0} {:>10.0}",
            self.env_steps_per_s_f32, self.env_steps_per_s_f32_best
        )?;
        writeln!(
            f,
            "faultflow f64 x{:<2}    {:>20.0} {:>10.0}   (batched plant; other cores busy: {})",
            self.batch_lanes,
            self.env_steps_per_s_batched,
            self.env_steps_per_s_batched_best,
            super::busy(self.timing_batched.other_cores_busy_fraction)
        )?;
        let g = &self.gymnasium;
        writeln!(
            f,
            "gymnasium Reacher-v5 {:>20.0} {}",
            g.env_steps_per_s,
            if g.measured_in_this_run {
                "(this run)"
            } else {
                "(peers.md)"
            }
        )?;
        if let Some(raw) = g.raw_mj_step_x2_per_s {
            writeln!(f, "raw mj_step x2       {raw:>20.0} (this run)")?;
        }
        writeln!(
            f,
            "ratio faultflow f64 / gymnasium: {:.1}x; other cores busy during ours: {}",
            self.ratio_vs_gymnasium,
            super::busy(self.timing_f64.other_cores_busy_fraction)
        )
    }
}
