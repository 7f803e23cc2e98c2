//! One head's window attention in AVX2 (x86-64, with the AVX2 float build):
//! the operations per element of the portable loops of `window_head`,
//! `scores_block` and `pv_block`, in the same order, so the bits are the
//! same (as [`super::x86::head`] does in AVX-512).
//!
//! - Scores: a query row's 49 logits live in seven 8-lane registers (the
//!   last holds key 48), two rows per block, so the sums over the head
//!   dimension (`0 + q0 k0 + q1 k1 + ...`, a rounded product then a rounded
//!   sum) stay in registers.
//! - Relative-position bias by a gather from the head's 169 biases with a
//!   fixed index table, the shift mask by a lane compare, the row maximum
//!   by lane-wise then horizontal `l > max ? l : max` (the portable
//!   `f32::max`, which ignores NaN; exact in any order), `exp` lane-wise
//!   with [`super::exp`]'s operations, the row sum as [`super::sum_by`]
//!   sums, then `p = e * (1 / sum)`, P stored row-major.
//! - `P v`: seven rows by 8 of the head's columns per block, each element
//!   the sequential sum over the 49 keys.

use core::arch::x86_64::*;

use super::x86::REL;
use super::{sum_by, BiasRows, EXP_CUTOFF, MASKED, RELATIVE};
use crate::config::WINDOW_TOKENS;

const N: usize = WINDOW_TOKENS;
/// Registers per score row (56 lanes for 49 keys).
const V: usize = N.div_ceil(8);
/// Query rows per scores block (14 accumulators).
const QK_ROWS: usize = 2;
/// Score registers in the first pass of [`qk_keys`].
const SPLIT: usize = 4;
/// Rows per `P v` block.
const PV_ROWS: usize = 7;
const _: () =
    assert!(N.is_multiple_of(PV_ROWS) && V * 8 <= REL[0].len() && V * 8 == super::BIAS_ROW);

/// The mask (all-ones lanes) of the first `n` (at most 8) lanes.
///
/// # Safety
/// AVX2 must be available.
#[inline(always)]
unsafe fn lanes(n: usize) -> __m256i {
    // SAFETY: register operations only; AVX2 is enabled by the caller.
    unsafe {
        _mm256_cmpgt_epi32(
            _mm256_set1_epi32(n.min(8) as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        )
    }
}

/// [`super::exp`] on 8 lanes: the same operations in the same order (as
/// the AVX-512 `exp16`).
///
/// # Safety
/// AVX2 must be available.
#[inline(always)]
unsafe fn exp8(x: __m256) -> __m256 {
    // SAFETY: register operations only; AVX2 is enabled by the caller.
    unsafe {
        let cutoff = _mm256_set1_ps(EXP_CUTOFF);
        let cut = _mm256_cmp_ps::<_CMP_LT_OQ>(x, cutoff);
        // `f32::max(x, cutoff)` is `cutoff` when `x` is NaN, as `vmaxps`
        // returns its second operand.
        let x = _mm256_max_ps(x, cutoff);
        let round = _mm256_set1_ps(12_582_912.0);
        let k = _mm256_sub_ps(
            _mm256_add_ps(
                _mm256_mul_ps(x, _mm256_set1_ps(core::f32::consts::LOG2_E)),
                round,
            ),
            round,
        );
        let r = _mm256_sub_ps(
            _mm256_sub_ps(x, _mm256_mul_ps(k, _mm256_set1_ps(0.693_145_75))),
            _mm256_mul_ps(k, _mm256_set1_ps(1.428_606_8e-6)),
        );
        let c = |v: f32| _mm256_set1_ps(v);
        let mut p = _mm256_add_ps(c(1.0 / 120.0), _mm256_mul_ps(r, c(1.0 / 720.0)));
        p = _mm256_add_ps(c(1.0 / 24.0), _mm256_mul_ps(r, p));
        p = _mm256_add_ps(c(1.0 / 6.0), _mm256_mul_ps(r, p));
        p = _mm256_add_ps(c(0.5), _mm256_mul_ps(r, p));
        p = _mm256_add_ps(c(1.0), _mm256_mul_ps(r, p));
        p = _mm256_add_ps(c(1.0), _mm256_mul_ps(r, p));
        // k is an integer in [-44, 0]: the conversion is exact.
        let bits = _mm256_slli_epi32::<23>(_mm256_add_epi32(
            _mm256_cvttps_epi32(k),
            _mm256_set1_epi32(127),
        ));
        let e = _mm256_mul_ps(p, _mm256_castsi256_ps(bits));
        _mm256_andnot_ps(cut, e)
    }
}

/// The 8 x 8 transpose of eight registers (rows to columns).
///
/// # Safety
/// AVX2 must be available.
#[inline(always)]
unsafe fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
    // SAFETY: register operations only; AVX2 is enabled by the caller.
    unsafe {
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        let u0 = _mm256_shuffle_ps::<0b01_00_01_00>(t0, t2);
        let u1 = _mm256_shuffle_ps::<0b11_10_11_10>(t0, t2);
        let u2 = _mm256_shuffle_ps::<0b01_00_01_00>(t1, t3);
        let u3 = _mm256_shuffle_ps::<0b11_10_11_10>(t1, t3);
        let u4 = _mm256_shuffle_ps::<0b01_00_01_00>(t4, t6);
        let u5 = _mm256_shuffle_ps::<0b11_10_11_10>(t4, t6);
        let u6 = _mm256_shuffle_ps::<0b01_00_01_00>(t5, t7);
        let u7 = _mm256_shuffle_ps::<0b11_10_11_10>(t5, t7);
        [
            _mm256_permute2f128_ps::<0x20>(u0, u4),
            _mm256_permute2f128_ps::<0x20>(u1, u5),
            _mm256_permute2f128_ps::<0x20>(u2, u6),
            _mm256_permute2f128_ps::<0x20>(u3, u7),
            _mm256_permute2f128_ps::<0x31>(u0, u4),
            _mm256_permute2f128_ps::<0x31>(u1, u5),
            _mm256_permute2f128_ps::<0x31>(u2, u6),
            _mm256_permute2f128_ps::<0x31>(u3, u7),
        ]
    }
}

/// The keys with their bias, transposed: `kt[d][t] = k[t][d] + bias[d]`
/// (`k` is `49 x hd`, `kt` `hd x 49`): the portable `add_bias` then the
/// copy into `kt`, in one pass (8 x 8 blocks by register transposes, the
/// last token and the columns past a multiple of 8 one by one). Returns
/// false (and does nothing) when a slice is too short.
///
/// # Safety
/// AVX2 must be available.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn transpose_keys(k: &[f32], hd: usize, bias: &[f32], kt: &mut [f32]) -> bool {
    if k.len() < N * hd || kt.len() < N * hd || bias.len() < hd {
        return false;
    }
    let (t8, d8) = (N - N % 8, hd - hd % 8);
    // SAFETY: the lengths were checked above: blocks read rows `t0..t0 + 8
    // <= 49` of `k` at columns `d0..d0 + 8 <= hd` and write rows `d0..d0 + 8`
    // of `kt` at columns `t0..t0 + 8`; AVX2 is enabled.
    unsafe {
        let (kp, ktp) = (k.as_ptr(), kt.as_mut_ptr());
        for d0 in (0..d8).step_by(8) {
            let b = _mm256_loadu_ps(bias.as_ptr().add(d0));
            for t0 in (0..t8).step_by(8) {
                let rows = core::array::from_fn(|i| {
                    _mm256_add_ps(_mm256_loadu_ps(kp.add((t0 + i) * hd + d0)), b)
                });
                for (j, c) in transpose8(rows).into_iter().enumerate() {
                    _mm256_storeu_ps(ktp.add((d0 + j) * N + t0), c);
                }
            }
        }
    }
    for t in t8..N {
        for d in 0..d8 {
            kt[d * N + t] = k[t * hd + d] + bias[d];
        }
    }
    for t in 0..N {
        for d in d8..hd {
            kt[d * N + t] = k[t * hd + d] + bias[d];
        }
    }
    true
}

/// A head's biases for every query row and key, `bias[REL[t][j]]` (the
/// lanes past key 48 `bias[0]`, as the gather reads them), into `rows`: a
/// block's windows then load the row instead of gathering it.
pub(super) fn expand_bias(bias: &[f32; RELATIVE], rows: &mut BiasRows) {
    for (row, rel) in rows.iter_mut().zip(&REL) {
        for (b, &i) in row.iter_mut().zip(rel) {
            *b = bias[i as usize];
        }
    }
}

/// One head's attention over a window: `q` (`49 x hd`, already scaled by
/// `1 / sqrt(hd)`) is replaced by `softmax(q k^T + bias + mask) v`. `kt` is
/// k transposed (`hd x 49`), `v` is `49 x hd`, `bias` the head's 169
/// relative-position biases (or `rows`, their [`expand_bias`]), `p` a
/// `49 x 49` scratch. Returns false (and
/// does nothing) when a slice is too short.
///
/// # Safety
/// AVX2 must be available.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn head(
    q: &mut [f32],
    kt: &[f32],
    v: &[f32],
    hd: usize,
    bias: &[f32],
    rows: Option<&BiasRows>,
    region: &[u8; N],
    masked: bool,
    p: &mut [f32],
) -> bool {
    if hd == 0
        || q.len() < N * hd
        || kt.len() < N * hd
        || v.len() < N * hd
        || bias.len() < RELATIVE
        || p.len() < N * N
    {
        return false;
    }
    // SAFETY: the lengths were checked above; score rows are read and
    // written 49 lanes at stride 49 in `kt` and `p` (the last register of
    // a row masked to key 48), head rows `hd` lanes at stride `hd` in `q`
    // and `v` (masked past `hd`); the gather indices are below 169; AVX2 is
    // enabled.
    unsafe {
        let regions: [__m256i; V] = core::array::from_fn(|j| {
            let mut lanes = [0i32; 8];
            for (l, lane) in lanes.iter_mut().enumerate() {
                if let Some(r) = region.get(8 * j + l) {
                    *lane = i32::from(*r);
                }
            }
            _mm256_loadu_si256(lanes.as_ptr().cast())
        });
        let mut t1 = 0;
        while t1 < N {
            t1 += if N - t1 >= QK_ROWS {
                scores::<QK_ROWS>(q, kt, hd, (bias, rows), region, &regions, masked, p, t1)
            } else {
                scores::<1>(q, kt, hd, (bias, rows), region, &regions, masked, p, t1)
            };
        }
        let mut j = 0;
        while j < hd {
            let cols = (hd - j).min(8);
            let mut t = 0;
            while t < N {
                t += pv::<PV_ROWS>(p, v, q, hd, t, j, cols);
            }
            j += cols;
        }
    }
    true
}

/// Softmax rows `t1..t1 + R` into rows `t1..t1 + R` of `p`; returns `R`.
///
/// # Safety
/// As for [`head`], with its checks done.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn scores<const R: usize>(
    q: &[f32],
    kt: &[f32],
    hd: usize,
    (bias, rows): (&[f32], Option<&BiasRows>),
    region: &[u8; N],
    regions: &[__m256i; V],
    masked: bool,
    p: &mut [f32],
    t1: usize,
) -> usize {
    // SAFETY: see `head`.
    unsafe {
        let last = lanes(N - 8 * (V - 1));
        let mut acc = [[_mm256_setzero_ps(); V]; R];
        let (qp, kp) = (q.as_ptr().add(t1 * hd), kt.as_ptr());
        // Two passes over the head dimension, keys 0..32 then 32..49, so
        // that a pass's accumulators, query broadcasts and key fit the 16
        // registers (all seven registers of two rows would spill one
        // accumulator per step, its chain through the stack).
        qk_keys::<R, 0, SPLIT>(qp, kp, hd, last, &mut acc);
        qk_keys::<R, SPLIT, V>(qp, kp, hd, last, &mut acc);
        let neg_inf = _mm256_set1_ps(f32::NEG_INFINITY);
        for (r, acc) in acc.iter_mut().enumerate() {
            let t = t1 + r;
            let rel = &REL[t];
            let own = _mm256_set1_epi32(i32::from(region[t]));
            let mut max = neg_inf;
            for j in 0..V {
                let b = match rows {
                    Some(rows) => _mm256_loadu_ps(rows[t].as_ptr().add(8 * j)),
                    None => {
                        let idx = _mm256_loadu_si256(rel.as_ptr().add(8 * j).cast());
                        _mm256_i32gather_ps::<4>(bias.as_ptr(), idx)
                    }
                };
                let mut l = _mm256_add_ps(acc[j], b);
                if masked {
                    let same = _mm256_castsi256_ps(_mm256_cmpeq_epi32(own, regions[j]));
                    l = _mm256_blendv_ps(_mm256_add_ps(l, _mm256_set1_ps(MASKED)), l, same);
                }
                acc[j] = l;
                // Lanes past key 48 take no part in the maximum.
                let l = if j + 1 < V {
                    l
                } else {
                    _mm256_blendv_ps(neg_inf, l, _mm256_castsi256_ps(last))
                };
                // `l > max ? l : max`: `f32::max`, which ignores NaN.
                max = _mm256_blendv_ps(max, l, _mm256_cmp_ps::<_CMP_GT_OQ>(l, max));
            }
            let mut m = [0.0f32; 8];
            _mm256_storeu_ps(m.as_mut_ptr(), max);
            let mut top = f32::NEG_INFINITY;
            for x in m {
                top = top.max(x);
            }
            let top = _mm256_set1_ps(top);
            let mut e = [0.0f32; V * 8];
            for j in 0..V {
                let x = exp8(_mm256_sub_ps(acc[j], top));
                _mm256_storeu_ps(e.as_mut_ptr().add(8 * j), x);
                acc[j] = x;
            }
            let inv_sum = 1.0 / sum_by(N, |i| e[i]);
            let row = p.as_mut_ptr().add(t * N);
            for j in 0..V - 1 {
                _mm256_storeu_ps(
                    row.add(8 * j),
                    _mm256_mul_ps(acc[j], _mm256_set1_ps(inv_sum)),
                );
            }
            *row.add(N - 1) = e[N - 1] * inv_sum;
        }
        R
    }
}

/// Score registers `J0..J1` of query rows `r..r + R` (`qp` at row `r`):
/// `acc[r][j] = sum over d of q[r][d] * kt[d][8j..8j + 8]`, in order of `d`
/// (the last register masked to key 48 by `last`).
///
/// # Safety
/// As for [`head`], with its checks done; `qp` valid for `R` rows of `hd`.
#[inline(always)]
unsafe fn qk_keys<const R: usize, const J0: usize, const J1: usize>(
    qp: *const f32,
    kp: *const f32,
    hd: usize,
    last: __m256i,
    acc: &mut [[__m256; V]; R],
) {
    // SAFETY: see `head`.
    unsafe {
        let mut part = [[_mm256_setzero_ps(); V]; R];
        for d in 0..hd {
            let kr = kp.add(d * N);
            let qd: [__m256; R] = core::array::from_fn(|r| _mm256_set1_ps(*qp.add(r * hd + d)));
            for j in J0..J1 {
                let k = if j + 1 < V {
                    _mm256_loadu_ps(kr.add(8 * j))
                } else {
                    _mm256_maskload_ps(kr.add(8 * j), last)
                };
                for r in 0..R {
                    part[r][j] = _mm256_add_ps(part[r][j], _mm256_mul_ps(qd[r], k));
                }
            }
        }
        for r in 0..R {
            acc[r][J0..J1].copy_from_slice(&part[r][J0..J1]);
        }
    }
}

/// Rows `t..t + R`, columns `j..j + cols` (`cols <= 8`) of `P v` into
/// `out`; returns `R`.
///
/// # Safety
/// As for [`head`], with its checks done; `j + cols <= hd`.
#[inline(always)]
unsafe fn pv<const R: usize>(
    p: &[f32],
    v: &[f32],
    out: &mut [f32],
    hd: usize,
    t: usize,
    j: usize,
    cols: usize,
) -> usize {
    // SAFETY: see `head`.
    unsafe {
        let mask = lanes(cols);
        let mut acc = [_mm256_setzero_ps(); R];
        let pp = p.as_ptr().add(t * N);
        for t2 in 0..N {
            let vv = _mm256_maskload_ps(v.as_ptr().add(t2 * hd + j), mask);
            for (r, acc) in acc.iter_mut().enumerate() {
                let pr = _mm256_set1_ps(*pp.add(r * N + t2));
                *acc = _mm256_add_ps(*acc, _mm256_mul_ps(pr, vv));
            }
        }
        let o = out.as_mut_ptr().add(t * hd + j);
        for (r, acc) in acc.iter().enumerate() {
            _mm256_maskstore_ps(o.add(r * hd), mask, *acc);
        }
        R
    }
}

#[cfg(test)]
mod tests {
    use super::super::{pv_block, scores_block, test_values as values, HeadBias};
    use super::*;
    use crate::config::WINDOW;

    /// The portable scores (P transposed) and `P v` of one head.
    #[allow(clippy::too_many_arguments)]
    fn portable(
        q: &[f32],
        kt: &[f32],
        v: &[f32],
        hd: usize,
        bias: &[f32],
        heads: usize,
        h: usize,
        region: &[u8; N],
    ) -> (std::vec::Vec<f32>, std::vec::Vec<f32>) {
        let mut p_ref = std::vec![0.0f32; N * N];
        let mut t1 = 0;
        while t1 < N {
            let hb = HeadBias {
                relative_bias: bias,
                heads,
                h,
                gathered: None,
            };
            t1 += scores_block::<1>(hb, hd, region, q, kt, &mut p_ref, t1);
        }
        let mut out_ref = std::vec![0.0f32; N * hd];
        for t in 0..N {
            let mut j = 0;
            while j < hd {
                j += pv_block::<1, 1>(&p_ref, v, &mut out_ref, t, j, hd);
            }
        }
        (p_ref, out_ref)
    }

    /// The fused bias and key transpose gives the portable `add_bias` and
    /// copy's bits: heads of 1..=70 columns, NaN, infinities and signed
    /// zeros; short slices do nothing.
    #[test]
    fn avx2_key_transpose_matches_the_portable_loops() {
        if !std::is_x86_feature_detected!("avx2") {
            return;
        }
        for (case, hd) in [1usize, 3, 7, 8, 9, 16, 24, 31, 48, 49, 64, 70]
            .into_iter()
            .enumerate()
        {
            let mut k = values(N * hd, case as u32 + 1, 3.0);
            let mut bias = values(hd, case as u32 + 50, 1.0);
            k[0] = f32::NAN;
            k[N * hd - 1] = f32::INFINITY;
            k[(N * hd) / 2] = -0.0;
            k[hd * 3 / 2] = f32::from_bits(0x7fc0_1234);
            bias[hd - 1] = -0.0;
            if hd > 2 {
                bias[1] = f32::NEG_INFINITY;
                bias[2] = 0.0;
                k[2] = -0.0;
            }
            let mut with_bias = k.clone();
            super::super::add_bias_portable(&mut with_bias, &bias);
            let mut kt_ref = std::vec![0.0f32; N * hd];
            for t in 0..N {
                for d in 0..hd {
                    kt_ref[d * N + t] = with_bias[t * hd + d];
                }
            }
            let mut kt = std::vec![1.5f32; N * hd];
            // SAFETY: AVX2 was detected above.
            assert!(unsafe { transpose_keys(&k, hd, &bias, &mut kt) });
            for (i, (a, b)) in kt.iter().zip(&kt_ref).enumerate() {
                assert_eq!(a.to_bits(), b.to_bits(), "hd {hd} kt {i}");
            }
        }
        let k = std::vec![0.0f32; N * 8];
        let mut kt = k.clone();
        // SAFETY: as above.
        unsafe {
            assert!(!transpose_keys(&k[..N * 8 - 1], 8, &[0.0; 8], &mut kt));
            assert!(!transpose_keys(&k, 8, &[0.0; 7], &mut kt));
            assert!(!transpose_keys(&k, 8, &[0.0; 8], &mut kt[..8]));
        }
    }

    /// The AVX2 head gives the portable loops' bits: heads of 1..=70
    /// columns, shifted windows and not, several heads' biases, and NaN,
    /// infinities and signed zeros in the inputs; short slices do nothing.
    #[test]
    fn avx2_head_matches_the_portable_loops() {
        if !std::is_x86_feature_detected!("avx2") {
            return;
        }
        for (case, &hd) in [1usize, 7, 8, 9, 16, 24, 31, 48, 49, 64, 70]
            .iter()
            .enumerate()
        {
            for heads in [1usize, 3] {
                for shifted in [false, true] {
                    for special in [false, true] {
                        let seed = (case * 16 + heads * 4 + 2 * usize::from(shifted)) as u32
                            + u32::from(special);
                        let mut q0 = values(N * hd, seed, 3.0);
                        let mut kt = values(N * hd, seed + 100, 3.0);
                        let v = values(N * hd, seed + 200, 2.0);
                        let bias = values(RELATIVE * heads, seed + 300, 1.0);
                        if special && hd > 2 {
                            q0[5] = f32::NAN;
                            q0[hd + 1] = -0.0;
                            kt[N - 1] = f32::INFINITY;
                            kt[3 * N - 1] = -0.0;
                            kt[2 * N + 7] = f32::from_bits(0x7fc0_1234);
                        }
                        let mut region = [0u8; N];
                        if shifted {
                            for (t, r) in region.iter_mut().enumerate() {
                                *r = u8::from(t % WINDOW >= 4) + 3 * u8::from(t / WINDOW >= 4);
                            }
                        }
                        let h = heads - 1;
                        let (p_ref, out_ref) = portable(&q0, &kt, &v, hd, &bias, heads, h, &region);
                        let head_bias = super::super::x86::head_biases(&bias, heads)[h];
                        let mut expanded = [[0.0f32; 56]; N];
                        expand_bias(&head_bias, &mut expanded);
                        for rows in [None, Some(&expanded)] {
                            let mut q = q0.clone();
                            let mut p = std::vec![0.0f32; N * N];
                            // SAFETY: AVX2 was detected above.
                            let done = unsafe {
                                head(
                                    &mut q, &kt, &v, hd, &head_bias, rows, &region, shifted, &mut p,
                                )
                            };
                            assert!(done);
                            for t1 in 0..N {
                                for t2 in 0..N {
                                    assert_eq!(
                                        p[t1 * N + t2].to_bits(),
                                        p_ref[t2 * N + t1].to_bits(),
                                        "hd {hd} special {special} p[{t1}][{t2}]"
                                    );
                                }
                            }
                            for (i, (a, b)) in q.iter().zip(&out_ref).enumerate() {
                                assert_eq!(a.to_bits(), b.to_bits(), "hd {hd} out {i}");
                            }
                        }
                    }
                }
            }
        }
        let mut q = std::vec![0.0f32; N * 16];
        let (kt, v) = (q.clone(), q.clone());
        let mut p = std::vec![0.0f32; N * N];
        let b = [0.0f32; RELATIVE];
        // SAFETY: as above.
        assert!(!unsafe { head(&mut q, &kt, &v, 16, &b[..10], None, &[0; N], false, &mut p) });
        // SAFETY: as above.
        assert!(!unsafe {
            head(
                &mut q[..N * 16 - 1],
                &kt,
                &v,
                16,
                &b,
                None,
                &[0; N],
                false,
                &mut p,
            )
        });
        // SAFETY: as above.
        assert!(!unsafe { head(&mut q, &kt, &v, 16, &b, None, &[0; N], false, &mut p[..N]) });
    }
}
