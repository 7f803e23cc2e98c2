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
//! compiled with AVX2 and FMA enabled ([`Kernels::x86_avx2_unchecked`]); feature
//! detection needs `std`, so the host program detects and picks the table.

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
    };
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
            let s = dot_i8_block([rows(i), rows(i + 1), rows(i + 2), rows(i + 3)], wr);
            for r in 0..ROW_BLOCK {
                let scale = a_scales[i + r] * w_scale;
                write(&mut out[(i + r) * n + col], s[r] as f32 * scale, accumulate);
            }
            i += ROW_BLOCK;
        }
        while i < m {
            let [s] = dot_i8_block([rows(i)], wr);
            write(
                &mut out[i * n + col],
                s as f32 * a_scales[i] * w_scale,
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

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::*;

    #[target_feature(enable = "avx2,fma")]
    unsafe fn gemm_f32_avx2(a: &[f32], m: usize, w: &Matrix<'_, f32>, out: &mut [f32], acc: bool) {
        gemm_f32_body(a, m, w, out, acc)
    }

    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn gemm_f16_avx2(a: &[f32], m: usize, w: &Matrix<'_, f16>, out: &mut [f32], acc: bool) {
        gemm_f16_body(a, m, w, out, acc)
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
        gemm_i8_body(a, s, m, w, out, acc)
    }

    pub(super) fn f32_entry(a: &[f32], m: usize, w: &Matrix<'_, f32>, out: &mut [f32], acc: bool) {
        // SAFETY: this entry is only reachable through `Kernels::x86_avx2_unchecked`,
        // whose caller guarantees that the CPU supports AVX2, FMA and F16C.
        unsafe { gemm_f32_avx2(a, m, w, out, acc) }
    }

    pub(super) fn f16_entry(a: &[f32], m: usize, w: &Matrix<'_, f16>, out: &mut [f32], acc: bool) {
        // SAFETY: as for `f32_entry`.
        unsafe { gemm_f16_avx2(a, m, w, out, acc) }
    }

    pub(super) fn i8_entry(
        a: &[i8],
        s: &[f32],
        m: usize,
        w: &Matrix<'_, i8>,
        out: &mut [f32],
        acc: bool,
    ) {
        // SAFETY: as for `f32_entry`.
        unsafe { gemm_i8_avx2(a, s, m, w, out, acc) }
    }
}

#[cfg(target_arch = "x86_64")]
impl Kernels {
    /// The kernels compiled with AVX2, FMA and F16C enabled.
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
        }
    }
}
