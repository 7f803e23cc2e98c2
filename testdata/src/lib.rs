//! Where the workspace's tests find the shared fixtures: the authors' golden
//! tensors (`reference/`) and the Cornell and Jacquard samples (`data/`), which
//! never enter the repository.
//!
//! The folder is `$TFGRASP_SHARED`, or `shared/` beside the workspace. A missing
//! folder fails the calling test with its path: CI must not skip parity.

use std::path::PathBuf;

/// The shared fixtures' folder. Panics (fails the test) when it lacks
/// `reference/` or `data/`.
pub fn shared() -> PathBuf {
    let dir = std::env::var_os("TFGRASP_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared")));
    assert!(
        dir.join("reference").is_dir() && dir.join("data").is_dir(),
        "shared fixtures not found at {} (set TFGRASP_SHARED to the folder holding reference/ and data/)",
        dir.display()
    );
    dir
}
