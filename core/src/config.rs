//! Model configuration: the `SwinTransformerSys` family that TF-Grasp uses.

use serde::{Deserialize, Serialize};

/// Side of the square network input, in pixels.
pub const IMAGE_SIZE: usize = 224;
/// Side of a square patch of the patch embedding, in pixels.
pub const PATCH_SIZE: usize = 4;
/// Side of an attention window, in tokens.
pub const WINDOW: usize = 7;
/// Tokens in one attention window.
pub const WINDOW_TOKENS: usize = WINDOW * WINDOW;
/// Cyclic shift of the odd (shifted) blocks, in tokens.
pub const SHIFT: usize = WINDOW / 2;
/// Encoder stages (and decoder steps).
pub const STAGES: usize = 4;
/// Swin blocks per stage; the family fixes depths to `[2, 2, 2, 2]`.
pub const BLOCKS_PER_STAGE: usize = 2;
/// Attention heads per encoder stage (decoder step `i` uses stage `3 - i`'s).
pub const HEADS: [usize; STAGES] = [1, 2, 4, 8];
/// MLP hidden width as a multiple of the block's channels.
pub const MLP_RATIO: usize = 4;
/// Side of the token grid after the patch embedding.
pub const GRID: usize = IMAGE_SIZE / PATCH_SIZE;
/// Pixels in one network output map.
pub const MAP_PIXELS: usize = IMAGE_SIZE * IMAGE_SIZE;
/// Largest embedding width the engine accepts.
pub const MAX_EMBED_DIM: usize = 96;

/// Architecture of a TF-Grasp network, as stored in a weight blob.
///
/// Only the input channels and the embedding width vary; the rest of the
/// family (224x224 input, patch 4, window 7, depths `[2,2,2,2]`, heads
/// `[1,2,4,8]`, MLP ratio 4 with ReLU) is fixed and recorded here so that a
/// blob of another architecture is rejected rather than misread.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ModelConfig {
    /// 1 (depth), 3 (RGB) or 4 (RGB-D: depth, r, g, b).
    pub in_chans: u8,
    /// Channels of the patch embedding (stage 0); doubles every stage.
    pub embed_dim: u16,
    /// Blocks per encoder stage.
    pub depths: [u8; STAGES],
    /// Attention heads per encoder stage.
    pub num_heads: [u8; STAGES],
    /// Attention window side.
    pub window_size: u8,
    /// Patch side of the patch embedding.
    pub patch_size: u8,
    /// Input image side.
    pub img_size: u16,
    /// MLP hidden width over block width.
    pub mlp_ratio: u8,
    /// LayerNorm epsilon.
    pub layernorm_eps: f32,
}

/// Why a [`ModelConfig`] is not one the engine runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConfigError {
    /// `in_chans` is not 1, 3 or 4.
    InputChannels(u8),
    /// `embed_dim` is zero, odd-sized for the heads, or above [`MAX_EMBED_DIM`].
    EmbedDim(u16),
    /// A field of the fixed architecture differs from the family's value.
    Architecture(&'static str),
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::InputChannels(c) => {
                write!(
                    f,
                    "{c} input channels: the engine runs 1 (depth), 3 (RGB) or 4 (RGB-D)"
                )
            }
            Self::EmbedDim(d) => write!(
                f,
                "embed dim {d}: must be a positive multiple of 8 up to {MAX_EMBED_DIM}"
            ),
            Self::Architecture(field) => {
                write!(
                    f,
                    "`{field}` differs from the TF-Grasp family the engine runs"
                )
            }
        }
    }
}

impl ModelConfig {
    /// The family member with `in_chans` inputs and embedding width `embed_dim`.
    pub const fn new(in_chans: u8, embed_dim: u16) -> Self {
        Self {
            in_chans,
            embed_dim,
            depths: [BLOCKS_PER_STAGE as u8; STAGES],
            num_heads: [1, 2, 4, 8],
            window_size: WINDOW as u8,
            patch_size: PATCH_SIZE as u8,
            img_size: IMAGE_SIZE as u16,
            mlp_ratio: MLP_RATIO as u8,
            layernorm_eps: 1e-5,
        }
    }

    /// The paper's model: depth input, embed 48.
    pub const DEPTH_C48: Self = Self::new(1, 48);
    /// The microcontroller-sized model: depth input, embed 24.
    pub const DEPTH_C24: Self = Self::new(1, 24);
    /// RGB-D input, embed 24 (the random-weight fixture's shape).
    pub const RGBD_C24: Self = Self::new(4, 24);
    /// RGB-D input, embed 48.
    pub const RGBD_C48: Self = Self::new(4, 48);

    /// Checks that the engine runs this configuration.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !matches!(self.in_chans, 1 | 3 | 4) {
            return Err(ConfigError::InputChannels(self.in_chans));
        }
        let d = self.embed_dim as usize;
        if d == 0 || !d.is_multiple_of(8) || d > MAX_EMBED_DIM {
            return Err(ConfigError::EmbedDim(self.embed_dim));
        }
        let fixed = Self::new(self.in_chans, self.embed_dim);
        let checks: [(bool, &'static str); 7] = [
            (self.depths == fixed.depths, "depths"),
            (self.num_heads == fixed.num_heads, "num_heads"),
            (self.window_size == fixed.window_size, "window_size"),
            (self.patch_size == fixed.patch_size, "patch_size"),
            (self.img_size == fixed.img_size, "img_size"),
            (self.mlp_ratio == fixed.mlp_ratio, "mlp_ratio"),
            (
                self.layernorm_eps > 0.0 && self.layernorm_eps < 1e-2,
                "layernorm_eps",
            ),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, field)) => Err(ConfigError::Architecture(field)),
            None => Ok(()),
        }
    }

    /// Input channels as a count.
    pub const fn input_channels(&self) -> usize {
        self.in_chans as usize
    }

    /// Channels of encoder stage `stage` (0..4).
    pub const fn stage_dim(&self, stage: usize) -> usize {
        (self.embed_dim as usize) << stage
    }

    /// Token-grid side of encoder stage `stage`: 56, 28, 14, 7.
    pub const fn stage_side(stage: usize) -> usize {
        GRID >> stage
    }

    /// Attention head width; the same in every stage of this family.
    pub const fn head_dim(&self) -> usize {
        self.embed_dim as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_others_do_not() {
        for cfg in [
            ModelConfig::DEPTH_C48,
            ModelConfig::DEPTH_C24,
            ModelConfig::RGBD_C24,
            ModelConfig::new(3, 48),
        ] {
            assert_eq!(cfg.validate(), Ok(()));
        }
        assert_eq!(
            ModelConfig::new(2, 48).validate(),
            Err(ConfigError::InputChannels(2))
        );
        assert_eq!(
            ModelConfig::new(1, 20).validate(),
            Err(ConfigError::EmbedDim(20))
        );
        let mut deep = ModelConfig::DEPTH_C48;
        deep.depths = [2, 2, 6, 2];
        assert_eq!(deep.validate(), Err(ConfigError::Architecture("depths")));
    }

    #[test]
    fn stage_geometry() {
        let c = ModelConfig::DEPTH_C48;
        assert_eq!(c.stage_dim(3), 384);
        assert_eq!(ModelConfig::stage_side(3), 7);
        assert_eq!(c.head_dim() * HEADS[2], c.stage_dim(2));
    }
}
