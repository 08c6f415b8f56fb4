//! faultflow on the desktop: the pieces behind the `faultflow` CLI.
//!
//! - [`reference`]: MuJoCo reference files and the replay that checks the simulator;
//! - [`sim_check`]: `faultflow sim-check`;
//! - [`env`]: envs by name (faults, severities, coupled and progressive);
//! - [`bench`]: `faultflow bench ...`.

pub mod atomic;
pub mod bench;
pub mod cfn;
pub mod env;
pub mod eval;
pub mod kernels;
pub mod metrics;
pub mod plot;
pub mod reference;
pub mod report;
pub mod rl;
pub mod run;
pub mod sim_check;
pub mod stats;
pub mod sweep;
