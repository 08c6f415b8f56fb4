//! `faultflow sweep`: the study's protocol from an experiment file.
//!
//! - [`spec`]: the TOML file (algorithms, envs, transfers, seeds, budgets, evaluation);
//! - [`plan`]: the file expanded into cells, each one `faultflow train`/`adapt` command;
//! - [`local`]: runs the cells here, in parallel, skipping finished ones;
//! - [`slurm`]: the same cells as a Slurm job array (`--emit slurm`).

pub mod local;
pub mod plan;
pub mod slurm;
pub mod spec;

pub use plan::{Cell, Plan, expand};
pub use spec::SweepFile;

/// Reads `OUT/sweep.json`, the plan a sweep ran (or emitted) there.
pub fn read_plan(out: &std::path::Path) -> anyhow::Result<Plan> {
    use anyhow::Context;
    let p = out.join("sweep.json");
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("cannot read {} (not a sweep folder?)", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a sweep plan", p.display()))
}
