//! RISC-V image (`riscv32imac-unknown-none-elf`, QEMU `qemu-system-riscv32 -machine virt
//! -bios none`).
//!
//! Same stages as the Cortex-M4 image (see `fw_common`), counting with `mcycle`: under
//! `-icount shift=0` QEMU advances it by exactly one per executed instruction, so the image
//! measures itself exactly.
#![no_std]
#![no_main]

use core::fmt::Write;

use fw_common::{Counter, Report};

static DOT_BIN: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/dot.bin"));
static BENCH_BIN: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/bench.bin"));

/// `mcycle`: executed instructions under `-icount shift=0`.
struct McycleCounter;

impl Counter for McycleCounter {
    fn read(&self) -> u64 {
        riscv::register::mcycle::read64()
    }
    fn instructions(&self, raw: u64) -> u64 {
        raw
    }
    fn method(&self) -> &'static str {
        "mcycle-icount"
    }
}

extern "C" {
    /// Top of the stack (riscv-rt).
    static _stack_start: u32;
    /// End of the heap region (riscv-rt; zero-sized heap here): the stack's lowest address.
    static __eheap: u32;
}

fn stack_bounds() -> (usize, usize) {
    // Only the addresses of the linker symbols are taken, never their contents.
    (
        (core::ptr::addr_of!(__eheap) as usize + 3) & !3,
        core::ptr::addr_of!(_stack_start) as usize,
    )
}

fn sp() -> usize {
    let sp: usize;
    // SAFETY: reads the stack pointer register; no memory access.
    unsafe { core::arch::asm!("mv {}, sp", out(reg) sp, options(nomem, nostack, preserves_flags)) };
    sp
}

#[inline(never)]
fn paint_stack() -> (usize, usize) {
    let (lo, top) = stack_bounds();
    let hi = (sp() - 64) & !3;
    // SAFETY: [lo, hi) lies below every live frame (64 bytes under this function's stack
    // pointer) and above the statics, so nothing uses it yet.
    unsafe { fw_common::stack::paint(lo, hi) };
    (lo, top)
}

struct Semihost;

impl Write for Semihost {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        semihosting::print!("{s}");
        Ok(())
    }
}

fn exit(ok: bool) -> ! {
    semihosting::process::exit(if ok { 0 } else { 1 })
}

#[riscv_rt::entry]
fn main() -> ! {
    let (stack_lo, stack_top) = paint_stack();
    let counter = McycleCounter;
    let meter = fw_common::Meter::new(&counter);

    let dot = fw_common::dotcheck::check(DOT_BIN);
    let bench = fw_common::dotcheck::bench(&meter, fw_common::data::as_i8(BENCH_BIN));
    let (fast, portable) = bench.unwrap_or((0, 0));
    let macs = (fw_common::dotcheck::BENCH_DIM * fw_common::dotcheck::BENCH_DIM) as u64;

    // SAFETY: the painted range, read after the run.
    let touched = unsafe { fw_common::stack::lowest_touched(stack_lo, stack_top) };
    let ok =
        dot.well_formed && dot.cases > 0 && dot.mismatches == 0 && dot.portable_mismatches == 0;

    let mut out = Semihost;
    let written = (|| -> Result<(), core::fmt::Error> {
        let mut r = Report::new(&mut out, "firmware")?;
        r.str("target", "riscv32imac-unknown-none-elf")?
            .str("machine", "virt")?
            .str("counter", meter.method())?
            .str("regions", "bench64,bench64_portable")?
            .bool("dsp_kernels", runtime::arch::DSP_KERNELS)?
            .int("dot_cases", dot.cases)?
            .int("dot_mismatches", dot.mismatches)?
            .int("dot_portable_mismatches", dot.portable_mismatches)?
            .int("bench64_instr", fast as i64)?
            .ratio("bench64_instr_per_mac", fast, macs)?
            .int("bench64_portable_instr", portable as i64)?
            .ratio("bench64_portable_instr_per_mac", portable, macs)?
            .int("stack_peak_bytes", (stack_top - touched) as i64)?
            .bool("ok", ok)?;
        r.finish()
    })();
    exit(ok && written.is_ok())
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    semihosting::eprintln!("panic: {info}");
    exit(false)
}
