//! Float steps of the forward pass as Cortex-M assembly (hard-float Armv7E-M
//! and Armv8-M Mainline, `cfg(tfgrasp_arm_fpu)`), each the same operations
//! per element and in the same order as the portable code, so the same bits.

/// `x[i] = (x[i] - mean) * inv * gain[i] + bias[i]`, the LayerNorm's last
/// phase over one row (as far as all three slices go): eight elements an
/// iteration as one `VLDM` each of `x`, `gain` and `bias`, 8 `VSUB`, 8
/// `VMUL` and 8 `VMLA.F32` (a rounded multiply, then a rounded add: not
/// fused, so `bias + (t * gain)` as the portable expression) and one `VSTM`;
/// the rest of the row (fewer than 8) as the portable loop. The compiled
/// loop, inlined into the forward pass, reloads its pointers from the stack
/// and took about 17 instructions an element. Not inlined (flash).
#[inline(never)]
pub(super) fn normalize_row(x: &mut [f32], mean: f32, inv: f32, gain: &[f32], bias: &[f32]) {
    let len = x.len().min(gain.len()).min(bias.len());
    let full = len & !7;
    if full > 0 {
        // SAFETY: `full / 8 >= 1` iterations read 8 floats each from `x`,
        // `gain` and `bias` and write 8 to `x`, within the first `len`
        // elements of each. FPU registers s0-s23, s30 and s31 are declared
        // clobbered (d0-d11, d15); no stack use.
        unsafe {
            core::arch::asm!(
                "vmov s30, {mean}",
                "vmov s31, {inv}",
                "2:",
                "vldm {x}, {{s0-s7}}",
                "vldmia {g}!, {{s8-s15}}",
                "vldmia {b}!, {{s16-s23}}",
                "vsub.f32 s0, s0, s30",
                "vsub.f32 s1, s1, s30",
                "vsub.f32 s2, s2, s30",
                "vsub.f32 s3, s3, s30",
                "vsub.f32 s4, s4, s30",
                "vsub.f32 s5, s5, s30",
                "vsub.f32 s6, s6, s30",
                "vsub.f32 s7, s7, s30",
                "vmul.f32 s0, s0, s31",
                "vmul.f32 s1, s1, s31",
                "vmul.f32 s2, s2, s31",
                "vmul.f32 s3, s3, s31",
                "vmul.f32 s4, s4, s31",
                "vmul.f32 s5, s5, s31",
                "vmul.f32 s6, s6, s31",
                "vmul.f32 s7, s7, s31",
                "vmla.f32 s16, s0, s8",
                "vmla.f32 s17, s1, s9",
                "vmla.f32 s18, s2, s10",
                "vmla.f32 s19, s3, s11",
                "vmla.f32 s20, s4, s12",
                "vmla.f32 s21, s5, s13",
                "vmla.f32 s22, s6, s14",
                "vmla.f32 s23, s7, s15",
                "vstmia {x}!, {{s16-s23}}",
                "subs {n}, {n}, #1",
                "bne 2b",
                mean = in(reg) mean.to_bits(),
                inv = in(reg) inv.to_bits(),
                x = inout(reg) x.as_mut_ptr() => _,
                g = inout(reg) gain.as_ptr() => _,
                b = inout(reg) bias.as_ptr() => _,
                n = inout(reg) full / 8 => _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                out("d8") _, out("d9") _, out("d10") _, out("d11") _,
                out("d15") _,
                options(nostack),
            );
        }
    }
    for ((v, g), b) in x[full..len]
        .iter_mut()
        .zip(&gain[full..len])
        .zip(&bias[full..len])
    {
        *v = (*v - mean) * inv * g + b;
    }
}

/// The lane sums' starting values: +0.0, as the portable sums start (one
/// `VLDM` zeroes eight accumulators).
static ZEROS: [f32; 8] = [0.0; 8];

/// Adds the eight lane sums in s0-s7 into s0 in the order of the portable
/// `acc.iter().sum()` (its starting value added to s0 is s0 itself: a lane
/// sum starting at +0.0 is never -0.0).
macro_rules! lane_total {
    () => {
        concat!(
            "vadd.f32 s0, s0, s1\n",
            "vadd.f32 s0, s0, s2\n",
            "vadd.f32 s0, s0, s3\n",
            "vadd.f32 s0, s0, s4\n",
            "vadd.f32 s0, s0, s5\n",
            "vadd.f32 s0, s0, s6\n",
            "vadd.f32 s0, s0, s7\n",
        )
    };
}

/// A row's mean and (biased) variance as the LayerNorms and the folded heads
/// take them, for a row `x` of a whole number of 8-element chunks: `mean =
/// sum(x) / n`, `var = sum((x - mean)^2) / n`, each sum in 8 lanes as the
/// portable `sum_by` (lane `l` adds elements `l`, `l + 8`, ... to +0.0,
/// then the lanes in order). Per 8 elements one `VLDM` and 8 `VADD`, or 8
/// `VSUB` and 8 `VMLA.F32` (a rounded multiply, then a rounded add: not
/// fused, as the portable `acc += d * d`); `VDIV` by `n`. `None` for an
/// empty row or a partial chunk. Not inlined (flash).
#[inline(never)]
pub(super) fn row_stats(x: &[f32], n: f32) -> Option<(f32, f32)> {
    stats(x, n)
}

/// [`row_stats`], inlined (into it and [`head_sums`]).
#[inline(always)]
fn stats(x: &[f32], n: f32) -> Option<(f32, f32)> {
    let c = x.len();
    if c == 0 || !c.is_multiple_of(8) {
        return None;
    }
    let chunks = c / 8;
    let mean: u32;
    // SAFETY: `chunks >= 1` iterations read 8 floats each from `x`, within
    // its `c` elements; one `VLDM` reads the 8 floats of `ZEROS`. FPU
    // registers s0-s15 are declared clobbered (d0-d7); no stack use.
    unsafe {
        core::arch::asm!(
            "vldm {z}, {{s0-s7}}",
            "2:",
            "vldmia {p}!, {{s8-s15}}",
            vadd8!(),
            "subs {k}, {k}, #1",
            "bne 2b",
            lane_total!(),
            "vmov s1, {n}",
            "vdiv.f32 s0, s0, s1",
            "vmov {m}, s0",
            z = in(reg) ZEROS.as_ptr(),
            p = inout(reg) x.as_ptr() => _,
            k = inout(reg) chunks => _,
            n = in(reg) n.to_bits(),
            m = lateout(reg) mean,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            out("d4") _, out("d5") _, out("d6") _, out("d7") _,
            options(nostack, readonly),
        );
    }
    let var: u32;
    // SAFETY: as above; s16 holds the mean (d8 declared clobbered too).
    unsafe {
        core::arch::asm!(
            "vmov s16, {m}",
            "vldm {z}, {{s0-s7}}",
            "2:",
            "vldmia {p}!, {{s8-s15}}",
            "vsub.f32 s8, s8, s16",
            "vsub.f32 s9, s9, s16",
            "vsub.f32 s10, s10, s16",
            "vsub.f32 s11, s11, s16",
            "vsub.f32 s12, s12, s16",
            "vsub.f32 s13, s13, s16",
            "vsub.f32 s14, s14, s16",
            "vsub.f32 s15, s15, s16",
            "vmla.f32 s0, s8, s8",
            "vmla.f32 s1, s9, s9",
            "vmla.f32 s2, s10, s10",
            "vmla.f32 s3, s11, s11",
            "vmla.f32 s4, s12, s12",
            "vmla.f32 s5, s13, s13",
            "vmla.f32 s6, s14, s14",
            "vmla.f32 s7, s15, s15",
            "subs {k}, {k}, #1",
            "bne 2b",
            lane_total!(),
            "vmov s1, {n}",
            "vdiv.f32 s0, s0, s1",
            "vmov {v}, s0",
            z = in(reg) ZEROS.as_ptr(),
            p = inout(reg) x.as_ptr() => _,
            k = inout(reg) chunks => _,
            n = in(reg) n.to_bits(),
            m = in(reg) mean,
            v = lateout(reg) var,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            out("d4") _, out("d5") _, out("d6") _, out("d7") _,
            out("d8") _,
            options(nostack, readonly),
        );
    }
    Some((f32::from_bits(mean), f32::from_bits(var)))
}

/// `dots[j] = x . weights[j]` for the folded heads (`FoldedHeads::dots`),
/// for a row `x` of a whole number of 8-element chunks up to
/// `MAX_EMBED_DIM`: each sum in 8 lanes from +0.0, then the lanes in order,
/// per 8 elements one `VLDM` each of `x` and the weights and 8 `VMLA.F32`.
/// `None` for any other width.
#[inline(always)]
fn head_dots(x: &[f32], weights: &[[f32; crate::config::MAX_EMBED_DIM]; 4]) -> Option<[f32; 4]> {
    let c = x.len();
    if c == 0 || !c.is_multiple_of(8) || c > crate::config::MAX_EMBED_DIM {
        return None;
    }
    let chunks = c / 8;
    let mut dots = [0.0f32; 4];
    for (d, w) in dots.iter_mut().zip(weights) {
        let total: u32;
        // SAFETY: `chunks >= 1` iterations read 8 floats each from `x` and
        // from `w`, within their first `c <= MAX_EMBED_DIM` elements; one
        // `VLDM` reads `ZEROS`. FPU registers s0-s23 are declared clobbered
        // (d0-d11); no stack use.
        unsafe {
            core::arch::asm!(
                "vldm {z}, {{s0-s7}}",
                "2:",
                "vldmia {p}!, {{s8-s15}}",
                "vldmia {q}!, {{s16-s23}}",
                "vmla.f32 s0, s8, s16",
                "vmla.f32 s1, s9, s17",
                "vmla.f32 s2, s10, s18",
                "vmla.f32 s3, s11, s19",
                "vmla.f32 s4, s12, s20",
                "vmla.f32 s5, s13, s21",
                "vmla.f32 s6, s14, s22",
                "vmla.f32 s7, s15, s23",
                "subs {k}, {k}, #1",
                "bne 2b",
                lane_total!(),
                "vmov {t}, s0",
                z = in(reg) ZEROS.as_ptr(),
                p = inout(reg) x.as_ptr() => _,
                q = inout(reg) w.as_ptr() => _,
                k = inout(reg) chunks => _,
                t = lateout(reg) total,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                out("d8") _, out("d9") _, out("d10") _, out("d11") _,
                options(nostack, readonly),
            );
        }
        *d = f32::from_bits(total);
    }
    Some(dots)
}

/// [`row_stats`] and [`head_dots`] of one pixel's row of the folded heads:
/// `(mean, var, dots)`, `None` where either is. Not inlined (flash).
#[inline(never)]
pub(super) fn head_sums(
    x: &[f32],
    weights: &[[f32; crate::config::MAX_EMBED_DIM]; 4],
    n: f32,
) -> Option<(f32, f32, [f32; 4])> {
    let dots = head_dots(x, weights)?;
    let (mean, var) = stats(x, n)?;
    Some((mean, var, dots))
}

/// One query row of the softmax's bias, mask and maximum
/// (`super::bias_mask_max_by`, whose `row` it is; the operations of
/// `super::bias_mask_max_row` on each logit, in order): per 7 keys (a row
/// of the window) one `VLDM` of the logits and one `VLDMDB` of their 7
/// biases (key `j2` takes the bias below key `j2 - 1`'s, so the registers
/// hold them in reverse), 7 `VADD`; where the window's tokens lie in more
/// than one shift region, per key a byte load and compare of its region
/// and a conditional `VADD` of the mask; 7 `VMAXNM` (`f32::max`, as the
/// compiler emits it for FPv5) and one `VSTM`. The compiled loop took about
/// 25 instructions a key. Not inlined (flash).
#[cfg(tfgrasp_arm_fpv5)]
#[inline(never)]
pub(super) fn bias_mask_max_row(
    logits: &mut [f32; super::WINDOW_TOKENS],
    bias: &[f32; super::RELATIVE],
    top: usize,
    region: &[u8; super::WINDOW_TOKENS],
    own: u8,
    uniform: bool,
    max: f32,
) -> f32 {
    const SPAN: usize = 2 * super::WINDOW - 1;
    if !(SPAN * (super::WINDOW - 1) + super::WINDOW..=super::RELATIVE).contains(&top) {
        return super::bias_mask_max_row(logits, bias, top, region, own, uniform, max);
    }
    // Key j (0..7) of a window row: its region's byte compared with the
    // query's, the mask added to logit s$j where they differ.
    macro_rules! mask {
        ($s:literal) => {
            concat!(
                "ldrb {t}, [{g}], #1\n",
                "cmp {t}, {own}\n",
                "it ne\n",
                "vaddne.f32 ",
                $s,
                ", ",
                $s,
                ", s7\n",
            )
        };
    }
    macro_rules! rows {
        ([$($mask:expr),*] $($operands:tt)*) => {{
            let m: u32;
            // SAFETY: 7 iterations read and write 7 floats of `logits` each
            // (49 in all) and read 7 biases each, descending from index
            // `top - 1` by 13 a row: the lowest is `top - 85 >= 0` and the
            // highest `top - 1 < 169` (checked above); the masked rows read
            // the 49 bytes of `region`. FPU registers s0-s15 are declared
            // clobbered (d0-d7); no stack use.
            unsafe {
                core::arch::asm!(
                    "vmov s15, {m}",
                    "vmov s7, {masked}",
                    "2:",
                    "vldm {l}, {{s0-s6}}",
                    "vldmdb {b}!, {{s8-s14}}",
                    "vadd.f32 s0, s0, s14",
                    "vadd.f32 s1, s1, s13",
                    "vadd.f32 s2, s2, s12",
                    "vadd.f32 s3, s3, s11",
                    "vadd.f32 s4, s4, s10",
                    "vadd.f32 s5, s5, s9",
                    "vadd.f32 s6, s6, s8",
                    $($mask,)*
                    "vmaxnm.f32 s15, s15, s0",
                    "vmaxnm.f32 s15, s15, s1",
                    "vmaxnm.f32 s15, s15, s2",
                    "vmaxnm.f32 s15, s15, s3",
                    "vmaxnm.f32 s15, s15, s4",
                    "vmaxnm.f32 s15, s15, s5",
                    "vmaxnm.f32 s15, s15, s6",
                    "vstmia {l}!, {{s0-s6}}",
                    "sub {b}, {b}, #24",
                    "subs {n}, {n}, #1",
                    "bne 2b",
                    "vmov {m}, s15",
                    m = inout(reg) max.to_bits() => m,
                    masked = in(reg) super::MASKED.to_bits(),
                    l = inout(reg) logits.as_mut_ptr() => _,
                    b = inout(reg) bias.as_ptr().add(top) => _,
                    n = inout(reg) super::WINDOW => _,
                    $($operands)*
                    out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                    out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                    options(nostack),
                );
            }
            f32::from_bits(m)
        }};
    }
    if uniform {
        rows!([])
    } else {
        rows!(
            [mask!("s0"), mask!("s1"), mask!("s2"), mask!("s3"), mask!("s4"), mask!("s5"), mask!("s6")]
            g = inout(reg) region.as_ptr() => _,
            own = in(reg) u32::from(own),
            t = out(reg) _,
        )
    }
}

/// `x + b` for each element `x` of the `bias.len()`-wide rows of `rows` and
/// `b` of `bias` (a product's bias; with `$relu`, then `f32::max` with 0 as
/// one `VMAXNM`, the MLP's hidden layer). Where the width is a multiple of 8,
/// all rows run as assembly: per 8 elements one `VLDM` each of the row and
/// the bias, 8 `VADD` (8 `VMAXNM`) and one `VSTM`, the bias pointer reset
/// per row; otherwise the portable loop. The compiled loops (inlined into
/// the forward pass) took 20.4 M instructions a frame more (embed 24 int8).
macro_rules! bias_rows {
    ($rows:expr, $bias:expr, $portable:expr $(, $relu:literal)?) => {{
        let (rows, bias): (&mut [f32], &[f32]) = ($rows, $bias);
        let width = bias.len();
        let count = rows.len().checked_div(width).unwrap_or(0);
        if width.is_multiple_of(8) && count > 0 {
            // SAFETY: `count >= 1` rows of `width / 8 >= 1` iterations read
            // and write 8 floats of `rows` each (`count * width <=
            // rows.len()` elements from its start) and read 8 of `bias`
            // (its `width` elements from the start, per row). FPU registers
            // s0-s16 are declared clobbered (d0-d8); no stack use.
            unsafe {
                core::arch::asm!(
                    "vmov s16, {zero}",
                    "1:",
                    "mov {b}, {b0}",
                    "mov {n}, {q}",
                    "2:",
                    "vldm {x}, {{s0-s7}}",
                    "vldmia {b}!, {{s8-s15}}",
                    vadd8!(),
                    $($relu,)?
                    "vstmia {x}!, {{s0-s7}}",
                    "subs {n}, {n}, #1",
                    "bne 2b",
                    "subs {r}, {r}, #1",
                    "bne 1b",
                    zero = in(reg) 0u32,
                    b0 = in(reg) bias.as_ptr(),
                    q = in(reg) width / 8,
                    x = inout(reg) rows.as_mut_ptr() => _,
                    r = inout(reg) count => _,
                    b = out(reg) _,
                    n = out(reg) _,
                    out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                    out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                    out("d8") _,
                    options(nostack),
                );
            }
        } else {
            $portable(rows, bias);
        }
    }};
}

/// `rows[i] += bias[i % width]` row by row, as [`bias_rows`] describes. Not
/// inlined (flash).
#[inline(never)]
pub(super) fn add_bias(rows: &mut [f32], bias: &[f32]) {
    bias_rows!(rows, bias, super::add_bias_portable)
}

/// `rows[i] = (rows[i] + bias[i % width]).max(0.0)` row by row, as
/// [`bias_rows`] describes. Not inlined (flash).
#[cfg(tfgrasp_arm_fpv5)]
#[inline(never)]
pub(super) fn add_bias_relu(rows: &mut [f32], bias: &[f32]) {
    bias_rows!(
        rows,
        bias,
        super::add_bias_relu_portable,
        "vmaxnm.f32 s0, s0, s16\nvmaxnm.f32 s1, s1, s16\nvmaxnm.f32 s2, s2, s16\nvmaxnm.f32 s3, s3, s16\nvmaxnm.f32 s4, s4, s16\nvmaxnm.f32 s5, s5, s16\nvmaxnm.f32 s6, s6, s16\nvmaxnm.f32 s7, s7, s16"
    )
}

/// `kt[d * 49 + t] = k[t * hd + d] + bias[d]` for the 49 keys `t` and the
/// `hd` dimensions `d`: a head's keys with their bias (the portable
/// `add_bias`, `k + bias`), transposed. Per 8 dimensions of a key one `VLDM`,
/// 8 `VADD` and 8 `VSTR` down the 8 rows of `kt` (immediate offsets from two
/// pointers, 196 bytes a row), where the compiled bias row and strided walk
/// took about 6 instructions an element. Returns false (and writes nothing)
/// unless `hd` is a multiple of 8 and the slices hold 49 keys. Not inlined
/// (flash).
#[inline(never)]
pub(super) fn transpose_keys(k: &[f32], hd: usize, bias: &[f32], kt: &mut [f32]) -> bool {
    const N: usize = super::WINDOW_TOKENS;
    const _: () = assert!(N * 4 == 196);
    if hd == 0 || !hd.is_multiple_of(8) || k.len() < N * hd || kt.len() < N * hd || bias.len() < hd
    {
        return false;
    }
    for d0 in (0..hd).step_by(8) {
        // SAFETY: 49 iterations read k[t * hd + d0..][..8] (t < 49, d0 + 8 <=
        // hd: inside `k`) and write kt[(d0 + j) * 49 + t] for j < 8 (inside
        // `kt`, whose rows d0 + 6 and d0 + 7 the second pointer starts at);
        // bias[d0..d0 + 8] is inside `bias` (checked above). FPU registers
        // s0-s15 are declared clobbered (d0-d7); no stack use.
        unsafe {
            let rows = kt.as_mut_ptr().add(d0 * N);
            core::arch::asm!(
                "vldm {b}, {{s8-s15}}",
                "2:",
                "vldm {k}, {{s0-s7}}",
                "add {k}, {k}, {step}",
                vadd8!(),
                "vstr s0, [{p}]",
                "vstr s1, [{p}, #196]",
                "vstr s2, [{p}, #392]",
                "vstr s3, [{p}, #588]",
                "vstr s4, [{p}, #784]",
                "vstr s5, [{p}, #980]",
                "vstr s6, [{p2}]",
                "vstr s7, [{p2}, #196]",
                "add {p}, {p}, #4",
                "add {p2}, {p2}, #4",
                "subs {n}, {n}, #1",
                "bne 2b",
                b = in(reg) bias.as_ptr().add(d0),
                k = inout(reg) k.as_ptr().add(d0) => _,
                step = in(reg) 4 * hd,
                p = inout(reg) rows => _,
                p2 = inout(reg) rows.add(6 * N) => _,
                n = inout(reg) N => _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                options(nostack),
            );
        }
    }
    true
}

/// `out[t2 * 49 + r] = p[r][t2] * inv_sum[r]` for the 3 rows `r` of a
/// softmax block and the 49 keys `t2`: P written transposed (a column of 3
/// consecutive floats per key), at most 49 * 48 + 3 elements of `out` from
/// its start. Per 7 keys one 7-float `VLDM` of each row, then per key 3
/// `VMUL` into consecutive registers, one 3-float `VSTM` and the step to the
/// next column (the compiled loops took 5.9 M instructions a frame more,
/// embed 24 int8).
/// Returns false (and writes nothing) where `out` is shorter. Not inlined
/// (flash).
#[inline(never)]
pub(super) fn write_p3(
    p: &[[f32; super::WINDOW_TOKENS]; 3],
    inv_sum: &[f32; 3],
    out: &mut [f32],
) -> bool {
    const N: usize = super::WINDOW_TOKENS;
    const _: () = assert!(N == 7 * super::WINDOW && N * 4 == 196);
    if out.len() < (N - 1) * N + 3 {
        return false;
    }
    // Key j (0..7) of a group of 7: rows 0, 1, 2 in s$j, s(7 + j),
    // s(14 + j), their products into s21..s23, stored at the column.
    macro_rules! key {
        ($a:literal, $b:literal, $c:literal) => {
            concat!(
                "vmul.f32 s21, ",
                $a,
                ", s28\n",
                "vmul.f32 s22, ",
                $b,
                ", s29\n",
                "vmul.f32 s23, ",
                $c,
                ", s30\n",
                "vstm {o}, {{s21-s23}}\n",
                "add {o}, {o}, #196\n",
            )
        };
    }
    // SAFETY: 7 iterations read 7 floats of each row of `p` (49 each) and
    // write 3 floats at 7 columns 49 floats apart, the last at 48 * 49,
    // within `out` (checked above); `inv_sum` is 3 floats. FPU registers
    // s0-s23 and s28-s30 are declared clobbered (d0-d11, d14, d15); no
    // stack use.
    unsafe {
        core::arch::asm!(
            "vldm {inv}, {{s28-s30}}",
            "2:",
            "vldmia {a0}!, {{s0-s6}}",
            "vldmia {a1}!, {{s7-s13}}",
            "vldmia {a2}!, {{s14-s20}}",
            key!("s0", "s7", "s14"),
            key!("s1", "s8", "s15"),
            key!("s2", "s9", "s16"),
            key!("s3", "s10", "s17"),
            key!("s4", "s11", "s18"),
            key!("s5", "s12", "s19"),
            key!("s6", "s13", "s20"),
            "subs {n}, {n}, #1",
            "bne 2b",
            inv = in(reg) inv_sum.as_ptr(),
            a0 = inout(reg) p[0].as_ptr() => _,
            a1 = inout(reg) p[1].as_ptr() => _,
            a2 = inout(reg) p[2].as_ptr() => _,
            o = inout(reg) out.as_mut_ptr() => _,
            n = inout(reg) super::WINDOW => _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            out("d4") _, out("d5") _, out("d6") _, out("d7") _,
            out("d8") _, out("d9") _, out("d10") _, out("d11") _,
            out("d14") _, out("d15") _,
            options(nostack),
        );
    }
    true
}

/// `row[i] = exp(row[i] - max)` ([`super::exp`]) over a softmax row whose
/// largest element is `max`, as assembly: per 7 elements one `VLDM` and one
/// `VSTM`, and per element [`super::exp`]'s operations in its order (`VSUB`
/// of the maximum, the cut-off compared with `VCMP`/`VMRS`, `VMAXNM` with the
/// cut-off, `VMLA.F32`/`VMLS.F32`, a rounded multiply then a rounded add or
/// subtract, for `k`, `r` and the polynomial's six steps (each from a copy
/// of its constant), `VMUL` by `2^k` and `VSELGT` of 0 where cut), except
/// that `2^k` takes its exponent from the bits of `x log2 e + 1.5 * 2^23`
/// with one `ADD` instead of converting `k`: the same bits for every element
/// at most `max` or NaN (`super::exp_row_model`, tested on the host against
/// `exp`). 26 instructions an element, where the compiled loop took about
/// 32. Not inlined (flash).
#[cfg(all(tfgrasp_arm_fpv5, not(feature = "micromath-exp")))]
#[inline(never)]
pub(super) fn exp_row(row: &mut [f32; super::WINDOW_TOKENS], max: f32) {
    const _: () = assert!(super::WINDOW_TOKENS == 7 * super::WINDOW && super::WINDOW == 7);
    let [c6, c5, c4, c3] = super::EXP_TAYLOR;
    // s17..s26 in this order.
    let constants: [f32; 10] = [
        super::EXP_CUTOFF,
        core::f32::consts::LOG2_E,
        super::EXP_ROUND,
        super::EXP_LN2_HI,
        super::EXP_LN2_LO,
        c6,
        c5,
        c4,
        c3,
        0.0,
    ];
    // One element in $x (s8..s14): x - max, the cut-off's flags, then exp
    // with t in s1, k in s2 and the polynomial in s0 and s3.
    macro_rules! element {
        ($x:literal) => {
            concat!(
                "vsub.f32 ",
                $x,
                ", ",
                $x,
                ", s16\n",
                "vcmp.f32 s17, ",
                $x,
                "\n",
                "vmrs APSR_nzcv, fpscr\n",
                "vmaxnm.f32 ",
                $x,
                ", ",
                $x,
                ", s17\n",
                "vmov.f32 s1, s19\n",
                "vmla.f32 s1, ",
                $x,
                ", s18\n",
                "vsub.f32 s2, s1, s19\n",
                "vmls.f32 ",
                $x,
                ", s2, s20\n",
                "vmls.f32 ",
                $x,
                ", s2, s21\n",
                "vmov.f32 s3, s23\n",
                "vmla.f32 s3, ",
                $x,
                ", s22\n",
                "vmov.f32 s0, s24\n",
                "vmla.f32 s0, ",
                $x,
                ", s3\n",
                "vmov.f32 s3, s25\n",
                "vmla.f32 s3, ",
                $x,
                ", s0\n",
                "vmov.f32 s0, #0.5\n",
                "vmla.f32 s0, ",
                $x,
                ", s3\n",
                "vmov.f32 s3, #1.0\n",
                "vmla.f32 s3, ",
                $x,
                ", s0\n",
                "vmov.f32 s0, #1.0\n",
                "vmla.f32 s0, ",
                $x,
                ", s3\n",
                "vmov {t}, s1\n",
                "add {t}, {one}, {t}, lsl #23\n",
                "vmov s1, {t}\n",
                "vmul.f32 s0, s0, s1\n",
                "vselgt.f32 ",
                $x,
                ", s26, s0\n",
            )
        };
    }
    // SAFETY: 7 iterations read and write 7 floats of `row` (49) each;
    // `constants` is 10 floats. FPU registers s0-s3, s8-s14 and s16-s26 are
    // declared clobbered (d0, d1, d4-d13); the flags are declared changed
    // (no `preserves_flags`); no stack use.
    unsafe {
        core::arch::asm!(
            "vmov s16, {max}",
            "vldm {c}, {{s17-s26}}",
            "2:",
            "vldm {p}, {{s8-s14}}",
            element!("s8"),
            element!("s9"),
            element!("s10"),
            element!("s11"),
            element!("s12"),
            element!("s13"),
            element!("s14"),
            "vstmia {p}!, {{s8-s14}}",
            "subs {n}, {n}, #1",
            "bne 2b",
            max = in(reg) max.to_bits(),
            c = in(reg) constants.as_ptr(),
            one = in(reg) 127u32 << 23,
            p = inout(reg) row.as_mut_ptr() => _,
            n = inout(reg) super::WINDOW => _,
            t = out(reg) _,
            out("d0") _, out("d1") _, out("d4") _, out("d5") _,
            out("d6") _, out("d7") _, out("d8") _, out("d9") _,
            out("d10") _, out("d11") _, out("d12") _, out("d13") _,
            options(nostack),
        );
    }
}
