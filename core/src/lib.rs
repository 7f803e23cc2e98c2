//! TF-Grasp inference for targets without an operating system or an allocator.
//!
//! TF-Grasp (Wang, Zhou and Kan, RA-L 2022) is a Swin-transformer U-Net: a
//! 224x224 depth (or RGB-D) crop in, four pixel maps out (grasp quality,
//! cos 2θ, sin 2θ, gripper width); grasps are the peaks of the quality map.
//! This crate runs the authors' `SwinTransformerSys` exactly (see the parity
//! tests in the workspace's `tests/`) in f32, fp16 or int8, from a weight blob
//! that stays where it lies (flash), in a working arena whose size is a
//! `const fn` of the configuration.
//!
//! # Layers of the crate
//!
//! - [`config`]: the architecture family and its fixed constants.
//! - [`blob`]: the `.tfg` container (versioned postcard header, tensor table,
//!   aligned data, CRC-32): [`blob::Blob::parse`] checks it, [`blob::write_blob`]
//!   writes it.
//! - [`network`]: zero-copy views of the weights, laid out as the reference's
//!   modules; [`network::Network::load`] is the single definition of the
//!   order in which a blob stores them.
//! - [`plan`]: the fixed memory plan, every buffer of a frame at a fixed offset.
//! - [`kernels`]: the matrix kernels (portable, AVX2, AVX-512 VNNI, Arm DSP), the one
//!   place where matrices are multiplied.
//! - [`numerics`]: what each precision stores and how it converts.
//! - `forward` (private): the forward pass, written once for all precisions.
//! - [`preprocess`] and [`postprocess`]: the reference's input normalisation,
//!   hole filling, and the blur-and-peaks grasp extraction.
//! - [`engine`]: the entry points, [`Model`] and [`Engine`].
//!
//! # The panic contract
//!
//! Bad input never panics: a blob is checked completely by
//! [`Model::from_bytes`] (magic, version, checksum, configuration, every
//! tensor's type, shape, bounds, alignment and values), an arena by
//! [`Engine::new`], frames by the preprocessing, and each failure is a small
//! `Copy` error enum with `Display`. Once a `Model` and an `Engine` exist,
//! inference indexes only buffers whose sizes the memory plan fixed.
//!
//! # Example
//!
//! ```no_run
//! use tfgrasp_core::{postprocess::PostParams, preprocess::{Crop, DepthFrame}, Engine, Model};
//! # fn run(blob: &[u8], depth: &[f32]) -> Result<(), tfgrasp_core::EngineError> {
//! let model = Model::from_bytes(blob).expect("valid blob");
//! let mut arena = [0u8; 700 * 1024];
//! let mut engine = Engine::new(&model, &mut arena)?;
//! let frame = DepthFrame::Metres { data: depth, width: 640, height: 480 };
//! engine.prepare_depth(&frame, Crop::centred(640, 480)?)?;
//! engine.infer()?;
//! let grasps = engine.detect::<5>(&PostParams::default())?;
//! # let _ = grasps; Ok(()) }
//! ```
#![no_std]
#![forbid(unsafe_op_in_unsafe_fn)]
#![warn(missing_docs)]

#[cfg(test)]
extern crate std;

/// The Arm FPU code's 8-lane vector add, as `asm!` template text: s8-s15
/// added into s0-s7 lane by lane (`vadd.f32 sI, sI, s(I + 8)`).
#[cfg(tfgrasp_arm_fpu)]
macro_rules! vadd8 {
    () => {
        concat!(
            "vadd.f32 s0, s0, s8\n",
            "vadd.f32 s1, s1, s9\n",
            "vadd.f32 s2, s2, s10\n",
            "vadd.f32 s3, s3, s11\n",
            "vadd.f32 s4, s4, s12\n",
            "vadd.f32 s5, s5, s13\n",
            "vadd.f32 s6, s6, s14\n",
            "vadd.f32 s7, s7, s15\n",
        )
    };
}

pub mod blob;
pub mod config;
pub mod engine;
pub(crate) mod forward;
pub mod grasp;
pub mod kernels;
pub mod maps;
pub mod network;
pub mod numerics;
pub mod plan;
pub mod points;
pub mod postprocess;
pub mod preprocess;
pub mod table;

pub use blob::{BlobError, Precision};
pub use config::{DepthNorm, ExpandLayout, ModelConfig};
pub use engine::{Engine, EngineError, Model, Plane};
pub use grasp::Grasp;
