//! The demo's settings and default faults.

use crate::cfn::cli::CfnArgs;
use std::path::PathBuf;

/// Each kind at the smallest severity (a 0.1-step grid; damping 0.5) where the shipped blob,
/// frozen, loses ≥ 30 % of its healthy return over the 200 episodes after the fault, 3 seeds
/// (`faultflow demo --find-severities 0.3`: rom 32 %, damping 36 %, actuator 31 %,
/// structural 35 %), and all four at the study's severity 1.
pub const DEFAULT_FAULTS: &str =
    "rom@1,damping@2,actuator@1,structural@0.9,rom+damping+actuator+structural";

/// Demo settings.
#[derive(Clone, Debug)]
pub struct Demo {
    /// Output folder.
    pub out: PathBuf,
    /// The device blob; `None`: the shipped one (or Stage 1's when `train_steps > 0`).
    pub blob: Option<PathBuf>,
    /// Stage 1 on the host first (`device-log` preset unless `cfn` says otherwise), this
    /// many env steps; 0: no training.
    pub train_steps: u64,
    /// Hyperparameters of that training.
    pub cfn: CfnArgs,
    /// Faults (FaultSpec syntax).
    pub faults: Vec<String>,
    /// Seeds 0..seeds (env draws and the firmware's).
    pub seeds: u64,
    /// Healthy episodes before the fault.
    pub healthy: u32,
    /// Episodes after the fault.
    pub after: u32,
    /// R\* blobs by fault spec, beside (and before) the built-in ones of the shipped blob.
    pub rstar: Vec<(String, PathBuf)>,
    /// No progress output.
    pub quiet: bool,
}
