//! Checkpoints of random weights for tests and firmware bring-up: every
//! tensor the network takes, drawn from a seeded generator so that a seed
//! names one model on every machine.

use std::collections::BTreeMap;

use tfgrasp_core::{ExpandLayout, ModelConfig};

use super::{expected_tensors, Checkpoint, Tensor, TensorData, SHUFFLE_KEY};

/// A checkpoint of `cfg` with "scaled random" weights as the reference
/// fixtures' (`shared/reference/README.md`): Linear and conv weights normal
/// with std 1/sqrt(fan_in), biases std 0.1, LayerNorm gains 1 + std 0.2,
/// relative position bias tables standard normal. Deterministic in `seed`;
/// the weights do not depend on the PatchExpand layout, which a
/// pixel-shuffle `cfg` marks with the [`SHUFFLE_KEY`] buffer.
pub fn random_checkpoint(cfg: &ModelConfig, seed: u64) -> Checkpoint {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut uniform = move || {
        // xorshift64*: plenty for test weights.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40) as f64 + 0.5) / (1u64 << 24) as f64
    };
    let mut normal = move || {
        // Box-Muller.
        let (u, v) = (uniform(), uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    };
    let mut tensors = BTreeMap::new();
    for (name, shape) in expected_tensors(cfg) {
        let n: usize = shape.iter().product();
        let is_norm = name.contains("norm") && shape.len() == 1;
        let (mean, std) = if name.ends_with("relative_position_bias_table") {
            (0.0, 1.0)
        } else if is_norm && name.ends_with(".weight") {
            (1.0, 0.2)
        } else if name.ends_with(".bias") {
            (0.0, 0.1)
        } else {
            let fan_in: usize = shape[1..].iter().product();
            (0.0, 1.0 / (fan_in.max(1) as f64).sqrt())
        };
        let data = (0..n).map(|_| (mean + std * normal()) as f32).collect();
        tensors.insert(
            name,
            Tensor {
                shape,
                data: TensorData::F32(data),
            },
        );
    }
    if cfg.expand_layout == ExpandLayout::PixelShuffle {
        let marker = Tensor {
            shape: vec![1],
            data: TensorData::F32(vec![1.0]),
        };
        tensors.insert(SHUFFLE_KEY.to_string(), marker);
    }
    Checkpoint { tensors }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::checkpoint::{infer_config, validate};

    #[test]
    fn random_checkpoints_are_complete_and_deterministic() {
        let cfg = ModelConfig::DEPTH_C24;
        let a = random_checkpoint(&cfg, 1);
        assert_eq!(a, random_checkpoint(&cfg, 1));
        assert_ne!(a, random_checkpoint(&cfg, 2));
        validate(&a, &cfg).unwrap();
        assert_eq!(infer_config(&a).unwrap(), cfg);
        let shuffle_cfg = cfg.with_expand_layout(ExpandLayout::PixelShuffle);
        let mut s = random_checkpoint(&shuffle_cfg, 1);
        validate(&s, &shuffle_cfg).unwrap();
        assert_eq!(infer_config(&s).unwrap(), shuffle_cfg);
        // The same weights, plus the marker.
        assert!(s.tensors.remove(SHUFFLE_KEY).is_some());
        assert_eq!(s, a);
    }
}
