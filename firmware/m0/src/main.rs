//! Cortex-M0 image (`thumbv6m-none-eabi`, QEMU `-machine microbit`: an nRF51822, 16 KB RAM).
//!
//! Checks the portable dot kernel (no DSP instructions on an M0) against host results,
//! benchmarks it, runs the COP agent over recorded inputs against golden outputs, prints one
//! JSON line over semihosting and exits 0 only if everything matched. The Cortex-M board code
//! is shared with `fw-cm4` (`firmware/cortexm/board.rs`).
#![no_std]
#![no_main]

use cortex_m_rt::entry;

#[path = "../../cortexm/board.rs"]
mod board;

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

/// QEMU's nRF51: the processor clock is 16 MHz, so one SysTick tick is 62.5 instructions
/// under `-icount shift=0`.
static BOARD: board::Board = board::Board {
    instr_per_tick: (125, 2),
    method: "systick-icount-x62.5",
    target: "thumbv6m-none-eabi",
    machine: "microbit",
};

#[entry]
fn main() -> ! {
    let (painted, counter) = board::start(&BOARD);
    let meter = fw_common::Meter::new(&counter);
    let kernels = fw_common::image::kernels(&meter, DOT_BIN, BENCH_BIN);
    let probe = fw_common::image::PaintProbe::new(board::STACK);
    // Region `model_load`: taking the static model's address.
    let (model, load_instr) =
        meter.measure(|| Some(core::hint::black_box(&generated::cop_model::MODEL)));
    let loaded = fw_common::image::LoadedModel {
        model,
        source: "generated",
        file_bytes: 0,
        load_instr,
    };
    // The agent sized to the model (`CopAgent`).
    use generated::cop_model::{SCRATCH_F32, SCRATCH_I16, SCRATCH_I8};
    let run = fw_common::image::run_episodes_sized::<_, SCRATCH_F32, SCRATCH_I8, SCRATCH_I16>(
        &meter,
        &probe,
        kernels,
        loaded,
        EPISODE_BIN,
    );
    board::finish(&BOARD, &run, &meter, &probe, painted)
}
