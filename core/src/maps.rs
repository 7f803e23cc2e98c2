//! Storage of the network's output maps, shared by the engine and the post-processing.
//!
//! The engine writes three planes of 224x224 pixels: grasp quality, grasp angle
//! (`atan2(sin, cos) / 2`, already combined per pixel) and gripper width (the raw
//! width head; post-processing multiplies by 150). Each precision stores them in
//! its own element type ([`MapElem`]): f32 for the host precisions, and 16 or 8-bit
//! fixed point with a per-plane scale for int8, where the working memory is tight.

/// One element of an output map plane: encodes an f32 with a per-plane scale.
pub trait MapElem: bytemuck::Pod + Default + 'static {
    /// Stores `value` (saturating where the type is narrower).
    fn encode(value: f32, scale: f32) -> Self;
    /// The value this element stands for.
    fn decode(self, scale: f32) -> f32;
}

impl MapElem for f32 {
    #[inline(always)]
    fn encode(value: f32, _scale: f32) -> Self {
        value
    }
    #[inline(always)]
    fn decode(self, _scale: f32) -> f32 {
        self
    }
}

/// `libm::roundf(v)` (halves away from zero) as an integer, for `|v| < 2^31`,
/// and 0 for NaN, without a call: `v - trunc(v)` is exact (the fraction's
/// bits are `v`'s own).
#[inline(always)]
fn round_half_away(v: f32) -> i32 {
    // `as` truncates towards zero and maps NaN to 0 (the comparisons below
    // are then false).
    let t = v as i32;
    let fraction = v - t as f32;
    t + i32::from(fraction >= 0.5) - i32::from(fraction <= -0.5)
}

/// The fixed-point elements' encoding as defined: `value / scale` clamped to
/// `[min, max]` (integers; NaN stays NaN), rounded half away from zero (NaN
/// to 0). [`MapElem::encode`] of `i16` and `i8` computes this on every
/// target (on the Cortex-M7 as `VCVTA` and `SSAT`, see
/// [`rounded_saturated`]).
#[inline(always)]
pub fn fixed_point_encoding(value: f32, scale: f32, min: i32, max: i32) -> i32 {
    round_half_away((value / scale).clamp(min as f32, max as f32))
}

/// [`fixed_point_encoding`] of `q = value / scale` into a signed `BITS`-bit
/// range on an FPv5 FPU: `VCVTA.S32.F32` rounds half away from zero,
/// saturating to i32 (NaN to 0), and `SSAT` clamps to the range; rounding
/// and clamping to integer bounds commute, so the result is the same.
#[cfg(tfgrasp_arm_fpv5)]
#[inline(always)]
fn rounded_saturated<const BITS: u32>(q: f32) -> i32 {
    let r: i32;
    // SAFETY: register-only FPv5 and Armv7-M instructions (`VMOV`, `VCVTA`,
    // `SSAT`), which the build script enabled this code for; d0 (s0) is
    // declared clobbered. The value passes through a core register: operands
    // in FPU registers need the `vfp2` feature, which the Armv8-M targets do
    // not list.
    unsafe {
        core::arch::asm!(
            "vmov s0, {r}",
            "vcvta.s32.f32 s0, s0",
            "vmov {r}, s0",
            "ssat {r}, #{bits}, {r}",
            r = inout(reg) q.to_bits() => r,
            bits = const BITS,
            out("d0") _,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    r
}

macro_rules! fixed_point_elem {
    ($t:ty, $bits:literal) => {
        impl MapElem for $t {
            #[inline(always)]
            fn encode(value: f32, scale: f32) -> Self {
                #[cfg(tfgrasp_arm_fpv5)]
                return rounded_saturated::<$bits>(value / scale) as $t;
                #[allow(unreachable_code)]
                {
                    fixed_point_encoding(value, scale, <$t>::MIN.into(), <$t>::MAX.into()) as $t
                }
            }
            #[inline(always)]
            fn decode(self, scale: f32) -> f32 {
                self as f32 * scale
            }
        }
    };
}
fixed_point_elem!(i16, 16);
fixed_point_elem!(i8, 8);

/// Scales of the three planes (ignored by f32 planes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapScales {
    /// Quality plane scale.
    pub quality: f32,
    /// Angle plane scale.
    pub angle: f32,
    /// Width plane scale.
    pub width: f32,
}

impl MapScales {
    /// Scales for f32 planes.
    pub const UNIT: Self = Self {
        quality: 1.0,
        angle: 1.0,
        width: 1.0,
    };
}

/// The output planes of one frame, row-major 224x224 each.
///
/// `quality` is mutable because post-processing blurs it in place.
pub struct GraspMaps<'a, Q: MapElem, A: MapElem, W: MapElem> {
    /// Grasp quality.
    pub quality: &'a mut [Q],
    /// Grasp angle in radians, `atan2(sin, cos) / 2`.
    pub angle: &'a [A],
    /// Raw width head output (gripper opening / 150).
    pub width: &'a [W],
    /// Per-plane scales.
    pub scales: MapScales,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The encoders round as `libm::roundf` then clamp: ties, the values
    /// next to them, the bounds and past them, NaN and infinities.
    #[test]
    fn encoding_matches_roundf_then_clamp() {
        let reference16 = |v: f32| libm::roundf(v).clamp(-32768.0, 32767.0) as i16;
        let reference8 = |v: f32| libm::roundf(v).clamp(-128.0, 127.0) as i8;
        let mut values = std::vec![
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN
        ];
        for i in -70_000i32..=70_000 {
            let half = i as f32 * 0.5;
            values.extend([half, half.next_up(), half.next_down()]);
        }
        // A sweep of every magnitude.
        let mut bits = 0u32;
        while let Some(next) = bits.checked_add(40_961) {
            values.push(f32::from_bits(bits));
            bits = next;
        }
        for v in values {
            assert_eq!(i16::encode(v, 1.0), reference16(v), "{v:e}");
            assert_eq!(i8::encode(v, 1.0), reference8(v), "{v:e}");
        }
    }

    #[test]
    fn fixed_point_round_trips_and_saturates() {
        assert_eq!(i16::encode(0.5, 1.0 / 1024.0), 512);
        assert_eq!(i16::encode(1e9, 1.0), i16::MAX);
        assert_eq!(i8::encode(-1e9, 1.0), i8::MIN);
        assert_eq!(i8::encode(f32::NAN, 1.0), 0);
        assert!((i16::encode(0.3, 1e-4).decode(1e-4) - 0.3).abs() < 1e-4);
    }
}
