//! TF-Grasp inference for targets without an operating system or an allocator.
#![no_std]
#![forbid(unsafe_op_in_unsafe_fn)]
#![warn(missing_docs)]

#[cfg(test)]
extern crate std;

pub mod config;
pub mod grasp;
pub mod maps;
pub mod preprocess;

pub use config::ModelConfig;
pub use grasp::Grasp;
pub mod blob;
pub mod engine;
pub(crate) mod forward;
pub mod kernels;
pub mod network;
pub mod numerics;
pub mod plan;
pub mod points;

pub use blob::{BlobError, Precision};
pub use engine::{Engine, EngineError, Model, Plane};
pub mod postprocess;
