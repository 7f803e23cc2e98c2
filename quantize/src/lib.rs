//! tfgrasp-quantize library.
pub mod calibrate;
pub mod checkpoint;
pub mod convert;
pub mod dataset;
pub mod eval;
pub mod metric;
