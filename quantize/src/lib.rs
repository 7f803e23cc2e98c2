//! tfgrasp-quantize library.
pub mod checkpoint;
