//! Host-side pieces shared by the `tfgrasp` runner and the `tfgrasp-quantize` tool,
//! so that neither depends on the other:
//!
//! * [`blob`]: `.tfg` bytes in memory aligned for `tfgrasp_core::Model::from_bytes`;
//! * [`cli`]: how both command-line tools end: one `error: ...` line and exit code 2
//!   for a failure, a quiet exit when stdout is closed (`tfgrasp detect ... | head -1`);
//! * [`json`]: the fields of a grasp in the tools' JSON output.

pub mod blob;
pub mod cli;
pub mod json;
