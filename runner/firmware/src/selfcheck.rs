//! Checks, on the target itself, that the core's Cortex-M7 / M55 rounding
//! assembly computes what its Rust definition does, on the values where
//! rounding can go wrong ([`rounding_ties`], [`ROUNDING_SPECIALS`]) and a
//! sweep of bit patterns over the whole f32 range, at three scales each:
//! - [`quantize_row`] (the `VCVTA` or `VCVT` loop) against [`quantize_i8`]
//!   (compiled Rust);
//! - the output maps' fixed-point encoding (`MapElem::encode` of `i16` and
//!   `i8`, `VCVTA` and `SSAT`) against [`fixed_point_encoding`].
//!
//! A frame's grasps would only show a mismatch where it changes them.

use tfgrasp_core::maps::{fixed_point_encoding, MapElem};
use tfgrasp_core::numerics::{quantize_i8, quantize_row, rounding_ties, ROUNDING_SPECIALS};

/// Values a row of the check holds (a multiple of 8, so that the assembly
/// loop takes every one).
const ROW: usize = 64;

/// Bit patterns the sweep steps by: 65,585 values over the whole f32 range.
const SWEEP_STEP: u32 = 4_093 * 16;

/// The first value where a check's two sides differ.
pub struct Mismatch {
    /// What was compared with what.
    pub check: &'static str,
    /// The value's bits.
    pub value: u32,
    /// The (inverse) scale's bits.
    pub scale: u32,
    /// The assembly's result.
    pub assembly: i32,
    /// The definition's result.
    pub definition: i32,
}

/// Every value a check takes.
fn values() -> impl Iterator<Item = f32> {
    let sweep = (0..=u32::MAX / SWEEP_STEP).map(|i| f32::from_bits(i * SWEEP_STEP));
    ROUNDING_SPECIALS
        .into_iter()
        .chain(rounding_ties())
        .chain(sweep)
}

/// Runs the `quantize_row` check; returns how many values it compared, or
/// the first mismatch.
pub fn quantize_row_matches_quantize_i8() -> Result<usize, Mismatch> {
    let mut values = values();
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
                        check: "quantize_row against quantize_i8",
                        value: v.to_bits(),
                        scale: inv.to_bits(),
                        assembly: (*q).into(),
                        definition: element.into(),
                    });
                }
            }
            compared += n;
        }
    }
}

/// Runs the map encoding check (`i16` and `i8`); returns how many values it
/// compared, or the first mismatch.
pub fn map_encoding_matches_its_definition() -> Result<usize, Mismatch> {
    let mut compared = 0;
    for v in values() {
        for scale in [1.0f32, 0.37, 1.0 / 32_767.0] {
            let pairs = [
                (
                    i32::from(i16::encode(v, scale)),
                    fixed_point_encoding(v, scale, i16::MIN.into(), i16::MAX.into()),
                ),
                (
                    i32::from(i8::encode(v, scale)),
                    fixed_point_encoding(v, scale, i8::MIN.into(), i8::MAX.into()),
                ),
            ];
            for (assembly, definition) in pairs {
                if assembly != definition {
                    return Err(Mismatch {
                        check: "map encoding against fixed_point_encoding",
                        value: v.to_bits(),
                        scale: scale.to_bits(),
                        assembly,
                        definition,
                    });
                }
                compared += 1;
            }
        }
    }
    Ok(compared)
}
