//! RISC-V image (`riscv32imac-unknown-none-elf`, QEMU `qemu-system-riscv32 -machine virt
//! -bios none`).
//!
//! Same stages as the Cortex-M4 image (see `fw_common`), counting with `mcycle`: under
//! `-icount shift=0` QEMU advances it by exactly one per executed instruction, so the image
//! measures itself exactly.
#![no_std]
#![no_main]

use core::fmt::Write;

use fw_common::Counter;

static DOT_BIN: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/dot.bin"));
static BENCH_BIN: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/bench.bin"));
static EPISODE_BIN: &[u8] =
    include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../data/episode.bin"));

/// 16-byte alignment for the model file (its tensor payloads are aligned within the file).
#[cfg(not(feature = "generated"))]
#[repr(C, align(16))]
struct Align16<B: ?Sized>(B);

#[cfg(not(feature = "generated"))]
static MODEL_COP: &Align16<[u8]> = &Align16(*include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../data/model.cop"
)));

/// Feature `generated`: the same model as static tensors (`cop-codegen`, from build.rs).
#[cfg(feature = "generated")]
mod generated {
    include!(concat!(env!("OUT_DIR"), "/cop_model.rs"));
}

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

/// The target's stack for the high-water probes.
const STACK: fw_common::image::Stack = fw_common::image::Stack {
    bounds: stack_bounds,
    sp,
};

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
    let (stack_lo, stack_top) = STACK.paint_free();
    let counter = McycleCounter;
    let meter = fw_common::Meter::new(&counter);
    let kernels = fw_common::image::kernels(&meter, DOT_BIN, BENCH_BIN);
    let probe = fw_common::image::PaintProbe::new(STACK);
    // Region `model_load`: parsing and validating the embedded file, or (generated) taking
    // the static model's address.
    #[cfg(not(feature = "generated"))]
    let (parsed, load_instr) = meter.measure(|| runtime::model::Model::new_checked(&MODEL_COP.0));
    #[cfg(not(feature = "generated"))]
    let (model, model_source, model_file_bytes) = (parsed.as_ref().ok(), "file", MODEL_COP.0.len());
    #[cfg(feature = "generated")]
    let (model, load_instr) =
        meter.measure(|| Some(core::hint::black_box(&generated::cop_model::MODEL)));
    #[cfg(feature = "generated")]
    let (model_source, model_file_bytes) = ("generated", 0usize);
    let loaded = fw_common::image::LoadedModel {
        model,
        source: model_source,
        file_bytes: model_file_bytes,
        load_instr,
    };
    // The parsed file runs the maximum-capacity agent (any model fits); the generated model
    // its `CopAgent`, sized to the model.
    #[cfg(not(feature = "generated"))]
    let run = fw_common::image::run_episodes(&meter, &probe, kernels, loaded, EPISODE_BIN);
    #[cfg(feature = "generated")]
    let run = {
        use generated::cop_model::{SCRATCH_F32, SCRATCH_I16, SCRATCH_I8};
        fw_common::image::run_episodes_sized::<_, SCRATCH_F32, SCRATCH_I8, SCRATCH_I16>(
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
    let mut out = Semihost;
    let written = run.write(
        &mut out,
        "riscv32imac-unknown-none-elf",
        "virt",
        meter.method(),
        stack_top - touched,
    );
    exit(run.ok() && written.is_ok())
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    semihosting::eprintln!("panic: {info}");
    exit(false)
}
