//! Puts the board's `memory.x` where the linker finds it: the Cortex-M7
//! target (`thumbv7em`) links for mps2-an500, the Cortex-M55 target
//! (`thumbv8m.main`) for mps3-an547.

use std::path::PathBuf;

fn main() {
    let target = std::env::var("TARGET").unwrap_or_default();
    let board = if target.starts_with("thumbv8m") {
        "mps3-an547"
    } else {
        "mps2-an500"
    };
    let dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let src = dir.join("boards").join(board).join("memory.x");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    std::fs::copy(&src, out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={}", src.display());
    println!("cargo:rerun-if-changed=build.rs");
}
