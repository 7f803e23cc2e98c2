//! Puts the board's `memory.x` where the linker finds it: `mps2-an500`
//! (Cortex-M7) for Armv7E-M targets, `mps3-an547` (Cortex-M55) for Armv8-M
//! Mainline ones.

use std::path::PathBuf;

fn main() {
    let dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let target = std::env::var("TARGET").unwrap_or_default();
    let board = if target.starts_with("thumbv8m.main") {
        "mps3-an547"
    } else {
        "mps2-an500"
    };
    let src = dir.join("boards").join(board).join("memory.x");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    std::fs::copy(&src, out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={}", src.display());
    println!("cargo:rerun-if-changed=build.rs");
}
