//! The forward pass, written once for every precision ([`Numerics`]).
//!
//! Every layer works on token rows in the arena regions of the
//! [`MemoryPlan`]: attention one 7x7 window at a time (shifted windows by index
//! remapping and the region mask, never by rolling a tensor), MLPs, merges,
//! expands and heads a tile of [`TILE_ROWS`] tokens at a time, in place where
//! the data flow allows.
//!
//! Stored token tensors (the residual stream `x` and the skips) are
//! [`Tokens`]: in int8 each token row carries its own scale, written when the
//! row is stored, so in-place updates need no global rescaling.

use crate::blob::Precision;
use crate::config::{
    ExpandLayout, ModelConfig, BLOCKS_PER_STAGE, GRID, HEADS, IMAGE_SIZE, MAX_EMBED_DIM, MLP_RATIO,
    PATCH_SIZE, SHIFT, STAGES, WINDOW, WINDOW_TOKENS,
};
use crate::kernels::{FloatBuild, Kernels};
use crate::maps::{MapElem, MapScales};
use crate::network::{Block, Expand, Linear, Matrix, Merge, Network, Norm};
use crate::numerics::Numerics;
use crate::plan::{MemoryPlan, Region, TILE_ROWS};
use crate::points::{BlockSite, Observer, Phase, Point, Stage};

/// Calibrated per-tensor scales (all 1 for the float precisions): the attention
/// outputs and the output planes use them; the network input carries a scale
/// per channel, taken from the frame itself ([`Ctx::input_scales`]), and every
/// other stored tensor per-token scales ([`Tokens`]).
#[derive(Clone, Copy)]
pub(crate) struct Scales<'s>(pub &'s [f32]);

impl Scales<'_> {
    #[inline(always)]
    fn scale(&self, p: Point) -> f32 {
        self.0.get(p.index()).copied().unwrap_or(1.0)
    }

    /// Scales of the output planes: quality in i16 units, angle over +-pi/2, width as calibrated.
    #[inline(always)]
    pub(crate) fn maps(&self) -> MapScales {
        MapScales {
            quality: self.scale(Point::Head(0)) * 127.0 / 32767.0,
            angle: core::f32::consts::FRAC_PI_2 / 127.0,
            width: self.scale(Point::Head(3)),
        }
    }
}

/// What every layer needs besides its weights and buffers.
pub(crate) struct Ctx<'c> {
    pub kernels: &'c Kernels,
    pub scales: Scales<'c>,
    /// Scale of each stored input channel (1 for the float precisions).
    pub input_scales: &'c [f32],
    pub eps: f32,
    obs: &'c mut dyn Observer,
    observes: bool,
}

impl<'c> Ctx<'c> {
    pub fn new(
        kernels: &'c Kernels,
        scales: Scales<'c>,
        input_scales: &'c [f32],
        eps: f32,
        obs: &'c mut dyn Observer,
    ) -> Self {
        let observes = obs.observes_values();
        Self {
            kernels,
            scales,
            input_scales,
            eps,
            obs,
            observes,
        }
    }

    /// Reports `values` of `point` at `index` to the observer, if it observes values.
    #[inline(always)]
    fn observe(&mut self, point: Point, index: usize, values: &[f32]) {
        if self.observes {
            self.obs.observe(point, index, values);
        }
    }

    /// Reports each `width`-element row of `rows` as `point` at token `index(r)`,
    /// if the observer observes values.
    #[inline(always)]
    fn observe_rows(
        &mut self,
        point: Point,
        rows: &[f32],
        width: usize,
        index: impl Fn(usize) -> usize,
    ) {
        if self.observes {
            for (r, row) in rows.chunks_exact(width).enumerate() {
                self.obs.observe(point, index(r), row);
            }
        }
    }

    /// Tells the observer that `phase` is complete.
    #[inline(always)]
    fn stage_done(&mut self, phase: Phase) {
        self.obs.stage_done(phase);
    }
}

/// Splits `arena` into the given regions, which must be disjoint (in any
/// order); an empty region gets an empty slice wherever its offset is.
#[inline(always)]
pub(crate) fn carve<'b, const K: usize>(
    mut arena: &'b mut [u8],
    regions: [Region; K],
) -> [&'b mut [u8]; K] {
    let mut order: [usize; K] = core::array::from_fn(|i| i);
    order.sort_unstable_by_key(|&i| regions[i].offset);
    let mut out: [&'b mut [u8]; K] = core::array::from_fn(|_| Default::default());
    let mut consumed = 0;
    for i in order {
        let region = regions[i];
        if region.len == 0 {
            continue;
        }
        let rest = core::mem::take(&mut arena);
        let (_, rest) = rest.split_at_mut(region.offset - consumed);
        let (mine, rest) = rest.split_at_mut(region.len);
        out[i] = mine;
        arena = rest;
        consumed = region.end();
    }
    out
}

/// A region's bytes as elements (regions are aligned and sized for their type).
#[inline(always)]
pub(crate) fn typed<T: bytemuck::Pod>(bytes: &mut [u8]) -> &mut [T] {
    if bytes.is_empty() {
        // An empty region's slice need not be aligned for `T`.
        return &mut [];
    }
    bytemuck::cast_slice_mut(bytes)
}

/// A stored token tensor: rows of activations, each with its own scale
/// (int8; `scales` is empty for the float precisions, whose scale is 1).
struct Tokens<'b, N: Numerics> {
    acts: &'b mut [N::Act],
    scales: &'b mut [f32],
}

impl<'b, N: Numerics> Tokens<'b, N> {
    #[inline(always)]
    fn new(acts: &'b mut [u8], scales: &'b mut [u8]) -> Self {
        Self {
            acts: typed(acts),
            scales: typed(scales),
        }
    }

    #[inline(always)]
    fn scale(&self, t: usize) -> f32 {
        self.scales.get(t).copied().unwrap_or(1.0)
    }

    /// Token `t` of width `dst.len()` as f32.
    #[inline(always)]
    fn load(&self, t: usize, dst: &mut [f32]) {
        let dim = dst.len();
        let scale = self.scale(t);
        N::load_row(&self.acts[t * dim..][..dim], scale, dst);
    }

    /// Stores `src` as token `t` (of width `src.len()`) at the row's own scale.
    #[inline(always)]
    fn store(&mut self, t: usize, src: &[f32]) {
        self.store_rows(|_| t, src, src.len());
    }

    /// Stores each `dim`-wide row `r` of `rows` as token `token(r)`, each at
    /// its own scale: [`Tokens::store`]'s operations, in phases over the rows
    /// (all scales, then all conversions) so that the rows' reductions overlap.
    #[inline(always)]
    fn store_rows(&mut self, token: impl Fn(usize) -> usize, rows: &[f32], dim: usize) {
        let dim = dim.max(1);
        for chunk in 0..rows.len().div_ceil(TILE_ROWS * dim) {
            let tile = &rows[chunk * TILE_ROWS * dim..];
            let tile = &tile[..tile.len().min(TILE_ROWS * dim)];
            let mut inv = [0.0f32; TILE_ROWS];
            for (r, (src, inv)) in tile.chunks_exact(dim).zip(&mut inv).enumerate() {
                let scale = N::row_scale(src);
                if let Some(slot) = self.scales.get_mut(token(chunk * TILE_ROWS + r)) {
                    *slot = scale;
                }
                *inv = 1.0 / scale;
            }
            for (r, (src, inv)) in tile.chunks_exact(dim).zip(inv).enumerate() {
                let t = token(chunk * TILE_ROWS + r);
                N::store_row(src, inv, &mut self.acts[t * dim..][..dim]);
            }
        }
    }

    /// `rows[r] = token(r) + (rows[r] + bias)`, element-wise: a residual
    /// update of the `dim`-wide rows of a layer's output.
    #[inline(always)]
    fn add_residual(&self, token: impl Fn(usize) -> usize, rows: &mut [f32], bias: &[f32]) {
        let dim = bias.len().max(1);
        for (r, row) in rows.chunks_exact_mut(dim).enumerate() {
            let t = token(r);
            N::residual_row(&self.acts[t * dim..][..dim], self.scale(t), bias, row);
        }
    }

    /// Tokens `start..start + scales.len()` of width `dim` as kernel input, with their scales.
    #[inline(always)]
    fn to_kernel(&self, start: usize, dim: usize, dst: &mut [N::KernelIn], scales: &mut [f32]) {
        let m = scales.len();
        for (d, a) in dst[..m * dim]
            .iter_mut()
            .zip(&self.acts[start * dim..(start + m) * dim])
        {
            *d = N::act_to_kernel(*a);
        }
        for (r, s) in scales.iter_mut().enumerate() {
            *s = self.scale(start + r);
        }
    }

    /// Copies the first `tokens` tokens of width `dim` from `src`.
    #[inline(always)]
    fn copy_from(&mut self, src: &Tokens<'_, N>, tokens: usize, dim: usize) {
        self.acts[..tokens * dim].copy_from_slice(&src.acts[..tokens * dim]);
        let n = tokens.min(self.scales.len()).min(src.scales.len());
        self.scales[..n].copy_from_slice(&src.scales[..n]);
    }
}

struct LayerBufs<'b, N: Numerics> {
    row: &'b mut [f32],
    window_in: &'b mut [N::KernelIn],
    window_out: &'b mut [N::KernelIn],
    qkv: &'b mut [f32],
    scores: &'b mut [f32],
    tile_in: &'b mut [N::KernelIn],
    tile_out: &'b mut [f32],
}

#[cfg(target_arch = "x86_64")]
mod x86;
#[cfg(target_arch = "x86_64")]
mod x86_avx2;

/// A deterministic pseudo-random generator of test inputs (xorshift from
/// `seed`, which must not be 0): each call gives a value in `[-amp, amp]`.
#[cfg(test)]
pub(crate) fn test_rng(mut seed: u32) -> impl FnMut(f32) -> f32 {
    move |amp| {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        (seed as f32 / u32::MAX as f32 * 2.0 - 1.0) * amp
    }
}

/// `n` values of [`test_rng`] in `[-amp, amp]`: inputs of the x86 vector
/// paths' bit-equality tests.
#[cfg(all(test, target_arch = "x86_64"))]
pub(crate) fn test_values(n: usize, seed: u32, amp: f32) -> std::vec::Vec<f32> {
    let mut next = test_rng(seed.wrapping_mul(0x9e37_79b9) | 1);
    (0..n).map(|_| next(amp)).collect()
}

#[cfg(tfgrasp_arm_fpu)]
mod arm;

/// Whether the float steps run in the AVX-512 build (where the x86 window
/// attention may run).
#[inline(always)]
fn avx512_floats(kernels: &Kernels) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        kernels.float_build() == FloatBuild::X86Avx512
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = kernels;
        false
    }
}

/// Lanes of a query's row of expanded biases ([`BiasRows`]): 49 keys in
/// seven 8-lane registers.
const BIAS_ROW: usize = 56;
/// A head's relative-position biases per query and key, for the AVX2 window
/// attention (`x86_avx2::expand_bias`).
type BiasRows = [[f32; BIAS_ROW]; WINDOW_TOKENS];
/// The most heads whose biases a block expands (stages 0-2).
#[cfg(target_arch = "x86_64")]
const EXPANDED_HEADS: usize = 4;

/// Whether the float steps run in the AVX2 build.
#[inline(always)]
fn avx2_floats(kernels: &Kernels) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        kernels.float_build() == FloatBuild::X86Avx2
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = kernels;
        false
    }
}

/// Whether the float steps run in an x86 vector build, AVX2 or AVX-512
/// (where the x86 window attention runs, in the build's vector width).
#[inline(always)]
fn x86_vector_floats(kernels: &Kernels) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        kernels.float_build() == FloatBuild::X86Avx2 || avx512_floats(kernels)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = kernels;
        false
    }
}

/// Lanes of the partial sums in [`sum_by`], so that reductions vectorise.
const LANES: usize = 8;

/// `sum(f(i))` over `0..len` with [`LANES`] partial sums (the compiler may
/// vectorise it; a plain fold fixes the order and does not).
#[inline(always)]
fn sum_by(len: usize, f: impl Fn(usize) -> f32) -> f32 {
    let mut acc = [0.0f32; LANES];
    let full = len - len % LANES;
    let mut i = 0;
    while i < full {
        for (l, a) in acc.iter_mut().enumerate() {
            *a += f(i + l);
        }
        i += LANES;
    }
    let mut total = acc.iter().sum::<f32>();
    for j in full..len {
        total += f(j);
    }
    total
}

/// LayerNorm of each `dim`-wide row of `rows` in place (biased variance, as
/// PyTorch). Each row's operations are those of a plain one-row LayerNorm,
/// done in phases over [`TILE_ROWS`] rows at a time (all means, all
/// variances, then the normalisation), so that the rows' reductions and
/// divisions overlap instead of each waiting on the previous row's.
#[inline(always)]
fn layer_norm_rows(rows: &mut [f32], dim: usize, norm: &Norm<'_>, eps: f32) {
    #[cfg(tfgrasp_arm_fpu)]
    if layer_norm_rows_by(rows, dim, norm, eps, arm::row_stats) {
        return;
    }
    let n = dim as f32;
    let dim = dim.max(1);
    for tile in rows.chunks_mut(TILE_ROWS * dim) {
        let mut mean = [0.0f32; TILE_ROWS];
        let mut inv = [0.0f32; TILE_ROWS];
        for (x, mean) in tile.chunks_exact(dim).zip(&mut mean) {
            *mean = sum_by(dim, |i| x[i]) / n;
        }
        for ((x, mean), inv) in tile.chunks_exact(dim).zip(mean).zip(&mut inv) {
            let var = sum_by(dim, |i| (x[i] - mean) * (x[i] - mean)) / n;
            *inv = inv_sqrt(var + eps);
        }
        for ((x, mean), inv) in tile.chunks_exact_mut(dim).zip(mean).zip(inv) {
            normalize_row(x, mean, inv, norm);
        }
    }
}

/// [`layer_norm_rows`] with each row's mean and variance from `stats`
/// (`arm::row_stats`, or its model in the tests), one row after the other:
/// the same operations per row. False (nothing written) where `stats` does
/// not take rows of `dim` (it takes the rows of one width or none).
#[cfg(any(test, tfgrasp_arm_fpu))]
#[inline(always)]
fn layer_norm_rows_by(
    rows: &mut [f32],
    dim: usize,
    norm: &Norm<'_>,
    eps: f32,
    stats: impl Fn(&[f32], f32) -> Option<(f32, f32)>,
) -> bool {
    let n = dim as f32;
    let dim = dim.max(1);
    for x in rows.chunks_exact_mut(dim) {
        let Some((mean, var)) = stats(x, n) else {
            return false;
        };
        normalize_row(x, mean, inv_sqrt(var + eps), norm);
    }
    true
}

/// A LayerNorm's last phase on one row: `(x - mean) * inv * gain + bias`.
#[inline(always)]
fn normalize_row(x: &mut [f32], mean: f32, inv: f32, norm: &Norm<'_>) {
    #[cfg(tfgrasp_arm_fpu)]
    arm::normalize_row(x, mean, inv, norm.gain, norm.bias);
    #[cfg(not(tfgrasp_arm_fpu))]
    for ((v, g), b) in x.iter_mut().zip(norm.gain).zip(norm.bias) {
        *v = (*v - mean) * inv * g + b;
    }
}

/// `1 / sqrt(v)` for the LayerNorms (with the `micromath-invsqrt` feature its
/// `invsqrt`: one subtraction on the bits, within about 5%).
#[inline(always)]
fn inv_sqrt(v: f32) -> f32 {
    #[cfg(feature = "micromath-invsqrt")]
    {
        return <f32 as micromath::F32Ext>::invsqrt(v);
    }
    #[allow(unreachable_code)]
    {
        1.0 / sqrt(v)
    }
}

/// `sqrt(v)`, correctly rounded as IEEE 754 defines it: `libm::sqrtf`, or on
/// an Arm FPU its `VSQRT.F32`, the same bits in one instruction (libm's is
/// software there, about 60 instructions).
#[inline(always)]
fn sqrt(v: f32) -> f32 {
    #[cfg(tfgrasp_arm_fpu)]
    {
        let r: u32;
        // SAFETY: FPU register operations on s0 (declared clobbered through
        // d0), no memory access. The operands pass through core registers:
        // the `sreg` class needs the `vfp2` target feature, which a plain
        // thumbv7em-none-eabihf build (no target-cpu) does not enable.
        unsafe {
            core::arch::asm!(
                "vmov s0, {v}",
                "vsqrt.f32 s0, s0",
                "vmov {r}, s0",
                v = in(reg) v.to_bits(),
                r = lateout(reg) r,
                out("d0") _,
                options(pure, nomem, nostack, preserves_flags),
            );
        }
        return f32::from_bits(r);
    }
    #[allow(unreachable_code)]
    libm::sqrtf(v)
}

/// Converts a row to kernel input at a fixed (calibrated) scale.
#[inline(always)]
fn kernel_row<N: Numerics>(src: &[f32], inv_scale: f32, dst: &mut [N::KernelIn]) {
    N::to_kernel_row(src, inv_scale, dst);
}

/// Converts the `dim`-wide rows of `src` to kernel input, each at its own
/// scale ([`Numerics::row_scale`], written to `scales`): all scales first,
/// then the conversions, so that the rows' reductions overlap.
#[inline(always)]
fn kernel_rows_scaled<N: Numerics>(
    src: &[f32],
    dim: usize,
    dst: &mut [N::KernelIn],
    scales: &mut [f32],
) {
    let dim = dim.max(1);
    for (row, scale) in src.chunks_exact(dim).zip(scales.iter_mut()) {
        *scale = N::row_scale(row);
    }
    for ((row, d), scale) in src
        .chunks_exact(dim)
        .zip(dst.chunks_exact_mut(dim))
        .zip(scales.iter())
    {
        kernel_row::<N>(row, 1.0 / scale, d);
    }
}

/// `rows[i] += bias[i % width]` over the whole `bias.len()`-wide rows of
/// `rows` (on an Arm FPU as assembly, `arm::add_bias`).
#[inline(always)]
fn add_bias(rows: &mut [f32], bias: &[f32]) {
    #[cfg(tfgrasp_arm_fpu)]
    arm::add_bias(rows, bias);
    #[cfg(not(tfgrasp_arm_fpu))]
    add_bias_portable(rows, bias);
}

/// [`add_bias`] as a Rust loop.
#[inline(always)]
fn add_bias_portable(rows: &mut [f32], bias: &[f32]) {
    for row in rows.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

/// The MLP's hidden layer: `rows[i] = (rows[i] + bias[i % width]).max(0.0)`
/// over the whole `bias.len()`-wide rows (on FPv5 as assembly,
/// `arm::add_bias_relu`).
#[inline(always)]
fn add_bias_relu(rows: &mut [f32], bias: &[f32]) {
    #[cfg(tfgrasp_arm_fpv5)]
    arm::add_bias_relu(rows, bias);
    #[cfg(not(tfgrasp_arm_fpv5))]
    add_bias_relu_portable(rows, bias);
}

/// [`add_bias_relu`] as a Rust loop.
#[inline(always)]
fn add_bias_relu_portable(rows: &mut [f32], bias: &[f32]) {
    for row in rows.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v = (*v + b).max(0.0);
        }
    }
}

#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let len = a.len().min(b.len());
    let (a, b) = (&a[..len], &b[..len]);
    sum_by(len, |i| a[i] * b[i])
}

/// Which of the three shift bands (`[0, side-7)`, `[side-7, side-3)`, `[side-3, side)`)
/// a rolled coordinate falls in: the standard Swin region mask.
#[inline(always)]
fn band(p: usize, side: usize) -> u8 {
    if p < side - WINDOW {
        0
    } else if p < side - SHIFT {
        1
    } else {
        2
    }
}

/// `e^x` for the softmax (`x <= 0`): `2^k * p(r)` with `x = k ln 2 + r`,
/// `|r| <= ln 2 / 2` and a degree-6 Taylor polynomial; relative error below
/// 1e-6 (tested against `libm::expf`), and a loop of these vectorises.
///
/// Below [`EXP_CUTOFF`] the result is exactly 0: such a weight (under 1e-13
/// of the row's largest) cannot move a softmax row's f32 sums, and keeping it
/// would make the probabilities and their products with the values subnormal,
/// which x86 CPUs compute about a hundred times slower.
///
/// The `micromath-exp` feature puts micromath's `exp` here instead (measured
/// and not used by default: more instructions, less accurate; README).
#[cfg_attr(
    all(tfgrasp_arm_fpv5, not(feature = "micromath-exp"), not(test)),
    allow(dead_code)
)]
#[inline(always)]
fn exp(x: f32) -> f32 {
    #[cfg(feature = "micromath-exp")]
    {
        return if x < EXP_CUTOFF {
            0.0
        } else {
            <f32 as micromath::F32Ext>::exp(x)
        };
    }
    #[allow(unreachable_code)]
    let cut = x < EXP_CUTOFF;
    let x = x.max(EXP_CUTOFF);
    // Round to nearest by adding and subtracting 1.5 * 2^23 (|x log2 e| < 2^22).
    let k = (x * core::f32::consts::LOG2_E + EXP_ROUND) - EXP_ROUND;
    // ln 2 split in two (Cody-Waite) so that r keeps its precision for large k.
    let r = (x - k * EXP_LN2_HI) - k * EXP_LN2_LO;
    let [c6, c5, c4, c3] = EXP_TAYLOR;
    let p = 1.0 + r * (1.0 + r * (0.5 + r * (c3 + r * (c4 + r * (c5 + r * c6)))));
    // 2^k through the exponent bits; k is in [-44, 0] here.
    let e = p * f32::from_bits(((k as i32 + 127) as u32) << 23);
    if cut {
        0.0
    } else {
        e
    }
}

/// [`exp`]'s rounding constant, 1.5 * 2^23.
const EXP_ROUND: f32 = 12_582_912.0;
/// [`exp`]'s ln 2, high and low parts.
const EXP_LN2_HI: f32 = 0.693_145_75;
const EXP_LN2_LO: f32 = 1.428_606_8e-6;
/// [`exp`]'s Taylor coefficients of degree 6 down to 3.
const EXP_TAYLOR: [f32; 4] = [1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0];

/// `e^(x - max)` ([`exp`]) of every element of a softmax row, as
/// `arm::exp_row` computes it: the same operations on each element, except
/// that `2^k` takes its exponent from the bits of `t = x log2 e + 1.5 * 2^23`
/// (`k = t - 1.5 * 2^23`, an integer in [-44, 0] for `x` in [-30, 0], so
/// `t`'s bits are `0x4B40_0000 + k` and `(bits(t) << 23) + (127 << 23)` is
/// `(k + 127) << 23`) instead of converting `k` to an integer. The same bits
/// as [`exp`] wherever `x - max <= 0` or is NaN (every element at most the
/// row's largest, `max`), as the tests check.
#[cfg(test)]
fn exp_row_model(row: &mut [f32], max: f32) {
    let [c6, c5, c4, c3] = EXP_TAYLOR;
    for l in row.iter_mut() {
        let x = *l - max;
        let cut = EXP_CUTOFF > x;
        let x = x.max(EXP_CUTOFF);
        let t = EXP_ROUND + x * core::f32::consts::LOG2_E;
        let k = t - EXP_ROUND;
        let r = (x - k * EXP_LN2_HI) - k * EXP_LN2_LO;
        let p = 1.0 + r * (1.0 + r * (0.5 + r * (c3 + r * (c4 + r * (c5 + r * c6)))));
        let scale = f32::from_bits((t.to_bits() << 23).wrapping_add(127 << 23));
        *l = if cut { 0.0 } else { p * scale };
    }
}

/// Softmax logits this far below their row's largest get weight 0 ([`exp`]).
const EXP_CUTOFF: f32 = -30.0;

/// Logit added to a masked pair, as the reference's `attn_mask`.
const MASKED: f32 = -100.0;

/// Relative-position offsets of a 7x7 window (each head's biases).
const RELATIVE: usize = (2 * WINDOW - 1) * (2 * WINDOW - 1);

/// Geometry of one Swin block's input.
#[derive(Clone, Copy)]
struct Layout {
    side: usize,
    dim: usize,
    heads: usize,
}

/// The tokens of window `(wr, wc)` in the original grid, and their shift regions.
#[inline(always)]
fn window_tokens(
    wr: usize,
    wc: usize,
    side: usize,
    shifted: bool,
) -> ([usize; WINDOW_TOKENS], [u8; WINDOW_TOKENS]) {
    let mut token = [0usize; WINDOW_TOKENS];
    let mut region = [0u8; WINDOW_TOKENS];
    for i in 0..WINDOW {
        for j in 0..WINDOW {
            let (r, c) = (wr * WINDOW + i, wc * WINDOW + j);
            let t = i * WINDOW + j;
            if shifted {
                // Rolled coordinate (r, c) holds original token (r + 3, c + 3) mod side.
                token[t] = ((r + SHIFT) % side) * side + (c + SHIFT) % side;
                region[t] = band(r, side) * 3 + band(c, side);
            } else {
                token[t] = r * side + c;
            }
        }
    }
    (token, region)
}

/// One head's attention over a window: `softmax(q k^T / sqrt(d) + bias + mask) v`
/// into the head's columns of `window_out`. `qkv` holds the head's q (`49 x hd`),
/// k transposed (`hd x 49`) and v (`49 x hd`).
///
/// Both products are plain loops with one summation order, on every target
/// and kernel set: each score and each output element is a sequential sum
/// over its reduction (`0 + a0 b0 + a1 b1 + ...`, separate multiply and add),
/// vectorised across outputs (the 49 keys of a query, the `hd` columns of an
/// output row). So the float results do not depend on the kernels or the
/// target's vector width.
///
/// With `head_bias` (the head's relative-position biases, contiguous) the
/// x86 head runs it (same bits): the AVX-512 one with `avx512`, else the
/// AVX2 one; without, the portable loops.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn window_head<N: Numerics>(
    blk: &Block<'_, N::Weight>,
    h: usize,
    heads: usize,
    hd: usize,
    region: &[u8; WINDOW_TOKENS],
    qkv: &mut [f32],
    scores: &mut [f32],
    window_out: &mut [N::KernelIn],
    dim: usize,
    inv_att: f32,
    (head_bias, bias_rows, shifted, avx512): (
        Option<&[f32; RELATIVE]>,
        Option<&BiasRows>,
        bool,
        bool,
    ),
) {
    let n = WINDOW_TOKENS;
    let (q, rest) = qkv.split_at_mut(n * hd);
    let (kt, v) = rest.split_at_mut(n * hd);
    let (q, kt, v) = (&mut q[..n * hd], &kt[..n * hd], &v[..n * hd]);
    let q_scale = 1.0 / sqrt(hd as f32);
    for x in q.iter_mut() {
        *x *= q_scale;
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (head_bias, bias_rows, shifted, avx512);
    #[cfg(target_arch = "x86_64")]
    if let Some(head_bias) = head_bias {
        let p = &mut scores[..n * n];
        // SAFETY: `head_bias` is only given with the x86 vector float
        // builds (`attention`): `avx512` with the AVX-512 one, whose kernels
        // require AVX-512 F, else the AVX2 one, whose kernels require AVX2.
        let done = unsafe {
            if avx512 {
                x86::head(q, kt, v, hd, head_bias, region, shifted, p)
            } else {
                x86_avx2::head(q, kt, v, hd, head_bias, bias_rows, region, shifted, p)
            }
        };
        if done {
            for r in 0..n {
                kernel_row::<N>(
                    &q[r * hd..][..hd],
                    inv_att,
                    &mut window_out[r * dim + h * hd..][..hd],
                );
            }
            return;
        }
    }
    #[cfg(tfgrasp_arm_fpv5)]
    let gathered_bias = gather_head_bias(blk.relative_bias, heads, h);
    #[cfg(tfgrasp_arm_fpv5)]
    let gathered = gathered_bias
        .as_ref()
        .map(|b| (b, region.iter().all(|&r| r == region[0])));
    #[cfg(not(tfgrasp_arm_fpv5))]
    let gathered = None;
    let bias = HeadBias {
        relative_bias: blk.relative_bias,
        heads,
        h,
        gathered,
    };
    let mut t1 = 0;
    while t1 < n {
        t1 += match n - t1 {
            QK_ROWS.. => scores_block::<QK_ROWS>(bias, hd, region, q, kt, scores, t1),
            _ => scores_block::<1>(bias, hd, region, q, kt, scores, t1),
        };
    }
    // out = P v into q's space (`scores` holds P transposed), blocks of rows by columns.
    let p = &scores[..n * n];
    if !(cfg!(tfgrasp_arm_fpu) && crate::kernels::window::pv(p, v, hd, q)) {
        let mut t = 0;
        while t < n {
            let rows = PV_ROWS.min(n - t);
            let mut j = 0;
            while j < hd {
                j += match (rows, hd - j) {
                    (PV_ROWS, 16..) => pv_block::<PV_ROWS, 16>(p, v, q, t, j, hd),
                    (PV_ROWS, 8..) => pv_block::<PV_ROWS, 8>(p, v, q, t, j, hd),
                    (PV_ROWS, _) => pv_block::<PV_ROWS, 1>(p, v, q, t, j, hd),
                    (_, 16..) => pv_block::<1, 16>(p, v, q, t, j, hd),
                    (_, 8..) => pv_block::<1, 8>(p, v, q, t, j, hd),
                    _ => pv_block::<1, 1>(p, v, q, t, j, hd),
                };
            }
            t += rows;
        }
    }
    for r in 0..n {
        kernel_row::<N>(
            &q[r * hd..][..hd],
            inv_att,
            &mut window_out[r * dim + h * hd..][..hd],
        );
    }
}

/// Query rows per block of [`scores_block`] (3 for the Arm FPU's register
/// tile, [`crate::kernels::window`]; rows are independent, so the bits do
/// not depend on it).
const QK_ROWS: usize = if cfg!(tfgrasp_arm_fpu) { 3 } else { 4 };
/// Rows per block of [`pv_block`].
const PV_ROWS: usize = 4;

/// Softmax rows `t1..t1 + R` of a head's scores (`q` is `49 x hd`, `kt` is
/// `hd x 49`) into columns `t1..t1 + R` of `scores` (`49 x 49`, P
/// transposed, as the products' tiles read it); returns `R`. Each score is the
/// sequential sum over `hd`, each row's softmax the same operations as for
/// a single row; the block only interleaves the rows' independent work.
#[inline(always)]
fn scores_block<const R: usize>(
    bias: HeadBias<'_>,
    hd: usize,
    region: &[u8; WINDOW_TOKENS],
    q: &[f32],
    kt: &[f32],
    scores: &mut [f32],
    t1: usize,
) -> usize {
    let n = WINDOW_TOKENS;
    let mut acc = [[0.0f32; WINDOW_TOKENS]; R];
    let tiled = cfg!(tfgrasp_arm_fpu) && {
        let q = &q[t1 * hd..];
        match R {
            3 => <&mut [[f32; WINDOW_TOKENS]; 3]>::try_from(&mut acc[..])
                .is_ok_and(|acc| crate::kernels::window::scores_3(q, kt, hd, acc)),
            1 => crate::kernels::window::scores_1(q, kt, hd, &mut acc[0]),
            _ => false,
        }
    };
    if !tiled {
        for d in 0..hd {
            let kr = &kt[d * n..][..n];
            for (r, acc) in acc.iter_mut().enumerate() {
                let qd = q[(t1 + r) * hd + d];
                for (a, kv) in acc.iter_mut().zip(kr) {
                    *a += qd * kv;
                }
            }
        }
    }
    let mut max = [f32::NEG_INFINITY; R];
    let HeadBias {
        relative_bias,
        heads,
        h,
        gathered,
    } = bias;
    match gathered {
        #[cfg(tfgrasp_arm_fpv5)]
        Some((b, uniform)) => bias_mask_max_by(
            b,
            region,
            uniform,
            t1,
            &mut acc,
            &mut max,
            arm::bias_mask_max_row,
        ),
        _ if cfg!(tfgrasp_arm_fpu) => {
            bias_mask_max(relative_bias, heads, h, region, t1, &mut acc, &mut max)
        }
        _ => bias_mask_max_portable(relative_bias, heads, h, region, t1, &mut acc, &mut max),
    }
    let mut inv_sum = [0.0f32; R];
    for ((acc, max), inv_sum) in acc.iter_mut().zip(max).zip(&mut inv_sum) {
        #[cfg(all(tfgrasp_arm_fpv5, not(feature = "micromath-exp")))]
        arm::exp_row(acc, max);
        #[cfg(not(all(tfgrasp_arm_fpv5, not(feature = "micromath-exp"))))]
        for l in acc.iter_mut() {
            *l = exp(*l - max);
        }
        *inv_sum = 1.0 / sum_by(n, |i| acc[i]);
    }
    // P transposed: column t1 + r holds row t1 + r's weights.
    #[cfg(tfgrasp_arm_fpu)]
    let written = match (
        <&[[f32; WINDOW_TOKENS]; 3]>::try_from(&acc[..]),
        <&[f32; 3]>::try_from(&inv_sum[..]),
    ) {
        (Ok(p), Ok(inv)) => arm::write_p3(p, inv, &mut scores[t1..]),
        _ => false,
    };
    #[cfg(not(tfgrasp_arm_fpu))]
    let written = false;
    if !written {
        for (r, (acc, inv_sum)) in acc.iter().zip(inv_sum).enumerate() {
            for (t2, a) in acc.iter().enumerate() {
                scores[t2 * n + t1 + r] = a * inv_sum;
            }
        }
    }
    R
}

/// Head `h`'s relative-position biases (of `heads`, interleaved in
/// `relative_bias`) as [`scores_block`] takes them.
#[derive(Clone, Copy)]
struct HeadBias<'a> {
    relative_bias: &'a [f32],
    heads: usize,
    h: usize,
    /// The head's biases gathered ([`gather_head_bias`]) and whether the window's
    /// tokens all lie in one shift region, for the FPv5 build's assembly
    /// rows; `None` elsewhere.
    gathered: Option<(&'a [f32; RELATIVE], bool)>,
}

/// Head `h`'s relative-position biases, contiguous: `out[rel] =
/// relative_bias[rel * heads + h]`; `None` where `relative_bias` does not
/// hold them.
#[cfg(any(test, tfgrasp_arm_fpv5))]
#[inline(always)]
fn gather_head_bias(relative_bias: &[f32], heads: usize, h: usize) -> Option<[f32; RELATIVE]> {
    if h >= heads || relative_bias.len() < RELATIVE * heads {
        return None;
    }
    Some(core::array::from_fn(|rel| relative_bias[rel * heads + h]))
}

/// [`bias_mask_max_portable`] with the head's gathered biases ([`gather_head_bias`])
/// and `uniform` (every token of the window in one shift region, so no pair
/// is masked), one query row at a time by `row` (`arm::bias_mask_max_row`,
/// or [`bias_mask_max_row`] in the tests): `row(logits, bias, top, region,
/// own, uniform, max)` with `top` one past the bias index of key 0 (key
/// `(i2, j2)` takes `top - 1 - 13 i2 - j2`) and `own` the query's region,
/// returning the row's largest.
#[cfg(any(test, tfgrasp_arm_fpv5))]
#[allow(clippy::type_complexity)]
#[inline(always)]
fn bias_mask_max_by<const R: usize>(
    bias: &[f32; RELATIVE],
    region: &[u8; WINDOW_TOKENS],
    uniform: bool,
    t1: usize,
    acc: &mut [[f32; WINDOW_TOKENS]; R],
    max: &mut [f32; R],
    row: impl Fn(
        &mut [f32; WINDOW_TOKENS],
        &[f32; RELATIVE],
        usize,
        &[u8; WINDOW_TOKENS],
        u8,
        bool,
        f32,
    ) -> f32,
) {
    for (r, (acc, max)) in acc.iter_mut().zip(max.iter_mut()).enumerate() {
        let t1 = t1 + r;
        let top = (t1 / WINDOW + WINDOW - 1) * (2 * WINDOW - 1) + t1 % WINDOW + WINDOW;
        *max = row(acc, bias, top, region, region[t1], uniform, *max);
    }
}

/// One query row of [`bias_mask_max_by`] (the operations of
/// [`bias_mask_max_portable`] on each logit, in order): what the assembly
/// row computes, and its fallback for a `top` outside the biases.
#[cfg(any(test, tfgrasp_arm_fpv5))]
#[inline(always)]
fn bias_mask_max_row(
    logits: &mut [f32; WINDOW_TOKENS],
    bias: &[f32; RELATIVE],
    top: usize,
    region: &[u8; WINDOW_TOKENS],
    own: u8,
    uniform: bool,
    mut max: f32,
) -> f32 {
    for (t2, (logit, reg)) in logits.iter_mut().zip(region).enumerate() {
        *logit += bias[top - 1 - (2 * WINDOW - 1) * (t2 / WINDOW) - t2 % WINDOW];
        if !uniform && *reg != own {
            *logit += MASKED;
        }
        max = max.max(*logit);
    }
    max
}

/// Adds the relative-position bias and the shift mask to rows `t1..t1 + R`
/// of a head's logits and takes each row's largest (from `max`'s values).
#[inline(always)]
fn bias_mask_max_portable<const R: usize>(
    relative_bias: &[f32],
    heads: usize,
    h: usize,
    region: &[u8; WINDOW_TOKENS],
    t1: usize,
    acc: &mut [[f32; WINDOW_TOKENS]; R],
    max: &mut [f32; R],
) {
    for (r, (acc, max)) in acc.iter_mut().zip(max.iter_mut()).enumerate() {
        let t1 = t1 + r;
        let (i1, j1) = (t1 / WINDOW, t1 % WINDOW);
        for (t2, logit) in acc.iter_mut().enumerate() {
            let (i2, j2) = (t2 / WINDOW, t2 % WINDOW);
            let rel = (i1 + WINDOW - 1 - i2) * (2 * WINDOW - 1) + (j1 + WINDOW - 1 - j2);
            *logit += relative_bias[rel * heads + h];
            if region[t1] != region[t2] {
                *logit += MASKED;
            }
            *max = max.max(*logit);
        }
    }
}

/// [`bias_mask_max_portable`] with the bias indices walked along each row of
/// the window instead of divided out of every key's index: the same
/// operations on each logit in the same order, so the same bits (tested on
/// the host), without the division and bounds checks per key that took
/// most of the portable loop's instructions on a Cortex-M7. Out of line: one
/// copy for all call sites (flash).
#[inline(never)]
fn bias_mask_max<const R: usize>(
    relative_bias: &[f32],
    heads: usize,
    h: usize,
    region: &[u8; WINDOW_TOKENS],
    t1: usize,
    acc: &mut [[f32; WINDOW_TOKENS]; R],
    max: &mut [f32; R],
) {
    const SPAN: usize = 2 * WINDOW - 1;
    if h >= heads || relative_bias.len() < SPAN * SPAN * heads {
        return bias_mask_max_portable(relative_bias, heads, h, region, t1, acc, max);
    }
    for (r, (acc, max)) in acc.iter_mut().zip(max.iter_mut()).enumerate() {
        let t1 = t1 + r;
        let (i1, j1) = (t1 / WINDOW, t1 % WINDOW);
        let own = region[t1];
        let mut m = *max;
        for (i2, (logits, regions)) in acc
            .chunks_exact_mut(WINDOW)
            .zip(region.chunks_exact(WINDOW))
            .enumerate()
        {
            // Key (i2, j2) takes bias row (i1 + 6 - i2) * 13 + j1 + 6 - j2:
            // the 7 rows from `low` in reverse.
            let low = (i1 + WINDOW - 1 - i2) * SPAN + j1;
            let bias = &relative_bias[low * heads..(low + WINDOW) * heads];
            for ((logit, reg), b) in logits
                .iter_mut()
                .zip(regions)
                .zip(bias.chunks_exact(heads).rev())
            {
                *logit += b[h];
                if *reg != own {
                    *logit += MASKED;
                }
                m = m.max(*logit);
            }
        }
        *max = m;
    }
}

/// Rows `t..t + R`, columns `j..j + L` of `P v` (`p` is P transposed, `49 x 49`; `v` is
/// `49 x hd`) into `out` (`49 x hd`); returns `L`. Each element is the
/// sequential sum over the 49 keys; the block only shares loads between them.
#[inline(always)]
fn pv_block<const R: usize, const L: usize>(
    p: &[f32],
    v: &[f32],
    out: &mut [f32],
    t: usize,
    j: usize,
    hd: usize,
) -> usize {
    let n = WINDOW_TOKENS;
    let mut acc = [[0.0f32; L]; R];
    for t2 in 0..n {
        let vr: &[f32; L] = v[t2 * hd + j..][..L].try_into().unwrap_or(&[0.0; L]);
        for r in 0..R {
            let pv = p[t2 * n + t + r];
            for l in 0..L {
                acc[r][l] += pv * vr[l];
            }
        }
    }
    for r in 0..R {
        out[(t + r) * hd + j..][..L].copy_from_slice(&acc[r]);
    }
    L
}

/// The attention half of a Swin block, one window at a time, in place on `x`.
#[inline(always)]
fn attention<N: Numerics>(
    ctx: &mut Ctx<'_>,
    blk: &Block<'_, N::Weight>,
    pt: impl Fn(BlockSite) -> Point,
    shifted: bool,
    x: &mut Tokens<'_, N>,
    Layout { side, dim, heads }: Layout,
    bufs: &mut LayerBufs<'_, N>,
) {
    let n = WINDOW_TOKENS;
    let hd = dim / heads;
    let s_att = ctx.scales.scale(pt(BlockSite::Attention));
    let att_scales = [s_att; WINDOW_TOKENS];
    let windows = side / WINDOW;
    // The x86 heads take each head's biases contiguously: gathered once per block.
    #[cfg(target_arch = "x86_64")]
    let head_biases =
        x86_vector_floats(ctx.kernels).then(|| x86::head_biases(blk.relative_bias, heads));
    #[cfg(not(target_arch = "x86_64"))]
    let head_biases: Option<[[f32; RELATIVE]; 0]> = None;
    // The AVX2 head loads each query's biases; expanded once per block where
    // the block has several windows (and few heads).
    // Filled in place: built by value and moved, the 44 KB were copied
    // several times per block.
    #[cfg(target_arch = "x86_64")]
    let mut expanded = [[[0.0f32; BIAS_ROW]; WINDOW_TOKENS]; EXPANDED_HEADS];
    #[cfg(target_arch = "x86_64")]
    let bias_rows = match &head_biases {
        Some(b) if avx2_floats(ctx.kernels) && side > WINDOW && heads <= EXPANDED_HEADS => {
            for (rows, bias) in expanded.iter_mut().zip(b).take(heads) {
                x86_avx2::expand_bias(bias, rows);
            }
            Some(&expanded)
        }
        _ => None,
    };
    #[cfg(not(target_arch = "x86_64"))]
    let bias_rows: Option<&[BiasRows; 0]> = None;
    let avx512 = avx512_floats(ctx.kernels);
    let avx2 = avx2_floats(ctx.kernels);
    for wr in 0..windows {
        for wc in 0..windows {
            let (token, region) = window_tokens(wr, wc, side, shifted);
            let mut in_scales = [0.0f32; WINDOW_TOKENS];
            let mut start = 0;
            while start < n {
                let m = TILE_ROWS.min(n - start);
                let rows = &mut bufs.tile_out[..m * dim];
                for (r, row) in rows.chunks_exact_mut(dim).enumerate() {
                    x.load(token[start + r], row);
                }
                layer_norm_rows(rows, dim, &blk.norm1, ctx.eps);
                ctx.observe_rows(pt(BlockSite::Norm1), rows, dim, |r| token[start + r]);
                kernel_rows_scaled::<N>(
                    rows,
                    dim,
                    &mut bufs.window_in[start * dim..(start + m) * dim],
                    &mut in_scales[start..start + m],
                );
                start += m;
            }
            for h in 0..heads {
                for part in 0..3 {
                    let lo = part * dim + h * hd;
                    let w = blk.qkv.weight.row_block(lo, lo + hd);
                    // k goes through `tile_out` to be stored transposed.
                    let out = if part == 1 {
                        &mut bufs.tile_out[..n * hd]
                    } else {
                        &mut bufs.qkv[part * n * hd..][..n * hd]
                    };
                    N::gemm(
                        ctx.kernels,
                        &bufs.window_in[..n * dim],
                        &in_scales,
                        n,
                        &w,
                        out,
                        false,
                    );
                    // The AVX2 and Arm FPU builds add the keys' bias as they
                    // transpose them.
                    if part != 1 || !(avx2 || cfg!(tfgrasp_arm_fpu)) {
                        add_bias(out, &blk.qkv.bias[lo..lo + hd]);
                    }
                }
                let kt = &mut bufs.qkv[n * hd..][..n * hd];
                #[cfg(target_arch = "x86_64")]
                let transposed = if avx2 {
                    let k_bias = &blk.qkv.bias[dim + h * hd..][..hd];
                    let k = &mut bufs.tile_out[..n * hd];
                    // SAFETY: `avx2` is only set with the AVX2 float build,
                    // whose kernels require AVX2.
                    let done = unsafe { x86_avx2::transpose_keys(k, hd, k_bias, kt) };
                    if !done {
                        add_bias(k, k_bias);
                    }
                    done
                } else {
                    // SAFETY: `avx512` is only set with the AVX-512 float build,
                    // whose kernels require AVX-512 F.
                    avx512 && unsafe { x86::transpose_keys(&bufs.tile_out[..n * hd], hd, kt) }
                };
                #[cfg(tfgrasp_arm_fpu)]
                let transposed = {
                    let k_bias = &blk.qkv.bias[dim + h * hd..][..hd];
                    let k = &mut bufs.tile_out[..n * hd];
                    let done = arm::transpose_keys(k, hd, k_bias, kt);
                    if !done {
                        add_bias(k, k_bias);
                    }
                    done
                };
                #[cfg(not(any(target_arch = "x86_64", tfgrasp_arm_fpu)))]
                let transposed = false;
                if !transposed {
                    // Key t's row into column t (a strided walk, without an
                    // index and its bounds check per element).
                    for (t, row) in bufs.tile_out[..n * hd].chunks_exact(hd).enumerate() {
                        for (k, &kv) in kt[t..].iter_mut().step_by(n).zip(row) {
                            *k = kv;
                        }
                    }
                }
                window_head::<N>(
                    blk,
                    h,
                    heads,
                    hd,
                    &region,
                    bufs.qkv,
                    bufs.scores,
                    bufs.window_out,
                    dim,
                    1.0 / s_att,
                    (
                        head_biases.as_ref().and_then(|b| b.get(h)),
                        bias_rows.and_then(|b| b.get(h)),
                        shifted,
                        avx512,
                    ),
                );
            }
            // The attention output exists only as kernel input; rebuild f32
            // rows for observers that look at it.
            if ctx.observes {
                for t in 0..n {
                    let row = &mut bufs.row[..dim];
                    for (r, k) in row.iter_mut().zip(&bufs.window_out[t * dim..][..dim]) {
                        *r = N::from_kernel(*k, s_att);
                    }
                    ctx.observe(pt(BlockSite::Attention), token[t], row);
                }
            }
            let mut start = 0;
            while start < n {
                let m = WIDE_ROWS.min(n - start);
                let out = &mut bufs.tile_out[..m * dim];
                let a = &bufs.window_out[start * dim..(start + m) * dim];
                N::gemm(
                    ctx.kernels,
                    a,
                    &att_scales[..m],
                    m,
                    &blk.proj.weight,
                    out,
                    false,
                );
                x.add_residual(|r| token[start + r], out, blk.proj.bias);
                ctx.observe_rows(pt(BlockSite::Residual), out, dim, |r| token[start + r]);
                x.store_rows(|r| token[start + r], out, dim);
                start += m;
            }
        }
    }
}

/// Rows per product where the layer's output is only `dim` wide (the
/// attention projection, the skip-concat linear): the tiles hold
/// [`TILE_ROWS`] rows of the MLP's hidden layer (`MLP_RATIO * dim` wide), so
/// `MLP_RATIO` times as many rows of `dim`, and each product packs its
/// weights for that many rows.
const WIDE_ROWS: usize = TILE_ROWS * MLP_RATIO;

/// Elements per row that a widened block of a layer ([`block_rows`]) puts
/// in each scratch buffer; 0 where it puts none.
#[derive(Clone, Copy, Default)]
struct RowWidths {
    /// f32 elements in `qkv`.
    qkv: usize,
    /// Kernel-input elements in `tile_out` (through [`tile_out_as_kernel_in`]).
    tile_out_kernel: usize,
    /// f32 elements in `tile_out`.
    tile_out: usize,
    /// Kernel-input elements in `tile_in`.
    tile_in: usize,
}

/// Rows per block of the MLP, the patch merge and the patch expand, whose
/// products reduce over `reductions`: [`TILE_ROWS`], or in int8, where the
/// int8 kernel's passes over the weights ([`Kernels::i8_pass_rows`]) take
/// the same rows at every one of them, the most rows up to it that are a
/// whole number of passes (6 with the DSP kernel's 6-row passes, where 8
/// would run as two 4-row passes); with the x86 vector kernels (AVX2 and
/// AVX-512 VNNI, whose products on packed panels pay a fixed cost per call
/// and per weight panel, and without panels pack each weight panel once per
/// product) as many whole tiles, up to
/// [`WIDE_ROWS`], as the buffers hold at `widths`: f32 rows in the
/// attention's `qkv` scratch (idle outside the attention), kernel input in
/// `tile_out`. In int8 that is 32 rows in stage 0 and 16 in stage 1; the
/// float precisions' kernel input does not fit, so they keep 8.
#[inline(always)]
fn block_rows<N: Numerics>(
    kernels: &Kernels,
    bufs: &LayerBufs<'_, N>,
    widths: RowWidths,
    reductions: &[usize],
) -> usize {
    if !x86_vector_floats(kernels) {
        if N::PRECISION != Precision::Int8 {
            return TILE_ROWS;
        }
        let mut passes = reductions.iter().map(|&k| kernels.i8_pass_rows(k));
        let pass = passes.next().unwrap_or(TILE_ROWS);
        return if pass <= TILE_ROWS && passes.all(|p| p == pass) {
            TILE_ROWS - TILE_ROWS % pass
        } else {
            TILE_ROWS
        };
    }
    let fits = |len: usize, width: usize| len.checked_div(width).unwrap_or(usize::MAX);
    let kernel_in = core::mem::size_of::<N::KernelIn>();
    let rows = [
        fits(bufs.qkv.len(), widths.qkv),
        fits(
            core::mem::size_of_val(&*bufs.tile_out),
            widths.tile_out_kernel * kernel_in,
        ),
        fits(bufs.tile_out.len(), widths.tile_out),
        fits(bufs.tile_in.len(), widths.tile_in),
    ]
    .into_iter()
    .fold(WIDE_ROWS, usize::min);
    if rows > TILE_ROWS {
        rows - rows % TILE_ROWS
    } else {
        TILE_ROWS
    }
}

/// `tile_out`'s bytes as kernel input (in the widened blocks of [`block_rows`]).
#[inline(always)]
fn tile_out_as_kernel_in<N: Numerics>(tile_out: &mut [f32]) -> &mut [N::KernelIn] {
    typed(bytemuck::cast_slice_mut(tile_out))
}

/// The MLP half of a Swin block, [`block_rows`] tokens at a time, in place on `x`.
///
/// A block of 8 rows keeps everything in the tiles (LayerNorm rows, the f32
/// hidden layer and the output in `tile_out`, the kernel inputs in
/// `tile_in`); a wider block puts the f32 hidden layer and the output in
/// `qkv` and the hidden layer's kernel input in `tile_out`. Rows are
/// independent, so every block width gives the same bits.
#[inline(always)]
fn mlp<N: Numerics>(
    ctx: &mut Ctx<'_>,
    blk: &Block<'_, N::Weight>,
    pt: impl Fn(BlockSite) -> Point,
    x: &mut Tokens<'_, N>,
    tokens: usize,
    dim: usize,
    bufs: &mut LayerBufs<'_, N>,
) {
    let hidden = MLP_RATIO * dim;
    let widths = RowWidths {
        qkv: hidden,
        tile_out_kernel: hidden,
        tile_out: dim,
        tile_in: dim,
    };
    let block = block_rows(ctx.kernels, bufs, widths, &[dim, hidden]);
    let wide = block > TILE_ROWS;
    let mut start = 0;
    while start < tokens {
        let m = block.min(tokens - start);
        let mut row_scales = [0.0f32; WIDE_ROWS];
        let rows = &mut bufs.tile_out[..m * dim];
        for (r, row) in rows.chunks_exact_mut(dim).enumerate() {
            x.load(start + r, row);
        }
        layer_norm_rows(rows, dim, &blk.norm2, ctx.eps);
        ctx.observe_rows(pt(BlockSite::Norm2), rows, dim, |r| start + r);
        kernel_rows_scaled::<N>(
            rows,
            dim,
            &mut bufs.tile_in[..m * dim],
            &mut row_scales[..m],
        );
        let h = if wide {
            &mut bufs.qkv[..m * hidden]
        } else {
            &mut bufs.tile_out[..m * hidden]
        };
        N::gemm(
            ctx.kernels,
            &bufs.tile_in[..m * dim],
            &row_scales[..m],
            m,
            &blk.fc1.weight,
            h,
            false,
        );
        add_bias_relu(h, blk.fc1.bias);
        ctx.observe_rows(pt(BlockSite::Hidden), h, hidden, |r| start + r);
        // The f32 hidden layer becomes kernel input, then its buffer takes the output.
        let (h, h_in): (&mut [f32], &mut [N::KernelIn]) = if wide {
            (
                &mut bufs.qkv[..],
                tile_out_as_kernel_in::<N>(&mut bufs.tile_out[..]),
            )
        } else {
            (&mut bufs.tile_out[..], &mut bufs.tile_in[..])
        };
        let h_in = &mut h_in[..m * hidden];
        kernel_rows_scaled::<N>(&h[..m * hidden], hidden, h_in, &mut row_scales[..m]);
        let out = &mut h[..m * dim];
        N::gemm(
            ctx.kernels,
            h_in,
            &row_scales[..m],
            m,
            &blk.fc2.weight,
            out,
            false,
        );
        x.add_residual(|r| start + r, out, blk.fc2.bias);
        ctx.observe_rows(pt(BlockSite::Output), out, dim, |r| start + r);
        x.store_rows(|r| start + r, out, dim);
        start += m;
    }
}

/// One Swin block in place on `x`: shifted (odd blocks) when the grid has more than one window.
#[inline(always)]
fn swin_block<N: Numerics>(
    ctx: &mut Ctx<'_>,
    blk: &Block<'_, N::Weight>,
    stage: Stage,
    block: u8,
    x: &mut Tokens<'_, N>,
    layout: Layout,
    bufs: &mut LayerBufs<'_, N>,
) {
    let pt = |site| Point::Block { stage, block, site };
    let shifted = block % 2 == 1 && layout.side > WINDOW;
    attention(ctx, blk, pt, shifted, x, layout, bufs);
    mlp(ctx, blk, pt, x, layout.side * layout.side, layout.dim, bufs);
}

/// Patch merging of encoder stage `s`: `x` (side, dim) into `dst` (side/2, 2 dim),
/// [`block_rows`] output tokens at a time: the f32 rows in `tile_out` and
/// the kernel input in `tile_in`, or in a widened block the f32 rows in
/// `qkv` and the kernel input in `tile_out`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn merge<N: Numerics>(
    ctx: &mut Ctx<'_>,
    mg: &Merge<'_, N::Weight>,
    s: u8,
    x: &Tokens<'_, N>,
    side: usize,
    dim: usize,
    dst: &mut Tokens<'_, N>,
    bufs: &mut LayerBufs<'_, N>,
) {
    let out_side = side / 2;
    let tokens = out_side * out_side;
    let (k, n) = (4 * dim, 2 * dim);
    let widths = RowWidths {
        qkv: k,
        tile_out_kernel: k,
        ..RowWidths::default()
    };
    let block = block_rows(ctx.kernels, bufs, widths, &[k]);
    let mut start = 0;
    while start < tokens {
        let m = block.min(tokens - start);
        let mut row_scales = [0.0f32; WIDE_ROWS];
        // The f32 rows' buffer takes the output once they are kernel input.
        let (rows, a): (&mut [f32], &mut [N::KernelIn]) = if block > TILE_ROWS {
            (
                &mut bufs.qkv[..],
                tile_out_as_kernel_in::<N>(&mut bufs.tile_out[..]),
            )
        } else {
            (&mut bufs.tile_out[..], &mut bufs.tile_in[..])
        };
        let (rows, a) = (&mut rows[..m * k], &mut a[..m * k]);
        for (r, row) in rows.chunks_exact_mut(k).enumerate() {
            let o = start + r;
            let (orow, ocol) = (o / out_side, o % out_side);
            // x0 = (0,0), x1 = (1,0), x2 = (0,1), x3 = (1,1) in (row, col) order.
            for (q, (dr, dc)) in [(0, 0), (1, 0), (0, 1), (1, 1)].into_iter().enumerate() {
                x.load(
                    (2 * orow + dr) * side + 2 * ocol + dc,
                    &mut row[q * dim..][..dim],
                );
            }
        }
        layer_norm_rows(rows, k, &mg.norm, ctx.eps);
        ctx.observe_rows(Point::MergeNorm(s), rows, k, |r| start + r);
        kernel_rows_scaled::<N>(rows, k, a, &mut row_scales[..m]);
        let out = &mut rows[..m * n];
        N::gemm(
            ctx.kernels,
            a,
            &row_scales[..m],
            m,
            &mg.reduction,
            out,
            false,
        );
        ctx.observe_rows(Point::Downsample(s), out, n, |r| start + r);
        dst.store_rows(|r| start + r, out, n);
        start += m;
    }
}

/// Patch expand of decoder step `i`, in place: the `side` x `side` tokens of
/// `dim` become `2 side` x `2 side` tokens of `dim/2`, placed by `layout`;
/// [`block_rows`] input tokens at a time: the kernel input in `tile_in` and
/// the output in `tile_out`, or in a widened block the kernel input in
/// `tile_out` and the output in `qkv`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn expand<N: Numerics>(
    ctx: &mut Ctx<'_>,
    ex: &Expand<'_, N::Weight>,
    i: u8,
    x: &mut Tokens<'_, N>,
    (side, layout): (usize, ExpandLayout),
    dim: usize,
    bufs: &mut LayerBufs<'_, N>,
) {
    let (n, half, tokens) = (2 * dim, dim / 2, side * side);
    // Output token of row q of a tile's output (sub-token q % 4 of token start + q / 4).
    let dst = |start: usize, q: usize| layout.output_index(start + q / 4, q % 4, side, 2);
    // Backwards: in both layouts token t's outputs are tokens >= 2t (of
    // dim/2), so they land at or after element t * dim (and scale t), beyond
    // the inputs [0, start) still to be read when t >= start. A tile is read
    // completely before any of it is written.
    let widths = RowWidths {
        qkv: n,
        tile_out_kernel: dim,
        ..RowWidths::default()
    };
    let block = block_rows(ctx.kernels, bufs, widths, &[dim]);
    let mut end = tokens;
    while end > 0 {
        let start = end.saturating_sub(block);
        let m = end - start;
        let mut scales = [0.0f32; WIDE_ROWS];
        let (a, out): (&mut [N::KernelIn], &mut [f32]) = if block > TILE_ROWS {
            (
                tile_out_as_kernel_in::<N>(&mut bufs.tile_out[..]),
                &mut bufs.qkv[..],
            )
        } else {
            (&mut bufs.tile_in[..], &mut bufs.tile_out[..])
        };
        let (a, out) = (&mut a[..m * dim], &mut out[..m * n]);
        x.to_kernel(start, dim, a, &mut scales[..m]);
        N::gemm(ctx.kernels, a, &scales[..m], m, &ex.expand, out, false);
        // Each output row holds its token's 4 new tokens, in order.
        layer_norm_rows(out, half, &ex.norm, ctx.eps);
        ctx.observe_rows(Point::Expand(i), out, half, |q| dst(start, q));
        x.store_rows(|q| dst(start, q), out, half);
        end = start;
    }
}

/// Skip-concat linear of decoder step `i`, in place on `x`: `[x, skip] W^T + b`
/// as two products (each operand at its own scales) into one accumulator.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn concat<N: Numerics>(
    ctx: &mut Ctx<'_>,
    lin: &Linear<'_, N::Weight>,
    i: u8,
    x: &mut Tokens<'_, N>,
    skip: &Tokens<'_, N>,
    tokens: usize,
    dim: usize,
    bufs: &mut LayerBufs<'_, N>,
) {
    let (w_x, w_skip): (Matrix<'_, _>, Matrix<'_, _>) = (
        lin.weight.column_block(0, dim),
        lin.weight.column_block(dim, 2 * dim),
    );
    let mut start = 0;
    while start < tokens {
        let m = WIDE_ROWS.min(tokens - start);
        let mut scales = [0.0f32; WIDE_ROWS];
        let out = &mut bufs.tile_out[..m * dim];
        for (src, w, accumulate) in [(&*x, &w_x, false), (skip, &w_skip, true)] {
            src.to_kernel(start, dim, &mut bufs.tile_in[..m * dim], &mut scales[..m]);
            N::gemm(
                ctx.kernels,
                &bufs.tile_in[..m * dim],
                &scales[..m],
                m,
                w,
                out,
                accumulate,
            );
        }
        add_bias(out, lin.bias);
        ctx.observe_rows(Point::ConcatLinear(i), out, dim, |r| start + r);
        x.store_rows(|r| start + r, out, dim);
        start += m;
    }
}

/// A LayerNorm over every token of `x`, in place.
#[inline(always)]
fn norm_tokens<N: Numerics>(
    ctx: &mut Ctx<'_>,
    norm: &Norm<'_>,
    point: Point,
    x: &mut Tokens<'_, N>,
    tokens: usize,
    row: &mut [f32],
) {
    for t in 0..tokens {
        x.load(t, row);
        layer_norm_rows(row, row.len(), norm, ctx.eps);
        ctx.observe(point, t, row);
        x.store(t, row);
    }
}

/// Runs the network from the stored input to the output planes, in the build
/// of the float steps that the kernels name ([`Kernels::float_build`]).
pub(crate) fn run<N: Numerics>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    ctx: &mut Ctx<'_>,
) {
    match ctx.kernels.float_build() {
        FloatBuild::Baseline => run_body::<N>(net, cfg, plan, arena, ctx),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `FloatBuild::X86Avx2` only comes with the x86 kernel sets,
        // whose unsafe constructors require AVX2.
        FloatBuild::X86Avx2 => unsafe { avx2_build::run::<N>(net, cfg, plan, arena, ctx) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `FloatBuild::X86Avx512` only comes with the AVX-512 VNNI
        // kernel set, whose unsafe constructor requires AVX-512 F and BW.
        FloatBuild::X86Avx512 => unsafe { avx512_build::run::<N>(net, cfg, plan, arena, ctx) },
    }
}

/// [`run_body`] compiled with AVX-512 F and BW enabled (16-lane vectors;
/// same bits as the baseline build, as for [`avx2_build::run`]). A module of
/// its own, so that the compiler gives this build a codegen unit of its own and
/// optimises it alongside the others.
#[cfg(target_arch = "x86_64")]
mod avx512_build {
    use super::*;

    /// # Safety
    /// The CPU must support AVX2, AVX-512 F and AVX-512 BW.
    #[target_feature(enable = "avx2,avx512f,avx512bw")]
    pub(super) unsafe fn run<N: Numerics>(
        net: &Network<'_, N::Weight>,
        cfg: &ModelConfig,
        plan: &MemoryPlan,
        arena: &mut [u8],
        ctx: &mut Ctx<'_>,
    ) {
        run_body::<N>(net, cfg, plan, arena, ctx)
    }
}

/// [`run_body`] compiled with AVX2 enabled (not FMA: the compiler never fuses
/// or reorders float operations, so results equal the baseline build's). A
/// module of its own for the same reason as [`avx512_build`].
#[cfg(target_arch = "x86_64")]
mod avx2_build {
    use super::*;

    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn run<N: Numerics>(
        net: &Network<'_, N::Weight>,
        cfg: &ModelConfig,
        plan: &MemoryPlan,
        arena: &mut [u8],
        ctx: &mut Ctx<'_>,
    ) {
        run_body::<N>(net, cfg, plan, arena, ctx)
    }
}

/// The forward pass; everything it calls is inlined into it, so that each
/// build of it compiles the float steps for its own target features.
#[inline(always)]
fn run_body<N: Numerics>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    ctx: &mut Ctx<'_>,
) {
    patch_embed::<N>(net, cfg, plan, arena, ctx);
    ctx.stage_done(Phase::PatchEmbed);
    encoder_decoder::<N>(net, cfg, plan, arena, ctx);
    heads::<N>(net, cfg, plan, arena, ctx);
    ctx.stage_done(Phase::Heads);
}

#[inline(always)]
fn patch_embed<N: Numerics>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    ctx: &mut Ctx<'_>,
) {
    let l = &plan.layers[0];
    let [input, s0, s0_scales, tile_in, tile_out] = carve(
        arena,
        [
            plan.input,
            plan.skips[0],
            plan.skip_scales[0],
            l.tile_in,
            l.tile_out,
        ],
    );
    let input: &[N::Act] = typed(input);
    let mut s0 = Tokens::<N>::new(s0, s0_scales);
    let (tile_in, tile_out): (&mut [N::KernelIn], &mut [f32]) = (typed(tile_in), typed(tile_out));
    let c = cfg.embed_dim as usize;
    let chans = cfg.input_channels();
    let k = chans * PATCH_SIZE * PATCH_SIZE;
    // The kernel takes one scale a row: the coarsest channel's. A finer channel
    // (RGB-D only) is requantised to it.
    let channel_scales = &ctx.input_scales[..chans];
    let in_scale = channel_scales.iter().fold(0.0f32, |m, &s| m.max(s));
    let inv_in_scale = 1.0 / in_scale;
    let in_scales = [in_scale; TILE_ROWS];
    let plane = IMAGE_SIZE * IMAGE_SIZE;
    let tokens = GRID * GRID;
    let mut start = 0;
    while start < tokens {
        let m = TILE_ROWS.min(tokens - start);
        for r in 0..m {
            let (tr, tc) = ((start + r) / GRID, (start + r) % GRID);
            let dst = &mut tile_in[r * k..][..k];
            for (ch, &scale) in channel_scales.iter().enumerate() {
                for i in 0..PATCH_SIZE {
                    let src = ch * plane + (PATCH_SIZE * tr + i) * IMAGE_SIZE + PATCH_SIZE * tc;
                    let d = (ch * PATCH_SIZE + i) * PATCH_SIZE;
                    let row = dst[d..d + PATCH_SIZE]
                        .iter_mut()
                        .zip(&input[src..src + PATCH_SIZE]);
                    if scale == in_scale {
                        row.for_each(|(o, a)| *o = N::act_to_kernel(*a));
                    } else {
                        row.for_each(|(o, a)| *o = N::to_kernel(N::load(*a, scale), inv_in_scale));
                    }
                }
            }
        }
        let out = &mut tile_out[..m * c];
        N::gemm(
            ctx.kernels,
            &tile_in[..m * k],
            &in_scales[..m],
            m,
            &net.patch_embed.weight,
            out,
            false,
        );
        add_bias(out, net.patch_embed.bias);
        layer_norm_rows(out, c, &net.patch_norm, ctx.eps);
        ctx.observe_rows(Point::PatchEmbed, out, c, |r| start + r);
        s0.store_rows(|r| start + r, out, c);
        start += m;
    }
}

/// The buffers of one step of the network phase: `x` at stage `s`'s size,
/// the skips `a` and `b` (empty for `None`) and stage `s`'s layer scratch
/// (which shares bytes with what is not alive then, see [`MemoryPlan`]).
#[inline(always)]
fn stage_view<'b, N: Numerics>(
    arena: &'b mut [u8],
    plan: &MemoryPlan,
    s: usize,
    a: Option<usize>,
    b: Option<usize>,
) -> (
    Tokens<'b, N>,
    Tokens<'b, N>,
    Tokens<'b, N>,
    LayerBufs<'b, N>,
) {
    let none = Region { offset: 0, len: 0 };
    let skip = |k: Option<usize>| k.map_or((none, none), |k| (plan.skips[k], plan.skip_scales[k]));
    let ((xa, xs), (sa, ssa), (sb, ssb)) = (plan.x_at(s), skip(a), skip(b));
    let l = &plan.layers[s];
    let [x, xs, sa, ssa, sb, ssb, row, window_in, window_out, qkv, scores, tile_in, tile_out] =
        carve(
            arena,
            [
                xa,
                xs,
                sa,
                ssa,
                sb,
                ssb,
                l.row,
                l.window_in,
                l.window_out,
                l.qkv,
                l.scores,
                l.tile_in,
                l.tile_out,
            ],
        );
    let bufs = LayerBufs {
        row: typed(row),
        window_in: typed(window_in),
        window_out: typed(window_out),
        qkv: typed(qkv),
        scores: typed(scores),
        tile_in: typed(tile_in),
        tile_out: typed(tile_out),
    };
    (
        Tokens::new(x, xs),
        Tokens::new(sa, ssa),
        Tokens::new(sb, ssb),
        bufs,
    )
}

/// Encoder, bottleneck and decoder, leaving the last decoder block's output in `x`.
#[inline(always)]
fn encoder_decoder<N: Numerics>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    ctx: &mut Ctx<'_>,
) {
    // Encoder: skip[s] is the input of stage s.
    for s in 0..STAGES {
        let side = ModelConfig::stage_side(s);
        let layout = Layout {
            side,
            dim: cfg.stage_dim(s),
            heads: HEADS[s],
        };
        let next = (s + 1 < STAGES).then_some(s + 1);
        let (mut x, skip, mut next, mut bufs) = stage_view::<N>(arena, plan, s, Some(s), next);
        x.copy_from(&skip, side * side, layout.dim);
        for b in 0..BLOCKS_PER_STAGE {
            let stage = Stage::Encoder(s as u8);
            swin_block(
                ctx,
                &net.encoder[s][b],
                stage,
                b as u8,
                &mut x,
                layout,
                &mut bufs,
            );
        }
        if s + 1 < STAGES {
            merge(
                ctx,
                &net.merges[s],
                s as u8,
                &x,
                side,
                layout.dim,
                &mut next,
                &mut bufs,
            );
        }
        ctx.stage_done(Phase::Encoder(s as u8));
    }
    let deepest = cfg.stage_dim(STAGES - 1);
    let (mut x, _, _, bufs) = stage_view::<N>(arena, plan, STAGES - 1, None, None);
    norm_tokens(
        ctx,
        &net.norm,
        Point::BottleneckNorm,
        &mut x,
        WINDOW_TOKENS,
        &mut bufs.row[..deepest],
    );
    ctx.stage_done(Phase::Bottleneck);

    // Decoder: step 0 expands the bottleneck; steps 1..=3 concat, blocks, expand.
    for i in 0..STAGES {
        let s = STAGES - 1 - i;
        let side = ModelConfig::stage_side(s);
        let layout = Layout {
            side,
            dim: cfg.stage_dim(s),
            heads: HEADS[s],
        };
        let tokens = side * side;
        if i > 0 {
            let step = i as u8;
            let (mut x, skip, _, mut bufs) = stage_view::<N>(arena, plan, s, Some(s), None);
            concat(
                ctx,
                &net.concats[i - 1],
                step,
                &mut x,
                &skip,
                tokens,
                layout.dim,
                &mut bufs,
            );
            for b in 0..BLOCKS_PER_STAGE {
                let stage = Stage::Decoder(step);
                swin_block(
                    ctx,
                    &net.decoder[i - 1][b],
                    stage,
                    b as u8,
                    &mut x,
                    layout,
                    &mut bufs,
                );
            }
        }
        if i + 1 < STAGES {
            // The expand writes stage s - 1's tokens: that stage's `x` and scratch.
            let (mut x, _, _, mut bufs) = stage_view::<N>(arena, plan, s - 1, None, None);
            expand(
                ctx,
                &net.expands[i],
                i as u8,
                &mut x,
                (side, cfg.expand_layout),
                layout.dim,
                &mut bufs,
            );
        }
        ctx.stage_done(Phase::Decoder(i as u8));
    }
}

/// The AVX-512 heads, whose square root is `libm::sqrtf`'s, not micromath's.
#[cfg(all(target_arch = "x86_64", not(feature = "micromath-invsqrt")))]
mod x86_heads;
/// The AVX2 heads (as [`x86_heads`], without the angle).
#[cfg(all(target_arch = "x86_64", not(feature = "micromath-invsqrt")))]
mod x86_heads_avx2;

/// Pixels per [`FoldedHeads::apply`]: a whole number of [`TILE_ROWS`] tiles
/// and of AVX-512 blocks.
const HEAD_PIXELS: usize = 16;
const _: () = assert!(HEAD_PIXELS.is_multiple_of(TILE_ROWS));
#[cfg(all(target_arch = "x86_64", not(feature = "micromath-invsqrt")))]
const _: () = assert!(HEAD_PIXELS.is_multiple_of(x86_heads::BLOCK));

/// The final LayerNorm (`up.norm`) with the four 1x1 heads folded into it:
/// `head_j . (g * norm(x) + b) = (head_j * g) . norm(x) + head_j . b`, and
/// `norm(x) = (x - mean) / std`, so each pixel needs only its sums and four
/// dot products with `x`, never the normalised row.
struct FoldedHeads {
    /// `head_j * g`, 4 x C.
    weights: [[f32; MAX_EMBED_DIM]; 4],
    /// `sum_c head_j[c] * g[c]`.
    weight_sums: [f32; 4],
    /// `head_j . b`.
    offsets: [f32; 4],
    c: usize,
}

impl FoldedHeads {
    #[inline(always)]
    fn new(norm: &Norm<'_>, heads: &[f32], c: usize) -> Self {
        let mut f = Self {
            weights: [[0.0; MAX_EMBED_DIM]; 4],
            weight_sums: [0.0; 4],
            offsets: [0.0; 4],
            c,
        };
        for j in 0..4 {
            let head = &heads[j * c..(j + 1) * c];
            for k in 0..c {
                f.weights[j][k] = head[k] * norm.gain[k];
            }
            f.weight_sums[j] = f.weights[j][..c].iter().sum();
            f.offsets[j] = dot(head, norm.bias);
        }
        f
    }

    /// The four head outputs of the first pixels (at most [`HEAD_PIXELS`])
    /// of the `c`-wide rows of `x` into `out`, as [`Self::apply_rows`]
    /// computes them, and their angles (`postprocess::pixel_angle`) into
    /// `angles` (in AVX-512 with `avx512`, the outputs in AVX2 with `avx2`;
    /// the same bits); returns how many pixels it did.
    #[inline(always)]
    fn apply(
        &self,
        x: &[f32],
        eps: f32,
        (avx512, avx2): (bool, bool),
        out: &mut [[f32; 4]; HEAD_PIXELS],
        angles: &mut [f32; HEAD_PIXELS],
    ) -> usize {
        let c = self.c.max(1);
        let pixels = (x.len() / c).min(HEAD_PIXELS);
        let x = &x[..pixels * c];
        #[cfg(not(all(target_arch = "x86_64", not(feature = "micromath-invsqrt"))))]
        let _ = (avx512, avx2);
        #[cfg(all(target_arch = "x86_64", not(feature = "micromath-invsqrt")))]
        if avx512 {
            let mut block = [[0.0f32; x86_heads::BLOCK]; 4];
            let mut angle = [0.0f32; x86_heads::BLOCK];
            let mut done = 0;
            for rows in x.chunks(x86_heads::BLOCK * c) {
                let n = rows.len() / c;
                // SAFETY: `avx512` is only set with the AVX-512 float build,
                // whose kernels require AVX-512 F.
                if !unsafe { x86_heads::apply_block(self, rows, n, eps, &mut block, &mut angle) } {
                    break;
                }
                for (r, o) in out[done..done + n].iter_mut().enumerate() {
                    *o = core::array::from_fn(|j| block[j][r]);
                }
                angles[done..done + n].copy_from_slice(&angle[..n]);
                done += n;
            }
            if done == pixels {
                return pixels;
            }
        }
        #[cfg(all(target_arch = "x86_64", not(feature = "micromath-invsqrt")))]
        if avx2 {
            let mut block = [[0.0f32; x86_heads_avx2::BLOCK]; 4];
            let mut done = 0;
            for rows in x.chunks(x86_heads_avx2::BLOCK * c) {
                let n = rows.len() / c;
                // SAFETY: `avx2` is only set with the AVX2 float build, whose
                // kernels require AVX2.
                if !unsafe { x86_heads_avx2::apply_block(self, rows, n, eps, &mut block) } {
                    break;
                }
                for (r, o) in out[done..done + n].iter_mut().enumerate() {
                    *o = core::array::from_fn(|j| block[j][r]);
                }
                done += n;
            }
            if done == pixels {
                for (a, v) in angles.iter_mut().zip(&out[..pixels]) {
                    *a = crate::postprocess::pixel_angle(v[1], v[2]);
                }
                return pixels;
            }
        }
        for (rows, out) in x.chunks(TILE_ROWS * c).zip(out.chunks_exact_mut(TILE_ROWS)) {
            let mut tile = [[0.0f32; 4]; TILE_ROWS];
            self.apply_rows(rows, eps, &mut tile);
            out.copy_from_slice(&tile);
        }
        for (a, v) in angles.iter_mut().zip(&out[..pixels]) {
            *a = crate::postprocess::pixel_angle(v[1], v[2]);
        }
        pixels
    }

    /// The four head outputs of each pixel's pre-norm features, the
    /// `c`-wide rows of `x` (at most [`TILE_ROWS`]), into `out`: per pixel
    /// `inv_std * (x . w_j - mean * sum(w_j)) + offset_j`, in phases over the
    /// pixels (all means, all deviations, then the products) so that the
    /// pixels' reductions overlap.
    #[inline(always)]
    fn apply_rows(&self, x: &[f32], eps: f32, out: &mut [[f32; 4]; TILE_ROWS]) {
        #[cfg(tfgrasp_arm_fpu)]
        if self.apply_rows_by(x, eps, out, arm::head_sums) {
            return;
        }
        let c = self.c.max(1);
        let n = c as f32;
        let mut mean = [0.0f32; TILE_ROWS];
        let mut inv_std = [0.0f32; TILE_ROWS];
        for (x, mean) in x.chunks_exact(c).zip(&mut mean) {
            *mean = sum_by(c, |i| x[i]) / n;
        }
        for ((x, mean), inv_std) in x.chunks_exact(c).zip(mean).zip(&mut inv_std) {
            let var = sum_by(c, |i| (x[i] - mean) * (x[i] - mean)) / n;
            *inv_std = inv_sqrt(var + eps);
        }
        for (((x, mean), inv_std), out) in x.chunks_exact(c).zip(mean).zip(inv_std).zip(out) {
            let dots = self.dots(x);
            for (j, o) in out.iter_mut().enumerate() {
                *o = inv_std * (dots[j] - mean * self.weight_sums[j]) + self.offsets[j];
            }
        }
    }

    /// [`Self::apply_rows`] with each pixel's mean, variance and four dot
    /// products from `sums` (`arm::head_sums`, or its model in the tests),
    /// one pixel after the other; false (nothing written) where `sums`
    /// does not take rows of `c` (it takes the rows of one `c` or none).
    #[cfg(any(test, tfgrasp_arm_fpu))]
    #[inline(always)]
    fn apply_rows_by(
        &self,
        x: &[f32],
        eps: f32,
        out: &mut [[f32; 4]; TILE_ROWS],
        sums: impl Fn(&[f32], &[[f32; MAX_EMBED_DIM]; 4], f32) -> Option<(f32, f32, [f32; 4])>,
    ) -> bool {
        let c = self.c.max(1);
        let n = c as f32;
        for (x, out) in x.chunks_exact(c).zip(out) {
            let Some((mean, var, dots)) = sums(x, &self.weights, n) else {
                return false;
            };
            let inv_std = inv_sqrt(var + eps);
            for (j, o) in out.iter_mut().enumerate() {
                *o = inv_std * (dots[j] - mean * self.weight_sums[j]) + self.offsets[j];
            }
        }
        true
    }

    /// `x . w_j` for the four heads, each summed as [`dot`] sums (lanes of
    /// [`sum_by`], then the tail), in one pass over `x`.
    #[inline(always)]
    fn dots(&self, x: &[f32]) -> [f32; 4] {
        let c = self.c.min(x.len());
        let full = c - c % LANES;
        let mut acc = [[0.0f32; LANES]; 4];
        let mut base = 0;
        while base < full {
            let xs = &x[base..base + LANES];
            for (acc, w) in acc.iter_mut().zip(&self.weights) {
                let ws = &w[base..base + LANES];
                for l in 0..LANES {
                    acc[l] += xs[l] * ws[l];
                }
            }
            base += LANES;
        }
        let mut out = [0.0f32; 4];
        for ((o, acc), w) in out.iter_mut().zip(acc).zip(&self.weights) {
            let mut total = acc.iter().sum::<f32>();
            for i in full..c {
                total += x[i] * w[i];
            }
            *o = total;
        }
        out
    }
}

/// Tokens per group in [`heads`]: each group's expand runs as 16 products of
/// `HEAD_GROUP` rows (one per output sub-pixel), so that each packs its
/// weights once for many rows. Its outputs and kernel inputs fill the head
/// tile (`TILE_ROWS * 16 * C` f32), as `TILE_ROWS` tokens' full expand did.
const HEAD_GROUP: usize = 8 * TILE_ROWS;

/// The decoder's `norm_up`, the final x4 expand, its LayerNorm and the four
/// heads, fused per token, writing the quality, angle and width planes.
#[inline(always)]
fn heads<N: Numerics>(
    net: &Network<'_, N::Weight>,
    cfg: &ModelConfig,
    plan: &MemoryPlan,
    arena: &mut [u8],
    ctx: &mut Ctx<'_>,
) {
    let h = &plan.head;
    // The width plane's tail may lie inside `x` (see [`MemoryPlan`]): one
    // span holds both, and a group writes width pixels only below the part
    // of `x` it has not read.
    let span = Region {
        offset: plan.width.offset,
        len: plan.x.end() - plan.width.offset,
    };
    let [span, xs, quality, angle, tile_out] = carve(
        arena,
        [span, plan.x_scales, plan.quality, plan.angle, h.tile_out],
    );
    let x_at = plan.x.offset - plan.width.offset;
    let quality: &mut [N::Quality] = typed(quality);
    let angle: &mut [N::Angle] = typed(angle);
    let c = cfg.embed_dim as usize;
    let token_bytes = c * core::mem::size_of::<N::Act>();
    // The head tile holds a group's outputs (f32), then its kernel input.
    let (out, tile_in) = tile_out.split_at_mut(HEAD_GROUP * c * 4);
    let (out, tile_in): (&mut [f32], &mut [N::KernelIn]) = (typed(out), typed(tile_in));
    let map = ctx.scales.maps();
    let folded = FoldedHeads::new(&net.up.norm, net.heads, c);
    let avx512 = avx512_floats(ctx.kernels);
    let avx2 = x86_vector_floats(ctx.kernels) && !avx512;
    let layout = cfg.expand_layout;
    let tokens = GRID * GRID;
    let mut start = 0;
    while start < tokens {
        let m = HEAD_GROUP.min(tokens - start);
        let x = Tokens::<N>::new(&mut span[x_at..], &mut *xs);
        let mut row_scales = [0.0f32; HEAD_GROUP];
        let mut r0 = 0;
        while r0 < m {
            let mt = TILE_ROWS.min(m - r0);
            let rows = &mut out[..mt * c];
            for (r, row) in rows.chunks_exact_mut(c).enumerate() {
                x.load(start + r0 + r, row);
            }
            layer_norm_rows(rows, c, &net.norm_up, ctx.eps);
            ctx.observe_rows(Point::NormUp, rows, c, |r| start + r0 + r);
            kernel_rows_scaled::<N>(
                rows,
                c,
                &mut tile_in[r0 * c..(r0 + mt) * c],
                &mut row_scales[r0..r0 + mt],
            );
            r0 += mt;
        }
        let read = x_at + (start + m) * token_bytes;
        let width: &mut [N::Width] =
            typed(&mut span[..read - read % core::mem::size_of::<N::Width>()]);
        for q in 0..16 {
            let out = &mut out[..m * c];
            N::gemm(
                ctx.kernels,
                &tile_in[..m * c],
                &row_scales[..m],
                m,
                &net.up.expand.row_block(q * c, (q + 1) * c),
                out,
                false,
            );
            if !avx512 && !avx2 {
                // The portable build: a tile of pixels at a time straight to
                // the planes, without `apply`'s copies.
                for (t, tile) in out.chunks(TILE_ROWS * c).enumerate() {
                    let mut v = [[0.0f32; 4]; TILE_ROWS];
                    folded.apply_rows(tile, ctx.eps, &mut v);
                    for (r, v) in v.iter().take(tile.len() / c).enumerate() {
                        let p = layout.output_index(start + t * TILE_ROWS + r, q, GRID, 4);
                        if ctx.observes {
                            for (j, value) in v.iter().enumerate() {
                                ctx.observe(Point::Head(j as u8), p, core::slice::from_ref(value));
                            }
                        }
                        let a = crate::postprocess::pixel_angle(v[1], v[2]);
                        quality[p] = MapElem::encode(v[0], map.quality);
                        angle[p] = MapElem::encode(a, map.angle);
                        width[p] = MapElem::encode(v[3], map.width);
                    }
                }
                continue;
            }
            let mut r0 = 0;
            while r0 < m {
                let mut v = [[0.0f32; 4]; HEAD_PIXELS];
                let mut angles = [0.0f32; HEAD_PIXELS];
                let n = folded.apply(&out[r0 * c..], ctx.eps, (avx512, avx2), &mut v, &mut angles);
                for (r, (v, a)) in v.iter().zip(angles).take(n).enumerate() {
                    let p = layout.output_index(start + r0 + r, q, GRID, 4);
                    if ctx.observes {
                        for (j, value) in v.iter().enumerate() {
                            ctx.observe(Point::Head(j as u8), p, core::slice::from_ref(value));
                        }
                    }
                    quality[p] = MapElem::encode(v[0], map.quality);
                    angle[p] = MapElem::encode(a, map.angle);
                    width[p] = MapElem::encode(v[3], map.width);
                }
                r0 += n.max(1);
            }
        }
        start += m;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Rust model of `arm::write_p3`'s walk (7 groups of 7 keys, per key
    /// the 3 rows' products into one column of 3, the column pointer 49
    /// floats on) writes the portable loop's transposed P.
    #[test]
    fn write_p3_walk_writes_p_transposed() {
        let n = WINDOW_TOKENS;
        let p: [[f32; WINDOW_TOKENS]; 3] =
            core::array::from_fn(|r| core::array::from_fn(|t| 0.01 * (r * n + t) as f32 + 0.003));
        let inv = [0.7f32, 1.3, 0.11];
        let t1 = 5;
        let mut portable = std::vec![0.0f32; n * n];
        for (r, (row, inv)) in p.iter().zip(inv).enumerate() {
            for (t2, a) in row.iter().enumerate() {
                portable[t2 * n + t1 + r] = a * inv;
            }
        }
        let mut walked = std::vec![0.0f32; n * n];
        let out = &mut walked[t1..];
        let mut column = 0;
        for group in 0..WINDOW {
            for j in 0..7 {
                for r in 0..3 {
                    out[column + r] = p[r][7 * group + j] * inv[r];
                }
                column += 49;
            }
        }
        assert_eq!(column, n * n);
        assert_eq!(walked, portable);
    }

    /// The bias steps (whose Arm assembly runs, per element, `VADD` of the
    /// bias and for the ReLU `VMAXNM` with 0, the instruction `f32::max`
    /// compiles to there) add bias element `i % width` to every row and
    /// clamp at 0, widths a multiple of 8 (the assembly's) or not.
    #[test]
    fn bias_rows_add_the_bias_to_every_row() {
        for width in [3, 8, 24, 29] {
            let bias: std::vec::Vec<f32> = (0..width).map(|i| 0.25 * i as f32 - 1.0).collect();
            let start: std::vec::Vec<f32> = (0..3 * width).map(|i| 0.5 - 0.01 * i as f32).collect();
            let mut sum = start.clone();
            add_bias(&mut sum, &bias);
            let mut relu = start.clone();
            add_bias_relu(&mut relu, &bias);
            for (i, v) in start.iter().enumerate() {
                let expected = v + bias[i % width];
                assert_eq!(sum[i].to_bits(), expected.to_bits(), "width {width} i {i}");
                assert_eq!(
                    relu[i].to_bits(),
                    expected.max(0.0).to_bits(),
                    "width {width} i {i}"
                );
            }
        }
    }

    #[test]
    fn walked_bias_indices_match_the_portable_loop() {
        const HEADS: usize = 4;
        let heads = HEADS;
        let mut seed = 12345u32;
        let mut next = move || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 8) as f32 / (1u32 << 24) as f32 * 20.0 - 10.0
        };
        let mut bias = [0.0f32; 169 * HEADS];
        for b in bias.iter_mut() {
            *b = next();
        }
        for shifted in [false, true] {
            // The last window of a 14 x 14 grid spans all shift regions.
            let (_, region) = window_tokens(1, 1, 14, shifted);
            for h in 0..heads {
                for t1 in [0, 3, 25, 46] {
                    let mut a = [[0.0f32; WINDOW_TOKENS]; 3];
                    for v in a.iter_mut().flatten() {
                        *v = next();
                    }
                    let (mut b, mut c) = (a, a);
                    let (mut ma, mut mb) = ([f32::NEG_INFINITY; 3], [f32::NEG_INFINITY; 3]);
                    let mut mc = mb;
                    bias_mask_max(&bias, heads, h, &region, t1, &mut a, &mut ma);
                    bias_mask_max_portable(&bias, heads, h, &region, t1, &mut b, &mut mb);
                    // The assembly rows' model on the gathered biases.
                    let gathered = gather_head_bias(&bias, heads, h).unwrap();
                    let uniform = region.iter().all(|&r| r == region[0]);
                    assert_eq!(uniform, !shifted);
                    bias_mask_max_by(
                        &gathered,
                        &region,
                        uniform,
                        t1,
                        &mut c,
                        &mut mc,
                        bias_mask_max_row,
                    );
                    for x in [&a, &c] {
                        let same = x
                            .iter()
                            .flatten()
                            .zip(b.iter().flatten())
                            .all(|(x, y)| x.to_bits() == y.to_bits());
                        assert!(same, "{shifted} {h} {t1}");
                    }
                    assert_eq!(ma.map(f32::to_bits), mb.map(f32::to_bits));
                    assert_eq!(mc.map(f32::to_bits), mb.map(f32::to_bits));
                }
            }
        }
    }

    /// A Rust model of `arm::head_sums`: its operations in its order (lane
    /// `l` adds elements `l`, `l + 8`, ... to +0.0, then lane 0 adds the
    /// others in order; `acc + a * b` as `VMLA.F32`, rounded twice).
    #[allow(clippy::type_complexity)]
    fn head_sums_model(
        x: &[f32],
        weights: &[[f32; MAX_EMBED_DIM]; 4],
        n: f32,
    ) -> Option<(f32, f32, [f32; 4])> {
        if x.len() > MAX_EMBED_DIM {
            return None;
        }
        let (mean, var) = row_stats_model(x, n)?;
        let dots = core::array::from_fn(|j| lane_sum_model(x.len(), &|i| x[i] * weights[j][i]));
        Some((mean, var, dots))
    }

    /// The assembly's 8-lane sum of `f(0..c)`: lane `l` adds `f(l)`,
    /// `f(l + 8)`, ... to +0.0, then lane 0 adds the others in order.
    fn lane_sum_model(c: usize, f: &dyn Fn(usize) -> f32) -> f32 {
        let mut acc = [0.0f32; 8];
        for chunk in 0..c / 8 {
            for (l, a) in acc.iter_mut().enumerate() {
                *a += f(chunk * 8 + l);
            }
        }
        acc[1..].iter().fold(acc[0], |t, a| t + a)
    }

    /// A Rust model of `arm::row_stats`: its operations in its order.
    fn row_stats_model(x: &[f32], n: f32) -> Option<(f32, f32)> {
        let c = x.len();
        if c == 0 || !c.is_multiple_of(8) {
            return None;
        }
        let mean = lane_sum_model(c, &|i| x[i]) / n;
        let var = lane_sum_model(c, &|i| (x[i] - mean) * (x[i] - mean)) / n;
        Some((mean, var))
    }

    /// The row-by-row LayerNorm with `arm::row_stats` (through its model)
    /// gives the phased portable loops' bits: the network's widths (8 to
    /// 384, one tile and more), rows of zeros of either sign, rows far from
    /// zero mean; other widths are left to the portable loops.
    #[test]
    fn row_stats_layer_norm_matches_the_portable_loops() {
        let mut next = test_rng(0x9e37_79b9);
        for dim in [5usize, 8, 24, 44, 48, 96, 192, 384] {
            let gain: std::vec::Vec<f32> = (0..dim).map(|_| 1.0 + next(0.5)).collect();
            let bias: std::vec::Vec<f32> = (0..dim).map(|_| next(0.3)).collect();
            let norm = Norm {
                gain: &gain,
                bias: &bias,
            };
            let mut rows = std::vec::Vec::new();
            for r in 0..TILE_ROWS + 3 {
                for _ in 0..dim {
                    rows.push(match r {
                        0 => -0.0,
                        1 => 0.0,
                        _ => next(3.0) + r as f32 * 0.5,
                    });
                }
            }
            let mut by = rows.clone();
            let took = layer_norm_rows_by(&mut by, dim, &norm, 1e-5, row_stats_model);
            assert_eq!(took, dim.is_multiple_of(8), "dim {dim}");
            if !took {
                assert_eq!(by, rows, "dim {dim}: nothing written");
                continue;
            }
            layer_norm_rows(&mut rows, dim, &norm, 1e-5);
            let same = by
                .iter()
                .zip(&rows)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "dim {dim}");
        }
    }

    /// The per-pixel folded heads of `arm::head_sums` (through its model)
    /// give the phased portable loops' bits: widths of whole 8-lane chunks,
    /// rows far from zero mean, rows of zeros of either sign; other widths
    /// are left to the portable loops.
    #[test]
    fn per_pixel_heads_match_the_portable_loops() {
        let mut next = test_rng(0x2545_f491);
        for c in [3usize, 8, 13, 16, 24, 40, 48, 96] {
            let mut weights = [[0.0f32; MAX_EMBED_DIM]; 4];
            for w in weights.iter_mut() {
                for v in &mut w[..c] {
                    *v = next(1.5);
                }
            }
            let heads = FoldedHeads {
                weights,
                weight_sums: core::array::from_fn(|j| weights[j][..c].iter().sum()),
                offsets: [0.1, -0.2, 0.0, 3.0],
                c,
            };
            let mut x = std::vec::Vec::new();
            for r in 0..TILE_ROWS {
                for _ in 0..c {
                    x.push(match r {
                        0 => -0.0,
                        1 => 0.0,
                        _ => next(4.0) + r as f32 * 0.75,
                    });
                }
            }
            let mut model = [[f32::NAN; 4]; TILE_ROWS];
            let took = heads.apply_rows_by(&x, 1e-5, &mut model, head_sums_model);
            assert_eq!(took, c % 8 == 0, "c {c}");
            if !took {
                continue;
            }
            let mut portable = [[0.0f32; 4]; TILE_ROWS];
            heads.apply_rows(&x, 1e-5, &mut portable);
            for (p, (m, v)) in model.iter().zip(&portable).enumerate() {
                assert_eq!(m.map(f32::to_bits), v.map(f32::to_bits), "c {c} pixel {p}");
            }
        }
    }

    #[test]
    fn softmax_exp_is_accurate() {
        let mut worst = 0.0f32;
        let mut x = 0.0f32;
        while x >= EXP_CUTOFF {
            let (fast, exact) = (exp(x), libm::expf(x));
            worst = worst.max(((fast - exact) / exact).abs());
            x -= 0.001_7;
        }
        assert!(worst < 1e-6, "relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(EXP_CUTOFF - 0.001), 0.0);
        assert_eq!(exp(-200.0), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
    }

    /// `arm::exp_row`'s operations (its Rust model) give [`exp`]'s bits on
    /// every `x - max <= 0`: a sweep of the non-positive f32 bit patterns
    /// (with `max` 0: subnormals, -0, -inf and NaN included), and softmax
    /// rows below their largest.
    #[test]
    fn exp_row_model_gives_exp_bits() {
        let mut xs = std::vec::Vec::new();
        let mut bits = 0x8000_0000u32;
        while bits >= 0x8000_0000 {
            xs.push(f32::from_bits(bits));
            bits = match bits.checked_add(997) {
                Some(b) => b,
                None => break,
            };
        }
        xs.extend([
            0.0,
            -0.0,
            f32::NAN,
            -f32::NAN,
            f32::NEG_INFINITY,
            EXP_CUTOFF,
        ]);
        xs.extend((0..200_000).map(|i| -(i as f32) * 0.000_16));
        for chunk in xs.chunks(WINDOW_TOKENS) {
            let mut row = [0.0f32; WINDOW_TOKENS];
            row[..chunk.len()].copy_from_slice(chunk);
            let mut by = row;
            exp_row_model(&mut by, 0.0);
            for (x, e) in row.iter().zip(by) {
                assert_eq!(e.to_bits(), exp(*x - 0.0).to_bits(), "x = {x:e}");
            }
        }
        let mut rng = test_rng(11);
        for _ in 0..2_000 {
            let mut row: [f32; WINDOW_TOKENS] = core::array::from_fn(|_| rng(40.0));
            let max = row.iter().fold(f32::NEG_INFINITY, |m, v| m.max(*v));
            let want: std::vec::Vec<f32> = row.iter().map(|l| exp(l - max)).collect();
            exp_row_model(&mut row, max);
            for (e, w) in row.iter().zip(want) {
                assert_eq!(e.to_bits(), w.to_bits());
            }
        }
    }

    #[test]
    fn lane_sums_match_plain_sums() {
        for len in [0, 1, 7, 8, 9, 49, 200] {
            let v: std::vec::Vec<f32> = (0..len).map(|i| (i as f32 * 0.37).sin()).collect();
            let plain: f32 = v.iter().sum();
            assert!((sum_by(len, |i| v[i]) - plain).abs() < 1e-5);
        }
    }
}
