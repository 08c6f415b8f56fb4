//! One module per subcommand: its clap arguments (`Args`, whose doc comment is the command's
//! help) and `run(args) -> Result<ExitCode>`. `main.rs` parses and dispatches to them.

pub mod adapt;
pub mod bench;
pub mod check;
pub mod demo;
pub mod env;
pub mod eval;
pub mod export;
pub mod identify;
pub mod pilot;
pub mod plot;
pub mod pretrain_retrieval;
pub mod report;
pub mod sim_check;
pub mod sweep;
pub mod train;
