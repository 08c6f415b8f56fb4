//! The on-device memory budget, from `size_of` of the very types the firmware uses.
//!
//! Budget: the complete adaptation state (the flow network — the device has no retrieval
//! network, `RETRIEVAL_HIDDEN = 0` —, its gradient and Adam moments, replay ring, sampler and
//! fine-tuning scratch) ≤ 96 KiB of the STM32F405's 128 KiB main SRAM, and the encoded model
//! blob ≤ 64 KiB of its 1 MiB flash. Run with `--nocapture` for the table.

use faultflow_core::bundle::{ObsNorm, SamplerParams};
use faultflow_core::device::{
    self, ADAPTATION_BUDGET, BLOB_BUDGET, DeviceAdapter, DeviceBundle, DeviceFineTuner,
    DeviceFlowNet, DeviceRetrievalNet,
};
use faultflow_core::nn::{FlowNet, RetrievalNet};
use std::mem::size_of;

#[test]
fn adaptation_state_fits_96_kib() {
    let table = device::memory_table();
    let total: usize = table.iter().map(|l| l.bytes).sum();
    println!(
        "on-device adaptation state (H {}, ring {} episodes, B {}, K {}):",
        device::HIDDEN,
        device::REPLAY_EPISODES,
        device::BATCH,
        device::FLOW_ACTIONS
    );
    println!("| component | bytes |\n|---|---:|");
    for l in &table {
        println!("| {} | {} |", l.name, l.bytes);
    }
    println!(
        "| **total** | **{total}** ({:.1} KiB of {} KiB) |",
        total as f64 / 1024.0,
        ADAPTATION_BUDGET / 1024
    );
    assert_eq!(
        total,
        size_of::<DeviceAdapter>(),
        "the table accounts for every byte"
    );
    assert!(
        total <= ADAPTATION_BUDGET,
        "adaptation state {total} B exceeds {ADAPTATION_BUDGET} B"
    );
    // The parameter counts the device docs quote: H 56, and no retrieval network (its type
    // keeps only a constant output of S values).
    assert_eq!(DeviceFlowNet::PARAMS, 3977);
    assert_eq!(DeviceRetrievalNet::PARAMS, device::STATE);
    assert_eq!(
        size_of::<DeviceFlowNet>(),
        4 * DeviceFlowNet::PARAMS,
        "no hidden padding in weights"
    );
    assert!(
        size_of::<DeviceFineTuner>() >= 3 * 4 * 3977,
        "tuner holds the gradient and both moments"
    );
}

#[test]
fn model_blob_fits_64_kib() {
    let mut b = Box::new(DeviceBundle {
        sampler: SamplerParams::DEFAULT,
        form: faultflow_core::FlowForm::LOG_RESIDUAL,
        flow: FlowNet::zeroed(),
        retrieval: RetrievalNet::zeroed(),
        obs_norm: ObsNorm::IDENTITY,
        context: None,
    });
    b.flow.init(&mut faultflow_core::SplitMix64::new(1));
    b.retrieval.init(&mut faultflow_core::SplitMix64::new(2));
    let mut buf = vec![0u8; DeviceBundle::MAX_ENCODED_LEN];
    let n = b.encode(&mut buf).expect("encodes");
    println!(
        "model blob: {n} bytes ({:.1} KiB of {} KiB)",
        n as f64 / 1024.0,
        BLOB_BUDGET / 1024
    );
    assert!(n <= BLOB_BUDGET);
    let worst = std::hint::black_box(DeviceBundle::MAX_ENCODED_LEN);
    assert!(worst <= BLOB_BUDGET, "the worst case fits too");
}

/// The study's H = 256 for comparison: why the device cannot hold it.
#[test]
fn paper_size_would_not_fit() {
    type Paper = faultflow_core::device::Adapter<f32, 10, 2, 256, 256, 50, 8, 4, 15>;
    let bytes = size_of::<Paper>();
    println!("the same state at H 256: {:.0} KiB", bytes as f64 / 1024.0);
    assert!(bytes > 8 * ADAPTATION_BUDGET);
}
