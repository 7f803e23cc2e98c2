//! Instruction counting with SysTick under QEMU's `-icount shift=0`.
//!
//! With `-icount shift=0` QEMU advances virtual time by 1 ns per guest
//! instruction, and SysTick on the core clock ticks at the board's clock
//! (25 MHz on the MPS2/MPS3 images): one tick per 40 instructions. A frame is
//! many 2^24-tick SysTick periods, so the exception handler counts wraps.
//! [`calibrate`] measures the ticks of a loop of known length, so that the
//! host turns ticks into instructions without assuming the clock.

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::{SCB, SYST};
#[cfg(not(feature = "profile"))]
use cortex_m_rt::exception;

/// SysTick reload value: the full 24-bit range, or with the `profile`
/// feature a period of 10,000 ticks (400,000 instructions), each wrap taking
/// a sample of the interrupted program counter.
const RELOAD: u32 = if cfg!(feature = "profile") {
    9_999
} else {
    0x00FF_FFFF
};
/// Iterations of the calibration loop.
const CALIBRATION_LOOPS: u32 = 1_000_000;
/// Instructions the calibration loop executes (`subs` and `bne` per iteration).
pub const CALIBRATION_INSTRUCTIONS: u64 = 2 * CALIBRATION_LOOPS as u64;

static WRAPS: AtomicU32 = AtomicU32::new(0);

#[cfg(not(feature = "profile"))]
#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// Program-counter samples, one per SysTick wrap (`profile` feature).
#[cfg(feature = "profile")]
pub mod profile {
    use core::sync::atomic::{AtomicU32, Ordering};

    /// Most samples kept.
    pub const CAPACITY: usize = 16_384;

    static SAMPLES: [AtomicU32; CAPACITY] = [const { AtomicU32::new(0) }; CAPACITY];

    // SysTick, in place of cortex-m-rt's handler: the interrupted PC is word 6
    // of the exception frame on the main stack (the only stack this program
    // uses); `sample` returns straight to the interrupted code.
    core::arch::global_asm!(
        ".global SysTick",
        ".type SysTick,%function",
        ".thumb_func",
        "SysTick:",
        "mrs r0, msp",
        "ldr r0, [r0, #24]",
        "b {sample}",
        sample = sym sample,
    );

    extern "C" fn sample(pc: u32) {
        let n = super::WRAPS.fetch_add(1, Ordering::Relaxed) as usize;
        if let Some(slot) = SAMPLES.get(n) {
            slot.store(pc, Ordering::Relaxed);
        }
    }

    /// The samples taken so far.
    pub fn samples() -> impl Iterator<Item = u32> {
        let n = (super::WRAPS.load(Ordering::Relaxed) as usize).min(CAPACITY);
        SAMPLES[..n].iter().map(|s| s.load(Ordering::Relaxed))
    }
}

/// Starts SysTick on the core clock, interrupting at every wrap.
pub fn start() {
    // SAFETY: called once at start-up, before anything else uses SysTick;
    // `steal` is the only handle to the peripheral in this program.
    let mut syst = unsafe { cortex_m::Peripherals::steal() }.SYST;
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
    // Until the first tick the counter reads 0, which `ticks` would take for
    // a full period.
    while SYST::get_current() == 0 {}
}

/// Ticks since [`start`].
pub fn ticks() -> u64 {
    cortex_m::interrupt::free(|_| {
        let current = SYST::get_current();
        let mut wraps = WRAPS.load(Ordering::Relaxed);
        // A wrap whose exception is still pending (interrupts are off here):
        // the counter has restarted near the reload value.
        if SCB::is_pendst_pending() && current > RELOAD / 2 {
            wraps += 1;
        }
        u64::from(wraps) * (u64::from(RELOAD) + 1) + u64::from(RELOAD - current)
    })
}

/// Ticks of a loop of [`CALIBRATION_INSTRUCTIONS`] instructions.
pub fn calibrate() -> u64 {
    let t = ticks();
    let mut n = CALIBRATION_LOOPS;
    // SAFETY: a register-only countdown loop; touches no memory or stack.
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {n}, {n}, #1",
            "bne 2b",
            n = inout(reg) n,
            options(nomem, nostack),
        );
    }
    let _ = n;
    ticks() - t
}
