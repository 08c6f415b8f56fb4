#![no_main]
//! Exported actors (`model.json`): load or refuse on one line.
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Err(e) = faultflow_host::rl::parse_model("m", text) {
        assert!(!format!("{e:#}").contains('\n'));
    }
});
