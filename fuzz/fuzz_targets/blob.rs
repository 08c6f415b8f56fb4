#![no_main]
//! Device blobs: the firmware's in-place loader accepts or refuses, never panics.
use faultflow_core::DeviceBundle;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = DeviceBundle::decode(data);
});
