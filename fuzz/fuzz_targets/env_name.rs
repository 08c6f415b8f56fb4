#![no_main]
//! Env names: parse or refuse; an accepted spec is simulable and prints back to itself.
use faultflow_core::{FaultSpec, ReacherParams};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(name) = std::str::from_utf8(data) else {
        return;
    };
    match FaultSpec::parse(name) {
        Ok(spec) => {
            assert_eq!(spec.check(&ReacherParams::HEALTHY), Ok(()));
            let text = spec.to_string();
            assert_eq!(FaultSpec::parse(&text).ok(), Some(spec), "{text}");
        }
        Err(e) => assert!(!e.in_context(name).to_string().contains('\n')),
    }
});
