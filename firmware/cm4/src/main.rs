//! Cortex-M4F image (`thumbv7em-none-eabihf`, QEMU `-machine mps2-an386 -cpu cortex-m4`).
//!
//! Checks the DSP dot kernel against host results, benchmarks it, runs the COP agent over
//! recorded inputs against golden outputs, prints one JSON line over semihosting and exits 0
//! only if everything matched. The Cortex-M board code is shared with `fw-m0`
//! (`firmware/cortexm/board.rs`).
#![no_std]
#![no_main]

use cortex_m_rt::entry;

#[path = "../../cortexm/board.rs"]
mod board;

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

/// mps2-an386: the processor clock is 25 MHz, so one SysTick tick is 40 instructions under
/// `-icount shift=0` (checked against the exact plugin count, docs/EMBEDDED.md).
static BOARD: board::Board = board::Board {
    instr_per_tick: (40, 1),
    method: "systick-icount-x40",
    target: "thumbv7em-none-eabihf",
    machine: "mps2-an386",
};

#[entry]
fn main() -> ! {
    let (painted, counter) = board::start(&BOARD);
    let meter = fw_common::Meter::new(&counter);
    let kernels = fw_common::image::kernels(&meter, DOT_BIN, BENCH_BIN);
    let probe = fw_common::image::PaintProbe::new(board::STACK);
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
    board::finish(&BOARD, &run, &meter, &probe, painted)
}
