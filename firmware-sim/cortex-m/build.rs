//! Puts `memory.x` where the linker finds it and links with cortex-m-rt's `link.x`.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("OUT_DIR is set by cargo"));
    fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-link-arg=-Tlink.x");
    println!("cargo:rerun-if-changed=memory.x");
    // The fault the firmware announces (src/main.rs, FAULT).
    println!("cargo:rerun-if-env-changed=FAULTFLOW_FAULT");
    println!("cargo:rerun-if-changed=../blobs/reacher-h32-log.ffpb");
}
