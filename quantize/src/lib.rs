//! tfgrasp-quantize library.
pub mod checkpoint;
pub mod convert;
pub mod dataset;
pub mod metric;
pub mod calibrate;
