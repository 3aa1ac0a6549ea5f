//! One deployed agent: its whole state in one fixed-size struct, stepped once per env step.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use crate::codec;
use crate::kernels::{
    abs_max_bits, argmax_available, dense_dequant, dense_dequant_with, dense_f32,
    dense_hybrid_quantized, dense_hybrid_with, dense_requant, dense_requant_with, gru_update,
    quantize_act16_recip, quantize_act_recip, quantize_dynamic, quantize_dynamic_with_max, recip,
    tanh, FoldedAttention, OnlineAttention, QuantInt, ZeroBias,
};
use crate::model::{DenseView, Model};
use crate::spec::{
    ActPoint, Layer, MAX_ACTIONS, MAX_AGENTS, MAX_COP_DIM, MAX_EGO, MAX_GRU_IN, MAX_HIDDEN,
    MAX_LAYER_IN, MAX_LOP_HIDDEN, MAX_MSG_BYTES, MAX_MSG_ELEMS, MAX_OBS, MAX_Q_HIDDEN, MAX_Q_IN,
    MAX_UNITS, MAX_Z_LOP, MERGE_NO_OBS,
};

/// One received message: sender agent id, age in steps (informational: the model has no age
/// input), and the payload bytes as received.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Received {
    /// Sender's agent index.
    pub sender: u8,
    /// Steps since it was sent (1 for a message sent at the previous step).
    pub age: u8,
    /// Payload bytes; the model's `msg_bytes` are expected, anything else is rejected.
    pub payload: Vec<u8, MAX_MSG_BYTES>,
}

/// A full inbox: at most one message per agent (duplicates beyond that are the harness's to
/// drop; the agent also rejects repeated senders).
pub type Inbox = Vec<Received, MAX_AGENTS>;

/// An outgoing payload.
pub type Payload = Vec<u8, MAX_MSG_BYTES>;

/// What happened to the inbox messages of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InboxStats {
    /// Messages that took part in attention.
    pub accepted: u8,
    /// Rejected: payload length differs from the model's `msg_bytes`.
    pub wrong_len: u8,
    /// Rejected: sender id is the agent itself or not below `n_agents`.
    pub bad_sender: u8,
    /// Rejected: a second message from a sender already accepted this step.
    pub duplicate: u8,
}

/// Where a COP unit's entries came from this step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Provenance {
    /// Visible this step: entries with an observation source are the decoded observation.
    Seen,
    /// Not visible: entries are the state decoder's estimate.
    Tracked,
}

/// The Common Operating Picture of one agent: the egocentric state estimate and, per unit
/// slot, whether it was seen or tracked.
#[derive(Clone, Debug, PartialEq)]
pub struct Cop {
    values: [f32; MAX_EGO],
    len: usize,
    units: [Provenance; MAX_UNITS],
    n_units: usize,
}

/// A COP as a postcard frame (for telemetry or a human display).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CopFrame {
    /// The agent that formed it.
    pub agent: u8,
    /// Egocentric state estimate (the spec's ego layout).
    pub values: Vec<f32, MAX_EGO>,
    /// Bit `u` set: unit slot `u` was seen this step.
    pub seen: u32,
}

impl Cop {
    fn empty(len: usize, n_units: usize) -> Self {
        Cop {
            values: [0.0; MAX_EGO],
            len: len.min(MAX_EGO),
            units: [Provenance::Tracked; MAX_UNITS],
            n_units: n_units.min(MAX_UNITS),
        }
    }
    /// Empties it in place (what [`Cop::empty`] builds, without a temporary).
    fn clear(&mut self, len: usize, n_units: usize) {
        self.values = [0.0; MAX_EGO];
        self.len = len.min(MAX_EGO);
        self.units = [Provenance::Tracked; MAX_UNITS];
        self.n_units = n_units.min(MAX_UNITS);
    }
    /// The egocentric state estimate (length `ego_dim`).
    pub fn values(&self) -> &[f32] {
        &self.values[..self.len]
    }
    /// Per unit slot provenance (length `n_agents + n_enemies`).
    pub fn units(&self) -> &[Provenance] {
        &self.units[..self.n_units]
    }
    /// Provenance of unit slot `u`.
    pub fn unit(&self, u: usize) -> Option<Provenance> {
        self.units().get(u).copied()
    }
    /// The frame form of this COP.
    pub fn frame(&self, agent: u8) -> CopFrame {
        let mut values = Vec::new();
        for &v in self.values() {
            let _ = values.push(v);
        }
        let seen = self
            .units()
            .iter()
            .enumerate()
            .filter(|(_, p)| **p == Provenance::Seen)
            .fold(0u32, |m, (u, _)| m | (1 << u));
        CopFrame {
            agent,
            values,
            seen,
        }
    }
    /// Serializes the frame with postcard into `buf`, returning the used prefix.
    pub fn to_frame<'b>(&self, agent: u8, buf: &'b mut [u8]) -> Result<&'b mut [u8], AgentError> {
        postcard::to_slice(&self.frame(agent), buf).map_err(|_| AgentError::FrameBuffer)
    }
}

/// Why an agent could not be created or stepped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AgentError {
    /// Creation: the agent index is not below the model's `n_agents`.
    #[error("agent index {index} is not below n_agents {n_agents}")]
    AgentIndex {
        /// Index given.
        index: usize,
        /// The model's agents.
        n_agents: usize,
    },
    /// Creation: the initial egocentric state has the wrong length.
    #[error("initial state has {got} values, the model's ego_dim is {want}")]
    EgoLen {
        /// Values given.
        got: usize,
        /// `ego_dim`.
        want: usize,
    },
    /// Step: the observation has the wrong length.
    #[error("observation has {got} values, the model's obs_dim is {want}")]
    ObsLen {
        /// Values given.
        got: usize,
        /// `obs_dim`.
        want: usize,
    },
    /// Step: the available-action mask has the wrong length.
    #[error("action mask has {got} entries, the model has {want} actions")]
    AvailLen {
        /// Entries given.
        got: usize,
        /// Actions.
        want: usize,
    },
    /// Step: no action is available.
    #[error("no action is available")]
    NoAvailableAction,
    /// Frame: the buffer is too small for the COP frame.
    #[error("COP frame buffer too small")]
    FrameBuffer,
    /// Creation or step: the agent type's scratch arenas are smaller than the model needs
    /// (an `Agent<F, B, W>` sized for another model; [`ScratchSizes::of`] gives what it needs).
    #[error("agent scratch holds {have_f32} f32, {have_i8} i8 and {have_i16} i16, the model needs {need_f32}, {need_i8} and {need_i16}")]
    Scratch {
        /// The agent type's f32 arena (`F`).
        have_f32: usize,
        /// The agent type's i8 arena (`B`).
        have_i8: usize,
        /// The agent type's i16 arena (`W`).
        have_i16: usize,
        /// What the model needs ([`ScratchSizes::of`]).
        need_f32: usize,
        /// What the model needs.
        need_i8: usize,
        /// What the model needs.
        need_i16: usize,
    },
}

/// The result of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOutput {
    /// The greedy available action.
    pub action: u8,
    /// The outgoing message, exactly `msg_bytes` bytes.
    pub payload: Payload,
    /// What happened to the inbox.
    pub inbox: InboxStats,
}

/// Length of the f32 scratch arena at the runtime's maximum capacities (the default `F` of
/// [`Agent`]): the attention and message features, query, key, value, decoded message, GRU
/// input and the two GRU gate pre-activations.
pub const MAX_F32_SCRATCH: usize =
    (MAX_Z_LOP + MAX_HIDDEN) + 3 * MAX_COP_DIM + MAX_MSG_ELEMS + MAX_GRU_IN + 6 * MAX_HIDDEN;

/// Length of the i8 scratch arena at the maximum capacities (the default `B` of [`Agent`]):
/// the hybrid layers' quantized input and the integer path's activations.
pub const MAX_I8_SCRATCH: usize =
    MAX_LAYER_IN + 2 * MAX_OBS + 2 * MAX_LOP_HIDDEN + MAX_Z_LOP + MAX_Q_IN + MAX_Q_HIDDEN;

/// Length of the i16 scratch arena at the maximum capacities (the default `W` of [`Agent`]):
/// the wide points of [`crate::spec::QuantScheme::Int8V3`]: the observation, the two LOP
/// hidden layers, `o'`, `z_lop` and the Q head input (`Int8V2` needs only the last two, an
/// `Int8V1` model none).
pub const MAX_I16_SCRATCH: usize = 2 * MAX_OBS + 2 * MAX_LOP_HIDDEN + MAX_Z_LOP + MAX_Q_IN;

/// The scratch one model needs: its buffers' used lengths, laid end to end in two arenas.
/// An `Agent<'m, 'a, F, B>` with `F >= f32s` and `B >= i8s` runs the model; `cop-codegen`
/// emits the exact type for a generated model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScratchSizes {
    /// f32 arena length.
    pub f32s: usize,
    /// i8 arena length.
    pub i8s: usize,
    /// i16 arena length.
    pub i16s: usize,
}

/// Buffer lengths of one model, in arena order (u16: every capacity is below 2^16; 22 bytes
/// of the agent).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct Lens {
    // f32 arena.
    feat: u16,
    cop: u16,
    msg: u16,
    x: u16,
    gates: u16,
    // i8 arena.
    xq: u16,
    obs: u16,
    lop: u16,
    z: u16,
    qin: u16,
    q1: u16,
    // i16 arena (wide points of Int8V2 and Int8V3).
    obs16: u16,
    lop16: u16,
    z16: u16,
    qin16: u16,
}

impl Lens {
    fn of(spec: &crate::spec::Spec) -> Lens {
        let (o, s_dim, hn) = (
            spec.obs_dim as usize,
            spec.ego_dim as usize,
            spec.hidden as usize,
        );
        let (l, d, m) = (spec.z_lop as usize, spec.cop_dim(), spec.msg_elems());
        let gin = spec.gru_in();
        let qh = spec.q_hidden as usize;
        let n = |v: usize| v.min(usize::from(u16::MAX)) as u16;
        // Each point's buffer is in the i8 or the i16 arena, by the scheme (one factor is 1,
        // the other 0). Int8V2 and Int8V3: Q head 1's f32 output goes to the first GRU gate
        // buffer (dead by then; widened if the Q head is wider than 3H).
        let q = spec.quant;
        let split = |p: ActPoint| -> (usize, usize) {
            if q.wide(p) {
                (0, 1)
            } else {
                (1, 0)
            }
        };
        let (narrow_o, wide_o) = split(ActPoint::Obs);
        let (narrow_h, wide_h) = split(ActPoint::LopEnc1);
        let (narrow, wide16) = split(ActPoint::ZLop);
        let (narrow_q, wide_q) = split(ActPoint::QIn);
        let narrow_q1 = usize::from(q.uses(ActPoint::Q1));
        let gates = if q.uses(ActPoint::Q1) {
            3 * hn
        } else {
            (3 * hn).max(qh)
        };
        Lens {
            feat: n(l + hn),
            cop: n(d),
            msg: n(m),
            x: n(gin),
            gates: n(gates),
            // The widest hybrid-layer input: Init (ego), AttQ and MsgEnc ([z, h]), AttK/AttV
            // (the message), GruIh, GruHh and StateDec (h).
            xq: n((l + hn).max(gin).max(hn).max(s_dim).max(m)),
            obs: n(narrow_o * o),
            lop: n(narrow_h * usize::from(spec.lop_hidden)),
            z: n(narrow * l),
            qin: n(narrow_q * (s_dim + hn)),
            q1: n(narrow_q1 * qh),
            obs16: n(wide_o * o),
            lop16: n(wide_h * usize::from(spec.lop_hidden)),
            z16: n(wide16 * l),
            qin16: n(wide_q * (s_dim + hn)),
        }
    }

    fn sizes(&self) -> ScratchSizes {
        let u = usize::from;
        ScratchSizes {
            f32s: u(self.feat) + 3 * u(self.cop) + u(self.msg) + u(self.x) + 2 * u(self.gates),
            i8s: u(self.xq)
                + 2 * u(self.obs)
                + 2 * u(self.lop)
                + u(self.z)
                + u(self.qin)
                + u(self.q1),
            i16s: 2 * u(self.obs16) + 2 * u(self.lop16) + u(self.z16) + u(self.qin16),
        }
    }
}

impl ScratchSizes {
    /// What `spec` needs.
    pub fn of(spec: &crate::spec::Spec) -> ScratchSizes {
        Lens::of(spec).sizes()
    }
}

/// Cuts the next `n` entries off the front of `rest` (all of it if shorter: an agent whose
/// arenas are too small never gets here, `Agent::check_scratch` refuses it first).
#[inline(always)]
fn take<'x, T>(rest: &mut &'x mut [T], n: usize) -> &'x mut [T] {
    let all = core::mem::take(rest);
    let (head, tail) = if n <= all.len() {
        all.split_at_mut(n)
    } else {
        (all, &mut [][..])
    };
    *rest = tail;
    head
}

/// A step's f32 buffers, cut from the arena.
struct FloatScratch<'x> {
    feat: &'x mut [f32],
    query: &'x mut [f32],
    k: &'x mut [f32],
    v: &'x mut [f32],
    msg: &'x mut [f32],
    x: &'x mut [f32],
    gi: &'x mut [f32],
    gh: &'x mut [f32],
}

/// A step's i16 buffers, cut from the arena.
struct WideScratch<'x> {
    obs_q: &'x mut [i16],
    e1: &'x mut [i16],
    z: &'x mut [i16],
    d1: &'x mut [i16],
    ohat_q: &'x mut [i16],
    qin: &'x mut [i16],
}

/// A step's i8 buffers, cut from the arena.
struct ByteScratch<'x> {
    xq: &'x mut [i8],
    obs_q: &'x mut [i8],
    e1: &'x mut [i8],
    z_q: &'x mut [i8],
    d1: &'x mut [i8],
    ohat_q: &'x mut [i8],
    qin_q: &'x mut [i8],
    q1: &'x mut [i8],
}

impl Lens {
    fn floats<'x>(&self, mut f: &'x mut [f32]) -> FloatScratch<'x> {
        FloatScratch {
            feat: take(&mut f, usize::from(self.feat)),
            query: take(&mut f, usize::from(self.cop)),
            k: take(&mut f, usize::from(self.cop)),
            v: take(&mut f, usize::from(self.cop)),
            msg: take(&mut f, usize::from(self.msg)),
            x: take(&mut f, usize::from(self.x)),
            gi: take(&mut f, usize::from(self.gates)),
            gh: take(&mut f, usize::from(self.gates)),
        }
    }

    fn wides<'x>(&self, mut w: &'x mut [i16]) -> WideScratch<'x> {
        WideScratch {
            obs_q: take(&mut w, usize::from(self.obs16)),
            e1: take(&mut w, usize::from(self.lop16)),
            z: take(&mut w, usize::from(self.z16)),
            d1: take(&mut w, usize::from(self.lop16)),
            ohat_q: take(&mut w, usize::from(self.obs16)),
            qin: take(&mut w, usize::from(self.qin16)),
        }
    }

    fn bytes<'x>(&self, mut b: &'x mut [i8]) -> ByteScratch<'x> {
        ByteScratch {
            xq: take(&mut b, usize::from(self.xq)),
            obs_q: take(&mut b, usize::from(self.obs)),
            e1: take(&mut b, usize::from(self.lop)),
            z_q: take(&mut b, usize::from(self.z)),
            d1: take(&mut b, usize::from(self.lop)),
            ohat_q: take(&mut b, usize::from(self.obs)),
            qin_q: take(&mut b, usize::from(self.qin)),
            q1: take(&mut b, usize::from(self.q1)),
        }
    }
}

/// One agent's whole state: GRU hidden state, last action, COP, last Q-values and the scratch
/// buffers of a step, in arenas of `F` f32, `B` i8 and `W` i16. Borrows the model; never
/// allocates. The default arenas hold any model within the runtime's capacities
/// (`size_of::<Agent>()` is pinned by a test, see `docs/RUNTIME.md`); an agent sized to one
/// model (`F`, `B`, `W` = [`ScratchSizes::of`] its spec, what `cop-codegen` emits as
/// `CopAgent`) is smaller. A model that needs more than `F`, `B` or `W` is refused
/// ([`AgentError::Scratch`]).
#[derive(Clone, Debug)]
pub struct Agent<
    'm,
    'a,
    const F: usize = MAX_F32_SCRATCH,
    const B: usize = MAX_I8_SCRATCH,
    const W: usize = MAX_I16_SCRATCH,
> {
    model: &'m Model<'a>,
    index: u8,
    h: [f32; MAX_HIDDEN],
    last_action: Option<u8>,
    cop: Cop,
    q: [f32; MAX_ACTIONS],
    lens: Lens,
    fits: bool,
    f: [f32; F],
    b: [i8; B],
    w: [i16; W],
}

fn hybrid(view: &DenseView<'_>, x: &[f32], with_bias: bool, xq: &mut [i8], out: &mut [f32]) {
    let rows = view.rows.min(out.len());
    let out = &mut out[..rows];
    if with_bias {
        let bias = view.bias_f32();
        dense_hybrid_with(view.weight, view.cols, x, view.scale(), bias, xq, out);
    } else {
        dense_hybrid_with(view.weight, view.cols, x, view.scale(), ZeroBias, xq, out);
    }
}

/// [`hybrid`] given `max_bits = abs_max_bits(x)` (the maximum over all of `x`, from the
/// maxima of its parts that other layers share): the same results. When the layer reads
/// only a prefix of `x` (an inconsistent model), the prefix's maximum is computed here.
fn hybrid_max(
    view: &DenseView<'_>,
    x: &[f32],
    max_bits: u32,
    with_bias: bool,
    xq: &mut [i8],
    out: &mut [f32],
) {
    if view.cols == 0 {
        return;
    }
    let rows = view.rows.min(out.len());
    let out = &mut out[..rows];
    let n = view.cols.min(x.len()).min(xq.len());
    let (xq, _) = xq.split_at_mut(n);
    let (x, rest) = x.split_at(n);
    let max_bits = if rest.is_empty() {
        max_bits
    } else {
        abs_max_bits(x)
    };
    let s_x = quantize_dynamic_with_max(x, max_bits, xq);
    if with_bias {
        let bias = view.bias_f32();
        dense_hybrid_quantized(view.weight, view.cols, xq, s_x, view.scale(), bias, out);
    } else {
        dense_hybrid_quantized(view.weight, view.cols, xq, s_x, view.scale(), ZeroBias, out);
    }
}

/// A bias-free hybrid layer on an input already quantized by `quantize_dynamic` (the
/// attention key and value layers share one quantized message).
#[inline(always)]
fn hybrid_quantized(view: &DenseView<'_>, xq: &[i8], s_x: f32, out: &mut [f32]) {
    let rows = view.rows.min(out.len());
    let n = view.cols.min(xq.len());
    dense_hybrid_quantized(
        view.weight,
        view.cols,
        &xq[..n],
        s_x,
        view.scale(),
        ZeroBias,
        &mut out[..rows],
    );
}

/// Whether inbox message `msg` takes part in attention (sender valid, not the agent itself,
/// not seen before this step, payload of the model's length); decodes it into `out` when it
/// does and counts what happened in `stats`.
#[inline(always)]
fn accept(
    spec: &crate::spec::Spec,
    index: usize,
    msg: &Received,
    senders: &mut u32,
    stats: &mut InboxStats,
    out: &mut [f32],
) -> bool {
    let s = msg.sender as usize;
    if s >= spec.n_agents as usize || s == index {
        stats.bad_sender = stats.bad_sender.saturating_add(1);
        return false;
    }
    if *senders & (1 << s) != 0 {
        stats.duplicate = stats.duplicate.saturating_add(1);
        return false;
    }
    if codec::decode(&msg.payload, &spec.msg_clip, spec.msg_bits, out).is_err() {
        stats.wrong_len = stats.wrong_len.saturating_add(1);
        return false;
    }
    *senders |= 1 << s;
    stats.accepted = stats.accepted.saturating_add(1);
    true
}

/// Attention over the inbox with the key and value layers folded ([`FoldedAttention`]):
/// `sf.k` holds the folded query, `sf.v` the weighted message sum; the output goes to
/// `sf.x[l..l + d]`. The caller checked [`FoldedAttention::fits`].
#[inline(always)]
fn attend_folded(
    model: &Model<'_>,
    index: usize,
    inbox: &[Received],
    sf: &mut FloatScratch<'_>,
    sb: &mut ByteScratch<'_>,
) -> InboxStats {
    let spec = model.spec();
    let (l, d, m) = (spec.z_lop as usize, spec.cop_dim(), spec.msg_elems());
    let (wk, wv) = (model.layer(Layer::AttK), model.layer(Layer::AttV));
    let mut att = FoldedAttention::new(spec.heads as usize, spec.head_dim as usize, m);
    let mut stats = InboxStats::default();
    let mut senders = 0u32;
    for msg in inbox {
        if !accept(spec, index, msg, &mut senders, &mut stats, &mut sf.msg[..m]) {
            continue;
        }
        // The message as the key and value layers see it: `s_m xq`.
        let mq = m.min(sb.xq.len());
        // Inline here (`quantize_dynamic` itself is a call): a message is only a few
        // elements, so the call and its setup cost as much as the loops.
        let msg = &sf.msg[..mq];
        let s_m = quantize_dynamic_with_max(msg, abs_max_bits(msg), &mut sb.xq[..mq]);
        for (x, &q) in sf.msg[..mq].iter_mut().zip(&sb.xq[..mq]) {
            *x = f32::from(q) * s_m;
        }
        if att.count() == 0 {
            att.fold_query(wk.weight, wk.scale(), &sf.query[..d], sf.k);
        }
        att.push(sf.k, &sf.msg[..mq], sf.v);
    }
    att.finish(wv.weight, wv.scale(), sf.v, &mut sf.x[l..l + d]);
    stats
}

/// Attention over the inbox through the key and value layers ([`OnlineAttention`]), for
/// specs whose messages are longer than a head; the output goes to `sf.x[l..l + d]`.
#[inline(never)]
fn attend_unfolded(
    model: &Model<'_>,
    index: usize,
    inbox: &[Received],
    sf: &mut FloatScratch<'_>,
    sb: &mut ByteScratch<'_>,
) -> InboxStats {
    let spec = model.spec();
    let (l, d, m) = (spec.z_lop as usize, spec.cop_dim(), spec.msg_elems());
    let (wk, wv) = (model.layer(Layer::AttK), model.layer(Layer::AttV));
    let mut att = OnlineAttention::new(spec.heads as usize, spec.head_dim as usize);
    let mut stats = InboxStats::default();
    let mut senders = 0u32;
    for msg in inbox {
        if !accept(spec, index, msg, &mut senders, &mut stats, &mut sf.msg[..m]) {
            continue;
        }
        // K and V read the same message: quantize it once (what each layer would do).
        let mq = m.min(sb.xq.len());
        let s_m = quantize_dynamic(&sf.msg[..mq], &mut sb.xq[..mq]);
        hybrid_quantized(wk, &sb.xq[..mq], s_m, sf.k);
        hybrid_quantized(wv, &sb.xq[..mq], s_m, sf.v);
        att.push(&sf.query[..d], &sf.k[..d], &sf.v[..d]);
    }
    att.finish(&mut sf.x[l..l + d]);
    stats
}

fn requant_with<X: crate::kernels::QuantInt, Y: crate::kernels::QuantInt>(
    view: &DenseView<'_>,
    x: &[X],
    out_zp: i32,
    relu: bool,
    out: &mut [Y],
) {
    let rows = view.rows.min(out.len());
    dense_requant_with(
        view.weight,
        view.cols,
        x,
        view.bias_i32(),
        view.multiplier(),
        view.shift(),
        out_zp,
        relu,
        &mut out[..rows],
    );
}

/// Step 5: each merge-table entry of a unit seen this step (`base[u]`, its block start in this
/// agent's observation, else `u8::MAX`) takes the decoded observation `o'` (on its int8 or int16
/// grid, `x = (q - zero_point) scale`) times the entry's scale.
#[inline(always)]
fn merge_decoded<O: QuantInt>(
    mt: &crate::spec::MergeTable,
    me: usize,
    base: &[u8; MAX_UNITS],
    ohat: &[O],
    zero_point: i32,
    scale_o: f32,
    values: &mut [f32],
) {
    let ohat = &ohat[..ohat.len().min(MAX_OBS)];
    let entries = mt
        .units()
        .iter()
        .zip(mt.other_offsets().iter().zip(mt.own_offsets()))
        .zip(mt.scales().iter().zip(values.iter_mut()));
    for ((&u, (&other, &own)), (&scale, c)) in entries {
        let u = usize::from(u);
        let Some(&b) = base.get(u) else {
            continue;
        };
        let off = if u == me { own } else { other };
        if let Some(&q) = ohat.get(usize::from(b) + usize::from(off)) {
            *c = scale * ((q.wide() - zero_point) as f32 * scale_o);
        }
    }
}

/// Step 1, the LOP autoencoder on the integer path with its points on any grids: `O` for the
/// observation and `o'`, `H` for the two hidden layers, `Z` for `z_lop` (all int8 under
/// `Int8V1`, `Z = i16` under `Int8V2`, all int16 under `Int8V3`). Writes `o'` on its grid and
/// the dequantized `z_lop` into `feat`. The buffers are the checked scratch
/// (`Agent::check_scratch`): long enough for the model's spec.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn lop_forward<O: QuantInt, H: QuantInt, Z: QuantInt>(
    model: &Model<'_>,
    obs: &[f32],
    obs_q: &mut [O],
    e1: &mut [H],
    z: &mut [Z],
    d1: &mut [H],
    ohat: &mut [O],
    feat: &mut [f32],
) {
    let spec = model.spec();
    let (o, le, l) = (
        spec.obs_dim as usize,
        spec.lop_hidden as usize,
        spec.z_lop as usize,
    );
    // One reciprocal per activation point, a multiply per element.
    let aq = model.act(ActPoint::Obs);
    let inv = recip(aq.scale);
    for (q, &x) in obs_q.iter_mut().zip(obs) {
        *q = O::quantize_recip(x, inv, aq.zero_point);
    }
    let zp = |p| model.act(p).zero_point;
    // Each layer reads the used prefix of the previous buffer (`..len.min(buffer)`: never
    // past it, whatever the spec says).
    let at = |p, n: usize, len: usize| (zp(p), n.min(len));
    let (zp1, n) = at(ActPoint::LopEnc1, o, obs_q.len());
    requant_with(model.layer(Layer::LopEnc1), &obs_q[..n], zp1, true, e1);
    let (zp2, n) = at(ActPoint::ZLop, le, e1.len());
    requant_with(model.layer(Layer::LopEnc2), &e1[..n], zp2, false, z);
    let (zp3, n) = at(ActPoint::LopDec1, l, z.len());
    requant_with(model.layer(Layer::LopDec1), &z[..n], zp3, true, d1);
    let (zp4, n) = at(ActPoint::ObsHat, le, d1.len());
    requant_with(model.layer(Layer::LopDec2), &d1[..n], zp4, false, ohat);
    let zq = model.act(ActPoint::ZLop);
    for (f, &q) in feat.iter_mut().zip(&z[..l.min(z.len())]) {
        *f = (q.wide() - zq.zero_point) as f32 * zq.scale;
    }
}

fn requant(view: &DenseView<'_>, x: &[i8], out_zp: i32, relu: bool, out: &mut [i8]) {
    let rows = view.rows.min(out.len());
    dense_requant(
        view.weight,
        view.cols,
        x,
        view.bias_i32(),
        view.multiplier(),
        view.shift(),
        out_zp,
        relu,
        &mut out[..rows],
    );
}

impl<'m, 'a> Agent<'m, 'a> {
    /// A fresh agent for episode start: `h_0 = tanh(W_init s0 + b_init)` from the egocentric
    /// initial state `ego_s0` (length `ego_dim`), no previous action. Same as
    /// [`Agent::blank`] followed by [`Agent::start`]. Arenas at the maximum capacities; see
    /// [`Agent::new_sized`] for an agent sized to the model.
    pub fn new(
        model: &'m Model<'a>,
        agent_index: usize,
        ego_s0: &[f32],
    ) -> Result<Self, AgentError> {
        Self::new_sized(model, agent_index, ego_s0)
    }

    /// An agent of `model` with an all-zero state (index 0, `h = 0`, no previous action),
    /// which cannot fail: it is built directly where the caller puts it (a `static`, or a
    /// frame), never as a `Result` temporary that is then copied. Call [`Agent::start`]
    /// before the first step. On a part with a few KB of RAM this keeps one `Agent` in
    /// memory instead of up to three during construction (docs/EMBEDDED.md). Arenas at the
    /// maximum capacities; see [`Agent::blank_sized`].
    pub fn blank(model: &'m Model<'a>) -> Self {
        Self::blank_sized(model)
    }
}

impl<'m, 'a, const F: usize, const B: usize, const W: usize> Agent<'m, 'a, F, B, W> {
    /// [`Agent::new`] for an agent type with arenas of `F` f32, `B` i8 and `W` i16 (e.g. codegen's
    /// `CopAgent`); fails with [`AgentError::Scratch`] if the model needs more.
    pub fn new_sized(
        model: &'m Model<'a>,
        agent_index: usize,
        ego_s0: &[f32],
    ) -> Result<Self, AgentError> {
        let mut agent = Self::blank_sized(model);
        agent.start(agent_index, ego_s0)?;
        Ok(agent)
    }

    /// [`Agent::blank`] for an agent type with arenas of `F` f32, `B` i8 and `W` i16. If the model needs
    /// more, [`Agent::start`] and [`Agent::step`] refuse with [`AgentError::Scratch`].
    pub fn blank_sized(model: &'m Model<'a>) -> Self {
        let spec = model.spec();
        let lens = Lens::of(spec);
        let need = lens.sizes();
        Agent {
            model,
            index: 0,
            h: [0.0; MAX_HIDDEN],
            last_action: None,
            cop: Cop::empty(spec.ego_dim as usize, spec.n_units()),
            q: [0.0; MAX_ACTIONS],
            lens,
            fits: need.f32s <= F && need.i8s <= B && need.i16s <= W,
            f: [0.0; F],
            b: [0; B],
            w: [0; W],
        }
    }

    fn check_scratch(&self) -> Result<(), AgentError> {
        if self.fits {
            return Ok(());
        }
        let need = self.lens.sizes();
        Err(AgentError::Scratch {
            have_f32: F,
            have_i8: B,
            have_i16: W,
            need_f32: need.f32s,
            need_i8: need.i8s,
            need_i16: need.i16s,
        })
    }

    /// Starts an episode in place as agent `agent_index` of the model from the egocentric
    /// initial state `ego_s0`: what [`Agent::new`] computes, without building a new value.
    /// On an error the agent is left unchanged.
    pub fn start(&mut self, agent_index: usize, ego_s0: &[f32]) -> Result<(), AgentError> {
        let n_agents = self.model.spec().n_agents as usize;
        if agent_index >= n_agents {
            return Err(AgentError::AgentIndex {
                index: agent_index,
                n_agents,
            });
        }
        self.check_ego(ego_s0)?;
        self.check_scratch()?;
        self.index = agent_index as u8;
        self.reset(ego_s0)
    }

    fn check_ego(&self, ego_s0: &[f32]) -> Result<(), AgentError> {
        let want = self.model.spec().ego_dim as usize;
        if ego_s0.len() != want {
            return Err(AgentError::EgoLen {
                got: ego_s0.len(),
                want,
            });
        }
        Ok(())
    }

    /// Restarts the episode from a new initial state (same as [`Agent::new`], in place).
    pub fn reset(&mut self, ego_s0: &[f32]) -> Result<(), AgentError> {
        self.check_ego(ego_s0)?;
        self.check_scratch()?;
        let spec = self.model.spec();
        let hn = spec.hidden as usize;
        self.h = [0.0; MAX_HIDDEN];
        let h = &mut self.h[..hn];
        let xq = self.lens.bytes(&mut self.b).xq;
        hybrid(self.model.layer(Layer::Init), ego_s0, true, xq, h);
        h.iter_mut().for_each(|v| *v = tanh(*v));
        self.last_action = None;
        self.cop.clear(spec.ego_dim as usize, spec.n_units());
        self.q = [0.0; MAX_ACTIONS];
        Ok(())
    }

    /// One env step: observation `obs` (length `obs_dim`), available actions `avail` (length
    /// `n_actions`), the inbox. Returns the greedy action and the outgoing payload. Malformed
    /// inbox messages are rejected and counted, never an error.
    pub fn step(
        &mut self,
        obs: &[f32],
        avail: &[bool],
        inbox: &[Received],
    ) -> Result<StepOutput, AgentError> {
        let model = self.model;
        let spec = model.spec();
        let o = spec.obs_dim as usize;
        let a = spec.n_actions as usize;
        let hn = spec.hidden as usize;
        let l = spec.z_lop as usize;
        let d = spec.cop_dim();
        let m = spec.msg_elems();
        let s_dim = spec.ego_dim as usize;
        if obs.len() != o {
            return Err(AgentError::ObsLen {
                got: obs.len(),
                want: o,
            });
        }
        if avail.len() != a {
            return Err(AgentError::AvailLen {
                got: avail.len(),
                want: a,
            });
        }
        if !avail.iter().any(|&x| x) {
            return Err(AgentError::NoAvailableAction);
        }
        self.check_scratch()?;
        let mut sf = self.lens.floats(&mut self.f);
        let mut sb = self.lens.bytes(&mut self.b);
        let sw = self.lens.wides(&mut self.w);
        let scheme = spec.quant;

        // 1. LOP autoencoder (integer path), its points in the i8 or i16 arena by the scheme.
        let feat = &mut sf.feat[..l];
        if scheme.wide(ActPoint::Obs) {
            lop_forward(model, obs, sw.obs_q, sw.e1, sw.z, sw.d1, sw.ohat_q, feat);
        } else if scheme.wide(ActPoint::ZLop) {
            lop_forward(model, obs, sb.obs_q, sb.e1, sw.z, sb.d1, sb.ohat_q, feat);
        } else {
            lop_forward(model, obs, sb.obs_q, sb.e1, sb.z_q, sb.d1, sb.ohat_q, feat);
        }

        // 2. Attention over the inbox, query from [z_lop, h_{t-1}].
        sf.feat[l..l + hn].copy_from_slice(&self.h[..hn]);
        // The maxima of z_lop, h_{t-1} and (below) h_t, each read by two hybrid layers.
        let max_z = abs_max_bits(&sf.feat[..l]);
        let max_h0 = abs_max_bits(&self.h[..hn]);
        hybrid_max(
            model.layer(Layer::AttQ),
            &sf.feat[..l + hn],
            max_z.max(max_h0),
            false,
            sb.xq,
            sf.query,
        );
        // Attention output into the GRU input `x[l..l + d]`. The key and value layers are
        // folded into the query and the output when their buffers hold the folded vectors
        // (`heads * m <= D`, i.e. messages no longer than a head): per message `2 heads m`
        // float MACs instead of two `D x m` layers (docs/RUNTIME.md). The unfolded form is
        // a separate function so that its accumulator (`OnlineAttention`, `MAX_COP_DIM`
        // floats) is on the stack only for models that need it.
        let index = self.index as usize;
        let heads = spec.heads as usize;
        let stats = if FoldedAttention::fits(heads, m, sf.k.len().min(sf.v.len())) {
            attend_folded(model, index, inbox, &mut sf, &mut sb)
        } else {
            attend_unfolded(model, index, inbox, &mut sf, &mut sb)
        };

        // 3. GRU on [z_lop, z_cop, onehot(a_{t-1})].
        sf.x[..l].copy_from_slice(&sf.feat[..l]);
        let onehot = &mut sf.x[l + d..l + d + a];
        onehot.iter_mut().for_each(|v| *v = 0.0);
        if let Some(prev) = self.last_action.and_then(|p| onehot.get_mut(p as usize)) {
            *prev = 1.0;
        }
        let gin = spec.gru_in();
        // x = [z_lop, attention, onehot]: z_lop's maximum is known.
        let gx = &sf.x[..gin];
        let max_x = max_z.max(abs_max_bits(gx.get(l..).unwrap_or(&[])));
        hybrid_max(model.layer(Layer::GruIh), gx, max_x, true, sb.xq, sf.gi);
        let h = &mut self.h[..hn];
        hybrid_max(model.layer(Layer::GruHh), h, max_h0, true, sb.xq, sf.gh);
        gru_update(&sf.gi[..3 * hn], &sf.gh[..3 * hn], h);
        let max_h1 = abs_max_bits(h);

        // 4. State decoder into the COP, 5. merge with the decoded observation where visible.
        let cop = &mut self.cop;
        hybrid_max(
            model.layer(Layer::StateDec),
            h,
            max_h1,
            true,
            sb.xq,
            &mut cop.values[..s_dim],
        );
        let lay = &spec.obs_layout;
        let n_agents = spec.n_agents as usize;
        let me = self.index as usize;
        // Per unit: the start of its block in this agent's observation when seen this step,
        // else `u8::MAX`. Block starts are below obs_dim <= MAX_OBS = 128 (validated), so a
        // seen unit's start is never `u8::MAX`, and `u8::MAX` plus any offset is past the
        // decoded observation (at most MAX_OBS bytes): an unseen unit's entries and the
        // `MERGE_NO_OBS` (= `u8::MAX`) offsets fail the one `get` below, which is what
        // skipping them does.
        const _: () = assert!(MERGE_NO_OBS == u8::MAX && MAX_OBS < u8::MAX as usize);
        let mut base = [u8::MAX; MAX_UNITS];
        let slots = base.iter_mut().zip(cop.units.iter_mut());
        for (u, (base_u, unit)) in slots.enumerate().take(spec.n_units()) {
            let (start, w, own) = lay.block(me, u, n_agents);
            let visible = own
                || obs
                    .get(start..start + w)
                    .is_some_and(|b| b.iter().any(|&x| x != 0.0));
            *unit = if visible {
                *base_u = start.min(usize::from(u8::MAX)) as u8;
                Provenance::Seen
            } else {
                Provenance::Tracked
            };
        }
        let oq = model.act(ActPoint::ObsHat);
        let (zp_o, s_o) = (oq.zero_point, oq.scale);
        let values = &mut cop.values[..];
        if scheme.wide(ActPoint::ObsHat) {
            merge_decoded(&spec.merge, me, &base, &sw.ohat_q[..], zp_o, s_o, values);
        } else {
            merge_decoded(&spec.merge, me, &base, &sb.ohat_q[..], zp_o, s_o, values);
        }

        // 6. Q head on [cop, h_t] (integer path, f32 Q-values).
        let qi = model.act(ActPoint::QIn);
        // The input [cop, h_t] quantized part by part (two plain loops; a chained iterator
        // costs a state check per element). The same values as one loop over the chain.
        let (cop_in, h_in) = (&cop.values[..s_dim], &h[..]);
        let qh = spec.q_hidden as usize;
        if scheme.wide(ActPoint::QIn) {
            // Int8V2 / Int8V3: int16 input, f32 hidden layer (ReLU in f32), f32 last layer.
            let inv = recip(qi.scale);
            let (qa, qb) = sw.qin.split_at_mut(s_dim.min(sw.qin.len()));
            for (q, &x) in qa.iter_mut().zip(cop_in) {
                *q = quantize_act16_recip(x, inv, qi.zero_point);
            }
            for (q, &x) in qb.iter_mut().zip(h_in) {
                *q = quantize_act16_recip(x, inv, qi.zero_point);
            }
            let q1 = model.layer(Layer::Q1);
            let hid = &mut sf.gi[..qh];
            dense_dequant_with(
                q1.weight,
                q1.cols,
                &sw.qin[..s_dim + hn],
                q1.bias_i32(),
                q1.scale(),
                true,
                hid,
            );
            let q2 = model.layer(Layer::Q2);
            dense_f32(
                q2.weight_f32(),
                q2.cols,
                hid,
                q2.bias_f32(),
                &mut self.q[..a],
            );
        } else {
            let inv = recip(qi.scale);
            let (qa, qb) = sb.qin_q.split_at_mut(s_dim.min(sb.qin_q.len()));
            for (q, &x) in qa.iter_mut().zip(cop_in) {
                *q = quantize_act_recip(x, inv, qi.zero_point);
            }
            for (q, &x) in qb.iter_mut().zip(h_in) {
                *q = quantize_act_recip(x, inv, qi.zero_point);
            }
            requant(
                model.layer(Layer::Q1),
                &sb.qin_q[..s_dim + hn],
                model.act(ActPoint::Q1).zero_point,
                true,
                sb.q1,
            );
            let q2 = model.layer(Layer::Q2);
            dense_dequant(
                q2.weight,
                q2.cols,
                &sb.q1[..qh],
                q2.bias_i32(),
                q2.scale(),
                &mut self.q[..a],
            );
        }
        let action = argmax_available(&self.q[..a], avail).ok_or(AgentError::NoAvailableAction)?;

        // 7. Outgoing message from [z_lop, h_t].
        sf.feat[l..l + hn].copy_from_slice(h);
        hybrid_max(
            model.layer(Layer::MsgEnc),
            &sf.feat[..l + hn],
            max_z.max(max_h1),
            true,
            sb.xq,
            sf.msg,
        );
        let mut payload = Payload::new();
        let _ = payload.resize(spec.msg_bytes as usize, 0);
        // Lengths come from the validated spec, so encoding cannot fail; keep zeros if it did.
        let _ = codec::encode(&sf.msg[..m], &spec.msg_clip, spec.msg_bits, &mut payload);

        self.last_action = Some(action as u8);
        Ok(StepOutput {
            action: action as u8,
            payload,
            inbox: stats,
        })
    }

    /// The COP formed at the last step.
    pub fn cop(&self) -> &Cop {
        &self.cop
    }

    /// The GRU hidden state (length `hidden`).
    pub fn hidden(&self) -> &[f32] {
        let hn = self.model.spec().hidden as usize;
        &self.h[..hn]
    }

    /// The Q-values of the last step (length `n_actions`).
    pub fn q_values(&self) -> &[f32] {
        &self.q[..self.model.spec().n_actions as usize]
    }

    /// The action taken at the last step (`None` before the first step).
    pub fn last_action(&self) -> Option<u8> {
        self.last_action
    }

    /// This agent's index.
    pub fn index(&self) -> usize {
        self.index as usize
    }

    /// The model it runs.
    pub fn model(&self) -> &'m Model<'a> {
        self.model
    }
}
