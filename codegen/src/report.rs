//! Resource report (`cop-codegen report`): flash, RAM, MACs per step by layer, message bytes,
//! and which named chips a model fits.
//!
//! What is computed and what is estimated:
//! - Tensor and weight bytes, MACs and message bytes are exact, from the file.
//! - Code bytes are an estimate: the runtime's code in the Cortex-M4F firmware image
//!   ([`CODE_BYTES_CM4`], measured with `llvm-nm --size-sort` on `fw-cm4-generated`, see
//!   `codegen/README.md`). The runtime's code does not depend on the model's dims.
//! - RAM of one agent is `size_of::<Agent>()` on the machine running codegen (on a 64-bit host
//!   an upper bound for 32-bit targets, whose pointers are smaller) plus [`STEP_STACK_BYTES`],
//!   the measured stack of one `Agent::step` on the Cortex-M4F image rounded up; the agent
//!   sized to the model (`CopAgent`, what generated source uses) is [`sized_agent_bytes`].
//! - The static model view (`Model`, spec included) is [`model_view_bytes`]: in flash for
//!   generated source, in RAM when the file is parsed at boot.

use runtime::agent::{Agent, ScratchSizes};
use runtime::model::Model;
use runtime::spec::{Layer, Spec};
use serde::Serialize;

use crate::{CodegenError, Loaded};

/// Estimated code bytes of the runtime on Cortex-M4F: the `runtime`, `micromath` and
/// compiler-builtins functions of the `fw-cm4-generated` image (23,626 B measured with
/// `llvm-nm --size-sort`, rounded up to 24 KiB).
pub const CODE_BYTES_CM4: usize = 24_576;

/// Extra code of the model file parser (header, CRC, postcard spec, table and value checks)
/// on Cortex-M4F: `.text` of `fw-cm4` (parsed file) minus `fw-cm4-generated`, 8,640 B
/// measured, rounded up.
pub const PARSER_CODE_BYTES_CM4: usize = 8_704;

/// Stack of one `Agent::step` below its caller, rounded up from the Cortex-M4F measurement
/// (1,840 B with the two-row matvec kernels; the image's `step_stack_bytes`).
pub const STEP_STACK_BYTES: usize = 2_048;

/// `size_of::<Model>()` on this machine: the view (decoded spec and tensor slices).
pub fn model_view_bytes() -> usize {
    core::mem::size_of::<Model<'static>>()
}

/// `size_of::<Agent>()` on this machine: one agent's whole state, scratch included.
pub fn agent_state_bytes() -> usize {
    core::mem::size_of::<Agent<'static, 'static>>()
}

/// `size_of` of the agent sized to `spec` on this machine (what `cop-codegen rust` emits as
/// `CopAgent`: arenas of [`ScratchSizes::of`] the spec). Rust lays struct fields out by
/// decreasing alignment, so the size is the sum of the field sizes rounded up to the
/// alignment: the fields of the agent without arenas (its size less its tail padding, found by
/// growing the i8 arena until the size changes) plus `4 f32s + i8s + 2 i16s` bytes
/// (`sized_agent_bytes_is_size_of` checks it against `size_of` of two sized types).
pub fn sized_agent_bytes(spec: &Spec) -> usize {
    type Bare = Agent<'static, 'static, 0, 0, 0>;
    let bare = core::mem::size_of::<Bare>();
    // Tail padding of the bare agent: the largest i8 arena that still fits in it.
    let grown = [
        core::mem::size_of::<Agent<'static, 'static, 0, 1, 0>>(),
        core::mem::size_of::<Agent<'static, 'static, 0, 2, 0>>(),
        core::mem::size_of::<Agent<'static, 'static, 0, 3, 0>>(),
        core::mem::size_of::<Agent<'static, 'static, 0, 4, 0>>(),
        core::mem::size_of::<Agent<'static, 'static, 0, 5, 0>>(),
        core::mem::size_of::<Agent<'static, 'static, 0, 6, 0>>(),
        core::mem::size_of::<Agent<'static, 'static, 0, 7, 0>>(),
    ];
    let pad = grown.iter().take_while(|&&n| n == bare).count();
    let s = ScratchSizes::of(spec);
    let fields = bare - pad + 4 * s.f32s + s.i8s + 2 * s.i16s;
    fields.next_multiple_of(core::mem::align_of::<Bare>())
}

/// A named target chip.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Chip {
    /// Name.
    pub name: &'static str,
    /// On-chip RAM bytes.
    pub ram_bytes: usize,
    /// On-chip flash bytes.
    pub flash_bytes: usize,
}

/// The chips the report checks.
pub const CHIPS: [Chip; 3] = [
    Chip {
        name: "nRF52832",
        ram_bytes: 64 * 1024,
        flash_bytes: 512 * 1024,
    },
    Chip {
        name: "STM32F103",
        ram_bytes: 20 * 1024,
        flash_bytes: 64 * 1024,
    },
    Chip {
        name: "RP2040",
        ram_bytes: 264 * 1024,
        flash_bytes: 2 * 1024 * 1024,
    },
];

/// Flash bytes.
#[derive(Clone, Debug, Serialize)]
pub struct Flash {
    /// int8 weights of all layers.
    pub weight_bytes: usize,
    /// All tensor payloads: weights, biases, multipliers, shifts, scales, activation table.
    pub tensor_bytes: usize,
    /// The model file (header, spec, table, padding, CRC included).
    pub model_file_bytes: usize,
    /// The static `Model` view of generated source (lives in flash there).
    pub static_view_bytes: usize,
    /// Estimated runtime code ([`CODE_BYTES_CM4`]).
    pub code_bytes_estimate: usize,
    /// Generated source: tensors + static view + code.
    pub total_generated: usize,
    /// Estimated parser code ([`PARSER_CODE_BYTES_CM4`]), needed only to parse a file.
    pub parser_code_bytes_estimate: usize,
    /// Parsed file: model file + code + parser code.
    pub total_parsed: usize,
}

/// RAM bytes.
#[derive(Clone, Debug, Serialize)]
pub struct Ram {
    /// `size_of::<Agent>()` on the machine that ran the report.
    pub agent_state_bytes: usize,
    /// Stack of one step ([`STEP_STACK_BYTES`]).
    pub step_stack_bytes: usize,
    /// One agent: state + step stack (generated source: the model needs no RAM).
    pub one_agent: usize,
    /// The parsed `Model` view (only when the file is parsed at boot; shared by agents).
    pub parsed_view_bytes: usize,
    /// One agent with a parsed model: `one_agent + parsed_view_bytes`.
    pub one_agent_parsed: usize,
    /// The agent sized to this model ([`sized_agent_bytes`], codegen's `CopAgent`).
    pub sized_agent_bytes: usize,
    /// One sized agent: `sized_agent_bytes + step_stack_bytes` (generated source).
    pub one_sized_agent: usize,
}

/// MACs of one layer per step.
#[derive(Clone, Debug, Serialize)]
pub struct LayerMacs {
    /// Layer name (`LopEnc1`, ..., or `AttentionScores`).
    pub layer: String,
    /// Outputs.
    pub rows: usize,
    /// Inputs.
    pub cols: usize,
    /// Multiply-accumulates per step with a full inbox (0 for the once-per-episode `Init`).
    pub per_step: usize,
    /// Multiply-accumulates per episode start (only `Init`).
    pub per_episode: usize,
}

/// MACs.
#[derive(Clone, Debug, Serialize)]
pub struct Macs {
    /// One step with a full inbox (`n_agents - 1` messages).
    pub per_step_full_inbox: usize,
    /// One step with an empty inbox.
    pub per_step_empty_inbox: usize,
    /// The once-per-episode initial-state encoder.
    pub init: usize,
    /// By layer, full inbox.
    pub by_layer: Vec<LayerMacs>,
}

/// Message bytes.
#[derive(Clone, Debug, Serialize)]
pub struct Message {
    /// Payload bytes B one agent sends per step.
    pub payload_bytes: usize,
    /// Bits per element.
    pub bits: u32,
    /// Elements M.
    pub elements: usize,
    /// Payload bytes the whole team sends per step (`n_agents * B`).
    pub team_bytes_per_step: usize,
    /// Payload bytes one agent receives per step with a full inbox.
    pub inbox_bytes_full: usize,
}

/// Whether a model fits one chip.
#[derive(Clone, Debug, Serialize)]
pub struct Fit {
    /// The chip.
    pub chip: Chip,
    /// Generated source's flash total fits the flash.
    pub fits_flash: bool,
    /// One agent (generated) fits the RAM.
    pub fits_ram: bool,
    /// Both.
    pub fits: bool,
    /// Agents sharing one generated model that fit the RAM (a simulator host, say).
    pub agents_in_ram: usize,
    /// Parsed file instead: flash and RAM both fit.
    pub fits_parsed: bool,
}

/// The whole report.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// SHA-256 of the model file.
    pub model_sha256: String,
    /// Map name.
    pub map: String,
    /// Spec summary.
    pub spec: String,
    /// Flash.
    pub flash: Flash,
    /// RAM.
    pub ram: Ram,
    /// MACs.
    pub macs: Macs,
    /// Messages.
    pub message: Message,
    /// Fit per chip.
    pub targets: Vec<Fit>,
}

impl Report {
    /// Builds the report of a model file.
    pub fn new(bytes: &[u8]) -> Result<Report, CodegenError> {
        let l = Loaded::new(bytes)?;
        let spec = l.model.spec();
        let tensor_bytes = l.model.tensors().map(|t| t.bytes.len()).sum::<usize>();
        let view = model_view_bytes();
        let flash = Flash {
            weight_bytes: spec.weight_bytes(),
            tensor_bytes,
            model_file_bytes: bytes.len(),
            static_view_bytes: view,
            code_bytes_estimate: CODE_BYTES_CM4,
            total_generated: tensor_bytes + view + CODE_BYTES_CM4,
            parser_code_bytes_estimate: PARSER_CODE_BYTES_CM4,
            total_parsed: bytes.len() + CODE_BYTES_CM4 + PARSER_CODE_BYTES_CM4,
        };
        let agent = agent_state_bytes();
        let one = agent + STEP_STACK_BYTES;
        let ram = Ram {
            agent_state_bytes: agent,
            step_stack_bytes: STEP_STACK_BYTES,
            one_agent: one,
            parsed_view_bytes: view,
            one_agent_parsed: one + view,
            sized_agent_bytes: sized_agent_bytes(spec),
            one_sized_agent: sized_agent_bytes(spec) + STEP_STACK_BYTES,
        };
        let msgs = spec.n_agents as usize - 1;
        let d = spec.cop_dim();
        let mut by_layer: Vec<LayerMacs> = spec
            .layers()
            .iter()
            .map(|&(layer, r, c)| {
                let n = r * c;
                let (per_step, per_episode) = match layer {
                    Layer::Init => (0, n),
                    Layer::AttK | Layer::AttV => (n * msgs, 0),
                    _ => (n, 0),
                };
                LayerMacs {
                    layer: format!("{layer:?}"),
                    rows: r,
                    cols: c,
                    per_step,
                    per_episode,
                }
            })
            .collect();
        by_layer.push(LayerMacs {
            layer: "AttentionScores".into(),
            rows: msgs,
            cols: 2 * d,
            per_step: 2 * d * msgs,
            per_episode: 0,
        });
        let macs = Macs {
            per_step_full_inbox: spec.macs_per_step(),
            per_step_empty_inbox: spec.macs_per_step_with(0),
            init: spec.macs_init(),
            by_layer,
        };
        let b = spec.msg_bytes as usize;
        let message = Message {
            payload_bytes: b,
            bits: spec.msg_bits.bits(),
            elements: spec.msg_elems(),
            team_bytes_per_step: spec.n_agents as usize * b,
            inbox_bytes_full: msgs * b,
        };
        let targets = CHIPS
            .iter()
            .map(|&chip| {
                let fits_flash = flash.total_generated <= chip.flash_bytes;
                let fits_ram = ram.one_agent <= chip.ram_bytes;
                Fit {
                    chip,
                    fits_flash,
                    fits_ram,
                    fits: fits_flash && fits_ram,
                    agents_in_ram: chip.ram_bytes.saturating_sub(STEP_STACK_BYTES) / agent,
                    fits_parsed: flash.total_parsed <= chip.flash_bytes
                        && ram.one_agent_parsed <= chip.ram_bytes,
                }
            })
            .collect();
        Ok(Report {
            model_sha256: l.sha256.clone(),
            map: spec.map.as_str().to_owned(),
            spec: l.spec_line(),
            flash,
            ram,
            macs,
            message,
            targets,
        })
    }

    /// The report as one JSON object on one line.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// The report as human-readable text.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut o = String::new();
        let f = &self.flash;
        let r = &self.ram;
        let _ = writeln!(o, "model  {} ({})", self.map, &self.model_sha256[..16]);
        let _ = writeln!(o, "spec   {}", self.spec);
        let _ = writeln!(o, "\nflash (bytes)");
        let _ = writeln!(o, "  int8 weights            {:>9}", f.weight_bytes);
        let _ = writeln!(o, "  all tensor payloads     {:>9}", f.tensor_bytes);
        let _ = writeln!(o, "  static model view       {:>9}", f.static_view_bytes);
        let _ = writeln!(o, "  runtime code (estimate) {:>9}", f.code_bytes_estimate);
        let _ = writeln!(o, "  total, generated source {:>9}", f.total_generated);
        let _ = writeln!(o, "  model file              {:>9}", f.model_file_bytes);
        let _ = writeln!(
            o,
            "  parser code (estimate)  {:>9}",
            f.parser_code_bytes_estimate
        );
        let _ = writeln!(o, "  total, parsed file      {:>9}", f.total_parsed);
        let _ = writeln!(o, "\nRAM (bytes)");
        let _ = writeln!(o, "  agent state (size_of)   {:>9}", r.agent_state_bytes);
        let _ = writeln!(o, "  step stack              {:>9}", r.step_stack_bytes);
        let _ = writeln!(o, "  one agent, generated    {:>9}", r.one_agent);
        let _ = writeln!(o, "  parsed model view       {:>9}", r.parsed_view_bytes);
        let _ = writeln!(o, "  one agent, parsed file  {:>9}", r.one_agent_parsed);
        let _ = writeln!(o, "  CopAgent (sized)        {:>9}", r.sized_agent_bytes);
        let _ = writeln!(o, "  one CopAgent + stack    {:>9}", r.one_sized_agent);
        let _ = writeln!(o, "\nMACs per step (full inbox)");
        for l in &self.macs.by_layer {
            let note = if l.per_episode > 0 {
                format!("   (+{} once per episode)", l.per_episode)
            } else {
                String::new()
            };
            let _ = writeln!(
                o,
                "  {:<16} {:>4} x {:<4} {:>9}{note}",
                l.layer, l.rows, l.cols, l.per_step
            );
        }
        let _ = writeln!(
            o,
            "  total                              {:>9} (empty inbox {})",
            self.macs.per_step_full_inbox, self.macs.per_step_empty_inbox
        );
        let m = &self.message;
        let _ = writeln!(
            o,
            "\nmessages  {} B per agent per step ({} elements x {} bit), team {} B/step, full inbox {} B",
            m.payload_bytes, m.elements, m.bits, m.team_bytes_per_step, m.inbox_bytes_full
        );
        let _ = writeln!(o, "\ntargets (generated source, one agent)");
        for t in &self.targets {
            let _ = writeln!(
                o,
                "  {:<10} RAM {:>4} KiB, flash {:>5} KiB: {} (flash {}, RAM {}; up to {} agents in RAM; parsed file {})",
                t.chip.name,
                t.chip.ram_bytes / 1024,
                t.chip.flash_bytes / 1024,
                if t.fits { "fits" } else { "does not fit" },
                if t.fits_flash { "ok" } else { "too small" },
                if t.fits_ram { "ok" } else { "too small" },
                t.agents_in_ram,
                if t.fits_parsed { "fits" } else { "does not fit" },
            );
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::spec::{spec_1o_10b, MsgBits, QuantScheme};

    #[test]
    fn sized_agent_bytes_is_size_of() {
        let mut spec = spec_1o_10b(8, MsgBits::Eight, 1.0);
        assert_eq!(spec.quant, QuantScheme::Int8V1);
        let s = ScratchSizes::of(&spec);
        assert_eq!((s.f32s, s.i8s, s.i16s), (655, 623, 0));
        assert_eq!(
            sized_agent_bytes(&spec),
            core::mem::size_of::<Agent<'static, 'static, 655, 623, 0>>()
        );
        spec.quant = QuantScheme::Int8V2;
        let s = ScratchSizes::of(&spec);
        assert_eq!((s.f32s, s.i8s, s.i16s), (655, 392, 167));
        assert_eq!(
            sized_agent_bytes(&spec),
            core::mem::size_of::<Agent<'static, 'static, 655, 392, 167>>()
        );
        assert!(sized_agent_bytes(&spec) < agent_state_bytes());
        spec.quant = QuantScheme::Int8V3;
        let s = ScratchSizes::of(&spec);
        assert_eq!((s.f32s, s.i8s, s.i16s), (655, 96, 463));
        assert_eq!(
            sized_agent_bytes(&spec),
            core::mem::size_of::<Agent<'static, 'static, 655, 96, 463>>()
        );
        assert!(sized_agent_bytes(&spec) < agent_state_bytes());
    }
}
