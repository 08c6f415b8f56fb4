#![no_main]
//! Arm files (JSON and TOML): parse or refuse on one line; an accepted arm is simulable and
//! its edits rebuild exactly it.
use faultflow_core::{FaultSpec, ReacherParams};
use faultflow_host::arm::ArmFile;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let h = ReacherParams::HEALTHY;
    for parsed in [ArmFile::from_json(text), ArmFile::from_toml(text)] {
        match parsed.and_then(|f| f.apply(&h)) {
            Ok(p) => {
                let spec = FaultSpec::between(&h, &p).expect("edits of a valid arm");
                assert_eq!(spec.params_at(&h, 0), p);
            }
            Err(e) => assert!(!format!("{e:#}").contains('\n')),
        }
    }
});
