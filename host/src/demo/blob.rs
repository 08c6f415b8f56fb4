//! The blob the demo runs, and the R\* blobs of the shipped one.

use super::settings::Demo;
use crate::cfn::cli::{Common, config};
use crate::cfn::train::{RunOptions, train};
use crate::train_loop::Transfer;
use anyhow::{Context, Result, anyhow};
use faultflow_core::DeviceBundle;

/// The device's shipped blob (`firmware-sim/blobs/README.md` says what made it).
pub const SHIPPED_BLOB: &[u8] = faultflow_firmware::blob::SHIPPED;

/// R\* of the shipped blob at the default faults, at `structural@2` and at the study's coded
/// `rom-xml`, `damping-xml`, `actuator-xml`: the blob's training run adapted on the host to
/// each faulted arm for 100k steps (`faultflow adapt --from RUN --env FAULT --transfer
/// params+buffer --steps 100000 --seed 0`; configs and curves beside the blobs in
/// `docs/results/device/rstar/`). Found by the fault's name as `--faults` spells it.
pub const RSTAR: [(&str, &[u8]); 9] = [
    (
        "rom@1",
        include_bytes!("../../../docs/results/device/rstar/rom1.ffpb"),
    ),
    (
        "damping@2",
        include_bytes!("../../../docs/results/device/rstar/damping2.ffpb"),
    ),
    (
        "actuator@1",
        include_bytes!("../../../docs/results/device/rstar/actuator1.ffpb"),
    ),
    (
        "structural@0.9",
        include_bytes!("../../../docs/results/device/rstar/structural0.9.ffpb"),
    ),
    (
        "rom+damping+actuator+structural",
        include_bytes!("../../../docs/results/device/rstar/all1.ffpb"),
    ),
    (
        "structural@2",
        include_bytes!("../../../docs/results/device/rstar/structural2.ffpb"),
    ),
    (
        "rom-xml",
        include_bytes!("../../../docs/results/device/rstar/romxml.ffpb"),
    ),
    (
        "damping-xml",
        include_bytes!("../../../docs/results/device/rstar/dampingxml.ffpb"),
    ),
    (
        "actuator-xml",
        include_bytes!("../../../docs/results/device/rstar/actuatorxml.ffpb"),
    ),
];

/// Loads and checks a device blob.
pub(super) fn check_blob(bytes: &[u8], what: &str) -> Result<()> {
    DeviceBundle::decode(bytes)
        .map(|_| ())
        .map_err(|e| anyhow!("{what}: not a device blob: {e}"))
}

/// Trains Stage 1 on the host and returns the blob its run exported.
fn stage1(d: &Demo) -> Result<Vec<u8>> {
    let dir = d.out.join("stage1-normal");
    let common = Common {
        env: "normal".into(),
        seed: 0,
        steps: Some(d.train_steps),
        eval_every: None,
        eval_episodes: None,
        eval_seed: None,
        final_episodes: None,
    };
    let mut cfn = d.cfn.clone();
    cfn.preset.get_or_insert_with(|| "device-log".to_string());
    let cfg = config(&common, &cfn, None, Transfer::None, None)?;
    if !d.quiet {
        eprintln!(
            "Stage 1: {} env steps on the healthy arm -> {}",
            d.train_steps,
            dir.display()
        );
    }
    train(
        &cfg,
        &RunOptions {
            out: dir.clone(),
            resume: true,
            quiet: d.quiet,
            retrieval: cfn.retrieval.clone(),
        },
    )?;
    let path = dir.join("model.ffpb");
    std::fs::read(&path).with_context(|| format!("read {}", path.display()))
}

/// The blob the demo runs (`--blob`, Stage 1 when `--train-steps` asks for it, else the
/// shipped one), checked, and where it came from.
pub(super) fn device_blob(d: &Demo) -> Result<(Vec<u8>, String)> {
    let (blob, source) = match (&d.blob, d.train_steps) {
        (Some(p), _) => (
            std::fs::read(p).with_context(|| format!("read blob {}", p.display()))?,
            p.display().to_string(),
        ),
        (None, 0) => (
            SHIPPED_BLOB.to_vec(),
            "the shipped blob, firmware-sim/blobs/reacher-h56-log.ffpb".into(),
        ),
        (None, n) => (stage1(d)?, format!("Stage 1, {n} env steps")),
    };
    check_blob(&blob, &source)?;
    Ok((blob, source))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every built-in R\* blob is a device blob, its fault name parses and names it once.
    #[test]
    fn built_in_rstar_blobs_decode_and_their_faults_parse() {
        for (i, (fault, bytes)) in RSTAR.iter().enumerate() {
            check_blob(bytes, fault).expect("R* blob");
            crate::env_name::parse_env(fault).expect("R* fault name");
            assert!(RSTAR[..i].iter().all(|(f, _)| f != fault), "{fault} twice");
        }
    }
}
