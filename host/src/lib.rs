//! faultflow on the desktop: the pieces behind the `faultflow` CLI.
//!
//! - [`reference`], [`sim_check`]: MuJoCo reference files and `faultflow sim-check`;
//! - [`env_name`]: envs by name (faults, edits, presets, severities, coupled and progressive);
//!   [`arm`]: arm files (any arm parameters, JSON or TOML);
//! - [`kernels`]: batched GEMM forward/backward of the core's layers;
//! - [`cfn`]: CFlowNet pre-training, training, adaptation and export;
//! - [`demo`]: `faultflow demo`, the device blob through the firmware on the desktop board;
//!   [`identify`]: `faultflow identify`, the on-device identifier and detector on the host;
//! - [`rl`]: the TD3, DDPG, SAC and PPO baselines;
//! - [`train_loop`]: what the CFlowNet and baseline loops share (algorithms, transfers,
//!   evaluation rows, progress, the run summary); [`width`]: the built-in network widths;
//! - [`run`]: the run folder every trainer writes, atomically and checksummed: its typed
//!   `config.json`, its exported model file (either kind, evaluated) and `faultflow check`;
//! - [`eval`], `stats`: greedy evaluation and its confidence intervals; [`planned`]: any
//!   policy with the device's identification and planning around it (`eval --plan`);
//! - [`sweep`], [`pilot`], [`metrics`], [`report`]: experiment files, the severity pilot,
//!   the study's metrics and tables;
//! - [`plot`]: PNG figures; [`bench`]: `faultflow bench ...`; `usage`: CPU load and
//!   memory from `/proc`.
//!
//! A module is `pub` when another crate uses it (the `faultflow` binary, `python/`, `fuzz/`,
//! `tests/`, the host's integration tests); `stats` and `usage` serve only this crate.
//! `kernels` and `metrics` do too but stay `pub`: some of their items have no user in the
//! crate outside tests.

pub mod arm;
pub mod bench;
pub mod cfn;
pub mod demo;
pub mod env_name;
pub mod eval;
pub mod identify;
pub mod kernels;
pub mod metrics;
pub mod pilot;
pub mod planned;
pub mod plot;
pub mod reference;
pub mod report;
pub mod rl;
pub mod run;
pub mod sim_check;
pub(crate) mod stats;
pub mod sweep;
pub mod train_loop;
pub(crate) mod usage;
pub mod width;
