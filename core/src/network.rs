//! The network's weights as zero-copy views into a blob, laid out as the
//! reference's module tree, and the canonical order in which a blob stores them.
//!
//! [`Network::load`] is the one place that defines that order: it asks a
//! [`TensorSource`] for each tensor in turn. Reading a blob and listing what a
//! blob must contain ([`tensor_specs`], used by the writer on the host) run the
//! same code with different sources, so they cannot drift apart.

use core::fmt;

use crate::blob::{BlobError, DType, EntryError, Precision, TensorReader, PAIRS_MAX_COLS};
use crate::config::{ModelConfig, BLOCKS_PER_STAGE, HEADS, MLP_RATIO, PATCH_SIZE, STAGES, WINDOW};
use crate::kernels::{Kernels, Panels};
use crate::points::Stage;

/// Element type of stored weight matrices.
pub trait WeightElem: bytemuck::Pod + Default + Copy + 'static {
    /// The blob's element type for these weights.
    const DTYPE: DType;
    /// False for NaN and infinities.
    fn is_finite(self) -> bool;
}

impl WeightElem for f32 {
    const DTYPE: DType = DType::F32;
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
}

impl WeightElem for half::f16 {
    const DTYPE: DType = DType::F16;
    fn is_finite(self) -> bool {
        half::f16::is_finite(self)
    }
}

impl WeightElem for i8 {
    const DTYPE: DType = DType::I8;
    fn is_finite(self) -> bool {
        true
    }
}

/// A row-major weight matrix `[rows, cols]`, reduction dimension contiguous,
/// as PyTorch's `Linear.weight` (`out_features x in_features`).
///
/// `stride` is the distance between rows (equal to `cols` unless this is a
/// column block of a wider matrix). For int8, `scales[r]` dequantises row `r`,
/// and `pairs` says whether the bytes hold the values themselves or
/// [`DType::I8Pairs`] (a column block of a paired matrix starts at an even
/// column).
#[derive(Clone, Copy, Debug, Default)]
pub struct Matrix<'a, W> {
    /// Output features.
    pub rows: usize,
    /// Input features (the reduction length).
    pub cols: usize,
    /// Elements between the starts of consecutive rows.
    pub stride: usize,
    /// Elements; row `r` is `data[r * stride..][..cols]`.
    pub data: &'a [W],
    /// Per-row dequantisation scales (int8), otherwise empty.
    pub scales: &'a [f32],
    /// These rows packed for the int8 product of a kernel set that takes
    /// packed panels (made from this matrix by [`Kernels::packs_i8`]), if they
    /// have been; `None` otherwise.
    pub panels: Option<Panels<'a>>,
    /// The int8 bytes are [`DType::I8Pairs`] (false for float matrices).
    pub pairs: bool,
}

impl<'a, W> Matrix<'a, W> {
    /// Rows `lo..hi` (for example one head's slice of `qkv`).
    pub fn row_block(&self, lo: usize, hi: usize) -> Self {
        let data = self.data.get(lo * self.stride..).unwrap_or(&[]);
        Self {
            rows: hi.saturating_sub(lo),
            cols: self.cols,
            stride: self.stride,
            data,
            scales: self.scales.get(lo..hi).unwrap_or(&[]),
            panels: self.panels.and_then(|p| p.row_block(lo, hi)),
            pairs: self.pairs,
        }
    }

    /// Columns `lo..hi` (for example the skip half of a concat linear).
    pub fn column_block(&self, lo: usize, hi: usize) -> Self {
        Self {
            rows: self.rows,
            cols: hi.saturating_sub(lo),
            stride: self.stride,
            data: self.data.get(lo..).unwrap_or(&[]),
            scales: self.scales,
            panels: self.panels.and_then(|p| p.column_block(lo)),
            pairs: self.pairs,
        }
    }

    /// Row `r`'s `cols` elements.
    #[inline(always)]
    pub fn row(&self, r: usize) -> &'a [W] {
        &self.data[r * self.stride..r * self.stride + self.cols]
    }
}

/// A linear layer: weight matrix and (possibly empty) bias.
#[derive(Clone, Copy, Debug, Default)]
pub struct Linear<'a, W> {
    /// `[out, in]`.
    pub weight: Matrix<'a, W>,
    /// `[out]`, or empty for bias-free layers.
    pub bias: &'a [f32],
}

/// LayerNorm gain and bias.
#[derive(Clone, Copy, Debug, Default)]
pub struct Norm<'a> {
    /// Gain (`weight` in PyTorch).
    pub gain: &'a [f32],
    /// Bias.
    pub bias: &'a [f32],
}

/// One Swin block (`blocks.{j}` of a stage).
#[derive(Clone, Copy, Debug, Default)]
pub struct Block<'a, W> {
    /// Pre-attention LayerNorm.
    pub norm1: Norm<'a>,
    /// `[3C, C]` query, key, value projection.
    pub qkv: Linear<'a, W>,
    /// Relative position bias table, `[(2*7-1)^2, heads]` row-major.
    pub relative_bias: &'a [f32],
    /// `[C, C]` output projection.
    pub proj: Linear<'a, W>,
    /// Pre-MLP LayerNorm.
    pub norm2: Norm<'a>,
    /// `[4C, C]`.
    pub fc1: Linear<'a, W>,
    /// `[C, 4C]`.
    pub fc2: Linear<'a, W>,
}

/// Patch merging: LayerNorm over the gathered 4C, then `[2C, 4C]` without bias.
#[derive(Clone, Copy, Debug, Default)]
pub struct Merge<'a, W> {
    /// LayerNorm over 4C.
    pub norm: Norm<'a>,
    /// `[2C, 4C]`.
    pub reduction: Matrix<'a, W>,
}

/// Patch expand: `[k*C, C]` without bias, then LayerNorm over the per-pixel width.
#[derive(Clone, Copy, Debug, Default)]
pub struct Expand<'a, W> {
    /// `[2C, C]` for the decoder's expands, `[16C, C]` for the final one.
    pub expand: Matrix<'a, W>,
    /// LayerNorm over `C/2` (decoder) or `C` (final).
    pub norm: Norm<'a>,
}

/// All weights of a TF-Grasp network.
#[derive(Clone, Copy, Debug, Default)]
pub struct Network<'a, W> {
    /// The 4x4 stride-4 patch convolution as `[C, C_in*16]`, (channel, row, col) order.
    pub patch_embed: Linear<'a, W>,
    /// LayerNorm after the patch convolution.
    pub patch_norm: Norm<'a>,
    /// Encoder stages' blocks.
    pub encoder: [[Block<'a, W>; BLOCKS_PER_STAGE]; STAGES],
    /// Patch merging after encoder stages 0..3.
    pub merges: [Merge<'a, W>; STAGES - 1],
    /// The encoder's final LayerNorm.
    pub norm: Norm<'a>,
    /// Patch expands of decoder steps 0..3.
    pub expands: [Expand<'a, W>; STAGES - 1],
    /// Skip-concat linears of decoder steps 1..=3, `[C, 2C]`.
    pub concats: [Linear<'a, W>; STAGES - 1],
    /// Decoder steps 1..=3's blocks.
    pub decoder: [[Block<'a, W>; BLOCKS_PER_STAGE]; STAGES - 1],
    /// The decoder's final LayerNorm.
    pub norm_up: Norm<'a>,
    /// The final x4 patch expand.
    pub up: Expand<'a, W>,
    /// The four 1x1 head convolutions stacked `[4, C]`: quality, cos, sin, width.
    pub heads: &'a [f32],
}

impl<'a, W> Network<'a, W> {
    /// Every weight matrix, with the rows of the blocks the forward pass takes
    /// it in (one head's rows of `qkv`, one pixel's rows of the final expand;
    /// otherwise all its rows).
    fn matrices_mut(&mut self, cfg: &ModelConfig, mut each: impl FnMut(&mut Matrix<'a, W>, usize)) {
        let mut whole = |m: &mut Matrix<'a, W>| each(m, m.rows);
        whole(&mut self.patch_embed.weight);
        for blk in self
            .encoder
            .iter_mut()
            .chain(self.decoder.iter_mut())
            .flatten()
        {
            whole(&mut blk.proj.weight);
            whole(&mut blk.fc1.weight);
            whole(&mut blk.fc2.weight);
        }
        self.merges.iter_mut().for_each(|m| whole(&mut m.reduction));
        self.expands.iter_mut().for_each(|e| whole(&mut e.expand));
        self.concats.iter_mut().for_each(|c| whole(&mut c.weight));
        for blk in self
            .encoder
            .iter_mut()
            .chain(self.decoder.iter_mut())
            .flatten()
        {
            each(&mut blk.qkv.weight, cfg.head_dim());
        }
        each(&mut self.up.expand, cfg.embed_dim as usize);
    }
}

impl<'a> Network<'a, i8> {
    /// [`PanelGroup`](crate::kernels::PanelGroup)s that [`Network::pack`] fills for `kernels`.
    pub(crate) fn packed_groups(&self, cfg: &ModelConfig, kernels: &Kernels) -> usize {
        let mut total = 0;
        if kernels.packs_i8.is_some() {
            let mut net = *self;
            net.matrices_mut(cfg, |m, block| {
                total += Panels::groups_for(m.rows, m.cols, block)
            });
        }
        total
    }

    /// Packs every matrix for `kernels` into `store` (at least
    /// [`Network::packed_groups`] long) and attaches the panels; a matrix that
    /// the kernel cannot pack, or that `store` has no room left for, keeps its
    /// rows as they are.
    pub(crate) fn pack(
        &mut self,
        cfg: &ModelConfig,
        kernels: &Kernels,
        mut store: &'a mut [crate::kernels::PanelGroup],
    ) {
        let Some(pack) = kernels.packs_i8 else {
            return;
        };
        self.matrices_mut(cfg, |m, block| {
            let len = Panels::groups_for(m.rows, m.cols, block);
            if store.len() < len {
                return;
            }
            let (mine, rest) = core::mem::take(&mut store).split_at_mut(len);
            store = rest;
            if let Some(panels) = pack(m, block, mine) {
                *m = m.with_panels(panels);
            }
        });
    }
}

/// A module of the reference network, named as in its `state_dict`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Module {
    /// `patch_embed.proj`.
    PatchEmbed,
    /// `patch_embed.norm`.
    PatchNorm,
    /// A part of a Swin block.
    Block {
        /// Stage or decoder step.
        stage: Stage,
        /// Block index.
        block: u8,
        /// Which part.
        part: BlockPart,
    },
    /// `layers.{s}.downsample.norm`.
    MergeNorm(u8),
    /// `layers.{s}.downsample.reduction`.
    MergeReduction(u8),
    /// `norm`.
    Norm,
    /// `layers_up.0.expand` or `layers_up.{i}.upsample.expand`.
    Expand(u8),
    /// `layers_up.0.norm` or `layers_up.{i}.upsample.norm`.
    ExpandNorm(u8),
    /// `concat_back_dim.{i}`.
    Concat(u8),
    /// `norm_up`.
    NormUp,
    /// `up.expand`.
    Up,
    /// `up.norm`.
    UpNorm,
    /// `pos_output`, `cos_output`, `sin_output`, `width_output`, stacked.
    Heads,
}

/// A part of a Swin block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BlockPart {
    /// `norm1`.
    Norm1,
    /// `attn.qkv`.
    Qkv,
    /// `attn.relative_position_bias_table`.
    RelativeBias,
    /// `attn.proj`.
    Proj,
    /// `norm2`.
    Norm2,
    /// `mlp.fc1`.
    Fc1,
    /// `mlp.fc2`.
    Fc2,
}

/// Which tensor of a module.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Param {
    /// `weight` (LayerNorm gain, Linear/conv weight, or the bias table).
    Weight,
    /// `bias`.
    Bias,
    /// Per-row int8 dequantisation scales of `weight` (not in a state dict).
    Scales,
}

/// A tensor's identity; displays as the reference's state-dict key.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TensorName {
    /// The module.
    pub module: Module,
    /// The tensor within it.
    pub param: Param,
}

impl fmt::Display for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.module {
            Module::PatchEmbed => f.write_str("patch_embed.proj")?,
            Module::PatchNorm => f.write_str("patch_embed.norm")?,
            Module::Block { stage, block, part } => {
                match stage {
                    Stage::Encoder(s) => write!(f, "layers.{s}.blocks.{block}.")?,
                    Stage::Decoder(s) => write!(f, "layers_up.{s}.blocks.{block}.")?,
                }
                let part = match part {
                    BlockPart::Norm1 => "norm1",
                    BlockPart::Qkv => "attn.qkv",
                    BlockPart::RelativeBias => {
                        return f.write_str("attn.relative_position_bias_table")
                    }
                    BlockPart::Proj => "attn.proj",
                    BlockPart::Norm2 => "norm2",
                    BlockPart::Fc1 => "mlp.fc1",
                    BlockPart::Fc2 => "mlp.fc2",
                };
                f.write_str(part)?
            }
            Module::MergeNorm(s) => write!(f, "layers.{s}.downsample.norm")?,
            Module::MergeReduction(s) => write!(f, "layers.{s}.downsample.reduction")?,
            Module::Norm => f.write_str("norm")?,
            Module::Expand(0) => f.write_str("layers_up.0.expand")?,
            Module::Expand(i) => write!(f, "layers_up.{i}.upsample.expand")?,
            Module::ExpandNorm(0) => f.write_str("layers_up.0.norm")?,
            Module::ExpandNorm(i) => write!(f, "layers_up.{i}.upsample.norm")?,
            Module::Concat(i) => write!(f, "concat_back_dim.{i}")?,
            Module::NormUp => f.write_str("norm_up")?,
            Module::Up => f.write_str("up.expand")?,
            Module::UpNorm => f.write_str("up.norm")?,
            Module::Heads => f.write_str("{pos,cos,sin,width}_output")?,
        }
        f.write_str(match self.param {
            Param::Weight => ".weight",
            Param::Bias => ".bias",
            Param::Scales => ".weight_scales",
        })
    }
}

/// What a blob stores at one position of its tensor table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// The tensor.
    pub name: TensorName,
    /// `[rows, cols]`; vectors are `[n, 1]`.
    pub shape: [usize; 2],
    /// Element type.
    pub dtype: DType,
}

/// Supplies tensors to [`Network::load`] in canonical order.
pub trait TensorSource<'a, W> {
    /// A `[rows, cols]` weight matrix (and its scales for int8).
    fn matrix(
        &mut self,
        module: Module,
        rows: usize,
        cols: usize,
    ) -> Result<Matrix<'a, W>, BlobError>;
    /// An f32 vector of `len` elements.
    fn vector(&mut self, name: TensorName, len: usize) -> Result<&'a [f32], BlobError>;
}

impl<'a, W: WeightElem> Network<'a, W> {
    /// Builds the network by reading every tensor from `src` in canonical order.
    pub fn load(cfg: &ModelConfig, src: &mut impl TensorSource<'a, W>) -> Result<Self, BlobError> {
        let c = cfg.embed_dim as usize;
        let mut net = Self {
            patch_embed: Linear {
                weight: src.matrix(
                    Module::PatchEmbed,
                    c,
                    cfg.input_channels() * PATCH_SIZE * PATCH_SIZE,
                )?,
                bias: src.vector(bias(Module::PatchEmbed), c)?,
            },
            patch_norm: norm(src, Module::PatchNorm, c)?,
            ..Self::default()
        };
        for s in 0..STAGES {
            let dim = cfg.stage_dim(s);
            for b in 0..BLOCKS_PER_STAGE {
                net.encoder[s][b] =
                    load_block(src, Stage::Encoder(s as u8), b as u8, dim, HEADS[s])?;
            }
            if s + 1 < STAGES {
                net.merges[s] = Merge {
                    norm: norm(src, Module::MergeNorm(s as u8), 4 * dim)?,
                    reduction: src.matrix(Module::MergeReduction(s as u8), 2 * dim, 4 * dim)?,
                };
            }
        }
        net.norm = norm(src, Module::Norm, cfg.stage_dim(STAGES - 1))?;
        for i in 0..STAGES {
            // Decoder step i works at encoder stage 3 - i's resolution.
            let dim = cfg.stage_dim(STAGES - 1 - i);
            if i > 0 {
                let concat = Module::Concat(i as u8);
                net.concats[i - 1] = Linear {
                    weight: src.matrix(concat, dim, 2 * dim)?,
                    bias: src.vector(bias(concat), dim)?,
                };
                for b in 0..BLOCKS_PER_STAGE {
                    net.decoder[i - 1][b] = load_block(
                        src,
                        Stage::Decoder(i as u8),
                        b as u8,
                        dim,
                        HEADS[STAGES - 1 - i],
                    )?;
                }
            }
            if i + 1 < STAGES {
                net.expands[i] = Expand {
                    expand: src.matrix(Module::Expand(i as u8), 2 * dim, dim)?,
                    norm: norm(src, Module::ExpandNorm(i as u8), dim / 2)?,
                };
            }
        }
        net.norm_up = norm(src, Module::NormUp, c)?;
        net.up = Expand {
            expand: src.matrix(Module::Up, 16 * c, c)?,
            norm: norm(src, Module::UpNorm, c)?,
        };
        net.heads = src.vector(weight(Module::Heads), 4 * c)?;
        Ok(net)
    }
}

fn weight(module: Module) -> TensorName {
    TensorName {
        module,
        param: Param::Weight,
    }
}

fn bias(module: Module) -> TensorName {
    TensorName {
        module,
        param: Param::Bias,
    }
}

fn norm<'a, W>(
    src: &mut impl TensorSource<'a, W>,
    module: Module,
    len: usize,
) -> Result<Norm<'a>, BlobError> {
    Ok(Norm {
        gain: src.vector(weight(module), len)?,
        bias: src.vector(bias(module), len)?,
    })
}

fn load_block<'a, W>(
    src: &mut impl TensorSource<'a, W>,
    stage: Stage,
    block: u8,
    dim: usize,
    heads: usize,
) -> Result<Block<'a, W>, BlobError> {
    let part = |part| Module::Block { stage, block, part };
    let norm1 = norm(src, part(BlockPart::Norm1), dim)?;
    let qkv = Linear {
        weight: src.matrix(part(BlockPart::Qkv), 3 * dim, dim)?,
        bias: src.vector(bias(part(BlockPart::Qkv)), 3 * dim)?,
    };
    let relative_bias = src.vector(
        weight(part(BlockPart::RelativeBias)),
        RELATIVE_POSITIONS * heads,
    )?;
    let proj = Linear {
        weight: src.matrix(part(BlockPart::Proj), dim, dim)?,
        bias: src.vector(bias(part(BlockPart::Proj)), dim)?,
    };
    let norm2 = norm(src, part(BlockPart::Norm2), dim)?;
    let hidden = MLP_RATIO * dim;
    let fc1 = Linear {
        weight: src.matrix(part(BlockPart::Fc1), hidden, dim)?,
        bias: src.vector(bias(part(BlockPart::Fc1)), hidden)?,
    };
    let fc2 = Linear {
        weight: src.matrix(part(BlockPart::Fc2), dim, hidden)?,
        bias: src.vector(bias(part(BlockPart::Fc2)), dim)?,
    };
    Ok(Block {
        norm1,
        qkv,
        relative_bias,
        proj,
        norm2,
        fc1,
        fc2,
    })
}

/// Entries of the relative position bias table: `(2 * 7 - 1)^2`.
pub const RELATIVE_POSITIONS: usize = (2 * WINDOW - 1) * (2 * WINDOW - 1);

/// Reads tensors from a blob's table, checking type, shape and values.
pub struct BlobSource<'a> {
    reader: TensorReader<'a>,
    precision: Precision,
}

impl<'a> BlobSource<'a> {
    /// A source over `reader` for a blob of `precision`.
    pub fn new(reader: TensorReader<'a>, precision: Precision) -> Self {
        Self { reader, precision }
    }

    /// Tensors left unread (a complete load leaves none).
    pub fn remaining(&self) -> u32 {
        self.reader.remaining()
    }

    /// The next tensor, checked against `name`, `[rows, cols]` and `T`
    /// (int8 as [`DType::I8`] or [`DType::I8Pairs`]), and whether it is
    /// paired.
    fn next<T: WeightElem>(
        &mut self,
        name: TensorName,
        rows: usize,
        cols: usize,
    ) -> Result<(&'a [T], bool), BlobError> {
        let (entry, bytes) = match self.reader.next_tensor() {
            Some(Ok(tensor)) => tensor,
            Some(Err(EntryError::Malformed)) => return Err(BlobError::MalformedHeader),
            Some(Err(EntryError::OutOfBounds)) => return Err(BlobError::TensorBounds(name)),
            None => return Err(BlobError::MissingTensor(name)),
        };
        let pairs = T::DTYPE == DType::I8 && entry.dtype == DType::I8Pairs;
        if entry.dtype != T::DTYPE && !pairs {
            return Err(BlobError::TensorDType {
                name,
                expected: T::DTYPE,
                found: entry.dtype,
            });
        }
        let expected = [rows as u32, cols as u32];
        if entry.shape != expected {
            return Err(BlobError::TensorShape {
                name,
                expected,
                found: entry.shape,
            });
        }
        if pairs && (!cols.is_multiple_of(2) || cols > PAIRS_MAX_COLS) {
            return Err(BlobError::PairedRows {
                name,
                cols: entry.shape[1],
            });
        }
        let data: &'a [T] =
            bytemuck::try_cast_slice(bytes).map_err(|_| BlobError::MisalignedBlob)?;
        if !data.iter().all(|v| v.is_finite()) {
            return Err(BlobError::NonFiniteWeight(name));
        }
        Ok((data, pairs))
    }
}

impl<'a, W: WeightElem> TensorSource<'a, W> for BlobSource<'a> {
    fn matrix(
        &mut self,
        module: Module,
        rows: usize,
        cols: usize,
    ) -> Result<Matrix<'a, W>, BlobError> {
        let (data, pairs) = self.next::<W>(weight(module), rows, cols)?;
        let scales = match self.precision {
            Precision::Int8 => {
                let name = TensorName {
                    module,
                    param: Param::Scales,
                };
                let (scales, _) = self.next::<f32>(name, rows, 1)?;
                if !scales.iter().all(|s| *s > 0.0) {
                    return Err(BlobError::NonFiniteWeight(name));
                }
                scales
            }
            Precision::F32 | Precision::F16 => &[],
        };
        Ok(Matrix {
            rows,
            cols,
            stride: cols,
            data,
            scales,
            panels: None,
            pairs,
        })
    }

    fn vector(&mut self, name: TensorName, len: usize) -> Result<&'a [f32], BlobError> {
        Ok(self.next::<f32>(name, len, 1)?.0)
    }
}

/// Lists what a blob of `cfg` and `precision` stores, in table order.
pub fn tensor_specs(cfg: &ModelConfig, precision: Precision, mut each: impl FnMut(TensorSpec)) {
    struct Recorder<F> {
        each: F,
        matrix_dtype: DType,
        int8: bool,
    }
    impl<'a, W: WeightElem, F: FnMut(TensorSpec)> TensorSource<'a, W> for Recorder<F> {
        fn matrix(
            &mut self,
            module: Module,
            rows: usize,
            cols: usize,
        ) -> Result<Matrix<'a, W>, BlobError> {
            (self.each)(TensorSpec {
                name: weight(module),
                shape: [rows, cols],
                dtype: self.matrix_dtype,
            });
            if self.int8 {
                (self.each)(TensorSpec {
                    name: TensorName {
                        module,
                        param: Param::Scales,
                    },
                    shape: [rows, 1],
                    dtype: DType::F32,
                });
            }
            Ok(Matrix::default())
        }
        fn vector(&mut self, name: TensorName, len: usize) -> Result<&'a [f32], BlobError> {
            (self.each)(TensorSpec {
                name,
                shape: [len, 1],
                dtype: DType::F32,
            });
            Ok(&[])
        }
    }
    let mut rec = Recorder {
        each: &mut each,
        matrix_dtype: match precision {
            Precision::F32 => DType::F32,
            Precision::F16 => DType::F16,
            Precision::Int8 => DType::I8,
        },
        int8: precision == Precision::Int8,
    };
    // The recorder never fails; the element type only selects the impl.
    let _ = Network::<f32>::load(cfg, &mut rec);
}

/// Number of tensors a blob of `cfg` and `precision` stores.
pub fn tensor_count(cfg: &ModelConfig, precision: Precision) -> u32 {
    let mut n = 0;
    tensor_specs(cfg, precision, |_| n += 1);
    n
}
