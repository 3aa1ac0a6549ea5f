//! The model file: one self-describing blob (byte layout in `docs/FORMAT.md`), a writer into a
//! caller's buffer ([`write_model`]) and a validating zero-copy view ([`Model::new_checked`]).
//!
//! Contract (smoltcp style): `Model::new_checked` validates everything once: header, CRC-32,
//! spec, tensor table (kinds, dtypes, dims, offsets, alignment, bounds) and the values the
//! kernels depend on (scales, multipliers, shifts, zero points). If it returned `Ok`, no
//! accessor panics and every slice it hands out has the length the spec implies.

use crate::kernels::{LeF32, LeI32, Values};
use crate::spec::{ActPoint, Layer, LayerPath, QuantScheme, Spec, SpecError};

/// The four magic bytes at offset 0.
pub const MAGIC: [u8; 4] = *b"COPM";
/// The format version this runtime writes and reads.
pub const FORMAT_VERSION: u16 = 1;
/// Header size in bytes.
pub const HEADER_LEN: usize = 32;
/// One tensor table entry in bytes.
pub const ENTRY_LEN: usize = 16;
/// Alignment of the tensor table and of every tensor payload (from the file start).
pub const ALIGN: usize = 16;
/// Upper bound on the spec section (postcard bytes).
pub const MAX_SPEC_LEN: usize = 4096;
/// Number of tensors a [`QuantScheme::Int8V1`] model file holds (see [`tensor_count`]).
pub const TENSOR_COUNT: usize = 45;
/// Number of tensors a [`QuantScheme::Int8V2`] or [`QuantScheme::Int8V3`] model file holds
/// (Q head 1 has no multiplier and shift, Q head 2 no scale).
pub const TENSOR_COUNT_V2: usize = 43;
/// The most tensors a model file of any scheme holds.
pub const MAX_TENSOR_COUNT: usize = TENSOR_COUNT;

/// Number of tensors a model file of `spec` holds (its scheme fixes it).
pub const fn tensor_count(spec: &Spec) -> usize {
    match spec.quant {
        QuantScheme::Int8V1 => TENSOR_COUNT,
        QuantScheme::Int8V2 | QuantScheme::Int8V3 => TENSOR_COUNT_V2,
    }
}
/// Layer code of the activation quantization table (it belongs to no dense layer).
pub const ACT_LAYER: u8 = 0xFF;

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum DType {
    /// Signed 8-bit.
    I8 = 0,
    /// Signed 32-bit little-endian.
    I32 = 1,
    /// IEEE-754 binary32 little-endian.
    F32 = 2,
}

impl DType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            DType::I8 => 1,
            DType::I32 | DType::F32 => 4,
        }
    }
    /// From its file code.
    pub const fn from_code(c: u8) -> Option<DType> {
        match c {
            0 => Some(DType::I8),
            1 => Some(DType::I32),
            2 => Some(DType::F32),
            _ => None,
        }
    }
}

/// Which tensor of a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Part {
    /// int8 weights `[out][in]`, row-major.
    Weight = 0,
    /// Bias: i32 (integer paths, input zero point folded in) or f32 (hybrid path), `[out]`.
    Bias = 1,
    /// Q31 requantization multipliers, i32 `[out]`.
    Multiplier = 2,
    /// Requantization shifts, i32 `[out]` (positive: left).
    Shift = 3,
    /// f32 `[out]`: weight scales (hybrid) or output scales `s_in * s_w` (dequant).
    Scale = 4,
    /// The activation table: f32 `[ActPoint::COUNT][2]` = (scale, zero point) per point.
    Act = 5,
}

/// Identifies one tensor: its layer (or [`ACT_LAYER`]) and part.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorId {
    /// Layer code ([`Layer`] discriminant) or [`ACT_LAYER`].
    pub layer: u8,
    /// Part.
    pub part: Part,
}

/// The expected kind of one tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorSpec {
    /// Which tensor.
    pub id: TensorId,
    /// Element type.
    pub dtype: DType,
    /// `[rows, cols]` (`cols = 1` for vectors).
    pub dims: [u16; 2],
}

impl TensorSpec {
    /// Payload bytes.
    pub fn byte_len(&self) -> usize {
        self.dims[0] as usize * self.dims[1] as usize * self.dtype.size()
    }
}

fn parts(path: LayerPath) -> &'static [(Part, DType)] {
    match path {
        LayerPath::Requant => &[
            (Part::Weight, DType::I8),
            (Part::Bias, DType::I32),
            (Part::Multiplier, DType::I32),
            (Part::Shift, DType::I32),
        ],
        LayerPath::Dequant => &[
            (Part::Weight, DType::I8),
            (Part::Bias, DType::I32),
            (Part::Scale, DType::F32),
        ],
        LayerPath::Hybrid => &[
            (Part::Weight, DType::I8),
            (Part::Scale, DType::F32),
            (Part::Bias, DType::F32),
        ],
        LayerPath::HybridNoBias => &[(Part::Weight, DType::I8), (Part::Scale, DType::F32)],
        LayerPath::Float => &[(Part::Weight, DType::F32), (Part::Bias, DType::F32)],
    }
}

/// The canonical tensor list of a spec, in file order: layers in [`Layer::ALL`] order with
/// their parts, then the activation table. `f` is called once per tensor.
pub fn for_each_tensor(spec: &Spec, mut f: impl FnMut(TensorSpec)) {
    for (layer, out, inp) in spec.layers() {
        for &(part, dtype) in parts(spec.quant.path(layer)) {
            let dims = if part == Part::Weight {
                [out as u16, inp as u16]
            } else {
                [out as u16, 1]
            };
            f(TensorSpec {
                id: TensorId {
                    layer: layer as u8,
                    part,
                },
                dtype,
                dims,
            });
        }
    }
    f(TensorSpec {
        id: TensorId {
            layer: ACT_LAYER,
            part: Part::Act,
        },
        dtype: DType::F32,
        dims: [ActPoint::COUNT as u16, 2],
    });
}

/// Why a model file was rejected. Variants are named by the phase that found the problem.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// Header phase: fewer bytes than the header (or than the header's `file_len`) needs.
    #[error("model file truncated: {got} bytes, need {need}")]
    HeaderTruncated {
        /// Bytes needed.
        need: usize,
        /// Bytes given.
        got: usize,
    },
    /// Header phase: the magic is not `COPM`.
    #[error("not a COP model file (bad magic)")]
    HeaderMagic,
    /// Header phase: a format version this runtime does not read.
    #[error("unsupported model format version {0}")]
    HeaderVersion(u16),
    /// Header phase: a header field is out of range or inconsistent.
    #[error("model header field `{0}` is invalid")]
    HeaderField(&'static str),
    /// Header phase: the buffer is longer than the header's `file_len`.
    #[error("{got} bytes given, the header says the file is {want}")]
    HeaderLength {
        /// Bytes the header declares.
        want: usize,
        /// Bytes given.
        got: usize,
    },
    /// Integrity phase: the CRC-32 trailer does not match the contents.
    #[error("CRC-32 mismatch: stored {stored:#010x}, computed {computed:#010x}")]
    Crc {
        /// CRC stored in the trailer.
        stored: u32,
        /// CRC of the contents.
        computed: u32,
    },
    /// Spec phase: the spec section is not a valid postcard `Spec` (or has trailing bytes).
    #[error("model spec section does not decode")]
    SpecDecode,
    /// Spec phase: the decoded spec breaks a capacity or consistency rule.
    #[error("model spec is invalid: {0}")]
    Spec(SpecError),
    /// Table phase: the table does not hold exactly the tensors the spec implies.
    #[error("tensor table has {got} entries, the spec implies {want}")]
    TableCount {
        /// Entries present.
        got: usize,
        /// Entries expected.
        want: usize,
    },
    /// Table phase: entry `index` has the wrong layer, part, dtype, dims or length.
    #[error("tensor table entry {index} does not match the spec")]
    TableEntry {
        /// Entry index.
        index: usize,
    },
    /// Table phase: entry `index` is misaligned, overlaps its predecessor or runs out of bounds.
    #[error("tensor {index} payload is misaligned, overlapping or out of bounds")]
    TablePlacement {
        /// Entry index.
        index: usize,
    },
    /// Value phase: a scale, multiplier, shift, bias or zero point of entry `index` is out of
    /// range (non-finite, negative scale, shift outside -31..=30, ...).
    #[error("tensor {index} holds an out-of-range value")]
    Value {
        /// Entry index.
        index: usize,
    },
}

/// Why [`write_model`] failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum WriteError {
    /// The spec is invalid.
    #[error("spec is invalid: {0}")]
    Spec(SpecError),
    /// The spec does not serialize within [`MAX_SPEC_LEN`].
    #[error("spec does not serialize")]
    SpecEncode,
    /// The tensor source had no data for tensor `index`, or data of the wrong length.
    #[error("tensor {index} is missing or has the wrong length")]
    Tensor {
        /// Index in the canonical list.
        index: usize,
    },
    /// The output buffer is too small.
    #[error("output buffer of {got} bytes, the model needs {need}")]
    BufferTooSmall {
        /// Bytes needed.
        need: usize,
        /// Bytes given.
        got: usize,
    },
}

const fn crc_table() -> [u32; 16] {
    let mut t = [0u32; 16];
    let mut i = 0;
    while i < 16 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 4 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}
const CRC_TABLE: [u32; 16] = crc_table();

/// CRC-32 (ISO-HDLC / zlib: reflected polynomial 0xEDB88320, init and final xor 0xFFFFFFFF),
/// nibble-table implementation. `crc32(b"123456789") == 0xCBF43926`.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= b as u32;
        c = (c >> 4) ^ CRC_TABLE[(c & 0xf) as usize];
        c = (c >> 4) ^ CRC_TABLE[(c & 0xf) as usize];
    }
    !c
}

const fn align_up(x: usize) -> usize {
    (x + ALIGN - 1) & !(ALIGN - 1)
}

fn rd_u16(b: &[u8], at: usize) -> u16 {
    let mut a = [0u8; 2];
    if let Some(s) = b.get(at..at + 2) {
        a.copy_from_slice(s);
    }
    u16::from_le_bytes(a)
}

fn rd_u32(b: &[u8], at: usize) -> u32 {
    let mut a = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        a.copy_from_slice(s);
    }
    u32::from_le_bytes(a)
}

/// Bytes a model file of `spec` takes (`None` if the spec does not serialize).
pub fn model_len(spec: &Spec) -> Option<usize> {
    let mut buf = [0u8; MAX_SPEC_LEN];
    let spec_len = postcard::to_slice(spec, &mut buf).ok()?.len();
    Some(layout(spec, spec_len).1)
}

/// (table offset, file length) for a spec section of `spec_len` bytes.
fn layout(spec: &Spec, spec_len: usize) -> (usize, usize) {
    let table = align_up(HEADER_LEN + spec_len);
    let mut at = align_up(table + tensor_count(spec) * ENTRY_LEN);
    let mut end = at;
    for_each_tensor(spec, |t| {
        end = at + t.byte_len();
        at = align_up(end);
    });
    (table, end.next_multiple_of(4) + 4)
}

/// Writes a model file for `spec` into `out` and returns its length. `tensor(index, spec)` gives
/// the little-endian payload of each tensor of the canonical list ([`for_each_tensor`]).
pub fn write_model<'t>(
    spec: &Spec,
    mut tensor: impl FnMut(usize, &TensorSpec) -> Option<&'t [u8]>,
    out: &mut [u8],
) -> Result<usize, WriteError> {
    spec.validate().map_err(WriteError::Spec)?;
    let mut spec_buf = [0u8; MAX_SPEC_LEN];
    let spec_len = postcard::to_slice(spec, &mut spec_buf)
        .map_err(|_| WriteError::SpecEncode)?
        .len();
    let (table, file_len) = layout(spec, spec_len);
    if out.len() < file_len {
        return Err(WriteError::BufferTooSmall {
            need: file_len,
            got: out.len(),
        });
    }
    let out = &mut out[..file_len];
    out.iter_mut().for_each(|b| *b = 0);
    out[0..4].copy_from_slice(&MAGIC);
    out[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    out[6..8].copy_from_slice(&(HEADER_LEN as u16).to_le_bytes());
    out[8..12].copy_from_slice(&(file_len as u32).to_le_bytes());
    out[12..16].copy_from_slice(&(HEADER_LEN as u32).to_le_bytes());
    out[16..20].copy_from_slice(&(spec_len as u32).to_le_bytes());
    out[20..24].copy_from_slice(&(table as u32).to_le_bytes());
    out[24..28].copy_from_slice(&(tensor_count(spec) as u32).to_le_bytes());
    out[HEADER_LEN..HEADER_LEN + spec_len].copy_from_slice(&spec_buf[..spec_len]);
    let mut at = align_up(table + tensor_count(spec) * ENTRY_LEN);
    let mut index = 0usize;
    let mut failed = None;
    for_each_tensor(spec, |t| {
        if failed.is_some() {
            return;
        }
        let len = t.byte_len();
        match tensor(index, &t) {
            Some(data) if data.len() == len => {
                let e = table + index * ENTRY_LEN;
                out[e] = t.id.layer;
                out[e + 1] = t.id.part as u8;
                out[e + 2] = t.dtype as u8;
                out[e + 4..e + 6].copy_from_slice(&t.dims[0].to_le_bytes());
                out[e + 6..e + 8].copy_from_slice(&t.dims[1].to_le_bytes());
                out[e + 8..e + 12].copy_from_slice(&(at as u32).to_le_bytes());
                out[e + 12..e + 16].copy_from_slice(&(len as u32).to_le_bytes());
                out[at..at + len].copy_from_slice(data);
                at = align_up(at + len);
            }
            _ => failed = Some(index),
        }
        index += 1;
    });
    if let Some(index) = failed {
        return Err(WriteError::Tensor { index });
    }
    let crc = crc32(&out[..file_len - 4]);
    out[file_len - 4..].copy_from_slice(&crc.to_le_bytes());
    Ok(file_len)
}

/// A dense layer's tensors borrowed from the model file.
#[derive(Clone, Copy, Debug, Default)]
pub struct DenseView<'a> {
    /// Output size.
    pub rows: usize,
    /// Input size.
    pub cols: usize,
    /// int8 weights `[rows][cols]` (empty for an f32 layer).
    pub weight: &'a [i8],
    /// f32 weight bytes `[rows][cols]`, little-endian (only an f32 layer,
    /// [`LayerPath::Float`]; empty otherwise).
    pub weight_f32: &'a [u8],
    /// Bias bytes (i32 or f32 by the layer's path; empty when the layer has none).
    pub bias: &'a [u8],
    /// Multiplier bytes (i32; requant layers).
    pub multiplier: &'a [u8],
    /// Shift bytes (i32; requant layers).
    pub shift: &'a [u8],
    /// Scale bytes (f32; hybrid and dequant layers).
    pub scale: &'a [u8],
}

impl<'a> DenseView<'a> {
    /// Bias as i32s.
    pub fn bias_i32(&self) -> LeI32<'a> {
        LeI32(self.bias)
    }
    /// Bias as f32s.
    pub fn bias_f32(&self) -> LeF32<'a> {
        LeF32(self.bias)
    }
    /// Weights of an f32 layer.
    pub fn weight_f32(&self) -> LeF32<'a> {
        LeF32(self.weight_f32)
    }
    /// Multipliers.
    pub fn multiplier(&self) -> LeI32<'a> {
        LeI32(self.multiplier)
    }
    /// Shifts.
    pub fn shift(&self) -> LeI32<'a> {
        LeI32(self.shift)
    }
    /// Scales.
    pub fn scale(&self) -> LeF32<'a> {
        LeF32(self.scale)
    }
}

/// One tensor table entry of a validated model.
#[derive(Clone, Copy, Debug)]
pub struct TensorInfo<'a> {
    /// What it is.
    pub spec: TensorSpec,
    /// Offset of its payload from the file start.
    pub offset: usize,
    /// Its payload bytes.
    pub bytes: &'a [u8],
}

/// Activation quantization of one point: `x = (q - zero_point) * scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActQuant {
    /// Scale (> 0).
    pub scale: f32,
    /// Zero point (-128..=127; -32768..=32767 for a wide point, [`QuantScheme::wide`]).
    pub zero_point: i32,
}

/// A validated, zero-copy view of a model file.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    spec: Spec,
    bytes: &'a [u8],
    table: usize,
    layers: [DenseView<'a>; Layer::COUNT],
    act: [ActQuant; ActPoint::COUNT],
}

pub(crate) fn as_i8(b: &[u8]) -> &[i8] {
    // SAFETY: i8 and u8 have the same size (1) and alignment (1) and every bit pattern is a
    // valid i8, so the same memory reinterpreted with the same length and lifetime is sound.
    unsafe { core::slice::from_raw_parts(b.as_ptr() as *const i8, b.len()) }
}

/// Checks the values of one tensor (the `index`-th of the table) and stores its slice in
/// `layers` / `act`: shared by the parser and [`crate::model_static`].
pub(crate) fn attach_tensor<'a>(
    quant: QuantScheme,
    index: usize,
    t: &TensorSpec,
    data: &'a [u8],
    layers: &mut [DenseView<'a>; Layer::COUNT],
    act: &mut [ActQuant; ActPoint::COUNT],
) -> Result<(), ModelError> {
    let bad = ModelError::Value { index };
    let n = t.dims[0] as usize * t.dims[1] as usize;
    if t.id.layer == ACT_LAYER {
        let v = LeF32(data);
        for ((p, slot), point) in act.iter_mut().enumerate().zip(ActPoint::ALL) {
            let scale = v.at(2 * p);
            let zp = v.at(2 * p + 1);
            let scale_ok = scale.is_finite() && scale > 0.0;
            let (lo, hi) = quant.range(point);
            let zp_ok = (lo as f32..=hi as f32).contains(&zp) && zp as i32 as f32 == zp;
            if !(scale_ok && zp_ok) {
                return Err(bad);
            }
            *slot = ActQuant {
                scale,
                zero_point: zp as i32,
            };
        }
        return Ok(());
    }
    let layer = Layer::from_code(t.id.layer).ok_or(bad)?;
    let path = quant.path(layer);
    let view = &mut layers[layer as usize];
    let finite = |data: &[u8]| (0..data.len() / 4).all(|i| LeF32(data).at(i).is_finite());
    match t.id.part {
        Part::Weight => {
            view.rows = t.dims[0] as usize;
            view.cols = t.dims[1] as usize;
            if path == LayerPath::Float {
                if !finite(data) {
                    return Err(bad);
                }
                view.weight_f32 = data;
            } else {
                view.weight = as_i8(data);
            }
        }
        Part::Bias => {
            if matches!(path, LayerPath::Hybrid | LayerPath::Float) && !finite(data) {
                return Err(bad);
            }
            view.bias = data;
        }
        Part::Multiplier => {
            if (0..n).any(|i| LeI32(data).at(i) < 0) {
                return Err(bad);
            }
            view.multiplier = data;
        }
        Part::Shift => {
            if (0..n).any(|i| !(-31..=30).contains(&LeI32(data).at(i))) {
                return Err(bad);
            }
            view.shift = data;
        }
        Part::Scale => {
            if (0..n).any(|i| {
                let s = LeF32(data).at(i);
                !(s.is_finite() && s >= 0.0)
            }) {
                return Err(bad);
            }
            view.scale = data;
        }
        Part::Act => return Err(bad),
    }
    Ok(())
}

impl<'a> Model<'a> {
    /// Validates `bytes` (exactly one model file) and returns a view borrowing them.
    pub fn new_checked(bytes: &'a [u8]) -> Result<Model<'a>, ModelError> {
        // Header phase.
        if bytes.len() < HEADER_LEN + 4 {
            return Err(ModelError::HeaderTruncated {
                need: HEADER_LEN + 4,
                got: bytes.len(),
            });
        }
        if bytes[0..4] != MAGIC {
            return Err(ModelError::HeaderMagic);
        }
        let version = rd_u16(bytes, 4);
        if version != FORMAT_VERSION {
            return Err(ModelError::HeaderVersion(version));
        }
        if rd_u16(bytes, 6) as usize != HEADER_LEN {
            return Err(ModelError::HeaderField("header_len"));
        }
        let file_len = rd_u32(bytes, 8) as usize;
        if file_len < HEADER_LEN + 4 || !file_len.is_multiple_of(4) {
            return Err(ModelError::HeaderField("file_len"));
        }
        if bytes.len() < file_len {
            return Err(ModelError::HeaderTruncated {
                need: file_len,
                got: bytes.len(),
            });
        }
        if bytes.len() > file_len {
            return Err(ModelError::HeaderLength {
                want: file_len,
                got: bytes.len(),
            });
        }
        if rd_u32(bytes, 12) as usize != HEADER_LEN {
            return Err(ModelError::HeaderField("spec_offset"));
        }
        let spec_len = rd_u32(bytes, 16) as usize;
        if spec_len == 0 || spec_len > MAX_SPEC_LEN {
            return Err(ModelError::HeaderField("spec_len"));
        }
        let table = rd_u32(bytes, 20) as usize;
        if table != align_up(HEADER_LEN + spec_len) {
            return Err(ModelError::HeaderField("table_offset"));
        }
        let count = rd_u32(bytes, 24) as usize;
        if rd_u32(bytes, 28) != 0 {
            return Err(ModelError::HeaderField("reserved"));
        }
        let body_end = file_len - 4;
        // Integrity phase.
        let stored = rd_u32(bytes, body_end);
        let computed = crc32(&bytes[..body_end]);
        if stored != computed {
            return Err(ModelError::Crc { stored, computed });
        }
        // Spec phase.
        let spec_bytes = bytes
            .get(HEADER_LEN..HEADER_LEN + spec_len)
            .ok_or(ModelError::HeaderField("spec_len"))?;
        let (spec, rest) =
            postcard::take_from_bytes::<Spec>(spec_bytes).map_err(|_| ModelError::SpecDecode)?;
        if !rest.is_empty() {
            return Err(ModelError::SpecDecode);
        }
        spec.validate().map_err(ModelError::Spec)?;
        // Table phase.
        let want_count = tensor_count(&spec);
        if count != want_count {
            return Err(ModelError::TableCount {
                got: count,
                want: want_count,
            });
        }
        let table_end = table + want_count * ENTRY_LEN;
        if table_end > body_end {
            return Err(ModelError::HeaderTruncated {
                need: table_end + 4,
                got: bytes.len(),
            });
        }
        let mut model = Model {
            spec,
            bytes,
            table,
            layers: [DenseView::default(); Layer::COUNT],
            act: [ActQuant {
                scale: 1.0,
                zero_point: 0,
            }; ActPoint::COUNT],
        };
        let mut index = 0usize;
        let mut prev_end = table_end;
        let mut err = None;
        let spec_copy = model.spec.clone();
        for_each_tensor(&spec_copy, |want| {
            if err.is_some() {
                return;
            }
            let e = table + index * ENTRY_LEN;
            let got_dims = [rd_u16(bytes, e + 4), rd_u16(bytes, e + 6)];
            let offset = rd_u32(bytes, e + 8) as usize;
            let len = rd_u32(bytes, e + 12) as usize;
            if bytes[e] != want.id.layer
                || bytes[e + 1] != want.id.part as u8
                || DType::from_code(bytes[e + 2]) != Some(want.dtype)
                || bytes[e + 3] != 0
                || got_dims != want.dims
                || len != want.byte_len()
            {
                err = Some(ModelError::TableEntry { index });
                return;
            }
            if !offset.is_multiple_of(ALIGN)
                || offset < prev_end
                || offset.checked_add(len).is_none_or(|end| end > body_end)
            {
                err = Some(ModelError::TablePlacement { index });
                return;
            }
            prev_end = offset + len;
            let data = &bytes[offset..offset + len];
            if let Err(e) = attach_tensor(
                spec_copy.quant,
                index,
                &want,
                data,
                &mut model.layers,
                &mut model.act,
            ) {
                err = Some(e);
            }
            index += 1;
        });
        if let Some(e) = err {
            return Err(e);
        }
        Ok(model)
    }

    /// The model's spec.
    pub fn spec(&self) -> &Spec {
        &self.spec
    }

    /// The whole file.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// A dense layer's tensors.
    pub fn layer(&self, layer: Layer) -> &DenseView<'a> {
        &self.layers[layer as usize]
    }

    /// The activation quantization of one integer-path point.
    pub fn act(&self, point: ActPoint) -> ActQuant {
        self.act[point as usize]
    }

    /// The tensor table, in file order.
    pub fn tensors(&self) -> impl Iterator<Item = TensorInfo<'a>> + '_ {
        let bytes = self.bytes;
        let table = self.table;
        let mut list = [None; MAX_TENSOR_COUNT];
        let mut i = 0;
        for_each_tensor(&self.spec, |t| {
            if let Some(slot) = list.get_mut(i) {
                *slot = Some(t);
            }
            i += 1;
        });
        list.into_iter().enumerate().filter_map(move |(i, t)| {
            let t = t?;
            let e = table + i * ENTRY_LEN;
            let offset = rd_u32(bytes, e + 8) as usize;
            let data = bytes.get(offset..offset + t.byte_len())?;
            Some(TensorInfo {
                spec: t,
                offset,
                bytes: data,
            })
        })
    }

    /// Sum of all tensor payload bytes (weights, biases, scales, tables).
    pub fn tensor_bytes(&self) -> usize {
        self.tensors().map(|t| t.bytes.len()).sum()
    }
}

/// Construction from parts validated ahead of time (generated source, `model_static`).
impl<'a> Model<'a> {
    /// Builds a view from a spec, the dense layers' tensors (indexed by [`Layer`] code) and the
    /// activation table, with no parsing and no checks. It is a `const fn`, so a generated
    /// model can be a `static` that lives in flash and costs nothing at boot.
    ///
    /// The parts must describe a valid model: the ones `cop-codegen` emits from a file that
    /// passed [`Model::new_checked`], or the output of
    /// [`model_static::from_parts`](crate::model_static::from_parts), which checks them. Parts
    /// of the wrong length make the agent panic on a slice index, never read out of bounds.
    /// Such a model has no file: [`Model::bytes`] is empty and [`Model::tensors`] yields
    /// nothing.
    pub const fn from_static_parts(
        spec: Spec,
        layers: [DenseView<'a>; Layer::COUNT],
        act: [ActQuant; ActPoint::COUNT],
    ) -> Model<'a> {
        Model {
            spec,
            bytes: &[],
            table: 0,
            layers,
            act,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn tensor_count_matches_the_canonical_list() {
        let spec = crate::spec::spec_1o_10b(8, crate::spec::MsgBits::Eight, 1.0);
        let mut n = 0;
        for_each_tensor(&spec, |_| n += 1);
        assert_eq!(n, TENSOR_COUNT);
        let v2 = Spec {
            quant: QuantScheme::Int8V2,
            ..spec
        };
        let mut n = 0;
        for_each_tensor(&v2, |_| n += 1);
        assert_eq!(n, TENSOR_COUNT_V2);
        assert_eq!(tensor_count(&v2), TENSOR_COUNT_V2);
    }
}
