//! The fixed memory plan: where every buffer of a frame lives in the caller's arena.
//!
//! The plan is a `const fn` of the configuration and precision, so firmware can
//! size a static arena at compile time:
//!
//! ```
//! use tfgrasp_core::{blob::Precision, plan::MemoryPlan, ModelConfig};
//! const PLAN: MemoryPlan = MemoryPlan::new(&ModelConfig::DEPTH_C24, Precision::Int8);
//! static mut ARENA: [u8; PLAN.arena_bytes()] = [0; PLAN.arena_bytes()];
//! assert!(PLAN.arena_bytes() <= 320 * 1024);
//! ```
//!
//! Buffers whose lifetimes do not overlap share bytes. A frame goes through
//! four phases:
//!
//! 1. **prepare**: the f32 preprocessing plane(s) and the stored network input;
//! 2. **network**: the residual stream `x`, the four skip tensors and the layer
//!    scratch (one attention window, one head's q/k/v, a tile of MLP rows);
//! 3. **heads**: `x` (read token by token), the three output planes and a small
//!    tile scratch; the final x4 expand, its LayerNorm and the heads run fused
//!    per token, so the 224x224xC tensor never exists;
//! 4. **post-processing**: the output planes only (the quality blur is in place).
//!
//! ```text
//! network: | x | x scales | skip0..3 | skip scales | layer scratch |
//! heads:   | x | x scales | quality | angle | width | head scratch |
//! prepare: | input | preprocessing planes |   (input inside x when it fits)
//! ```

use crate::blob::Precision;
use crate::config::{ModelConfig, GRID, IMAGE_SIZE, MAP_PIXELS, MLP_RATIO, STAGES, WINDOW_TOKENS};

/// Alignment of every region (enough for f32 and SIMD loads).
pub const REGION_ALIGN: usize = 16;
/// Rows of the token tiles that the MLP, merge, expand and head kernels process at once.
pub const TILE_ROWS: usize = 8;

/// A byte range of the arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    /// Offset from the (aligned) arena start.
    pub offset: usize,
    /// Length in bytes.
    pub len: usize,
}

impl Region {
    const fn at(offset: usize, len: usize) -> Self {
        Self { offset, len }
    }

    /// First byte after the region.
    pub const fn end(&self) -> usize {
        self.offset + self.len
    }

    const fn then(&self, len: usize) -> Self {
        Self::at(align(self.end()), len)
    }
}

/// Byte sizes of the element types a precision stores.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ElementSizes {
    /// Stored activations (residual stream, skips, input).
    pub activation: usize,
    /// Matrix-kernel inputs (LayerNorm outputs, attention outputs, MLP hidden).
    pub kernel_input: usize,
    /// Quality plane element.
    pub quality: usize,
    /// Angle plane element.
    pub angle: usize,
    /// Width plane element.
    pub width: usize,
    /// Per-token scale of a stored token tensor (int8 only).
    pub token_scale: usize,
}

impl ElementSizes {
    /// The sizes `precision` uses.
    pub const fn of(precision: Precision) -> Self {
        match precision {
            Precision::F32 | Precision::F16 => Self {
                activation: 4,
                kernel_input: 4,
                quality: 4,
                angle: 4,
                width: 4,
                token_scale: 0,
            },
            Precision::Int8 => Self {
                activation: 1,
                kernel_input: 1,
                quality: 2,
                angle: 1,
                width: 1,
                token_scale: 4,
            },
        }
    }
}

/// The layer scratch of the network phase.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerScratch {
    /// One token's f32 row (LayerNorm input, gathered merge row).
    pub row: Region,
    /// The LayerNorm'd tokens of one attention window, kernel input type.
    pub window_in: Region,
    /// The attention output of one window, kernel input type.
    pub window_out: Region,
    /// One head's queries, keys and values for a window, f32.
    pub qkv: Region,
    /// One head's 49x49 attention weights, f32.
    pub scores: Region,
    /// A tile of kernel-input rows.
    pub tile_in: Region,
    /// A tile of f32 kernel-output rows.
    pub tile_out: Region,
}

/// Scratch of the fused final expand and heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeadScratch {
    /// One f32 row of C channels.
    pub row: Region,
    /// A tile of `x` rows in kernel-input type.
    pub tile_in: Region,
    /// A tile of 16C-wide f32 outputs.
    pub tile_out: Region,
}

/// Where every buffer of a frame lives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryPlan {
    /// Element sizes of the precision.
    pub sizes: ElementSizes,
    /// The residual stream; the largest token tensor (56x56xC).
    pub x: Region,
    /// Per-token scales of `x` (int8; empty otherwise).
    pub x_scales: Region,
    /// `skip[0..4]`, the inputs of the encoder stages.
    pub skips: [Region; STAGES],
    /// Per-token scales of the skips (int8; empty otherwise).
    pub skip_scales: [Region; STAGES],
    /// Layer scratch of the network phase.
    pub layer: LayerScratch,
    /// The stored network input, `C_in x 224 x 224` activations.
    pub input: Region,
    /// f32 preprocessing planes (one for depth, three for RGB).
    pub prepare: Region,
    /// Quality output plane.
    pub quality: Region,
    /// Angle output plane.
    pub angle: Region,
    /// Width output plane.
    pub width: Region,
    /// Scratch of the fused heads.
    pub head: HeadScratch,
}

const fn align(x: usize) -> usize {
    x.div_ceil(REGION_ALIGN) * REGION_ALIGN
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

impl MemoryPlan {
    /// The plan for `cfg` at `precision`.
    pub const fn new(cfg: &ModelConfig, precision: Precision) -> Self {
        let s = ElementSizes::of(precision);
        let c = cfg.embed_dim as usize;
        let tokens = GRID * GRID;
        let deepest = cfg.stage_dim(STAGES - 1);
        let widest_hidden = MLP_RATIO * deepest;
        let x = Region::at(0, tokens * c * s.activation);
        let x_scales = x.then(tokens * s.token_scale);
        let skip0 = x_scales.then(tokens * c * s.activation);
        let skip1 = skip0.then(tokens * c / 2 * s.activation);
        let skip2 = skip1.then(tokens * c / 4 * s.activation);
        let skip3 = skip2.then(tokens * c / 8 * s.activation);
        let scales0 = skip3.then(tokens * s.token_scale);
        let scales1 = scales0.then(tokens / 4 * s.token_scale);
        let scales2 = scales1.then(tokens / 16 * s.token_scale);
        let scales3 = scales2.then(tokens / 64 * s.token_scale);
        let row = scales3.then(16 * c * 4);
        let window_in = row.then(WINDOW_TOKENS * deepest * s.kernel_input);
        let window_out = window_in.then(WINDOW_TOKENS * deepest * s.kernel_input);
        let qkv = window_out.then(3 * WINDOW_TOKENS * cfg.head_dim() * 4);
        let scores = qkv.then(WINDOW_TOKENS * WINDOW_TOKENS * 4);
        let tile_in = scores.then(TILE_ROWS * widest_hidden * s.kernel_input);
        let tile_out = tile_in.then(TILE_ROWS * widest_hidden * 4);

        let quality = x_scales.then(MAP_PIXELS * s.quality);
        let angle = quality.then(MAP_PIXELS * s.angle);
        let width = angle.then(MAP_PIXELS * s.width);
        let head_row = width.then(c * 4);
        let head_in = head_row.then(TILE_ROWS * c * s.kernel_input);
        let head_out = head_in.then(TILE_ROWS * 16 * c * 4);

        let input_len = cfg.input_channels() * IMAGE_SIZE * IMAGE_SIZE * s.activation;
        let input = if input_len <= x.len {
            Region::at(0, input_len)
        } else {
            Region::at(align(max(tile_out.end(), head_out.end())), input_len)
        };
        let prepare_planes = if cfg.input_channels() == 1 { 1 } else { 3 };
        let prepare = input.then(prepare_planes * MAP_PIXELS * 4);
        Self {
            sizes: s,
            x,
            x_scales,
            skips: [skip0, skip1, skip2, skip3],
            skip_scales: [scales0, scales1, scales2, scales3],
            layer: LayerScratch {
                row,
                window_in,
                window_out,
                qkv,
                scores,
                tile_in,
                tile_out,
            },
            input,
            prepare,
            quality,
            angle,
            width,
            head: HeadScratch {
                row: head_row,
                tile_in: head_in,
                tile_out: head_out,
            },
        }
    }

    /// Bytes the phases need, from the aligned arena start.
    pub const fn working_bytes(&self) -> usize {
        align(max(
            max(self.network_bytes(), self.head_bytes()),
            max(self.prepare.end(), self.input.end()),
        ))
    }

    /// Bytes an arena must have: [`MemoryPlan::working_bytes`] plus slack to align its start.
    pub const fn arena_bytes(&self) -> usize {
        self.working_bytes() + REGION_ALIGN - 1
    }

    /// Peak of the network phase: residual stream, skips and layer scratch.
    pub const fn network_bytes(&self) -> usize {
        self.layer.tile_out.end()
    }

    /// Peak of the heads phase: residual stream, output planes and head scratch.
    pub const fn head_bytes(&self) -> usize {
        self.head.tile_out.end()
    }

    /// Bytes of the three output planes (all that post-processing uses).
    pub const fn map_bytes(&self) -> usize {
        self.width.end() - self.quality.offset
    }

    /// What each phase of a frame holds, in bytes: `(phase, buffer, bytes)`.
    /// The arena is the largest phase total ([`MemoryPlan::working_bytes`]).
    pub fn breakdown(&self) -> [(&'static str, &'static str, usize); 12] {
        let skips: usize = self.skips.iter().map(|r| r.len).sum();
        let skip_scales: usize = self.skip_scales.iter().map(|r| r.len).sum();
        let l = &self.layer;
        let h = &self.head;
        [
            ("prepare", "network input", self.input.len),
            ("prepare", "f32 preprocessing planes", self.prepare.len),
            (
                "network",
                "residual stream x (+ token scales)",
                self.x.len + self.x_scales.len,
            ),
            (
                "network",
                "skip tensors (+ token scales)",
                skips + skip_scales,
            ),
            (
                "network",
                "attention window (tokens in/out, one head's q/k/v, scores)",
                l.window_in.len + l.window_out.len + l.qkv.len + l.scores.len,
            ),
            (
                "network",
                "token tile (row, tile in/out)",
                l.row.len + l.tile_in.len + l.tile_out.len,
            ),
            ("network", "phase peak", self.network_bytes()),
            (
                "heads",
                "residual stream x (+ token scales)",
                self.x.len + self.x_scales.len,
            ),
            (
                "heads",
                "output planes (quality, angle, width)",
                self.map_bytes(),
            ),
            (
                "heads",
                "head tile (row, tile in/out)",
                h.row.len + h.tile_in.len + h.tile_out.len,
            ),
            ("heads", "phase peak", self.head_bytes()),
            (
                "post-processing",
                "output planes (blurred in place)",
                self.map_bytes(),
            ),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn regions(p: &MemoryPlan) -> [Region; 22] {
        let l = &p.layer;
        [
            p.x,
            p.x_scales,
            p.skips[0],
            p.skips[1],
            p.skips[2],
            p.skips[3],
            p.skip_scales[0],
            p.skip_scales[1],
            p.skip_scales[2],
            p.skip_scales[3],
            l.row,
            l.window_in,
            l.window_out,
            l.qkv,
            l.scores,
            l.tile_in,
            l.tile_out,
            p.quality,
            p.angle,
            p.width,
            p.input,
            p.prepare,
        ]
    }

    fn disjoint(a: Region, b: Region) -> bool {
        a.end() <= b.offset || b.end() <= a.offset
    }

    #[test]
    fn int8_depth_budgets_hold() {
        let c48 = MemoryPlan::new(&ModelConfig::DEPTH_C48, Precision::Int8);
        let c24 = MemoryPlan::new(&ModelConfig::DEPTH_C24, Precision::Int8);
        assert!(c48.working_bytes() <= 640 * 1024, "{}", c48.working_bytes());
        assert!(c24.working_bytes() <= 320 * 1024, "{}", c24.working_bytes());
    }

    #[test]
    fn buffers_live_at_the_same_time_do_not_overlap() {
        for cfg in [
            ModelConfig::DEPTH_C48,
            ModelConfig::DEPTH_C24,
            ModelConfig::RGBD_C24,
        ] {
            for precision in [Precision::F32, Precision::F16, Precision::Int8] {
                let p = MemoryPlan::new(&cfg, precision);
                let r = regions(&p);
                // Network phase: x, skips and layer scratch.
                for i in 0..17 {
                    for j in i + 1..17 {
                        assert!(disjoint(r[i], r[j]), "{i} {j} {precision:?}");
                    }
                }
                // Heads phase: x, planes, head scratch.
                let heads = [
                    p.x,
                    p.x_scales,
                    p.quality,
                    p.angle,
                    p.width,
                    p.head.row,
                    p.head.tile_in,
                    p.head.tile_out,
                ];
                for i in 0..heads.len() {
                    for j in i + 1..heads.len() {
                        assert!(disjoint(heads[i], heads[j]));
                    }
                }
                // Patch embedding: input, skip0 and layer scratch.
                for other in [
                    p.skips[0],
                    p.skip_scales[0],
                    p.layer.row,
                    p.layer.tile_in,
                    p.layer.tile_out,
                ] {
                    assert!(disjoint(p.input, other));
                }
                assert!(disjoint(p.input, p.prepare));
                for region in r {
                    assert_eq!(region.offset % REGION_ALIGN, 0);
                    assert!(region.end() <= p.working_bytes());
                }
            }
        }
    }
}
