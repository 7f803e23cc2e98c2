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
