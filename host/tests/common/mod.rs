//! Helpers the host's integration tests share (each test file is its own crate and takes
//! what it uses).
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// Runs this build's `faultflow` binary with `args`.
pub fn faultflow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_faultflow"))
        .args(args)
        .output()
        .expect("run faultflow")
}

/// A fresh (removed, not created) folder `ff-PREFIX-NAME-PID` under the temp dir.
pub fn tmp(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ff-{prefix}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}
