//! The folded heads ([`super::FoldedHeads`]) in AVX2 (x86-64, with the AVX2
//! float build): [`BLOCK`] pixels at a time, one per lane, each with the
//! operations of the portable `apply_rows` in their order, so the bits are
//! the same (as the AVX-512 `x86_heads::apply_block`, without the angle,
//! which stays `postprocess::pixel_angle` per pixel).
//!
//! - The block's rows are gathered once into one register per channel.
//! - Each reduction over the channels (the mean, the variance, the four
//!   dot products) keeps [`LANES`] partial sums per pixel, as
//!   [`super::sum_by`] does, adds them in order, then the tail channels one
//!   at a time.
//! - `1 / sqrt(v)` is a correctly rounded square root and division, as
//!   `libm::sqrtf` and the portable division give.

use core::arch::x86_64::*;

use super::{FoldedHeads, LANES};
use crate::config::MAX_EMBED_DIM;

/// Pixels per block: one per lane.
pub(super) const BLOCK: usize = 8;

/// `sum(term(i))` over `0..c` for each lane, summed as [`super::sum_by`]
/// sums: [`LANES`] partial sums over the full chunks, added in order, then
/// the tail terms in order.
///
/// # Safety
/// AVX2 must be available.
#[inline(always)]
unsafe fn lane_sums(c: usize, term: impl Fn(usize) -> __m256) -> __m256 {
    // SAFETY: register operations only; AVX2 is enabled by the caller.
    unsafe {
        let full = c - c % LANES;
        let mut acc = [_mm256_setzero_ps(); LANES];
        let mut base = 0;
        while base < full {
            for (l, a) in acc.iter_mut().enumerate() {
                *a = _mm256_add_ps(*a, term(base + l));
            }
            base += LANES;
        }
        // The partial sums start at +0 and so are never -0: starting the
        // total with the first is the portable `iter().sum()` bit for bit.
        let mut total = acc[0];
        for a in &acc[1..] {
            total = _mm256_add_ps(total, *a);
        }
        for i in full..c {
            total = _mm256_add_ps(total, term(i));
        }
        total
    }
}

/// The four head outputs (`out[j][pixel]`) of the `pixels` (at most
/// [`BLOCK`]) `c`-wide rows of `x`, as `FoldedHeads::apply_rows` computes
/// them. Returns false (and does nothing) when `c` is 0 or wider than
/// [`MAX_EMBED_DIM`], `pixels` exceeds [`BLOCK`] or `x` is too short.
///
/// # Safety
/// AVX2 must be available.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn apply_block(
    heads: &FoldedHeads,
    x: &[f32],
    pixels: usize,
    eps: f32,
    out: &mut [[f32; BLOCK]; 4],
) -> bool {
    let c = heads.c;
    if c == 0 || c > MAX_EMBED_DIM || pixels > BLOCK || x.len() < pixels * c {
        return false;
    }
    // SAFETY: the gathers read lanes `l < pixels` only (the mask), at
    // `l * c + i` with `i < c`, below `pixels * c <= x.len()`; the indices
    // fit i32 (at most 8 * 96); every other access is a checked index or a
    // register operation; AVX2 is enabled.
    unsafe {
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mask = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(pixels as i32), lane));
        let rows = _mm256_mullo_epi32(lane, _mm256_set1_epi32(c as i32));
        let mut xt = [_mm256_setzero_ps(); MAX_EMBED_DIM];
        for (i, v) in xt.iter_mut().take(c).enumerate() {
            let idx = _mm256_add_epi32(rows, _mm256_set1_epi32(i as i32));
            *v = _mm256_mask_i32gather_ps::<4>(_mm256_setzero_ps(), x.as_ptr(), idx, mask);
        }
        let xt = &xt[..c];
        let n = _mm256_set1_ps(c as f32);
        let mean = _mm256_div_ps(lane_sums(c, |i| xt[i]), n);
        let var = _mm256_div_ps(
            lane_sums(c, |i| {
                let d = _mm256_sub_ps(xt[i], mean);
                _mm256_mul_ps(d, d)
            }),
            n,
        );
        let inv_std = _mm256_div_ps(
            _mm256_set1_ps(1.0),
            _mm256_sqrt_ps(_mm256_add_ps(var, _mm256_set1_ps(eps))),
        );
        for (j, out) in out.iter_mut().enumerate() {
            let w = &heads.weights[j][..c];
            let dot = lane_sums(c, |i| _mm256_mul_ps(xt[i], _mm256_set1_ps(w[i])));
            let centred = _mm256_sub_ps(
                dot,
                _mm256_mul_ps(mean, _mm256_set1_ps(heads.weight_sums[j])),
            );
            let v = _mm256_add_ps(
                _mm256_mul_ps(inv_std, centred),
                _mm256_set1_ps(heads.offsets[j]),
            );
            _mm256_storeu_ps(out.as_mut_ptr(), v);
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::super::test_values as values;
    use super::*;
    use crate::plan::TILE_ROWS;

    /// The AVX2 block gives the portable loops' bits: widths with and
    /// without a tail, full and partial blocks.
    #[test]
    fn avx2_heads_match_the_portable_loops() {
        if !std::is_x86_feature_detected!("avx2") {
            return;
        }
        for (case, &c) in [1usize, 3, 8, 13, 24, 31, 48, 77, 96].iter().enumerate() {
            let seed = case as u32 * 16 + 3;
            let mut weights = [[0.0f32; MAX_EMBED_DIM]; 4];
            for (j, w) in weights.iter_mut().enumerate() {
                w[..c].copy_from_slice(&values(c, seed + j as u32, 1.5));
            }
            let heads = FoldedHeads {
                weights,
                weight_sums: [0.3, -1.25, 2.5, 0.0],
                offsets: [0.1, -0.2, 0.0, 3.0],
                c,
            };
            // Rows far from zero mean, so that the centring matters.
            let x: std::vec::Vec<f32> = values(BLOCK * c, seed + 9, 4.0)
                .iter()
                .enumerate()
                .map(|(i, v)| v + (i / c) as f32 * 0.75)
                .collect();
            for pixels in [0usize, 1, 5, 7, 8] {
                let x = &x[..pixels * c];
                let mut simd = [[f32::NAN; BLOCK]; 4];
                // SAFETY: AVX2 was detected above.
                assert!(unsafe { apply_block(&heads, x, pixels, 1e-5, &mut simd) });
                for (t, tile) in x.chunks(TILE_ROWS * c).enumerate() {
                    let mut portable = [[0.0f32; 4]; TILE_ROWS];
                    heads.apply_rows(tile, 1e-5, &mut portable);
                    for (r, v) in portable.iter().take(tile.len() / c).enumerate() {
                        for (j, v) in v.iter().enumerate() {
                            let p = t * TILE_ROWS + r;
                            assert_eq!(
                                simd[j][p].to_bits(),
                                v.to_bits(),
                                "c {c} pixel {p} head {j}"
                            );
                        }
                    }
                }
            }
        }
        let heads = FoldedHeads {
            weights: [[0.0; MAX_EMBED_DIM]; 4],
            weight_sums: [0.0; 4],
            offsets: [0.0; 4],
            c: 8,
        };
        let mut out = [[0.0f32; BLOCK]; 4];
        // SAFETY: as above. Too few rows, too many pixels: nothing done.
        assert!(!unsafe { apply_block(&heads, &[0.0; 15], 2, 1e-5, &mut out) });
        // SAFETY: as above.
        assert!(!unsafe { apply_block(&heads, &[0.0; 8 * 9], 9, 1e-5, &mut out) });
    }
}
