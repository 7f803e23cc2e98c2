//! Sets `cfg(tfgrasp_arm_dsp)` where the Arm DSP extension (`SMLAD`,
//! `SXTB16`) is certain: every Armv7E-M target (`thumbv7em-*`: Cortex-M4, M7),
//! and Armv8-M Mainline built for a core that always has it (Cortex-M55, M85)
//! or with `+dsp`; and `cfg(tfgrasp_arm_fpu)` on the hard-float ABI of those
//! architectures (`*-eabihf`: an FPU with s0-s31 and `VMLA.F32`); and
//! `cfg(tfgrasp_arm_fpv5)` where that FPU is certainly FPv5 (`VMAXNM`):
//! Armv8-M Mainline, and Armv7E-M built for the Cortex-M7. Arm target
//! features are not visible to `cfg(target_feature)` on stable Rust, hence
//! this script.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(tfgrasp_arm_dsp)");
    println!("cargo::rustc-check-cfg=cfg(tfgrasp_arm_fpu)");
    println!("cargo::rustc-check-cfg=cfg(tfgrasp_arm_fpv5)");
    println!("cargo::rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    let flags = std::env::var("CARGO_ENCODED_RUSTFLAGS").unwrap_or_default();
    let v8m_dsp = target.starts_with("thumbv8m.main")
        && ["cortex-m55", "cortex-m85", "+dsp"]
            .iter()
            .any(|f| flags.contains(f));
    if target.starts_with("thumbv7em") || v8m_dsp {
        println!("cargo::rustc-cfg=tfgrasp_arm_dsp");
    }
    // A hard-float ABI means a single-precision FPU with s0-s31 and VMLA.F32.
    let fpu_isa = target.starts_with("thumbv7em") || target.starts_with("thumbv8m.main");
    if fpu_isa && target.ends_with("eabihf") {
        println!("cargo::rustc-cfg=tfgrasp_arm_fpu");
        if target.starts_with("thumbv8m.main") || flags.contains("cortex-m7") {
            println!("cargo::rustc-cfg=tfgrasp_arm_fpv5");
        }
    }
}
