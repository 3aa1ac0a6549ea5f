//! Stack high-water measurement: paint the unused stack with a pattern at boot, scan for the
//! deepest overwritten word after the run.

/// The paint pattern.
pub const PAINT: u32 = 0xC0DE_5A5A;

/// Fills the words in `[lo, hi)` with [`PAINT`].
///
/// # Safety
/// `[lo, hi)` must be writable memory owned by nobody else right now: on the images it is the
/// part of the stack region below the current stack pointer (minus a margin), which no live
/// frame uses. Both must be 4-aligned.
pub unsafe fn paint(lo: usize, hi: usize) {
    let mut p = lo;
    while p + 4 <= hi {
        // SAFETY: the caller guarantees [lo, hi) is unused, writable and aligned.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Lowest address in `[lo, hi)` whose word no longer holds [`PAINT`] (`hi` if none): the stack
/// reached down to it.
///
/// # Safety
/// `[lo, hi)` must be readable and 4-aligned (the range given to [`paint`]).
pub unsafe fn lowest_touched(lo: usize, hi: usize) -> usize {
    let mut p = lo;
    while p + 4 <= hi {
        // SAFETY: the caller guarantees [lo, hi) is readable and aligned.
        if unsafe { core::ptr::read_volatile(p as *const u32) } != PAINT {
            return p;
        }
        p += 4;
    }
    hi
}
