//! One head's window attention in AVX-512 (x86-64, with the AVX-512 float
//! build): the same operations per element as the portable loops of
//! `window_head`, `scores_block` and `pv_block`, in the same order, so the
//! bits are the same.
//!
//! - Scores: a query row's 49 logits live in four 16-lane registers (the last
//!   holds key 48 and zeros), six rows per block, so the sums over the head
//!   dimension (`0 + q0 k0 + q1 k1 + ...`, a rounded product then a rounded
//!   sum) stay in registers. For heads up to 49 wide, key 48's sums are
//!   done first for all rows at once (q transposed, lanes across rows), and
//!   the blocks of seven rows sum keys 0..48 in three registers.
//! - k is transposed for the scores by 16 x 16 register transposes
//!   ([`transpose_keys`]).
//! - Relative-position bias by a gather from the head's 169 biases with a
//!   fixed index table, the shift mask by a lane compare, the row maximum by
//!   a vector reduction (exact), `exp` lane-wise with [`super::exp`]'s
//!   operations, the row sum as [`super::sum_by`] sums, then `p = e * (1 / sum)`.
//! - `P v`: seven rows by the head's columns per block, each element the
//!   sequential sum over the 49 keys.

use core::arch::x86_64::*;

use super::{sum_by, EXP_CUTOFF, MASKED, RELATIVE};
use crate::config::{HEADS, STAGES, WINDOW, WINDOW_TOKENS};

const N: usize = WINDOW_TOKENS;
/// Registers per score row (64 lanes for 49 keys).
const V: usize = 4;
/// The most heads of any stage.
const MAX_HEADS: usize = HEADS[STAGES - 1];
/// Query rows per scores block (24 accumulators).
const QK_ROWS: usize = 6;
/// Query rows per scores block when the last key is done beforehand (21
/// accumulators, 7 blocks).
const LAST_ROWS: usize = 7;
const _: () = assert!(N.is_multiple_of(LAST_ROWS));
/// Rows per `P v` block.
const PV_ROWS: usize = 7;
/// The widest head the `P v` blocks hold (four registers).
const MAX_HD: usize = 64;

/// `REL[t1][t2]`: the relative-position index of query `t1` and key `t2`
/// (lanes past 48 index 0).
pub(super) static REL: [[i32; V * 16]; N] = {
    let mut t = [[0i32; V * 16]; N];
    let mut t1 = 0;
    while t1 < N {
        let (i1, j1) = (t1 / WINDOW, t1 % WINDOW);
        let mut t2 = 0;
        while t2 < N {
            let (i2, j2) = (t2 / WINDOW, t2 % WINDOW);
            t[t1][t2] = ((i1 + WINDOW - 1 - i2) * (2 * WINDOW - 1) + (j1 + WINDOW - 1 - j2)) as i32;
            t2 += 1;
        }
        t1 += 1;
    }
    t
};

/// Each head's relative-position biases, contiguous, from a block's table
/// (`bias[i * heads + h]`, as the blob stores them; missing entries 0).
pub(super) fn head_biases(bias: &[f32], heads: usize) -> [[f32; RELATIVE]; MAX_HEADS] {
    core::array::from_fn(|h| {
        core::array::from_fn(|i| {
            if h < heads {
                bias.get(i * heads + h).copied().unwrap_or(0.0)
            } else {
                0.0
            }
        })
    })
}

/// The mask of the valid lanes of register `j` of a score row.
#[inline(always)]
fn key_mask(j: usize) -> __mmask16 {
    if j + 1 < V {
        0xffff
    } else {
        ((1u32 << (N - 16 * (V - 1))) - 1) as __mmask16
    }
}

/// The mask of columns `16 c..` of an `hd`-wide row.
#[inline(always)]
fn col_mask(c: usize, hd: usize) -> __mmask16 {
    let n = hd.saturating_sub(16 * c).min(16);
    ((1u32 << n) - 1) as __mmask16
}

/// The mask of the first `n` (at most 16) lanes.
#[inline(always)]
fn lanes(n: usize) -> __mmask16 {
    ((1u32 << n.min(16)) - 1) as __mmask16
}

/// Transposes 16 vectors of 16 floats: lane `c` of result `g` is lane `g`
/// of input `c` (data movement only).
///
/// # Safety
/// AVX-512 F must be available.
#[inline(always)]
unsafe fn transpose16(r: [__m512; 16]) -> [__m512; 16] {
    // SAFETY: register operations only; AVX-512 F is enabled by the caller.
    unsafe {
        let t = crate::kernels::transpose16(core::array::from_fn(|i| _mm512_castps_si512(r[i])));
        core::array::from_fn(|i| _mm512_castsi512_ps(t[i]))
    }
}

/// `dst[c * dst_stride + r] = src[r * src_stride + c]` for `r < rows`,
/// `c < cols`: a block transposed 16 x 16 at a time (masked loads and
/// stores; data movement only, so every bit is kept).
///
/// # Safety
/// AVX-512 F must be available; `src` valid for reads of `cols` floats at
/// `r * src_stride` and `dst` for writes of `rows` floats at `c * dst_stride`,
/// for each `r < rows`, `c < cols`.
#[inline(always)]
unsafe fn transpose(
    src: *const f32,
    src_stride: usize,
    rows: usize,
    cols: usize,
    dst: *mut f32,
    dst_stride: usize,
) {
    // SAFETY: as documented; loads and stores are masked to the block.
    unsafe {
        let mut r0 = 0;
        while r0 < rows {
            let rr = (rows - r0).min(16);
            let mut c0 = 0;
            while c0 < cols {
                let cc = (cols - c0).min(16);
                let t = transpose16(core::array::from_fn(|i| {
                    if i < rr {
                        _mm512_maskz_loadu_ps(lanes(cc), src.add((r0 + i) * src_stride + c0))
                    } else {
                        _mm512_setzero_ps()
                    }
                }));
                for (j, v) in t.iter().enumerate().take(cc) {
                    _mm512_mask_storeu_ps(dst.add((c0 + j) * dst_stride + r0), lanes(rr), *v);
                }
                c0 += 16;
            }
            r0 += 16;
        }
    }
}

/// A head's keys transposed for [`head`]: `kt[d * 49 + t] = k[t * hd + d]`
/// (`k` is `49 x hd`), the stores of the portable loop as register
/// transposes. Returns false (and does nothing) when a slice is too short.
///
/// # Safety
/// AVX-512 F must be available.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn transpose_keys(k: &[f32], hd: usize, kt: &mut [f32]) -> bool {
    if k.len() < N * hd || kt.len() < N * hd {
        return false;
    }
    // SAFETY: `k` holds 49 rows of `hd` and `kt` `hd` rows of 49 (checked
    // above); AVX-512 F is enabled.
    unsafe { transpose(k.as_ptr(), hd, N, hd, kt.as_mut_ptr(), N) };
    true
}

/// [`super::exp`] on 16 lanes: the same operations in the same order.
///
/// # Safety
/// AVX-512 F must be available.
#[inline(always)]
unsafe fn exp16(x: __m512) -> __m512 {
    // SAFETY: register operations only; AVX-512 F is enabled by the caller.
    unsafe {
        let cutoff = _mm512_set1_ps(EXP_CUTOFF);
        let cut = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(x, cutoff);
        // `f32::max(x, cutoff)` is `cutoff` when `x` is NaN, as `vmaxps`
        // returns its second operand.
        let x = _mm512_max_ps(x, cutoff);
        let round = _mm512_set1_ps(12_582_912.0);
        let k = _mm512_sub_ps(
            _mm512_add_ps(
                _mm512_mul_ps(x, _mm512_set1_ps(core::f32::consts::LOG2_E)),
                round,
            ),
            round,
        );
        let r = _mm512_sub_ps(
            _mm512_sub_ps(x, _mm512_mul_ps(k, _mm512_set1_ps(0.693_145_75))),
            _mm512_mul_ps(k, _mm512_set1_ps(1.428_606_8e-6)),
        );
        let c = |v: f32| _mm512_set1_ps(v);
        let mut p = _mm512_add_ps(c(1.0 / 120.0), _mm512_mul_ps(r, c(1.0 / 720.0)));
        p = _mm512_add_ps(c(1.0 / 24.0), _mm512_mul_ps(r, p));
        p = _mm512_add_ps(c(1.0 / 6.0), _mm512_mul_ps(r, p));
        p = _mm512_add_ps(c(0.5), _mm512_mul_ps(r, p));
        p = _mm512_add_ps(c(1.0), _mm512_mul_ps(r, p));
        p = _mm512_add_ps(c(1.0), _mm512_mul_ps(r, p));
        // k is an integer in [-44, 0]: the conversion is exact.
        let bits = _mm512_slli_epi32::<23>(_mm512_add_epi32(
            _mm512_cvttps_epi32(k),
            _mm512_set1_epi32(127),
        ));
        let e = _mm512_mul_ps(p, _mm512_castsi512_ps(bits));
        _mm512_mask_mov_ps(e, cut, _mm512_setzero_ps())
    }
}

/// One head's attention over a window: `q` (`49 x hd`, already scaled by
/// `1 / sqrt(hd)`) is replaced by `softmax(q k^T + bias + mask) v`. `kt` is
/// k transposed (`hd x 49`), `v` is `49 x hd`, `bias` the head's 169
/// relative-position biases, `p` a `49 x 49` scratch. Returns false (and
/// does nothing) when a slice is too short or the head too wide.
///
/// # Safety
/// AVX-512 F must be available.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn head(
    q: &mut [f32],
    kt: &[f32],
    v: &[f32],
    hd: usize,
    bias: &[f32],
    region: &[u8; N],
    masked: bool,
    p: &mut [f32],
) -> bool {
    if hd == 0
        || hd > MAX_HD
        || q.len() < N * hd
        || kt.len() < N * hd
        || v.len() < N * hd
        || bias.len() < RELATIVE
        || p.len() < N * N
    {
        return false;
    }
    // SAFETY: the lengths were checked above; every load and store below is
    // masked to them (score rows: 49 lanes at stride 49 in `kt` and `p`;
    // head rows: `hd` lanes at stride `hd` in `q` and `v`); the gather
    // indices are below 169; AVX-512 F is enabled.
    unsafe {
        let regions: [__m512i; V] = core::array::from_fn(|j| {
            let mut lanes = [0i32; 16];
            for (l, lane) in lanes.iter_mut().enumerate() {
                if let Some(r) = region.get(16 * j + l) {
                    *lane = i32::from(*r);
                }
            }
            _mm512_loadu_si512(lanes.as_ptr().cast())
        });
        // With `hd <= 49`, the last key's scores of all 49 rows first, lanes
        // across rows (q transposed into `p`, free until the scores fill
        // it), so that the score blocks hold keys 0..48 in three registers,
        // not four with 15 idle lanes.
        let mut last = [0.0f32; V * 16];
        let mut t1 = 0;
        if hd <= N {
            transpose(q.as_ptr(), hd, N, hd, p.as_mut_ptr(), N);
            let mut acc = [_mm512_setzero_ps(); V];
            let kl = kt.as_ptr().add(N - 1);
            for d in 0..hd {
                let k = _mm512_set1_ps(*kl.add(d * N));
                let qr = p.as_ptr().add(d * N);
                for (j, acc) in acc.iter_mut().enumerate() {
                    let qd = _mm512_maskz_loadu_ps(key_mask(j), qr.add(16 * j));
                    *acc = _mm512_add_ps(*acc, _mm512_mul_ps(qd, k));
                }
            }
            for (j, acc) in acc.iter().enumerate() {
                _mm512_storeu_ps(last.as_mut_ptr().add(16 * j), *acc);
            }
            while t1 < N {
                t1 += scores::<LAST_ROWS, { V - 1 }>(
                    q, kt, hd, bias, region, &regions, masked, p, t1, &last,
                );
            }
        }
        while t1 < N {
            t1 += if N - t1 >= QK_ROWS {
                scores::<QK_ROWS, V>(q, kt, hd, bias, region, &regions, masked, p, t1, &last)
            } else {
                scores::<1, V>(q, kt, hd, bias, region, &regions, masked, p, t1, &last)
            };
        }
        let cols = hd.div_ceil(16);
        let mut t = 0;
        while t < N {
            t += match cols {
                1 => pv::<PV_ROWS, 1>(p, v, q, hd, t),
                2 => pv::<PV_ROWS, 2>(p, v, q, hd, t),
                3 => pv::<PV_ROWS, 3>(p, v, q, hd, t),
                _ => pv::<PV_ROWS, 4>(p, v, q, hd, t),
            };
        }
    }
    true
}

/// Softmax rows `t1..t1 + R` into rows `t1..t1 + R` of `p`; returns `R`.
/// The sums over the head dimension are computed here for the keys of the
/// first `K` registers; with `K < V` the last register's (key 48, lane 0)
/// come from `last[t]`, the same sums computed beforehand.
///
/// # Safety
/// As for [`head`], with its checks done.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn scores<const R: usize, const K: usize>(
    q: &[f32],
    kt: &[f32],
    hd: usize,
    bias: &[f32],
    region: &[u8; N],
    regions: &[__m512i; V],
    masked: bool,
    p: &mut [f32],
    t1: usize,
    last: &[f32; V * 16],
) -> usize {
    // SAFETY: see `head`.
    unsafe {
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        let (qp, kp) = (q.as_ptr().add(t1 * hd), kt.as_ptr());
        for d in 0..hd {
            let kr = kp.add(d * N);
            let k: [__m512; K] =
                core::array::from_fn(|j| _mm512_maskz_loadu_ps(key_mask(j), kr.add(16 * j)));
            for r in 0..R {
                let qd = _mm512_set1_ps(*qp.add(r * hd + d));
                for j in 0..K {
                    acc[r][j] = _mm512_add_ps(acc[r][j], _mm512_mul_ps(qd, k[j]));
                }
            }
        }
        if K < V {
            for (r, acc) in acc.iter_mut().enumerate() {
                acc[V - 1] = _mm512_set1_ps(last[t1 + r]);
            }
        }
        for (r, acc) in acc.iter_mut().enumerate() {
            let t = t1 + r;
            let rel = &REL[t];
            let own = _mm512_set1_epi32(i32::from(region[t]));
            let mut max = _mm512_set1_ps(f32::NEG_INFINITY);
            for j in 0..V {
                let idx = _mm512_loadu_si512(rel.as_ptr().add(16 * j).cast());
                let b = _mm512_i32gather_ps::<4>(idx, bias.as_ptr());
                let mut l = _mm512_add_ps(acc[j], b);
                if masked {
                    let other = _mm512_cmpneq_epi32_mask(own, regions[j]);
                    l = _mm512_mask_add_ps(l, other, l, _mm512_set1_ps(MASKED));
                }
                acc[j] = l;
                max = _mm512_mask_max_ps(max, key_mask(j), max, l);
            }
            let max = _mm512_set1_ps(_mm512_reduce_max_ps(max));
            let mut e = [0.0f32; V * 16];
            for j in 0..V {
                let x = exp16(_mm512_sub_ps(acc[j], max));
                _mm512_storeu_ps(e.as_mut_ptr().add(16 * j), x);
                acc[j] = x;
            }
            let inv_sum = _mm512_set1_ps(1.0 / sum_by(N, |i| e[i]));
            let row = p.as_mut_ptr().add(t * N);
            for j in 0..V {
                _mm512_mask_storeu_ps(row.add(16 * j), key_mask(j), _mm512_mul_ps(acc[j], inv_sum));
            }
        }
        R
    }
}

/// Rows `t..t + R` of `P v` into `out` (all `hd` columns, `C` registers); returns `R`.
///
/// # Safety
/// As for [`head`], with its checks done; `C = hd.div_ceil(16)`.
#[inline(always)]
unsafe fn pv<const R: usize, const C: usize>(
    p: &[f32],
    v: &[f32],
    out: &mut [f32],
    hd: usize,
    t: usize,
) -> usize {
    // SAFETY: see `head`.
    unsafe {
        let masks: [__mmask16; C] = core::array::from_fn(|c| col_mask(c, hd));
        let mut acc = [[_mm512_setzero_ps(); C]; R];
        let pp = p.as_ptr().add(t * N);
        for t2 in 0..N {
            let vr = v.as_ptr().add(t2 * hd);
            let vv: [__m512; C] =
                core::array::from_fn(|c| _mm512_maskz_loadu_ps(masks[c], vr.add(16 * c)));
            for r in 0..R {
                let pr = _mm512_set1_ps(*pp.add(r * N + t2));
                for c in 0..C {
                    acc[r][c] = _mm512_add_ps(acc[r][c], _mm512_mul_ps(pr, vv[c]));
                }
            }
        }
        let o = out.as_mut_ptr().add(t * hd);
        for r in 0..R {
            for c in 0..C {
                _mm512_mask_storeu_ps(o.add(r * hd + 16 * c), masks[c], acc[r][c]);
            }
        }
        R
    }
}

#[cfg(test)]
mod tests {
    use super::super::{pv_block, scores_block, test_values as values, HeadBias};
    use super::*;

    /// The register transpose of the keys gives the portable loop's
    /// stores: every head width up to 64 and past 16-lane multiples, NaN
    /// payloads and signed zeros kept; short slices do nothing.
    #[test]
    fn avx512_key_transpose_matches_the_portable_loop() {
        if !std::is_x86_feature_detected!("avx512f") {
            return;
        }
        let n = N;
        for hd in 0..=70usize {
            let mut k = values(n * hd, hd as u32 + 500, 4.0);
            if hd > 2 {
                k[1] = f32::from_bits(0x7fc0_4321);
                k[2] = -0.0;
            }
            let mut want = std::vec![1.5f32; n * hd + 5];
            for t in 0..n {
                for d in 0..hd {
                    want[d * n + t] = k[t * hd + d];
                }
            }
            let mut kt = std::vec![1.5f32; n * hd + 5];
            // SAFETY: AVX-512 F was detected above.
            assert!(unsafe { transpose_keys(&k, hd, &mut kt[..n * hd]) });
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<std::vec::Vec<_>>();
            assert_eq!(bits(&kt), bits(&want), "hd {hd}");
        }
        let k = std::vec![0.0f32; n * 8];
        let mut kt = std::vec![0.0f32; n * 8 - 1];
        // SAFETY: as above.
        assert!(!unsafe { transpose_keys(&k, 8, &mut kt) });
        // SAFETY: as above.
        assert!(!unsafe { transpose_keys(&k[..n * 8 - 1], 8, &mut kt) });
    }

    /// The AVX-512 head gives the portable loops' bits: heads of 1..=64
    /// columns, shifted windows and not, several heads' biases.
    #[test]
    fn avx512_head_matches_the_portable_loops() {
        if !std::is_x86_feature_detected!("avx512f") {
            return;
        }
        let n = N;
        for (case, &hd) in [1usize, 7, 8, 16, 24, 31, 48, 49, 50, 64]
            .iter()
            .enumerate()
        {
            for heads in [1usize, 3] {
                for shifted in [false, true] {
                    let seed = (case * 8 + heads * 2 + usize::from(shifted)) as u32;
                    let q0 = values(n * hd, seed, 3.0);
                    let kt = values(n * hd, seed + 100, 3.0);
                    let v = values(n * hd, seed + 200, 2.0);
                    let bias = values(RELATIVE * heads, seed + 300, 1.0);
                    let mut region = [0u8; N];
                    if shifted {
                        for (t, r) in region.iter_mut().enumerate() {
                            *r = u8::from(t % WINDOW >= 4) + 3 * u8::from(t / WINDOW >= 4);
                        }
                    }
                    let h = heads - 1;
                    // Portable: scores (P transposed), then P v.
                    let mut p_ref = std::vec![0.0f32; n * n];
                    let mut t1 = 0;
                    while t1 < n {
                        let hb = HeadBias {
                            relative_bias: &bias,
                            heads,
                            h,
                            gathered: None,
                        };
                        t1 += scores_block::<1>(hb, hd, &region, &q0, &kt, &mut p_ref, t1);
                    }
                    let mut out_ref = std::vec![0.0f32; n * hd];
                    for t in 0..n {
                        let mut j = 0;
                        while j < hd {
                            j += pv_block::<1, 1>(&p_ref, &v, &mut out_ref, t, j, hd);
                        }
                    }
                    let head_bias = head_biases(&bias, heads)[h];
                    for (i, b) in head_bias.iter().enumerate() {
                        assert_eq!(b.to_bits(), bias[i * heads + h].to_bits());
                    }
                    let mut q = q0.clone();
                    let mut p = std::vec![0.0f32; n * n];
                    // SAFETY: AVX-512 F was detected above.
                    let done =
                        unsafe { head(&mut q, &kt, &v, hd, &head_bias, &region, shifted, &mut p) };
                    assert!(done);
                    for t1 in 0..n {
                        for t2 in 0..n {
                            assert_eq!(
                                p[t1 * n + t2].to_bits(),
                                p_ref[t2 * n + t1].to_bits(),
                                "hd {hd} p[{t1}][{t2}]"
                            );
                        }
                    }
                    for (i, (a, b)) in q.iter().zip(&out_ref).enumerate() {
                        assert_eq!(a.to_bits(), b.to_bits(), "hd {hd} out {i}");
                    }
                }
            }
        }
        // Too wide or too short: nothing done (NaN, infinities and zeros of
        // both signs in the inputs go through as in the portable loops).
        for hd in [24usize, 48] {
            let mut q0 = values(n * hd, 77, 3.0);
            let mut kt = values(n * hd, 78, 3.0);
            q0[5] = f32::NAN;
            q0[hd + 1] = -0.0;
            kt[n - 1] = f32::INFINITY;
            kt[3 * n - 1] = -0.0;
            kt[2 * n + 7] = f32::from_bits(0x7fc0_1234);
            let v = values(n * hd, 79, 2.0);
            let bias = values(RELATIVE, 80, 1.0);
            let region = [0u8; N];
            let mut p_ref = std::vec![0.0f32; n * n];
            let mut t1 = 0;
            while t1 < n {
                let hb = HeadBias {
                    relative_bias: &bias,
                    heads: 1,
                    h: 0,
                    gathered: None,
                };
                t1 += scores_block::<1>(hb, hd, &region, &q0, &kt, &mut p_ref, t1);
            }
            let mut q = q0.clone();
            let mut p = std::vec![0.0f32; n * n];
            // SAFETY: AVX-512 F was detected above.
            assert!(unsafe { head(&mut q, &kt, &v, hd, &bias, &region, false, &mut p) });
            for t1 in 0..n {
                for t2 in 0..n {
                    assert_eq!(
                        p[t1 * n + t2].to_bits(),
                        p_ref[t2 * n + t1].to_bits(),
                        "special hd {hd} p[{t1}][{t2}]"
                    );
                }
            }
        }
        // Too wide or too short: nothing done.
        let mut q = std::vec![0.0f32; n * 65];
        let (kt, v) = (q.clone(), q.clone());
        let mut p = std::vec![0.0f32; n * n];
        let b = [0.0f32; RELATIVE];
        // SAFETY: as above.
        assert!(!unsafe { head(&mut q, &kt, &v, 65, &b, &[0; N], false, &mut p) });
        // SAFETY: as above.
        assert!(!unsafe { head(&mut q, &kt, &v, 16, &b[..10], &[0; N], false, &mut p) });
    }
}
