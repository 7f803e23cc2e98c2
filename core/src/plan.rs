//! The fixed memory plan: where every buffer of a frame lives in the caller's arena.
//!
//! The plan is a `const fn` of the configuration and precision, so firmware can
//! size a static arena at compile time:
//!
//! ```
//! use tfgrasp_core::{blob::Precision, plan::MemoryPlan, ModelConfig};
//! const PLAN: MemoryPlan = MemoryPlan::new(&ModelConfig::DEPTH_C24, Precision::Int8);
//! static mut ARENA: [u8; PLAN.arena_bytes()] = [0; PLAN.arena_bytes()];
//! assert!(PLAN.arena_bytes() <= 256 * 1024);
//! ```
//!
//! Buffers whose lifetimes do not overlap share bytes. A frame goes through
//! four phases:
//!
//! 1. **prepare**: the f32 preprocessing plane(s) and the stored network input;
//! 2. **network**: the residual stream `x`, the four skip tensors and the layer
//!    scratch (one attention window, one head's q/k/v, a tile of MLP rows),
//!    one scratch per stage;
//! 3. **heads**: `x` (read token by token), the three output planes and a small
//!    tile scratch; the final x4 expand, its LayerNorm and the heads run fused
//!    per token, so the 224x224xC tensor never exists;
//! 4. **post-processing**: the output planes only (the quality blur is in place).
//!
//! Regions are placed first fit, each clear of the regions alive with it:
//!
//! - `x` starts inside the width plane: the heads read `x` in token order and
//!   write the planes in token (or token-row) order, each token's 16 pixels
//!   taking fewer width-plane bytes than the token's row of `x`, so a width
//!   pixel is written only where `x` was already read ([`MemoryPlan::new`]
//!   keeps one token row of pixels as margin);
//! - skip 1 (and 2, 3 where they fit) lie beside `skip0`, outside `x`;
//! - stage 0's scratch is clear of `x`, `skip0` and `skip1` (patch merging
//!   writes `skip1` while it runs) but shares bytes with skips 2 and 3, which
//!   are not alive in stage 0;
//! - the scratch of stages 1-3 lies in the part of `x` that the smaller
//!   residual stream of those stages leaves unused ([`MemoryPlan::x_at`]).
//!
//! ```text
//! heads:   | quality | angle | width |          (x overlaps width's tail)
//!                                | x | x scales | head tile |
//! network: | skip0 | skip1 | skip2 | x (stage 1-3 scratch in its unused part) | skip3 |
//!                          | stage 0 scratch (over skip2, skip3)             |
//! prepare: | f32 preprocessing planes | input |
//! ```

use crate::blob::Precision;
use crate::config::{
    ModelConfig, GRID, IMAGE_SIZE, MAP_PIXELS, MLP_RATIO, PATCH_SIZE, STAGES, WINDOW_TOKENS,
};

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

    /// Whether the two regions share a byte (empty regions share none).
    pub const fn overlaps(&self, other: &Region) -> bool {
        self.len > 0 && other.len > 0 && self.offset < other.end() && other.offset < self.end()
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

/// The layer scratch of the network phase (one per stage, sized for its width).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerScratch {
    /// One token's f32 row (attention output rebuilt for observers, bottleneck LayerNorm).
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
    /// A tile of f32 kernel-output rows (also a window's keys before they are transposed).
    pub tile_out: Region,
}

impl LayerScratch {
    /// The seven regions, in field order.
    pub const fn regions(&self) -> [Region; 7] {
        [
            self.row,
            self.window_in,
            self.window_out,
            self.qkv,
            self.scores,
            self.tile_in,
            self.tile_out,
        ]
    }

    /// Bytes of the seven regions.
    pub const fn bytes(&self) -> usize {
        let r = self.regions();
        let mut total = 0;
        let mut i = 0;
        while i < r.len() {
            total += r[i].len;
            i += 1;
        }
        total
    }
}

/// Scratch of the fused final expand and heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeadScratch {
    /// A group's f32 expand outputs, then its kernel-input rows.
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
    /// Layer scratch of the network phase, per stage (stage 0's also serves
    /// the patch embedding).
    pub layers: [LayerScratch; STAGES],
    /// The stored network input, `C_in x 224 x 224` activations.
    pub input: Region,
    /// f32 preprocessing planes (one for depth, three for RGB).
    pub prepare: Region,
    /// Quality output plane.
    pub quality: Region,
    /// Angle output plane.
    pub angle: Region,
    /// Width output plane (its tail may lie inside `x`, see the module docs).
    pub width: Region,
    /// Scratch of the fused heads.
    pub head: HeadScratch,
    /// Embedding width (the residual stream of stage `s` has `embed_dim << s` channels).
    embed_dim: usize,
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

/// Most regions a placement has to stay clear of.
const MAX_TAKEN: usize = 24;

/// The regions a placement must stay clear of (those alive with it).
#[derive(Clone, Copy)]
struct Taken {
    list: [Region; MAX_TAKEN],
    len: usize,
}

impl Taken {
    const NONE: Self = Self {
        list: [Region::at(0, 0); MAX_TAKEN],
        len: 0,
    };

    const fn with(mut self, r: Region) -> Self {
        self.list[self.len] = r;
        self.len += 1;
        self
    }

    const fn clear(&self, r: Region) -> bool {
        let mut i = 0;
        while i < self.len {
            if r.overlaps(&self.list[i]) {
                return false;
            }
            i += 1;
        }
        true
    }

    /// `len` bytes at the lowest aligned offset (0 or the end of a taken
    /// region) where they are clear of every taken region.
    const fn place(&self, len: usize) -> Region {
        if len == 0 {
            return Region::at(0, 0);
        }
        let mut best = usize::MAX;
        let mut i = 0;
        while i <= self.len {
            let offset = if i == 0 {
                0
            } else {
                align(self.list[i - 1].end())
            };
            if offset < best && self.clear(Region::at(offset, len)) {
                best = offset;
            }
            i += 1;
        }
        Region::at(best, len)
    }
}

/// Places stage `s`'s layer scratch clear of `taken`, largest region first;
/// the two tiles (used by the patch embedding at stage 0) also clear of `tiles_clear_of`.
const fn layer_scratch(
    cfg: &ModelConfig,
    s: usize,
    sizes: &ElementSizes,
    taken: Taken,
    tiles_clear_of: Region,
) -> LayerScratch {
    let d = cfg.stage_dim(s);
    let hd = cfg.head_dim();
    let ki = sizes.kernel_input;
    let patch_k = cfg.input_channels() * PATCH_SIZE * PATCH_SIZE;
    let lens = [
        d * 4,
        WINDOW_TOKENS * d * ki,
        WINDOW_TOKENS * d * ki,
        3 * WINDOW_TOKENS * hd * 4,
        WINDOW_TOKENS * WINDOW_TOKENS * 4,
        TILE_ROWS * max(MLP_RATIO * d, patch_k) * ki,
        max(TILE_ROWS * MLP_RATIO * d * 4, WINDOW_TOKENS * hd * 4),
    ];
    // Indices by decreasing length (selection sort; ties in field order).
    let mut order = [0, 1, 2, 3, 4, 5, 6];
    let mut i = 0;
    while i < order.len() {
        let mut j = i + 1;
        while j < order.len() {
            if lens[order[j]] > lens[order[i]] {
                let t = order[i];
                order[i] = order[j];
                order[j] = t;
            }
            j += 1;
        }
        i += 1;
    }
    let mut placed = [Region::at(0, 0); 7];
    let mut taken = taken;
    let mut i = 0;
    while i < order.len() {
        let k = order[i];
        let avoid = if k >= 5 {
            taken.with(tiles_clear_of)
        } else {
            taken
        };
        placed[k] = avoid.place(lens[k]);
        taken = taken.with(placed[k]);
        i += 1;
    }
    LayerScratch {
        row: placed[0],
        window_in: placed[1],
        window_out: placed[2],
        qkv: placed[3],
        scores: placed[4],
        tile_in: placed[5],
        tile_out: placed[6],
    }
}

impl MemoryPlan {
    /// The plan for `cfg` at `precision`.
    pub const fn new(cfg: &ModelConfig, precision: Precision) -> Self {
        let s = ElementSizes::of(precision);
        let c = cfg.embed_dim as usize;
        let tokens = GRID * GRID;

        // Heads phase. The heads write a token's 16 pixels (at most one token
        // row of pixels ahead, 16 * GRID, in a row-major plane) after reading
        // it; where a token's width pixels take no more bytes than its row
        // of `x`, `x` can start that margin past the width plane's start.
        let quality = Region::at(0, MAP_PIXELS * s.quality);
        let angle = quality.then(MAP_PIXELS * s.angle);
        let width = angle.then(MAP_PIXELS * s.width);
        let x_offset = if 16 * s.width <= c * s.activation {
            align(width.offset + 16 * GRID * s.width)
        } else {
            align(width.end())
        };
        let x = Region::at(x_offset, tokens * c * s.activation);
        let x_scales = x.then(tokens * s.token_scale);
        let head_tile = Taken::NONE
            .with(quality)
            .with(angle)
            .with(width)
            .with(x)
            .with(x_scales)
            .place(TILE_ROWS * 16 * c * 4);

        // Network phase: the skips stay clear of `x` and of each other.
        let mut skips = [Region::at(0, 0); STAGES];
        let mut skip_scales = [Region::at(0, 0); STAGES];
        let mut taken = Taken::NONE.with(x).with(x_scales);
        let mut i = 0;
        while i < STAGES {
            let side = ModelConfig::stage_side(i);
            skips[i] = taken.place(side * side * cfg.stage_dim(i) * s.activation);
            taken = taken.with(skips[i]);
            skip_scales[i] = taken.place(side * side * s.token_scale);
            taken = taken.with(skip_scales[i]);
            i += 1;
        }

        // Prepare phase: the planes, then the input clear of them and of
        // `skip0`, which the patch embedding writes while it reads the input.
        let prepare_planes = if cfg.input_channels() == 1 { 1 } else { 3 };
        let prepare = Region::at(0, prepare_planes * MAP_PIXELS * 4);
        let input = Taken::NONE
            .with(prepare)
            .with(skips[0])
            .with(skip_scales[0])
            .place(cfg.input_channels() * IMAGE_SIZE * IMAGE_SIZE * s.activation);

        // Layer scratch: stage 0 beside the whole `x`, skip0 and skip1;
        // stage s >= 1 beside `x` at stage s's size and skips 0..=s+1.
        let stage0 = Taken::NONE
            .with(x)
            .with(x_scales)
            .with(skips[0])
            .with(skip_scales[0])
            .with(skips[1])
            .with(skip_scales[1]);
        let mut layers = [layer_scratch(cfg, 0, &s, stage0, input); STAGES];
        let mut st = 1;
        while st < STAGES {
            let (xa, xs) = Self::live_x(x, x_scales, c, &s, st);
            let mut taken = Taken::NONE.with(xa).with(xs);
            let mut k = 0;
            while k <= st + 1 && k < STAGES {
                taken = taken.with(skips[k]).with(skip_scales[k]);
                k += 1;
            }
            layers[st] = layer_scratch(cfg, st, &s, taken, Region::at(0, 0));
            st += 1;
        }
        Self {
            sizes: s,
            x,
            x_scales,
            skips,
            skip_scales,
            layers,
            input,
            prepare,
            quality,
            angle,
            width,
            head: HeadScratch {
                tile_out: head_tile,
            },
            embed_dim: c,
        }
    }

    const fn live_x(
        x: Region,
        x_scales: Region,
        c: usize,
        s: &ElementSizes,
        stage: usize,
    ) -> (Region, Region) {
        let side = ModelConfig::stage_side(stage);
        let tokens = side * side;
        (
            Region::at(x.offset, tokens * (c << stage) * s.activation),
            Region::at(x_scales.offset, tokens * s.token_scale),
        )
    }

    /// The part of `x` and of its scales that the residual stream of stage
    /// `stage` occupies (its prefix); stage `stage`'s scratch may use the rest.
    pub const fn x_at(&self, stage: usize) -> (Region, Region) {
        Self::live_x(self.x, self.x_scales, self.embed_dim, &self.sizes, stage)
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

    /// Extent of the network phase: residual stream, skips and every stage's layer scratch.
    pub const fn network_bytes(&self) -> usize {
        let mut end = max(self.x.end(), self.x_scales.end());
        let mut i = 0;
        while i < STAGES {
            end = max(end, max(self.skips[i].end(), self.skip_scales[i].end()));
            let r = self.layers[i].regions();
            let mut j = 0;
            while j < r.len() {
                end = max(end, r[j].end());
                j += 1;
            }
            i += 1;
        }
        end
    }

    /// Extent of the heads phase: residual stream, output planes and head scratch.
    pub const fn head_bytes(&self) -> usize {
        max(
            max(self.x_scales.end(), self.width.end()),
            self.head.tile_out.end(),
        )
    }

    /// Bytes of the three output planes (all that post-processing uses).
    pub const fn map_bytes(&self) -> usize {
        self.width.end() - self.quality.offset
    }

    /// Bytes the width plane and `x` share in the heads phase.
    pub const fn heads_overlap_bytes(&self) -> usize {
        if self.x.offset < self.width.end() {
            self.width.end() - self.x.offset
        } else {
            0
        }
    }

    /// What each phase of a frame holds, in bytes: `(phase, buffer, bytes)`.
    /// The arena is the largest phase extent ([`MemoryPlan::working_bytes`]);
    /// regions of one phase may share bytes where their lifetimes allow (see
    /// the module docs), so a phase's entries can add up to more than its extent.
    pub fn breakdown(&self) -> [(&'static str, &'static str, usize); 14] {
        let skips: usize = self.skips.iter().map(|r| r.len).sum();
        let skip_scales: usize = self.skip_scales.iter().map(|r| r.len).sum();
        let (x1, xs1) = self.x_at(1);
        [
            ("prepare", "network input", self.input.len),
            ("prepare", "f32 preprocessing planes", self.prepare.len),
            (
                "prepare",
                "phase extent",
                self.input.end().max(self.prepare.end()),
            ),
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
                "stage 0 layer scratch (over skips 2-3, dead then)",
                self.layers[0].bytes(),
            ),
            (
                "network",
                "stage 1 residual stream (its scratch in the rest of x)",
                x1.len + xs1.len,
            ),
            (
                "network",
                "stage 3 layer scratch (in the rest of x)",
                self.layers[STAGES - 1].bytes(),
            ),
            ("network", "phase extent", self.network_bytes()),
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
                "width plane bytes inside x (written after read)",
                self.heads_overlap_bytes(),
            ),
            ("heads", "head tile", self.head.tile_out.len),
            ("heads", "phase extent", self.head_bytes()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::format;

    fn all_clear(regions: &[Region], what: &str) {
        for (i, a) in regions.iter().enumerate() {
            for (j, b) in regions.iter().enumerate().skip(i + 1) {
                assert!(!a.overlaps(b), "{what}: {i} {a:?} and {j} {b:?} overlap");
            }
        }
    }

    fn plans() -> impl Iterator<Item = (ModelConfig, Precision, MemoryPlan)> {
        [
            ModelConfig::DEPTH_C48,
            ModelConfig::DEPTH_C24,
            ModelConfig::RGBD_C24,
            ModelConfig::RGBD_C48,
            ModelConfig::new(1, 8),
        ]
        .into_iter()
        .flat_map(|cfg| {
            [Precision::F32, Precision::F16, Precision::Int8]
                .into_iter()
                .map(move |p| (cfg, p, MemoryPlan::new(&cfg, p)))
        })
    }

    #[test]
    fn int8_depth_budgets_hold() {
        let c48 = MemoryPlan::new(&ModelConfig::DEPTH_C48, Precision::Int8);
        let c24 = MemoryPlan::new(&ModelConfig::DEPTH_C24, Precision::Int8);
        assert!(c48.working_bytes() <= 640 * 1024, "{}", c48.working_bytes());
        assert!(c24.working_bytes() <= 256 * 1024, "{}", c24.working_bytes());
        assert!(c24.arena_bytes() <= 256 * 1024, "{}", c24.arena_bytes());
    }

    /// Every set of buffers that the forward pass uses at the same time.
    #[test]
    fn buffers_live_at_the_same_time_do_not_overlap() {
        for (cfg, precision, p) in plans() {
            let what = format!("{cfg:?} {precision:?}");
            let skips = |upto: usize| {
                (0..=upto.min(STAGES - 1))
                    .flat_map(|k| [p.skips[k], p.skip_scales[k]])
                    .collect::<std::vec::Vec<_>>()
            };
            // Prepare, and the patch embedding.
            all_clear(&[p.input, p.prepare], &what);
            all_clear(
                &[
                    p.input,
                    p.skips[0],
                    p.skip_scales[0],
                    p.layers[0].tile_in,
                    p.layers[0].tile_out,
                ],
                &what,
            );
            // Encoder stage s (blocks, then merging into skip s+1) and decoder
            // stage s (concat with skip s, blocks; the expand into stage s
            // from s+1 uses stage s's scratch): x at stage s's size, the skips
            // alive then, stage s's scratch.
            for s in 0..STAGES {
                let (xa, xs) = p.x_at(s);
                let mut live = std::vec![xa, xs];
                live.extend(skips(s + 1));
                live.extend(p.layers[s].regions());
                all_clear(&live, &format!("{what} stage {s}"));
                assert!(xa.len <= p.x.len && xs.len <= p.x_scales.len);
            }
            // All skips are alive together at the bottleneck.
            let mut live = std::vec![p.x, p.x_scales];
            live.extend(skips(STAGES - 1));
            all_clear(&live, &what);
            // Heads: x, the quality and angle planes, the head tile; the
            // width plane as below.
            all_clear(
                &[p.x, p.x_scales, p.quality, p.angle, p.head.tile_out],
                &what,
            );
            all_clear(&[p.width, p.x_scales, p.head.tile_out], &what);
            // The width pixels of tokens before t (plus one token row) lie
            // before the part of x still to be read, for every t (both sides
            // are linear in t, so the two ends suffice).
            let c = cfg.embed_dim as usize;
            if p.width.overlaps(&p.x) {
                for t in [0, GRID * GRID] {
                    let written = p.width.offset + 16 * (t + GRID) * p.sizes.width;
                    let unread = p.x.offset + t * c * p.sizes.activation;
                    assert!(written.min(p.width.end()) <= unread, "{what}: t {t}");
                }
            }
            // Post-processing.
            all_clear(&[p.quality, p.angle, p.width], &what);
            let mut every = std::vec![
                p.x,
                p.x_scales,
                p.input,
                p.prepare,
                p.quality,
                p.angle,
                p.width,
                p.head.tile_out
            ];
            every.extend(skips(STAGES - 1));
            for l in &p.layers {
                every.extend(l.regions());
            }
            for region in every {
                assert_eq!(region.offset % REGION_ALIGN, 0, "{what}");
                assert!(region.end() <= p.working_bytes(), "{what}");
            }
        }
    }
}
