//! tfgrasp-quantize library.
pub mod checkpoint;
pub mod dataset;
pub mod metric;
