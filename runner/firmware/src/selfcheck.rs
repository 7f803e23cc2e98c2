//! Checks, on the target itself, that the core's row assembly computes what
//! its per-element Rust definition does: [`quantize_row`] (the `VCVTA` or
//! `VCVT` loop) against [`quantize_i8`] (compiled Rust) on the values where
//! rounding can go wrong ([`rounding_ties`], [`ROUNDING_SPECIALS`]) and a
//! sweep of bit patterns over the whole f32 range, at three scales. A frame's
//! grasps would only show a mismatch where it changes them.

use tfgrasp_core::numerics::{quantize_i8, quantize_row, rounding_ties, ROUNDING_SPECIALS};

/// Values a row of the check holds (a multiple of 8, so that the assembly
/// loop takes every one).
const ROW: usize = 64;

/// Bit patterns the sweep steps by: 65,585 values over the whole f32 range.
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
    let sweep = (0..=u32::MAX / SWEEP_STEP).map(|i| f32::from_bits(i * SWEEP_STEP));
    let mut values = ROUNDING_SPECIALS
        .into_iter()
        .chain(rounding_ties())
        .chain(sweep);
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
