//! What the Cortex-M images share (included by `fw-cm4` and `fw-m0` with `#[path]`): the
//! SysTick instruction counter, the stack bounds and probes, semihosting output and exit, the
//! panic handler, and the report line. Each image supplies its model path and its board's
//! SysTick ratio and names ([`Board`]).

use core::fmt::Write;

use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_semihosting::{debug, hio};
use fw_common::Counter;

/// One image's board: SysTick ticks to instructions, and the names in the report.
pub struct Board {
    /// Instructions per SysTick tick as `num / den` (under `-icount shift=0` one instruction
    /// is 1 ns of virtual time, so this is 1 ns times the processor clock's period).
    pub instr_per_tick: (u64, u64),
    /// The counter's name in the report (e.g. `"systick-icount-x40"`).
    pub method: &'static str,
    /// Target triple, for the report.
    pub target: &'static str,
    /// QEMU machine, for the report.
    pub machine: &'static str,
}

/// SysTick on the processor clock, free-running from its 24-bit reload value (the exact
/// figures come from the plugin, docs/EMBEDDED.md).
pub struct SysTickCounter(&'static Board);

const SYST_MAX: u64 = 0x00FF_FFFF;

impl Counter for SysTickCounter {
    fn read(&self) -> u64 {
        SYST_MAX - u64::from(SYST::get_current())
    }
    fn elapsed(&self, start: u64, end: u64) -> u64 {
        end.wrapping_sub(start) & SYST_MAX
    }
    fn instructions(&self, raw: u64) -> u64 {
        let (num, den) = self.0.instr_per_tick;
        raw * num / den
    }
    fn method(&self) -> &'static str {
        self.0.method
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
pub const STACK: fw_common::image::Stack = fw_common::image::Stack {
    bounds: stack_bounds,
    sp,
};

struct Semihost(hio::HostStream);

impl Write for Semihost {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        self.0.write_all(s.as_bytes()).map_err(|_| core::fmt::Error)
    }
}

/// Exits QEMU with status 0 (`ok`) or 1.
pub fn exit(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::bkpt();
    }
}

/// Paints the free stack, starts SysTick and returns the painted range and the counter.
pub fn start(board: &'static Board) -> ((usize, usize), SysTickCounter) {
    let painted = STACK.paint_free();
    let mut cp = cortex_m::Peripherals::take().unwrap_or_else(|| exit(false));
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(SYST_MAX as u32);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    (painted, SysTickCounter(board))
}

/// Prints the report line over semihosting and exits: 0 only if the run matched and the
/// line was written.
pub fn finish(
    board: &Board,
    run: &fw_common::image::ImageRun,
    meter: &fw_common::Meter<'_, SysTickCounter>,
    probe: &fw_common::image::PaintProbe,
    (stack_lo, stack_top): (usize, usize),
) -> ! {
    // SAFETY: the painted range, read after the run.
    let touched = unsafe { fw_common::stack::lowest_touched(stack_lo, stack_top) }
        .min(probe.lowest_touched());
    let Ok(stdout) = hio::hstdout() else {
        exit(false)
    };
    let mut out = Semihost(stdout);
    let written = run.write(
        &mut out,
        board.target,
        board.machine,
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
