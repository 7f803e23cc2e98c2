//! Stack high-water mark by painting: fill the unused stack with a pattern
//! at start-up, and later find the deepest word that no longer holds it.

/// The pattern painted into the unused stack.
const PAINT: u32 = 0xA5A5_A5A5;
/// Bytes below the stack pointer left unpainted (the painter's own frame).
const MARGIN: usize = 256;

extern "C" {
    static __sheap: u8;
    static _stack_start: u8;
}

fn bottom() -> usize {
    // SAFETY: a linker symbol; only its address is taken.
    let b = unsafe { &__sheap as *const u8 as usize };
    (b + 3) & !3
}

fn top() -> usize {
    // SAFETY: a linker symbol; only its address is taken.
    unsafe { &_stack_start as *const u8 as usize }
}

/// Paints the stack between the end of the static data and the current
/// stack pointer less [`MARGIN`].
///
/// # Safety
/// Call once, early, with nothing live below the current stack pointer.
pub unsafe fn paint() {
    let sp = cortex_m::register::msp::read() as usize;
    let mut p = bottom();
    while p + 4 <= sp - MARGIN {
        // SAFETY: `p` is word-aligned and between the end of the static data
        // and the stack pointer: RAM that no Rust object occupies (the
        // caller guarantees nothing lives below the stack pointer).
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// The deepest stack use since [`paint`], in bytes.
pub fn high_water() -> usize {
    let mut p = bottom();
    // SAFETY: reads of RAM between the static data and the stack top, which
    // is always mapped; volatile, since the compiler knows nothing of it.
    while p < top() && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    top() - p
}
