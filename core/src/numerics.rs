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
    /// [`Numerics::to_kernel`] of each element of `src` into `dst` (as far
    /// as both go).
    #[inline(always)]
    fn to_kernel_row(src: &[f32], inv_scale: f32, dst: &mut [Self::KernelIn]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = Self::to_kernel(*s, inv_scale);
        }
    }
    /// [`Numerics::store`] of each element of `src` into `dst` (as far as
    /// both go).
    #[inline(always)]
    fn store_row(src: &[f32], inv_scale: f32, dst: &mut [Self::Act]) {
        for (d, s) in dst.iter_mut().zip(src) {
            *d = Self::store(*s, inv_scale);
        }
    }
    /// [`Numerics::load`] of each element of `src` into `dst` (as far as
    /// both go).
    #[inline(always)]
    fn load_row(src: &[Self::Act], scale: f32, dst: &mut [f32]) {
        for (d, a) in dst.iter_mut().zip(src) {
            *d = Self::load(*a, scale);
        }
    }
    /// `out[i] = load(acts[i], scale) + (out[i] + bias[i])` (as far as all
    /// three go): the residual update of one row of a layer's output.
    #[inline(always)]
    fn residual_row(acts: &[Self::Act], scale: f32, bias: &[f32], out: &mut [f32]) {
        for ((o, a), b) in out.iter_mut().zip(acts).zip(bias) {
            *o = Self::load(*a, scale) + (*o + b);
        }
    }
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

/// The largest f32 below 0.5: `trunc(|q| + HALF_BELOW)` is `|q|` rounded
/// to the nearest integer, ties away from zero, for every f32 (where
/// `|q| + 0.5` rounds 0.49999997 up to 1), so the portable quantisation
/// equals an FPv5 `VCVTA` (round to nearest, ties away) bit for bit.
pub const HALF_BELOW: f32 = 0.499_999_97;

/// Symmetric int8 quantisation: `round(value / scale)` (to nearest, ties
/// away from zero) clamped to ±127; NaN gives 0.
#[inline(always)]
pub fn quantize_i8(value: f32, inv_scale: f32) -> i8 {
    if cfg!(tfgrasp_arm_fpu) {
        return quantize_i8_branch_free(value, inv_scale);
    }
    let q = value * inv_scale;
    // Round half away from zero without libm, clamped in float (NaN gives 0),
    // so that a loop of these vectorises without the fix-ups of a saturating cast.
    let r = if q >= 0.0 {
        (q + HALF_BELOW).min(127.0)
    } else if q < 0.0 {
        (q - HALF_BELOW).max(-127.0)
    } else {
        0.0
    };
    // SAFETY: `r` is finite and within [-127, 127], so truncation fits an i8.
    unsafe { r.to_int_unchecked::<i8>() }
}

/// [`quantize_i8`] without branches, the same result for every input (what
/// an Arm FPU without `VCVTA` runs, `VCVT.S32.F32` being a saturating
/// truncation with NaN to 0): `|q| + HALF_BELOW` rounds as `q ± HALF_BELOW`
/// does, mirrored (round to nearest is symmetric), so the magnitude is its
/// saturating truncation clamped to 127 (`USAT`; NaN gives 0), and `q`'s
/// sign bit then negates it (`EOR` and `SUB` with the bit spread by an
/// arithmetic shift).
#[inline(always)]
pub fn quantize_i8_branch_free(value: f32, inv_scale: f32) -> i8 {
    let q = value * inv_scale;
    let magnitude = ((q.abs() + HALF_BELOW) as i32).clamp(0, 127);
    let sign = (q.to_bits() as i32) >> 31;
    ((magnitude ^ sign) - sign) as i8
}

/// Values where int8 rounding can go wrong: zeros, ties and their
/// neighbours, the clamp's edges, huge and subnormal values, infinities
/// and NaNs with payloads: for checks of a quantiser against [`quantize_i8`]
/// (with [`rounding_ties`]).
pub const ROUNDING_SPECIALS: [f32; 32] = [
    0.0f32,
    -0.0,
    0.5,
    -0.5,
    0.499_999_97,
    -0.499_999_97,
    0.500_000_06,
    -0.500_000_06,
    126.5,
    -126.5,
    127.0,
    -127.0,
    127.499_99,
    -127.499_99,
    127.5,
    -127.5,
    128.0,
    -128.0,
    1e30,
    -1e30,
    f32::MAX,
    f32::MIN,
    f32::MIN_POSITIVE,
    -f32::MIN_POSITIVE,
    1e-45,
    -1e-45,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::NAN,
    -f32::NAN,
    f32::from_bits(0x7fc0_0001),
    f32::from_bits(0xff80_0001),
];

/// Every tie `k + 0.5` of the int8 range and past it (k from -140 to 139) and
/// its two f32 neighbours: where a rounding of [`quantize_i8`]'s goes wrong
/// first.
pub fn rounding_ties() -> impl Iterator<Item = f32> {
    (-140i16..140).flat_map(|k| {
        let t = f32::from(k) + 0.5;
        [
            t,
            f32::from_bits(t.to_bits() - 1),
            f32::from_bits(t.to_bits() + 1),
        ]
    })
}

/// The first step of both [`quantize_row`] loops: the next 8 inputs into
/// s0-s7 (`VLDM`, `{s}` advanced) and multiplied by the inverse scale in s30.
#[cfg(tfgrasp_arm_fpu)]
macro_rules! scaled_eight {
    () => {
        concat!(
            "vldmia {s}!, {{s0-s7}}\n",
            "vmul.f32 s0, s0, s30\n",
            "vmul.f32 s1, s1, s30\n",
            "vmul.f32 s2, s2, s30\n",
            "vmul.f32 s3, s3, s30\n",
            "vmul.f32 s4, s4, s30\n",
            "vmul.f32 s5, s5, s30\n",
            "vmul.f32 s6, s6, s30\n",
            "vmul.f32 s7, s7, s30\n",
        )
    };
}

/// The integer half of [`quantize_row`]'s `VCVT` loop for 4 elements: their
/// truncated magnitudes (`$m0..$m3`, FPU registers) clamped, signed with the
/// scaled values' sign bits (`$q0..$q3`), packed into one word and stored.
#[cfg(all(tfgrasp_arm_fpu, not(all(tfgrasp_arm_fpv5, tfgrasp_arm_dsp))))]
macro_rules! quantize_row_word {
    ($m0:literal, $m1:literal, $m2:literal, $m3:literal,
     $q0:literal, $q1:literal, $q2:literal, $q3:literal) => {
        concat!(
            "vmov {m0}, {m1}, ",
            $m0,
            ", ",
            $m1,
            "\n",
            "vmov {m2}, {m3}, ",
            $m2,
            ", ",
            $m3,
            "\n",
            "vmov {q0}, {q1}, ",
            $q0,
            ", ",
            $q1,
            "\n",
            "vmov {q2}, {q3}, ",
            $q2,
            ", ",
            $q3,
            "\n",
            "usat {m0}, #7, {m0}\n",
            "usat {m1}, #7, {m1}\n",
            "usat {m2}, #7, {m2}\n",
            "usat {m3}, #7, {m3}\n",
            "eor {m0}, {m0}, {q0}, asr #31\n",
            "eor {m1}, {m1}, {q1}, asr #31\n",
            "eor {m2}, {m2}, {q2}, asr #31\n",
            "eor {m3}, {m3}, {q3}, asr #31\n",
            "sub {m0}, {m0}, {q0}, asr #31\n",
            "sub {m1}, {m1}, {q1}, asr #31\n",
            "sub {m2}, {m2}, {q2}, asr #31\n",
            "sub {m3}, {m3}, {q3}, asr #31\n",
            "bfi {m0}, {m1}, #8, #8\n",
            "bfi {m0}, {m2}, #16, #8\n",
            "bfi {m0}, {m3}, #24, #8\n",
            "str {m0}, [{d}], #4\n",
        )
    };
}

/// The integer half of [`quantize_row`]'s `VCVTA` loop for 4 elements: their
/// rounded values (`$v0..$v3`, FPU registers, saturated to i32) clamped to
/// [-128, 127] (`SSAT`), packed into one word (`BFI`), -128 taken to -127
/// (two saturating byte negations, `QSUB8` from `{z}` = 0: -128 -> 127 ->
/// -127, every other byte back to itself) and stored.
#[cfg(all(tfgrasp_arm_fpv5, tfgrasp_arm_dsp))]
macro_rules! quantize_rounded_word {
    ($v0:literal, $v1:literal, $v2:literal, $v3:literal) => {
        concat!(
            "vmov {m0}, {m1}, ",
            $v0,
            ", ",
            $v1,
            "\n",
            "vmov {m2}, {m3}, ",
            $v2,
            ", ",
            $v3,
            "\n",
            "ssat {m0}, #8, {m0}\n",
            "ssat {m1}, #8, {m1}\n",
            "ssat {m2}, #8, {m2}\n",
            "ssat {m3}, #8, {m3}\n",
            "bfi {m0}, {m1}, #8, #8\n",
            "bfi {m0}, {m2}, #16, #8\n",
            "bfi {m0}, {m3}, #24, #8\n",
            "qsub8 {m1}, {z}, {m0}\n",
            "qsub8 {m0}, {z}, {m1}\n",
            "str {m0}, [{d}], #4\n",
        )
    };
}

/// [`quantize_i8`] of each element of `src` into `dst` (as far as both go).
/// On an Arm FPU eight elements an iteration run as assembly, with one `VLDM`
/// of the 8 inputs, 8 `VMUL` by the inverse scale, 2-register `VMOV`s and
/// the bytes packed (`BFI`) into one store per 4:
/// - FPv5 and the DSP extension (Cortex-M7, M55): `VCVTA.S32.F32` rounds to nearest, ties
///   away from zero, saturating, NaN to 0 ([`HALF_BELOW`]'s rounding), then
///   the integer clamp (see `quantize_rounded_word`): 43 instructions per 8.
/// - Otherwise (Cortex-M4F; Armv8-M without DSP): the instructions the compiler emits for
///   [`quantize_i8_branch_free`] in its order per element (`VABS`, `VADD` of
///   [`HALF_BELOW`], the saturating `VCVT.S32.F32`, `USAT` to 7 bits, the
///   sign restored by `EOR`/`SUB` with the sign bit spread by `ASR`): 75
///   per 8, where the compiled loop takes 11 an element.
///
/// The rest of the row (fewer than 8) runs [`quantize_i8`]. Not inlined
/// there: one copy for all its callers (flash).
///
/// Elsewhere inlined, so that each x86 build of the forward pass (baseline,
/// AVX2, AVX-512, see `forward::run`) vectorises the loop for its own target
/// features (16 lanes and `VPMOVDB` in the AVX-512 build): the same
/// [`quantize_i8`] per element, so the same bytes.
#[cfg_attr(tfgrasp_arm_fpu, inline(never))]
#[cfg_attr(not(tfgrasp_arm_fpu), inline(always))]
pub fn quantize_row(src: &[f32], inv_scale: f32, dst: &mut [i8]) {
    let len = src.len().min(dst.len());
    #[allow(unused_mut)]
    let mut done = 0;
    #[cfg(all(tfgrasp_arm_fpv5, tfgrasp_arm_dsp))]
    if len >= 8 {
        // SAFETY: `len / 8 >= 1` iterations read 8 floats from `src` and
        // write 8 bytes to `dst` each, within the first `len` elements of
        // both (any alignment: the Cortex-M7 allows unaligned word stores).
        // FPU registers s0-s7 and s30 are declared clobbered (d0-d3, d15);
        // no stack use.
        unsafe {
            core::arch::asm!(
                "vmov s30, {inv}",
                "2:",
                scaled_eight!(),
                "vcvta.s32.f32 s0, s0",
                "vcvta.s32.f32 s1, s1",
                "vcvta.s32.f32 s2, s2",
                "vcvta.s32.f32 s3, s3",
                "vcvta.s32.f32 s4, s4",
                "vcvta.s32.f32 s5, s5",
                "vcvta.s32.f32 s6, s6",
                "vcvta.s32.f32 s7, s7",
                quantize_rounded_word!("s0", "s1", "s2", "s3"),
                quantize_rounded_word!("s4", "s5", "s6", "s7"),
                "subs {n}, {n}, #1",
                "bne 2b",
                inv = in(reg) inv_scale.to_bits(),
                z = in(reg) 0u32,
                s = inout(reg) src.as_ptr() => _,
                d = inout(reg) dst.as_mut_ptr() => _,
                n = inout(reg) len / 8 => _,
                m0 = out(reg) _,
                m1 = out(reg) _,
                m2 = out(reg) _,
                m3 = out(reg) _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d15") _,
                options(nostack),
            );
        }
        done = len & !7;
    }
    #[cfg(all(tfgrasp_arm_fpu, not(all(tfgrasp_arm_fpv5, tfgrasp_arm_dsp))))]
    if len >= 8 {
        // SAFETY: `len / 8 >= 1` iterations read 8 floats from `src` and
        // write 8 bytes to `dst` each, within the first `len` elements of
        // both (any alignment: Armv7E-M allows unaligned word stores).
        // FPU registers s0-s15, s30 and s31 are declared clobbered (d0-d7,
        // d15); no stack use.
        unsafe {
            core::arch::asm!(
                "vmov s30, {inv}",
                "vmov s31, {half}",
                "2:",
                scaled_eight!(),
                "vabs.f32 s8, s0",
                "vabs.f32 s9, s1",
                "vabs.f32 s10, s2",
                "vabs.f32 s11, s3",
                "vabs.f32 s12, s4",
                "vabs.f32 s13, s5",
                "vabs.f32 s14, s6",
                "vabs.f32 s15, s7",
                "vadd.f32 s8, s8, s31",
                "vadd.f32 s9, s9, s31",
                "vadd.f32 s10, s10, s31",
                "vadd.f32 s11, s11, s31",
                "vadd.f32 s12, s12, s31",
                "vadd.f32 s13, s13, s31",
                "vadd.f32 s14, s14, s31",
                "vadd.f32 s15, s15, s31",
                "vcvt.s32.f32 s8, s8",
                "vcvt.s32.f32 s9, s9",
                "vcvt.s32.f32 s10, s10",
                "vcvt.s32.f32 s11, s11",
                "vcvt.s32.f32 s12, s12",
                "vcvt.s32.f32 s13, s13",
                "vcvt.s32.f32 s14, s14",
                "vcvt.s32.f32 s15, s15",
                quantize_row_word!("s8", "s9", "s10", "s11", "s0", "s1", "s2", "s3"),
                quantize_row_word!("s12", "s13", "s14", "s15", "s4", "s5", "s6", "s7"),
                "subs {n}, {n}, #1",
                "bne 2b",
                inv = in(reg) inv_scale.to_bits(),
                half = in(reg) HALF_BELOW.to_bits(),
                s = inout(reg) src.as_ptr() => _,
                d = inout(reg) dst.as_mut_ptr() => _,
                n = inout(reg) len / 8 => _,
                m0 = lateout(reg) _,
                m1 = out(reg) _,
                m2 = out(reg) _,
                m3 = out(reg) _,
                q0 = out(reg) _,
                q1 = out(reg) _,
                q2 = out(reg) _,
                q3 = out(reg) _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                out("d15") _,
                options(nostack),
            );
        }
        done = len & !7;
    }
    for (d, s) in dst[done..len].iter_mut().zip(&src[done..len]) {
        *d = quantize_i8(*s, inv_scale);
    }
}

/// `f32::from(src[i]) * scale` into `dst` (as far as both go): the int8
/// [`Numerics::load`] of a row. On an Arm FPU four elements an iteration run
/// as assembly (one word load, `SXTB`/`ASR` for the 4 bytes, 2-register
/// `VMOV`s, 4 `VCVT.F32.S32`, which is exact for an i8, 4 `VMUL` and one
/// `VSTM`); the rest of the row as the portable loop. Not inlined (flash).
#[inline(never)]
pub fn dequantize_row(src: &[i8], scale: f32, dst: &mut [f32]) {
    let len = src.len().min(dst.len());
    let full = if cfg!(tfgrasp_arm_fpu) { len & !3 } else { 0 };
    #[cfg(tfgrasp_arm_fpu)]
    if full > 0 {
        // SAFETY: `full / 4 >= 1` iterations read 4 bytes from `src` (any
        // alignment: the Cortex-M7 allows unaligned word loads) and write 4
        // floats to `dst`, within the first `len` elements of both. FPU
        // registers s0-s3 and s15 are declared clobbered (d0, d1, d7); no
        // stack use.
        unsafe {
            core::arch::asm!(
                "vmov s15, {scale}",
                "2:",
                "ldr {w}, [{s}], #4",
                "sxtb {a0}, {w}",
                "sxtb {a1}, {w}, ror #8",
                "sxtb {a2}, {w}, ror #16",
                "asr {a3}, {w}, #24",
                "vmov s0, s1, {a0}, {a1}",
                "vmov s2, s3, {a2}, {a3}",
                "vcvt.f32.s32 s0, s0",
                "vcvt.f32.s32 s1, s1",
                "vcvt.f32.s32 s2, s2",
                "vcvt.f32.s32 s3, s3",
                "vmul.f32 s0, s0, s15",
                "vmul.f32 s1, s1, s15",
                "vmul.f32 s2, s2, s15",
                "vmul.f32 s3, s3, s15",
                "vstmia {d}!, {{s0-s3}}",
                "subs {n}, {n}, #1",
                "bne 2b",
                scale = in(reg) scale.to_bits(),
                s = inout(reg) src.as_ptr() => _,
                d = inout(reg) dst.as_mut_ptr() => _,
                n = inout(reg) full / 4 => _,
                w = out(reg) _,
                a0 = out(reg) _,
                a1 = out(reg) _,
                a2 = out(reg) _,
                a3 = out(reg) _,
                out("d0") _, out("d1") _, out("d7") _,
                options(nostack),
            );
        }
    }
    for (d, a) in dst[full..len].iter_mut().zip(&src[full..len]) {
        *d = f32::from(*a) * scale;
    }
}

/// `out[i] = f32::from(acts[i]) * scale + (out[i] + bias[i])` (as far as
/// all three go): the int8 [`Numerics::residual_row`]. On an Arm FPU eight
/// elements an iteration run as assembly (per 4: one word load, `SXTB`/`ASR`
/// for the 4 bytes, 2-register `VMOV`s, 4 `VCVT.F32.S32`, which is exact for
/// an i8, and 4 `VMUL`, as [`dequantize_row`]; per 8 one `VLDM` each of the
/// outputs and the bias, 8 `VADD` of the bias, 8 of the dequantised
/// residual, one `VSTM`); the rest of the row as the portable loop. Not
/// inlined (flash).
#[inline(never)]
pub fn residual_row(acts: &[i8], scale: f32, bias: &[f32], out: &mut [f32]) {
    let len = acts.len().min(bias.len()).min(out.len());
    let full = if cfg!(tfgrasp_arm_fpu) { len & !7 } else { 0 };
    #[cfg(tfgrasp_arm_fpu)]
    if full > 0 {
        // The 4 bytes of word `w` dequantised into FPU registers $f0..$f3.
        macro_rules! word {
            ($f0:literal, $f1:literal, $f2:literal, $f3:literal) => {
                concat!(
                    "ldr {w}, [{a}], #4\n",
                    "sxtb {a0}, {w}\n",
                    "sxtb {a1}, {w}, ror #8\n",
                    "sxtb {a2}, {w}, ror #16\n",
                    "asr {a3}, {w}, #24\n",
                    "vmov ",
                    $f0,
                    ", ",
                    $f1,
                    ", {a0}, {a1}\n",
                    "vmov ",
                    $f2,
                    ", ",
                    $f3,
                    ", {a2}, {a3}\n",
                    "vcvt.f32.s32 ",
                    $f0,
                    ", ",
                    $f0,
                    "\n",
                    "vcvt.f32.s32 ",
                    $f1,
                    ", ",
                    $f1,
                    "\n",
                    "vcvt.f32.s32 ",
                    $f2,
                    ", ",
                    $f2,
                    "\n",
                    "vcvt.f32.s32 ",
                    $f3,
                    ", ",
                    $f3,
                    "\n",
                    "vmul.f32 ",
                    $f0,
                    ", ",
                    $f0,
                    ", s31\n",
                    "vmul.f32 ",
                    $f1,
                    ", ",
                    $f1,
                    ", s31\n",
                    "vmul.f32 ",
                    $f2,
                    ", ",
                    $f2,
                    ", s31\n",
                    "vmul.f32 ",
                    $f3,
                    ", ",
                    $f3,
                    ", s31\n",
                )
            };
        }
        // SAFETY: `full / 8 >= 1` iterations read 8 bytes from `acts` (any
        // alignment: the Cortex-M7 allows unaligned word loads) and 8 floats
        // from `bias`, and read and write 8 floats of `out`, within the first
        // `len` elements of each. FPU registers s0-s23 and s31 are declared
        // clobbered (d0-d11, d15); no stack use.
        unsafe {
            core::arch::asm!(
                "vmov s31, {scale}",
                "2:",
                "vldm {o}, {{s8-s15}}",
                "vldmia {b}!, {{s16-s23}}",
                "vadd.f32 s8, s8, s16",
                "vadd.f32 s9, s9, s17",
                "vadd.f32 s10, s10, s18",
                "vadd.f32 s11, s11, s19",
                "vadd.f32 s12, s12, s20",
                "vadd.f32 s13, s13, s21",
                "vadd.f32 s14, s14, s22",
                "vadd.f32 s15, s15, s23",
                word!("s0", "s1", "s2", "s3"),
                word!("s4", "s5", "s6", "s7"),
                vadd8!(),
                "vstmia {o}!, {{s0-s7}}",
                "subs {n}, {n}, #1",
                "bne 2b",
                scale = in(reg) scale.to_bits(),
                a = inout(reg) acts.as_ptr() => _,
                b = inout(reg) bias.as_ptr() => _,
                o = inout(reg) out.as_mut_ptr() => _,
                n = inout(reg) full / 8 => _,
                w = out(reg) _,
                a0 = out(reg) _,
                a1 = out(reg) _,
                a2 = out(reg) _,
                a3 = out(reg) _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                out("d8") _, out("d9") _, out("d10") _, out("d11") _,
                out("d15") _,
                options(nostack),
            );
        }
    }
    for ((o, a), b) in out[full..len]
        .iter_mut()
        .zip(&acts[full..len])
        .zip(&bias[full..len])
    {
        *o = f32::from(*a) * scale + (*o + b);
    }
}

/// The eight running maxima of [`Int8::row_scale`] over the whole 8-element
/// chunks of `row`: `lane j = max(lane j, |row[8 c + j]|)` from 0.
#[cfg(not(tfgrasp_arm_fpv5))]
#[inline(always)]
fn abs_max_lanes_portable(row: &[f32]) -> [f32; 8] {
    let mut lanes = [0.0f32; 8];
    for chunk in row.chunks_exact(8) {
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
    lanes
}

/// The eight running maxima of [`Int8::row_scale`] over the whole 8-element
/// chunks of `row` (`lane j = max(lane j, |row[8 c + j]|)` from 0, `f32::max`
/// being one `VMAXNM` on FPv5) as assembly: per chunk one `VLDM`, 8 `VABS`
/// and 8 `VMAXNM`. Not inlined (flash).
#[cfg(tfgrasp_arm_fpv5)]
#[inline(never)]
fn abs_max_lanes(row: &[f32]) -> [f32; 8] {
    let mut lanes = [0.0f32; 8];
    let chunks = row.len() / 8;
    if chunks > 0 {
        // SAFETY: `chunks >= 1` iterations read 8 floats of `row` each,
        // within its length; `lanes` (8 floats) is read and written. FPU
        // registers s0-s15 are declared clobbered (d0-d7); no stack use.
        unsafe {
            core::arch::asm!(
                "vldm {l}, {{s8-s15}}",
                "2:",
                "vldmia {x}!, {{s0-s7}}",
                "vabs.f32 s0, s0",
                "vabs.f32 s1, s1",
                "vabs.f32 s2, s2",
                "vabs.f32 s3, s3",
                "vabs.f32 s4, s4",
                "vabs.f32 s5, s5",
                "vabs.f32 s6, s6",
                "vabs.f32 s7, s7",
                "vmaxnm.f32 s8, s8, s0",
                "vmaxnm.f32 s9, s9, s1",
                "vmaxnm.f32 s10, s10, s2",
                "vmaxnm.f32 s11, s11, s3",
                "vmaxnm.f32 s12, s12, s4",
                "vmaxnm.f32 s13, s13, s5",
                "vmaxnm.f32 s14, s14, s6",
                "vmaxnm.f32 s15, s15, s7",
                "subs {n}, {n}, #1",
                "bne 2b",
                "vstm {l}, {{s8-s15}}",
                l = in(reg) lanes.as_mut_ptr(),
                x = inout(reg) row.as_ptr() => _,
                n = inout(reg) chunks => _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                options(nostack),
            );
        }
    }
    lanes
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
    fn to_kernel_row(src: &[f32], inv_scale: f32, dst: &mut [i8]) {
        quantize_row(src, inv_scale, dst)
    }
    #[inline(always)]
    fn store_row(src: &[f32], inv_scale: f32, dst: &mut [i8]) {
        quantize_row(src, inv_scale, dst)
    }
    #[inline(always)]
    fn load_row(src: &[i8], scale: f32, dst: &mut [f32]) {
        if cfg!(tfgrasp_arm_fpu) {
            dequantize_row(src, scale, dst)
        } else {
            for (d, a) in dst.iter_mut().zip(src) {
                *d = Self::load(*a, scale);
            }
        }
    }
    #[inline(always)]
    fn residual_row(acts: &[i8], scale: f32, bias: &[f32], out: &mut [f32]) {
        if cfg!(tfgrasp_arm_fpu) {
            residual_row(acts, scale, bias, out)
        } else {
            for ((o, a), b) in out.iter_mut().zip(acts).zip(bias) {
                *o = Self::load(*a, scale) + (*o + b);
            }
        }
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
        // Eight running maxima (so that the loop vectorises), then the rest.
        #[cfg(tfgrasp_arm_fpv5)]
        let lanes = abs_max_lanes(row);
        #[cfg(not(tfgrasp_arm_fpv5))]
        let lanes = abs_max_lanes_portable(row);
        let tail = row
            .chunks_exact(8)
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

    /// [`quantize_row`] inlined into an AVX-512 function, as in the AVX-512
    /// build of the forward pass.
    ///
    /// # Safety
    /// The CPU must support AVX2, AVX-512 F and AVX-512 BW.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,avx512f,avx512bw")]
    unsafe fn quantize_row_avx512(src: &[f32], inv_scale: f32, dst: &mut [i8]) {
        quantize_row(src, inv_scale, dst)
    }

    /// [`quantize_row`] inlined into an AVX2 function, as in the AVX2 build.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn quantize_row_avx2(src: &[f32], inv_scale: f32, dst: &mut [i8]) {
        quantize_row(src, inv_scale, dst)
    }

    /// Every build of [`quantize_row`] this CPU runs (baseline, and inlined
    /// into AVX2 and AVX-512 functions) gives [`quantize_i8`]'s bytes: on
    /// special values (NaN, infinities, ties, huge, subnormal), a sweep of
    /// bit patterns over the whole f32 range and random rows, at every row
    /// length up to 100 and 16 start offsets of source and destination,
    /// with a destination shorter than the source too.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn quantize_row_matches_quantize_i8_in_every_build() {
        let mut values = ROUNDING_SPECIALS.to_vec();
        values.extend(rounding_ties());
        // A sweep of bit patterns across the whole f32 range.
        let mut bits = 0u32;
        while let Some(b) = bits.checked_add(65_537) {
            values.push(f32::from_bits(b));
            bits = b;
        }
        values.extend(crate::forward::test_values(4096, 7, 300.0));
        let reference = |src: &[f32], inv: f32| -> std::vec::Vec<i8> {
            src.iter().map(|v| quantize_i8(*v, inv)).collect()
        };
        let avx2 = std::is_x86_feature_detected!("avx2");
        let avx512 = avx2
            && std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw");
        let check = |src: &[f32], inv: f32, dst_len: usize, off: usize, label: &str| {
            let want = reference(&src[..src.len().min(dst_len)], inv);
            type Row = fn(&[f32], f32, &mut [i8]);
            let mut builds: std::vec::Vec<(&str, Row)> = std::vec![("baseline", quantize_row)];
            if avx2 {
                // SAFETY: AVX2 was detected above.
                builds.push(("avx2", |s, i, d| unsafe { quantize_row_avx2(s, i, d) }));
            }
            if avx512 {
                // SAFETY: AVX2, AVX-512 F and BW were detected above.
                builds.push(("avx512", |s, i, d| unsafe { quantize_row_avx512(s, i, d) }));
            }
            for (name, f) in builds {
                // Bytes past the row stay untouched.
                let mut dst = std::vec![0x55i8; off + dst_len + 3];
                f(src, inv, &mut dst[off..off + dst_len]);
                let (head, row) = dst.split_at(off);
                assert_eq!(&row[..want.len()], &want[..], "{name} {label} inv {inv}");
                assert!(head.iter().all(|&b| b == 0x55), "{name} {label}");
                assert!(
                    row[want.len()..].iter().all(|&b| b == 0x55),
                    "{name} {label}"
                );
            }
        };
        for inv in [1.0f32, 0.37, 3.0, 1.0 / 127.0, 1e30] {
            check(&values, inv, values.len(), 0, "all");
            for len in 0..=100 {
                for off in 0..16 {
                    let src = &values[off * 37 % 1000..][..len];
                    check(src, inv, len, off, "row");
                    check(src, inv, len.saturating_sub(off % 3), off, "short dst");
                }
            }
        }
    }

    /// The running maxima of [`Int8::row_scale`] as the host computes them
    /// (a comparison) equal `f32::max` of the magnitudes per lane (what the
    /// FPv5 assembly's `VABS` and `VMAXNM` compute), NaN, -0 and infinities
    /// included.
    #[test]
    fn row_scale_lanes_are_f32_max_of_magnitudes() {
        let specials = [
            f32::NAN,
            -0.0,
            0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -3.5,
            2.25,
        ];
        let row: std::vec::Vec<f32> = (0..43)
            .map(|i| specials[i % specials.len()] * if i % 5 == 0 { 1.0 } else { 0.5 })
            .collect();
        let lanes = abs_max_lanes_portable(&row);
        for (j, lane) in lanes.iter().enumerate() {
            let expected = row
                .chunks_exact(8)
                .fold(0.0f32, |m, chunk| m.max(chunk[j].abs()));
            assert_eq!(lane.to_bits(), expected.to_bits(), "lane {j}");
        }
    }

    /// [`residual_row`] (whose Arm assembly runs, per element, the
    /// dequantising `VCVT`/`VMUL`, then `out + bias`, then their sum) is the
    /// trait's residual update `load + (out + bias)` for every row length
    /// (the 8-element iterations and the rest) and extreme activations.
    #[test]
    fn residual_row_is_the_residual_update() {
        for len in 0..=27 {
            let acts: std::vec::Vec<i8> = (0..len)
                .map(|i| [-128, 127, -1, 0, 5, -77][i % 6])
                .collect();
            let bias: std::vec::Vec<f32> = (0..len).map(|i| 0.37 * i as f32 - 2.0).collect();
            let start: std::vec::Vec<f32> =
                (0..len).map(|i| 1.0e-3 * (i * i) as f32 - 0.1).collect();
            let scale = 0.013;
            let mut out = start.clone();
            residual_row(&acts, scale, &bias, &mut out);
            for i in 0..len {
                let expected = f32::from(acts[i]) * scale + (start[i] + bias[i]);
                assert_eq!(out[i].to_bits(), expected.to_bits(), "len {len} i {i}");
            }
        }
    }

    #[test]
    fn quantize_rounds_half_away_from_zero_and_saturates() {
        let cases = [
            (0.0, 0),
            (0.49, 0),
            (0.499_999_97, 0),
            (-0.499_999_97, 0),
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
        // `f32::round` (ties away from zero, what `VCVTA` computes) clamped,
        // on every tie k + 0.5 in the int8 range and past it, its
        // neighbours, and a sweep of bit patterns over the whole f32 range.
        let rounded = |v: f32| {
            if v.is_nan() {
                0
            } else {
                v.round().clamp(-127.0, 127.0) as i8
            }
        };
        let mut values: std::vec::Vec<f32> = rounding_ties().collect();
        let mut bits = 0u32;
        while let Some(b) = bits.checked_add(9_973) {
            values.push(f32::from_bits(b));
            bits = b;
        }
        for v in values {
            assert_eq!(
                quantize_i8(v, 1.0),
                rounded(v),
                "{v:e} ({:#x})",
                v.to_bits()
            );
        }
    }

    #[test]
    fn branch_free_quantize_matches() {
        for v in ROUNDING_SPECIALS {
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
