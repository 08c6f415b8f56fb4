//! `faultflow pretrain-retrieval`.

use anyhow::{Result, bail};
use faultflow_host::cfn::pretrain;
use faultflow_host::env::parse_env;
use std::path::PathBuf;
use std::process::ExitCode;

/// Pre-train a CFlowNet retrieval network G(s', a) -> s on random-action transitions.
#[derive(clap::Args)]
pub struct Args {
    /// Env name.
    #[arg(long, default_value = "normal")]
    env: String,
    /// Random env steps.
    #[arg(long, default_value_t = 100_000)]
    steps: u64,
    /// Hidden width (16, 32, 64, 128, 256).
    #[arg(long, default_value_t = 32)]
    hidden: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 3e-4)]
    lr: f32,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output file.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args {
        env,
        steps,
        hidden,
        lr,
        seed,
        out,
    } = args;
    parse_env(&env)?;
    macro_rules! go {
        ($h:literal) => {{
            let p = pretrain::pretrain::<$h>(&env, steps, seed, lr)?;
            pretrain::save(&p, &out)?;
            println!(
                "{}: H {}, {} random steps, validation MSE {:.4e}, training MSE {:.4e}",
                out.display(),
                $h,
                steps,
                p.val_mse,
                p.train_mse
            );
        }};
    }
    match hidden {
        16 => go!(16),
        32 => go!(32),
        64 => go!(64),
        128 => go!(128),
        256 => go!(256),
        h => bail!("--hidden must be one of 16, 32, 64, 128, 256 (got {h})"),
    }
    Ok(ExitCode::SUCCESS)
}
