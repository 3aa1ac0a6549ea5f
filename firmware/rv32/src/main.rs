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

#[inline(never)]
fn paint_stack() -> (usize, usize) {
    let (lo, top) = stack_bounds();
    let hi = (sp() - 64) & !3;
    // SAFETY: [lo, hi) lies below every live frame (64 bytes under this function's stack
    // pointer) and above the statics, so nothing uses it yet.
    unsafe { fw_common::stack::paint(lo, hi) };
    (lo, top)
}

/// Paints the free stack below the caller for the step stack-depth probe, and remembers the
/// lowest address any scan found touched (the whole run's stack high-water mark, since each
/// paint would otherwise erase the evidence of earlier, deeper use).
struct Probe(core::cell::Cell<usize>);

impl fw_common::episode::StackProbe for Probe {
    #[inline(never)]
    fn paint(&self) -> usize {
        let (lo, _) = stack_bounds();
        let hi = (sp() - 64) & !3;
        // SAFETY: [lo, hi) lies below every live frame (64 bytes under this function's stack
        // pointer; the caller's frame is above it) and above the statics.
        unsafe { fw_common::stack::paint(lo, hi) };
        hi
    }
    fn depth(&self, top: usize) -> usize {
        let (lo, _) = stack_bounds();
        // SAFETY: [lo, top) was painted by `paint` and is readable RAM.
        let touched = unsafe { fw_common::stack::lowest_touched(lo, top) };
        self.0.set(self.0.get().min(touched));
        // The 64 bytes between the painter's stack pointer and `top` are counted as used.
        top - touched + 64
    }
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
    let (fast, portable, matvec) = bench.unwrap_or((0, 0, 0));
    let macs = (fw_common::dotcheck::BENCH_DIM * fw_common::dotcheck::BENCH_DIM) as u64;
    let probe = Probe(core::cell::Cell::new(usize::MAX));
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
    let ep = match model {
        Some(m) => fw_common::episode::run_model(&meter, &probe, m, EPISODE_BIN),
        None => fw_common::episode::EpisodeRun::default(),
    };
    let (agent_bytes, model_view_bytes) = fw_common::episode::sizes();
    let (weight_bytes, tensor_bytes, macs_full) = model
        .map(|m| {
            (
                m.spec().weight_bytes(),
                fw_common::episode::view_tensor_bytes(m),
                m.spec().macs_per_step(),
            )
        })
        .unwrap_or((0, 0, 0));

    // SAFETY: the painted range, read after the run.
    let touched =
        unsafe { fw_common::stack::lowest_touched(stack_lo, stack_top) }.min(probe.0.get());
    let ok = dot.well_formed
        && dot.cases > 0
        && dot.mismatches == 0
        && dot.portable_mismatches == 0
        && dot.matvec_cases > 0
        && dot.matvec_mismatches == 0
        && ep.well_formed
        && ep.steps > 0
        && ep.action_mismatches == 0
        && ep.payload_mismatches == 0
        && ep.step_errors == 0;

    let mut out = Semihost;
    let written = (|| -> Result<(), core::fmt::Error> {
        let mut r = Report::new(&mut out, "firmware")?;
        r.str("target", "riscv32imac-unknown-none-elf")?
            .str("machine", "virt")?
            .str("counter", meter.method())?
            .str("model_source", model_source)?
            .str(
                "regions",
                "bench64,bench64_portable,bench64_matvec,model_load",
            )?
            .bool("dsp_kernels", runtime::arch::DSP_KERNELS)?
            .int("dot_cases", dot.cases)?
            .int("dot_mismatches", dot.mismatches)?
            .int("dot_portable_mismatches", dot.portable_mismatches)?
            .int("matvec_cases", dot.matvec_cases)?
            .int("matvec_mismatches", dot.matvec_mismatches)?
            .int("bench64_instr", fast as i64)?
            .ratio("bench64_instr_per_mac", fast, macs)?
            .int("bench64_portable_instr", portable as i64)?
            .ratio("bench64_portable_instr_per_mac", portable, macs)?
            .int("bench64_matvec_instr", matvec as i64)?
            .ratio("bench64_matvec_instr_per_mac", matvec, macs)?
            .int("records", ep.records)?
            .int("agent_steps", ep.steps)?
            .int("action_mismatches", ep.action_mismatches)?
            .int("payload_mismatches", ep.payload_mismatches)?
            .int("step_errors", ep.step_errors)?
            .int("messages", ep.messages)?
            .int("init_instr", ep.init_instr as i64)?
            .ratio("step_instr_mean", ep.step_instr_sum, u64::from(ep.steps))?
            .int("step_instr_min", ep.step_instr_min as i64)?
            .int("step_instr_max", ep.step_instr_max as i64)?
            .ratio("macs_per_step_mean", ep.macs, u64::from(ep.steps))?
            .int("macs_per_step_full_inbox", macs_full as i64)?
            .ratio("instr_per_mac", ep.step_instr_sum, ep.macs)?
            .int("weight_bytes", weight_bytes as i64)?
            .int("tensor_bytes", tensor_bytes as i64)?
            .int("model_file_bytes", model_file_bytes as i64)?
            .int("model_load_instr", load_instr as i64)?
            .int("agent_ram_bytes", agent_bytes as i64)?
            .int("model_view_ram_bytes", model_view_bytes as i64)?
            .int("step_stack_bytes", ep.step_stack_bytes as i64)?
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
