//! TF-Grasp inference for targets without an operating system or an allocator.
#![no_std]
#![forbid(unsafe_op_in_unsafe_fn)]
#![warn(missing_docs)]

pub mod config;
pub mod grasp;
pub mod maps;
pub mod postprocess;
pub mod preprocess;

pub use config::ModelConfig;
pub use grasp::Grasp;
