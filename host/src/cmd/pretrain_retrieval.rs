//! `faultflow pretrain-retrieval`.

use anyhow::Result;
use faultflow_host::cfn::pretrain;
use faultflow_host::env_name::stored_env;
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
    let env = stored_env(&env)?;
    let (val_mse, train_mse) = pretrain::pretrain_to(&out, hidden, &env, steps, seed, lr)?;
    println!(
        "{}: H {hidden}, {steps} random steps, validation MSE {val_mse:.4e}, training MSE {train_mse:.4e}",
        out.display(),
    );
    Ok(ExitCode::SUCCESS)
}
