//! The batched plant alone, without the env around it: million env steps per second of
//! `BatchPlant<N>` (8 and 16 lanes, f64, one thread; episodes of 50 steps from the env's
//! initial-state law), best of `RUNS` runs, repeated `ROUNDS`
//! times so a drifting machine shows. `bench sim` times the whole env step (observations,
//! rewards, resets); this isolates the physics, for the bound measured in `docs/speed.md`
//! ("Many arms at once").
//!
//! `cargo run --release -p faultflow-core --example batch_plant_speed [-- --no-limits]`
//! (`--no-limits`: both joints unlimited, so no lane ever takes the scalar contact path).

use faultflow_core::env::{EnvConfig, ReacherEnv};
use faultflow_core::{BatchPlant, Plant, ReacherModel, ReacherParams, SplitMix64};
use std::time::Instant;

const STEPS: u64 = 2_000_000;
const ROUNDS: usize = 3;
/// Runs of `STEPS` per figure, the best kept: this machine has seconds-long slow spells.
const RUNS: usize = 10;

/// Env steps per episode: every lane restarts from a new random state this often, as the
/// env's episodes do (without restarts the unlimited joint winds up, and fdlibm's rare
/// cancellation path, scalar libm, becomes common).
const EPISODE: u64 = 50;

/// `STEPS` env steps of `N` arms from the env's random start states under 1,024 random
/// controls.
fn rate<const N: usize>(params: &ReacherParams) -> Result<f64, String> {
    let mut rng = SplitMix64::new(5);
    let model = ReacherModel::new(params).map_err(|e| format!("{e:?}"))?;
    // Start states from the env's own reset law (gymnasium's), on this model.
    let mut env = ReacherEnv::<f64>::new(EnvConfig::default(), 5).map_err(|e| format!("{e:?}"))?;
    let mut starts = Vec::with_capacity(256);
    for _ in 0..256 {
        env.reset();
        let s = env.plant().state();
        starts.push(Plant::new(model, s).map_err(|e| format!("{e:?}"))?);
    }
    let first: [Plant<f64>; N] = core::array::from_fn(|l| starts[l].clone());
    let mut batch = BatchPlant::<N>::from_plants(&first);
    let ctrls: Vec<[[f64; 2]; N]> = (0..1024)
        .map(|_| core::array::from_fn(|_| [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)]))
        .collect();
    let mut best = f64::INFINITY;
    let mut next = 0;
    for _ in 0..RUNS {
        let t = Instant::now();
        for i in 0..STEPS / N as u64 {
            std::hint::black_box(batch.step(&ctrls[i as usize % ctrls.len()]));
            if i % EPISODE == EPISODE - 1 {
                for l in 0..N {
                    batch.set_lane(l, &starts[next % starts.len()]);
                    next += 1;
                }
            }
        }
        best = best.min(t.elapsed().as_secs_f64());
    }
    std::hint::black_box(batch.distances());
    Ok(STEPS as f64 / best / 1e6)
}

fn main() -> Result<(), String> {
    let mut params = ReacherParams::HEALTHY;
    if std::env::args().any(|a| a == "--no-limits") {
        params.joint_range = [None, None];
    }
    for _ in 0..ROUNDS {
        println!(
            "8 lanes {:6.2} M env steps/s   16 lanes {:6.2} M env steps/s",
            rate::<8>(&params)?,
            rate::<16>(&params)?
        );
    }
    Ok(())
}
