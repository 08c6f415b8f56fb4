//! `faultflow bench rl`: env steps per second of the whole training loop (env step, action,
//! replay, one gradient update per env step for the off-policy learners), with the FLOP rate
//! that implies, against Stable-Baselines3's figures measured on this machine (peers.md).

use super::{Timing, time_repeats};
use crate::rl::buffer::Buffer;
use crate::rl::noise::{Stream, stream};
use crate::rl::offpolicy::OffPolicyAgent;
use crate::rl::ppo::{Ppo, PpoState};
use crate::rl::sac::Sac;
use crate::rl::td3::Td3;
use crate::rl::{LoopConfig, ddpg, sac_defaults, td3_defaults};
use crate::run::dir::RunDir;
use crate::train_loop::{Algo, Progress};
use crate::usage::process_cpu_s;
use anyhow::{Result, anyhow};
use faultflow_core::env::{EnvConfig, ReacherEnv};
use serde::Serialize;
use serde_json::json;
use std::collections::BTreeMap;
use std::fmt;

/// Stable-Baselines3 training env steps per second here (peers.md): TD3 (400-300) and SAC
/// (256-256) 126, DDPG (400-300) 137, PPO (64-64) 1,598.
pub fn sb3_steps_per_s(a: Algo) -> f64 {
    match a {
        Algo::Td3 | Algo::Sac => 126.0,
        Algo::Ddpg => 137.0,
        _ => 1598.0,
    }
}

/// FLOPs of one `n_in → h1 → h2 → n_out` layer stack: forward `2·Σ in·out` per sample.
fn mlp_flop(i: usize, h1: usize, h2: usize, o: usize) -> f64 {
    2.0 * (i * h1 + h1 * h2 + h2 * o) as f64
}

/// FLOPs of one off-policy update (batch `b`): forward = F, weight gradient = F, input
/// gradient = F (first layers' input gradients skipped where not needed are still counted
/// as computed when they are).
fn update_flop(algo: Algo, h1: usize, h2: usize, b: usize, delay: u32) -> f64 {
    let a = mlp_flop(10, h1, h2, if algo == Algo::Sac { 4 } else { 2 });
    let c = mlp_flop(12, h1, h2, 1);
    let b = b as f64;
    match algo {
        Algo::Sac => {
            // actor fwd on s and s'; 2 target critics fwd; 2 critics fwd+bwd(w, x);
            // 2 critics fwd + input bwd for the actor; actor bwd (w, x).
            b * (2.0 * a + 2.0 * c + 2.0 * 3.0 * c + 2.0 * 2.0 * c + 2.0 * a)
        }
        _ => {
            let n = if algo == Algo::Td3 { 2.0 } else { 1.0 };
            let actor = a + c + c + 2.0 * a; // actor fwd, critic fwd + input bwd, actor bwd
            b * (a + n * c + n * 3.0 * c + actor / delay as f64)
        }
    }
}

fn time_off<A: OffPolicyAgent>(
    mut agent: A,
    batch: usize,
    steps: u64,
    repeats: usize,
) -> Result<(Timing, Option<f64>)> {
    let mut env = ReacherEnv::<f64>::new(EnvConfig::default(), 0).map_err(|e| anyhow!("{e}"))?;
    let mut buf = Buffer::new(1_000_000);
    let mut obs = env.plant().observation().map(|x| x as f32);
    let mut t = 0u64;
    let mut err = None;
    let mut body = |n: u64, learn: bool| {
        for _ in 0..n {
            let mut rng = stream(0, Stream::Explore, t);
            let a = if buf.len() < 1000 {
                [rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32]
            } else {
                agent.explore(&obs, &mut rng)
            };
            let out = match env.step([a[0] as f64, a[1] as f64]) {
                Ok(o) => o,
                Err(e) => {
                    err = Some(anyhow!("{e}"));
                    return;
                }
            };
            let next = out.obs.map(|x| x as f32);
            buf.push(&obs, &a, out.reward as f32, &next, false);
            obs = if out.done {
                env.reset().map(|x| x as f32)
            } else {
                next
            };
            if learn && buf.len() >= batch {
                let mut r = stream(0, Stream::Update, t);
                if let Err(e) = agent.update(&buf, &mut r) {
                    err = Some(e);
                    return;
                }
            }
            t += 1;
        }
    };
    // Fill the replay with 1000 random transitions before timing (no updates).
    body(1000, false);
    let threads = matmul_threads();
    let timing = timed(repeats, threads, || body(steps, true));
    match err {
        Some(e) => Err(e),
        None => Ok(timing),
    }
}

/// `time_repeats` plus the CPU seconds per repeat this process used (warm-up included in
/// the average): on a loaded machine, env steps per CPU second estimate the uncontended
/// rate of the same threads.
fn timed(repeats: usize, threads: usize, f: impl FnMut()) -> (Timing, Option<f64>) {
    let c0 = process_cpu_s();
    let t = time_repeats(repeats, threads, f);
    let c1 = process_cpu_s();
    let per = c0
        .zip(c1)
        .map(|(a, b)| (b - a) / (repeats.max(1) + 1) as f64);
    (t, per)
}

fn matmul_threads() -> usize {
    std::env::var("MATMUL_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// One timed training loop of `bench rl`.
#[derive(Clone, Debug, Serialize)]
pub struct RlEntry {
    /// What was timed.
    pub config: String,
    /// The algorithm's name.
    pub algo: &'static str,
    /// Hidden widths.
    pub hidden: [usize; 2],
    /// Env steps per second of the whole loop (median repeat).
    pub train_env_steps_per_s: f64,
    /// Fastest repeat.
    pub train_env_steps_per_s_best: f64,
    /// Network FLOP rate the median implies.
    pub gflop_per_s: f64,
    /// Network FLOP per env step (forward and backward of the update, acting).
    pub flop_per_env_step: f64,
    /// Env steps per CPU second of this process (the uncontended estimate).
    pub train_env_steps_per_cpu_s: Option<f64>,
    /// FLOP rate per CPU second.
    pub gflop_per_cpu_s: Option<f64>,
    /// CPU seconds per repeat.
    pub cpu_s_per_repeat: Option<f64>,
    /// Stable-Baselines3's rate from peers.md.
    pub sb3_env_steps_per_s: f64,
    /// Ours over SB3's (median).
    pub ratio_vs_sb3: f64,
    /// Ours over SB3's (best).
    pub ratio_vs_sb3_best: f64,
    /// The timing.
    pub timing: Timing,
}

impl RlEntry {
    fn new(
        name: &str,
        algo: Algo,
        hidden: [usize; 2],
        steps: u64,
        (t, cpu): (Timing, Option<f64>),
        flop_per_step: f64,
    ) -> Self {
        let sps = steps as f64 / t.median_s;
        let best = steps as f64 / t.min_s;
        let sb3 = sb3_steps_per_s(algo);
        Self {
            config: name.into(),
            algo: algo.name(),
            hidden,
            train_env_steps_per_s: sps,
            train_env_steps_per_s_best: best,
            gflop_per_s: sps * flop_per_step / 1e9,
            flop_per_env_step: flop_per_step,
            train_env_steps_per_cpu_s: cpu.map(|c| steps as f64 / c),
            gflop_per_cpu_s: cpu.map(|c| steps as f64 * flop_per_step / c / 1e9),
            cpu_s_per_repeat: cpu,
            sb3_env_steps_per_s: sb3,
            ratio_vs_sb3: sps / sb3,
            ratio_vs_sb3_best: best / sb3,
            timing: t,
        }
    }
}

/// What `bench rl` measured: one entry per timed configuration, keyed `td3`,
/// `td3_400_300`, `ddpg`, `sac`, `ppo` (`--json` prints it; `Display` prints the table).
#[derive(Clone, Debug, Serialize)]
pub struct RlReport {
    /// The timed configurations.
    #[serde(flatten)]
    pub entries: BTreeMap<&'static str, RlEntry>,
    /// What the rates mean.
    pub note: &'static str,
}

impl fmt::Display for RlReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "config                                      env steps/s  (best)   GFLOP/s  SB3   ratio"
        )?;
        for v in self.entries.values() {
            writeln!(
                f,
                "{:<42} {:>11.0} {:>8.0} {:>9.1} {:>5.0} {:>6.2}x  (other cores busy {})",
                v.config,
                v.train_env_steps_per_s,
                v.train_env_steps_per_s_best,
                v.gflop_per_s,
                v.sb3_env_steps_per_s,
                v.ratio_vs_sb3,
                super::busy(v.timing.other_cores_busy_fraction)
            )?;
        }
        Ok(())
    }
}

/// What to run (`faultflow bench rl`'s flags).
#[derive(Clone, Debug, clap::Args)]
pub struct RlBench {
    /// Algorithms to time.
    #[arg(long, value_delimiter = ',', default_value = "td3,sac,ddpg,ppo")]
    pub algos: Vec<Algo>,
    /// Timed env steps per repeat (off-policy; PPO times whole rollouts of this many).
    #[arg(long, default_value_t = 500)]
    pub steps: u64,
    /// Repeats; the median and minimum are reported.
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Also time TD3 with Stable-Baselines3's default 400-300 networks.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub sb3_td3: bool,
}

/// Times the requested algorithms.
pub fn run(o: &RlBench) -> Result<RlReport> {
    let RlBench {
        ref algos,
        steps,
        repeats,
        sb3_td3,
    } = *o;
    if steps == 0 {
        return Err(anyhow!("--steps must be positive"));
    }
    let mut out = BTreeMap::new();
    let mut g = stream(0, Stream::Init, 0);
    for &algo in algos {
        match algo {
            Algo::Cfn => return Err(anyhow!("cfn benchmarks live in the cfn module")),
            Algo::Td3 => {
                let hp = td3_defaults();
                let t = time_off(Td3::<256, 256>::new(hp, &mut g), 256, steps, repeats)?;
                let f = update_flop(algo, 256, 256, 256, 2);
                out.insert(
                    "td3",
                    RlEntry::new("td3 256-256 (Fujimoto)", algo, [256, 256], steps, t, f),
                );
                if sb3_td3 {
                    let t = time_off(Td3::<400, 300>::new(hp, &mut g), 256, steps, repeats)?;
                    let f = update_flop(algo, 400, 300, 256, 2);
                    out.insert(
                        "td3_400_300",
                        RlEntry::new(
                            "td3 400-300 (SB3 default nets), batch 256",
                            algo,
                            [400, 300],
                            steps,
                            t,
                            f,
                        ),
                    );
                }
            }
            Algo::Ddpg => {
                let hp = ddpg::defaults_with(256);
                let t = time_off(Td3::<400, 300>::new(hp, &mut g), 256, steps, repeats)?;
                let f = update_flop(algo, 400, 300, 256, 1);
                out.insert(
                    "ddpg",
                    RlEntry::new("ddpg 400-300", algo, [400, 300], steps, t, f),
                );
            }
            Algo::Sac => {
                let t = time_off(
                    Sac::<256, 256>::new(sac_defaults(), &mut g),
                    256,
                    steps,
                    repeats,
                )?;
                let f = update_flop(algo, 256, 256, 256, 1);
                out.insert(
                    "sac",
                    RlEntry::new("sac 256-256", algo, [256, 256], steps, t, f),
                );
            }
            Algo::Ppo => {
                let hp = crate::rl::ppo::defaults();
                let dir = std::env::temp_dir().join(format!("ff-bench-ppo-{}", std::process::id()));
                let n = (steps as usize).div_ceil(hp.n_steps).max(1) as u64 * hp.n_steps as u64;
                let mut err = None;
                let t = timed(repeats, matmul_threads(), || {
                    let _ = std::fs::remove_dir_all(&dir);
                    let r = (|| -> Result<()> {
                        let mut run = RunDir::create(&dir, &json!({"bench": "ppo"}), false)?;
                        let mut st =
                            PpoState::new(Ppo::<64, 64>::new(hp, &mut stream(0, Stream::Init, 0)));
                        let lc = LoopConfig {
                            env: EnvConfig::default(),
                            seed: 0,
                            steps: n,
                            eval_every: u64::MAX,
                            eval_episodes: 1,
                            eval_seed: 0,
                            eval_at_start: false,
                            final_episodes: 0,
                            arms: None,
                            context: None,
                        };
                        crate::rl::ppo::train(&mut run, &lc, &mut st, &Progress::new(n, true))
                            .map(drop)
                    })();
                    if let Err(e) = r {
                        err = Some(e);
                    }
                });
                let _ = std::fs::remove_dir_all(&dir);
                if let Some(e) = err {
                    return Err(e);
                }
                // Per env step: 1 forward of each net to act; per epoch fwd + bwd (w, x).
                let f = (mlp_flop(10, 64, 64, 2) + mlp_flop(10, 64, 64, 1))
                    * (1.0 + hp.n_epochs as f64 * 3.0);
                out.insert(
                    "ppo",
                    RlEntry::new(
                        "ppo 64-64 tanh, 2048-step rollouts",
                        algo,
                        [64, 64],
                        n,
                        t,
                        f,
                    ),
                );
            }
        }
    }
    Ok(RlReport {
        entries: out,
        note: "env steps/s of the whole training loop (one update per env step, batch 256; PPO: rollouts of 2048 + 10 epochs of minibatch 64, final checkpoint included); SB3 figures from peers.md (TD3 with its default 400-300 nets)",
    })
}
