//! Checks, on the target itself, that the core's row assembly computes what
//! its per-element Rust definition does: [`quantize_row`] (the `VCVTA` or
//! `VCVT` loop) against [`quantize_i8`] (compiled Rust) on the values where
//! rounding can go wrong (every tie k + 0.5 of the int8 range and past it,
//! and their neighbours; zeros, the clamp's edges, infinities, NaN) and a
//! sweep of bit patterns over the whole f32 range, at three scales. A frame's
//! grasps would only show a mismatch where it changes them.

use tfgrasp_core::numerics::{quantize_i8, quantize_row};

/// Values a row of the check holds (a multiple of 8, so that the assembly
/// loop takes every one).
const ROW: usize = 64;

/// Bit patterns the sweep steps by (65,537 rows' worth of the f32 range).
const SWEEP_STEP: u32 = 4_093 * 16;

/// The first value where [`quantize_row`] and [`quantize_i8`] differ, as
/// (value bits, inverse scale bits, row result, element result).
pub struct Mismatch {
    pub value: u32,
    pub inv_scale: u32,
    pub row: i8,
    pub element: i8,
}

/// Runs the check; returns how many values it compared, or the first mismatch.
pub fn quantize_row_matches_quantize_i8() -> Result<usize, Mismatch> {
    let special = [
        0.0f32,
        -0.0,
        127.0,
        -127.0,
        128.0,
        -128.0,
        1e30,
        -1e30,
        f32::MAX,
        f32::MIN,
        f32::MIN_POSITIVE,
        -1e-45,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        f32::from_bits(0xff80_0001),
    ];
    let ties = (-140i32..140).flat_map(|k| {
        let t = k as f32 + 0.5;
        [
            t,
            f32::from_bits(t.to_bits() - 1),
            f32::from_bits(t.to_bits() + 1),
        ]
    });
    let sweep = (0..=u32::MAX / SWEEP_STEP).map(|i| f32::from_bits(i * SWEEP_STEP));
    let mut values = special.into_iter().chain(ties).chain(sweep);
    let mut compared = 0;
    let mut src = [0f32; ROW];
    let mut dst = [0i8; ROW];
    loop {
        let mut n = 0;
        for (slot, v) in src.iter_mut().zip(&mut values) {
            *slot = v;
            n += 1;
        }
        if n == 0 {
            return Ok(compared);
        }
        src[n..].fill(0.0);
        for inv in [1.0f32, 0.37, 1.0 / 127.0] {
            quantize_row(&src, inv, &mut dst);
            for (v, q) in src[..n].iter().zip(&dst) {
                let element = quantize_i8(*v, inv);
                if *q != element {
                    return Err(Mismatch {
                        value: v.to_bits(),
                        inv_scale: inv.to_bits(),
                        row: *q,
                        element,
                    });
                }
            }
            compared += n;
        }
    }
}
