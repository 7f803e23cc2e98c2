//! Activation points: the places in the forward pass where a tensor is stored
//! or handed to a matrix kernel.
//!
//! Each point has a fixed index ([`Point::index`]) into an int8 blob's activation
//! scales, and the f32 engine reports every point's values to an [`Observer`]:
//! the parity tests use that to compare with the reference's intermediate
//! tensors, and the calibrator to measure activation ranges.

use core::fmt;

/// Encoder stages with blocks, plus the three decoder steps with blocks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Stage {
    /// Encoder stage 0..4.
    Encoder(u8),
    /// Decoder step 1..=3 (step 0 is only a patch expand).
    Decoder(u8),
}

/// Where inside a Swin block.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BlockSite {
    /// Output of `norm1` (input of `qkv`).
    Norm1,
    /// Attention output, before `proj`.
    Attention,
    /// Residual stream after the attention branch.
    Residual,
    /// Output of `norm2` (input of `fc1`).
    Norm2,
    /// MLP hidden layer after ReLU (input of `fc2`).
    Hidden,
    /// Block output.
    Output,
}

const SITES: usize = 6;
const BLOCKS: usize = crate::config::BLOCKS_PER_STAGE;

/// One activation point of the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Point {
    /// The normalised network input, `(C_in, 224, 224)`. Its blob scale is
    /// the calibration images' range, for reference: the int8 engine stores
    /// each frame's channels at their own range.
    Input,
    /// Patch embedding after its LayerNorm: `skip[0]`.
    PatchEmbed,
    /// Inside or at the output of a Swin block.
    Block {
        /// The stage or decoder step.
        stage: Stage,
        /// Block within it, 0 or 1.
        block: u8,
        /// Where in the block.
        site: BlockSite,
    },
    /// LayerNorm output of encoder stage `0..3`'s patch merging.
    MergeNorm(u8),
    /// Patch merging output of encoder stage `0..3`: `skip[s + 1]`.
    Downsample(u8),
    /// The encoder's final LayerNorm.
    BottleneckNorm,
    /// Patch expand output of decoder step `0..3`.
    Expand(u8),
    /// Skip-concat linear output of decoder step `1..=3`.
    ConcatLinear(u8),
    /// The decoder's final LayerNorm.
    NormUp,
    /// Head output: 0 quality (`pos`), 1 `cos`, 2 `sin`, 3 `width`; one value per pixel.
    Head(u8),
}

/// Number of activation points of every configuration.
pub const POINT_COUNT: usize = 2 + 7 * BLOCKS * SITES + 3 + 3 + 1 + 3 + 3 + 1 + 4;

const BLOCKS_BASE: usize = 2;
const MERGE_BASE: usize = BLOCKS_BASE + 7 * BLOCKS * SITES;
const DOWN_BASE: usize = MERGE_BASE + 3;
const BOTTLENECK: usize = DOWN_BASE + 3;
const EXPAND_BASE: usize = BOTTLENECK + 1;
const CONCAT_BASE: usize = EXPAND_BASE + 3;
const NORM_UP: usize = CONCAT_BASE + 3;
const HEAD_BASE: usize = NORM_UP + 1;

impl Point {
    /// Position of this point's scale in an int8 blob's activation scales.
    pub const fn index(self) -> usize {
        match self {
            Self::Input => 0,
            Self::PatchEmbed => 1,
            Self::Block { stage, block, site } => {
                let stage = match stage {
                    Stage::Encoder(s) => s as usize,
                    Stage::Decoder(step) => 3 + step as usize,
                };
                let site = match site {
                    BlockSite::Norm1 => 0,
                    BlockSite::Attention => 1,
                    BlockSite::Residual => 2,
                    BlockSite::Norm2 => 3,
                    BlockSite::Hidden => 4,
                    BlockSite::Output => 5,
                };
                BLOCKS_BASE + (stage * BLOCKS + block as usize) * SITES + site
            }
            Self::MergeNorm(s) => MERGE_BASE + s as usize,
            Self::Downsample(s) => DOWN_BASE + s as usize,
            Self::BottleneckNorm => BOTTLENECK,
            Self::Expand(i) => EXPAND_BASE + i as usize,
            Self::ConcatLinear(i) => CONCAT_BASE + i as usize - 1,
            Self::NormUp => NORM_UP,
            Self::Head(k) => HEAD_BASE + k as usize,
        }
    }

    /// Every point, in index order.
    pub fn all() -> impl Iterator<Item = Point> {
        let sites = [
            BlockSite::Norm1,
            BlockSite::Attention,
            BlockSite::Residual,
            BlockSite::Norm2,
            BlockSite::Hidden,
            BlockSite::Output,
        ];
        let stages = [
            Stage::Encoder(0),
            Stage::Encoder(1),
            Stage::Encoder(2),
            Stage::Encoder(3),
            Stage::Decoder(1),
            Stage::Decoder(2),
            Stage::Decoder(3),
        ];
        let blocks = stages.into_iter().flat_map(move |stage| {
            (0..BLOCKS as u8).flat_map(move |block| {
                sites
                    .into_iter()
                    .map(move |site| Point::Block { stage, block, site })
            })
        });
        [Point::Input, Point::PatchEmbed]
            .into_iter()
            .chain(blocks)
            .chain((0..3).map(Point::MergeNorm))
            .chain((0..3).map(Point::Downsample))
            .chain([Point::BottleneckNorm])
            .chain((0..3).map(Point::Expand))
            .chain((1..4).map(Point::ConcatLinear))
            .chain([Point::NormUp])
            .chain((0..4).map(Point::Head))
    }

    /// The name of this tensor in the reference's activation files, where it has one.
    pub fn reference_name(self) -> Option<ReferenceName> {
        match self {
            Self::Block {
                site: BlockSite::Output,
                ..
            }
            | Self::Input
            | Self::PatchEmbed
            | Self::Downsample(_)
            | Self::BottleneckNorm
            | Self::Expand(_)
            | Self::ConcatLinear(_)
            | Self::NormUp
            | Self::Head(_) => Some(ReferenceName(self)),
            _ => None,
        }
    }
}

/// Display adapter giving a point's reference tensor name (`enc0.block1`, `dec2.expand`, `pos`, ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReferenceName(Point);

impl fmt::Display for ReferenceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Point::Input => f.write_str("input"),
            Point::PatchEmbed => f.write_str("patch_embed"),
            Point::Block {
                stage: Stage::Encoder(s),
                block,
                ..
            } => write!(f, "enc{s}.block{block}"),
            Point::Block {
                stage: Stage::Decoder(s),
                block,
                ..
            } => write!(f, "dec{s}.block{block}"),
            Point::Downsample(s) => write!(f, "enc{s}.downsample"),
            Point::BottleneckNorm => f.write_str("bottleneck_norm"),
            Point::Expand(i) => write!(f, "dec{i}.expand"),
            Point::ConcatLinear(i) => write!(f, "dec{i}.concat_linear"),
            Point::NormUp => f.write_str("norm_up"),
            Point::Head(k) => f.write_str(["pos", "cos", "sin", "width"][k as usize & 3]),
            Point::MergeNorm(s) => write!(f, "enc{s}.merge_norm"),
        }
    }
}

/// Milestones of a forward pass, reported to [`Observer::stage_done`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Phase {
    /// Patch embedding done.
    PatchEmbed,
    /// Encoder stage done (blocks and merge).
    Encoder(u8),
    /// Bottleneck LayerNorm done.
    Bottleneck,
    /// Decoder step done (concat, blocks, expand; `norm_up` after step 3).
    Decoder(u8),
    /// Final expand and heads done: the output planes are written.
    Heads,
}

/// Receives activations as the engine computes them.
///
/// `index` is the token (or, for [`Point::Head`] and [`Point::Input`], the
/// flat element) at which `values` start in the reference's row-major layout:
/// token tensors are `(L, C)`, so `values` is one token's channels.
///
/// The forward pass takes it as `&mut dyn Observer`, so it is compiled once per
/// precision whatever the observer.
pub trait Observer {
    /// Whether [`Observer::observe`] does anything; the engine asks once per
    /// pass and then skips the calls, and the work done only to report
    /// values, when it does not.
    fn observes_values(&self) -> bool {
        true
    }

    /// Called once per token (or contiguous run) of every activation point.
    fn observe(&mut self, point: Point, index: usize, values: &[f32]) {
        let _ = (point, index, values);
    }

    /// Called when a phase of the forward pass is complete (for timing).
    fn stage_done(&mut self, phase: Phase) {
        let _ = phase;
    }
}

/// The observer that ignores everything.
impl Observer for () {
    fn observes_values(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_are_dense_and_in_order() {
        let mut n = 0;
        for (i, p) in Point::all().enumerate() {
            assert_eq!(p.index(), i, "{p:?}");
            n += 1;
        }
        assert_eq!(n, POINT_COUNT);
    }
}
