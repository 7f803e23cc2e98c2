//! Model configuration: the `SwinTransformerSys` family that TF-Grasp uses.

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
/// Most input channels of any configuration (RGB-D).
pub const MAX_INPUT_CHANNELS: usize = 4;
/// Largest embedding width the engine accepts.
pub const MAX_EMBED_DIM: usize = 96;

/// Where a PatchExpand puts the outputs of one token.
///
/// Every PatchExpand (the x2 expands of the decoder and the final x4 `up`)
/// maps token `(i, j)` of an `h` x `h` grid through a bias-free Linear to
/// `s * s` sub-tokens (`s` = 2 or 4), sub-token `q` being channels
/// `q * C'..(q + 1) * C'` of the product. The layouts differ in where
/// sub-token `q` goes in the `s h` x `s h` output grid:
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum ExpandLayout {
    /// The authors' code: a plain reshape of the flat `h*h x (s*s*C')`
    /// buffer, so sub-token `q` of token `t = i h + j` is flat output token
    /// `s*s*t + q` (row-major), which lies away from the token's own pixels.
    #[default]
    Reference = 0,
    /// Swin-Unet's `rearrange('b h w (p1 p2 c) -> b (h p1) (w p2) c')`, as
    /// `TFGrasp(shuffle=True)` in `weights/train/model.py`: sub-token
    /// `q = p1 s + p2` goes to output row `s i + p1`, column `s j + p2`.
    PixelShuffle = 1,
}

impl ExpandLayout {
    /// The layout a blob records as `byte`, if this build knows it.
    pub const fn from_byte(byte: u8) -> Option<Self> {
        match byte {
            0 => Some(Self::Reference),
            1 => Some(Self::PixelShuffle),
            _ => None,
        }
    }

    /// The byte a blob records for this layout.
    pub const fn byte(self) -> u8 {
        self as u8
    }

    /// Flat row-major index in the `scale * side` square output grid of
    /// sub-token `q` (`0..scale * scale`) of input token `t` of a
    /// `side` x `side` grid.
    #[inline(always)]
    pub const fn output_index(self, t: usize, q: usize, side: usize, scale: usize) -> usize {
        match self {
            Self::Reference => scale * scale * t + q,
            Self::PixelShuffle => {
                let (i, j) = (t / side, t % side);
                (scale * i + q / scale) * (scale * side) + scale * j + q % scale
            }
        }
    }
}

/// How the depth channel is made relative before the network sees it (see
/// [`crate::preprocess::prepare_depth`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum DepthNorm {
    /// The reference: the crop's mean depth is subtracted.
    #[default]
    Mean = 0,
    /// The table's surface is subtracted: a quadratic in the pixel coordinates
    /// fitted to the crop without what stands on the table
    /// ([`crate::preprocess::table_surface`]), as `--input table` trains
    /// (`weights/train/data.py`).
    TableSurface = 1,
}

impl DepthNorm {
    /// The normalisation a blob records as `byte`, if this build knows it.
    pub const fn from_byte(byte: u8) -> Option<Self> {
        match byte {
            0 => Some(Self::Mean),
            1 => Some(Self::TableSurface),
            _ => None,
        }
    }

    /// The byte a blob records for this normalisation.
    pub const fn byte(self) -> u8 {
        self as u8
    }
}

/// Architecture of a TF-Grasp network, as stored in a weight blob.
///
/// Only the input channels, the embedding width, the PatchExpand layout and
/// the depth normalisation vary; the rest of the family (224x224 input, patch 4, window 7, depths
/// `[2,2,2,2]`, heads `[1,2,4,8]`, MLP ratio 4 with ReLU) is fixed and
/// recorded here so that a blob of another architecture is rejected rather
/// than misread.
#[derive(Clone, Copy, Debug, PartialEq)]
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
    /// Where the PatchExpands put their outputs.
    pub expand_layout: ExpandLayout,
    /// How the depth channel is normalised.
    pub depth_norm: DepthNorm,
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
            expand_layout: ExpandLayout::Reference,
            depth_norm: DepthNorm::Mean,
        }
    }

    /// The same network with PatchExpand layout `layout`.
    pub const fn with_expand_layout(self, layout: ExpandLayout) -> Self {
        Self {
            expand_layout: layout,
            ..self
        }
    }

    /// The same network with depth normalisation `norm`.
    pub const fn with_depth_norm(self, norm: DepthNorm) -> Self {
        Self {
            depth_norm: norm,
            ..self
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
    fn depth_norms_round_trip_their_bytes() {
        for norm in [DepthNorm::Mean, DepthNorm::TableSurface] {
            assert_eq!(DepthNorm::from_byte(norm.byte()), Some(norm));
        }
        assert_eq!(DepthNorm::from_byte(2), None);
    }

    #[test]
    fn expand_layouts_place_sub_tokens() {
        use ExpandLayout::{PixelShuffle, Reference};
        for layout in [Reference, PixelShuffle] {
            assert_eq!(ExpandLayout::from_byte(layout.byte()), Some(layout));
        }
        assert_eq!(ExpandLayout::from_byte(2), None);
        // Reference: token t's outputs are flat tokens s*s*t..s*s*t + s*s - 1.
        assert_eq!(Reference.output_index(5, 3, 7, 2), 23);
        assert_eq!(Reference.output_index(100, 15, 56, 4), 1615);
        // Pixel shuffle: token (1, 2) of a 7x7 grid, sub-token (1, 1) -> (3, 5) of 14x14.
        assert_eq!(PixelShuffle.output_index(9, 3, 7, 2), 3 * 14 + 5);
        // x4: token (2, 3) of 56x56, sub-token (3, 1) -> pixel (11, 13) of 224x224.
        assert_eq!(
            PixelShuffle.output_index(2 * 56 + 3, 13, 56, 4),
            11 * 224 + 13
        );
        // Both are permutations of the output grid.
        for (side, scale) in [(7, 2), (14, 2), (28, 2), (56, 4)] {
            for layout in [Reference, PixelShuffle] {
                let mut seen = std::vec![false; side * side * scale * scale];
                for t in 0..side * side {
                    for q in 0..scale * scale {
                        let o = layout.output_index(t, q, side, scale);
                        assert!(!seen[o], "{layout:?} {side} {scale}: {o} twice");
                        // The x2 expands run in place, last token first: every
                        // output (C/2 wide) starts at or after its input (C wide).
                        assert!(scale == 4 || o >= 2 * t, "{layout:?} {t} {q}");
                        seen[o] = true;
                    }
                }
            }
        }
    }

    #[test]
    fn stage_geometry() {
        let c = ModelConfig::DEPTH_C48;
        assert_eq!(c.stage_dim(3), 384);
        assert_eq!(ModelConfig::stage_side(3), 7);
        assert_eq!(c.head_dim() * HEADS[2], c.stage_dim(2));
    }
}
