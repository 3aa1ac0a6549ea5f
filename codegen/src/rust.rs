//! Rust source with the model as `static` tensors (`cop-codegen rust`).
//!
//! The output is one module, `pub mod cop_model { .. }` (the name is [`Options::module`]),
//! meant for `include!` (or a plain `mod` file). It holds:
//! - `const`s with every dimension (`OBS_DIM`, `HIDDEN`, `LOP_ENC1_ROWS`, ...), the model
//!   file's SHA-256, CRC-32 and length;
//! - `SPEC: Spec`, built at compile time;
//! - one `static` per tensor with its exact dims in the type: int8 weights as
//!   `[i8; ROWS * COLS]`, i32/f32 parts as their little-endian bytes `[u8; ROWS * 4]`
//!   (written as typed literals and converted by `runtime::model_static::{le_i32, le_f32}`),
//!   and the activation table as `ACT: [ActQuant; 7]`;
//! - `static MODEL: Model<'static>` from `Model::from_static_parts`: no parsing at boot, and
//!   the view itself is in flash;
//! - `SCRATCH_F32`, `SCRATCH_I8` and `type CopAgent<'m>`: the agent sized to this model
//!   (`runtime::agent::ScratchSizes`), smaller than the default `Agent`.
//!
//! Floats are printed with Rust's shortest round-trip formatting, so every value is
//! bit-exact (tested: the static tensors equal the file's bytes). Big arrays carry
//! `#[rustfmt::skip]` and a fixed layout; the rest is what rustfmt would print, so the output
//! passes `rustfmt --check`.

use std::fmt::Write;

use runtime::model::{DType, Part, TensorInfo, ACT_LAYER};
use runtime::spec::{ActPoint, Layer, LayerPath, MsgBits, QuantScheme, Spec, NO_OBS};

use crate::{screaming, spec_dims, CodegenError, Loaded};

/// Generation options.
#[derive(Clone, Debug)]
pub struct Options {
    /// Name of the generated module (default `cop_model`).
    pub module: String,
    /// Path of the runtime crate as the generated code names it (default `::runtime`).
    pub runtime_path: String,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            module: "cop_model".into(),
            runtime_path: "::runtime".into(),
        }
    }
}

/// Generates the Rust source for a model file with default [`Options`].
pub fn generate(bytes: &[u8]) -> Result<String, CodegenError> {
    generate_with(bytes, &Options::default())
}

/// Generates the Rust source for a model file.
pub fn generate_with(bytes: &[u8], opts: &Options) -> Result<String, CodegenError> {
    let loaded = Loaded::new(bytes)?;
    Ok(emit(&loaded, opts))
}

fn part_name(p: Part) -> &'static str {
    match p {
        Part::Weight => "WEIGHT",
        Part::Bias => "BIAS",
        Part::Multiplier => "MULTIPLIER",
        Part::Shift => "SHIFT",
        Part::Scale => "SCALE",
        Part::Act => "ACT",
    }
}

/// The identifier of a tensor's static (`LOP_ENC1_WEIGHT`).
pub fn tensor_ident(t: &TensorInfo<'_>) -> String {
    if t.spec.id.layer == ACT_LAYER {
        return "ACT_TABLE".into();
    }
    let layer = Layer::from_code(t.spec.id.layer).unwrap_or(Layer::LopEnc1);
    format!(
        "{}_{}",
        screaming(&format!("{layer:?}")),
        part_name(t.spec.id.part)
    )
}

/// A float literal that parses back to exactly `x` (finite values only: the parser rejects
/// the rest).
pub(crate) fn f32_lit(x: f32) -> String {
    let s = format!("{x:?}");
    debug_assert!(x.is_finite());
    s
}

fn i32s(b: &[u8]) -> impl Iterator<Item = i32> + '_ {
    b.chunks_exact(4)
        .map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

fn f32s(b: &[u8]) -> impl Iterator<Item = f32> + '_ {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

/// Writes `items` as array elements, `per_line` a line, at `indent`.
fn rows(out: &mut String, items: impl Iterator<Item = String>, per_line: usize, indent: &str) {
    let items: Vec<String> = items.collect();
    for chunk in items.chunks(per_line) {
        out.push_str(indent);
        out.push_str(&chunk.join(", "));
        out.push_str(",\n");
    }
}

fn byte_str(b: &[u8]) -> String {
    let mut s = String::from("b\"");
    for &c in b {
        match c {
            b'"' => s.push_str("\\\""),
            b'\\' => s.push_str("\\\\"),
            0x20..=0x7E => s.push(c as char),
            _ => {
                let _ = write!(s, "\\x{c:02x}");
            }
        }
    }
    s.push('"');
    s
}

/// The whole generated file: header comment, then the module with the file's facts and
/// dims, the spec, the activation table, the tensors layer by layer and the model view.
fn emit(l: &Loaded<'_>, opts: &Options) -> String {
    let spec = l.model.spec();
    let mut o = String::new();
    let tensor_bytes: usize = l.model.tensors().map(|t| t.bytes.len()).sum();
    let tensors: Vec<TensorInfo<'_>> = l.model.tensors().collect();
    header(&mut o, l, tensor_bytes);
    module_open(&mut o, l, opts);
    file_consts(&mut o, l, tensor_bytes);
    for d in spec_dims(spec) {
        konst(&mut o, d.doc, d.name, "usize", d.value.to_string());
    }
    o.push('\n');
    spec_const(&mut o, spec);
    act_table(&mut o, l);
    for (layer, rows_n, cols_n) in spec.layers() {
        layer_tensors(&mut o, &tensors, layer, rows_n, cols_n);
    }
    model_static(&mut o, spec, &tensors);
    let _ = writeln!(o, "}}");
    o
}

/// The `@generated` header comment: generator, file facts, the spec wrapped at 100 columns.
fn header(o: &mut String, l: &Loaded<'_>, tensor_bytes: usize) {
    let spec = l.model.spec();
    let _ = writeln!(
        o,
        "// @generated by cop-codegen {} (`cop-codegen rust`): do not edit, regenerate from the",
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(o, "// model file instead.");
    let _ = writeln!(o, "//");
    let _ = writeln!(
        o,
        "// Model file: {} bytes, format version {}, SHA-256",
        l.bytes.len(),
        runtime::model::FORMAT_VERSION
    );
    let _ = writeln!(o, "// {}, CRC-32 {:#010x}.", l.sha256, l.crc32);
    let mut line = String::from("// Spec:");
    for word in l.spec_line().split(' ') {
        if line.len() + 1 + word.len() > 99 {
            let _ = writeln!(o, "{line}");
            line = String::from("//  ");
        }
        line.push(' ');
        line.push_str(word);
    }
    let _ = writeln!(o, "{line}.");
    let _ = writeln!(
        o,
        "// int8 weight bytes {}, tensor payload bytes {}, MACs per step (full inbox) {}.",
        spec.weight_bytes(),
        tensor_bytes,
        spec.macs_per_step()
    );
    o.push('\n');
}

/// The module's doc comment, `pub mod .. {` and its `use`s.
fn module_open(o: &mut String, l: &Loaded<'_>, opts: &Options) {
    let rt = &opts.runtime_path;
    let _ = writeln!(
        o,
        "/// The COP model `{}` as static tensors (SHA-256 `{}`).",
        l.model.spec().map.as_str().replace('`', "'"),
        &l.sha256[..16]
    );
    let _ = writeln!(o, "///");
    let _ = writeln!(
        o,
        "/// Use [`{}::MODEL`] with `runtime::agent::Agent::new`: it is built at compile time,",
        opts.module
    );
    let _ = writeln!(
        o,
        "/// with no parsing at boot. Every dimension is a `const`; unused ones are allowed."
    );
    let _ = writeln!(o, "#[allow(dead_code)]");
    let _ = writeln!(o, "pub mod {} {{", opts.module);
    let _ = writeln!(o, "    use {rt}::agent::Agent;");
    let _ = writeln!(o, "    use {rt}::model::{{ActQuant, DenseView, Model}};");
    let _ = writeln!(
        o,
        "    use {rt}::model_static::{{clip_table, le_f32, le_i32, map_name, merge_table}};"
    );
    let _ = writeln!(
        o,
        "    use {rt}::spec::{{MergeEntry, MsgBits, ObsLayout, QuantScheme, Spec, NO_OBS}};"
    );
    o.push('\n');
}

/// One documented `pub const` in the module, laid out as rustfmt would.
fn konst(o: &mut String, doc: &str, name: &str, ty: &str, v: String) {
    let _ = writeln!(o, "    /// {doc}");
    let line = format!("    pub const {name}: {ty} = {v};");
    if line.len() <= 100 {
        let _ = writeln!(o, "{line}");
    } else {
        // rustfmt's layout of an over-long const: the value on its own line.
        let _ = writeln!(o, "    pub const {name}: {ty} =\n        {v};");
    }
}

/// The `const`s about the file as a whole: hash, CRC, length, payload and weight bytes, MACs.
fn file_consts(o: &mut String, l: &Loaded<'_>, tensor_bytes: usize) {
    let spec = l.model.spec();
    konst(
        o,
        "SHA-256 of the model file, lowercase hex.",
        "MODEL_SHA256",
        "&str",
        format!("\"{}\"", l.sha256),
    );
    konst(
        o,
        "CRC-32 trailer of the model file.",
        "MODEL_CRC32",
        "u32",
        format!("{:#010x}", l.crc32),
    );
    konst(
        o,
        "Length of the model file in bytes.",
        "MODEL_FILE_BYTES",
        "usize",
        l.bytes.len().to_string(),
    );
    konst(
        o,
        "Bytes of all tensor payloads (weights, biases, multipliers, shifts, scales, tables).",
        "TENSOR_BYTES",
        "usize",
        tensor_bytes.to_string(),
    );
    konst(
        o,
        "int8 weight bytes of all layers.",
        "WEIGHT_BYTES",
        "usize",
        spec.weight_bytes().to_string(),
    );
    konst(
        o,
        "Multiply-accumulates of one step with a full inbox.",
        "MACS_PER_STEP",
        "usize",
        spec.macs_per_step().to_string(),
    );
}

/// `SPEC`, built at compile time, and the `NO` / `me` helpers its merge table uses.
fn spec_const(o: &mut String, spec: &Spec) {
    let _ = writeln!(o, "    /// The model spec, built at compile time.");
    let _ = writeln!(o, "    #[rustfmt::skip]");
    let _ = writeln!(o, "    #[allow(clippy::approx_constant)]");
    let _ = writeln!(o, "    pub const SPEC: Spec = Spec {{");
    let _ = writeln!(
        o,
        "        map: map_name(*{}),",
        byte_str(spec.map.as_bytes())
    );
    let _ = writeln!(o, "        n_agents: {},", spec.n_agents);
    let _ = writeln!(o, "        n_enemies: {},", spec.n_enemies);
    let _ = writeln!(o, "        obs_dim: {},", spec.obs_dim);
    let _ = writeln!(o, "        ego_dim: {},", spec.ego_dim);
    let _ = writeln!(o, "        n_actions: {},", spec.n_actions);
    let _ = writeln!(o, "        lop_hidden: {},", spec.lop_hidden);
    let _ = writeln!(o, "        z_lop: {},", spec.z_lop);
    let _ = writeln!(o, "        hidden: {},", spec.hidden);
    let _ = writeln!(o, "        heads: {},", spec.heads);
    let _ = writeln!(o, "        head_dim: {},", spec.head_dim);
    let _ = writeln!(o, "        q_hidden: {},", spec.q_hidden);
    let _ = writeln!(o, "        msg_bytes: {},", spec.msg_bytes);
    let bits = match spec.msg_bits {
        MsgBits::Eight => "Eight",
        MsgBits::Four => "Four",
    };
    let _ = writeln!(o, "        msg_bits: MsgBits::{bits},");
    let quant = match spec.quant {
        QuantScheme::Int8V1 => "Int8V1",
        QuantScheme::Int8V2 => "Int8V2",
        QuantScheme::Int8V3 => "Int8V3",
    };
    let _ = writeln!(o, "        quant: QuantScheme::{quant},");
    let _ = writeln!(o, "        msg_clip: clip_table([");
    rows(
        o,
        spec.msg_clip.iter().map(|&x| f32_lit(x)),
        8,
        "            ",
    );
    let _ = writeln!(o, "        ]),");
    let ol = &spec.obs_layout;
    let _ = writeln!(
        o,
        "        obs_layout: ObsLayout {{ enemy_start: {}, enemy_block: {}, \
         ally_start: {}, ally_block: {}, own_start: {}, own_block: {} }},",
        ol.enemy_start, ol.enemy_block, ol.ally_start, ol.ally_block, ol.own_start, ol.own_block
    );
    let _ = writeln!(o, "        merge: merge_table([");
    let off = |v: u16| {
        if v == NO_OBS {
            "NO".to_string()
        } else {
            v.to_string()
        }
    };
    for m in &spec.merge {
        let _ = writeln!(
            o,
            "            me({}, {}, {}, {}),",
            m.unit,
            off(m.other_offset),
            off(m.own_offset),
            f32_lit(m.scale)
        );
    }
    let _ = writeln!(o, "        ]),");
    let _ = writeln!(o, "    }};");
    o.push('\n');
    let _ = writeln!(o, "    /// \"No observation source\" in the merge table.");
    let _ = writeln!(o, "    const NO: u16 = NO_OBS;");
    o.push('\n');
    let _ = writeln!(o, "    /// One merge table entry.");
    let _ = writeln!(
        o,
        "    const fn me(unit: u8, other_offset: u16, own_offset: u16, scale: f32) -> MergeEntry {{"
    );
    let _ = writeln!(o, "        MergeEntry {{");
    let _ = writeln!(o, "            unit,");
    let _ = writeln!(o, "            other_offset,");
    let _ = writeln!(o, "            own_offset,");
    let _ = writeln!(o, "            scale,");
    let _ = writeln!(o, "        }}");
    let _ = writeln!(o, "    }}");
    o.push('\n');
}

/// `ACT`, the activation table, one `ActQuant` per `ActPoint`.
fn act_table(o: &mut String, l: &Loaded<'_>) {
    let _ = writeln!(
        o,
        "    /// Activation quantization (scale, zero point) of the integer path, by `ActPoint`."
    );
    let _ = writeln!(o, "    #[rustfmt::skip]");
    let _ = writeln!(o, "    #[allow(clippy::approx_constant)]");
    let _ = writeln!(o, "    pub const ACT: [ActQuant; {}] = [", ActPoint::COUNT);
    for p in ActPoint::ALL {
        let a = l.model.act(p);
        let _ = writeln!(
            o,
            "        ActQuant {{ scale: {}, zero_point: {} }}, // {p:?}",
            f32_lit(a.scale),
            a.zero_point
        );
    }
    let _ = writeln!(o, "    ];");
}

/// One layer: its `_ROWS` / `_COLS` consts and a `static` per tensor of the layer.
fn layer_tensors(
    o: &mut String,
    tensors: &[TensorInfo<'_>],
    layer: Layer,
    rows_n: usize,
    cols_n: usize,
) {
    let name = screaming(&format!("{layer:?}"));
    o.push('\n');
    let _ = writeln!(o, "    /// `{layer:?}` outputs (rows).");
    let _ = writeln!(o, "    pub const {name}_ROWS: usize = {rows_n};");
    let _ = writeln!(o, "    /// `{layer:?}` inputs (columns).");
    let _ = writeln!(o, "    pub const {name}_COLS: usize = {cols_n};");
    for t in tensors.iter().filter(|t| t.spec.id.layer == layer as u8) {
        tensor_static(o, t, layer, &name);
    }
}

/// The `static` of one tensor of `layer` (`name` is the layer's screaming name), typed by its
/// element type: int8 weights, or i32 / f32 values as little-endian bytes.
fn tensor_static(o: &mut String, t: &TensorInfo<'_>, layer: Layer, name: &str) {
    let ident = tensor_ident(t);
    match t.spec.dtype {
        DType::I8 => {
            let _ = writeln!(
                o,
                "    /// `{layer:?}` int8 weights `[{name}_ROWS][{name}_COLS]`, row-major."
            );
            let _ = writeln!(o, "    #[rustfmt::skip]");
            let _ = writeln!(
                o,
                "    pub static {ident}: [i8; {name}_ROWS * {name}_COLS] = ["
            );
            rows(
                o,
                t.bytes.iter().map(|&b| (b as i8).to_string()),
                20,
                "        ",
            );
            let _ = writeln!(o, "    ];");
        }
        DType::I32 => {
            let _ = writeln!(
                o,
                "    /// `{layer:?}` {} `[{name}_ROWS]`: i32 values as little-endian bytes.",
                part_name(t.spec.id.part).to_lowercase()
            );
            let _ = writeln!(o, "    #[rustfmt::skip]");
            let _ = writeln!(
                o,
                "    pub static {ident}: [u8; {name}_ROWS * 4] = le_i32(&["
            );
            rows(o, i32s(t.bytes).map(|v| v.to_string()), 8, "        ");
            let _ = writeln!(o, "    ]);");
        }
        DType::F32 => {
            let weight = t.spec.id.part == Part::Weight;
            let (shape, len) = if weight {
                (
                    format!("[{name}_ROWS][{name}_COLS], row-major"),
                    format!("{name}_ROWS * {name}_COLS * 4"),
                )
            } else {
                (format!("[{name}_ROWS]"), format!("{name}_ROWS * 4"))
            };
            let _ = writeln!(
                o,
                "    /// `{layer:?}` {} `{shape}`: f32 values as little-endian bytes.",
                part_name(t.spec.id.part).to_lowercase()
            );
            let _ = writeln!(o, "    #[rustfmt::skip]");
            let _ = writeln!(o, "    #[allow(clippy::approx_constant)]");
            let _ = writeln!(o, "    pub static {ident}: [u8; {len}] = le_f32(&[");
            rows(o, f32s(t.bytes).map(f32_lit), 6, "        ");
            let _ = writeln!(o, "    ]);");
        }
    }
}

/// `MODEL`: the model view over the static tensors, one `DenseView` per layer.
fn model_static(o: &mut String, spec: &Spec, tensors: &[TensorInfo<'_>]) {
    o.push('\n');
    let _ = writeln!(
        o,
        "    /// The model view over the static tensors (in flash; no parsing at boot)."
    );
    let _ = writeln!(o, "    #[rustfmt::skip]");
    let _ = writeln!(
        o,
        "    pub static MODEL: Model<'static> = Model::from_static_parts(SPEC, ["
    );
    for (layer, _, _) in spec.layers() {
        let name = screaming(&format!("{layer:?}"));
        let has = |p: Part| {
            tensors
                .iter()
                .any(|t| t.spec.id.layer == layer as u8 && t.spec.id.part == p)
        };
        let field = |p: Part| {
            if has(p) {
                format!("&{name}_{}", part_name(p))
            } else {
                "&[]".to_string()
            }
        };
        // An f32 layer (`LayerPath::Float`) keeps its weights as f32 bytes in `weight_f32`.
        let (weight, weight_f32) = if spec.quant.path(layer) == LayerPath::Float {
            ("&[]".to_string(), format!("&{name}_WEIGHT"))
        } else {
            (format!("&{name}_WEIGHT"), "&[]".to_string())
        };
        let _ = writeln!(
            o,
            "        DenseView {{ rows: {name}_ROWS, cols: {name}_COLS, weight: {weight}, weight_f32: {weight_f32}, bias: {}, multiplier: {}, shift: {}, scale: {} }},",
            field(Part::Bias),
            field(Part::Multiplier),
            field(Part::Shift),
            field(Part::Scale)
        );
    }
    let _ = writeln!(o, "    ], ACT);");
    agent_type(o, spec);
}

/// `SCRATCH_F32`, `SCRATCH_I8` and `CopAgent`: the agent type sized to this model.
fn agent_type(o: &mut String, spec: &Spec) {
    let need = runtime::agent::ScratchSizes::of(spec);
    o.push('\n');
    let _ = writeln!(
        o,
        "    /// f32 scratch this model's agent needs (`runtime::agent::ScratchSizes::of(&SPEC)`)."
    );
    let _ = writeln!(o, "    pub const SCRATCH_F32: usize = {};", need.f32s);
    let _ = writeln!(o, "    /// i8 scratch this model's agent needs.");
    let _ = writeln!(o, "    pub const SCRATCH_I8: usize = {};", need.i8s);
    let _ = writeln!(
        o,
        "    /// i16 scratch this model's agent needs (16-bit activation points, `Int8V2`)."
    );
    let _ = writeln!(o, "    pub const SCRATCH_I16: usize = {};", need.i16s);
    let _ = writeln!(
        o,
        "    /// An agent sized to this model (smaller than the default `Agent`, which holds any"
    );
    let _ = writeln!(
        o,
        "    /// model): `CopAgent::new_sized(&MODEL, index, ego_s0)` or `CopAgent::blank_sized(&MODEL)`."
    );
    let _ = writeln!(
        o,
        "    pub type CopAgent<'m> = Agent<'m, 'static, SCRATCH_F32, SCRATCH_I8, SCRATCH_I16>;"
    );
}
