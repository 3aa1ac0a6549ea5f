//! What every image does between its target-specific start and exit: the kernel stages, the
//! recorded-episode stage, the pass/fail verdict and the one-line JSON report. A target's
//! `main` supplies only its counter, stack bounds, stack-pointer read, output and exit (and
//! loads its model, which depends on the image's `generated` feature).

use core::cell::Cell;
use core::fmt::{self, Write};

use runtime::model::Model;

use crate::dotcheck::{self, DotCheck, BENCH_DIM};
use crate::episode::{self, EpisodeRun, StackProbe};
use crate::{Counter, Meter, Report};

/// Outcome of the kernel stages ([`kernels`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct Kernels {
    /// The dot and matvec kernels against the host's results.
    pub dot: DotCheck,
    /// Instructions of the 64x64 benchmark: DSP dot, portable dot, matvec (0 if malformed).
    pub bench: (u64, u64, u64),
}

/// Checks the dot kernels against `dot.bin` and benchmarks them on `bench.bin`.
pub fn kernels<C: Counter>(meter: &Meter<'_, C>, dot_bin: &[u8], bench_bin: &[u8]) -> Kernels {
    let dot = dotcheck::check(dot_bin);
    let bench = dotcheck::bench(meter, crate::data::as_i8(bench_bin)).unwrap_or((0, 0, 0));
    Kernels { dot, bench }
}

/// The model an image runs and how it got it.
#[derive(Clone, Copy)]
pub struct LoadedModel<'m, 'a> {
    /// The model (`None` if the embedded file was rejected).
    pub model: Option<&'m Model<'a>>,
    /// `"file"` (parsed at boot) or `"generated"` (static tensors from `cop-codegen`).
    pub source: &'static str,
    /// Bytes of the embedded model file (0 for a generated model).
    pub file_bytes: usize,
    /// Instructions of the `model_load` region.
    pub load_instr: u64,
}

/// Bytes of the per-agent buffers beside the agent itself (see [`ImageRun::io_bytes`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct IoBytes {
    /// `size_of::<Inbox>()`: up to `MAX_AGENTS` messages of up to `MAX_MSG_BYTES`.
    pub inbox: usize,
    /// `size_of::<Payload>()`: the outgoing message.
    pub payload: usize,
    /// The observation, `obs_dim` f32.
    pub obs: usize,
    /// The action mask, `n_actions` bools.
    pub avail: usize,
}

/// Everything an image measured, ready for [`ImageRun::ok`] and [`ImageRun::write`].
#[derive(Clone, Copy, Debug, Default)]
pub struct ImageRun {
    /// The kernel stages.
    pub kernels: Kernels,
    /// The recorded-episode stage.
    pub episode: EpisodeRun,
    /// [`LoadedModel::source`].
    pub model_source: &'static str,
    /// [`LoadedModel::file_bytes`].
    pub model_file_bytes: usize,
    /// [`LoadedModel::load_instr`].
    pub model_load_instr: u64,
    /// `size_of::<Agent>()` and `size_of::<Model>()` on this target.
    pub agent_bytes: usize,
    /// See `agent_bytes`.
    pub model_view_bytes: usize,
    /// `size_of` of the buffers a device holds beside the agent: the inbox (`Inbox`, full
    /// capacity), one outgoing `Payload`, and the model's observation (`obs_dim` f32) and
    /// action mask (`n_actions` bools) at their used length.
    pub io_bytes: IoBytes,
    /// int8 weight bytes, tensor bytes and MACs per step with a full inbox (0 without a model).
    pub weight_bytes: usize,
    /// See `weight_bytes`.
    pub tensor_bytes: usize,
    /// See `weight_bytes`.
    pub macs_full: usize,
}

/// Runs the recorded episodes of `episode_bin` on `loaded` and gathers the sizes, with the
/// default (maximum-capacity) agent.
pub fn run_episodes<C: Counter>(
    meter: &Meter<'_, C>,
    probe: &impl StackProbe,
    kernels: Kernels,
    loaded: LoadedModel<'_, '_>,
    episode_bin: &[u8],
) -> ImageRun {
    run_episodes_sized::<
        C,
        { runtime::agent::MAX_F32_SCRATCH },
        { runtime::agent::MAX_I8_SCRATCH },
        { runtime::agent::MAX_I16_SCRATCH },
    >(meter, probe, kernels, loaded, episode_bin)
}

/// [`run_episodes`] with an agent of scratch arenas `F` (f32), `B` (i8) and `W` (i16): the
/// generated model's `CopAgent` (`SCRATCH_F32`, `SCRATCH_I8`, `SCRATCH_I16`).
pub fn run_episodes_sized<C: Counter, const F: usize, const B: usize, const W: usize>(
    meter: &Meter<'_, C>,
    probe: &impl StackProbe,
    kernels: Kernels,
    loaded: LoadedModel<'_, '_>,
    episode_bin: &[u8],
) -> ImageRun {
    let ep = match loaded.model {
        Some(m) => episode::run_model_sized::<C, F, B, W>(meter, probe, m, episode_bin),
        None => EpisodeRun::default(),
    };
    let (agent_bytes, model_view_bytes) = episode::sizes::<F, B, W>();
    let io_bytes = IoBytes {
        inbox: core::mem::size_of::<runtime::agent::Inbox>(),
        payload: core::mem::size_of::<runtime::agent::Payload>(),
        obs: loaded.model.map_or(0, |m| {
            m.spec().obs_dim as usize * core::mem::size_of::<f32>()
        }),
        avail: loaded.model.map_or(0, |m| m.spec().n_actions as usize),
    };
    let (weight_bytes, tensor_bytes, macs_full) = loaded
        .model
        .map(|m| {
            (
                m.spec().weight_bytes(),
                episode::view_tensor_bytes(m),
                m.spec().macs_per_step(),
            )
        })
        .unwrap_or((0, 0, 0));
    ImageRun {
        kernels,
        episode: ep,
        model_source: loaded.source,
        model_file_bytes: loaded.file_bytes,
        model_load_instr: loaded.load_instr,
        agent_bytes,
        model_view_bytes,
        io_bytes,
        weight_bytes,
        tensor_bytes,
        macs_full,
    }
}

impl ImageRun {
    /// True if every check ran and matched the host: kernels, actions, payloads, no step
    /// errors.
    pub fn ok(&self) -> bool {
        let (dot, ep) = (&self.kernels.dot, &self.episode);
        dot.well_formed
            && dot.cases > 0
            && dot.mismatches == 0
            && dot.portable_mismatches == 0
            && dot.matvec_cases > 0
            && dot.matvec_mismatches == 0
            && ep.well_formed
            && ep.steps > 0
            && ep.action_mismatches == 0
            && ep.payload_mismatches == 0
            && ep.step_errors == 0
    }

    /// Writes the `{"bench":"firmware",...}` line (field list in `docs/EMBEDDED.md`).
    pub fn write(
        &self,
        out: &mut impl Write,
        target: &str,
        machine: &str,
        counter: &str,
        stack_peak_bytes: usize,
    ) -> fmt::Result {
        let (dot, ep) = (&self.kernels.dot, &self.episode);
        let (fast, portable, matvec) = self.kernels.bench;
        let macs = (BENCH_DIM * BENCH_DIM) as u64;
        let mut r = Report::new(out, "firmware")?;
        r.str("target", target)?
            .str("machine", machine)?
            .str("counter", counter)?
            .str("model_source", self.model_source)?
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
            .int("macs_per_step_full_inbox", self.macs_full as i64)?
            .ratio("instr_per_mac", ep.step_instr_sum, ep.macs)?
            .int("weight_bytes", self.weight_bytes as i64)?
            .int("tensor_bytes", self.tensor_bytes as i64)?
            .int("model_file_bytes", self.model_file_bytes as i64)?
            .int("model_load_instr", self.model_load_instr as i64)?
            .int("agent_ram_bytes", self.agent_bytes as i64)?
            .int("model_view_ram_bytes", self.model_view_bytes as i64)?
            .int("step_stack_bytes", ep.step_stack_bytes as i64)?
            .int("inbox_ram_bytes", self.io_bytes.inbox as i64)?
            .int("payload_ram_bytes", self.io_bytes.payload as i64)?
            .int("obs_ram_bytes", self.io_bytes.obs as i64)?
            .int("avail_ram_bytes", self.io_bytes.avail as i64)?
            .int("stack_peak_bytes", stack_peak_bytes as i64)?
            .bool("ok", self.ok())?;
        r.finish()
    }
}

/// The target's stack: its bounds `(lowest address, top)` and a read of the stack pointer.
#[derive(Clone, Copy)]
pub struct Stack {
    /// `(lowest address the stack may grow down to, top of the stack)`, from linker symbols.
    pub bounds: fn() -> (usize, usize),
    /// The current stack pointer.
    pub sp: fn() -> usize,
}

impl Stack {
    /// Paints the free stack below the caller (64 bytes under this function's stack pointer)
    /// for the whole-run high-water mark; returns the bounds.
    #[inline(never)]
    pub fn paint_free(&self) -> (usize, usize) {
        let (lo, top) = (self.bounds)();
        let hi = ((self.sp)() - 64) & !3;
        // SAFETY: [lo, hi) lies below every live frame (64 bytes under this function's stack
        // pointer) and above the statics, so nothing uses it yet.
        unsafe { crate::stack::paint(lo, hi) };
        (lo, top)
    }
}

/// Paints the free stack below the caller for the step stack-depth probe, and remembers the
/// lowest address any scan found touched (the whole run's stack high-water mark, since each
/// paint would otherwise erase the evidence of earlier, deeper use).
pub struct PaintProbe {
    stack: Stack,
    lowest: Cell<usize>,
}

impl PaintProbe {
    /// A probe for `stack`.
    pub fn new(stack: Stack) -> Self {
        PaintProbe {
            stack,
            lowest: Cell::new(usize::MAX),
        }
    }

    /// The lowest address any [`StackProbe::depth`] scan found touched (`usize::MAX` if
    /// none ran).
    pub fn lowest_touched(&self) -> usize {
        self.lowest.get()
    }
}

impl StackProbe for PaintProbe {
    #[inline(never)]
    fn paint(&self) -> usize {
        let (lo, _) = (self.stack.bounds)();
        let hi = ((self.stack.sp)() - 64) & !3;
        // SAFETY: [lo, hi) lies below every live frame (64 bytes under this function's stack
        // pointer; the caller's frame is above it) and above the statics.
        unsafe { crate::stack::paint(lo, hi) };
        hi
    }
    fn depth(&self, top: usize) -> usize {
        let (lo, _) = (self.stack.bounds)();
        // SAFETY: [lo, top) was painted by `paint` and is readable RAM.
        let touched = unsafe { crate::stack::lowest_touched(lo, top) };
        self.lowest.set(self.lowest.get().min(touched));
        // The 64 bytes between the painter's stack pointer and `top` are counted as used.
        top - touched + 64
    }
}
