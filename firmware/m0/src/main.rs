//! Cortex-M0 image (`thumbv6m-none-eabi`, QEMU `-machine microbit`: an nRF51822, 16 KB RAM).
//!
//! Checks the portable dot kernel (no DSP instructions on an M0) against host results,
//! benchmarks it, runs the COP agent over
//! recorded inputs against golden outputs, prints one JSON line over semihosting and exits 0
//! only if everything matched.
#![no_std]
#![no_main]

use core::fmt::Write;

use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};
use fw_common::Counter;

static DOT_BIN: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/dot.bin"));
static BENCH_BIN: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/bench.bin"));
static EPISODE_BIN: &[u8] =
    include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/episode.bin"));

/// The model as static tensors (`cop-codegen`, from build.rs). An M0 image has no parsed-file
/// path: parsing the file needs about 11.6 KB of transient stack (postcard's decoding of the
/// spec and the `Result<Model>` it returns), which with the agent does not fit the nRF51's
/// 16 KB (measured: the parsing image overflows its stack, docs/EMBEDDED.md).
mod generated {
    include!(concat!(env!("OUT_DIR"), "/cop_model.rs"));
}

/// SysTick on the processor clock, free-running from its 24-bit reload value. On QEMU's
/// nRF51 the processor clock is 16 MHz; under `-icount shift=0` one instruction is 1 ns of
/// virtual time, so one tick is 62.5 instructions (the exact figures come from the plugin,
/// docs/EMBEDDED.md).
struct SysTickCounter;

const SYST_MAX: u64 = 0x00FF_FFFF;

impl Counter for SysTickCounter {
    fn read(&self) -> u64 {
        SYST_MAX - u64::from(SYST::get_current())
    }
    fn elapsed(&self, start: u64, end: u64) -> u64 {
        end.wrapping_sub(start) & SYST_MAX
    }
    fn instructions(&self, raw: u64) -> u64 {
        raw * 125 / 2
    }
    fn method(&self) -> &'static str {
        "systick-icount-x62.5"
    }
}

extern "C" {
    /// Top of the stack (cortex-m-rt).
    static _stack_start: u32;
    /// End of .bss/.uninit: the lowest address the stack may grow down to (cortex-m-rt).
    static __sheap: u32;
}

fn stack_bounds() -> (usize, usize) {
    // Only the addresses of the linker symbols are taken, never their contents.
    (
        core::ptr::addr_of!(__sheap) as usize,
        core::ptr::addr_of!(_stack_start) as usize,
    )
}

fn sp() -> usize {
    let sp: usize;
    // SAFETY: reads the stack pointer register; no memory access.
    unsafe {
        core::arch::asm!("mov {}, sp", out(reg) sp, options(nomem, nostack, preserves_flags))
    };
    sp
}

/// The target's stack for the high-water probes.
const STACK: fw_common::image::Stack = fw_common::image::Stack {
    bounds: stack_bounds,
    sp,
};

struct Semihost(hio::HostStream);

impl Write for Semihost {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        self.0.write_all(s.as_bytes()).map_err(|_| core::fmt::Error)
    }
}

fn exit(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::bkpt();
    }
}

#[entry]
fn main() -> ! {
    let (stack_lo, stack_top) = STACK.paint_free();
    let mut cp = cortex_m::Peripherals::take().unwrap_or_else(|| exit(false));
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(SYST_MAX as u32);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    let counter = SysTickCounter;
    let meter = fw_common::Meter::new(&counter);
    let kernels = fw_common::image::kernels(&meter, DOT_BIN, BENCH_BIN);
    let probe = fw_common::image::PaintProbe::new(STACK);
    // Region `model_load`: taking the static model's address.
    let (model, load_instr) =
        meter.measure(|| Some(core::hint::black_box(&generated::cop_model::MODEL)));
    let (model_source, model_file_bytes) = ("generated", 0usize);
    let loaded = fw_common::image::LoadedModel {
        model,
        source: model_source,
        file_bytes: model_file_bytes,
        load_instr,
    };
    // The agent sized to the model (`CopAgent`).
    let run = {
        use generated::cop_model::{SCRATCH_F32, SCRATCH_I8};
        fw_common::image::run_episodes_sized::<_, SCRATCH_F32, SCRATCH_I8>(
            &meter,
            &probe,
            kernels,
            loaded,
            EPISODE_BIN,
        )
    };
    // SAFETY: the painted range, read after the run.
    let touched = unsafe { fw_common::stack::lowest_touched(stack_lo, stack_top) }
        .min(probe.lowest_touched());
    let Ok(stdout) = hio::hstdout() else {
        exit(false)
    };
    let mut out = Semihost(stdout);
    let written = run.write(
        &mut out,
        "thumbv6m-none-eabi",
        "microbit",
        meter.method(),
        stack_top - touched,
    );
    exit(run.ok() && written.is_ok())
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    if let Ok(err) = hio::hstderr() {
        let _ = writeln!(Semihost(err), "panic: {info}");
    }
    exit(false)
}
