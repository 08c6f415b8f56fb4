#![no_main]
//! MuJoCo reference files: parse and replay, or refuse on one line.
use faultflow_host::reference::{ReferenceFile, check_file};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let r = ReferenceFile::parse(text, "f").and_then(|f| check_file::<f64>(&f, "f"));
    if let Err(e) = r {
        assert!(!format!("{e:#}").contains('\n'));
    }
});
