//! The folded heads ([`super::FoldedHeads`]) in AVX-512 (x86-64, with the
//! AVX-512 float build): [`BLOCK`] pixels at a time, one per lane, each with
//! the operations of the portable `apply_rows` in their order, so the bits
//! are the same.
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
pub(super) const BLOCK: usize = 16;

/// `sum(term(i))` over `0..c` for each lane, summed as [`super::sum_by`]
/// sums: [`LANES`] partial sums over the full chunks, added in order, then
/// the tail terms in order.
///
/// # Safety
/// AVX-512 F must be available.
#[inline(always)]
unsafe fn lane_sums(c: usize, term: impl Fn(usize) -> __m512) -> __m512 {
    // SAFETY: register operations only; AVX-512 F is enabled by the caller.
    unsafe {
        let full = c - c % LANES;
        let mut acc = [_mm512_setzero_ps(); LANES];
        let mut base = 0;
        while base < full {
            for (l, a) in acc.iter_mut().enumerate() {
                *a = _mm512_add_ps(*a, term(base + l));
            }
            base += LANES;
        }
        // The partial sums start at +0 and so are never -0: starting the
        // total with the first is the portable `iter().sum()` bit for bit.
        let mut total = acc[0];
        for a in &acc[1..] {
            total = _mm512_add_ps(total, *a);
        }
        for i in full..c {
            total = _mm512_add_ps(total, term(i));
        }
        total
    }
}

/// The four head outputs (`out[j][pixel]`) of the `pixels` (at most
/// [`BLOCK`]) `c`-wide rows of `x`, as `FoldedHeads::apply_rows` computes
/// them, and each pixel's angle, as `postprocess::pixel_angle`. Returns false (and does nothing) when `c` is 0 or wider than
/// [`MAX_EMBED_DIM`], `pixels` exceeds [`BLOCK`] or `x` is too short.
///
/// # Safety
/// AVX-512 F must be available.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn apply_block(
    heads: &FoldedHeads,
    x: &[f32],
    pixels: usize,
    eps: f32,
    out: &mut [[f32; BLOCK]; 4],
    angle: &mut [f32; BLOCK],
) -> bool {
    let c = heads.c;
    if c == 0 || c > MAX_EMBED_DIM || pixels > BLOCK || x.len() < pixels * c {
        return false;
    }
    // SAFETY: the gathers read lanes `l < pixels` only (the mask), at
    // `l * c + i` with `i < c`, below `pixels * c <= x.len()`; the indices
    // fit i32 (at most 16 * 96); every other access is a checked index or a
    // register operation; AVX-512 F is enabled.
    unsafe {
        let mask = ((1u32 << pixels) - 1) as __mmask16;
        let rows = _mm512_mullo_epi32(
            _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
            _mm512_set1_epi32(c as i32),
        );
        let mut xt = [_mm512_setzero_ps(); MAX_EMBED_DIM];
        for (i, v) in xt.iter_mut().take(c).enumerate() {
            let idx = _mm512_add_epi32(rows, _mm512_set1_epi32(i as i32));
            *v = _mm512_mask_i32gather_ps::<4>(_mm512_setzero_ps(), mask, idx, x.as_ptr().cast());
        }
        let xt = &xt[..c];
        let n = _mm512_set1_ps(c as f32);
        let mean = _mm512_div_ps(lane_sums(c, |i| xt[i]), n);
        let var = _mm512_div_ps(
            lane_sums(c, |i| {
                let d = _mm512_sub_ps(xt[i], mean);
                _mm512_mul_ps(d, d)
            }),
            n,
        );
        let inv_std = _mm512_div_ps(
            _mm512_set1_ps(1.0),
            _mm512_sqrt_ps(_mm512_add_ps(var, _mm512_set1_ps(eps))),
        );
        let mut values = [_mm512_setzero_ps(); 4];
        for (j, (out, value)) in out.iter_mut().zip(&mut values).enumerate() {
            let w = &heads.weights[j][..c];
            let dot = lane_sums(c, |i| _mm512_mul_ps(xt[i], _mm512_set1_ps(w[i])));
            let centred = _mm512_sub_ps(
                dot,
                _mm512_mul_ps(mean, _mm512_set1_ps(heads.weight_sums[j])),
            );
            let v = _mm512_add_ps(
                _mm512_mul_ps(inv_std, centred),
                _mm512_set1_ps(heads.offsets[j]),
            );
            _mm512_storeu_ps(out.as_mut_ptr(), v);
            *value = v;
        }
        // `postprocess::pixel_angle(cos, sin)`.
        let a = _mm512_div_ps(atan2f16(values[2], values[1]), _mm512_set1_ps(2.0));
        _mm512_storeu_ps(angle.as_mut_ptr(), a);
    }
    true
}

/// `-v` on 16 lanes (the sign bit flipped, as the scalar negation).
///
/// # Safety
/// AVX-512 F must be available.
#[inline(always)]
unsafe fn negate(v: __m512) -> __m512 {
    // SAFETY: register operations only; AVX-512 F is enabled by the caller.
    unsafe {
        _mm512_castsi512_ps(_mm512_xor_si512(
            _mm512_castps_si512(v),
            _mm512_set1_epi32(i32::MIN),
        ))
    }
}

/// `libm::atan2f(y, x)` (libm 0.2's port of FreeBSD's `e_atan2f.c`) on 16
/// lanes: each lane takes the branch the scalar code takes, with the same
/// operations (every lane's candidates are computed, then selected).
///
/// # Safety
/// AVX-512 F must be available.
#[inline(always)]
unsafe fn atan2f16(y: __m512, x: __m512) -> __m512 {
    // SAFETY: register operations only; AVX-512 F is enabled by the caller.
    unsafe {
        use core::f32::consts::PI;
        let pi_lo = f32::from_bits(0xb3bb_bd2e);
        let c = |v: f32| _mm512_set1_ps(v);
        let ci = |v: u32| _mm512_set1_epi32(v as i32);
        let (xb, yb) = (_mm512_castps_si512(x), _mm512_castps_si512(y));
        let ix = _mm512_and_si512(xb, ci(0x7fff_ffff));
        let iy = _mm512_and_si512(yb, ci(0x7fff_ffff));
        let y_neg = _mm512_cmplt_epi32_mask(yb, _mm512_setzero_si512());
        let x_neg = _mm512_cmplt_epi32_mask(xb, _mm512_setzero_si512());
        let signed = |v: __m512, neg: __mmask16| _mm512_mask_mov_ps(v, neg, negate(v));
        // The general case, `z = atan(|y / x|)` then placed by the signs.
        let tiny_ratio = _mm512_kand(
            x_neg,
            _mm512_cmplt_epu32_mask(_mm512_add_epi32(iy, ci(26 << 23)), ix),
        );
        let z = _mm512_mask_mov_ps(
            atanf16(_mm512_abs_ps(_mm512_div_ps(y, x))),
            tiny_ratio,
            c(0.0),
        );
        let mut r = _mm512_mask_mov_ps(
            _mm512_mask_mov_ps(z, y_neg, negate(z)),
            x_neg,
            _mm512_mask_mov_ps(
                _mm512_sub_ps(c(PI), _mm512_sub_ps(z, c(pi_lo))),
                y_neg,
                _mm512_sub_ps(_mm512_sub_ps(z, c(pi_lo)), c(PI)),
            ),
        );
        // The special cases, the last applied first so that the earlier win.
        let inf = ci(0x7f80_0000);
        let half_pi = _mm512_mask_mov_ps(c(PI / 2.0), y_neg, c(-PI / 2.0));
        let steep = _mm512_kor(
            _mm512_cmplt_epu32_mask(_mm512_add_epi32(ix, ci(26 << 23)), iy),
            _mm512_cmpeq_epi32_mask(iy, inf),
        );
        r = _mm512_mask_mov_ps(r, steep, half_pi);
        let x_inf = _mm512_cmpeq_epi32_mask(ix, inf);
        let y_inf = _mm512_cmpeq_epi32_mask(iy, inf);
        let both_inf = signed(
            _mm512_mask_mov_ps(c(PI / 4.0), x_neg, c(3.0 * PI / 4.0)),
            y_neg,
        );
        let x_only_inf = signed(_mm512_mask_mov_ps(c(0.0), x_neg, c(PI)), y_neg);
        r = _mm512_mask_mov_ps(r, x_inf, _mm512_mask_mov_ps(x_only_inf, y_inf, both_inf));
        let x_zero = _mm512_cmpeq_epi32_mask(ix, _mm512_setzero_si512());
        r = _mm512_mask_mov_ps(r, x_zero, half_pi);
        let y_zero = _mm512_cmpeq_epi32_mask(iy, _mm512_setzero_si512());
        let on_axis = _mm512_mask_mov_ps(y, x_neg, _mm512_mask_mov_ps(c(PI), y_neg, c(-PI)));
        r = _mm512_mask_mov_ps(r, y_zero, on_axis);
        let x_one = _mm512_cmpeq_epi32_mask(xb, ci(0x3f80_0000));
        r = _mm512_mask_mov_ps(r, x_one, atanf16(y));
        let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(x, y);
        _mm512_mask_mov_ps(r, nan, _mm512_add_ps(x, y))
    }
}

/// `libm::atanf(x)` (libm 0.2's port of FreeBSD's `s_atanf.c`) on 16 lanes,
/// each lane with the scalar code's branch and operations.
///
/// # Safety
/// AVX-512 F must be available.
#[inline(always)]
unsafe fn atanf16(x: __m512) -> __m512 {
    // SAFETY: register operations only; AVX-512 F is enabled by the caller.
    unsafe {
        let atan_hi = [0x3eed_6338, 0x3f49_0fda, 0x3f7b_985e, 0x3fc9_0fda].map(f32::from_bits);
        let atan_lo = [0x31ac_3769, 0x3322_2168, 0x3314_0fb4, 0x33a2_2168].map(f32::from_bits);
        #[allow(clippy::excessive_precision)]
        let a_t: [f32; 5] = [
            3.3333328366e-01,
            -1.9999158382e-01,
            1.4253635705e-01,
            -1.0648017377e-01,
            6.1687607318e-02,
        ];
        let c = |v: f32| _mm512_set1_ps(v);
        let ci = |v: u32| _mm512_set1_epi32(v as i32);
        let xb = _mm512_castps_si512(x);
        let ix = _mm512_and_si512(xb, ci(0x7fff_ffff));
        let sign = _mm512_cmplt_epi32_mask(xb, _mm512_setzero_si512());
        let below = |bits: u32| _mm512_cmplt_epi32_mask(ix, ci(bits));
        let ax = _mm512_abs_ps(x);
        // The argument reduction: `id` -1 (x itself) or 0..=3.
        let id_m1 = below(0x3ee0_0000);
        let id0 = _mm512_kandn(id_m1, below(0x3f30_0000));
        let id1 = _mm512_kandn(_mm512_kor(id_m1, id0), below(0x3f98_0000));
        let id2 = _mm512_kandn(_mm512_kor(_mm512_kor(id_m1, id0), id1), below(0x401c_0000));
        // id 3 unless another: -1 / |x|.
        let mut xr = _mm512_div_ps(c(-1.0), ax);
        xr = _mm512_mask_mov_ps(
            xr,
            id2,
            _mm512_div_ps(
                _mm512_sub_ps(ax, c(1.5)),
                _mm512_add_ps(c(1.0), _mm512_mul_ps(c(1.5), ax)),
            ),
        );
        xr = _mm512_mask_mov_ps(
            xr,
            id1,
            _mm512_div_ps(_mm512_sub_ps(ax, c(1.0)), _mm512_add_ps(ax, c(1.0))),
        );
        xr = _mm512_mask_mov_ps(
            xr,
            id0,
            _mm512_div_ps(
                _mm512_sub_ps(_mm512_mul_ps(c(2.0), ax), c(1.0)),
                _mm512_add_ps(c(2.0), ax),
            ),
        );
        xr = _mm512_mask_mov_ps(xr, id_m1, x);
        let pick = |t: &[f32; 4]| {
            let mut v = c(t[3]);
            v = _mm512_mask_mov_ps(v, id2, c(t[2]));
            v = _mm512_mask_mov_ps(v, id1, c(t[1]));
            _mm512_mask_mov_ps(v, id0, c(t[0]))
        };
        let z = _mm512_mul_ps(xr, xr);
        let w = _mm512_mul_ps(z, z);
        let s1 = _mm512_mul_ps(
            z,
            _mm512_add_ps(
                c(a_t[0]),
                _mm512_mul_ps(w, _mm512_add_ps(c(a_t[2]), _mm512_mul_ps(w, c(a_t[4])))),
            ),
        );
        let s2 = _mm512_mul_ps(w, _mm512_add_ps(c(a_t[1]), _mm512_mul_ps(w, c(a_t[3]))));
        let s = _mm512_add_ps(s1, s2);
        let small = _mm512_sub_ps(xr, _mm512_mul_ps(xr, s));
        let reduced = _mm512_sub_ps(
            pick(&atan_hi),
            _mm512_sub_ps(_mm512_sub_ps(_mm512_mul_ps(xr, s), pick(&atan_lo)), xr),
        );
        let mut r = _mm512_mask_mov_ps(reduced, sign, negate(reduced));
        r = _mm512_mask_mov_ps(r, id_m1, small);
        // |x| < 2^-12: x; |x| >= 2^26: +-(pi/2 + 2^-120), or x when NaN.
        r = _mm512_mask_mov_ps(r, below(0x3980_0000), x);
        let far = _mm512_add_ps(c(atan_hi[3]), c(f32::from_bits(0x0380_0000)));
        let far = _mm512_mask_mov_ps(far, sign, negate(far));
        let huge = _mm512_knot(below(0x4c80_0000));
        let far = _mm512_mask_mov_ps(far, _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(x, x), x);
        _mm512_mask_mov_ps(r, huge, far)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_values as values;
    use super::*;
    use crate::plan::TILE_ROWS;

    /// The AVX-512 block gives the portable loops' bits: widths with and
    /// without a tail, full and partial blocks, offset rows.
    #[test]
    fn avx512_heads_match_the_portable_loops() {
        if !std::is_x86_feature_detected!("avx512f") {
            return;
        }
        for (case, &c) in [1usize, 3, 8, 13, 24, 31, 48, 77, 96].iter().enumerate() {
            let seed = case as u32 * 16;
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
            for pixels in [0usize, 1, 5, 8, 15, 16] {
                let x = &x[..pixels * c];
                let mut simd = [[f32::NAN; BLOCK]; 4];
                let mut angle = [f32::NAN; BLOCK];
                // SAFETY: AVX-512 F was detected above.
                assert!(unsafe { apply_block(&heads, x, pixels, 1e-5, &mut simd, &mut angle) });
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
                        let a = crate::postprocess::pixel_angle(v[1], v[2]);
                        let p = t * TILE_ROWS + r;
                        assert_eq!(angle[p].to_bits(), a.to_bits(), "c {c} pixel {p} angle");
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
        let (mut out, mut angle) = ([[0.0f32; BLOCK]; 4], [0.0f32; BLOCK]);
        // SAFETY: as above. Too few rows, too many pixels: nothing done.
        assert!(!unsafe { apply_block(&heads, &[0.0; 15], 2, 1e-5, &mut out, &mut angle) });
        // SAFETY: as above.
        assert!(!unsafe { apply_block(&heads, &[0.0; 8 * 17], 17, 1e-5, &mut out, &mut angle) });
    }

    /// `atan2f16` and `atanf16` give libm's bits: every branch (each reduction
    /// range, tiny and huge ratios, zeros and infinities of either sign, x = 1,
    /// NaN) and a sweep of all magnitudes.
    #[test]
    fn avx512_atan2_matches_libm() {
        if !std::is_x86_feature_detected!("avx512f") {
            return;
        }
        let mut special = std::vec![
            0.0f32,
            1.0,
            0.3,
            0.44,
            0.6,
            0.69,
            1.1,
            1.2,
            2.0,
            2.5,
            1e-5,
            1e-9,
            1e-30,
            1e-40,
            1e8,
            1e30,
            f32::MAX,
            f32::MIN_POSITIVE,
            f32::INFINITY,
            f32::NAN,
        ];
        for b in [
            0x3ee0_0000u32,
            0x3f30_0000,
            0x3f98_0000,
            0x401c_0000,
            0x3980_0000,
            0x4c80_0000,
        ] {
            special.extend([
                f32::from_bits(b - 1),
                f32::from_bits(b),
                f32::from_bits(b + 1),
            ]);
        }
        let signed: std::vec::Vec<f32> = special.iter().flat_map(|&v| [v, -v]).collect();
        let mut pairs: std::vec::Vec<(f32, f32)> = std::vec::Vec::new();
        for &y in &signed {
            for &x in &signed {
                pairs.push((y, x));
            }
        }
        let mut s = 0x1234_5678u32;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            s
        };
        for _ in 0..200_000 {
            let y = f32::from_bits(next());
            let r = next();
            // Close magnitudes too, where the ratio is moderate.
            let x = if r % 2 == 0 {
                f32::from_bits(next())
            } else {
                y * (r % 1000) as f32 * 1e-3
            };
            pairs.push((y, x));
        }
        for chunk in pairs.chunks(BLOCK) {
            let (mut y, mut x) = ([0.0f32; BLOCK], [0.0f32; BLOCK]);
            for (l, &(a, b)) in chunk.iter().enumerate() {
                (y[l], x[l]) = (a, b);
            }
            let (mut r, mut t) = ([0.0f32; BLOCK], [0.0f32; BLOCK]);
            // SAFETY: AVX-512 F was detected above; the loads and stores are
            // of 16-element arrays.
            unsafe {
                let (vy, vx) = (_mm512_loadu_ps(y.as_ptr()), _mm512_loadu_ps(x.as_ptr()));
                _mm512_storeu_ps(r.as_mut_ptr(), atan2f16(vy, vx));
                _mm512_storeu_ps(t.as_mut_ptr(), atanf16(vy));
            }
            // NaN payloads are not specified (the compiler may swap the
            // operands of `x + y`), so any NaN matches any NaN.
            let same = |a: f32, b: f32| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
            for l in 0..chunk.len() {
                let want = libm::atan2f(y[l], x[l]);
                assert!(
                    same(r[l], want),
                    "atan2({:e}, {:e}): {:e} {want:e}",
                    y[l],
                    x[l],
                    r[l]
                );
                let want = libm::atanf(y[l]);
                assert!(same(t[l], want), "atan({:e}): {:e} {want:e}", y[l], t[l]);
            }
        }
    }
}
