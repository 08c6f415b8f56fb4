//! The run folder: the directory one training run (a CFlowNet or a baseline) lives in, from
//! its `config.json` to its `done.json`. Every trainer writes the same folder, so a run can
//! be resumed, checked, evaluated and reported on without knowing which trainer made it.
//!
//! - [`dir`]: the folder and its files ([`dir::RunDir`]: config, evaluation rows,
//!   checkpoints, the lock, the final evaluation, `done.json`);
//! - [`config`]: its typed `config.json`, a CFlowNet run or a baseline run;
//! - [`atomic`], [`integrity`]: how its files are written: wholly old or wholly new (so a
//!   killed run resumes), and checksummed (so a damaged one is caught). Reports, sweeps and
//!   the demo write their files with them too;
//! - [`model_file`]: the model a run exports, of either kind, evaluated;
//! - [`check`]: `faultflow check`, what in a run folder, a sweep folder or a model file is
//!   sound.

pub mod atomic;
pub mod check;
pub mod config;
pub mod dir;
pub mod integrity;
pub mod model_file;
