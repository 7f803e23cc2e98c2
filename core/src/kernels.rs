//! The matrix kernels: the one place where the forward pass multiplies matrices.
//!
//! Every kernel computes `out[i][n] (+)= scale * dot(a[i], w.row(n))` for `m`
//! rows of `a` (row-major, `w.cols` wide) against the rows of a weight matrix
//! stored with its reduction dimension contiguous (see [`Matrix`]). Output rows
//! are `w.rows` wide. The loops are written so that the compiler vectorises
//! them: several rows of `a` share each load of a weight row, accumulators are
//! fixed-size lane arrays.
//!
//! [`Kernels`] is a table of function pointers. [`Kernels::PORTABLE`] compiles
//! for any target (on Cortex-M7 the compiler picks the FPU and DSP instructions
//! the target enables with `-C target-cpu`). On x86-64 the same code is also
//! compiled with AVX2 enabled ([`Kernels::x86_avx2_unchecked`]), and
//! [`Kernels::detect`] picks the fastest set with CPUID. On a Cortex-M with the
//! DSP extension (`cfg(tfgrasp_arm_dsp)`, set by the build script) the int8
//! product runs on `SMLAD` (`Kernels::ARM_DSP`, which `detect` picks there).
//!
//! # The contract: every kernel set computes the portable kernel's bits
//!
//! Every kernel set returns exactly the bits of the portable one, for every
//! precision, so a model gives the same grasps on every machine (a Cortex-M
//! and an x86 host included). The int8 products are exact in i32, so any order
//! does. The float products follow the portable kernel's order: 8 lane
//! accumulators over the reduction dimension (`acc[l] += a * w`, a rounded
//! product then a rounded sum, never a fused multiply-add), the lanes summed
//! in order 0..8 starting from 0.0, then the tail `k % 8` products in order;
//! f16 weights go by chunks of 64 columns, each chunk's sum added to the output.

use half::f16;

use crate::network::Matrix;

/// f32 activations times f32 weights.
pub type GemmF32 = fn(a: &[f32], m: usize, w: &Matrix<'_, f32>, out: &mut [f32], accumulate: bool);
/// f32 activations times f16 weights (converted to f32 in the kernel).
pub type GemmF16 = fn(a: &[f32], m: usize, w: &Matrix<'_, f16>, out: &mut [f32], accumulate: bool);
/// int8 activations (row `i` at scale `a_scales[i]`) times int8 weights (per-row
/// scales), i32 accumulation.
pub type GemmI8 =
    fn(a: &[i8], a_scales: &[f32], m: usize, w: &Matrix<'_, i8>, out: &mut [f32], accumulate: bool);

/// Packs an int8 matrix for a kernel set's products ([`Kernels::packs_i8`]):
/// blocks of `block_rows` rows, into `out` (at least [`Panels::groups_for`]
/// groups); returns the panels' view of `out`.
pub type PackI8 = for<'p> fn(
    w: &Matrix<'_, i8>,
    block_rows: usize,
    out: &'p mut [PanelGroup],
) -> Option<Panels<'p>>;

/// Rows of an int8 matrix per packed panel (the i32 lanes of one AVX-512 vector).
pub const PANEL_ROWS: usize = 16;

/// 64 bytes of packed int8 weights (one AVX-512 vector), 64-byte aligned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(C, align(64))]
pub struct PanelGroup(pub [u8; 64]);

impl PanelGroup {
    /// All zero bytes.
    pub const ZERO: Self = Self([0; 64]);
}

/// An int8 matrix's rows packed once, before any product, for the kernel
/// sets that multiply packed panels (AVX2 and AVX-512 VNNI, which pack the
/// same bytes and read each other's panels): the matrix as blocks
/// of `block_rows` rows (one attention head's rows of `qkv`, one pixel's rows
/// of the final expand, or the whole matrix), each block as
/// `block_rows.div_ceil(16)` panels of 16 rows, each panel `panel_groups`
/// [`PanelGroup`]s: group `g` holds columns `4g..4g + 4` of the panel's 16
/// rows, plus 128 (the kernel's unsigned operand); rows and columns past the
/// matrix's hold 128.
///
/// Only [`Kernels::packs_i8`] makes them, and [`Matrix::row_block`] and
/// [`Matrix::column_block`] keep them where the block starts on a block and
/// a group boundary.
#[derive(Clone, Copy, Debug)]
pub struct Panels<'a> {
    groups: &'a [PanelGroup],
    block_rows: usize,
    panel_groups: usize,
    first_group: usize,
}

impl<'a> Panels<'a> {
    /// Groups a `rows x cols` matrix takes, packed in blocks of `block_rows` rows.
    pub fn groups_for(rows: usize, cols: usize, block_rows: usize) -> usize {
        let block_rows = block_rows.clamp(1, rows.max(1));
        rows.div_ceil(block_rows) * block_rows.div_ceil(PANEL_ROWS) * cols.div_ceil(64) * 16
    }

    /// The panels of rows `lo..hi`, if `lo` starts a block and the rows either
    /// stay within it or the blocks are whole panels.
    pub(crate) fn row_block(self, lo: usize, hi: usize) -> Option<Self> {
        let b = self.block_rows;
        if !lo.is_multiple_of(b) || (hi.saturating_sub(lo) > b && !b.is_multiple_of(PANEL_ROWS)) {
            return None;
        }
        let start = lo / b * b.div_ceil(PANEL_ROWS) * self.panel_groups;
        Some(Self {
            groups: self.groups.get(start..)?,
            ..self
        })
    }

    /// The panels of columns `lo..`, if `lo` starts a group.
    pub(crate) fn column_block(self, lo: usize) -> Option<Self> {
        lo.is_multiple_of(4).then_some(Self {
            first_group: self.first_group + lo / 4,
            ..self
        })
    }
}

impl<'a> Matrix<'a, i8> {
    /// This matrix with `panels` (made from it by [`Kernels::packs_i8`]).
    pub fn with_panels(self, panels: Panels<'a>) -> Self {
        Self {
            panels: Some(panels),
            ..self
        }
    }
}

/// A set of matrix kernels.
#[derive(Clone, Copy)]
pub struct Kernels {
    /// Short name for reports ("portable", "x86-avx2").
    pub name: &'static str,
    /// f32 x f32.
    pub f32: GemmF32,
    /// f32 x f16.
    pub f16: GemmF16,
    /// i8 x i8.
    pub i8: GemmI8,
    /// Packs int8 weights into the panels the int8 product takes, where it
    /// takes packed panels (see [`Panels`]); `None` where it reads the rows as
    /// stored.
    pub packs_i8: Option<PackI8>,
    /// Which build of the forward pass's float steps runs with these kernels.
    float: FloatBuild,
    /// Input rows per pass over the weights of the int8 kernel for a
    /// reduction of `k` (see [`Kernels::i8_pass_rows`]).
    i8_rows: fn(k: usize) -> usize,
}

/// A build of the forward pass's float steps (LayerNorm, quantisation,
/// attention, epilogues): one source compiled for different target features.
/// The compiler never fuses or reorders float operations, so every build
/// gives the same bits; only the vector width differs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum FloatBuild {
    /// Compiled for the target's baseline features.
    Baseline,
    /// Compiled with AVX2 enabled (x86-64; only with kernels that require AVX2).
    #[cfg(target_arch = "x86_64")]
    X86Avx2,
    /// Compiled with AVX-512 F and BW enabled (only with kernels that require them).
    #[cfg(target_arch = "x86_64")]
    X86Avx512,
}

impl core::fmt::Debug for Kernels {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name)
    }
}

impl Default for Kernels {
    fn default() -> Self {
        Self::PORTABLE
    }
}

impl Kernels {
    /// Kernels for any target, compiled for the target's baseline features.
    pub const PORTABLE: Self = Self {
        name: "portable",
        f32: gemm_f32_portable,
        f16: gemm_f16_portable,
        i8: gemm_i8_portable,
        packs_i8: None,
        float: FloatBuild::Baseline,
        i8_rows: |_| ROW_BLOCK,
    };

    /// The build of the forward pass's float steps that runs with these kernels.
    pub(crate) fn float_build(&self) -> FloatBuild {
        self.float
    }

    /// Input rows that the int8 kernel runs per pass over the weights for a
    /// reduction of `k` (the same bits for any rows per call; a product of
    /// `m` rows is cheapest when `m` is a multiple of these): 6 for the DSP
    /// kernel up to `k` = 512, else 4.
    pub(crate) fn i8_pass_rows(&self, k: usize) -> usize {
        (self.i8_rows)(k)
    }
}

/// Rows of `a` that share one pass over a weight row.
const ROW_BLOCK: usize = 4;
/// f32 lanes per accumulator.
const F32_LANES: usize = 8;
/// i8 lanes per accumulator.
const I8_LANES: usize = 16;
/// f16 weights converted to f32 per chunk.
const F16_CHUNK: usize = 64;

#[inline(always)]
fn write(out: &mut f32, value: f32, accumulate: bool) {
    if accumulate {
        *out += value;
    } else {
        *out = value;
    }
}

#[inline(always)]
fn dot_f32_block<const R: usize>(a: [&[f32]; R], w: &[f32]) -> [f32; R] {
    let k = w.len();
    let full = k - k % F32_LANES;
    let mut acc = [[0.0f32; F32_LANES]; R];
    let mut base = 0;
    while base < full {
        let wc = &w[base..base + F32_LANES];
        for r in 0..R {
            let ac = &a[r][base..base + F32_LANES];
            for l in 0..F32_LANES {
                acc[r][l] += ac[l] * wc[l];
            }
        }
        base += F32_LANES;
    }
    let mut sums = [0.0f32; R];
    for r in 0..R {
        let mut s = 0.0;
        for l in 0..F32_LANES {
            s += acc[r][l];
        }
        for kk in full..k {
            s += a[r][kk] * w[kk];
        }
        sums[r] = s;
    }
    sums
}

#[inline(always)]
fn gemm_f32_body(a: &[f32], m: usize, w: &Matrix<'_, f32>, out: &mut [f32], accumulate: bool) {
    let (k, n) = (w.cols, w.rows);
    let rows = |i: usize| &a[i * k..(i + 1) * k];
    for col in 0..n {
        let wr = w.row(col);
        let mut i = 0;
        while i + ROW_BLOCK <= m {
            let s = dot_f32_block([rows(i), rows(i + 1), rows(i + 2), rows(i + 3)], wr);
            for r in 0..ROW_BLOCK {
                write(&mut out[(i + r) * n + col], s[r], accumulate);
            }
            i += ROW_BLOCK;
        }
        while i < m {
            let [s] = dot_f32_block([rows(i)], wr);
            write(&mut out[i * n + col], s, accumulate);
            i += 1;
        }
    }
}

#[inline(always)]
fn gemm_f16_body(a: &[f32], m: usize, w: &Matrix<'_, f16>, out: &mut [f32], accumulate: bool) {
    let (k, n) = (w.cols, w.rows);
    let mut chunk = [0.0f32; F16_CHUNK];
    for col in 0..n {
        let wr = w.row(col);
        if !accumulate {
            for i in 0..m {
                out[i * n + col] = 0.0;
            }
        }
        let mut base = 0;
        while base < k {
            let len = F16_CHUNK.min(k - base);
            for (dst, src) in chunk[..len].iter_mut().zip(&wr[base..base + len]) {
                *dst = src.to_f32();
            }
            let wc = &chunk[..len];
            let mut i = 0;
            while i + ROW_BLOCK <= m {
                let row = |r: usize| &a[(i + r) * k + base..(i + r) * k + base + len];
                let s = dot_f32_block([row(0), row(1), row(2), row(3)], wc);
                for r in 0..ROW_BLOCK {
                    out[(i + r) * n + col] += s[r];
                }
                i += ROW_BLOCK;
            }
            while i < m {
                let [s] = dot_f32_block([&a[i * k + base..i * k + base + len]], wc);
                out[i * n + col] += s;
                i += 1;
            }
            base += len;
        }
    }
}

#[inline(always)]
fn dot_i8_block<const R: usize>(a: [&[i8]; R], w: &[i8]) -> [i32; R] {
    let k = w.len();
    let full = k - k % I8_LANES;
    let mut acc = [[0i32; I8_LANES]; R];
    let mut base = 0;
    while base < full {
        let wc = &w[base..base + I8_LANES];
        for r in 0..R {
            let ac = &a[r][base..base + I8_LANES];
            for l in 0..I8_LANES {
                acc[r][l] += i32::from(ac[l]) * i32::from(wc[l]);
            }
        }
        base += I8_LANES;
    }
    let mut sums = [0i32; R];
    for r in 0..R {
        let mut s = 0;
        for l in 0..I8_LANES {
            s += acc[r][l];
        }
        for kk in full..k {
            s += i32::from(a[r][kk]) * i32::from(w[kk]);
        }
        sums[r] = s;
    }
    sums
}

/// The dot products of a [`DType::I8Pairs`](crate::blob::DType::I8Pairs)
/// weight row `w` (pairs `(w0, w1)` as the i16 `L = 256 w1 + w0`) with the
/// rows `a`, as the DSP kernel computes them: per pair and row, `L * a1 +
/// w0 * (256 a0 - a1)` (the second factor an i16, wrapping), summed wrapping
/// in i32, which is 256 times the dot product (exact while that stays under
/// `2^23` in magnitude: rows of at most `PAIRS_MAX_COLS` values of
/// `[-127, 127]`), shifted back.
#[inline(always)]
fn dot_pairs_block<const R: usize>(a: [&[i8]; R], w: &[i8]) -> [i32; R] {
    let mut sums = [0i32; R];
    for (j, pair) in w.chunks_exact(2).enumerate() {
        let (w0, lane) = (
            i32::from(pair[0]),
            i32::from(i16::from_le_bytes([pair[0] as u8, pair[1] as u8])),
        );
        for (sum, row) in sums.iter_mut().zip(a) {
            let (a0, a1) = (i32::from(row[2 * j]), i32::from(row[2 * j + 1]));
            let low = i32::from((256 * a0 - a1) as i16);
            *sum = sum.wrapping_add(lane * a1).wrapping_add(w0 * low);
        }
    }
    sums.map(|s| s >> 8)
}

/// [`dot_pairs_block`] where `pairs`, else [`dot_i8_block`].
#[inline(always)]
fn dot_block<const R: usize>(a: [&[i8]; R], w: &[i8], pairs: bool) -> [i32; R] {
    if pairs {
        dot_pairs_block(a, w)
    } else {
        dot_i8_block(a, w)
    }
}

#[inline(always)]
fn gemm_i8_body(
    a: &[i8],
    a_scales: &[f32],
    m: usize,
    w: &Matrix<'_, i8>,
    out: &mut [f32],
    accumulate: bool,
) {
    let (k, n) = (w.cols, w.rows);
    let rows = |i: usize| &a[i * k..(i + 1) * k];
    for col in 0..n {
        let wr = w.row(col);
        let w_scale = w.scales[col];
        let mut i = 0;
        while i + ROW_BLOCK <= m {
            let s = dot_block(
                [rows(i), rows(i + 1), rows(i + 2), rows(i + 3)],
                wr,
                w.pairs,
            );
            for r in 0..ROW_BLOCK {
                let scale = a_scales[i + r] * w_scale;
                write(&mut out[(i + r) * n + col], s[r] as f32 * scale, accumulate);
            }
            i += ROW_BLOCK;
        }
        while i < m {
            let [s] = dot_block([rows(i)], wr, w.pairs);
            write(
                &mut out[i * n + col],
                s as f32 * (a_scales[i] * w_scale),
                accumulate,
            );
            i += 1;
        }
    }
}

fn gemm_f32_portable(a: &[f32], m: usize, w: &Matrix<'_, f32>, out: &mut [f32], acc: bool) {
    gemm_f32_body(a, m, w, out, acc)
}

fn gemm_f16_portable(a: &[f32], m: usize, w: &Matrix<'_, f16>, out: &mut [f32], acc: bool) {
    gemm_f16_body(a, m, w, out, acc)
}

fn gemm_i8_portable(a: &[i8], s: &[f32], m: usize, w: &Matrix<'_, i8>, out: &mut [f32], acc: bool) {
    gemm_i8_body(a, s, m, w, out, acc)
}

/// Runs `block(i, rows, col, cols)` over tiles of `R` input rows by `C` weight
/// rows, the last ones in each direction smaller.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn tiles<const R: usize, const C: usize>(
    m: usize,
    n: usize,
    mut block: impl FnMut(usize, usize, usize, usize),
) {
    let mut col = 0;
    while col < n {
        let cc = C.min(n - col);
        let mut i = 0;
        while i < m {
            let rr = R.min(m - i);
            block(i, rr, col, cc);
            i += rr;
        }
        col += cc;
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! AVX2 micro-kernels: blocks of 4 input rows x 2 weight rows, reduction
    //! dimension contiguous in both, horizontal sums once per block.
    //!
    //! int8 widens 16 values to i16 and multiplies pairs into i32 lanes
    //! (`vpmaddwd`, no saturation possible: |i8 x i8| x 2 < 2^15 x 2), so the
    //! i32 sums are exact and equal the portable kernel's bit for bit.
    //!
    //! With packed [`Panels`] (the VNNI kernel's layout, packed by
    //! [`pack_entry`] with the same bytes) int8 runs in outer-product form
    //! instead: the input rows are widened to i16 once per call (padded with
    //! zeros to a multiple of 4), and for each half panel (8 output columns)
    //! each group's two 16-byte halves are zero-extended to i16 (`w + 128`,
    //! 4 columns x 4 reduction steps each); each input row broadcasts its 4
    //! widened values of the group and two `vpmaddwd` add them into the
    //! row's two accumulators (lanes: column, pair of steps). 4 rows per
    //! register block; one horizontal add per row and block pairs the lanes
    //! into the 8 columns' sums, from which the offset's `128 * sum(a[r])` is
    //! subtracted, as in the VNNI kernel (exact in i32), then the same float
    //! epilogue as the portable kernel, 8 lanes at a time.

    use core::arch::x86_64::*;
    use core::mem::MaybeUninit;

    use super::*;
    use crate::config::{MAX_EMBED_DIM, MLP_RATIO, STAGES};

    /// Input rows per block.
    const R: usize = 4;
    /// Weight rows per block.
    const C: usize = 2;

    #[inline(always)]
    fn hsum_epi32(v: __m256i) -> i32 {
        // SAFETY: only called from functions compiled with AVX2 enabled.
        unsafe {
            let s = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1));
            let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b01_00_11_10));
            let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b10_11_00_01));
            _mm_cvtsi128_si32(s)
        }
    }

    /// The lanes of `v` summed in order 0..8 from 0.0, as the portable kernel does.
    #[inline(always)]
    fn lane_sum_ps(v: __m256) -> f32 {
        let mut lanes = [0.0f32; 8];
        // SAFETY: only called from functions compiled with AVX2 enabled; the
        // store writes the 8 floats of `lanes`.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), v) };
        let mut s = 0.0;
        for l in lanes {
            s += l;
        }
        s
    }

    /// [`lane_sum_ps`] of 8 vectors at once: lane `j` of the result is the
    /// lanes of `v[j]` summed in order 0..8 from 0.0. An 8 x 8 transpose
    /// puts lane `l` of every vector in one register, then 8 vertical adds
    /// perform each vector's sums in the same order.
    ///
    /// # Safety
    /// AVX2 must be available.
    #[inline(always)]
    unsafe fn lane_sums8_ps(v: [__m256; 8]) -> __m256 {
        // SAFETY: register operations only; AVX2 is enabled by the caller.
        unsafe {
            // t[2p]: lanes 0, 1 | 4, 5 of v[2p] and v[2p + 1] interleaved;
            // t[2p + 1]: lanes 2, 3 | 6, 7.
            let t: [__m256; 8] = core::array::from_fn(|i| {
                let (a, b) = (v[i & !1], v[i | 1]);
                if i % 2 == 0 {
                    _mm256_unpacklo_ps(a, b)
                } else {
                    _mm256_unpackhi_ps(a, b)
                }
            });
            // u[4h + l]: lane l | lane l + 4 of v[4h..4h + 4].
            let u: [__m256; 8] = core::array::from_fn(|i| {
                let (h, l) = (i / 4, i % 4);
                let (a, b) = (t[4 * h + l / 2], t[4 * h + 2 + l / 2]);
                if l % 2 == 0 {
                    _mm256_shuffle_ps::<0b01_00_01_00>(a, b)
                } else {
                    _mm256_shuffle_ps::<0b11_10_11_10>(a, b)
                }
            });
            let mut s = _mm256_setzero_ps();
            for l in 0..8 {
                let row = if l < 4 {
                    _mm256_permute2f128_ps::<0x20>(u[l], u[4 + l])
                } else {
                    _mm256_permute2f128_ps::<0x31>(u[l - 4], u[l])
                };
                s = _mm256_add_ps(s, row);
            }
            s
        }
    }

    /// Dot products of `RR` rows of `a` with `CC` weight rows, each `k` long.
    ///
    /// # Safety
    /// AVX2 must be available, and every pointer must be valid for `k` reads.
    #[inline(always)]
    unsafe fn dot_i8<const RR: usize, const CC: usize>(
        a: [*const i8; RR],
        w: [*const i8; CC],
        k: usize,
    ) -> [[i32; CC]; RR] {
        // SAFETY (whole body): loads stay below `k` elements from each pointer,
        // which the caller guarantees are readable; AVX2 is enabled.
        unsafe {
            let mut acc = [[_mm256_setzero_si256(); CC]; RR];
            let mut p = 0;
            while p + 16 <= k {
                let mut wv = [_mm256_setzero_si256(); CC];
                for c in 0..CC {
                    wv[c] = _mm256_cvtepi8_epi16(_mm_loadu_si128(w[c].add(p).cast()));
                }
                for r in 0..RR {
                    let av = _mm256_cvtepi8_epi16(_mm_loadu_si128(a[r].add(p).cast()));
                    for c in 0..CC {
                        acc[r][c] = _mm256_add_epi32(acc[r][c], _mm256_madd_epi16(av, wv[c]));
                    }
                }
                p += 16;
            }
            let mut out = [[0i32; CC]; RR];
            for r in 0..RR {
                for c in 0..CC {
                    out[r][c] = hsum_epi32(acc[r][c]);
                }
            }
            while p < k {
                for r in 0..RR {
                    for c in 0..CC {
                        out[r][c] += i32::from(*a[r].add(p)) * i32::from(*w[c].add(p));
                    }
                }
                p += 1;
            }
            out
        }
    }

    /// As [`dot_i8`] for f32 inputs and weights loaded by `load` (f32 or f16),
    /// in the portable kernel's order and roundings (see the module docs): per
    /// lane a product then a sum (no FMA), lanes summed in order, then the tail.
    ///
    /// # Safety
    /// AVX2 (and F16C for f16) must be available, and every pointer must be
    /// valid for `k` reads.
    #[inline(always)]
    unsafe fn dot_f32<W: Copy, const RR: usize, const CC: usize>(
        a: [*const f32; RR],
        w: [*const W; CC],
        k: usize,
        load8: impl Fn(*const W) -> __m256,
        load1: impl Fn(W) -> f32,
    ) -> [[f32; CC]; RR] {
        // SAFETY (whole body): as for `dot_i8`.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); CC]; RR];
            let mut p = 0;
            while p + 8 <= k {
                let mut wv = [_mm256_setzero_ps(); CC];
                for c in 0..CC {
                    wv[c] = load8(w[c].add(p));
                }
                for r in 0..RR {
                    let av = _mm256_loadu_ps(a[r].add(p));
                    for c in 0..CC {
                        acc[r][c] = _mm256_add_ps(acc[r][c], _mm256_mul_ps(av, wv[c]));
                    }
                }
                p += 8;
            }
            let mut out = [[0.0f32; CC]; RR];
            if RR * CC == 8 {
                let mut sums = [0.0f32; 8];
                let v = lane_sums8_ps(core::array::from_fn(|j| acc[j / CC][j % CC]));
                _mm256_storeu_ps(sums.as_mut_ptr(), v);
                for (j, sum) in sums.into_iter().enumerate() {
                    out[j / CC][j % CC] = sum;
                }
            } else {
                for r in 0..RR {
                    for c in 0..CC {
                        out[r][c] = lane_sum_ps(acc[r][c]);
                    }
                }
            }
            while p < k {
                for r in 0..RR {
                    for c in 0..CC {
                        out[r][c] += *a[r].add(p) * load1(*w[c].add(p));
                    }
                }
                p += 1;
            }
            out
        }
    }

    /// Checks the slices cover everything a product reads and writes.
    fn covers<A, W>(a: &[A], m: usize, w: &Matrix<'_, W>, out: &[f32]) -> bool {
        let (k, n) = (w.cols, w.rows);
        a.len() >= m * k && out.len() >= m * n && (n == 0 || w.data.len() >= (n - 1) * w.stride + k)
    }

    #[target_feature(enable = "avx2,fma")]
    unsafe fn gemm_i8_avx2(
        a: &[i8],
        s: &[f32],
        m: usize,
        w: &Matrix<'_, i8>,
        out: &mut [f32],
        acc: bool,
    ) {
        if !covers(a, m, w, out) || s.len() < m || w.scales.len() < w.rows {
            return gemm_i8_body(a, s, m, w, out, acc);
        }
        let (k, n) = (w.cols, w.rows);
        tiles::<R, C>(m, n, |i, rr, col, cc| {
            macro_rules! dot {
                ($r:literal, $c:literal) => {
                    || {
                        // SAFETY: `covers` checked rows i..i+rr of `a` and weight rows
                        // col..col+cc are in bounds for k elements; AVX2 is enabled here.
                        unsafe {
                            dot_i8::<$r, $c>(
                                core::array::from_fn(|r| a.as_ptr().add((i + r) * k)),
                                core::array::from_fn(|c| w.data.as_ptr().add((col + c) * w.stride)),
                                k,
                            )
                        }
                    }
                };
            }
            let mut emit = |sums: &[[i32; 2]], cols: usize| {
                for (r, row) in sums.iter().enumerate() {
                    for c in 0..cols {
                        let v = row[c] as f32 * (s[i + r] * w.scales[col + c]);
                        write(&mut out[(i + r) * n + col + c], v, acc);
                    }
                }
            };
            match (rr, cc) {
                (4, 2) => emit(&dot!(4, 2)(), 2),
                (3, 2) => emit(&dot!(3, 2)(), 2),
                (2, 2) => emit(&dot!(2, 2)(), 2),
                (1, 2) => emit(&dot!(1, 2)(), 2),
                (4, _) => emit(&dot!(4, 1)().map(|[x]| [x, 0]), 1),
                (3, _) => emit(&dot!(3, 1)().map(|[x]| [x, 0]), 1),
                (2, _) => emit(&dot!(2, 1)().map(|[x]| [x, 0]), 1),
                _ => emit(&dot!(1, 1)().map(|[x]| [x, 0]), 1),
            }
        });
    }

    /// `chunk` is the reduction length of one pass: `k` for f32 weights, whose
    /// sums are written (or added) once; [`F16_CHUNK`] for f16 weights, where
    /// the output starts at 0 (unless accumulating) and each chunk's sum is
    /// added, as in the portable f16 kernel.
    #[target_feature(enable = "avx2,fma,f16c")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn gemm_float_avx2<W: Copy>(
        a: &[f32],
        m: usize,
        w: &Matrix<'_, W>,
        out: &mut [f32],
        acc: bool,
        chunk: Option<usize>,
        load8: impl Fn(*const W) -> __m256 + Copy,
        load1: impl Fn(W) -> f32 + Copy,
    ) {
        let (k, n) = (w.cols, w.rows);
        if chunk.is_some() && !acc {
            for v in &mut out[..m * n] {
                *v = 0.0;
            }
        }
        tiles::<R, C>(m, n, |i, rr, col, cc| {
            let mut base = 0;
            loop {
                let len = chunk.map_or(k, |c| c.min(k - base));
                macro_rules! dot {
                    ($r:literal, $c:literal) => {
                        || {
                            // SAFETY: the caller checked `covers`: rows i..i+rr of `a` and
                            // weight rows col..col+cc hold k elements, of which this pass
                            // reads base..base+len; AVX2 and F16C are enabled here.
                            unsafe {
                                dot_f32::<W, $r, $c>(
                                    core::array::from_fn(|r| a.as_ptr().add((i + r) * k + base)),
                                    core::array::from_fn(|c| {
                                        w.data.as_ptr().add((col + c) * w.stride + base)
                                    }),
                                    len,
                                    load8,
                                    load1,
                                )
                            }
                        }
                    };
                }
                let mut emit = |sums: &[[f32; 2]], cols: usize| {
                    for (r, row) in sums.iter().enumerate() {
                        for c in 0..cols {
                            let o = &mut out[(i + r) * n + col + c];
                            write(o, row[c], acc || chunk.is_some());
                        }
                    }
                };
                match (rr, cc) {
                    (4, 2) => emit(&dot!(4, 2)(), 2),
                    (3, 2) => emit(&dot!(3, 2)(), 2),
                    (2, 2) => emit(&dot!(2, 2)(), 2),
                    (1, 2) => emit(&dot!(1, 2)(), 2),
                    (4, _) => emit(&dot!(4, 1)().map(|[x]| [x, 0.0]), 1),
                    (3, _) => emit(&dot!(3, 1)().map(|[x]| [x, 0.0]), 1),
                    (2, _) => emit(&dot!(2, 1)().map(|[x]| [x, 0.0]), 1),
                    _ => emit(&dot!(1, 1)().map(|[x]| [x, 0.0]), 1),
                }
                base += len;
                if base >= k {
                    break;
                }
            }
        });
    }

    pub(super) fn f32_entry(a: &[f32], m: usize, w: &Matrix<'_, f32>, out: &mut [f32], acc: bool) {
        if !covers(a, m, w, out) {
            return gemm_f32_body(a, m, w, out, acc);
        }
        // SAFETY: this entry is only reachable through `Kernels::x86_avx2_unchecked`,
        // whose caller guarantees that the CPU supports AVX2, FMA and F16C; the
        // loads are in bounds (`covers`).
        unsafe { gemm_float_avx2(a, m, w, out, acc, None, |p| _mm256_loadu_ps(p), |v| v) }
    }

    pub(super) fn f16_entry(a: &[f32], m: usize, w: &Matrix<'_, f16>, out: &mut [f32], acc: bool) {
        if !covers(a, m, w, out) {
            return gemm_f16_body(a, m, w, out, acc);
        }
        // SAFETY: as for `f32_entry`; `f16` is `repr(transparent)` over `u16`, so
        // eight of them are one 128-bit load for `vcvtph2ps`.
        unsafe {
            gemm_float_avx2(
                a,
                m,
                w,
                out,
                acc,
                Some(F16_CHUNK),
                |p| _mm256_cvtph_ps(_mm_loadu_si128(p.cast())),
                |v: f16| v.to_f32(),
            )
        }
    }

    pub(super) fn i8_entry(
        a: &[i8],
        s: &[f32],
        m: usize,
        w: &Matrix<'_, i8>,
        out: &mut [f32],
        acc: bool,
    ) {
        let (k, n) = (w.cols, w.rows);
        if w.pairs {
            return gemm_i8_body(a, s, m, w, out, acc);
        }
        // Each panel the loop reads lies inside the packed groups (as in the
        // VNNI kernel's check).
        let panels_cover = |p: &Panels<'_>| {
            (n <= p.block_rows || p.block_rows.is_multiple_of(PANEL))
                && (n == 0
                    || ((n - 1) / PANEL * p.panel_groups + p.first_group + k.div_ceil(4)
                        <= p.groups.len()))
        };
        if let Some(p) = w.panels.as_ref() {
            if k <= MAX_K
                && a.len() >= m * k
                && out.len() >= m * n
                && s.len() >= m
                && w.scales.len() >= n
                && panels_cover(p)
            {
                // SAFETY: as for `f32_entry` (AVX2 and FMA); the bounds the
                // panel product reads and writes were checked above.
                return unsafe { gemm_i8_panels(a, s, m, w, p, out, acc) };
            }
        }
        // SAFETY: as for `f32_entry`; bounds are checked inside.
        unsafe { gemm_i8_avx2(a, s, m, w, out, acc) }
    }

    /// Output columns per packed panel.
    const PANEL: usize = PANEL_ROWS;
    /// Output columns per half panel (i32 lanes of one vector).
    const HALF: usize = 8;
    /// Input rows per register block of the panel product (two accumulators each).
    const ROWS: usize = 4;
    /// The longest reduction the packer takes (as the VNNI kernel's).
    const MAX_K: usize = MLP_RATIO * (MAX_EMBED_DIM << (STAGES - 1));
    /// i16 elements of the widened input rows' scratch (at least 4 rows of `MAX_K`).
    const SCRATCH: usize = 4 * MAX_K;
    /// The most input rows widened together.
    const CHUNK_ROWS: usize = 64;

    /// Packs `w` in blocks of `block_rows` rows into `out`: the bytes of the
    /// VNNI kernel's packing (see [`Panels`]: group `g` of a panel holds
    /// `w[c][4g..4g + 4] + 128` of its 16 rows `c`, 128 past the matrix;
    /// rows past a block repeat its last row of the panel), so that either
    /// product reads the other's panels. `None` if `out` is too short or a
    /// row is longer than the kernels take.
    pub(super) fn pack_entry<'p>(
        w: &Matrix<'_, i8>,
        block_rows: usize,
        out: &'p mut [PanelGroup],
    ) -> Option<Panels<'p>> {
        let (rows, k) = (w.rows, w.cols);
        let block_rows = block_rows.clamp(1, rows.max(1));
        let needed = Panels::groups_for(rows, k, block_rows);
        if w.pairs
            || k > MAX_K
            || out.len() < needed
            || (rows > 0 && w.data.len() < (rows - 1) * w.stride + k)
        {
            return None;
        }
        let panel_groups = k.div_ceil(64) * 16;
        let mut at = 0;
        for b0 in (0..rows).step_by(block_rows) {
            let block_end = (b0 + block_rows).min(rows);
            for p0 in (b0..b0 + block_rows).step_by(PANEL) {
                let last = (p0 + PANEL).min(block_end).max(p0 + 1) - 1;
                let panel = &mut out[at..at + panel_groups];
                for c in 0..PANEL {
                    let row = w.row((p0 + c).min(last).min(rows - 1));
                    for (g, group) in panel.iter_mut().enumerate() {
                        for j in 0..4 {
                            let v = row.get(4 * g + j).copied().unwrap_or(0);
                            group.0[4 * c + j] = (v as u8) ^ 0x80;
                        }
                    }
                }
                at += panel_groups;
            }
        }
        Some(Panels {
            groups: &out[..needed],
            block_rows,
            panel_groups,
            first_group: 0,
        })
    }

    /// Widens row `a` (`k` values) to i16 at `dst`, zeros up to `kp`;
    /// returns `128 * sum(a)`, the offset the unsigned panels add.
    ///
    /// # Safety
    /// AVX2 must be available; `a` valid for `k` reads, `dst` for `kp >= k` writes.
    #[inline(always)]
    unsafe fn widen(a: *const i8, k: usize, kp: usize, dst: *mut i16) -> i32 {
        // SAFETY (whole body): loads below `k`, stores below `kp`.
        unsafe {
            let ones = _mm256_set1_epi16(1);
            let mut sum = _mm256_setzero_si256();
            let mut p = 0;
            while p + 16 <= k {
                let v = _mm256_cvtepi8_epi16(_mm_loadu_si128(a.add(p).cast()));
                _mm256_storeu_si256(dst.add(p).cast(), v);
                sum = _mm256_add_epi32(sum, _mm256_madd_epi16(v, ones));
                p += 16;
            }
            let mut total = hsum_epi32(sum);
            while p < k {
                let v = i16::from(*a.add(p));
                *dst.add(p) = v;
                total += i32::from(v);
                p += 1;
            }
            while p < kp {
                *dst.add(p) = 0;
                p += 1;
            }
            total << 7
        }
    }

    /// `RR` widened input rows (`aw[r]`, `4 * groups` values each) times the
    /// half panel at `half` (group `g` at `half + 64 g`), finished into
    /// `out` (row `r` at `out + r * n`, the first `cols` columns).
    ///
    /// # Safety
    /// AVX2 must be available; each `aw[r]` valid for `4 * groups` reads,
    /// `half` for 32 bytes at each of the `groups` groups (16-byte aligned);
    /// `out + r * n` valid for reads and writes of `cols <= 8` floats, each `r < RR`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn half_block<const RR: usize>(
        aw: [*const i16; RR],
        groups: usize,
        half: *const u8,
        corr: [i32; RR],
        a_scales: [f32; RR],
        w_scales: __m256,
        (cols, mask): (usize, __m256i),
        out: *mut f32,
        n: usize,
        accumulate: bool,
    ) {
        // SAFETY (whole body): as documented.
        unsafe {
            let mut acc = [[_mm256_setzero_si256(); 2]; RR];
            for g in 0..groups {
                let gp = half.add(64 * g);
                let w0 = _mm256_cvtepu8_epi16(_mm_load_si128(gp.cast()));
                let w1 = _mm256_cvtepu8_epi16(_mm_load_si128(gp.add(16).cast()));
                for r in 0..RR {
                    let av = _mm256_set1_epi64x(aw[r].add(4 * g).cast::<i64>().read_unaligned());
                    acc[r][0] = _mm256_add_epi32(acc[r][0], _mm256_madd_epi16(w0, av));
                    acc[r][1] = _mm256_add_epi32(acc[r][1], _mm256_madd_epi16(w1, av));
                }
            }
            for r in 0..RR {
                // Lanes [c0 c1 c4 c5 | c2 c3 c6 c7], then in column order.
                let pairs = _mm256_hadd_epi32(acc[r][0], acc[r][1]);
                let sums = _mm256_permute4x64_epi64::<0b11_01_10_00>(pairs);
                let sum = _mm256_sub_epi32(sums, _mm256_set1_epi32(corr[r]));
                let scale = _mm256_mul_ps(_mm256_set1_ps(a_scales[r]), w_scales);
                let v = _mm256_mul_ps(_mm256_cvtepi32_ps(sum), scale);
                let dst = out.add(r * n);
                if cols == HALF {
                    let v = if accumulate {
                        _mm256_add_ps(_mm256_loadu_ps(dst), v)
                    } else {
                        v
                    };
                    _mm256_storeu_ps(dst, v);
                } else {
                    let v = if accumulate {
                        _mm256_add_ps(_mm256_maskload_ps(dst, mask), v)
                    } else {
                        v
                    };
                    _mm256_maskstore_ps(dst, mask, v);
                }
            }
        }
    }

    /// The int8 product on packed panels (see the module docs).
    ///
    /// # Safety
    /// AVX2 and FMA must be available; the bounds `i8_entry` checks for
    /// panels must hold.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn gemm_i8_panels(
        a: &[i8],
        s: &[f32],
        m: usize,
        w: &Matrix<'_, i8>,
        p: &Panels<'_>,
        out: &mut [f32],
        acc: bool,
    ) {
        let (k, n) = (w.cols, w.rows);
        let groups = k.div_ceil(4);
        let kp = 4 * groups;
        let chunk = (SCRATCH / kp.max(1)).clamp(1, CHUNK_ROWS);
        let mut scratch = MaybeUninit::<[i16; SCRATCH]>::uninit();
        let aw = scratch.as_mut_ptr().cast::<i16>();
        let (a_ptr, out_ptr) = (a.as_ptr(), out.as_mut_ptr());
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mut i0 = 0;
        while i0 < m {
            let mm = chunk.min(m - i0);
            let mut corr = [0i32; CHUNK_ROWS];
            for (r, c) in corr[..mm].iter_mut().enumerate() {
                // SAFETY: `i8_entry` checked that the m rows of `a` hold k
                // elements; the scratch holds `chunk` rows of `kp`.
                *c = unsafe { widen(a_ptr.add((i0 + r) * k), k, kp, aw.add(r * kp)) };
            }
            for col in (0..n).step_by(HALF) {
                let cols = HALF.min(n - col);
                let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(cols as i32), lane);
                // SAFETY: `i8_entry` checked that the panels cover every
                // group of the n columns (this half panel's 32 bytes of each
                // of its `groups` groups; groups are 64-byte aligned) and that
                // the scales cover n (the masked load reads `cols` of them).
                let (half, w_scales) = unsafe {
                    let panel = p
                        .groups
                        .as_ptr()
                        .add(col / PANEL * p.panel_groups + p.first_group)
                        .cast::<u8>();
                    (
                        panel.add(4 * (col % PANEL)),
                        _mm256_maskload_ps(w.scales.as_ptr().add(col), mask),
                    )
                };
                let mut i = 0;
                while i < mm {
                    let rr = ROWS.min(mm - i);
                    let row = |r: usize| r.min(rr - 1);
                    // SAFETY: rows i..i + rr of the widened chunk hold kp
                    // values; `out` rows i0 + i..i0 + i + rr hold n elements
                    // (`i8_entry`), of which columns col..col + cols are written.
                    unsafe {
                        let o = out_ptr.add((i0 + i) * n + col);
                        macro_rules! block {
                            ($r:literal) => {
                                half_block::<$r>(
                                    core::array::from_fn(|r| {
                                        aw.add((i + row(r)) * kp).cast_const()
                                    }),
                                    groups,
                                    half,
                                    core::array::from_fn(|r| corr[i + row(r)]),
                                    core::array::from_fn(|r| s[i0 + i + row(r)]),
                                    w_scales,
                                    (cols, mask),
                                    o,
                                    n,
                                    acc,
                                )
                            };
                        }
                        match rr {
                            4 => block!(4),
                            3 => block!(3),
                            2 => block!(2),
                            _ => block!(1),
                        }
                    }
                    i += rr;
                }
            }
            i0 += mm;
        }
    }
}

/// The 16 x 16 dword transpose of the VNNI kernel's weight packing, shared
/// with the AVX-512 window attention's key transpose.
#[cfg(target_arch = "x86_64")]
pub(crate) use x86_vnni::transpose16;

#[cfg(target_arch = "x86_64")]
mod x86_vnni {
    //! AVX-512 VNNI int8 kernel in outer-product form. For each panel of 16
    //! weight rows (output columns), the panel is packed once per call into a
    //! scratch on the stack as groups of 4 reduction steps: group `g` is one
    //! vector holding `w[c][4g..4g + 4]` for the 16 columns `c`, offset by 128
    //! to make it unsigned. Each input row then broadcasts its 4 bytes of the
    //! group and one `vpdpbusd` adds 16 columns' worth of 4 products into the
    //! row's accumulator: no horizontal sums, one accumulator per row, 8 rows
    //! per register block. The offset adds `128 * sum(a[r])` to every column
    //! of row `r`, subtracted in the epilogue (computed once per row and call).
    //! Sums stay exact in i32 (at most 3072 * 255 * 128 < 2^31), so results
    //! equal the portable kernel's bit for bit; the epilogue performs the same
    //! float operations (`sum as f32 * (a_scale * w_scale)`, then store or
    //! add), 16 lanes at a time.

    use core::arch::x86_64::*;
    use core::mem::MaybeUninit;

    use super::*;
    use crate::config::{MAX_EMBED_DIM, MLP_RATIO, STAGES};

    /// Output columns per panel (i32 lanes of one vector).
    const PANEL: usize = 16;
    /// Input rows per register block (one accumulator each).
    const ROWS: usize = 8;
    /// Input rows whose offsets are computed together, before the panels.
    const GROUP: usize = 64;
    /// The longest reduction the panel scratch holds: the widest hidden layer
    /// of any supported model (longer ones take the portable kernel).
    pub(super) const MAX_K: usize = MLP_RATIO * (MAX_EMBED_DIM << (STAGES - 1));
    /// Groups of 4 reduction steps in the scratch (`MAX_K` is a multiple of 64,
    /// the packing granule).
    const MAX_GROUPS: usize = MAX_K / 4;
    const _: () = assert!(MAX_K.is_multiple_of(64));

    /// The mask of the first `n` bytes of a 64-byte chunk.
    #[inline(always)]
    fn byte_mask(n: usize) -> __mmask64 {
        if n >= 64 {
            !0
        } else {
            (1u64 << n) - 1
        }
    }

    /// Transposes 16 vectors of 16 dwords: lane `c` of result `g` is lane `g`
    /// of input `c` (data movement only).
    ///
    /// # Safety
    /// AVX-512 F must be available.
    #[inline(always)]
    pub(crate) unsafe fn transpose16(r: [__m512i; 16]) -> [__m512i; 16] {
        // SAFETY: register operations only; AVX-512 F is enabled by the caller.
        unsafe {
            // Per 128-bit lane: t[2i] = [a0 b0 a1 b1], t[2i+1] = [a2 b2 a3 b3].
            let t: [__m512i; 16] = core::array::from_fn(|i| {
                let (a, b) = (r[i & !1], r[i | 1]);
                if i % 2 == 0 {
                    _mm512_unpacklo_epi32(a, b)
                } else {
                    _mm512_unpackhi_epi32(a, b)
                }
            });
            // v[4j + e]: lane L holds dword 4L + e of rows 4j..4j + 4.
            let v: [__m512i; 16] = core::array::from_fn(|i| {
                let (j, e) = (i / 4, i % 4);
                let (a, b) = (t[4 * j + (e >> 1)], t[4 * j + 2 + (e >> 1)]);
                if e % 2 == 0 {
                    _mm512_unpacklo_epi64(a, b)
                } else {
                    _mm512_unpackhi_epi64(a, b)
                }
            });
            // 4 x 4 transposes of 128-bit lanes, one per e.
            let mut out = [_mm512_setzero_si512(); 16];
            for e in 0..4 {
                let (v0, v1, v2, v3) = (v[e], v[4 + e], v[8 + e], v[12 + e]);
                let x0 = _mm512_shuffle_i32x4(v0, v1, 0b10_00_10_00);
                let x1 = _mm512_shuffle_i32x4(v0, v1, 0b11_01_11_01);
                let y0 = _mm512_shuffle_i32x4(v2, v3, 0b10_00_10_00);
                let y1 = _mm512_shuffle_i32x4(v2, v3, 0b11_01_11_01);
                out[e] = _mm512_shuffle_i32x4(x0, y0, 0b10_00_10_00);
                out[8 + e] = _mm512_shuffle_i32x4(x0, y0, 0b11_01_11_01);
                out[4 + e] = _mm512_shuffle_i32x4(x1, y1, 0b10_00_10_00);
                out[12 + e] = _mm512_shuffle_i32x4(x1, y1, 0b11_01_11_01);
            }
            out
        }
    }

    /// Packs 16 weight rows into `panel`: group `g` holds bytes `4g..4g + 4`
    /// of each row, plus 128 (bytes past `k` hold 128 and meet zero inputs).
    ///
    /// # Safety
    /// AVX-512 F, BW and VNNI must be available; each pointer of `w` valid for
    /// `k` reads; `panel` valid for `k.div_ceil(64) * 16` writes, `k <= MAX_K`.
    #[inline(always)]
    unsafe fn pack(w: &[*const i8; PANEL], k: usize, panel: *mut __m512i) {
        // SAFETY (whole body): masked loads read only the first `k` bytes of
        // each pointer; writes stay within the documented range.
        unsafe {
            let offset = _mm512_set1_epi8(-128);
            let mut p = 0;
            while p < k {
                let mask = byte_mask(k - p);
                let rows: [__m512i; 16] = core::array::from_fn(|c| {
                    _mm512_xor_si512(_mm512_maskz_loadu_epi8(mask, w[c].add(p)), offset)
                });
                for (g, v) in transpose16(rows).into_iter().enumerate() {
                    _mm512_store_si512(panel.add(p / 4 + g), v);
                }
                p += 64;
            }
        }
    }

    /// [`pack`] with the features it needs enabled, for packing outside a product.
    ///
    /// # Safety
    /// As for [`pack`].
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    unsafe fn pack_panel(w: &[*const i8; PANEL], k: usize, panel: *mut __m512i) {
        // SAFETY: as documented.
        unsafe { pack(w, k, panel) }
    }

    /// `128 * sum(a[..k])`, the offset the unsigned panel adds to each column.
    ///
    /// # Safety
    /// AVX-512 F, BW and VNNI must be available; `a` valid for `k` reads.
    #[inline(always)]
    unsafe fn row_offset(a: *const i8, k: usize) -> i32 {
        // SAFETY (whole body): masked loads read only the first `k` bytes.
        unsafe {
            let ones = _mm512_set1_epi8(1);
            let mut acc = _mm512_setzero_si512();
            let mut p = 0;
            while p < k {
                let av = _mm512_maskz_loadu_epi8(byte_mask(k - p), a.add(p));
                acc = _mm512_dpbusd_epi32(acc, ones, av);
                p += 64;
            }
            _mm512_reduce_add_epi32(acc) << 7
        }
    }

    /// Input bytes `4g..4g + 4` of a row as one little-endian dword, the
    /// bytes past `k` zero.
    ///
    /// # Safety
    /// `a` valid for `k` reads, `4g < k`.
    #[inline(always)]
    unsafe fn group(a: *const i8, g: usize, k: usize) -> i32 {
        let mut bytes = [0u8; 4];
        for (j, b) in bytes.iter_mut().enumerate().take(k - 4 * g) {
            // SAFETY: `4g + j < k`.
            *b = unsafe { *a.add(4 * g + j) } as u8;
        }
        i32::from_le_bytes(bytes)
    }

    /// Where one register block's results go.
    struct Epilogue {
        /// `128 * sum(a[r])` of each row of the block.
        corr: [i32; ROWS],
        /// Each row's input scale.
        a_scales: [f32; ROWS],
        /// The panel's weight scales (zero past the last column).
        w_scales: __m512,
        /// The panel's valid columns.
        cols: __mmask16,
        accumulate: bool,
    }

    /// `RR` input rows times one packed panel, finished into `out` (row `r` at
    /// `out + r * n`).
    ///
    /// # Safety
    /// AVX-512 F, BW and VNNI must be available; each pointer of `a` valid for
    /// `k` reads; `panel` holds the packed groups of `k`; `out + r * n` valid
    /// for reads and writes of the columns in `e.cols`, for each `r < RR`.
    #[inline(always)]
    unsafe fn rows<const RR: usize>(
        a: [*const i8; RR],
        k: usize,
        panel: *const __m512i,
        e: &Epilogue,
        out: *mut f32,
        n: usize,
    ) {
        // SAFETY (whole body): as documented; unaligned 4-byte reads stay
        // within the first `k` bytes of each row.
        unsafe {
            let mut acc = [_mm512_setzero_si512(); RR];
            let full = k / 4;
            for g in 0..full {
                let pv = _mm512_load_si512(panel.add(g));
                for r in 0..RR {
                    let av = _mm512_set1_epi32(a[r].add(4 * g).cast::<i32>().read_unaligned());
                    acc[r] = _mm512_dpbusd_epi32(acc[r], pv, av);
                }
            }
            if full * 4 < k {
                let pv = _mm512_load_si512(panel.add(full));
                for r in 0..RR {
                    let av = _mm512_set1_epi32(group(a[r], full, k));
                    acc[r] = _mm512_dpbusd_epi32(acc[r], pv, av);
                }
            }
            for r in 0..RR {
                let sum = _mm512_sub_epi32(acc[r], _mm512_set1_epi32(e.corr[r]));
                let scale = _mm512_mul_ps(_mm512_set1_ps(e.a_scales[r]), e.w_scales);
                let mut v = _mm512_mul_ps(_mm512_cvtepi32_ps(sum), scale);
                let dst = out.add(r * n);
                if e.accumulate {
                    v = _mm512_add_ps(_mm512_maskz_loadu_ps(e.cols, dst), v);
                }
                _mm512_mask_storeu_ps(dst, e.cols, v);
            }
        }
    }

    /// # Safety
    /// AVX-512 F, BW and VNNI must be available; the bounds `i8_entry` checks
    /// must hold, `w.panels` (if any) among them.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    unsafe fn gemm(a: &[i8], s: &[f32], m: usize, w: &Matrix<'_, i8>, out: &mut [f32], acc: bool) {
        let (k, n) = (w.cols, w.rows);
        let (a_ptr, w_ptr, out_ptr) = (a.as_ptr(), w.data.as_ptr(), out.as_mut_ptr());
        // Packed once per call into this scratch, panel by panel, unless the
        // matrix comes with its panels.
        let mut scratch = [MaybeUninit::<__m512i>::uninit(); MAX_GROUPS];
        let scratch = scratch.as_mut_ptr().cast::<__m512i>();
        let mut i0 = 0;
        while i0 < m {
            let mm = GROUP.min(m - i0);
            let mut corr = [0i32; GROUP];
            for (r, c) in corr[..mm].iter_mut().enumerate() {
                // SAFETY: `i8_entry` checked that the m rows of `a` hold k elements.
                *c = unsafe { row_offset(a_ptr.add((i0 + r) * k), k) };
            }
            let mut col = 0;
            while col < n {
                let cc = PANEL.min(n - col);
                let wp: [*const i8; PANEL] =
                    core::array::from_fn(|c| w_ptr.wrapping_add((col + c.min(cc - 1)) * w.stride));
                let cols = (((1u32 << cc) - 1) & 0xffff) as __mmask16;
                // SAFETY: `i8_entry` checked that weight rows col..col + cc hold
                // k elements (the pointers past cc repeat the last row), that
                // k <= MAX_K (the scratch holds every group) and that the scales
                // cover n; the features are enabled.
                let (panel, w_scales) = unsafe {
                    let panel = match &w.panels {
                        Some(p) => p
                            .groups
                            .as_ptr()
                            .add(col / PANEL * p.panel_groups + p.first_group)
                            .cast::<__m512i>(),
                        None => {
                            pack(&wp, k, scratch);
                            scratch.cast_const()
                        }
                    };
                    (
                        panel,
                        _mm512_maskz_loadu_ps(cols, w.scales.as_ptr().add(col)),
                    )
                };
                let mut i = i0;
                while i < i0 + mm {
                    let rr = ROWS.min(i0 + mm - i);
                    let e = Epilogue {
                        corr: core::array::from_fn(|r| corr[(i - i0 + r).min(GROUP - 1)]),
                        a_scales: core::array::from_fn(|r| s[i + r.min(rr - 1)]),
                        w_scales,
                        cols,
                        accumulate: acc,
                    };
                    let ap: [*const i8; ROWS] =
                        core::array::from_fn(|r| a_ptr.wrapping_add((i + r.min(rr - 1)) * k));
                    // SAFETY: rows i..i + rr of `a` hold k elements and `out`
                    // rows i..i + rr hold n elements (`i8_entry`); the panel
                    // was packed for k; the features are enabled.
                    unsafe {
                        let o = out_ptr.add(i * n + col);
                        macro_rules! block {
                            ($r:literal) => {
                                rows::<$r>(core::array::from_fn(|r| ap[r]), k, panel, &e, o, n)
                            };
                        }
                        match rr {
                            8 => block!(8),
                            7 => block!(7),
                            6 => block!(6),
                            5 => block!(5),
                            4 => block!(4),
                            3 => block!(3),
                            2 => block!(2),
                            _ => block!(1),
                        }
                    }
                    i += rr;
                }
                col += cc;
            }
            i0 += mm;
        }
    }

    pub(super) fn i8_entry(
        a: &[i8],
        s: &[f32],
        m: usize,
        w: &Matrix<'_, i8>,
        out: &mut [f32],
        acc: bool,
    ) {
        let (k, n) = (w.cols, w.rows);
        // Each panel the loop reads lies inside the packed groups: panels
        // start every `panel_groups` groups, and a row block of panels either
        // stays within one block or has blocks of whole panels.
        let panels_cover = |p: &Panels<'_>| {
            (n <= p.block_rows || p.block_rows.is_multiple_of(PANEL))
                && (n == 0
                    || ((n - 1) / PANEL * p.panel_groups + p.first_group + k.div_ceil(4)
                        <= p.groups.len()))
        };
        let covered = !w.pairs
            && k <= MAX_K
            && a.len() >= m * k
            && out.len() >= m * n
            && s.len() >= m
            && w.scales.len() >= n
            && (n == 0 || w.data.len() >= (n - 1) * w.stride + k)
            && w.panels.as_ref().is_none_or(panels_cover);
        if !covered {
            return gemm_i8_body(a, s, m, w, out, acc);
        }
        // SAFETY: only reachable through `Kernels::x86_avx512_vnni_unchecked`,
        // whose caller guarantees AVX-512 F/BW/VNNI; bounds were checked above.
        unsafe { gemm(a, s, m, w, out, acc) }
    }

    /// Packs `w` in blocks of `block_rows` rows (see [`Panels`]) into `out`;
    /// `None` if `out` is too short or a row is longer than the kernel takes.
    pub(super) fn pack_entry<'p>(
        w: &Matrix<'_, i8>,
        block_rows: usize,
        out: &'p mut [PanelGroup],
    ) -> Option<Panels<'p>> {
        let (rows, k) = (w.rows, w.cols);
        let block_rows = block_rows.clamp(1, rows.max(1));
        let needed = Panels::groups_for(rows, k, block_rows);
        if w.pairs
            || k > MAX_K
            || out.len() < needed
            || (rows > 0 && w.data.len() < (rows - 1) * w.stride + k)
        {
            return None;
        }
        let panel_groups = k.div_ceil(64) * 16;
        let mut at = 0;
        for b0 in (0..rows).step_by(block_rows) {
            let block_end = (b0 + block_rows).min(rows);
            for p0 in (b0..b0 + block_rows).step_by(PANEL) {
                // Rows past the block (or the matrix) repeat a row of the
                // panel; their columns are never stored. Only rows of this
                // block are read.
                let last = (p0 + PANEL).min(block_end).max(p0 + 1) - 1;
                let wp: [*const i8; PANEL] = core::array::from_fn(|c| {
                    let r = (p0 + c).min(last).min(rows - 1);
                    w.data.as_ptr().wrapping_add(r * w.stride)
                });
                // SAFETY: only reachable through
                // `Kernels::x86_avx512_vnni_unchecked` (AVX-512 F/BW/VNNI);
                // every row pointer is valid for k reads (checked above), k <=
                // MAX_K, and `out` holds `needed` groups from `at`, of which
                // the panel writes `panel_groups`; `PanelGroup` is 64 bytes,
                // 64-byte aligned, as `__m512i` stores need.
                unsafe { pack_panel(&wp, k, out.as_mut_ptr().add(at).cast::<__m512i>()) };
                at += panel_groups;
            }
        }
        Some(Panels {
            groups: &out[..needed],
            block_rows,
            panel_groups,
            first_group: 0,
        })
    }
}

// The int8 kernel on the Armv7E-M / Armv8-M DSP extension (Cortex-M4, M7,
// M33 with DSP, M55): compiled where the build script sets `tfgrasp_arm_dsp`,
// and, with its instructions modelled in Rust, in the host's tests.
#[cfg(any(test, tfgrasp_arm_dsp))]
mod arm_dsp {
    //! The int8 kernel on the DSP extension (the scheme of CMSIS-NN's s8
    //! matrix kernels). `SXTB16` sign-extends bytes 0 and 2 of a word into two
    //! 16-bit lanes (`SXTB16 ..., ROR #8`: bytes 1 and 3), and `SMLAD` adds
    //! both lane products to an i32 accumulator.
    //!
    //! A block is 6 input rows (4 for some of the rows left over, see
    //! [`next_rows`]) against one weight row. The
    //! rows are expanded once (per call, for all `n` weight rows) into a
    //! scratch of 16-bit lanes, interleaved so that one pointer walks them:
    //! per 4 reduction steps (a "quad"), row `r`'s even lanes `(a0, a2)` then
    //! its odd lanes `(a1, a3)`, rows in turn. The inner loop per quad is one
    //! weight load and its two `SXTB16`, one 4-register `LDM` of the expanded
    //! rows per 2 rows and 2 `SMLAD` per row: 18 instructions for 24
    //! multiply-adds in a 6-row block, in all 14 registers (13 for 16 in a
    //! 4-row block, in 12). Each weight row's first quad starts the sums
    //! with `SMUAD`, then a computed jump (`LDR PC` from the stack) enters a
    //! loop of eight quads where
    //! the rest (an odd number) leaves a whole number of iterations; the
    //! loop's end test (the rows pointer against the rows' end) takes 2
    //! instructions in a 4-row block and 3 in a 6-row one (the end loaded
    //! from the stack into a rows register, free at that point). r6 and r7
    //! are saved around the loop. One assembly call runs up to
    //! 64 weight rows and stores their i32 sums; the f32 epilogue (`sum *
    //! (row scale * weight scale)`, as the portable kernel) runs over those,
    //! two columns at a time. Reductions that are not a multiple of 8 (none
    //! in the TF-Grasp family) or longer than the scratch run the portable
    //! kernel.
    //!
    //! The sums are exact in i32 (|k x 127 x 127| < 2^31 for every k below
    //! 2^17), so the results equal the portable kernel's bit for bit.

    use super::*;
    use core::mem::MaybeUninit;

    /// Input rows of a narrow block.
    const ROWS: usize = 4;
    /// Input rows of a wide block.
    const WIDE: usize = 6;
    /// Longest reduction the stack scratch holds: embed 24's widest (its
    /// deepest MLP's hidden layer, 768). Longer ones run the portable kernel.
    const MAX_K: usize = 768;
    /// Words of the stack scratch: 6 rows' quads up to [`MAX_K`] (9 KiB).
    const SCRATCH: usize = MAX_K / 4 * 2 * WIDE;
    /// Weight rows per call of the assembly loop.
    const COLS: usize = 64;

    /// Rows per pass over the weights for a reduction of `k`: 6 where the
    /// DSP kernel runs (6-row blocks), else 4 (the portable kernel's).
    pub(super) fn pass_rows(k: usize) -> usize {
        if k.is_multiple_of(8) && (8..=MAX_K).contains(&k) {
            WIDE
        } else {
            ROWS
        }
    }

    /// Rows of the next block with `rest` rows left: 6 (the last block
    /// padded from 5) while that is cheaper, else 4 (the last padded): a
    /// 6-row block costs 0.75 instructions a multiply-add, a 4-row one
    /// 0.8125, so 7 or 8 rows run as two 4-row blocks (8 rows' worth at
    /// 0.8125 against 6 + 4 at 0.75 and 0.8125) and 3 or 4 as one.
    fn next_rows(rest: usize) -> usize {
        if rest >= 9 || rest == 5 || rest == 6 {
            WIDE.min(rest)
        } else {
            ROWS.min(rest)
        }
    }

    /// The DSP instructions, as inline assembly.
    #[cfg(tfgrasp_arm_dsp)]
    mod insn {
        use core::arch::asm;

        /// Bytes 0 and 2 of `x`, sign-extended into the two 16-bit lanes.
        #[inline(always)]
        pub fn sxtb16(x: u32) -> u32 {
            let r;
            // SAFETY: a register-to-register instruction of the DSP extension,
            // which the build script enabled this module for.
            unsafe {
                asm!("sxtb16 {r}, {x}", r = lateout(reg) r, x = in(reg) x,
                     options(pure, nomem, nostack, preserves_flags));
            }
            r
        }

        /// Bytes 1 and 3 of `x`, sign-extended into the two 16-bit lanes.
        #[inline(always)]
        pub fn sxtb16_ror8(x: u32) -> u32 {
            let r;
            // SAFETY: as for `sxtb16`.
            unsafe {
                asm!("sxtb16 {r}, {x}, ror #8", r = lateout(reg) r, x = in(reg) x,
                     options(pure, nomem, nostack, preserves_flags));
            }
            r
        }

        /// The weight word of a quad: loaded (pointer r5) into lr and the
        /// first 4 expanded words (pointer r4) into r8..r11; then for `plain`
        /// weights the word's even lanes into r12 and its odd lanes into lr,
        /// for `pairs` (each i16 lane `256 w1 + w0`) its even bytes into r12,
        /// the raw word staying in lr.
        macro_rules! weights {
            (plain) => {
                concat!(
                    "ldr lr, [r5], #4\n",
                    "ldm r4!, {{r8, r9, r10, r11}}\n",
                    "sxtb16 r12, lr\n",
                    "sxtb16 lr, lr, ror #8\n",
                )
            };
            (pairs) => {
                concat!(
                    "ldr lr, [r5], #4\n",
                    "ldm r4!, {{r8, r9, r10, r11}}\n",
                    "sxtb16 r12, lr\n",
                )
            };
        }

        /// Two rows of a quad: the expanded words in r8..r11 (row `c0`'s
        /// two words, then row `c1`'s) times r12 and lr into sums `c0` and
        /// `c1`, with `SMUAD` starting them (`smuad`) or `SMLAD` adding to
        /// them (`smlad`).
        macro_rules! rows {
            (smlad, $c0:literal, $c1:literal) => {
                concat!(
                    "smlad ",
                    $c0,
                    ", r8, r12, ",
                    $c0,
                    "\n",
                    "smlad ",
                    $c0,
                    ", r9, lr, ",
                    $c0,
                    "\n",
                    "smlad ",
                    $c1,
                    ", r10, r12, ",
                    $c1,
                    "\n",
                    "smlad ",
                    $c1,
                    ", r11, lr, ",
                    $c1,
                    "\n",
                )
            };
            (smuad, $c0:literal, $c1:literal) => {
                concat!(
                    "smuad ",
                    $c0,
                    ", r8, r12\n",
                    "smlad ",
                    $c0,
                    ", r9, lr, ",
                    $c0,
                    "\n",
                    "smuad ",
                    $c1,
                    ", r10, r12\n",
                    "smlad ",
                    $c1,
                    ", r11, lr, ",
                    $c1,
                    "\n",
                )
            };
        }

        /// The next 4 expanded words into r8..r11.
        macro_rules! next_words {
            () => {
                "ldm r4!, {{r8, r9, r10, r11}}\n"
            };
        }

        /// One quad of a 4-row block (see [`dot4`]) of `plain` or `pairs`
        /// weights: sums r0..r3, 13 or 12 instructions; `smuad` for a weight
        /// row's first quad, so that the sums need no zeroing.
        macro_rules! quad4 {
            ($op:ident, $w:ident) => {
                concat!(
                    weights!($w),
                    rows!($op, "r0", "r1"),
                    next_words!(),
                    rows!($op, "r2", "r3"),
                )
            };
        }

        /// One quad of a 6-row block (see [`dot6`]): sums r0..r3, r6, r7,
        /// 18 or 17 instructions.
        macro_rules! quad6 {
            ($op:ident, $w:ident) => {
                concat!(
                    weights!($w),
                    rows!($op, "r0", "r1"),
                    next_words!(),
                    rows!($op, "r2", "r3"),
                    next_words!(),
                    rows!($op, "r6", "r7"),
                )
            };
        }

        /// The `asm!` of a [`dot4`] or [`dot6`] loop: its instructions, then
        /// the operands both take (rows and weights pointers in r4 and r5,
        /// quads, columns, the sums' address and skip in r0..r3, the other
        /// registers but r6 and r7 clobbered; see [`dot4`]).
        macro_rules! dot_loop {
            ($a:expr, $w:expr, $quads:expr, $cols:expr, $sums:expr, $skip:expr;
             $($insn:expr),+ $(,)?) => {
                asm!(
                    $($insn),+,
                    inout("r4") $a => _,
                    inout("r5") $w => _,
                    out("r12") _,
                    out("lr") _,
                    inout("r0") $quads => _,
                    inout("r1") $cols => _,
                    inout("r2") $sums => _,
                    inout("r3") $skip => _,
                    out("r8") _,
                    out("r9") _,
                    out("r10") _,
                    out("r11") _,
                )
            };
        }

        /// The common end of [`dot4`]'s and [`dot6`]'s set-up: the entry into
        /// the 8-quad loop (label 1) for `quads` (r0) quads of `$quad_bytes`
        /// bytes each, `8 - (quads - 1) % 8` quads before its end, with bit 0
        /// set (Thumb), stored at [sp+12]; the rows' start (r4) at [sp] and
        /// skip (r3) at [sp+4]. Clobbers r0 and r12.
        macro_rules! loop_entry {
            ($quad_bytes:literal) => {
                concat!(
                    "sub r0, r0, #1\n",
                    "and r0, r0, #7\n",
                    "rsb r0, r0, #8\n",
                    "mov r12, #",
                    $quad_bytes,
                    "\n",
                    "mul r0, r0, r12\n",
                    "adr r12, 1f\n",
                    "add r0, r0, r12\n",
                    "orr r0, r0, #1\n",
                    "str r0, [sp, #12]\n",
                    "str r4, [sp]\n",
                    "str r3, [sp, #4]\n",
                )
            };
        }

        /// Expands rows `p0` and `p0 + k` (bytes) for `quads` quads into
        /// words `4 * q..4 * q + 4` of every `step / 4` at `out`: each row's
        /// two words (see [`super::expand`]), for `PAIRS` weights or plain
        /// ones. Two quads an iteration.
        ///
        /// # Safety
        /// `quads` is even and at least 2; the `4 * quads` bytes from `p0`
        /// and from `p0 + k` (any alignment) are readable, the words
        /// `step / 4 * q + 0..4` at `out` for every quad `q` writable.
        #[inline(always)]
        pub unsafe fn expand2<const PAIRS: bool>(
            p0: *const i8,
            k: usize,
            quads: usize,
            step: usize,
            out: *mut u32,
        ) {
            // One row's word (loaded into $x) as plain words: its even lanes
            // into $x, its odd lanes into $y.
            macro_rules! plain {
                ($x:literal, $y:literal) => {
                    concat!(
                        "sxtb16 ",
                        $y,
                        ", ",
                        $x,
                        ", ror #8\n",
                        "sxtb16 ",
                        $x,
                        ", ",
                        $x,
                        "\n",
                    )
                };
            }
            // As pair words: the odd bytes a1, a3 into $y, the lanes
            // 256 a0 - a1 and 256 a2 - a3 into $x.
            macro_rules! pairs {
                ($x:literal, $y:literal) => {
                    concat!(
                        "sxtb16 ",
                        $y,
                        ", ",
                        $x,
                        ", ror #8\n",
                        "and ",
                        $x,
                        ", {mask}, ",
                        $x,
                        ", lsl #8\n",
                        "ssub16 ",
                        $x,
                        ", ",
                        $x,
                        ", ",
                        $y,
                        "\n",
                    )
                };
            }
            macro_rules! body {
                ($words:ident $(, $($operand:tt)+)?) => {
                    // SAFETY: the caller guarantees the reads and writes; the
                    // loop ends (n falls by 2 from an even count >= 2). r0-r3
                    // are declared clobbered; no stack use.
                    unsafe {
                        asm!(
                            "2:",
                            "ldr r0, [{p0}], #4",
                            "ldr r2, [{p1}], #4",
                            $words!("r0", "r1"),
                            $words!("r2", "r3"),
                            "stm {o}, {{r0, r1, r2, r3}}",
                            "ldr r0, [{p0}], #4",
                            "ldr r2, [{p1}], #4",
                            $words!("r0", "r1"),
                            $words!("r2", "r3"),
                            "add {o}, {o}, {st}",
                            "stm {o}, {{r0, r1, r2, r3}}",
                            "add {o}, {o}, {st}",
                            "subs {n}, {n}, #2",
                            "bne 2b",
                            p0 = inout(reg) p0 => _,
                            p1 = inout(reg) p0.add(k) => _,
                            o = inout(reg) out => _,
                            n = inout(reg) quads => _,
                            st = in(reg) step,
                            $($($operand)+,)?
                            out("r0") _,
                            out("r1") _,
                            out("r2") _,
                            out("r3") _,
                            options(nostack),
                        );
                    }
                };
            }
            if PAIRS {
                body!(pairs, mask = in(reg) 0xFF00_FF00u32)
            } else {
                body!(plain)
            }
        }

        /// For each of `cols` weight rows (the first at `w`, the next
        /// `4 * quads + skip` bytes further), the dot products of its first
        /// `4 * quads` int8 values with the `R` (4 or 6) expanded rows at
        /// `a`, into `sums` (`R` per weight row); for `PAIRS` weights 256
        /// times the dot products.
        ///
        /// # Safety
        /// As [`dot4`] and [`dot6`].
        #[inline(always)]
        pub unsafe fn dot<const R: usize, const PAIRS: bool>(
            a: *const u32,
            w: *const i8,
            quads: usize,
            skip: usize,
            cols: usize,
            sums: *mut [i32; R],
        ) {
            // SAFETY: the caller's guarantees, for the kernel of R rows.
            unsafe {
                match (R == super::WIDE, PAIRS) {
                    (true, true) => dot6::<true>(a, w, quads, skip, cols, sums.cast()),
                    (true, false) => dot6::<false>(a, w, quads, skip, cols, sums.cast()),
                    (false, true) => dot4::<true>(a, w, quads, skip, cols, sums.cast()),
                    (false, false) => dot4::<false>(a, w, quads, skip, cols, sums.cast()),
                }
            }
        }

        /// [`dot`] for 4 rows. A weight row's first quad starts the sums
        /// ([`quad4`] with `smuad`), the other `quads - 1` (odd) run eight
        /// an iteration, the first iteration entered at its quad `8 -
        /// (quads - 1) % 8` (a computed jump: every instruction of a quad
        /// has a 32-bit encoding, so a quad is 52 bytes, 48 for pairs).
        ///
        /// # Safety
        /// `quads` is even and at least 2, `cols >= 1`; `a` (`8 * quads`
        /// words) and the `cols` weight rows (any alignment) are readable,
        /// `sums` (`cols` entries) writable.
        #[inline(always)]
        unsafe fn dot4<const PAIRS: bool>(
            a: *const u32,
            w: *const i8,
            quads: usize,
            skip: usize,
            cols: usize,
            sums: *mut [i32; 4],
        ) {
            // SAFETY: the caller guarantees the reads and writes. Every
            // operand names its register, so that r6 and r7, which operands
            // cannot name (LLVM's base and frame pointers), stay free; they
            // are pushed and popped around the loops: r6 holds the end of
            // the rows, r7 the next sum. The stack frame below them (16
            // bytes, so 24 with r6/r7 and 8-byte aligned as the AAPCS wants)
            // holds
            //   [sp] the rows' start, [sp+4] skip, [sp+8] the end of the
            //   weight rows (w + cols * (4 * quads + skip)), [sp+12] the
            //   entry into the loop (with bit 0 set: `LDR PC` interworks, and
            //   the loop is Thumb code),
            // and is popped before the end. Each loop ends: the rows pointer
            // advances 32 bytes a quad from its start, one quad, then
            // (quads - 1) % 8 (odd, so 1 to 7) from the entry, then eight at
            // a time, landing on its end; the weight pointer advances one row
            // a column up to its end. No instruction between the labels 1
            // and 2 below has a 16-bit encoding.
            // r0..r3 (the sums), r8..r11 (the rows), r12 and lr (the weight
            // word) are declared clobbered; r4 and r5 are the two pointers.
            macro_rules! body {
                ($w:ident, $quad_bytes:literal) => {
                    // SAFETY: as above.
                    unsafe {
                        dot_loop!(
                            a, w, quads, cols, sums, skip;
                            "push {{r6, r7}}",
                            "sub sp, sp, #16",
                            "add r6, r4, r0, lsl #5",
                            "mov r7, r2",
                            "add r12, r3, r0, lsl #2",
                            "mla r12, r12, r1, r5",
                            "str r12, [sp, #8]",
                            loop_entry!($quad_bytes),
                            "3:",
                            quad4!(smuad, $w),
                            "ldr pc, [sp, #12]",
                            "1:",
                            quad4!(smlad, $w),
                            quad4!(smlad, $w),
                            quad4!(smlad, $w),
                            quad4!(smlad, $w),
                            quad4!(smlad, $w),
                            quad4!(smlad, $w),
                            quad4!(smlad, $w),
                            quad4!(smlad, $w),
                            "2:",
                            "cmp r4, r6",
                            "bne 1b",
                            "stm r7!, {{r0, r1, r2, r3}}",
                            "ldm sp, {{r4, r12, lr}}",
                            "add r5, r5, r12",
                            "cmp r5, lr",
                            "bne 3b",
                            "add sp, sp, #16",
                            "pop {{r6, r7}}",
                        );
                    }
                };
            }
            if PAIRS {
                body!(pairs, "48")
            } else {
                body!(plain, "52")
            }
        }

        /// [`dot`] for 6 rows, as [`dot4`] with [`quad6`] (sums r0..r3, r6,
        /// r7; 72 bytes a quad, 68 for pairs).
        ///
        /// # Safety
        /// As [`dot4`], with `12 * quads` words at `a` and `sums` entries of 6.
        #[inline(always)]
        unsafe fn dot6<const PAIRS: bool>(
            a: *const u32,
            w: *const i8,
            quads: usize,
            skip: usize,
            cols: usize,
            sums: *mut [i32; 6],
        ) {
            // SAFETY: the caller guarantees the reads and writes. As in
            // `dot4`, every operand names its register and r6 and r7 are
            // pushed and popped around the loops; here both hold sums, and
            // every other register is taken, so the loop state lives in the
            // stack frame below them (24 bytes, so 32 with r6/r7 and 8-byte
            // aligned as the AAPCS wants):
            //   [sp] the rows' start, [sp+4] skip, [sp+8] the end of the
            //   weight rows, [sp+12] the entry into the loop (bit 0 set, as
            //   in `dot4`), [sp+16] the end of the rows (a + 48 * quads),
            //   [sp+20] the next sums,
            // read into r8 and r9 (free between quads) for the end tests and
            // the stores (the jump loads the entry into pc); it is popped
            // before the end. The loops end as in `dot4`, the rows pointer
            // advancing 48 bytes a quad.
            // r0..r3 (sums), r8..r11 (the rows), r12 and lr (the weight
            // word) are declared clobbered; r4 and r5 are the two pointers.
            macro_rules! body {
                ($w:ident, $quad_bytes:literal) => {
                    // SAFETY: as above.
                    unsafe {
                        dot_loop!(
                            a, w, quads, cols, sums, skip;
                            "push {{r6, r7}}",
                            "sub sp, sp, #24",
                            "add r12, r0, r0, lsl #1",
                            "add r12, r4, r12, lsl #4",
                            "str r12, [sp, #16]",
                            "str r2, [sp, #20]",
                            "add r12, r3, r0, lsl #2",
                            "mla r12, r12, r1, r5",
                            "str r12, [sp, #8]",
                            loop_entry!($quad_bytes),
                            "3:",
                            quad6!(smuad, $w),
                            "ldr pc, [sp, #12]",
                            "1:",
                            quad6!(smlad, $w),
                            quad6!(smlad, $w),
                            quad6!(smlad, $w),
                            quad6!(smlad, $w),
                            quad6!(smlad, $w),
                            quad6!(smlad, $w),
                            quad6!(smlad, $w),
                            quad6!(smlad, $w),
                            "2:",
                            "ldr r8, [sp, #16]",
                            "cmp r4, r8",
                            "bne 1b",
                            "ldr r8, [sp, #20]",
                            "stm r8!, {{r0, r1, r2, r3, r6, r7}}",
                            "str r8, [sp, #20]",
                            "ldm sp, {{r4, r8, r9}}",
                            "add r5, r5, r8",
                            "cmp r5, r9",
                            "bne 3b",
                            "add sp, sp, #24",
                            "pop {{r6, r7}}",
                        );
                    }
                };
            }
            if PAIRS {
                body!(pairs, "68")
            } else {
                body!(plain, "72")
            }
        }
    }

    /// The DSP instructions and the inner loop modelled in Rust, for the
    /// host's tests.
    #[cfg(not(tfgrasp_arm_dsp))]
    mod insn {
        fn lane(x: u32, shift: u32) -> i32 {
            i32::from((x >> shift) as u16 as i16)
        }

        /// Bytes 0 and 2 of `x`, sign-extended into the two 16-bit lanes.
        pub fn sxtb16(x: u32) -> u32 {
            let ext = |b: u32| u32::from((b as u8 as i8 as i16) as u16);
            ext(x) | ext(x >> 16) << 16
        }

        /// Bytes 1 and 3 of `x`, sign-extended into the two 16-bit lanes.
        pub fn sxtb16_ror8(x: u32) -> u32 {
            sxtb16(x.rotate_right(8))
        }

        /// `acc + a.lo * b.lo + a.hi * b.hi` (16-bit signed lanes), wrapping.
        pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
            acc.wrapping_add(lane(a, 0) * lane(b, 0))
                .wrapping_add(lane(a, 16) * lane(b, 16))
        }

        /// The assembly expansion's writes.
        ///
        /// # Safety
        /// As the assembly version.
        pub unsafe fn expand2<const PAIRS: bool>(
            p0: *const i8,
            k: usize,
            quads: usize,
            step: usize,
            out: *mut u32,
        ) {
            for q in 0..quads {
                for r in 0..2 {
                    // SAFETY: within the ranges the caller guarantees.
                    unsafe {
                        let x = u32::from_le(p0.add(r * k + 4 * q).cast::<u32>().read_unaligned());
                        let [first, second] = super::row_words::<PAIRS>(x);
                        *out.add(step / 4 * q + 2 * r) = first;
                        *out.add(step / 4 * q + 2 * r + 1) = second;
                    }
                }
            }
        }

        /// The assembly loops' arithmetic, in their order.
        ///
        /// # Safety
        /// As the assembly version.
        pub unsafe fn dot<const R: usize, const PAIRS: bool>(
            a: *const u32,
            mut w: *const i8,
            quads: usize,
            skip: usize,
            cols: usize,
            sums: *mut [i32; R],
        ) {
            for j in 0..cols {
                let mut c = [0i32; R];
                for q in 0..quads {
                    // SAFETY: within the ranges the caller guarantees.
                    let (x, g) = unsafe {
                        (
                            u32::from_le(w.cast::<u32>().read_unaligned()),
                            core::slice::from_raw_parts(a.add(2 * R * q), 2 * R),
                        )
                    };
                    // SAFETY: as above (one past the row at most).
                    w = unsafe { w.add(4) };
                    let (we, wo) = if PAIRS {
                        (sxtb16(x), x)
                    } else {
                        (sxtb16(x), sxtb16_ror8(x))
                    };
                    for (r, c) in c.iter_mut().enumerate() {
                        *c = smlad(g[2 * r + 1], wo, smlad(g[2 * r], we, *c));
                    }
                }
                // SAFETY: as above.
                unsafe {
                    *sums.add(j) = c;
                    w = w.wrapping_add(skip);
                }
            }
        }
    }

    #[cfg(all(test, not(tfgrasp_arm_dsp)))]
    pub(super) use insn::smlad;
    pub(super) use insn::{sxtb16, sxtb16_ror8};

    /// The two expanded words of one row's quad `x` (`a0..a3`, bytes of a
    /// little-endian word), as the weights' words of [`insn::dot`] take
    /// them: for plain weights the even lanes `(a0, a2)` and the odd lanes
    /// `(a1, a3)`; for pairs (`256 w1 + w0` and `w0`, each lane) the lanes
    /// `256 a0 - a1` and `256 a2 - a3` (wrapping i16, as `SSUB16`), then
    /// `(a1, a3)`, so that `(256 a0 - a1) w0 + a1 (256 w1 + w0)` is 256
    /// times `a0 w0 + a1 w1`.
    #[inline(always)]
    fn row_words<const PAIRS: bool>(x: u32) -> [u32; 2] {
        let odd = sxtb16_ror8(x);
        if !PAIRS {
            return [sxtb16(x), odd];
        }
        let high = (x << 8) & 0xFF00_FF00;
        let lane = |shift: u32| {
            u32::from(((high >> shift) as u16).wrapping_sub((odd >> shift) as u16)) << shift
        };
        [lane(0) | lane(16), odd]
    }

    /// Writes the expanded, interleaved form of `rows` rows of `a` (each `k`
    /// long; the missing ones of an `R`-row block as zeros) for `quads`
    /// quads, as [`row_words`] for `PAIRS` weights or plain ones: every
    /// word of `scratch[..quads * 2 * R]`.
    #[inline(never)]
    fn expand<const R: usize, const PAIRS: bool>(
        a: &[i8],
        k: usize,
        rows: usize,
        quads: usize,
        scratch: &mut [MaybeUninit<u32>],
    ) {
        let full = rows == R
            && quads >= 2
            && quads.is_multiple_of(2)
            && 4 * quads <= k
            && a.len() >= (R - 1) * k + 4 * quads
            && scratch.len() >= quads * 2 * R;
        if full {
            for pair in 0..R / 2 {
                // SAFETY: quads is even and >= 2; rows 2 * pair and
                // 2 * pair + 1 of `a` hold 4 * quads bytes from their start
                // (checked above), and the scratch holds 2 * R * quads words
                // from word 4 * pair's block (words 4 * pair + 2 * R * q + 0..4).
                unsafe {
                    insn::expand2::<PAIRS>(
                        a.as_ptr().add(2 * pair * k),
                        k,
                        quads,
                        8 * R,
                        scratch.as_mut_ptr().add(4 * pair).cast::<u32>(),
                    )
                };
            }
            return;
        }
        for r in 0..R {
            let row = if r < rows {
                &a[r * k..][..4 * quads]
            } else {
                &[]
            };
            for q in 0..quads {
                let [first, second] = match row.get(4 * q..4 * q + 4) {
                    Some(b) => row_words::<PAIRS>(u32::from_le_bytes([
                        b[0] as u8, b[1] as u8, b[2] as u8, b[3] as u8,
                    ])),
                    None => [0, 0],
                };
                scratch[q * 2 * R + 2 * r] = MaybeUninit::new(first);
                scratch[q * 2 * R + 2 * r + 1] = MaybeUninit::new(second);
            }
        }
    }

    /// The f32 epilogue of a block of `R` (4 or 6) rows: `out[r * n + j]
    /// (+)= dot as f32 * (sr[r] * ws[j])` for the `sums.len()` columns `j`,
    /// where `dot` is `sums[j][r]`, or for `paired` sums (256 times the dot
    /// products) `sums[j][r] >> 8` (the portable kernel's operations; on a
    /// hard-float target as assembly, [`columns4`] or [`columns6`], two
    /// columns an iteration, paired sums converted as fixed point with 8
    /// fraction bits, the same value; an odd last column as the portable
    /// loop). Not inlined (flash).
    #[inline(never)]
    fn epilogue<const R: usize>(
        sums: &[[i32; R]],
        ws: &[f32],
        sr: [f32; R],
        out: &mut [f32],
        n: usize,
        acc: bool,
        paired: bool,
    ) {
        const { assert!(R == ROWS || R == WIDE) };
        let cols = sums.len().min(ws.len());
        #[allow(unused_mut)]
        let mut done = 0;
        #[cfg(tfgrasp_arm_fpu)]
        if cols >= 2 && out.len() >= (R - 1) * n + cols {
            let (d, w, s, o) = (
                sums.as_ptr().cast(),
                ws.as_ptr(),
                sr.as_ptr(),
                out.as_mut_ptr(),
            );
            // SAFETY: `cols / 2 >= 1` column pairs: sums[..cols] (R i32 each)
            // and ws[..cols] are readable, out[r * n..][..cols] for r < R
            // writable (checked above); sr is R floats.
            unsafe {
                if R == WIDE {
                    columns6(d, w, s, o, n, cols / 2, acc, paired)
                } else {
                    columns4(d, w, s, o, n, cols / 2, acc, paired)
                }
            }
            done = cols & !1;
        }
        epilogue_rows(
            &sums[done..cols],
            &ws[done..cols],
            &sr,
            &mut out[done..],
            n,
            acc,
            paired,
        );
    }

    /// The epilogue of 4 rows by 2 columns an iteration for `pairs` column
    /// pairs: one `VLDM` of the 8 sums and one of the 2 weight scales, 8
    /// `VCVT`, 16 `VMUL`, one 2-float `VSTM` a row (and where it
    /// accumulates, one 2-float `VLDM` and 2 `VADD`).
    ///
    /// # Safety
    /// `pairs >= 1`; `8 * pairs` i32 at `d`, `2 * pairs` floats at `w` and 4
    /// at `sr` readable, `2 * pairs` floats at `o + r * n` for `r < 4`
    /// writable (and readable where `acc`).
    #[cfg(tfgrasp_arm_fpu)]
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn columns4(
        d: *const i32,
        w: *const f32,
        sr: *const f32,
        o: *mut f32,
        n: usize,
        pairs: usize,
        acc: bool,
        paired: bool,
    ) {
        macro_rules! columns {
            ($cvt:literal $(, $acc:expr)?) => {
                // SAFETY: the caller guarantees the reads and writes.
                // d0-d13 are declared clobbered; no stack use.
                unsafe {
                    core::arch::asm!(
                        "vldm {sr}, {{s16-s19}}",
                        "2:",
                        "vldmia {d}!, {{s0-s7}}",
                        "vldmia {w}!, {{s8-s9}}",
                        concat!("vcvt.f32.s32 s0, s0", $cvt),
                        concat!("vcvt.f32.s32 s1, s1", $cvt),
                        concat!("vcvt.f32.s32 s2, s2", $cvt),
                        concat!("vcvt.f32.s32 s3, s3", $cvt),
                        concat!("vcvt.f32.s32 s4, s4", $cvt),
                        concat!("vcvt.f32.s32 s5, s5", $cvt),
                        concat!("vcvt.f32.s32 s6, s6", $cvt),
                        concat!("vcvt.f32.s32 s7, s7", $cvt),
                        "vmul.f32 s10, s16, s8",
                        "vmul.f32 s11, s16, s9",
                        "vmul.f32 s12, s17, s8",
                        "vmul.f32 s13, s17, s9",
                        "vmul.f32 s20, s0, s10",
                        "vmul.f32 s21, s4, s11",
                        "vmul.f32 s22, s1, s12",
                        "vmul.f32 s23, s5, s13",
                        "vmul.f32 s10, s18, s8",
                        "vmul.f32 s11, s18, s9",
                        "vmul.f32 s12, s19, s8",
                        "vmul.f32 s13, s19, s9",
                        "vmul.f32 s24, s2, s10",
                        "vmul.f32 s25, s6, s11",
                        "vmul.f32 s26, s3, s12",
                        "vmul.f32 s27, s7, s13",
                        $($acc,)?
                        "vstmia {o0}!, {{s20-s21}}",
                        "vstmia {o1}!, {{s22-s23}}",
                        "vstmia {o2}!, {{s24-s25}}",
                        "vstmia {o3}!, {{s26-s27}}",
                        "subs {n}, {n}, #1",
                        "bne 2b",
                        sr = in(reg) sr,
                        d = inout(reg) d => _,
                        w = inout(reg) w => _,
                        o0 = inout(reg) o => _,
                        o1 = inout(reg) o.add(n) => _,
                        o2 = inout(reg) o.add(2 * n) => _,
                        o3 = inout(reg) o.add(3 * n) => _,
                        n = inout(reg) pairs => _,
                        out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                        out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                        out("d8") _, out("d9") _, out("d10") _, out("d11") _,
                        out("d12") _, out("d13") _,
                        options(nostack),
                    );
                }
            };
        }
        macro_rules! accumulate {
            () => {
                "vldm {o0}, {{s0-s1}}\nvldm {o1}, {{s2-s3}}\nvldm {o2}, {{s4-s5}}\nvldm {o3}, {{s6-s7}}\nvadd.f32 s20, s0, s20\nvadd.f32 s21, s1, s21\nvadd.f32 s22, s2, s22\nvadd.f32 s23, s3, s23\nvadd.f32 s24, s4, s24\nvadd.f32 s25, s5, s25\nvadd.f32 s26, s6, s26\nvadd.f32 s27, s7, s27"
            };
        }
        match (acc, paired) {
            (true, false) => columns!("", accumulate!()),
            (false, false) => columns!(""),
            (true, true) => columns!(", #8", accumulate!()),
            (false, true) => columns!(", #8"),
        }
    }

    /// The epilogue of 6 rows by 2 columns an iteration, as [`columns4`]:
    /// one `VLDM` of the 12 sums and one of the 2 weight scales, 12 `VCVT`,
    /// 24 `VMUL`, one 2-float `VSTM` a row.
    ///
    /// # Safety
    /// As [`columns4`] with 6 rows: `12 * pairs` i32 at `d`, 6 floats at `sr`.
    #[cfg(tfgrasp_arm_fpu)]
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    unsafe fn columns6(
        d: *const i32,
        w: *const f32,
        sr: *const f32,
        o: *mut f32,
        n: usize,
        pairs: usize,
        acc: bool,
        paired: bool,
    ) {
        // Row r of a column pair: its two products `sum * (sr[r] * ws[j])`
        // (row scale in $sr, sums in $s0 and $s1, the scale products in s14
        // and s15) into $p0 and $p1, added to the two outputs (loaded into
        // s14 and s15) where the epilogue accumulates, then stored.
        macro_rules! row {
            ($sr:literal, $s0:literal, $s1:literal, $p0:literal, $p1:literal, $o:literal $(, $acc:ident)?) => {
                concat!(
                    "vmul.f32 s14, ", $sr, ", s12\n",
                    "vmul.f32 s15, ", $sr, ", s13\n",
                    "vmul.f32 ", $p0, ", ", $s0, ", s14\n",
                    "vmul.f32 ", $p1, ", ", $s1, ", s15\n",
                    $(row!(@$acc, $p0, $p1, $o),)?
                    "vstmia {", $o, "}!, {{", $p0, "-", $p1, "}}\n",
                )
            };
            (@acc, $p0:literal, $p1:literal, $o:literal) => {
                concat!(
                    "vldm {", $o, "}, {{s14-s15}}\n",
                    "vadd.f32 ", $p0, ", s14, ", $p0, "\n",
                    "vadd.f32 ", $p1, ", s15, ", $p1, "\n",
                )
            };
        }
        macro_rules! columns {
            ($cvt:literal $(, $acc:ident)?) => {
                // SAFETY: the caller guarantees the reads and writes.
                // d0-d15 are declared clobbered; no stack use.
                unsafe {
                    core::arch::asm!(
                        "vldm {sr}, {{s16-s21}}",
                        "2:",
                        "vldmia {d}!, {{s0-s11}}",
                        "vldmia {w}!, {{s12-s13}}",
                        concat!("vcvt.f32.s32 s0, s0", $cvt),
                        concat!("vcvt.f32.s32 s1, s1", $cvt),
                        concat!("vcvt.f32.s32 s2, s2", $cvt),
                        concat!("vcvt.f32.s32 s3, s3", $cvt),
                        concat!("vcvt.f32.s32 s4, s4", $cvt),
                        concat!("vcvt.f32.s32 s5, s5", $cvt),
                        concat!("vcvt.f32.s32 s6, s6", $cvt),
                        concat!("vcvt.f32.s32 s7, s7", $cvt),
                        concat!("vcvt.f32.s32 s8, s8", $cvt),
                        concat!("vcvt.f32.s32 s9, s9", $cvt),
                        concat!("vcvt.f32.s32 s10, s10", $cvt),
                        concat!("vcvt.f32.s32 s11, s11", $cvt),
                        row!("s16", "s0", "s6", "s22", "s23", "o0" $(, $acc)?),
                        row!("s17", "s1", "s7", "s24", "s25", "o1" $(, $acc)?),
                        row!("s18", "s2", "s8", "s26", "s27", "o2" $(, $acc)?),
                        row!("s19", "s3", "s9", "s28", "s29", "o3" $(, $acc)?),
                        row!("s20", "s4", "s10", "s30", "s31", "o4" $(, $acc)?),
                        row!("s21", "s5", "s11", "s22", "s23", "o5" $(, $acc)?),
                        "subs {n}, {n}, #1",
                        "bne 2b",
                        sr = in(reg) sr,
                        d = inout(reg) d => _,
                        w = inout(reg) w => _,
                        o0 = inout(reg) o => _,
                        o1 = inout(reg) o.add(n) => _,
                        o2 = inout(reg) o.add(2 * n) => _,
                        o3 = inout(reg) o.add(3 * n) => _,
                        o4 = inout(reg) o.add(4 * n) => _,
                        o5 = inout(reg) o.add(5 * n) => _,
                        n = inout(reg) pairs => _,
                        out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                        out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                        out("d8") _, out("d9") _, out("d10") _, out("d11") _,
                        out("d12") _, out("d13") _, out("d14") _, out("d15") _,
                        options(nostack),
                    );
                }
            };
        }
        match (acc, paired) {
            (true, false) => columns!("", acc),
            (false, false) => columns!(""),
            (true, true) => columns!(", #8", acc),
            (false, true) => columns!(", #8"),
        }
    }

    /// The portable epilogue of the first `sr.len()` rows of a block, as
    /// [`epilogue`]: `out[r * n + j] (+)= dot as f32 * (sr[r] * ws[j])`.
    fn epilogue_rows<const R: usize>(
        sums: &[[i32; R]],
        ws: &[f32],
        sr: &[f32],
        out: &mut [f32],
        n: usize,
        acc: bool,
        paired: bool,
    ) {
        let shift = if paired { 8 } else { 0 };
        for (r, sr) in sr.iter().enumerate() {
            let o = &mut out[r * n..][..sums.len()];
            for ((o, d), ws) in o.iter_mut().zip(sums).zip(ws) {
                write(o, (d[r] >> shift) as f32 * (sr * ws), acc);
            }
        }
    }

    /// The [`GemmI8`] of the DSP kernel set.
    pub(super) fn gemm_i8(
        a: &[i8],
        s: &[f32],
        m: usize,
        w: &Matrix<'_, i8>,
        out: &mut [f32],
        acc: bool,
    ) {
        let (k, n) = (w.cols, w.rows);
        let covered = a.len() >= m * k
            && out.len() >= m * n
            && s.len() >= m
            && w.scales.len() >= n
            && w.stride >= k
            && (n == 0 || w.data.len() >= (n - 1) * w.stride + k);
        if !covered || k == 0 || k % 8 != 0 || k > MAX_K {
            gemm_i8_body(a, s, m, w, out, acc)
        } else {
            blocks(a, s, m, w, out, acc)
        }
    }

    /// [`gemm_i8`] in blocks of 6 and 4 rows ([`next_rows`]; the caller
    /// checked that the operands cover the shapes and that `k` is a multiple
    /// of 8 up to [`MAX_K`]). The stack scratch for the expanded rows and
    /// the sums are left uninitialised: each block's [`expand`] writes all
    /// of the scratch that [`insn::dot`] reads, and `dot` writes the sums
    /// that the epilogue reads.
    #[inline(never)]
    fn blocks(a: &[i8], s: &[f32], m: usize, w: &Matrix<'_, i8>, out: &mut [f32], acc: bool) {
        let mut scratch = [MaybeUninit::<u32>::uninit(); SCRATCH];
        let mut sums = [MaybeUninit::<i32>::uninit(); WIDE * COLS];
        let mut i = 0;
        while i < m {
            let rows = next_rows(m - i);
            if rows > ROWS {
                block::<WIDE>(a, s, i, rows, w, out, acc, &mut scratch, &mut sums);
            } else {
                block::<ROWS>(a, s, i, rows, w, out, acc, &mut scratch, &mut sums);
            }
            i += rows;
        }
    }

    /// Rows `i..i + rows` (at most `R`) of [`blocks`] as one `R`-row block:
    /// expanded once, then every weight row in calls of up to [`COLS`].
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn block<const R: usize>(
        a: &[i8],
        s: &[f32],
        i: usize,
        rows: usize,
        w: &Matrix<'_, i8>,
        out: &mut [f32],
        acc: bool,
        scratch: &mut [MaybeUninit<u32>; SCRATCH],
        sums: &mut [MaybeUninit<i32>; WIDE * COLS],
    ) {
        let (k, n, paired) = (w.cols, w.rows, w.pairs);
        let quads = k / 4;
        let scratch = &mut scratch[..quads * 2 * R];
        let sums = &mut sums.as_chunks_mut::<R>().0[..COLS];
        if paired {
            expand::<R, true>(&a[i * k..(i + rows) * k], k, rows, quads, scratch);
        } else {
            expand::<R, false>(&a[i * k..(i + rows) * k], k, rows, quads, scratch);
        }
        let mut col = 0;
        while col < n {
            let cols = COLS.min(n - col);
            // SAFETY: quads is even and >= 2 (k a multiple of 8, k >= 8),
            // cols >= 1; the scratch holds 2 * R * quads words, all written
            // by `expand` above, the weight rows col..col + cols lie in
            // `w.data` (checked by the caller), and `sums` has COLS >= cols
            // entries of R.
            unsafe {
                let (a, w, skip, sums) = (
                    scratch.as_ptr().cast::<u32>(),
                    w.data.as_ptr().add(col * w.stride),
                    w.stride - k,
                    sums.as_mut_ptr().cast::<[i32; R]>(),
                );
                if paired {
                    insn::dot::<R, true>(a, w, quads, skip, cols, sums)
                } else {
                    insn::dot::<R, false>(a, w, quads, skip, cols, sums)
                }
            };
            let scales = &w.scales[col..col + cols];
            // SAFETY: `insn::dot` wrote the first `cols` entries of `sums`
            // (R initialised i32 each, the layout of `[i32; R]`).
            let sums =
                unsafe { core::slice::from_raw_parts(sums.as_ptr().cast::<[i32; R]>(), cols) };
            let out = &mut out[i * n + col..];
            if rows == R {
                let sr = core::array::from_fn(|r| s[i + r]);
                epilogue::<R>(sums, scales, sr, out, n, acc, paired);
            } else {
                epilogue_rows(sums, scales, &s[i..i + rows], out, n, acc, paired);
            }
            col += cols;
        }
    }
}

#[cfg(target_arch = "x86_64")]
impl Kernels {
    /// The kernels compiled with AVX2, FMA and F16C enabled; the int8
    /// product takes packed panels.
    ///
    /// # Safety
    /// The CPU must support AVX2, FMA and F16C (with `std`:
    /// `is_x86_feature_detected!` for each). Calling these kernels on a CPU
    /// without them is undefined behaviour.
    pub unsafe fn x86_avx2_unchecked() -> Self {
        Self {
            name: "x86-avx2",
            f32: x86::f32_entry,
            f16: x86::f16_entry,
            i8: x86::i8_entry,
            packs_i8: Some(x86::pack_entry),
            float: FloatBuild::X86Avx2,
            i8_rows: |_| ROW_BLOCK,
        }
    }

    /// The AVX2 kernels with the int8 product on AVX-512 VNNI.
    ///
    /// # Safety
    /// The CPU must support AVX2, FMA, F16C, AVX-512 F, AVX-512 BW and
    /// AVX-512 VNNI.
    pub unsafe fn x86_avx512_vnni_unchecked() -> Self {
        Self {
            name: "x86-avx512-vnni",
            // SAFETY: the caller guarantees AVX2, FMA and F16C among the rest.
            i8: x86_vnni::i8_entry,
            packs_i8: Some(x86_vnni::pack_entry),
            float: FloatBuild::X86Avx512,
            ..unsafe { Self::x86_avx2_unchecked() }
        }
    }

    /// Every kernel set this CPU runs, portable first and fastest last (for
    /// benchmarks and tests that compare them).
    pub fn supported() -> heapless::Vec<Self, 3> {
        let f = x86_features();
        let mut sets = heapless::Vec::new();
        let _ = sets.push(Self::PORTABLE);
        if f.avx2 {
            // SAFETY: CPUID and XGETBV report AVX2, FMA and F16C with YMM state saved.
            let _ = sets.push(unsafe { Self::x86_avx2_unchecked() });
            if f.avx512_vnni {
                // SAFETY: as above, plus AVX-512 F/BW/VNNI with ZMM state saved.
                let _ = sets.push(unsafe { Self::x86_avx512_vnni_unchecked() });
            }
        }
        sets
    }

    /// The fastest kernels this CPU runs, found with CPUID (no `std` needed).
    pub fn detect() -> Self {
        let f = x86_features();
        if f.avx2 && f.avx512_vnni {
            // SAFETY: CPUID and XGETBV report every feature these kernels use,
            // with the OS saving the AVX and AVX-512 register state.
            unsafe { Self::x86_avx512_vnni_unchecked() }
        } else if f.avx2 {
            // SAFETY: as above, for AVX2, FMA and F16C.
            unsafe { Self::x86_avx2_unchecked() }
        } else {
            Self::PORTABLE
        }
    }
}

/// The CPU features the x86 kernels use, as CPUID and XGETBV report them.
#[cfg(target_arch = "x86_64")]
struct X86Features {
    /// AVX2, FMA and F16C, with the OS saving YMM state.
    avx2: bool,
    /// AVX-512 F, BW and VNNI, with the OS saving ZMM state.
    avx512_vnni: bool,
}

#[cfg(target_arch = "x86_64")]
fn x86_features() -> X86Features {
    // Miri checks the portable paths: it runs neither CPUID nor the SIMD kernels.
    if cfg!(miri) {
        return X86Features {
            avx2: false,
            avx512_vnni: false,
        };
    }
    use core::arch::x86_64::{__cpuid, __cpuid_count, _xgetbv};
    // SAFETY: CPUID exists on every x86-64 CPU; XGETBV is executed only when
    // CPUID reports OSXSAVE.
    unsafe {
        let l1 = __cpuid(1);
        let bit = |r: u32, b: u32| r >> b & 1 == 1;
        if !bit(l1.ecx, 27) {
            return X86Features {
                avx2: false,
                avx512_vnni: false,
            };
        }
        let xcr0 = _xgetbv(0);
        let ymm = xcr0 & 0b110 == 0b110;
        let zmm = xcr0 & 0b1110_0110 == 0b1110_0110;
        let l7 = __cpuid_count(7, 0);
        let avx2 = ymm && bit(l1.ecx, 12) && bit(l1.ecx, 28) && bit(l1.ecx, 29) && bit(l7.ebx, 5);
        let avx512_vnni = zmm && bit(l7.ebx, 16) && bit(l7.ebx, 30) && bit(l7.ecx, 11);
        X86Features { avx2, avx512_vnni }
    }
}

#[cfg(tfgrasp_arm_dsp)]
impl Kernels {
    /// The portable kernels with the int8 product on the DSP extension
    /// (`SMLAD`, `SXTB16`); bit-identical to [`Kernels::PORTABLE`].
    pub const ARM_DSP: Self = Self {
        name: "arm-dsp",
        i8: arm_dsp::gemm_i8,
        i8_rows: arm_dsp::pass_rows,
        ..Self::PORTABLE
    };
}

#[cfg(not(target_arch = "x86_64"))]
impl Kernels {
    /// The fastest kernels for this target: [`Kernels::ARM_DSP`] on a
    /// Cortex-M with the DSP extension, else the portable ones, compiled for
    /// the features the target enables.
    pub fn detect() -> Self {
        #[cfg(tfgrasp_arm_dsp)]
        return Self::ARM_DSP;
        #[cfg(not(tfgrasp_arm_dsp))]
        Self::PORTABLE
    }

    /// Every kernel set this target runs, portable first and fastest last.
    pub fn supported() -> heapless::Vec<Self, 3> {
        let mut sets = heapless::Vec::new();
        let _ = sets.push(Self::PORTABLE);
        #[cfg(tfgrasp_arm_dsp)]
        let _ = sets.push(Self::ARM_DSP);
        sets
    }
}

/// The two window-attention products (`q k^T` and `P v`, f32) as register
/// tiles: 3 query rows x 7 keys and 7 rows x 3 columns, 21 accumulators each.
/// Every element is the portable loops' sum, `0 + a0 b0 + a1 b1 + ...` in
/// reduction order, each step a rounded multiply and a rounded add (on an
/// Arm FPU `VMLA.F32`, which the architecture defines as exactly that, not
/// fused), so the bits equal the portable loops' on every target.
///
/// With `cfg(tfgrasp_arm_fpu)` (a hard-float Armv7E-M or Armv8-M Mainline
/// target, set by the build script) the tiles are inline assembly (`VLDM`
/// operands, `VMLA.F32`); elsewhere they are the Rust model below, which the
/// host tests compare with the portable loops.
pub(crate) mod window {
    use crate::config::WINDOW_TOKENS;

    /// Keys of a query tile, rows of an output tile.
    const N: usize = WINDOW_TOKENS;
    /// The zeros the accumulators start from.
    #[cfg(tfgrasp_arm_fpu)]
    static ZEROS: [f32; 21] = [0.0; 21];

    /// `acc[r][c] = sum_d q[r * hd + d] * kt[d * 49 + c]` for 3 query rows
    /// (`q`, `3 x hd`) and the 49 keys (`kt`, `hd x 49`, transposed keys).
    /// Returns false (and writes nothing) when the operands are too short.
    #[inline(never)]
    pub(crate) fn scores_3(q: &[f32], kt: &[f32], hd: usize, acc: &mut [[f32; N]; 3]) -> bool {
        if hd == 0 || q.len() < 3 * hd || kt.len() < hd * N {
            return false;
        }
        for c in (0..N).step_by(7) {
            #[cfg(tfgrasp_arm_fpu)]
            // SAFETY: rows r < 3 of q (hd values each) and the 7 keys from c
            // of the hd rows of kt lie inside the slices (checked above:
            // c + 7 <= 49); acc[0..3][c..c + 7] are inside `acc`, whose rows
            // are 49 floats apart. The loop runs hd >= 1 times. d0-d15 are
            // declared clobbered; no stack use.
            unsafe {
                let o = acc.as_mut_ptr().cast::<f32>().add(c);
                core::arch::asm!(
                    "vldm {z}, {{s0-s20}}",
                    "2:",
                    "vldmia {q0}!, {{s28}}",
                    "vldmia {q1}!, {{s29}}",
                    "vldmia {q2}!, {{s30}}",
                    "vldmia {k}!, {{s21-s27}}",
                    "add {k}, {k}, #168",
                    "vmla.f32 s0, s28, s21",
                    "vmla.f32 s1, s28, s22",
                    "vmla.f32 s2, s28, s23",
                    "vmla.f32 s3, s28, s24",
                    "vmla.f32 s4, s28, s25",
                    "vmla.f32 s5, s28, s26",
                    "vmla.f32 s6, s28, s27",
                    "vmla.f32 s7, s29, s21",
                    "vmla.f32 s8, s29, s22",
                    "vmla.f32 s9, s29, s23",
                    "vmla.f32 s10, s29, s24",
                    "vmla.f32 s11, s29, s25",
                    "vmla.f32 s12, s29, s26",
                    "vmla.f32 s13, s29, s27",
                    "vmla.f32 s14, s30, s21",
                    "vmla.f32 s15, s30, s22",
                    "vmla.f32 s16, s30, s23",
                    "vmla.f32 s17, s30, s24",
                    "vmla.f32 s18, s30, s25",
                    "vmla.f32 s19, s30, s26",
                    "vmla.f32 s20, s30, s27",
                    "subs {n}, {n}, #1",
                    "bne 2b",
                    "vstmia {o}!, {{s0-s6}}",
                    "add {o}, {o}, #168",
                    "vstmia {o}!, {{s7-s13}}",
                    "add {o}, {o}, #168",
                    "vstmia {o}, {{s14-s20}}",
                    z = in(reg) ZEROS.as_ptr(),
                    q0 = inout(reg) q.as_ptr() => _,
                    q1 = inout(reg) q.as_ptr().add(hd) => _,
                    q2 = inout(reg) q.as_ptr().add(2 * hd) => _,
                    k = inout(reg) kt.as_ptr().add(c) => _,
                    n = inout(reg) hd => _,
                    o = inout(reg) o => _,
                    out("d0") _,
                    out("d1") _,
                    out("d2") _,
                    out("d3") _,
                    out("d4") _,
                    out("d5") _,
                    out("d6") _,
                    out("d7") _,
                    out("d8") _,
                    out("d9") _,
                    out("d10") _,
                    out("d11") _,
                    out("d12") _,
                    out("d13") _,
                    out("d14") _,
                    out("d15") _,
                    options(nostack),
                );
            }
            #[cfg(not(tfgrasp_arm_fpu))]
            {
                let mut t = [[0.0f32; 7]; 3];
                for d in 0..hd {
                    let k = &kt[d * N + c..][..7];
                    for (r, t) in t.iter_mut().enumerate() {
                        let qv = q[r * hd + d];
                        for (a, kv) in t.iter_mut().zip(k) {
                            *a += qv * kv;
                        }
                    }
                }
                for (row, t) in acc.iter_mut().zip(t) {
                    row[c..c + 7].copy_from_slice(&t);
                }
            }
        }
        true
    }

    /// `acc[c] = sum_d q[d] * kt[d * 49 + c]` for one query row (`q`, `hd`
    /// values) and the 49 keys, as [`scores_3`] for a block's last row: per 7
    /// keys and step one 1-float and one 7-float `VLDM` and 7 `VMLA.F32`.
    /// Returns false (and writes nothing) when the operands are too short.
    #[inline(never)]
    pub(crate) fn scores_1(q: &[f32], kt: &[f32], hd: usize, acc: &mut [f32; N]) -> bool {
        if hd == 0 || q.len() < hd || kt.len() < hd * N {
            return false;
        }
        for c in (0..N).step_by(7) {
            #[cfg(tfgrasp_arm_fpu)]
            // SAFETY: q[..hd] and the 7 keys from c of the hd rows of kt lie
            // inside the slices (checked above: c + 7 <= 49), as do
            // acc[c..c + 7]. The loop runs hd >= 1 times. d0-d7 are declared
            // clobbered; no stack use.
            unsafe {
                core::arch::asm!(
                    "vldm {z}, {{s0-s6}}",
                    "2:",
                    "vldmia {q}!, {{s14}}",
                    "vldmia {k}!, {{s7-s13}}",
                    "add {k}, {k}, #168",
                    "vmla.f32 s0, s14, s7",
                    "vmla.f32 s1, s14, s8",
                    "vmla.f32 s2, s14, s9",
                    "vmla.f32 s3, s14, s10",
                    "vmla.f32 s4, s14, s11",
                    "vmla.f32 s5, s14, s12",
                    "vmla.f32 s6, s14, s13",
                    "subs {n}, {n}, #1",
                    "bne 2b",
                    "vstm {o}, {{s0-s6}}",
                    z = in(reg) ZEROS.as_ptr(),
                    q = inout(reg) q.as_ptr() => _,
                    k = inout(reg) kt.as_ptr().add(c) => _,
                    n = inout(reg) hd => _,
                    o = in(reg) acc.as_mut_ptr().add(c),
                    out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                    out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                    options(nostack),
                );
            }
            #[cfg(not(tfgrasp_arm_fpu))]
            {
                let mut t = [0.0f32; 7];
                for d in 0..hd {
                    let qv = q[d];
                    for (a, kv) in t.iter_mut().zip(&kt[d * N + c..][..7]) {
                        *a += qv * kv;
                    }
                }
                acc[c..c + 7].copy_from_slice(&t);
            }
        }
        true
    }

    /// `out[r * hd + j] = sum_t pt[t * 49 + r] * v[t * hd + j]` for the 49
    /// rows `r` and the `hd` columns `j` (`pt` is `P` transposed, `49 x 49`;
    /// `v` is `49 x hd`). Returns false (and writes nothing) when `hd` is not
    /// a multiple of 3 or the operands are too short.
    #[inline(never)]
    pub(crate) fn pv(pt: &[f32], v: &[f32], hd: usize, out: &mut [f32]) -> bool {
        if hd == 0
            || !hd.is_multiple_of(3)
            || pt.len() < N * N
            || v.len() < N * hd
            || out.len() < N * hd
        {
            return false;
        }
        for r in (0..N).step_by(7) {
            for j in (0..hd).step_by(3) {
                #[cfg(tfgrasp_arm_fpu)]
                // SAFETY: pt[t * 49 + r..][..7] and v[t * hd + j..][..3] for
                // t < 49 lie inside the slices (checked above: r + 7 <= 49,
                // j + 3 <= hd), as do out[(r + i) * hd + j..][..3] for i < 7.
                // The loop runs 49 times. d0-d15 are declared clobbered; no
                // stack use.
                unsafe {
                    core::arch::asm!(
                        "vldm {z}, {{s0-s20}}",
                        "2:",
                        "vldmia {p}!, {{s21-s27}}",
                        "add {p}, {p}, #168",
                        "vldmia {v}!, {{s28-s30}}",
                        "add {v}, {v}, {vs}",
                        "vmla.f32 s0, s21, s28",
                        "vmla.f32 s1, s21, s29",
                        "vmla.f32 s2, s21, s30",
                        "vmla.f32 s3, s22, s28",
                        "vmla.f32 s4, s22, s29",
                        "vmla.f32 s5, s22, s30",
                        "vmla.f32 s6, s23, s28",
                        "vmla.f32 s7, s23, s29",
                        "vmla.f32 s8, s23, s30",
                        "vmla.f32 s9, s24, s28",
                        "vmla.f32 s10, s24, s29",
                        "vmla.f32 s11, s24, s30",
                        "vmla.f32 s12, s25, s28",
                        "vmla.f32 s13, s25, s29",
                        "vmla.f32 s14, s25, s30",
                        "vmla.f32 s15, s26, s28",
                        "vmla.f32 s16, s26, s29",
                        "vmla.f32 s17, s26, s30",
                        "vmla.f32 s18, s27, s28",
                        "vmla.f32 s19, s27, s29",
                        "vmla.f32 s20, s27, s30",
                        "subs {n}, {n}, #1",
                        "bne 2b",
                        "vstm {o}, {{s0-s2}}",
                        "add {o}, {o}, {os}",
                        "vstm {o}, {{s3-s5}}",
                        "add {o}, {o}, {os}",
                        "vstm {o}, {{s6-s8}}",
                        "add {o}, {o}, {os}",
                        "vstm {o}, {{s9-s11}}",
                        "add {o}, {o}, {os}",
                        "vstm {o}, {{s12-s14}}",
                        "add {o}, {o}, {os}",
                        "vstm {o}, {{s15-s17}}",
                        "add {o}, {o}, {os}",
                        "vstm {o}, {{s18-s20}}",
                        "add {o}, {o}, {os}",
                        z = in(reg) ZEROS.as_ptr(),
                        p = inout(reg) pt.as_ptr().add(r) => _,
                        v = inout(reg) v.as_ptr().add(j) => _,
                        vs = in(reg) 4 * hd - 12,
                        os = in(reg) 4 * hd,
                        n = inout(reg) N => _,
                        o = inout(reg) out.as_mut_ptr().add(r * hd + j) => _,
                        out("d0") _,
                        out("d1") _,
                        out("d2") _,
                        out("d3") _,
                        out("d4") _,
                        out("d5") _,
                        out("d6") _,
                        out("d7") _,
                        out("d8") _,
                        out("d9") _,
                        out("d10") _,
                        out("d11") _,
                        out("d12") _,
                        out("d13") _,
                        out("d14") _,
                        out("d15") _,
                        options(nostack),
                    );
                }
                #[cfg(not(tfgrasp_arm_fpu))]
                {
                    let mut t = [[0.0f32; 3]; 7];
                    for k in 0..N {
                        let vr = &v[k * hd + j..][..3];
                        for (i, t) in t.iter_mut().enumerate() {
                            let p = pt[k * N + r + i];
                            for (a, vv) in t.iter_mut().zip(vr) {
                                *a += p * vv;
                            }
                        }
                    }
                    for (i, t) in t.iter().enumerate() {
                        out[(r + i) * hd + j..][..3].copy_from_slice(t);
                    }
                }
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The window tiles (their Rust model on the host) give the bits of
    /// plain sequential sums, `0 + a0 b0 + a1 b1 + ...`, the portable loops' order.
    #[test]
    fn window_tiles_are_sequential_sums() {
        const N: usize = crate::config::WINDOW_TOKENS;
        for hd in [3usize, 8, 24, 48] {
            let q: std::vec::Vec<f32> = values(3 * hd, hd as u32).collect();
            let kt: std::vec::Vec<f32> = values(hd * N, 7 + hd as u32).collect();
            let mut acc = [[0.0f32; N]; 3];
            assert!(window::scores_3(&q, &kt, hd, &mut acc));
            let mut last = [0.0f32; N];
            assert!(window::scores_1(&q[2 * hd..], &kt, hd, &mut last));
            for r in 0..3 {
                for c in 0..N {
                    let mut s = 0.0f32;
                    for d in 0..hd {
                        s += q[r * hd + d] * kt[d * N + c];
                    }
                    assert_eq!(acc[r][c].to_bits(), s.to_bits(), "hd {hd} r {r} c {c}");
                    if r == 2 {
                        assert_eq!(last[c].to_bits(), s.to_bits(), "hd {hd} one row, c {c}");
                    }
                }
            }
            assert!(!window::scores_1(&q[..hd - 1], &kt, hd, &mut last));
            let pt: std::vec::Vec<f32> = values(N * N, 3 + hd as u32).collect();
            let v: std::vec::Vec<f32> = values(N * hd, 5 + hd as u32).collect();
            let mut out = std::vec![0.0f32; N * hd];
            assert_eq!(window::pv(&pt, &v, hd, &mut out), hd.is_multiple_of(3));
            if hd.is_multiple_of(3) {
                for r in 0..N {
                    for j in 0..hd {
                        let mut s = 0.0f32;
                        for t in 0..N {
                            s += pt[t * N + r] * v[t * hd + j];
                        }
                        assert_eq!(
                            out[r * hd + j].to_bits(),
                            s.to_bits(),
                            "hd {hd} r {r} j {j}"
                        );
                    }
                }
            }
        }
        let mut acc = [[0.0f32; N]; 3];
        assert!(!window::scores_3(&[0.0; 5], &[0.0; 2 * N], 2, &mut acc));
    }

    /// Deterministic values in [-1, 1).
    fn values(n: usize, seed: u32) -> impl Iterator<Item = f32> {
        let mut x = seed.wrapping_mul(2_654_435_761).max(1);
        (0..n).map(move |_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x as f32 / u32::MAX as f32) * 2.0 - 1.0
        })
    }

    fn kernel_sets() -> impl Iterator<Item = Kernels> {
        Kernels::supported().into_iter()
    }

    /// Shapes around the block sizes (4 rows x 2 columns) and lane widths (8, 16).
    const SHAPES: [(usize, usize, usize); 15] = [
        (1, 1, 1),
        (3, 1, 7),
        (4, 2, 8),
        (5, 3, 15),
        (7, 5, 16),
        (9, 4, 17),
        (49, 24, 24),
        (8, 33, 49),
        (2, 7, 200),
        (6, 9, 64),
        (4, 4, 65),
        (3, 5, 130),
        (49, 48, 48),
        (13, 7, 129),
        (8, 20, 384),
    ];

    /// Int8 shapes beyond [`SHAPES`]: the VNNI panel (16 columns), register
    /// block (8 rows) and row group (64), the network's reductions, the
    /// longest reduction the VNNI scratch holds and one past it.
    const INT8_SHAPES: [(usize, usize, usize); 9] = [
        (8, 16, 48),
        (49, 16, 96),
        (8, 768, 48),
        (70, 17, 20),
        (65, 33, 66),
        (9, 31, 1536),
        (3, 18, 3072),
        (2, 3, 3073),
        (0, 5, 8),
    ];

    #[test]
    fn int8_kernels_agree_bit_for_bit() {
        for (m, n, k) in SHAPES.into_iter().chain(INT8_SHAPES) {
            let mut a: std::vec::Vec<i8> = values(m * k, 1).map(|v| (v * 127.0) as i8).collect();
            // A weight matrix with 5 spare columns, so that rows are strided.
            let stride = k + 5;
            let mut w: std::vec::Vec<i8> =
                values(n * stride, 2).map(|v| (v * 127.0) as i8).collect();
            // The extremes of both operands (the VNNI kernel offsets one of them).
            for v in a.iter_mut().step_by(7) {
                *v = -128;
            }
            for v in a.iter_mut().skip(3).step_by(11) {
                *v = 127;
            }
            for v in w.iter_mut().step_by(5) {
                *v = -128;
            }
            for v in w.iter_mut().skip(2).step_by(13) {
                *v = 127;
            }
            let ws: std::vec::Vec<f32> = values(n, 3).map(|v| v.abs() + 0.01).collect();
            let s: std::vec::Vec<f32> = values(m, 4).map(|v| v.abs() + 0.01).collect();
            let full = Matrix {
                rows: n,
                cols: stride,
                stride,
                data: &w,
                scales: &ws,
                panels: None,
                pairs: false,
            };
            let mat = full.column_block(5, stride);
            let mut reference = std::vec![0.0f32; m * n];
            for i in 0..m {
                for j in 0..n {
                    let dot: i32 = (0..k)
                        .map(|p| i32::from(a[i * k + p]) * i32::from(w[j * stride + 5 + p]))
                        .sum();
                    reference[i * n + j] = dot as f32 * (s[i] * ws[j]);
                }
            }
            for kernels in kernel_sets() {
                let mut out = std::vec![1.0f32; m * n];
                (kernels.i8)(&a, &s, m, &mat, &mut out, false);
                assert_eq!(out, reference, "{} m={m} n={n} k={k}", kernels.name);
                (kernels.i8)(&a, &s, m, &mat, &mut out, true);
                let doubled: std::vec::Vec<f32> = reference.iter().map(|v| v + v).collect();
                assert_eq!(out, doubled, "{} accumulate", kernels.name);
            }
        }
    }

    /// Every packing kernel set's panels, read by every packing set's
    /// product (each reads the others' panels: one layout), give the
    /// portable kernel's bits; every packer writes the same bytes.
    #[test]
    fn packed_panels_give_the_portable_bits() {
        let packers: std::vec::Vec<Kernels> =
            kernel_sets().filter(|k| k.packs_i8.is_some()).collect();
        if packers.is_empty() {
            // Only the x86 AVX2 and AVX-512 VNNI products take panels.
            assert!(kernel_sets().all(|k| k.packs_i8.is_none()));
            return;
        }
        for packer in &packers {
            for reader in &packers {
                packed_panels_case(packer, reader);
            }
        }
    }

    /// Packers of the same matrices write the same groups.
    #[test]
    fn packers_write_the_same_bytes() {
        let packers: std::vec::Vec<Kernels> =
            kernel_sets().filter(|k| k.packs_i8.is_some()).collect();
        for (rows, cols, block) in [(72, 24, 24), (33, 70, 33), (40, 9, 8), (17, 1536, 17)] {
            let stride = cols + 3;
            let w: std::vec::Vec<i8> = values(rows * stride, 9)
                .map(|v| (v * 128.0).clamp(-128.0, 127.0) as i8)
                .collect();
            let plain = Matrix {
                rows,
                cols,
                stride,
                data: &w,
                scales: &[],
                panels: None,
                pairs: false,
            };
            let mut first: Option<std::vec::Vec<PanelGroup>> = None;
            for packer in &packers {
                let mut store = std::vec![PanelGroup::ZERO; Panels::groups_for(rows, cols, block)];
                let pack = packer.packs_i8.expect("packer");
                assert!(pack(&plain, block, &mut store).is_some(), "{}", packer.name);
                match &first {
                    Some(f) => assert_eq!(f, &store, "{} rows {rows} cols {cols}", packer.name),
                    None => first = Some(store),
                }
            }
        }
    }

    /// [`packed_panels_give_the_portable_bits`] for panels of `packer` read by `reader`.
    fn packed_panels_case(packer: &Kernels, reader: &Kernels) {
        let pack = packer.packs_i8.expect("packer");
        // (rows, cols, block rows): qkv with 24- and 48-wide heads, the final
        // expand of embed 24, whole matrices of odd sizes, a long reduction.
        let cases = [
            (72, 24, 24),
            (144, 48, 48),
            (384, 24, 24),
            (96, 384, 96),
            (33, 70, 33),
            (17, 1536, 17),
            (40, 9, 8),
        ];
        for (rows, cols, block) in cases {
            let stride = cols + 3;
            let w: std::vec::Vec<i8> = values(rows * stride, 5)
                .map(|v| (v * 127.0) as i8)
                .map(|v| if v == -127 { -128 } else { v })
                .collect();
            let ws: std::vec::Vec<f32> = values(rows, 6).map(|v| v.abs() + 0.01).collect();
            let plain = Matrix {
                rows,
                cols,
                stride,
                data: &w,
                scales: &ws,
                panels: None,
                pairs: false,
            };
            let mut store = std::vec![PanelGroup::ZERO; Panels::groups_for(rows, cols, block)];
            let short = store.len() - 1;
            assert!(
                pack(&plain, block, &mut store[..short]).is_none(),
                "a short store is refused"
            );
            let packed = plain.with_panels(pack(&plain, block, &mut store).expect("packs"));
            // (view of the packed matrix, the same view of the plain one, whether it keeps panels)
            let mut views = std::vec![(packed, plain, true)];
            for b in 0..rows.div_ceil(block) {
                let (lo, hi) = (b * block, ((b + 1) * block).min(rows));
                views.push((packed.row_block(lo, hi), plain.row_block(lo, hi), true));
            }
            if rows > block + 8 {
                let multi = block.is_multiple_of(PANEL_ROWS);
                views.push((
                    packed.row_block(block, rows),
                    plain.row_block(block, rows),
                    multi,
                ));
                // Starts inside a block, or spans blocks of part panels: no panels.
                views.push((packed.row_block(8, rows), plain.row_block(8, rows), false));
            }
            for lo in [4, 3] {
                if cols > lo {
                    let keep = lo % 4 == 0;
                    views.push((
                        packed.column_block(lo, cols),
                        plain.column_block(lo, cols),
                        keep,
                    ));
                    views.push((
                        packed.column_block(0, cols - lo),
                        plain.column_block(0, cols - lo),
                        true,
                    ));
                }
            }
            for (i, (pv, view, keeps)) in views.into_iter().enumerate() {
                assert_eq!(
                    pv.panels.is_some(),
                    keeps,
                    "rows {rows} cols {cols} view {i}"
                );
                let (n, k) = (view.rows, view.cols);
                for m in [1, 3, 8, 49, 70] {
                    let mut a: std::vec::Vec<i8> =
                        values(m * k, 7).map(|v| (v * 127.0) as i8).collect();
                    for v in a.iter_mut().step_by(7) {
                        *v = -128;
                    }
                    let s: std::vec::Vec<f32> = values(m, 8).map(|v| v.abs() + 0.01).collect();
                    for accumulate in [false, true] {
                        let mut reference = std::vec![0.5f32; m * n];
                        (Kernels::PORTABLE.i8)(&a, &s, m, &view, &mut reference, accumulate);
                        let mut out = std::vec![0.5f32; m * n];
                        (reader.i8)(&a, &s, m, &pv, &mut out, accumulate);
                        assert!(
                            out.iter()
                                .zip(&reference)
                                .all(|(x, y)| x.to_bits() == y.to_bits()),
                            "{} panels read by {}: rows {rows} cols {cols} block {block} \
                             view {i} m {m} accumulate {accumulate}",
                            packer.name,
                            reader.name
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn dsp_instruction_models_match_their_definitions() {
        use arm_dsp::{smlad, sxtb16, sxtb16_ror8};
        // Bytes (LE) 0x01, 0x7f, 0xff, 0x80: 1, 127, -1, -128.
        let x = 0x80ff_7f01u32;
        assert_eq!(sxtb16(x), 0xffff_0001);
        assert_eq!(sxtb16_ror8(x), 0xff80_007f);
        // (1 x 127) + (-1 x -128) + 5.
        assert_eq!(smlad(sxtb16(x), sxtb16_ror8(x), 5), 127 + 128 + 5);
        assert_eq!(smlad(0x8000_8000, 0x8000_8000, 0), i32::MIN);
    }

    #[test]
    fn dsp_kernel_passes_take_6_rows_up_to_its_scratch() {
        for k in [8, 24, 512, 768] {
            assert_eq!(arm_dsp::pass_rows(k), 6, "k = {k}");
        }
        for k in [4, 12, 772, 776] {
            assert_eq!(arm_dsp::pass_rows(k), 4, "k = {k}");
        }
    }

    #[test]
    fn dsp_int8_kernel_agrees_bit_for_bit() {
        // Beyond the shared shapes: the scratch at its limit (6-row blocks
        // up to 768), every remainder of the
        // row blocks (m from 1 to 13), every entry into the 8-quad loop
        // (k = 8 to 64), and reductions past the scratch (the portable
        // fallback).
        let mut extra = std::vec![
            (49, 24, 24),
            (8, 3, 64),
            (5, 2, 68),
            (9, 5, 192),
            (4, 3, 388),
            (17, 3, 512),
            (13, 2, 520),
            (6, 2, 768),
            (7, 2, 768),
            (3, 2, 772),
            (64, 24, 24),
        ];
        for m in 1..=13 {
            extra.push((m, 3, 40));
        }
        for k in (8..=64).step_by(8) {
            extra.push((6, 2, k));
            extra.push((4, 2, k));
        }
        for (m, n, k) in SHAPES.into_iter().chain(extra) {
            let a: std::vec::Vec<i8> = values(m * k, 11).map(|v| (v * 127.0) as i8).collect();
            let mut w: std::vec::Vec<i8> = values(n * k, 12).map(|v| (v * 127.0) as i8).collect();
            // The extremes, where a 16-bit lane product would overflow if
            // sign extension went wrong.
            w[0] = -128;
            let ws: std::vec::Vec<f32> = values(n, 13).map(|v| v.abs() + 0.01).collect();
            let s: std::vec::Vec<f32> = values(m, 14).map(|v| v.abs() + 0.01).collect();
            let mat = Matrix {
                rows: n,
                cols: k,
                stride: k,
                data: &w,
                scales: &ws,
                panels: None,
                pairs: false,
            };
            // The same shape as the right-hand column block of a wider matrix.
            let wide: std::vec::Vec<i8> = w
                .chunks(k)
                .flat_map(|r| {
                    values(8, 15)
                        .map(|v| (v * 127.0) as i8)
                        .chain(r.iter().copied())
                })
                .collect();
            let wide = Matrix {
                rows: n,
                cols: k + 8,
                stride: k + 8,
                data: &wide,
                scales: &ws,
                panels: None,
                pairs: false,
            };
            for mat in [mat, wide.column_block(8, k + 8)] {
                let mut reference = std::vec![0.0f32; m * n];
                gemm_i8_body(&a, &s, m, &mat, &mut reference, false);
                let mut out = std::vec![3.0f32; m * n];
                arm_dsp::gemm_i8(&a, &s, m, &mat, &mut out, false);
                assert_eq!(out, reference, "m={m} n={n} k={k} stride={}", mat.stride);
                gemm_i8_body(&a, &s, m, &mat, &mut reference, true);
                arm_dsp::gemm_i8(&a, &s, m, &mat, &mut out, true);
                assert_eq!(out, reference, "accumulate m={m} n={n} k={k}");
            }
        }
    }

    #[test]
    fn paired_weights_give_the_plain_bits_in_every_kernel() {
        // The DSP kernel's shapes (every remainder of its row blocks, every
        // entry into its 8-quad loop, its 6-row scratch) and the portable
        // fallback's (k not a multiple of 8), up to the longest paired row,
        // whose dot products reach 520 * 127 * 127, just under 2^23.
        let mut shapes = std::vec![
            (9, 5, 192),
            (13, 2, 520),
            (6, 3, 510),
            (5, 3, 66),
            (49, 24, 24)
        ];
        shapes.extend((1..=13).map(|m| (m, 3, 40)));
        shapes.extend((8..=64).step_by(8).flat_map(|k| [(6, 2, k), (4, 2, k)]));
        for (m, n, k) in SHAPES.into_iter().chain(shapes) {
            if k % 2 != 0 || k > crate::blob::PAIRS_MAX_COLS {
                continue;
            }
            let mut a: std::vec::Vec<i8> = values(m * k, 21).map(|v| (v * 127.0) as i8).collect();
            let mut w: std::vec::Vec<i8> = values(n * k, 22).map(|v| (v * 127.0) as i8).collect();
            // The extremes: the largest dot product (row 0 of both) and the
            // lanes 256 a0 - a1 at their ends.
            a[..k].fill(127);
            w[..k].fill(127);
            if m > 1 {
                for (j, v) in a[k..2 * k].iter_mut().enumerate() {
                    *v = if j % 2 == 0 { -127 } else { 127 };
                }
            }
            let mut paired = std::vec![0u8; w.len()];
            crate::blob::encode_pairs(&w, k, &mut paired).unwrap();
            let paired: &[i8] = bytemuck::cast_slice(&paired);
            let ws: std::vec::Vec<f32> = values(n, 23).map(|v| v.abs() + 0.01).collect();
            let s: std::vec::Vec<f32> = values(m, 24).map(|v| v.abs() + 0.01).collect();
            let plain = Matrix {
                rows: n,
                cols: k,
                stride: k,
                data: &w,
                scales: &ws,
                panels: None,
                pairs: false,
            };
            let pairs = Matrix {
                data: paired,
                pairs: true,
                ..plain
            };
            for acc in [false, true] {
                let mut reference = std::vec![0.5f32; m * n];
                gemm_i8_body(&a, &s, m, &plain, &mut reference, acc);
                let mut out = std::vec![0.5f32; m * n];
                gemm_i8_body(&a, &s, m, &pairs, &mut out, acc);
                assert_eq!(out, reference, "portable m={m} n={n} k={k} acc={acc}");
                out.fill(0.5);
                arm_dsp::gemm_i8(&a, &s, m, &pairs, &mut out, acc);
                assert_eq!(out, reference, "DSP m={m} n={n} k={k} acc={acc}");
                for kernels in kernel_sets() {
                    out.fill(0.5);
                    (kernels.i8)(&a, &s, m, &pairs, &mut out, acc);
                    assert_eq!(out, reference, "{kernels:?} m={m} n={n} k={k} acc={acc}");
                }
            }
            for pack in kernel_sets().filter_map(|k| k.packs_i8) {
                let mut store = std::vec![PanelGroup([0; 64]); Panels::groups_for(n, k, n)];
                assert!(pack(&pairs, n, &mut store).is_none(), "paired rows packed");
            }
        }
    }

    #[test]
    fn float_kernels_agree_bit_for_bit_and_within_rounding() {
        for (m, n, k) in SHAPES {
            let a: std::vec::Vec<f32> = values(m * k, 5).collect();
            let w: std::vec::Vec<f32> = values(n * k, 6).collect();
            let wh: std::vec::Vec<f16> = w.iter().map(|v| f16::from_f32(*v)).collect();
            let mat = Matrix {
                rows: n,
                cols: k,
                stride: k,
                data: &w,
                scales: &[],
                panels: None,
                pairs: false,
            };
            let math = Matrix {
                rows: n,
                cols: k,
                stride: k,
                data: &wh,
                scales: &[],
                panels: None,
                pairs: false,
            };
            let mut exact = std::vec![0.0f64; m * n];
            for i in 0..m {
                for j in 0..n {
                    exact[i * n + j] = (0..k)
                        .map(|p| f64::from(a[i * k + p]) * f64::from(w[j * k + p]))
                        .sum();
                }
            }
            let tol = 1e-5 * k as f64;
            let mut portable = std::vec![0.0f32; m * n];
            gemm_f32_body(&a, m, &mat, &mut portable, false);
            let mut portable_h = std::vec![0.0f32; m * n];
            gemm_f16_body(&a, m, &math, &mut portable_h, false);
            for kernels in kernel_sets() {
                // The contract: the portable kernel's bits, plain and accumulating.
                let mut bits = std::vec![7.0f32; m * n];
                (kernels.f32)(&a, m, &mat, &mut bits, false);
                assert_eq!(bits, portable, "{} f32 m={m} n={n} k={k}", kernels.name);
                (kernels.f32)(&a, m, &mat, &mut bits, true);
                let twice: std::vec::Vec<f32> = portable.iter().map(|v| v + v).collect();
                assert_eq!(bits, twice, "{} f32 accumulate", kernels.name);
                (kernels.f16)(&a, m, &math, &mut bits, false);
                assert_eq!(bits, portable_h, "{} f16 m={m} n={n} k={k}", kernels.name);
                let mut twice_h = portable_h.clone();
                gemm_f16_body(&a, m, &math, &mut twice_h, true);
                (kernels.f16)(&a, m, &math, &mut bits, true);
                assert_eq!(bits, twice_h, "{} f16 accumulate", kernels.name);
                let mut out = std::vec![0.0f32; m * n];
                (kernels.f32)(&a, m, &mat, &mut out, false);
                for (o, e) in out.iter().zip(&exact) {
                    assert!(
                        (f64::from(*o) - e).abs() <= tol,
                        "{} f32 m={m} n={n} k={k}",
                        kernels.name
                    );
                }
                (kernels.f16)(&a, m, &math, &mut out, false);
                for (o, e) in out.iter().zip(&exact) {
                    // f16 weights carry a relative error of 2^-11 each.
                    assert!(
                        (f64::from(*o) - e).abs() <= 1e-3 * k as f64,
                        "{} f16 m={m} n={n} k={k}",
                        kernels.name
                    );
                }
            }
        }
    }

    #[test]
    fn column_blocks_use_the_row_stride() {
        let (m, n, k) = (5, 3, 40);
        let a: std::vec::Vec<f32> = values(m * 16, 7).collect();
        let w: std::vec::Vec<f32> = values(n * k, 8).collect();
        let full = Matrix {
            rows: n,
            cols: k,
            stride: k,
            data: &w,
            scales: &[],
            panels: None,
            pairs: false,
        };
        let block = full.column_block(24, 40);
        for kernels in kernel_sets() {
            let mut out = std::vec![0.0f32; m * n];
            (kernels.f32)(&a, m, &block, &mut out, false);
            for i in 0..m {
                for j in 0..n {
                    let e: f32 = (0..16).map(|p| a[i * 16 + p] * w[j * k + 24 + p]).sum();
                    assert!((out[i * n + j] - e).abs() < 1e-4, "{}", kernels.name);
                }
            }
        }
    }
}
