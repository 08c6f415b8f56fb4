//! `faultflow demo --find-severities`: the smallest severity of each kind that costs the
//! frozen blob a given share of its healthy return.

use super::blob::device_blob;
use super::runs::mean;
use super::runs::{Run, firmware_config, firmware_run, returns};
use super::settings::Demo;
use anyhow::{Result, anyhow};
use faultflow_core::FaultSpec;
use faultflow_firmware::SimSetup;
use rayon::prelude::*;
use serde::Serialize;

/// One kind's severity scan result.
#[derive(Clone, Debug, Serialize)]
pub struct Severity {
    /// Fault kind.
    pub kind: String,
    /// The smallest grid severity with loss ≥ `threshold`, or the range's end.
    pub severity: f64,
    /// Frozen's mean loss there (fraction of the healthy return).
    pub loss: f64,
    /// False when the range's end was reached without the loss.
    pub reached: bool,
}

/// Scans each kind's severity upwards (0.1 steps; damping 0.5) for the smallest one where
/// the blob, frozen, loses at least `threshold` of its healthy return over all episodes
/// after the fault, mean over seeds.
pub fn find_severities(d: &Demo, threshold: f64) -> Result<Vec<Severity>> {
    let (blob, _) = device_blob(d)?;
    let n = d.healthy + d.after;
    let h = d.healthy as usize;
    let frozen_mean = |spec: FaultSpec| -> Result<f64> {
        let per_seed: Vec<f64> = (0..d.seeds)
            .into_par_iter()
            .map(|seed| {
                let setup = SimSetup {
                    seed,
                    fault: spec,
                    fault_at_episode: Some(d.healthy),
                    nan_at_tick: None,
                    drive_lag: 0,
                    fault_at_tick: 0,
                    announce: true,
                };
                firmware_run(&blob, setup, firmware_config(seed, Run::Frozen), n)
                    .map(|(e, _)| mean(&returns(&e)[h..]))
            })
            .collect::<Result<_>>()?;
        Ok(per_seed.iter().sum::<f64>() / per_seed.len() as f64)
    };
    let healthy = frozen_mean(FaultSpec::HEALTHY)?;
    let mut out = Vec::new();
    for kind in faultflow_core::FaultKind::ALL {
        let step = if kind == faultflow_core::FaultKind::IncreasedDamping {
            0.5
        } else {
            0.1
        };
        let max = kind.max_severity();
        let mut k = 1;
        let found = loop {
            // Rounded so the grid prints as typed (0.3, not 0.30000000000000004).
            let sev = ((step * f64::from(k) * 100.0).round() / 100.0).min(max);
            let spec = FaultSpec::parse(&format!("{}@{sev}", kind.name()))
                .map_err(|e| anyhow!("{}@{sev}: {e}", kind.name()))?;
            let loss = (healthy - frozen_mean(spec)?) / healthy.abs();
            if !d.quiet {
                eprintln!("{}@{sev}: loss {:.0} %", kind.name(), loss * 100.0);
            }
            if loss >= threshold || sev >= max {
                break Severity {
                    kind: kind.name().into(),
                    severity: sev,
                    loss,
                    reached: loss >= threshold,
                };
            }
            k += 1;
        };
        out.push(found);
    }
    println!("healthy return (frozen, episodes after the fault's onset): {healthy:.2}");
    println!("| kind | severity | frozen loss | reached |");
    println!("|---|---:|---:|---|");
    for s in &out {
        println!(
            "| {} | {} | {:.0} % | {} |",
            s.kind,
            s.severity,
            s.loss * 100.0,
            if s.reached { "yes" } else { "no: range's end" }
        );
    }
    crate::run::atomic::write_json(&d.out.join("severities.json"), &out)?;
    Ok(out)
}
