//! Puts the board's `memory.x` where the linker finds it (mps2-an500, the
//! one board with a memory map so far).

use std::path::PathBuf;

fn main() {
    let dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let src = dir.join("boards").join("mps2-an500").join("memory.x");
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    std::fs::copy(&src, out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={}", src.display());
    println!("cargo:rerun-if-changed=build.rs");
}
