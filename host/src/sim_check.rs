//! `faultflow sim-check`: replays MuJoCo reference files and gates the errors.

use crate::reference::{CaseErrors, FileReport, Gate, ReferenceFile, check_file};
use anyhow::Result;
use clap::ValueEnum;
use std::fmt::Write;

/// Which plant precisions to check.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Precision {
    /// Double precision (desktop), gate: qpos 1e-6, qvel 1e-5, obs 1e-5, reward 1e-6.
    F64,
    /// Single precision (device), the reference README's f32 gate.
    F32,
    /// Both.
    #[default]
    Both,
}

/// One checked (file, case, precision).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Row {
    /// File name.
    pub file: String,
    /// Variant.
    pub variant: String,
    /// Case.
    pub case: String,
    /// Gate applied.
    pub gate: Gate,
    /// Errors measured.
    pub errors: CaseErrors,
    /// Quantities over the gate (empty = pass).
    pub failed: Vec<&'static str>,
}

/// Checks every `(name, text)` input; a file that cannot be read or parsed is an error.
pub fn check(inputs: &[(String, String)], precision: Precision) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for (name, text) in inputs {
        let file = ReferenceFile::parse(text, name)?;
        let mut reports: Vec<(Gate, FileReport)> = Vec::new();
        if precision != Precision::F32 {
            reports.push((Gate::F64, check_file::<f64>(&file, name)?));
        }
        if precision != Precision::F64 {
            reports.push((Gate::F32, check_file::<f32>(&file, name)?));
        }
        for (gate, rep) in reports {
            for (case, errors) in rep.cases {
                rows.push(Row {
                    file: rep.file.clone(),
                    variant: rep.variant.clone(),
                    case,
                    gate,
                    failed: gate.violations(&errors),
                    errors,
                });
            }
        }
    }
    Ok(rows)
}

/// A fixed-width table of the rows.
pub fn table(rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<18} {:<18} {:<4} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}  result",
        "file", "case", "prec", "qpos", "qvel", "obs", "tip", "rdist_v2", "rdist_v5", "reward"
    );
    for r in rows {
        let e = &r.errors;
        let file = std::path::Path::new(&r.file)
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_else(|| r.file.clone());
        let verdict = if r.failed.is_empty() {
            "ok".to_string()
        } else {
            format!("FAIL ({})", r.failed.join(", "))
        };
        let _ = writeln!(
            s,
            "{:<18} {:<18} {:<4} {:>9.2e} {:>9.2e} {:>9.2e} {:>9.2e} {:>9.2e} {:>9.2e} {:>9.2e}  {}",
            file,
            r.case,
            r.gate.name,
            e.qpos,
            e.qvel,
            e.obs,
            e.fingertip,
            e.reward_dist_v2,
            e.reward_dist_v5,
            e.reward,
            verdict
        );
    }
    for g in [Gate::F64, Gate::F32] {
        if rows.iter().any(|r| r.gate == g) {
            let _ = writeln!(
                s,
                "gate {}: qpos {:.0e} rad, qvel {:.0e} rad/s, obs {:.0e}, tip {:.0e} m, reward {:.0e}",
                g.name, g.qpos, g.qvel, g.obs, g.fingertip, g.reward
            );
        }
    }
    s
}
