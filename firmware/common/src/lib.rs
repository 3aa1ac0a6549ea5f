//! Target-independent part of the firmware images.
//!
//! - [`data`]: the little-endian data files written by `fw-gen` on the host and embedded in
//!   the images with `include_bytes!` (random dot-product vectors with their portable results;
//!   recorded agent inputs with golden outputs).
//! - [`dotcheck`]: checks `runtime::arch::dot_i8` (the DSP kernel on Armv7E-M) against the
//!   host's portable results, and measures instructions per MAC of a 64x64 int8 layer.
//! - [`Counter`], [`mark`]: the per-target instruction counter and the marker function a
//!   QEMU TCG plugin can watch for exact counts.
//! - [`Report`]: the single JSON line an image prints.
//! - [`image`]: the stages, verdict and report every image runs between its target-specific
//!   start and exit, and the stack probes.
#![no_std]
#![deny(missing_docs)]

pub mod data;
pub mod dotcheck;
pub mod episode;
pub mod image;
pub mod report;
pub mod stack;

pub use report::Report;

/// An instruction counter of the platform: `read()` returns a free-running count and
/// `instructions(delta)` converts a difference of two reads to instructions.
pub trait Counter {
    /// Current raw count (monotonic, wrapping handled by [`Counter::elapsed`]).
    fn read(&self) -> u64;
    /// Raw counts between two reads `start` and `end` (handles the counter's wrap-around).
    fn elapsed(&self, start: u64, end: u64) -> u64 {
        end.wrapping_sub(start)
    }
    /// Instructions represented by `raw` counts.
    fn instructions(&self, raw: u64) -> u64;
    /// Name of the method, printed in the report (e.g. `"mcycle-icount"`).
    fn method(&self) -> &'static str;
}

/// Marker the exact-count QEMU plugin (`firmware/plugin/icount.c`) watches: every execution
/// of this function's first instruction prints the running instruction count and `id` is
/// irrelevant to it. Costs a handful of instructions; calls are paired so it cancels out.
#[inline(never)]
#[no_mangle]
pub extern "C" fn cop_mark(id: u32) -> u32 {
    core::hint::black_box(id)
}

/// Calls [`cop_mark`].
#[inline(always)]
pub fn mark(id: u32) {
    core::hint::black_box(cop_mark(id));
}

/// Measures code regions with a [`Counter`] and brackets each with a pair of [`mark`] calls
/// (for the exact-count plugin). The constant cost of the bracket itself (two marks, two
/// counter reads) is measured once on an empty region and subtracted.
pub struct Meter<'c, C: Counter> {
    counter: &'c C,
    overhead: u64,
}

impl<'c, C: Counter> Meter<'c, C> {
    /// Calibrates on an empty region: the first mark pair of every run.
    pub fn new(counter: &'c C) -> Self {
        let mut m = Self {
            counter,
            overhead: 0,
        };
        let ((), empty) = m.measure(|| ());
        m.overhead = empty;
        m
    }

    /// The counter's method name.
    pub fn method(&self) -> &'static str {
        self.counter.method()
    }

    /// Runs `f` between two marks and returns its result and its instructions (counter
    /// resolution; the calibration overhead removed, saturating at 0).
    #[inline(never)]
    pub fn measure<R>(&self, f: impl FnOnce() -> R) -> (R, u64) {
        mark(0);
        let t0 = self.counter.read();
        let r = f();
        let t1 = self.counter.read();
        mark(1);
        let raw = self.counter.instructions(self.counter.elapsed(t0, t1));
        (r, raw.saturating_sub(self.overhead))
    }
}
