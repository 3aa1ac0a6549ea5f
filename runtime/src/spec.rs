//! The model spec: every dimension of the COP agent architecture, shared by the runtime (which
//! checks a loaded model against it) and the trainer (which builds and exports from it).
//!
//! A [`Spec`] is plain data (`Clone`, `PartialEq`, serde `Serialize`/`Deserialize`), usable from
//! `std` code as is. [`Spec::validate`] checks every run-time dimension against the compile-time
//! capacities below once, at load; after that every buffer index in the runtime is in range.

use heapless::{String, Vec};
use serde::{Deserialize, Serialize};

/// Most agents (allies) a model may describe.
pub const MAX_AGENTS: usize = 16;
/// Most enemies a model may describe.
pub const MAX_ENEMIES: usize = 16;
/// Most unit slots in the egocentric state (allies + enemies).
pub const MAX_UNITS: usize = MAX_AGENTS + MAX_ENEMIES;
/// Largest observation vector.
pub const MAX_OBS: usize = 128;
/// Largest egocentric state vector (the COP).
pub const MAX_EGO: usize = 128;
/// Largest number of actions.
pub const MAX_ACTIONS: usize = 32;
/// GRU hidden size capacity (the architecture uses exactly 64).
pub const MAX_HIDDEN: usize = 64;
/// LOP autoencoder hidden width capacity (the architecture uses 64).
pub const MAX_LOP_HIDDEN: usize = 64;
/// LOP latent (`z_lop`) capacity (the architecture uses 32).
pub const MAX_Z_LOP: usize = 32;
/// Q head hidden width capacity (the architecture uses 64).
pub const MAX_Q_HIDDEN: usize = 64;
/// Largest message payload in bytes.
pub const MAX_MSG_BYTES: usize = 32;
/// Most message elements (32 bytes at 4 bits).
pub const MAX_MSG_ELEMS: usize = MAX_MSG_BYTES * 2;
/// Largest message clip `c_k` a spec may carry (`1e6`).
///
/// The codec computes `2 c_k` and `(x + c_k) / (2 c_k)` in f32, which overflow to infinity (and
/// decode to NaN) for `c_k` above `f32::MAX / 2`; the decoded values then feed the attention
/// layers as f32. Learned clips are O(1) (they start at 1), so `1e6` leaves six orders of
/// magnitude of headroom while keeping every intermediate far from overflow.
pub const MAX_MSG_CLIP: f32 = 1.0e6;
/// Most attention heads.
pub const MAX_HEADS: usize = 4;
/// Largest attention head dimension.
pub const MAX_HEAD_DIM: usize = 32;
/// Largest attention output (`z_cop`) dimension, heads x head dim.
pub const MAX_COP_DIM: usize = MAX_HEADS * MAX_HEAD_DIM;
/// Largest GRU input `[z_lop, z_cop, onehot(a)]`.
pub const MAX_GRU_IN: usize = MAX_Z_LOP + MAX_COP_DIM + MAX_ACTIONS;
/// Largest Q head input `[cop, h]`.
pub const MAX_Q_IN: usize = MAX_EGO + MAX_HIDDEN;
/// Largest input of any dense layer (also the hybrid kernel's input scratch size).
pub const MAX_LAYER_IN: usize = MAX_Q_IN;
/// Most messages one agent can hold in its inbox (one per teammate).
pub const MAX_INBOX: usize = MAX_AGENTS - 1;
/// Longest map name in bytes.
pub const MAX_MAP_NAME: usize = 32;
/// Marker for "this ego dimension has no observation source".
pub const NO_OBS: u16 = u16::MAX;

/// Bits per message element.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MsgBits {
    /// One element per byte.
    Eight,
    /// Two elements per byte: element `2i` in the low nibble of byte `i`, `2i + 1` in the high.
    Four,
}

impl MsgBits {
    /// The bit width (8 or 4).
    pub const fn bits(self) -> u32 {
        match self {
            MsgBits::Eight => 8,
            MsgBits::Four => 4,
        }
    }
    /// The widest code, `2^bits - 1` (255 or 15).
    pub const fn max_code(self) -> u32 {
        (1 << self.bits()) - 1
    }
    /// From a bit count (8 or 4).
    pub const fn from_bits(bits: u32) -> Option<Self> {
        match bits {
            8 => Some(MsgBits::Eight),
            4 => Some(MsgBits::Four),
            _ => None,
        }
    }
}

/// The quantization scheme of a model file. One per format revision; each layer's path is fixed
/// by the scheme (see `docs/RUNTIME.md`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum QuantScheme {
    /// int8 symmetric per-output-channel weights everywhere. Integer path (int8 activations with
    /// per-tensor scale and zero point, Q31 requantization): LOP encoder and decoder, Q head
    /// (its last layer dequantizes the int32 accumulators to f32 Q-values). Hybrid path (f32
    /// activations, quantized to int8 on the fly per call, int8 weights): attention q/k/v, GRU,
    /// initial-state encoder, state decoder, message encoder.
    #[default]
    Int8V1,
    /// [`QuantScheme::Int8V1`] with a wide Q head and a wide `z_lop` (what `cop-train export`
    /// writes by default; `docs/RUNTIME.md` has the measurements behind it): the points
    /// [`ActPoint::ZLop`] and [`ActPoint::QIn`] are int16 (scale and zero point on the int16
    /// grid; LOP encoder 2 requantizes to int16, LOP decoder 1 and Q head 1 read int16 inputs
    /// against int8 weights with int32 accumulation), Q head 1 dequantizes its accumulators to
    /// f32 (ReLU in f32; the point [`ActPoint::Q1`] is unused and stored as scale 1, zero
    /// point 0), and Q head 2 is a plain f32 layer (f32 weights and bias: 4 bytes per weight
    /// for its `actions x q_hidden` weights). The rest is as in `Int8V1`.
    Int8V2,
    /// [`QuantScheme::Int8V2`] with the whole LOP autoencoder on the int16 grid: the points
    /// [`ActPoint::Obs`], [`ActPoint::LopEnc1`], [`ActPoint::LopDec1`] and
    /// [`ActPoint::ObsHat`] are int16 too (every LOP layer reads int16 against int8 weights
    /// and requantizes to int16). Same tensors and layer paths as `Int8V2`; the i16 arena
    /// grows by `2 (obs + lop_hidden)` elements and the i8 arena shrinks by as many.
    Int8V3,
}

impl QuantScheme {
    /// The numeric path of `layer` under this scheme.
    pub const fn path(self, layer: Layer) -> LayerPath {
        match (self, layer) {
            (QuantScheme::Int8V2 | QuantScheme::Int8V3, Layer::Q1) => LayerPath::Dequant,
            (QuantScheme::Int8V2 | QuantScheme::Int8V3, Layer::Q2) => LayerPath::Float,
            _ => layer.path(),
        }
    }

    /// True when activation point `p` is int16 under this scheme (else int8).
    pub const fn wide(self, p: ActPoint) -> bool {
        match self {
            QuantScheme::Int8V1 => false,
            QuantScheme::Int8V2 => matches!(p, ActPoint::ZLop | ActPoint::QIn),
            QuantScheme::Int8V3 => !matches!(p, ActPoint::Q1),
        }
    }

    /// True when activation point `p` is computed under this scheme (`Int8V2` and `Int8V3`
    /// have no `Q1` point: Q head 1 outputs f32).
    pub const fn uses(self, p: ActPoint) -> bool {
        !matches!(
            (self, p),
            (QuantScheme::Int8V2 | QuantScheme::Int8V3, ActPoint::Q1)
        )
    }

    /// The integer range of point `p`: `(-128, 127)` or, for a wide point, `(-32768, 32767)`.
    pub const fn range(self, p: ActPoint) -> (i32, i32) {
        if self.wide(p) {
            (i16::MIN as i32, i16::MAX as i32)
        } else {
            (i8::MIN as i32, i8::MAX as i32)
        }
    }
}

/// Where a unit's observation block lives, in SMAC's layout (enemies, other allies, own).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObsLayout {
    /// First index of enemy 0's block.
    pub enemy_start: u16,
    /// Width of one enemy block.
    pub enemy_block: u16,
    /// First index of the first other ally's block.
    pub ally_start: u16,
    /// Width of one other-ally block.
    pub ally_block: u16,
    /// First index of the agent's own block.
    pub own_start: u16,
    /// Width of the own block.
    pub own_block: u16,
}

impl ObsLayout {
    /// The observation block `(start, width, own)` of unit slot `u` in agent `me`'s
    /// observation, for `n_agents` allies: the own block for `u == me`, other-ally block `u`
    /// (`u < me`) or `u - 1` (`me < u < n_agents`), enemy block `u - n_agents` otherwise. The
    /// one definition of the block rule (the agent's visibility and merge, the float reference,
    /// the world adapter and the trainer read it).
    #[inline]
    pub fn block(&self, me: usize, u: usize, n_agents: usize) -> (usize, usize, bool) {
        if u == me {
            (self.own_start as usize, self.own_block as usize, true)
        } else if u < n_agents {
            let slot = if u < me { u } else { u - 1 };
            let w = self.ally_block as usize;
            (self.ally_start as usize + slot * w, w, false)
        } else {
            let w = self.enemy_block as usize;
            (self.enemy_start as usize + (u - n_agents) * w, w, false)
        }
    }
}

/// One egocentric state dimension of the COP merge table.
///
/// Unit slots are allies `0..n_agents` then enemies. For agent `i` and ally slot `j != i` the
/// obs block is other-ally block `j` (if `j < i`) or `j - 1`; for `j == i` the own block; for
/// enemy `e` enemy block `e`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MergeEntry {
    /// The unit slot this dimension belongs to.
    pub unit: u8,
    /// Offset inside an enemy or other-ally block, or [`NO_OBS`].
    pub other_offset: u16,
    /// Offset inside the own block, or [`NO_OBS`].
    pub own_offset: u16,
    /// `cop[k] = scale * obs_hat[block + offset]` when the unit is visible.
    pub scale: f32,
}

/// [`MergeEntry::other_offset`] / [`MergeEntry::own_offset`] as stored in a [`MergeTable`]:
/// the offset itself below [`MERGE_OFF_BAD`], [`MERGE_NO_OBS`] for [`NO_OBS`].
pub const MERGE_NO_OBS: u8 = u8::MAX;
/// A stored offset that was neither [`NO_OBS`] nor below 254: no valid spec has one (block
/// widths are at most [`MAX_OBS`]), so [`Spec::validate`] rejects it
/// ([`SpecError::MergeEntry`]); it serializes as 254.
pub const MERGE_OFF_BAD: u8 = u8::MAX - 1;

const fn off_to_u8(off: u16) -> u8 {
    if off == NO_OBS {
        MERGE_NO_OBS
    } else if off < MERGE_OFF_BAD as u16 {
        off as u8
    } else {
        MERGE_OFF_BAD
    }
}

const fn off_from_u8(off: u8) -> u16 {
    if off == MERGE_NO_OBS {
        NO_OBS
    } else {
        off as u16
    }
}

/// The COP merge table, one [`MergeEntry`] per ego dimension, stored compactly: one byte per
/// unit and offset, one f32 per scale, in separate arrays (900 bytes at the capacity of
/// [`MAX_EGO`] entries, against 1,544 for a `heapless::Vec<MergeEntry, MAX_EGO>`: 12 bytes an
/// entry with padding, plus the length). Valid offsets are below the block widths, so below
/// [`MAX_OBS`] = 128, and fit a byte; [`NO_OBS`] is stored as [`MERGE_NO_OBS`]; an offset
/// of 254 or more (never valid) as [`MERGE_OFF_BAD`], which [`Spec::validate`] rejects.
///
/// On the wire (serde, postcard) it is exactly a sequence of [`MergeEntry`], the form of a
/// `heapless::Vec<MergeEntry, MAX_EGO>`: model files are unchanged. Entries are read by value
/// ([`MergeTable::iter`], [`MergeTable::get`]), or as the raw arrays on the agent's hot path.
#[derive(Clone)]
pub struct MergeTable {
    len: u8,
    unit: [u8; MAX_EGO],
    other: [u8; MAX_EGO],
    own: [u8; MAX_EGO],
    scale: [f32; MAX_EGO],
}

impl MergeTable {
    /// An empty table.
    pub const fn new() -> Self {
        MergeTable {
            len: 0,
            unit: [0; MAX_EGO],
            other: [0; MAX_EGO],
            own: [0; MAX_EGO],
            scale: [0.0; MAX_EGO],
        }
    }

    /// The table of `S <= MAX_EGO` entries (const: the generated models' `static`s). Fails
    /// to compile (const evaluation panics) if `S > MAX_EGO`.
    pub const fn from_array<const S: usize>(entries: [MergeEntry; S]) -> Self {
        assert!(S <= MAX_EGO, "merge table longer than MAX_EGO");
        let mut t = MergeTable::new();
        let mut i = 0;
        while i < S {
            t.unit[i] = entries[i].unit;
            t.other[i] = off_to_u8(entries[i].other_offset);
            t.own[i] = off_to_u8(entries[i].own_offset);
            t.scale[i] = entries[i].scale;
            i += 1;
        }
        t.len = S as u8;
        t
    }

    /// Number of entries.
    pub const fn len(&self) -> usize {
        self.len as usize
    }

    /// True when empty.
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Appends an entry; gives it back when the table is full ([`MAX_EGO`] entries).
    pub fn push(&mut self, e: MergeEntry) -> Result<(), MergeEntry> {
        let k = self.len();
        if k >= MAX_EGO {
            return Err(e);
        }
        self.len += 1;
        self.set(k, e);
        Ok(())
    }

    /// Replaces entry `k` (ignored past the end).
    pub fn set(&mut self, k: usize, e: MergeEntry) {
        if k < self.len() {
            self.unit[k] = e.unit;
            self.other[k] = off_to_u8(e.other_offset);
            self.own[k] = off_to_u8(e.own_offset);
            self.scale[k] = e.scale;
        }
    }

    /// Entry `k` (offsets as `u16`, [`NO_OBS`] restored).
    pub fn get(&self, k: usize) -> Option<MergeEntry> {
        (k < self.len()).then(|| MergeEntry {
            unit: self.unit[k],
            other_offset: off_from_u8(self.other[k]),
            own_offset: off_from_u8(self.own[k]),
            scale: self.scale[k],
        })
    }

    /// The entries in order, by value.
    pub fn iter(&self) -> MergeIter<'_> {
        MergeIter {
            table: self,
            range: 0..self.len(),
        }
    }

    /// Unit slot per entry.
    pub fn units(&self) -> &[u8] {
        &self.unit[..self.len()]
    }

    /// Other-block offset per entry, as stored ([`MERGE_NO_OBS`] for none).
    pub fn other_offsets(&self) -> &[u8] {
        &self.other[..self.len()]
    }

    /// Own-block offset per entry, as stored ([`MERGE_NO_OBS`] for none).
    pub fn own_offsets(&self) -> &[u8] {
        &self.own[..self.len()]
    }

    /// Scale per entry.
    pub fn scales(&self) -> &[f32] {
        &self.scale[..self.len()]
    }
}

impl Default for MergeTable {
    fn default() -> Self {
        MergeTable::new()
    }
}

impl PartialEq for MergeTable {
    fn eq(&self, other: &Self) -> bool {
        self.len == other.len && self.iter().eq(other.iter())
    }
}

impl core::fmt::Debug for MergeTable {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

/// Iterator over a [`MergeTable`]'s entries, by value.
#[derive(Clone, Debug)]
pub struct MergeIter<'t> {
    table: &'t MergeTable,
    range: core::ops::Range<usize>,
}

impl Iterator for MergeIter<'_> {
    type Item = MergeEntry;
    fn next(&mut self) -> Option<MergeEntry> {
        self.range.next().and_then(|k| self.table.get(k))
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        self.range.size_hint()
    }
}

impl DoubleEndedIterator for MergeIter<'_> {
    fn next_back(&mut self) -> Option<MergeEntry> {
        self.range.next_back().and_then(|k| self.table.get(k))
    }
}

impl ExactSizeIterator for MergeIter<'_> {}

impl<'t> IntoIterator for &'t MergeTable {
    type Item = MergeEntry;
    type IntoIter = MergeIter<'t>;
    fn into_iter(self) -> MergeIter<'t> {
        self.iter()
    }
}

impl FromIterator<MergeEntry> for MergeTable {
    /// Collects up to [`MAX_EGO`] entries (the rest are dropped).
    fn from_iter<I: IntoIterator<Item = MergeEntry>>(iter: I) -> Self {
        let mut t = MergeTable::new();
        for e in iter {
            if t.push(e).is_err() {
                break;
            }
        }
        t
    }
}

impl<const N: usize> From<Vec<MergeEntry, N>> for MergeTable {
    /// The first [`MAX_EGO`] entries.
    fn from(v: Vec<MergeEntry, N>) -> Self {
        v.into_iter().collect()
    }
}

impl Serialize for MergeTable {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_seq(self.iter())
    }
}

impl<'de> Deserialize<'de> for MergeTable {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = MergeTable;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                write!(f, "a sequence of at most {MAX_EGO} merge entries")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<MergeTable, A::Error> {
                let mut t = MergeTable::new();
                while let Some(e) = seq.next_element::<MergeEntry>()? {
                    if t.push(e).is_err() {
                        return Err(serde::de::Error::invalid_length(t.len() + 1, &self));
                    }
                }
                Ok(t)
            }
        }
        deserializer.deserialize_seq(V)
    }
}

/// Every dimension of one COP model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spec {
    /// Map name (for humans and for refusing the wrong model).
    pub map: String<MAX_MAP_NAME>,
    /// Allies (agents) N.
    pub n_agents: u8,
    /// Enemies.
    pub n_enemies: u8,
    /// Observation size O.
    pub obs_dim: u16,
    /// Egocentric state size S (= COP size).
    pub ego_dim: u16,
    /// Actions A.
    pub n_actions: u8,
    /// LOP encoder/decoder hidden width (64).
    pub lop_hidden: u16,
    /// LOP latent L (32).
    pub z_lop: u16,
    /// GRU hidden H (64).
    pub hidden: u16,
    /// Attention heads K.
    pub heads: u8,
    /// Attention head dimension Dh.
    pub head_dim: u16,
    /// Q head hidden width (64).
    pub q_hidden: u16,
    /// Message payload bytes B (1..=32).
    pub msg_bytes: u8,
    /// Bits per message element.
    pub msg_bits: MsgBits,
    /// Quantization scheme.
    pub quant: QuantScheme,
    /// Clip range `c_k > 0` of each message element (length M).
    pub msg_clip: Vec<f32, MAX_MSG_ELEMS>,
    /// Where units sit in the observation.
    pub obs_layout: ObsLayout,
    /// The COP merge table, one entry per ego dimension (length S), stored compactly.
    pub merge: MergeTable,
}

/// Why a spec is not acceptable. Each variant names the offending field.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SpecError {
    /// A dimension is zero or above its capacity.
    #[error("spec field `{field}` = {value} is outside 1..={max}")]
    Dim {
        /// Field name.
        field: &'static str,
        /// Its value.
        value: usize,
        /// Its capacity.
        max: usize,
    },
    /// Message bytes do not split into whole elements (`B * 8 / bits`).
    #[error("message clip table has {got} entries, the payload holds {want} elements")]
    ClipLen {
        /// Entries present.
        got: usize,
        /// Entries the payload holds.
        want: usize,
    },
    /// A clip range is not finite and in `(0, MAX_MSG_CLIP]`.
    #[error("message clip {index} is not a finite value in (0, {max:e}]", max = MAX_MSG_CLIP)]
    ClipValue {
        /// Element index.
        index: usize,
    },
    /// The merge table length differs from `ego_dim`.
    #[error("merge table has {got} entries, ego_dim is {want}")]
    MergeLen {
        /// Entries present.
        got: usize,
        /// `ego_dim`.
        want: usize,
    },
    /// A merge entry names a unit, offset or scale that does not fit.
    #[error("merge entry {index} is inconsistent with the observation layout")]
    MergeEntry {
        /// Ego dimension.
        index: usize,
    },
    /// An observation block runs past `obs_dim`.
    #[error("observation layout runs past obs_dim")]
    ObsLayout,
}

fn dim(field: &'static str, value: usize, max: usize) -> Result<(), SpecError> {
    if value == 0 || value > max {
        Err(SpecError::Dim { field, value, max })
    } else {
        Ok(())
    }
}

/// The layer widths of the COP architecture (the spec fields of the same names).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Widths {
    /// LOP autoencoder hidden width.
    pub lop_hidden: u16,
    /// LOP latent `z_lop` width.
    pub z_lop: u16,
    /// GRU hidden width.
    pub hidden: u16,
    /// Attention head width (key, query and value per head).
    pub head_dim: u16,
    /// Q head hidden width.
    pub q_hidden: u16,
}

/// The architecture's default widths: the paper's (LOP hidden 64, `z_lop` 32, GRU 64, head
/// dim 32, Q hidden 64). The one definition: the world adapter, the reference spec and the
/// trainer's config defaults read it.
pub const DEFAULT_WIDTHS: Widths = Widths {
    lop_hidden: 64,
    z_lop: 32,
    hidden: 64,
    head_dim: 32,
    q_hidden: 64,
};

/// Attention heads the architecture uses for a payload of `msg_bytes`: 1 up to 8 bytes, else 4.
pub const fn heads_for(msg_bytes: u8) -> u8 {
    if msg_bytes <= 8 {
        1
    } else {
        4
    }
}

impl Spec {
    /// Message elements per payload, `M = B * 8 / bits`.
    pub fn msg_elems(&self) -> usize {
        self.msg_bytes as usize * 8 / self.msg_bits.bits() as usize
    }
    /// Attention output size `D = K * Dh`.
    pub fn cop_dim(&self) -> usize {
        self.heads as usize * self.head_dim as usize
    }
    /// GRU input size `L + D + A`.
    pub fn gru_in(&self) -> usize {
        self.z_lop as usize + self.cop_dim() + self.n_actions as usize
    }
    /// Unit slots in the egocentric state (allies + enemies).
    pub fn n_units(&self) -> usize {
        self.n_agents as usize + self.n_enemies as usize
    }

    /// Checks every dimension against the capacities and the tables against the dimensions.
    pub fn validate(&self) -> Result<(), SpecError> {
        dim("n_agents", self.n_agents as usize, MAX_AGENTS)?;
        if self.n_enemies as usize > MAX_ENEMIES {
            return Err(SpecError::Dim {
                field: "n_enemies",
                value: self.n_enemies as usize,
                max: MAX_ENEMIES,
            });
        }
        dim("obs_dim", self.obs_dim as usize, MAX_OBS)?;
        dim("ego_dim", self.ego_dim as usize, MAX_EGO)?;
        dim("n_actions", self.n_actions as usize, MAX_ACTIONS)?;
        dim("lop_hidden", self.lop_hidden as usize, MAX_LOP_HIDDEN)?;
        dim("z_lop", self.z_lop as usize, MAX_Z_LOP)?;
        dim("hidden", self.hidden as usize, MAX_HIDDEN)?;
        dim("heads", self.heads as usize, MAX_HEADS)?;
        dim("head_dim", self.head_dim as usize, MAX_HEAD_DIM)?;
        dim("q_hidden", self.q_hidden as usize, MAX_Q_HIDDEN)?;
        dim("msg_bytes", self.msg_bytes as usize, MAX_MSG_BYTES)?;
        let m = self.msg_elems();
        if self.msg_clip.len() != m {
            return Err(SpecError::ClipLen {
                got: self.msg_clip.len(),
                want: m,
            });
        }
        for (index, &c) in self.msg_clip.iter().enumerate() {
            // `c <= MAX` is false for NaN, so this also rejects NaN and infinities.
            if !(c > 0.0 && c <= MAX_MSG_CLIP) {
                return Err(SpecError::ClipValue { index });
            }
        }
        let l = &self.obs_layout;
        let obs = self.obs_dim as usize;
        let n_other = self.n_agents as usize - 1;
        let end = |start: u16, block: u16, count: usize| start as usize + block as usize * count;
        if end(l.enemy_start, l.enemy_block, self.n_enemies as usize) > obs
            || end(l.ally_start, l.ally_block, n_other) > obs
            || end(l.own_start, l.own_block, 1) > obs
        {
            return Err(SpecError::ObsLayout);
        }
        if self.merge.len() != self.ego_dim as usize {
            return Err(SpecError::MergeLen {
                got: self.merge.len(),
                want: self.ego_dim as usize,
            });
        }
        for (index, e) in self.merge.iter().enumerate() {
            let u = e.unit as usize;
            let bad = if u >= self.n_units() {
                true
            } else {
                let other_block = if u < self.n_agents as usize {
                    l.ally_block
                } else {
                    l.enemy_block
                };
                (e.other_offset != NO_OBS && e.other_offset >= other_block)
                    || (e.own_offset != NO_OBS
                        && (u >= self.n_agents as usize || e.own_offset >= l.own_block))
                    || !e.scale.is_finite()
            };
            if bad {
                return Err(SpecError::MergeEntry { index });
            }
        }
        Ok(())
    }

    /// The dense layers of the architecture with their `(out, in)` shapes, in file order.
    pub fn layers(&self) -> [(Layer, usize, usize); Layer::COUNT] {
        let o = self.obs_dim as usize;
        let e = self.lop_hidden as usize;
        let l = self.z_lop as usize;
        let h = self.hidden as usize;
        let s = self.ego_dim as usize;
        let d = self.cop_dim();
        let m = self.msg_elems();
        let a = self.n_actions as usize;
        let qh = self.q_hidden as usize;
        [
            (Layer::LopEnc1, e, o),
            (Layer::LopEnc2, l, e),
            (Layer::LopDec1, e, l),
            (Layer::LopDec2, o, e),
            (Layer::Q1, qh, s + h),
            (Layer::Q2, a, qh),
            (Layer::AttQ, d, l + h),
            (Layer::AttK, d, m),
            (Layer::AttV, d, m),
            (Layer::GruIh, 3 * h, self.gru_in()),
            (Layer::GruHh, 3 * h, h),
            (Layer::Init, h, s),
            (Layer::StateDec, s, h),
            (Layer::MsgEnc, m, l + h),
        ]
    }

    /// Weight bytes of all layers (int8, 4 per weight of an f32 layer; biases and scales not
    /// included).
    pub fn weight_bytes(&self) -> usize {
        self.layers()
            .iter()
            .map(|&(l, o, i)| match self.quant.path(l) {
                LayerPath::Float => 4 * o * i,
                _ => o * i,
            })
            .sum()
    }

    /// Multiply-accumulates of one step with a full inbox (`n_agents - 1` messages): every
    /// dense layer except the once-per-episode initial-state encoder, plus attention scores and
    /// weighted sums (`D` each per message).
    pub fn macs_per_step(&self) -> usize {
        self.macs_per_step_with(self.n_agents as usize - 1)
    }

    /// Multiply-accumulates of one step with `messages` messages in the inbox.
    pub fn macs_per_step_with(&self, messages: usize) -> usize {
        let d = self.cop_dim();
        self.layers()
            .iter()
            .map(|&(layer, o, i)| match layer {
                Layer::Init => 0,
                Layer::AttK | Layer::AttV => o * i * messages,
                _ => o * i,
            })
            .sum::<usize>()
            + 2 * d * messages
    }

    /// Multiply-accumulates of the once-per-episode initial-state encoder.
    pub fn macs_init(&self) -> usize {
        self.hidden as usize * self.ego_dim as usize
    }
}

/// The dense layers of the architecture. The discriminant is the layer's code in the model file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Layer {
    /// LOP encoder 1: `obs -> lop_hidden`, ReLU. Integer path.
    LopEnc1 = 0,
    /// LOP encoder 2: `lop_hidden -> z_lop`, linear. Integer path.
    LopEnc2 = 1,
    /// LOP decoder 1: `z_lop -> lop_hidden`, ReLU. Integer path.
    LopDec1 = 2,
    /// LOP decoder 2: `lop_hidden -> obs`, linear. Integer path.
    LopDec2 = 3,
    /// Q head 1: `[cop, h] -> q_hidden`, ReLU. Integer path.
    Q1 = 4,
    /// Q head 2: `q_hidden -> actions`, int32 accumulators dequantized to f32.
    Q2 = 5,
    /// Attention query `[z_lop, h_{t-1}] -> D`, no bias. Hybrid path.
    AttQ = 6,
    /// Attention key `m -> D`, no bias. Hybrid path.
    AttK = 7,
    /// Attention value `m -> D`, no bias. Hybrid path.
    AttV = 8,
    /// GRU input weights `x -> 3H` (gates r, z, n). Hybrid path.
    GruIh = 9,
    /// GRU hidden weights `h -> 3H` (gates r, z, n). Hybrid path.
    GruHh = 10,
    /// Initial-state encoder `s0 -> H`, tanh. Hybrid path.
    Init = 11,
    /// State decoder `h -> S`, linear. Hybrid path.
    StateDec = 12,
    /// Message encoder `[z_lop, h] -> M`, linear. Hybrid path.
    MsgEnc = 13,
}

/// How a layer's numbers are computed (fixed per layer by the scheme, [`QuantScheme::path`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerPath {
    /// int8 in, int8 out: tensors weight, bias (i32), multiplier, shift.
    Requant,
    /// int8 in, f32 out: tensors weight, bias (i32), output scale (f32).
    Dequant,
    /// f32 in, f32 out via on-the-fly int8 input: tensors weight, weight scale, bias (f32).
    Hybrid,
    /// Like `Hybrid` with no bias tensor.
    HybridNoBias,
    /// f32 in, f32 out, f32 weights and bias (Q head 2 of [`QuantScheme::Int8V2`]).
    Float,
}

impl Layer {
    /// Number of layers.
    pub const COUNT: usize = 14;
    /// All layers in file order.
    pub const ALL: [Layer; Layer::COUNT] = [
        Layer::LopEnc1,
        Layer::LopEnc2,
        Layer::LopDec1,
        Layer::LopDec2,
        Layer::Q1,
        Layer::Q2,
        Layer::AttQ,
        Layer::AttK,
        Layer::AttV,
        Layer::GruIh,
        Layer::GruHh,
        Layer::Init,
        Layer::StateDec,
        Layer::MsgEnc,
    ];
    /// The layer with file code `code`.
    pub fn from_code(code: u8) -> Option<Layer> {
        Layer::ALL.get(code as usize).copied()
    }
    /// The numeric path of this layer under [`QuantScheme::Int8V1`] (see
    /// [`QuantScheme::path`] for any scheme).
    pub const fn path(self) -> LayerPath {
        match self {
            Layer::LopEnc1 | Layer::LopEnc2 | Layer::LopDec1 | Layer::LopDec2 | Layer::Q1 => {
                LayerPath::Requant
            }
            Layer::Q2 => LayerPath::Dequant,
            Layer::AttQ | Layer::AttK | Layer::AttV => LayerPath::HybridNoBias,
            _ => LayerPath::Hybrid,
        }
    }
}

/// Activation quantization points of the integer path (rows of the `act` tensor).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum ActPoint {
    /// The observation, input of LOP encoder 1.
    Obs = 0,
    /// Output of LOP encoder 1 (after ReLU).
    LopEnc1 = 1,
    /// `z_lop`, output of LOP encoder 2.
    ZLop = 2,
    /// Output of LOP decoder 1 (after ReLU).
    LopDec1 = 3,
    /// `o'`, output of LOP decoder 2.
    ObsHat = 4,
    /// Q head input `[cop, h]`.
    QIn = 5,
    /// Output of Q head 1 (after ReLU).
    Q1 = 6,
}

impl ActPoint {
    /// Number of activation points.
    pub const COUNT: usize = 7;
    /// All points in `act` tensor row order.
    pub const ALL: [ActPoint; ActPoint::COUNT] = [
        ActPoint::Obs,
        ActPoint::LopEnc1,
        ActPoint::ZLop,
        ActPoint::LopDec1,
        ActPoint::ObsHat,
        ActPoint::QIn,
        ActPoint::Q1,
    ];
}

/// The 1o_10b_vs_1r (SMAC-like) spec of `docs/RUNTIME.md`, with message clips all `clip`:
/// obs 84, 11 agents, 1 enemy, 7 actions, ego 71, `msg_bytes` bytes at `bits`.
///
/// This is a convenience for sizing and tests; the trainer builds the real merge table from
/// the world's layout.
pub fn spec_1o_10b(msg_bytes: u8, bits: MsgBits, clip: f32) -> Spec {
    // Obs: move 4 | enemy (attackable, dist, dx, dy, health, type2) = 7 | 10 other allies x
    // (visible, dist, dx, dy, health, type2) = 7 | own (health, type2) = 3 -> 4 + 7 + 70 + 3 = 84.
    // Ego: 11 allies x (health, cd, x, y, type2) = 66 + 1 enemy x (health, x, y, type2) = 5.
    let obs_layout = ObsLayout {
        enemy_start: 4,
        enemy_block: 7,
        ally_start: 11,
        ally_block: 7,
        own_start: 81,
        own_block: 3,
    };
    let sight_over_32 = 9.0 / 32.0;
    let mut merge = MergeTable::new();
    for u in 0..11u8 {
        let dims = [
            (4, 0, 1.0),                // health
            (NO_OBS, NO_OBS, 1.0),      // cooldown
            (2, NO_OBS, sight_over_32), // x
            (3, NO_OBS, sight_over_32), // y
            (5, 1, 1.0),                // type bit 0
            (6, 2, 1.0),                // type bit 1
        ];
        for (other_offset, own_offset, scale) in dims {
            let _ = merge.push(MergeEntry {
                unit: u,
                other_offset,
                own_offset,
                scale,
            });
        }
    }
    for (other_offset, scale) in [
        (4, 1.0),
        (2, sight_over_32),
        (3, sight_over_32),
        (5, 1.0),
        (6, 1.0),
    ] {
        let _ = merge.push(MergeEntry {
            unit: 11,
            other_offset,
            own_offset: NO_OBS,
            scale,
        });
    }
    let mut spec = Spec {
        map: String::new(),
        n_agents: 11,
        n_enemies: 1,
        obs_dim: 84,
        ego_dim: 71,
        n_actions: 7,
        lop_hidden: DEFAULT_WIDTHS.lop_hidden,
        z_lop: DEFAULT_WIDTHS.z_lop,
        hidden: DEFAULT_WIDTHS.hidden,
        heads: heads_for(msg_bytes),
        head_dim: DEFAULT_WIDTHS.head_dim,
        q_hidden: DEFAULT_WIDTHS.q_hidden,
        msg_bytes,
        msg_bits: bits,
        quant: QuantScheme::Int8V1,
        msg_clip: Vec::new(),
        obs_layout,
        merge,
    };
    let _ = spec.map.push_str("1o_10b_vs_1r");
    let m = spec.msg_elems().min(MAX_MSG_ELEMS);
    for _ in 0..m {
        let _ = spec.msg_clip.push(clip);
    }
    spec
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_table_keeps_the_vec_wire_form_and_every_entry() {
        // Every offset class: in range, NO_OBS, the largest stored, and too large for a byte.
        let entries = [
            (0u8, 0u16, 0u16, 1.0f32),
            (3, 7, NO_OBS, 0.25),
            (10, NO_OBS, NO_OBS, -2.5),
            (1, 253, 2, 9.0 / 32.0),
            (2, 254, 300, 1e-3),
            (4, NO_OBS, 5, f32::MIN_POSITIVE),
        ]
        .map(|(unit, other_offset, own_offset, scale)| MergeEntry {
            unit,
            other_offset,
            own_offset,
            scale,
        });
        let mut v: Vec<MergeEntry, MAX_EGO> = Vec::new();
        let mut t = MergeTable::new();
        for e in entries {
            v.push(e).unwrap();
            t.push(e).unwrap();
        }
        assert_eq!(t, MergeTable::from_array(entries));
        assert_eq!(t, MergeTable::from(v.clone()));
        let mut a = [0u8; 256];
        let mut b = [0u8; 256];
        let wire_vec = postcard::to_slice(&v, &mut a).unwrap();
        let wire_table = postcard::to_slice(&t, &mut b).unwrap();
        // Offsets that fit a byte keep their value; a bad one (>= 254) becomes 254, which
        // validation rejects. Only those entries serialize differently.
        let kept: Vec<MergeEntry, MAX_EGO> = v
            .iter()
            .map(|e| {
                let fix = |o: u16| if o == NO_OBS || o < 254 { o } else { 254 };
                MergeEntry {
                    other_offset: fix(e.other_offset),
                    own_offset: fix(e.own_offset),
                    ..*e
                }
            })
            .collect();
        let mut c = [0u8; 256];
        assert_eq!(wire_table, postcard::to_slice(&kept, &mut c).unwrap());
        let back: MergeTable = postcard::from_bytes(wire_vec).unwrap();
        assert!(back.iter().eq(kept.iter().copied()));
        for (k, e) in kept.iter().enumerate() {
            assert_eq!(t.get(k), Some(*e));
        }
        assert_eq!(t.get(entries.len()), None);
        assert_eq!(t.units(), &[0, 3, 10, 1, 2, 4]);
        assert_eq!(
            t.other_offsets(),
            &[0, 7, MERGE_NO_OBS, 253, MERGE_OFF_BAD, MERGE_NO_OBS]
        );
        assert_eq!(
            t.own_offsets(),
            &[0, MERGE_NO_OBS, MERGE_NO_OBS, 2, MERGE_OFF_BAD, 5]
        );
        // The capacity: MAX_EGO entries, then the entry comes back; postcard refuses more.
        let mut full = MergeTable::new();
        let mut long: std::vec::Vec<MergeEntry> = std::vec::Vec::new();
        for k in 0..=MAX_EGO {
            let e = MergeEntry {
                unit: (k % 11) as u8,
                other_offset: (k % 5) as u16,
                own_offset: NO_OBS,
                scale: k as f32,
            };
            assert_eq!(full.push(e).is_ok(), k < MAX_EGO);
            long.push(e);
        }
        assert_eq!(full.len(), MAX_EGO);
        let mut big = [0u8; 4096];
        let wire = postcard::to_slice(long.as_slice(), &mut big).unwrap();
        assert!(postcard::from_bytes::<MergeTable>(wire).is_err());
        // The shipped spec validates, and a bad offset through the table is still rejected.
        let mut s = spec_1o_10b(8, MsgBits::Eight, 1.0);
        assert_eq!(s.validate(), Ok(()));
        let mut e = s.merge.get(5).unwrap();
        e.other_offset = 1000;
        s.merge.set(5, e);
        assert_eq!(s.validate(), Err(SpecError::MergeEntry { index: 5 }));
    }

    #[test]
    fn the_block_rule_skips_the_agent_itself_among_the_allies() {
        let lay = ObsLayout {
            enemy_start: 4,
            enemy_block: 6,
            ally_start: 16,
            ally_block: 5,
            own_start: 31,
            own_block: 2,
        };
        // Agent 1 of 3: ally 0 is other-ally block 0, ally 2 is block 1, enemy 0 after them.
        assert_eq!(lay.block(1, 1, 3), (31, 2, true));
        assert_eq!(lay.block(1, 0, 3), (16, 5, false));
        assert_eq!(lay.block(1, 2, 3), (21, 5, false));
        assert_eq!(lay.block(1, 3, 3), (4, 6, false));
        assert_eq!(lay.block(1, 4, 3), (10, 6, false));
        assert_eq!(lay.block(0, 1, 3), (16, 5, false));
    }

    #[test]
    fn spec_1o_10b_is_valid_and_sized_as_the_architecture_says() {
        let s = spec_1o_10b(8, MsgBits::Eight, 1.0);
        s.validate().unwrap();
        assert_eq!(s.msg_elems(), 8);
        assert_eq!(s.cop_dim(), 32);
        assert_eq!(s.weight_bytes(), 63_296);
        // 63,296 weights minus init (4,544) plus 10 messages x (k, v 256 each) minus the single
        // k/v counted in weight_bytes, plus scores and weighted sums 2 x 32 x 10.
        assert_eq!(s.macs_per_step(), 63_296 - 4_544 + 9 * 512 + 640);
        assert_eq!(s.macs_init(), 4_544);
    }

    #[test]
    fn bad_dims_are_rejected() {
        let mut s = spec_1o_10b(8, MsgBits::Eight, 1.0);
        s.obs_dim = 200;
        assert!(matches!(
            s.validate(),
            Err(SpecError::Dim {
                field: "obs_dim",
                ..
            })
        ));
        let mut s = spec_1o_10b(8, MsgBits::Four, 1.0);
        s.msg_clip.pop();
        assert!(matches!(
            s.validate(),
            Err(SpecError::ClipLen { got: 15, want: 16 })
        ));
        let mut s = spec_1o_10b(8, MsgBits::Eight, 1.0);
        let mut e = s.merge.get(3).unwrap();
        e.unit = 40;
        s.merge.set(3, e);
        assert_eq!(s.validate(), Err(SpecError::MergeEntry { index: 3 }));
    }

    #[test]
    fn clips_are_bounded_so_every_accepted_model_decodes_finite() {
        // The largest accepted clip: every code of every element decodes to a finite value in
        // [-c, c], and encoding stays finite too (issue 16: 1.9e38 decoded everything to NaN).
        for bits in [MsgBits::Eight, MsgBits::Four] {
            let s = spec_1o_10b(8, bits, MAX_MSG_CLIP);
            s.validate().unwrap();
            let m = s.msg_elems();
            let mut out = [0f32; MAX_MSG_ELEMS];
            for b in 0..=255u8 {
                let payload = [b; MAX_MSG_BYTES];
                crate::codec::decode(&payload[..8], &s.msg_clip, bits, &mut out[..m]).unwrap();
                for &v in &out[..m] {
                    assert!(
                        v.is_finite() && v.abs() <= MAX_MSG_CLIP,
                        "{bits:?} {b}: {v}"
                    );
                }
            }
            for x in [
                -f32::MAX,
                -MAX_MSG_CLIP,
                -1.0,
                0.0,
                1.0,
                MAX_MSG_CLIP,
                f32::MAX,
            ] {
                let y = crate::codec::fake_quantize(x, MAX_MSG_CLIP, bits);
                assert!(y.is_finite(), "{bits:?} {x}: {y}");
            }
        }
        // Anything above the bound (the 1.9e38 included), NaN, infinities and <= 0 are
        // rejected with an error naming the element and the bound.
        let above = f32::from_bits(MAX_MSG_CLIP.to_bits() + 1);
        for bad in [above, 1.9e38, f32::MAX, f32::INFINITY, f32::NAN, 0.0, -1.0] {
            let mut s = spec_1o_10b(8, MsgBits::Eight, 1.0);
            s.msg_clip[5] = bad;
            let err = s.validate().unwrap_err();
            assert_eq!(err, SpecError::ClipValue { index: 5 }, "{bad}");
            assert_eq!(
                std::string::ToString::to_string(&err),
                "message clip 5 is not a finite value in (0, 1e6]"
            );
        }
    }
}
