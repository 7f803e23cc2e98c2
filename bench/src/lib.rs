//! Inputs for the criterion benchmarks of `tfgrasp-core` (`benches/`): blobs and
//! matrices of deterministic pseudo-random values, shaped like the real models'.
//!
//! A crate of its own so that criterion, a dev-dependency here, stays out of
//! `cargo test --workspace`: no target of this crate is built in test mode.

use tfgrasp_core::blob::{DType, Header, Precision};
use tfgrasp_core::network::tensor_specs;
use tfgrasp_core::points::POINT_COUNT;
use tfgrasp_core::ModelConfig;
use tfgrasp_host::blob::{AlignedBlob, OwnedTensor};

/// A blob of `cfg` at `precision` with deterministic pseudo-random weights.
pub fn random_blob(cfg: &ModelConfig, precision: Precision) -> AlignedBlob {
    let mut specs = Vec::new();
    tensor_specs(cfg, precision, |s| specs.push(s));
    let mut seed = 0x9e37_79b9_u32;
    let mut next = move || (xorshift32(&mut seed) as f32 / u32::MAX as f32) - 0.5;
    let tensors: Vec<([u32; 2], OwnedTensor)> = specs
        .iter()
        .map(|s| {
            let n = s.shape[0] * s.shape[1];
            let scale = 1.0 / (s.shape[1] as f32).sqrt();
            let data = match s.dtype {
                DType::F32 => OwnedTensor::F32((0..n).map(|_| 1.0 + next() * scale).collect()),
                DType::F16 => OwnedTensor::F16(
                    (0..n)
                        .map(|_| half::f16::from_f32(next() * scale))
                        .collect(),
                ),
                DType::I8 | DType::I8Pairs => {
                    OwnedTensor::I8((0..n).map(|_| (next() * 250.0) as i8).collect())
                }
            };
            ([s.shape[0] as u32, s.shape[1] as u32], data)
        })
        .collect();
    let scales = match precision {
        Precision::Int8 => heapless::Vec::from_slice(&[0.02; POINT_COUNT]).unwrap(),
        _ => heapless::Vec::new(),
    };
    let header = Header {
        config: *cfg,
        precision,
        activation_scales: scales,
        tensor_count: tensors.len() as u32,
    };
    AlignedBlob::encode(&header, &tensors).expect("the specs' shapes are consistent")
}

/// `n` deterministic pseudo-random int8 values from `seed` (non-zero).
pub fn random_i8(n: usize, mut seed: u32) -> Vec<i8> {
    (0..n)
        .map(|_| (xorshift32(&mut seed) >> 24) as i8)
        .collect()
}

/// The next value of Marsaglia's 32-bit xorshift generator.
fn xorshift32(state: &mut u32) -> u32 {
    *state ^= *state << 13;
    *state ^= *state >> 17;
    *state ^= *state << 5;
    *state
}
