//! What each precision stores and how it converts: one trait, three implementations.
//!
//! | precision | weights | stored activations | kernel inputs | arithmetic | output planes (q / angle / width) |
//! |---|---|---|---|---|---|
//! | [`F32`] | f32 | f32 | f32 | f32 | f32 / f32 / f32 |
//! | [`F16`] | f16 | f32 | f32 | f32 (weights widened in the kernel) | f32 / f32 / f32 |
//! | [`Int8`] | i8, per-row scale | i8, per-tensor scale | i8 | i32 accumulation, f32 elsewhere | i16 / i8 / i8 |
//!
//! In int8, only matrix products run on integers (i32 accumulation, exact).
//! Activations are int8 with these scales:
//!
//! - **Calibrated per-tensor scales** (from the blob, see [`crate::points`])
//!   for the network input, the attention outputs (written head by head, so
//!   no row is complete before it is quantised) and the quality and width
//!   output planes.
//! - **Per-token scales** for the stored token tensors (residual stream and
//!   skips): each row is stored with its own scale (largest magnitude / 127),
//!   kept beside the tensor (4 bytes a token, counted in the memory plan), so
//!   in-place updates need no global rescale.
//! - **Per-row scales** for the rows a LayerNorm or the MLP's ReLU hands to a
//!   matrix product, taken from the row itself: it already exists in f32, so
//!   this costs one pass over it.
//!
//! The kernels take one scale per input row, so all three feed the same
//! product. Measured on the trained c48 model (sin head, the smallest of the
//! four), cosine similarity to f32 went from 0.986 with calibrated per-tensor
//! scales everywhere to 0.992 with these, and every fixture's top-1 grasp
//! now matches f32.
//!
//! Everything else runs in f32 on dequantised values: LayerNorm, softmax and
//! the two attention products of a window (49x49 per head, on the f32
//! kernel), residual adds (the block reads its input rows at their scales and
//! stores the sums at new ones), the patch expands' reshape and LayerNorm
//! (pure indexing, then f32), and the heads. The decoder's concat linears run
//! two int8 products (current tensor and skip, each at its own row scales)
//! into one f32 accumulator. A Cortex-M7 has a single-precision FPU, so this
//! keeps the 1.6 G multiply-adds on integers and the few million nonlinear
//! operations in floating point.

use half::f16;

use crate::blob::Precision;
use crate::kernels::Kernels;
use crate::maps::MapElem;
use crate::network::{Matrix, WeightElem};

/// Element types and conversions of one precision.
pub trait Numerics: 'static {
    /// The blob precision this implements.
    const PRECISION: Precision;
    /// Stored weight element.
    type Weight: WeightElem;
    /// Stored activation element.
    type Act: bytemuck::Pod + Default;
    /// Matrix-kernel input element.
    type KernelIn: bytemuck::Pod + Default;
    /// Quality plane element.
    type Quality: MapElem;
    /// Angle plane element.
    type Angle: MapElem;
    /// Width plane element.
    type Width: MapElem;

    /// Stores `value`; `inv_scale` is the reciprocal of the point's scale.
    fn store(value: f32, inv_scale: f32) -> Self::Act;
    /// The value a stored activation stands for.
    fn load(act: Self::Act, scale: f32) -> f32;
    /// Converts `value` to a kernel input.
    fn to_kernel(value: f32, inv_scale: f32) -> Self::KernelIn;
    /// The value a kernel input stands for.
    fn from_kernel(k: Self::KernelIn, scale: f32) -> f32;
    /// A stored activation as kernel input at the same scale.
    fn act_to_kernel(act: Self::Act) -> Self::KernelIn;
    /// The scale at which `row` becomes a kernel-input row (1 for floats; the
    /// row's largest magnitude over 127 for int8).
    fn row_scale(row: &[f32]) -> f32;
    /// `out (+)= a (m rows, row i at scale a_scales[i]) x w^T`.
    fn gemm(
        kernels: &Kernels,
        a: &[Self::KernelIn],
        a_scales: &[f32],
        m: usize,
        w: &Matrix<'_, Self::Weight>,
        out: &mut [f32],
        accumulate: bool,
    );
}

/// The f32 host reference.
pub struct F32;
/// f16 weights, f32 activations and arithmetic.
pub struct F16;
/// int8 weights and activations.
pub struct Int8;

/// The two float precisions differ only in their weight type and kernel.
macro_rules! float_numerics {
    ($name:ty, $precision:expr, $weight:ty, $kernel:ident) => {
        impl Numerics for $name {
            const PRECISION: Precision = $precision;
            type Weight = $weight;
            type Act = f32;
            type KernelIn = f32;
            type Quality = f32;
            type Angle = f32;
            type Width = f32;

            #[inline(always)]
            fn store(value: f32, _: f32) -> f32 {
                value
            }
            #[inline(always)]
            fn load(act: f32, _: f32) -> f32 {
                act
            }
            #[inline(always)]
            fn to_kernel(value: f32, _: f32) -> f32 {
                value
            }
            #[inline(always)]
            fn from_kernel(k: f32, _: f32) -> f32 {
                k
            }
            #[inline(always)]
            fn act_to_kernel(act: f32) -> f32 {
                act
            }
            #[inline(always)]
            fn row_scale(_: &[f32]) -> f32 {
                1.0
            }
            fn gemm(
                k: &Kernels,
                a: &[f32],
                _: &[f32],
                m: usize,
                w: &Matrix<'_, $weight>,
                out: &mut [f32],
                acc: bool,
            ) {
                (k.$kernel)(a, m, w, out, acc)
            }
        }
    };
}

float_numerics!(F32, Precision::F32, f32, f32);
float_numerics!(F16, Precision::F16, f16, f16);

/// Symmetric int8 quantisation: `round(value / scale)` clamped to ±127.
#[inline(always)]
pub fn quantize_i8(value: f32, inv_scale: f32) -> i8 {
    if cfg!(tfgrasp_arm_fpu) {
        return quantize_i8_branch_free(value, inv_scale);
    }
    let q = value * inv_scale;
    // Round half away from zero without libm, clamped in float (NaN gives 0),
    // so that a loop of these vectorises without the fix-ups of a saturating cast.
    let r = if q >= 0.0 {
        (q + 0.5).min(127.0)
    } else if q < 0.0 {
        (q - 0.5).max(-127.0)
    } else {
        0.0
    };
    // SAFETY: `r` is finite and within [-127, 127], so truncation fits an i8.
    unsafe { r.to_int_unchecked::<i8>() }
}

/// [`quantize_i8`] without branches, the same result for every input (what
/// an Arm FPU runs, `VCVT.S32.F32` being a saturating truncation with NaN to
/// 0): `|q| + 0.5` rounds as `q ± 0.5` does, mirrored (round to nearest
/// is symmetric), so the magnitude is its saturating truncation clamped to
/// 127 (`USAT`; NaN gives 0), and `q`'s sign bit then negates it (`EOR`
/// and `SUB` with the bit spread by an arithmetic shift): 10 instructions
/// an element on a Cortex-M7, where the half taking `q`'s sign bit and a
/// signed clamp took 15.
#[inline(always)]
pub fn quantize_i8_branch_free(value: f32, inv_scale: f32) -> i8 {
    let q = value * inv_scale;
    let magnitude = ((q.abs() + 0.5) as i32).clamp(0, 127);
    let sign = (q.to_bits() as i32) >> 31;
    ((magnitude ^ sign) - sign) as i8
}

impl Numerics for Int8 {
    const PRECISION: Precision = Precision::Int8;
    type Weight = i8;
    type Act = i8;
    type KernelIn = i8;
    type Quality = i16;
    type Angle = i8;
    type Width = i8;

    #[inline(always)]
    fn store(value: f32, inv_scale: f32) -> i8 {
        quantize_i8(value, inv_scale)
    }
    #[inline(always)]
    fn load(act: i8, scale: f32) -> f32 {
        f32::from(act) * scale
    }
    #[inline(always)]
    fn to_kernel(value: f32, inv_scale: f32) -> i8 {
        quantize_i8(value, inv_scale)
    }
    #[inline(always)]
    fn from_kernel(k: i8, scale: f32) -> f32 {
        f32::from(k) * scale
    }
    #[inline(always)]
    fn act_to_kernel(act: i8) -> i8 {
        act
    }
    #[inline(always)]
    fn row_scale(row: &[f32]) -> f32 {
        // Eight running maxima, so that the loop vectorises.
        let mut lanes = [0.0f32; 8];
        let mut chunks = row.chunks_exact(8);
        for chunk in &mut chunks {
            for (m, v) in lanes.iter_mut().zip(chunk) {
                // A plain comparison (a single max instruction): the lanes
                // start at 0 and `abs` is never -0, so this is `f32::max`.
                let a = v.abs();
                // On an Arm FPU `f32::max` is one `VMAXNM`, where the
                // comparison takes three (`VCMP`, `VMRS`, `VSEL`).
                *m = if cfg!(tfgrasp_arm_fpu) {
                    m.max(a)
                } else if a > *m {
                    a
                } else {
                    *m
                };
            }
        }
        let tail = chunks
            .remainder()
            .iter()
            .fold(0.0f32, |m, v| m.max(v.abs()));
        let max = lanes.iter().fold(tail, |m, v| m.max(*v));
        if max > 0.0 {
            max / 127.0
        } else {
            1.0
        }
    }
    fn gemm(
        k: &Kernels,
        a: &[i8],
        s: &[f32],
        m: usize,
        w: &Matrix<'_, i8>,
        out: &mut [f32],
        acc: bool,
    ) {
        (k.i8)(a, s, m, w, out, acc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantize_rounds_half_away_from_zero_and_saturates() {
        let cases = [
            (0.0, 0),
            (0.49, 0),
            (0.5, 1),
            (-0.5, -1),
            (1.49, 1),
            (-2.5, -3),
            (126.6, 127),
            (127.4, 127),
            (1e30, 127),
            (-1e30, -127),
            (f32::INFINITY, 127),
            (f32::NEG_INFINITY, -127),
            (f32::NAN, 0),
        ];
        for (v, q) in cases {
            assert_eq!(quantize_i8(v, 1.0), q, "{v}");
        }
        // The old saturating-cast formulation, on a sweep.
        let mut v = -300.0f32;
        while v < 300.0 {
            let r = if v >= 0.0 { v + 0.5 } else { v - 0.5 };
            assert_eq!(
                quantize_i8(v, 1.0),
                (r as i32).clamp(-127, 127) as i8,
                "{v}"
            );
            v += 0.0137;
        }
    }

    #[test]
    fn branch_free_quantize_matches() {
        let special = [
            0.0f32,
            -0.0,
            0.5,
            -0.5,
            0.499_999_97,
            -0.499_999_97,
            126.5,
            -126.5,
            127.0,
            -127.0,
            127.5,
            -127.5,
            128.0,
            -128.0,
            1e30,
            -1e30,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1e-45,
            -1e-45,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ];
        for v in special {
            for inv in [1.0f32, 0.37, 3.0] {
                assert_eq!(
                    quantize_i8_branch_free(v, inv),
                    quantize_i8(v, inv),
                    "{v} {inv}"
                );
            }
        }
        // A sweep of bit patterns across the whole f32 range.
        let mut bits = 0u32;
        loop {
            let v = f32::from_bits(bits);
            assert_eq!(
                quantize_i8_branch_free(v, 1.0),
                quantize_i8(v, 1.0),
                "{bits:#x}"
            );
            bits = match bits.checked_add(4099) {
                Some(b) => b,
                None => break,
            };
        }
    }
}
