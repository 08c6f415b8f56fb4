//! `faultflow env`.

use anyhow::Result;
use faultflow_host::env::parse_env;
use std::process::ExitCode;

/// Show the arm parameters an env name resolves to (JSON).
#[derive(clap::Args)]
pub struct Args {
    /// Env name, e.g. `rom`, `damping@0.5+actuator`, `structural~20000`.
    name: String,
    /// Env steps after the fault's onset (for progressive faults).
    #[arg(long, default_value_t = 0)]
    after: u64,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args { name, after } = args;
    let spec = parse_env(&name)?;
    let p = spec.params_at(&faultflow_core::ReacherParams::HEALTHY, after);
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "env": spec.to_string(),
            "steps_after_onset": after,
            "settle_steps": spec.settle_steps(),
            "joint_range": p.joint_range,
            "damping": p.damping,
            "armature": p.armature,
            "gear": p.gear,
            "link1_bend_rad": p.link1_bend,
            "fingertip_pos_in_link1": p.fingertip_in_link1(),
        }))?
    );
    Ok(ExitCode::SUCCESS)
}
