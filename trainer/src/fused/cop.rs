//! The COP agent network on flat parameters: the same network, parameter names and semantics
//! as [`crate::methods::cop::CopAgent`] (see its module docs for the architecture), with the
//! forward and backward written out.
//!
//! # Where the time steps are batched
//! Only what depends on the previous step's hidden state or messages runs per step:
//! the attention query's `h_{t-1}` block, keys and values of `m_{t-1}`, the attention itself,
//! the GRU's `z_cop` block and hidden product, and the message's `h_t` block. The LOP
//! autoencoder, the `z_lop` and action blocks of every layer, the state decoder, the merge and
//! the Q head run once over all `(T+1) B N` rows. Backward mirrors this: the Q head, merge,
//! state decoder and LOP are batched; the reverse loop carries `dh` and `dm` one step back;
//! every weight gradient is one GEMM over all steps after the loop.
//!
//! # Stacked products
//! Layers that read the same input run as one GEMM on a stacked copy of their weight blocks
//! (`Stacked`, rebuilt from the parameters per pass), their outputs side by side in one tape
//! buffer read through strided views:
//! - `z_lop` -> `zc = [d1 | query | gi | mraw]` (LOP decoder, and the `z_lop` blocks of the
//!   query, the GRU input and the message), over all steps;
//! - `h_t` -> `[gh_t | query_t | mraw_{t-1}]` (GRU hidden gates, the query's and the previous
//!   message's `h` blocks), one GEMM per step;
//! - `h_t` -> `hc = [s' | q1]` (state decoder, Q head's `h` block), over all steps;
//! - `m_{t-1}` -> `[keys | values]`, per step.
//!
//! The backward runs the same stacks transposed: `dz = dzc W_z` and `dW_z = dzc^T z` over all
//! steps, `d h_t += [d gh_t | d query_t | d mraw_{t-1}] W_h` per step and its weight gradient
//! over all steps, likewise for `hc` and the keys and values. The one-hot action block of the
//! GRU input and the Q head's output layer backward (one taken action per row) skip zeros
//! ([`super::linalg::sparse_nn`]). A stacked forward computes every element as the separate
//! products did (same sums in the same order); the backward's stacked inner dimensions add
//! the same terms in another order.
//!
//! # Backward of each block (per row, `g` = incoming gradient)
//! - Message quantizer (straight-through, PACT): `d raw = g` where `|raw| < c`, else 0 and
//!   `d c += sign(raw) g`; `d raw_clip = d c * sigmoid(raw_clip)` (softplus').
//! - Attention, per head, over linked senders `j`: `d alpha_j = g . v_j`, `d v_j += alpha_j g`,
//!   `d s_j = alpha_j (d alpha_j - sum_k alpha_k d alpha_k)`, `d q += sum_j d s_j k_j / sqrt(dh)`,
//!   `d k_j += d s_j q / sqrt(dh)`.
//! - GRU: see [`super::layers::Gru::step_backward`].
//! - Merge: `d o'[src] += scale g` where the dim is taken from the observation, else
//!   `d s' += g`.

// Index loops over several parallel arrays (attention weights, masks, rows) read clearer than
// zipped iterators here.
#![allow(clippy::needless_range_loop)]

use super::batch::{Batch, BatchSums};
use super::kernels;
use super::layers::{relu, relu_backward, reuse, sigmoid, sized, Gru, Lin};
use super::linalg::{
    add_to, add_to_t, bias_grad, gemm_nn, gemm_nt, gemm_tn, put, sparse_nn, sparse_tn, Mat, MatMut,
};
use super::params::{Init, Layout, Pid, View};
use crate::config::{TdGradient, TrainConfig};
use crate::env::EnvDims;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use runtime::spec::{MsgBits, Spec, NO_OBS};

/// The COP merge table as plain arrays (per agent `i` and ego dim `k`), built from the model
/// spec exactly as the runtime reads it.
#[derive(Clone, Debug, PartialEq)]
pub struct MergePlan {
    /// Agents.
    pub n_agents: usize,
    /// Unit slots.
    pub n_units: usize,
    /// Ego dims.
    pub ego_dim: usize,
    /// Observation index of dim `k` for agent `i` (`[N, E]`; meaningful where `has_src`).
    pub gather: Vec<usize>,
    /// Dim `k` of agent `i` has an observation source (`[N, E]`).
    pub has_src: Vec<bool>,
    /// Scale per dim `[E]`.
    pub scale: Vec<f32>,
    /// Unit of each dim `[E]`.
    pub unit_of: Vec<usize>,
    /// Observation block `(start, width)` of unit `u` for agent `i` (`[N, U]`).
    pub blocks: Vec<(usize, usize)>,
    /// Per agent, the dims with an observation source and that source: `(k, gather)`.
    pub sources: Vec<Vec<(usize, usize)>>,
}

impl MergePlan {
    /// The plan of `spec`.
    pub fn new(spec: &Spec) -> Self {
        let (na, nu, s) = (
            spec.n_agents as usize,
            spec.n_units(),
            spec.ego_dim as usize,
        );
        let lay = &spec.obs_layout;
        // The runtime's block rule.
        let block = |i: usize, u: usize| lay.block(i, u, na);
        let mut gather = vec![0usize; na * s];
        let mut has_src = vec![false; na * s];
        let mut blocks = Vec::with_capacity(na * nu);
        for i in 0..na {
            for u in 0..nu {
                let (st, w, _) = block(i, u);
                blocks.push((st, w));
            }
            for (k, e) in spec.merge.iter().enumerate() {
                let (st, _, is_own) = block(i, e.unit as usize);
                let off = if is_own { e.own_offset } else { e.other_offset };
                if off != NO_OBS {
                    gather[i * s + k] = st + off as usize;
                    has_src[i * s + k] = true;
                }
            }
        }
        let sources = (0..na)
            .map(|i| {
                (0..s)
                    .filter(|&k| has_src[i * s + k])
                    .map(|k| (k, gather[i * s + k]))
                    .collect()
            })
            .collect();
        MergePlan {
            sources,
            n_agents: na,
            n_units: nu,
            ego_dim: s,
            gather,
            has_src,
            scale: spec.merge.iter().map(|e| e.scale).collect(),
            unit_of: spec.merge.iter().map(|e| e.unit as usize).collect(),
            blocks,
        }
    }

    /// Unit visibility of agent `i` from its observation: the unit's block is not all zero,
    /// the agent itself always.
    pub fn visible(&self, i: usize, obs: &[f32], out: &mut [bool]) {
        for (u, v) in out.iter_mut().enumerate().take(self.n_units) {
            let (st, w) = self.blocks[i * self.n_units + u];
            *v = u == i || obs[st..st + w].iter().any(|x| x.abs() > 0.0);
        }
    }
}

/// Index tables of the local-consistency loss (the tch method's
/// [`crate::methods::cop::local_consistency_loss`], same formula): per unit slot the ego dims of
/// its decoded health, `dx`, `dy`, and `(32 / sight)^2`.
#[derive(Clone, Debug, PartialEq)]
struct LocalPlan {
    health: Vec<usize>,
    dx: Vec<usize>,
    dy: Vec<usize>,
    inv_sight2: f32,
    n_units: usize,
    /// Agents (slots `0..n_agents` are allies, the rest enemies).
    n_agents: usize,
    /// Sight range (cells) and map size (cells; ego positions are divided by it), for the
    /// counterfactual-s0 loss.
    sight: f32,
    map_size: f32,
}

/// The network's sizes.
#[derive(Clone, Copy, Debug)]
struct Sizes {
    n: usize,
    o: usize,
    e: usize,
    a: usize,
    eh: usize,
    l: usize,
    h: usize,
    k: usize,
    dh: usize,
    d: usize,
    m: usize,
    qh: usize,
}

/// The COP network.
#[derive(Clone, Debug)]
pub struct CopNet {
    lop_e1: Lin,
    lop_e2: Lin,
    lop_d1: Lin,
    lop_d2: Lin,
    att_q: Lin,
    att_k: Lin,
    att_v: Lin,
    gru: Gru,
    init: Lin,
    state_dec: Lin,
    q1: Lin,
    q2: Lin,
    msg: Lin,
    clip_raw: Pid,
    merge: Option<MergePlan>,
    local: Option<LocalPlan>,
    w_local: f32,
    sz: Sizes,
    bits: MsgBits,
    comm_range: f32,
    dropout: f64,
    learn_clip: bool,
    td: TdGradient,
    w_lop: f32,
    w_cop: f32,
    w_s0_cf: f32,
    /// `aux.s0_cf_horizon`: the steps the counterfactual-s0 loss unrolls (1: the first step
    /// only, [`CopNet::counterfactual_s0`]; more: [`CopNet::counterfactual_s0_unroll`]).
    s0_cf_horizon: usize,
}

/// Stacked copies of weight blocks that share an input, so one GEMM computes them all
/// (rebuilt from the parameters at every forward and backward; a few thousand floats).
#[derive(Clone, Debug, Default)]
struct Stacked {
    /// `[ZC, L]`: the `z_lop` blocks of `lop_d1`, `att_q`, `gru.w_ih` and `msg`, stacked.
    wz: Vec<f32>,
    /// `[HS, H]`: `gru.w_hh` and the `h` blocks of `att_q` and `msg`.
    wh: Vec<f32>,
    /// `[HC, H]`: `state_dec` and the `h` block of `q1`.
    wpost: Vec<f32>,
    /// `[2D, M]`: `att_k` over `att_v`.
    wkv: Vec<f32>,
    /// `[A, 3H]`: the action block of `gru.w_ih`, transposed.
    wa_t: Vec<f32>,
}

/// Column layout of the stacked products (see [`CopTape`]).
#[derive(Clone, Copy, Debug)]
struct Cols {
    /// Width of `zc`: `d1 | query | gi | mraw`.
    zc: usize,
    /// Offsets of the query, `gi` and `mraw` in `zc` (`d1` starts at 0).
    zq: usize,
    zgi: usize,
    zm: usize,
    /// Width of the per-step product of `h`: `gh | query | mraw`.
    hs: usize,
    /// Offsets of the query and `mraw` in it.
    pq: usize,
    pm: usize,
    /// Width of `hc`: `s' | q1`.
    hc: usize,
}

/// Activations of one unroll (rows `[(T+1) B N]`, time-major, unless noted). Buffers keep
/// their size across updates of the same batch shape and are not cleared: every element a
/// pass reads is written by it first.
#[derive(Clone, Debug, Default)]
pub struct CopTape {
    w: Stacked,
    e1: Vec<f32>,
    z: Vec<f32>,
    /// `[.., ZC]`: `relu(lop_d1)` | attention query | GRU input pre-activation `gi` (all
    /// blocks and the bias) | raw message `mraw` (both blocks and the bias).
    zc: Vec<f32>,
    ohat: Vec<f32>,
    /// Keys | values of the messages received at step t `[.., 2D]` (steps with an inbox).
    kv: Vec<f32>,
    /// `[(T+1), B, K, N, N]`.
    alpha: Vec<f32>,
    zcop: Vec<f32>,
    gr: Vec<f32>,
    gz: Vec<f32>,
    gn: Vec<f32>,
    ghn: Vec<f32>,
    /// `h_0` at rows `0 ..`, `h_t` at `(t + 1) R ..`.
    hs: Vec<f32>,
    sent: Vec<f32>,
    /// Links of messages sent at step t `[(T+1), B, N(recv), N(send)]`.
    links: Vec<f32>,
    /// Messages and links before the first step `[B N, M]`, `[B, N, N]` (zero in training).
    sent0: Vec<f32>,
    links0: Vec<f32>,
    /// `[.., E + QH]`: `s'` | Q head hidden layer (after its ReLU).
    hc: Vec<f32>,
    take: Vec<bool>,
    cop: Vec<f32>,
    /// The state decoder's `s'` `[(T+1) B N, E]`, before the merge (kept for the actor and
    /// `diagnose-s0`; the update reads it from `hc`).
    s_hat: Vec<f32>,
    /// Q values `[(T+1) B N, A]`.
    pub q: Vec<f32>,
    /// `[T + 1, B N, H, M]` of the last forward.
    shape: [usize; 4],
    clip: Vec<f32>,
    /// The per-step product `h_t W_h^T` `[B N, HS]`.
    ph: Vec<f32>,
    vis: Vec<bool>,
    // Backward scratch.
    /// `[.., E + QH]`: `d s'` | `d q1`.
    dhc: Vec<f32>,
    dcop: Vec<f32>,
    dh_local: Vec<f32>,
    dohat: Vec<f32>,
    /// `[.., ZC]`, the gradient of `zc`: `d d1` | `d query` | `d gi` | `d mraw`.
    dzc: Vec<f32>,
    /// `[.., HS]`, row block t: `d gh_t` | `d query_t` | `d mraw_{t-1}` (what multiplies
    /// `h_t` in the per-step product).
    dph: Vec<f32>,
    dkv: Vec<f32>,
    dz: Vec<f32>,
    de1: Vec<f32>,
    dzcop: Vec<f32>,
    dh_cur: Vec<f32>,
    carried: Vec<f32>,
    dsent: Vec<f32>,
    dalpha: Vec<f32>,
    gw: Vec<f32>,
    /// The local-consistency loss's gradient w.r.t. `s'` `[.., E]`, left by
    /// [`CopNet::aux_losses`] for the backward of the same forward (`dloc_ready`).
    dloc: Vec<f32>,
    dloc_ready: bool,
    /// The counterfactual first step ([`CopNet::counterfactual_s0`]), rows `[B N]`.
    cf: CfTape,
    /// `[(T+1) B N]`, empty unless set: the links of messages sent at step t are multiplied
    /// by the sender's entry (the clean senders of [`CopNet::counterfactual_s0_unroll`]).
    cf_keep: Vec<f32>,
    /// `[(T+1) B N, E]`, empty unless set: a gradient w.r.t. `s'` that [`CopNet::backward`]
    /// adds to the auxiliary losses' (the multi-step counterfactual-s0 loss's).
    ds_extra: Vec<f32>,
}

/// The multi-step counterfactual-s0 loss's own unroll ([`CopNet::counterfactual_s0_unroll`]):
/// the first `K` steps of the batch with `s0_cf` and its tape (buffers reused across updates).
#[derive(Clone, Debug, Default)]
pub struct CfUnroll {
    batch: Batch,
    tape: Box<CopTape>,
    dq: Vec<f32>,
    mask: Vec<f32>,
}

/// The multi-step counterfactual-s0 loss's inputs from a batch alone (per (row, enemy):
/// `t0` the first step's target, `present` the enemy at s0; per step row: `keep` the row's
/// sender still clean; per (step row, enemy): `terms` (mask, tx, ty)).
struct UnrollTerms {
    t0: Vec<(f32, f32)>,
    present: Vec<f32>,
    keep: Vec<f32>,
    terms: Vec<(f32, f32, f32)>,
}

/// The counterfactual-s0 loss's first step (rows `[B N]`): its `s0_cf`, `h_0`, the GRU's
/// hidden product, gates and `h_1`, `s'`, and the loss's gradient w.r.t. `s'`; `ready` while
/// that gradient belongs to the last forward (set by [`CopNet::counterfactual_s0`], consumed
/// by [`CopNet::backward`]).
#[derive(Clone, Debug, Default)]
struct CfTape {
    s0: Vec<f32>,
    h0: Vec<f32>,
    gh: Vec<f32>,
    h1: Vec<f32>,
    gr: Vec<f32>,
    gz: Vec<f32>,
    gn: Vec<f32>,
    ghn: Vec<f32>,
    s: Vec<f32>,
    ds: Vec<f32>,
    dh: Vec<f32>,
    dgi: Vec<f32>,
    dgh: Vec<f32>,
    dh0: Vec<f32>,
    ready: bool,
}

/// `softplus` with PyTorch's threshold (identity above 20) and its derivative (the message
/// clips `c = softplus(raw)`, which the export writes into the model file).
pub fn softplus(x: f32) -> (f32, f32) {
    if x > 20.0 {
        (x, 1.0)
    } else {
        (x.exp().ln_1p(), sigmoid(x))
    }
}

/// `softplus(raw) = clip`, inverted.
fn softplus_inv(c: f64) -> f64 {
    if c > 20.0 {
        c
    } else {
        c.exp_m1().ln()
    }
}

/// The recurrent state between two rollout steps: `h_t`, the messages sent at t and their
/// links (who hears whom at t + 1).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CopCarry {
    /// `[B N, H]`.
    pub h: Vec<f32>,
    /// `[B N, M]`.
    pub sent: Vec<f32>,
    /// `[B, N, N]`.
    pub links: Vec<f32>,
}

impl CopTape {
    /// The state after the last step of the last forward.
    pub fn carry_out(&self, carry: &mut CopCarry) {
        let [t1, r, h, m] = self.shape;
        let nn = self.links.len() / t1.max(1);
        carry.h.clear();
        carry
            .h
            .extend_from_slice(&self.hs[t1 * r * h..(t1 + 1) * r * h]);
        carry.sent.clear();
        carry
            .sent
            .extend_from_slice(&self.sent[(t1 - 1) * r * m..t1 * r * m]);
        carry.links.clear();
        carry
            .links
            .extend_from_slice(&self.links[(t1 - 1) * nn..t1 * nn]);
    }

    /// The merged COP `[(T+1) B N, E]` of the last forward.
    pub fn cop(&self) -> &[f32] {
        &self.cop
    }

    /// The state decoder's `s'` `[(T+1) B N, E]` of the last forward.
    pub fn s_hat(&self) -> &[f32] {
        &self.s_hat
    }
}

/// Auxiliary loss values of one unroll (weighted, as logged).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CopAux {
    /// `w_lop * MSE(o', o)`.
    pub lop: f64,
    /// `w_cop * MSE(s', ego)`.
    pub cop: f64,
    /// `w_local * (L_seen + L_unseen)`, if the loss is on (world maps, `w_local > 0`).
    pub local: Option<f64>,
}

impl CopNet {
    /// Parameters under `agent.` for `dims` per `cfg`; `spec` is the map's runtime spec
    /// (`None` off the world maps: no merge, the COP is `s'`).
    pub fn new(l: &mut Layout, dims: EnvDims, cfg: &TrainConfig, spec: Option<&Spec>) -> Self {
        let c = &cfg.cop;
        let bits = crate::methods::cop::msg_bits(c);
        let k = c.resolved_heads() as usize;
        let dh = c.head_dim as usize;
        let sz = Sizes {
            n: dims.n_agents,
            o: dims.obs_dim,
            e: dims.ego_dim,
            a: dims.n_actions,
            eh: c.lop_hidden as usize,
            l: c.z_lop as usize,
            h: cfg.agent.hidden as usize,
            k,
            dh,
            d: k * dh,
            m: c.message_bytes as usize * 8 / bits.bits() as usize,
            qh: c.q_hidden as usize,
        };
        let Sizes {
            o,
            e,
            a,
            eh,
            l: zl,
            h,
            d,
            m,
            qh,
            ..
        } = sz;
        let lin =
            |lay: &mut Layout, name: &str, i, out| Lin::new(lay, &format!("agent.{name}"), i, out);
        // Registration order does not matter (names carry the identity); it follows the
        // network's data flow.
        let lop_e1 = lin(l, "lop_e1", o, eh);
        let lop_e2 = lin(l, "lop_e2", eh, zl);
        let lop_d1 = lin(l, "lop_d1", zl, eh);
        let lop_d2 = lin(l, "lop_d2", eh, o);
        let att_q = Lin::no_bias(l, "agent.att_q", zl + h, d);
        let att_k = Lin::no_bias(l, "agent.att_k", m, d);
        let att_v = Lin::no_bias(l, "agent.att_v", m, d);
        let gru = Gru::new(l, "agent.gru", zl + d + a, h);
        let init = lin(l, "init", e, h);
        let state_dec = lin(l, "state_dec", h, e);
        let q1 = lin(l, "q1", e + h, qh);
        let q2 = lin(l, "q2", qh, a);
        let msg = lin(l, "msg", zl + h, m);
        let clip_raw = l.add(
            "agent.msg_clip_raw",
            &[m],
            Init::Const(softplus_inv(c.clip_init)),
        );
        CopNet {
            lop_e1,
            lop_e2,
            lop_d1,
            lop_d2,
            att_q,
            att_k,
            att_v,
            gru,
            init,
            state_dec,
            q1,
            q2,
            msg,
            clip_raw,
            merge: spec.map(MergePlan::new),
            local: spec
                .and(firmware_sim::world::MapId::from_name(&cfg.map))
                .map(|map| {
                    let ud = crate::eval::hallucination::UnitDims::of_map(map);
                    LocalPlan {
                        n_units: ud.health.len(),
                        health: ud.health,
                        dx: ud.dx,
                        dy: ud.dy,
                        inv_sight2: (ud.pos_scale / ud.sight).powi(2) as f32,
                        n_agents: ud.n_agents,
                        sight: ud.sight as f32,
                        map_size: ud.pos_scale as f32,
                    }
                }),
            w_local: cfg.aux.w_local as f32,
            sz,
            bits,
            comm_range: c.comm_range,
            dropout: c.message_dropout,
            learn_clip: c.learn_clip,
            td: c.td_gradient,
            w_lop: cfg.aux.w_lop as f32,
            w_cop: cfg.aux.w_cop as f32,
            w_s0_cf: cfg.aux.w_s0_counterfactual as f32,
            s0_cf_horizon: cfg.aux.s0_cf_horizon.max(1) as usize,
        }
    }
}

impl CopNet {
    fn cols(&self) -> Cols {
        let Sizes {
            eh, h, d, m, e, qh, ..
        } = self.sz;
        Cols {
            zc: eh + d + 3 * h + m,
            zq: eh,
            zgi: eh + d,
            zm: eh + d + 3 * h,
            hs: 3 * h + d + m,
            pq: 3 * h,
            pm: 3 * h + d,
            hc: e + qh,
        }
    }

    /// Copies the stacked weight blocks of `p` into `w`.
    fn stack(&self, p: View<'_>, w: &mut Stacked) {
        let Sizes {
            e,
            a,
            l: zl,
            h,
            d,
            m,
            qh,
            eh,
            ..
        } = self.sz;
        let c = self.cols();
        let wih = self.gru.wih(p);
        let (wq, wm) = (self.att_q.wm(p), self.msg.wm(p));
        reuse(&mut w.wz, c.zc * zl);
        let mut at = 0;
        for blk in [
            self.lop_d1.wm(p),
            wq.cols(0, zl),
            wih.cols(0, zl),
            wm.cols(0, zl),
        ] {
            put(&mut w.wz[at..], blk);
            at += blk.rows * zl;
        }
        reuse(&mut w.wh, c.hs * h);
        let mut at = 0;
        for blk in [self.gru.whh(p), wq.cols(zl, h), wm.cols(zl, h)] {
            put(&mut w.wh[at..], blk);
            at += blk.rows * h;
        }
        reuse(&mut w.wpost, c.hc * h);
        put(&mut w.wpost, self.state_dec.wm(p));
        put(&mut w.wpost[e * h..], self.q1.wm(p).cols(e, h));
        debug_assert_eq!(self.q1.o, qh);
        reuse(&mut w.wkv, 2 * d * m);
        put(&mut w.wkv, self.att_k.wm(p));
        put(&mut w.wkv[d * m..], self.att_v.wm(p));
        reuse(&mut w.wa_t, a * 3 * h);
        let wa = wih.cols(zl + d, a);
        for k in 0..3 * h {
            for c in 0..a {
                w.wa_t[c * 3 * h + k] = wa.data[k * wa.ld + c];
            }
        }
        let _ = eh;
    }

    /// `h_0 = tanh(W_init s0 + b)` for the `rows` egocentric initial states `s0` (`[rows, E]`)
    /// into `h` (`[rows, H]`), as the first step of [`CopNet::forward`] computes it.
    pub fn initial_hidden(&self, p: View<'_>, s0: &[f32], rows: usize, h: &mut Vec<f32>) {
        sized(h, rows * self.sz.h);
        self.init.forward(p, Mat::new(s0, rows, self.sz.e), h);
        for v in h.iter_mut() {
            *v = v.tanh();
        }
    }

    /// The state decoder `s' = W_s h + b` for `rows` hidden states (`[rows, H]`) into `s`
    /// (`[rows, E]`).
    pub fn decode_state(&self, p: View<'_>, h: &[f32], rows: usize, s: &mut Vec<f32>) {
        sized(s, rows * self.sz.e);
        self.state_dec.forward(p, Mat::new(h, rows, self.sz.h), s);
    }

    /// Unrolls the batch; Q values land in `tape.q`. `dropout_rng`: message dropout (online
    /// training unrolls only; `None` for rollouts and the target network).
    ///
    /// `carry`: the state before the first step (rollouts, one step at a time); `None` starts
    /// an episode: `h_0` from s0 and an empty inbox.
    pub fn forward(
        &self,
        p: View<'_>,
        bt: &Batch,
        tape: &mut CopTape,
        mut dropout_rng: Option<&mut ChaCha8Rng>,
        carry: Option<&CopCarry>,
    ) {
        let Sizes {
            n,
            o,
            e,
            a,
            eh,
            l: zl,
            h,
            k,
            d,
            m,
            qh,
            ..
        } = self.sz;
        let c = self.cols();
        let (b, t1) = (bt.b, bt.steps());
        let r = b * n;
        let tr = t1 * r;
        let bnn = b * n * n;
        self.stack(p, &mut tape.w);
        tape.dloc_ready = false;
        tape.cf.ready = false;
        // Clips.
        reuse(&mut tape.clip, m);
        for (cl, &raw) in tape.clip.iter_mut().zip(p.get(self.clip_raw)) {
            *cl = softplus(raw).0;
        }
        // Everything before the recurrence, block by block of rows (a block's activations
        // stay in cache from one layer to the next): the LOP encoder; every layer reading
        // z_lop in one GEMM (LOP decoder, and the z_lop blocks of the query, the GRU input and
        // the message), then their biases, the decoder's ReLU and the GRU input's one-hot
        // action block (a column of W_ih, added where the action is); the LOP decoder's output.
        reuse(
            &mut tape.vis,
            self.merge.as_ref().map_or(0, |mp| mp.n_units),
        );
        reuse(&mut tape.e1, tr * eh);
        reuse(&mut tape.z, tr * zl);
        reuse(&mut tape.zc, tr * c.zc);
        reuse(&mut tape.ohat, tr * o);
        let (bd1, bih) = (p.get(self.lop_d1.b.expect("bias")), p.get(self.gru.b_ih));
        let bm = p.get(self.msg.b.expect("bias"));
        for (r0, nr) in row_blocks(tr) {
            let e1 = &mut tape.e1[r0 * eh..(r0 + nr) * eh];
            self.lop_e1
                .forward(p, Mat::new(&bt.obs[r0 * o..(r0 + nr) * o], nr, o), e1);
            relu(e1);
            let z = &mut tape.z[r0 * zl..(r0 + nr) * zl];
            self.lop_e2.forward(p, Mat::new(e1, nr, eh), z);
            let zc = &mut tape.zc[r0 * c.zc..(r0 + nr) * c.zc];
            gemm_nt(
                MatMut::new(zc, nr, c.zc),
                Mat::new(z, nr, zl),
                Mat::new(&tape.w.wz, c.zc, zl),
                false,
            );
            for (k, row) in zc.chunks_exact_mut(c.zc).enumerate() {
                relu_bias(&mut row[..eh], bd1);
                let gi = &mut row[c.zgi..c.zgi + 3 * h];
                let la = &bt.last_action[(r0 + k) * a..(r0 + k + 1) * a];
                for (ci, &v) in la.iter().enumerate() {
                    if v != 0.0 {
                        kernels::axpy(gi, v, &tape.w.wa_t[ci * 3 * h..(ci + 1) * 3 * h]);
                    }
                }
                add_row(gi, bih);
                add_row(&mut row[c.zm..c.zm + m], bm);
            }
            self.lop_d2.forward(
                p,
                Mat::strided(zc, nr, eh, c.zc),
                &mut tape.ohat[r0 * o..(r0 + nr) * o],
            );
        }
        // The recurrence.
        reuse(&mut tape.hs, (t1 + 1) * r * h);
        reuse(&mut tape.sent0, r * m);
        reuse(&mut tape.links0, bnn);
        match carry {
            Some(cr) => {
                tape.hs[..r * h].copy_from_slice(&cr.h);
                tape.sent0.copy_from_slice(&cr.sent);
                tape.links0.copy_from_slice(&cr.links);
            }
            None => {
                tape.sent0.fill(0.0);
                tape.links0.fill(0.0);
                // h_0 = tanh(W_init s0 + b).
                self.init
                    .forward(p, Mat::new(&bt.ego_s0, r, e), &mut tape.hs[..r * h]);
                for v in &mut tape.hs[..r * h] {
                    *v = v.tanh();
                }
            }
        }
        reuse(&mut tape.kv, tr * 2 * d);
        reuse(&mut tape.zcop, tr * d);
        reuse(&mut tape.alpha, t1 * b * k * n * n);
        for v in [&mut tape.gr, &mut tape.gz, &mut tape.gn, &mut tape.ghn] {
            reuse(v, tr * h);
        }
        reuse(&mut tape.sent, tr * m);
        reuse(&mut tape.links, t1 * bnn);
        reuse(&mut tape.ph, r * c.hs);
        let wih_cop = self.gru.wih(p).cols(zl, d);
        let b_hh = p.get(self.gru.b_hh);
        for step in 0..t1 {
            let rs = step * r;
            // One product of h_{step}: the GRU's hidden gates, the query's h block, and the h
            // block of the message sent at step - 1.
            gemm_nt(
                MatMut::new(&mut tape.ph, r, c.hs),
                Mat::new(&tape.hs[rs * h..(rs + r) * h], r, h),
                Mat::new(&tape.w.wh, c.hs, h),
                false,
            );
            if step > 0 {
                self.messages(bt, tape, step - 1, dropout_rng.as_deref_mut());
            }
            // Attention over the messages sent at step - 1 (at step 0: the carried inbox,
            // empty at an episode's start).
            let links = if step == 0 {
                &tape.links0[..]
            } else {
                &tape.links[(step - 1) * bnn..step * bnn]
            };
            let alpha = &mut tape.alpha[step * b * k * n * n..(step + 1) * b * k * n * n];
            let zcop = &mut tape.zcop[rs * d..(rs + r) * d];
            if links.iter().any(|&v| v > 0.5) {
                for row in 0..r {
                    let q = &mut tape.zc[(rs + row) * c.zc + c.zq..][..d];
                    for (qv, pv) in q.iter_mut().zip(&tape.ph[row * c.hs + c.pq..][..d]) {
                        *qv += pv;
                    }
                }
                let prev_sent = if step == 0 {
                    &tape.sent0[..]
                } else {
                    &tape.sent[(rs - r) * m..rs * m]
                };
                gemm_nt(
                    MatMut::new(&mut tape.kv[rs * 2 * d..(rs + r) * 2 * d], r, 2 * d),
                    Mat::new(prev_sent, r, m),
                    Mat::new(&tape.w.wkv, 2 * d, m),
                    false,
                );
                attention_forward(
                    self.sz,
                    b,
                    links,
                    &tape.zc[rs * c.zc..],
                    c.zc,
                    c.zq,
                    &tape.kv[rs * 2 * d..(rs + r) * 2 * d],
                    alpha,
                    zcop,
                );
                gemm_nt(
                    MatMut::strided(&mut tape.zc[rs * c.zc + c.zgi..], r, 3 * h, c.zc),
                    Mat::new(zcop, r, d),
                    wih_cop,
                    true,
                );
            } else {
                alpha.fill(0.0);
                zcop.fill(0.0);
            }
            // GRU.
            let (prev, cur) = tape.hs.split_at_mut((rs + r) * h);
            let hr = rs * h..(rs + r) * h;
            kernels::gru_forward(
                r,
                h,
                &tape.zc[rs * c.zc + c.zgi..],
                c.zc,
                &tape.ph,
                c.hs,
                b_hh,
                &prev[rs * h..],
                &mut cur[..r * h],
                &mut tape.gr[hr.clone()],
                &mut tape.gz[hr.clone()],
                &mut tape.gn[hr.clone()],
                &mut tape.ghn[hr],
            );
        }
        // The message of the last step.
        gemm_nt(
            MatMut::strided(&mut tape.ph[c.pm..], r, m, c.hs),
            Mat::new(&tape.hs[t1 * r * h..(t1 + 1) * r * h], r, h),
            Mat::new(&tape.w.wh[c.pm * h..], m, h),
            false,
        );
        self.messages(bt, tape, t1 - 1, dropout_rng);
        // After the recurrence, block by block of rows: the state decoder and the Q head's h
        // block in one GEMM, the merge, the Q head.
        reuse(&mut tape.hc, tr * c.hc);
        reuse(&mut tape.cop, tr * e);
        reuse(&mut tape.s_hat, tr * e);
        reuse(&mut tape.take, tr * e);
        reuse(&mut tape.q, tr * a);
        let (bsd, b1) = (
            p.get(self.state_dec.b.expect("bias")),
            p.get(self.q1.b.expect("bias")),
        );
        let w1cop = self.q1.wm(p).cols(0, e);
        for (r0, nr) in row_blocks(tr) {
            let hc = &mut tape.hc[r0 * c.hc..(r0 + nr) * c.hc];
            gemm_nt(
                MatMut::new(hc, nr, c.hc),
                Mat::new(&tape.hs[(r + r0) * h..(r + r0 + nr) * h], nr, h),
                Mat::new(&tape.w.wpost, c.hc, h),
                false,
            );
            let cop = &mut tape.cop[r0 * e..(r0 + nr) * e];
            let take = &mut tape.take[r0 * e..(r0 + nr) * e];
            for k in 0..nr {
                let row = r0 + k;
                let sh = &mut hc[k * c.hc..k * c.hc + e];
                add_row(sh, bsd);
                tape.s_hat[row * e..(row + 1) * e].copy_from_slice(sh);
                let (cr, tk) = (&mut cop[k * e..(k + 1) * e], &mut take[k * e..(k + 1) * e]);
                cr.copy_from_slice(sh);
                tk.fill(false);
                if let Some(mp) = &self.merge {
                    let i = row % n;
                    mp.visible(i, &bt.obs[row * o..(row + 1) * o], &mut tape.vis);
                    let oh = &tape.ohat[row * o..(row + 1) * o];
                    for &(kk, src) in &mp.sources[i] {
                        if tape.vis[mp.unit_of[kk]] {
                            tk[kk] = true;
                            cr[kk] = oh[src] * mp.scale[kk];
                        }
                    }
                }
            }
            // q1 = relu(h W1_h^T + cop W1_cop^T + b1) (the h block is already in hc).
            gemm_nt(
                MatMut::strided(&mut hc[e..], nr, qh, c.hc),
                Mat::new(cop, nr, e),
                w1cop,
                true,
            );
            for row in hc.chunks_exact_mut(c.hc) {
                relu_bias(&mut row[e..], b1);
            }
            self.q2.forward(
                p,
                Mat::strided(&hc[e..], nr, qh, c.hc),
                &mut tape.q[r0 * a..(r0 + nr) * a],
            );
        }
        tape.shape = [t1, r, h, m];
    }

    /// The messages of step `s`: adds the `h` block (in `tape.ph`) to the raw message,
    /// fake-quantizes it into `sent`, and sets who hears them at `s + 1` (`links`).
    fn messages(&self, bt: &Batch, tape: &mut CopTape, s: usize, rng: Option<&mut ChaCha8Rng>) {
        let Sizes { n, m, .. } = self.sz;
        let c = self.cols();
        let b = bt.b;
        let r = b * n;
        let rs = s * r;
        let steps = self.bits.max_code() as f32;
        for row in 0..r {
            let raw = &mut tape.zc[(rs + row) * c.zc + c.zm..][..m];
            let ph = &tape.ph[row * c.hs + c.pm..][..m];
            let sent = &mut tape.sent[(rs + row) * m..][..m];
            for kk in 0..m {
                raw[kk] += ph[kk];
                let (x, cl) = (raw[kk], tape.clip[kk]);
                let x0 = if x.is_nan() { 0.0 } else { x };
                let xc = x0.min(cl).max(-cl);
                let code = ((xc + cl) / (cl * 2.0) * steps + 0.5).floor().min(steps);
                sent[kk] = code * (cl * 2.0 / steps) - cl;
            }
        }
        let lk = &mut tape.links[s * b * n * n..(s + 1) * b * n * n];
        let r2 = self.comm_range * self.comm_range;
        let mut rng = rng;
        for bi in 0..b {
            for i in 0..n {
                for j in 0..n {
                    let (ri, rj) = (rs + bi * n + i, rs + bi * n + j);
                    let dx = bt.pos[ri * 2] - bt.pos[rj * 2];
                    let dy = bt.pos[ri * 2 + 1] - bt.pos[rj * 2 + 1];
                    let on = i != j
                        && dx * dx + dy * dy < r2
                        && bt.alive[ri] > 0.5
                        && bt.alive[rj] > 0.5;
                    let mut v = f32::from(u8::from(on));
                    if on && !tape.cf_keep.is_empty() {
                        v *= tape.cf_keep[rj];
                    }
                    if on && self.dropout > 0.0 {
                        if let Some(rng) = rng.as_deref_mut() {
                            if rng.random::<f64>() < self.dropout {
                                v = 0.0;
                            }
                        }
                    }
                    lk[(bi * n + i) * n + j] = v;
                }
            }
        }
    }

    /// The auxiliary losses of the last forward (weighted) given the step mask. Also leaves the
    /// local-consistency loss's gradient in the tape for [`CopNet::backward`] (one pass for
    /// both).
    pub fn aux_losses(&self, bt: &Batch, tape: &mut CopTape, mask: &[f32]) -> CopAux {
        let (o, e) = (self.sz.o, self.sz.e);
        let hc = self.cols().hc;
        let cnt: f64 = bt
            .whole
            .map_or_else(|| mask.iter().map(|&v| v as f64).sum::<f64>(), |w| w.mask)
            .max(1.0);
        let mut lop = 0f64;
        let mut cop = 0f64;
        for (row, &mk) in mask.iter().enumerate() {
            if mk == 0.0 {
                continue;
            }
            let se_o: f32 = (0..o)
                .map(|j| (tape.ohat[row * o + j] - bt.obs[row * o + j]).powi(2))
                .sum();
            let se_e: f32 = (0..e)
                .map(|j| (tape.hc[row * hc + j] - bt.ego[row * e + j]).powi(2))
                .sum();
            lop += (se_o * mk) as f64;
            cop += (se_e * mk) as f64;
        }
        let mut dloc = std::mem::take(&mut tape.dloc);
        reuse(&mut dloc, mask.len() * e);
        dloc.fill(0.0);
        let local = self.local_loss(bt, tape, mask, Some(&mut dloc));
        tape.dloc = dloc;
        tape.dloc_ready = true;
        CopAux {
            lop: self.w_lop as f64 * lop / (cnt * o as f64),
            cop: self.w_cop as f64 * cop / (cnt * e as f64),
            local,
        }
    }

    /// The local-consistency loss `w_local (L_seen + L_unseen)` (definition in
    /// [`crate::methods::cop::local_consistency_loss`]) of the last forward's `s'`; with
    /// `grad` (`[.., E]`), adds its gradient w.r.t. `s'`. `None` when off.
    fn local_loss_on(&self) -> bool {
        self.local.is_some() && self.merge.is_some() && self.w_local > 0.0
    }

    /// The local-consistency loss's normalisers over `bt` (step mask `mask`): the sums of
    /// its in-sight and out-of-sight weights.
    fn local_dens(
        lp: &LocalPlan,
        mp: &MergePlan,
        n: usize,
        e: usize,
        bt: &Batch,
        mask: &[f32],
    ) -> (f64, f64) {
        let nu = lp.n_units;
        let (mut den_seen, mut den_un) = (0f64, 0f64);
        for (row, &m) in mask.iter().enumerate() {
            if m == 0.0 {
                continue;
            }
            let i = row % n;
            let vis = &bt.vis[row * nu..(row + 1) * nu];
            for k in 0..e {
                if mp.has_src[i * e + k] {
                    den_seen += (m * vis[mp.unit_of[k]]) as f64;
                }
            }
            for (u, &v) in vis.iter().enumerate() {
                if u != i {
                    den_un += (m * (1.0 - v)) as f64;
                }
            }
        }
        (den_seen, den_un)
    }

    /// The sums that normalise this network's losses over `bt` (`points`: the
    /// counterfactual-s0 points of its episodes, when that loss is on), the TD loss's included:
    /// the learner adds up those of the shards of a batch into each shard's [`Batch::whole`].
    pub fn batch_sums(&self, bt: &Batch, points: Option<&[f32]>) -> BatchSums {
        let mask = bt.step_mask();
        let mut s = BatchSums {
            filled: bt.filled.iter().map(|&v| v as f64).sum(),
            mask: mask.iter().map(|&v| v as f64).sum(),
            ..BatchSums::default()
        };
        if let (Some(lp), Some(mp), true) = (&self.local, &self.merge, self.local_loss_on()) {
            (s.local_seen, s.local_unseen) =
                Self::local_dens(lp, mp, self.sz.n, self.sz.e, bt, &mask);
        }
        if let (Some(pts), Some(_)) = (points, self.s0_cf_enemies()) {
            let k = self.s0_cf_horizon.min(bt.steps());
            s.s0_cf = if self.s0_cf_horizon <= 1 {
                self.s0_cf_targets(bt, pts).iter().map(|t| t.0 as f64).sum()
            } else if k >= 2 {
                let terms = self.s0_cf_unroll_terms(bt, pts, k);
                terms.terms.iter().map(|t| t.0 as f64).sum()
            } else {
                0.0
            };
        }
        s
    }

    fn local_loss(
        &self,
        bt: &Batch,
        tape: &CopTape,
        mask: &[f32],
        mut grad: Option<&mut [f32]>,
    ) -> Option<f64> {
        let (lp, mp) = match (&self.local, &self.merge) {
            (Some(lp), Some(mp)) if self.w_local > 0.0 => (lp, mp),
            _ => return None,
        };
        let (n, e, nu) = (self.sz.n, self.sz.e, lp.n_units);
        let hc = self.cols().hc;
        let rows = mask.len();
        // Normalisers first (the whole batch's when this one is a shard of it).
        let (den_seen, den_un) = match bt.whole {
            Some(w) => (w.local_seen, w.local_unseen),
            None => Self::local_dens(lp, mp, n, e, bt, mask),
        };
        let (zs, zu) = (den_seen.max(1.0), den_un.max(1.0));
        let (mut seen, mut unseen) = (0f64, 0f64);
        let w = self.w_local;
        for row in 0..rows {
            let m = mask[row];
            if m == 0.0 {
                continue;
            }
            let i = row % n;
            let vis = &bt.vis[row * nu..(row + 1) * nu];
            let sh = &tape.hc[row * hc..row * hc + e];
            let eg = &bt.ego[row * e..(row + 1) * e];
            for k in 0..e {
                let wk = m * vis[mp.unit_of[k]];
                if mp.has_src[i * e + k] && wk != 0.0 {
                    let dlt = sh[k] - eg[k];
                    seen += (wk * dlt * dlt) as f64;
                    if let Some(g) = grad.as_deref_mut() {
                        g[row * e + k] += w * 2.0 * wk * dlt / zs as f32;
                    }
                }
            }
            for (u, &v) in vis.iter().enumerate() {
                let wu = m * (1.0 - v);
                if u == i || wu == 0.0 {
                    continue;
                }
                let (kh, kx, ky) = (lp.health[u], lp.dx[u], lp.dy[u]);
                let hv = sh[kh].max(0.0);
                let q = (sh[kx] * sh[kx] + sh[ky] * sh[ky]) * lp.inv_sight2;
                let inside = (1.0 - q).max(0.0);
                unseen += (wu * hv * inside) as f64;
                if let Some(g) = grad.as_deref_mut() {
                    let c = w * wu / zu as f32;
                    if sh[kh] > 0.0 {
                        g[row * e + kh] += c * inside;
                    }
                    if 1.0 - q > 0.0 {
                        g[row * e + kx] -= c * hv * 2.0 * sh[kx] * lp.inv_sight2;
                        g[row * e + ky] -= c * hv * 2.0 * sh[ky] * lp.inv_sight2;
                    }
                }
            }
        }
        Some(w as f64 * (seen / zs + unseen / zu))
    }

    /// The number of enemy slots the counterfactual-s0 loss draws points for, if the loss is
    /// on (a world map and `aux.w_s0_counterfactual > 0`).
    pub fn s0_cf_enemies(&self) -> Option<usize> {
        match &self.local {
            Some(lp) if self.w_s0_cf > 0.0 => Some(lp.n_units - lp.n_agents),
            _ => None,
        }
    }

    /// The horizon-1 counterfactual-s0 loss's `(mask, tx, ty)` per (row, enemy) of `bt`
    /// ([`CopNet::counterfactual_s0`]; empty when the loss is off).
    fn s0_cf_targets(&self, bt: &Batch, points: &[f32]) -> Vec<(f32, f32, f32)> {
        let (Some(ne), Some(lp)) = (self.s0_cf_enemies(), self.local.as_ref()) else {
            return Vec::new();
        };
        let (n, e) = (self.sz.n, self.sz.e);
        let r = bt.b * n;
        let (na, nu) = (lp.n_agents, lp.n_units);
        let mut targets = Vec::with_capacity(r * ne);
        let sight2 = lp.sight * lp.sight;
        for row in 0..r {
            let bi = row / n;
            let (x0, y0) = (bt.pos[row * 2], bt.pos[row * 2 + 1]);
            for en in 0..ne {
                let u = na + en;
                let pt = &points[(bi * ne + en) * 2..][..2];
                let (rx, ry) = (pt[0] - x0, pt[1] - y0);
                let (tx, ty) = (rx / lp.map_size, ry / lp.map_size);
                let present = bt.ego_s0[row * e + lp.health[u]] > 0.0;
                let far = rx * rx + ry * ry >= sight2;
                let m = if present && far {
                    bt.alive[row] * (1.0 - bt.vis[row * nu + u])
                } else {
                    0.0
                };
                targets.push((m, tx, ty));
            }
        }
        targets
    }

    /// The multi-step counterfactual-s0 loss's inputs over the first `k` steps of `bt`
    /// ([`CopNet::counterfactual_s0_unroll`]; the loss must be on).
    fn s0_cf_unroll_terms(&self, bt: &Batch, points: &[f32], k: usize) -> UnrollTerms {
        let ne = self
            .s0_cf_enemies()
            .expect("the counterfactual-s0 loss is on");
        let lp = self.local.as_ref().expect("a world map");
        let (n, e) = (self.sz.n, self.sz.e);
        let r = bt.b * n;
        let (na, nu) = (lp.n_agents, lp.n_units);
        // The first step's targets per (row, enemy) (those of the one-step loss), and the
        // offsets of the present enemies.
        let t0: Vec<(f32, f32)> = self
            .s0_cf_targets(bt, points)
            .into_iter()
            .map(|(_, tx, ty)| (tx, ty))
            .collect();
        let mut off = vec![(0f32, 0f32); r * ne];
        let mut present = vec![0f32; r * ne];
        for row in 0..r {
            for en in 0..ne {
                let u = na + en;
                let (tx, ty) = t0[row * ne + en];
                if bt.ego_s0[row * e + lp.health[u]] > 0.0 {
                    present[row * ne + en] = 1.0;
                    let (kx, ky) = (row * e + lp.dx[u], row * e + lp.dy[u]);
                    off[row * ne + en] = (tx - bt.ego_s0[kx], ty - bt.ego_s0[ky]);
                }
            }
        }
        // The masks, targets and clean senders of every step (from the batch alone).
        let valid = bt.step_mask();
        let near2 = lp.sight * lp.sight / (lp.map_size * lp.map_size);
        let mut clean = vec![1f32; r];
        let mut keep = vec![0f32; k * r];
        let mut terms = Vec::with_capacity(k * r * ne); // (mask, tx, ty)
        for t in 0..k {
            for row in 0..r {
                let rt = t * r + row;
                let mut hit = false;
                for en in 0..ne {
                    let u = na + en;
                    let (tx, ty, alive_e) = if t == 0 {
                        let (tx, ty) = t0[row * ne + en];
                        (tx, ty, present[row * ne + en])
                    } else {
                        let (ox, oy) = off[row * ne + en];
                        let eg = &bt.ego[rt * e..(rt + 1) * e];
                        let alive = f32::from(u8::from(eg[lp.health[u]] > 0.0));
                        (
                            eg[lp.dx[u]] + ox,
                            eg[lp.dy[u]] + oy,
                            alive * present[row * ne + en],
                        )
                    };
                    let near = f32::from(u8::from(tx * tx + ty * ty < near2));
                    let seen = bt.vis[rt * nu + u];
                    let m = valid[rt] * (1.0 - seen) * alive_e * (1.0 - near) * clean[row];
                    terms.push((m, tx, ty));
                    hit |= seen + near * alive_e > 0.0;
                }
                if hit {
                    clean[row] = 0.0;
                }
                keep[rt] = clean[row];
            }
        }
        UnrollTerms {
            t0,
            present,
            keep,
            terms,
        }
    }

    /// The counterfactual-s0 points of a batch of `b` episodes, `[B, E, 2]` (cells, the tch
    /// method's layout): coordinate after coordinate (episode, enemy, then x before y),
    /// `u * map_size` with `u = rng.random::<f32>()` uniform in `[0, 1)`. `None` when the loss
    /// is off.
    pub fn draw_s0_cf_points(&self, b: usize, rng: &mut ChaCha8Rng) -> Option<Vec<f32>> {
        let ne = self.s0_cf_enemies()?;
        let ms = self.local.as_ref()?.map_size;
        Some((0..b * ne * 2).map(|_| rng.random::<f32>() * ms).collect())
    }

    /// The counterfactual-s0 loss `w_s0_counterfactual * L_s0cf` (the tch method's
    /// [`crate::methods::cop::CopAgent::counterfactual_s0_loss`], same formula, masks and
    /// normalisation; docs/TRAINER.md) of the batch of the last forward of `tape` (a training
    /// unroll: started from `s0` with an empty inbox), with enemy `e` of episode `b` moved to
    /// `points[(b E + e) 2 ..][..2]` (cells, [`CopNet::draw_s0_cf_points`]). `s0_cf` is
    /// `ego_s0` with every present enemy row's `dx, dy` set to `(p - pos_i) / 32`; the first
    /// step runs again from `h_0 = tanh(W_init s0_cf + b)` on the recorded step-0 inputs (it
    /// reuses the forward's step-0 GRU input `gi`: `z_lop`, action and bias; `z_cop = 0`), and
    /// with its state decoding `s'`,
    /// `m = alive_0 (1 - vis_0[e]) [s0 health of e > 0] [|p - pos_i| >= sight]`,
    /// `L = sum m ((s'_dx - dx_cf)^2 + (s'_dy - dy_cf)^2) / max(1, 2 sum m)`.
    /// Leaves the gradient w.r.t. that `s'` in the tape for [`CopNet::backward`] of the same
    /// forward. `None` when the loss is off.
    pub fn counterfactual_s0(
        &self,
        p: View<'_>,
        bt: &Batch,
        tape: &mut CopTape,
        points: &[f32],
    ) -> Option<f64> {
        let ne = self.s0_cf_enemies()?;
        let lp = self.local.as_ref()?;
        let Sizes { n, e, h, .. } = self.sz;
        let c = self.cols();
        let r = bt.b * n;
        let na = lp.n_agents;
        assert_eq!(points.len(), bt.b * ne * 2, "points [B, E, 2]");
        // The mask and the targets `(p - pos_i) / 32` per (row, enemy), and s0_cf.
        let targets = self.s0_cf_targets(bt, points);
        let cf = &mut tape.cf;
        reuse(&mut cf.s0, r * e);
        cf.s0.copy_from_slice(&bt.ego_s0[..r * e]);
        for row in 0..r {
            for en in 0..ne {
                let u = na + en;
                if bt.ego_s0[row * e + lp.health[u]] > 0.0 {
                    let (_, tx, ty) = targets[row * ne + en];
                    cf.s0[row * e + lp.dx[u]] = tx;
                    cf.s0[row * e + lp.dy[u]] = ty;
                }
            }
        }
        // h_0 = tanh(W_init s0_cf + b), then the first step as the forward runs it.
        reuse(&mut cf.h0, r * h);
        self.init.forward(p, Mat::new(&cf.s0, r, e), &mut cf.h0);
        for v in &mut cf.h0 {
            *v = v.tanh();
        }
        reuse(&mut cf.gh, r * 3 * h);
        gemm_nt(
            MatMut::new(&mut cf.gh, r, 3 * h),
            Mat::new(&cf.h0, r, h),
            self.gru.whh(p),
            false,
        );
        for v in [&mut cf.h1, &mut cf.gr, &mut cf.gz, &mut cf.gn, &mut cf.ghn] {
            reuse(v, r * h);
        }
        kernels::gru_forward(
            r,
            h,
            &tape.zc[c.zgi..],
            c.zc,
            &cf.gh,
            3 * h,
            p.get(self.gru.b_hh),
            &cf.h0,
            &mut cf.h1,
            &mut cf.gr,
            &mut cf.gz,
            &mut cf.gn,
            &mut cf.ghn,
        );
        reuse(&mut cf.s, r * e);
        self.state_dec.forward(p, Mat::new(&cf.h1, r, h), &mut cf.s);
        // The loss and its gradient w.r.t. s'.
        reuse(&mut cf.ds, r * e);
        cf.ds.fill(0.0);
        let (mut num, mut cnt) = (0f64, 0f64);
        for row in 0..r {
            for en in 0..ne {
                let (m, tx, ty) = targets[row * ne + en];
                if m == 0.0 {
                    continue;
                }
                let u = na + en;
                let (kx, ky) = (row * e + lp.dx[u], row * e + lp.dy[u]);
                let (ex, ey) = (cf.s[kx] - tx, cf.s[ky] - ty);
                num += (m * (ex * ex + ey * ey)) as f64;
                cnt += m as f64;
                cf.ds[kx] += 2.0 * m * ex;
                cf.ds[ky] += 2.0 * m * ey;
            }
        }
        let z = (2.0 * bt.whole.map_or(cnt, |w| w.s0_cf)).max(1.0);
        let k = self.w_s0_cf / z as f32;
        for v in &mut cf.ds {
            *v *= k;
        }
        cf.ready = true;
        Some(self.w_s0_cf as f64 * num / z)
    }

    /// The backward of [`CopNet::counterfactual_s0`] from the gradient it left: the state
    /// decoder, the GRU step from the counterfactual `h_0` (its `W_hh` product and bias here;
    /// the input pre-activation's gradient joins step 0's `d gi` in `tape.dzc`, so the batched
    /// weight-gradient GEMMs of `W_ih`, `b_ih` and `d z_lop` cover it), and `W_init`.
    fn counterfactual_s0_backward(
        &self,
        p: View<'_>,
        lay: &Layout,
        g: &mut [f32],
        tape: &mut CopTape,
    ) {
        let Sizes { e, h, .. } = self.sz;
        let c = self.cols();
        let cf = &mut tape.cf;
        let r = cf.h0.len() / h;
        let ds = Mat::new(&cf.ds, r, e);
        self.state_dec.grad(lay, g, ds, Mat::new(&cf.h1, r, h));
        reuse(&mut cf.dh, r * h);
        self.state_dec
            .input_grad_block(p, 0, ds, MatMut::new(&mut cf.dh, r, h), false);
        reuse(&mut cf.dgi, r * 3 * h);
        reuse(&mut cf.dgh, r * 3 * h);
        reuse(&mut cf.dh0, r * h);
        kernels::gru_backward(
            r,
            h,
            &cf.dh,
            &cf.h0,
            &cf.gr,
            &cf.gz,
            &cf.gn,
            &cf.ghn,
            &mut cf.dgi,
            3 * h,
            &mut cf.dgh,
            3 * h,
            &mut cf.dh0,
        );
        gemm_nn(
            MatMut::new(&mut cf.dh0, r, h),
            Mat::new(&cf.dgh, r, 3 * h),
            self.gru.whh(p),
            true,
        );
        gemm_tn(
            MatMut::new(&mut g[lay.range(self.gru.w_hh)], 3 * h, h),
            Mat::new(&cf.dgh, r, 3 * h),
            Mat::new(&cf.h0, r, h),
            true,
        );
        bias_grad(&mut g[lay.range(self.gru.b_hh)], &cf.dgh, r, 3 * h);
        for row in 0..r {
            let dst = &mut tape.dzc[row * c.zc + c.zgi..][..3 * h];
            for (d, &v) in dst.iter_mut().zip(&cf.dgi[row * 3 * h..(row + 1) * 3 * h]) {
                *d += v;
            }
        }
        for (dv, &hv) in cf.dh0.iter_mut().zip(&cf.h0) {
            *dv *= 1.0 - hv * hv;
        }
        self.init
            .grad(lay, g, Mat::new(&cf.dh0, r, h), Mat::new(&cf.s0, r, e));
        cf.ready = false;
    }

    /// The steps the counterfactual-s0 loss unrolls (`aux.s0_cf_horizon`, at least 1).
    pub fn s0_cf_horizon(&self) -> usize {
        self.s0_cf_horizon
    }

    /// The counterfactual-s0 loss over `K = min(aux.s0_cf_horizon, T + 1)` steps (`K > 1`; the
    /// tch method's [`crate::methods::cop::CopAgent::counterfactual_s0_loss`], same formula,
    /// masks and normalisation; docs/TRAINER.md, "Counterfactual horizon"), its gradient added
    /// to `g`. With `s0_cf` as in [`CopNet::counterfactual_s0`] and each moved enemy's offset
    /// `off = s0_cf - s0` (ego units), the first `K` steps of `bt` run again from
    /// `h_0 = tanh(W_init s0_cf + b)` on the recorded inputs, every link of a message sent at
    /// step t multiplied by the sender's `clean` after step t; at step t the target of enemy
    /// `e` is `(p - pos_i) / 32` at t = 0 and `ego_t[e] + off` after, and
    /// `m = step_mask (1 - vis_t[e]) alive_e (1 - near) clean` (`alive_e`: present in `s0` and,
    /// after t = 0, alive in `ego_t`; `near`: the target within sight), `clean` starting at 1
    /// and cleared for good after a step where the agent sees a real enemy or has a moved
    /// living one within sight; `L = sum m ((s'_dx - tx)^2 + (s'_dy - ty)^2) / max(1, 2 sum m)`.
    /// The masks depend on the batch only, so the unroll is the network's own forward (with
    /// the sender mask) and its own backward (no TD or auxiliary gradient, the loss's gradient
    /// w.r.t. `s'` injected). `None` when the loss is off or `K = 1`.
    #[allow(clippy::too_many_arguments)]
    pub fn counterfactual_s0_unroll(
        &self,
        p: View<'_>,
        lay: &Layout,
        g: &mut [f32],
        bt: &Batch,
        points: &[f32],
        ws: &mut CfUnroll,
    ) -> Option<f64> {
        let ne = self.s0_cf_enemies()?;
        let lp = self.local.as_ref()?;
        let k = self.s0_cf_horizon.min(bt.steps());
        if k < 2 {
            return None;
        }
        let Sizes { n, e, a, .. } = self.sz;
        let r = bt.b * n;
        let na = lp.n_agents;
        assert_eq!(points.len(), bt.b * ne * 2, "points [B, E, 2]");
        bt.head_into(k, &mut ws.batch);
        // s0_cf, and the masks, targets and clean senders of every step (from the batch alone).
        let UnrollTerms {
            t0,
            present,
            keep,
            terms,
        } = self.s0_cf_unroll_terms(bt, points, k);
        for row in 0..r {
            for en in 0..ne {
                if present[row * ne + en] > 0.0 {
                    let u = na + en;
                    let (tx, ty) = t0[row * ne + en];
                    ws.batch.ego_s0[row * e + lp.dx[u]] = tx;
                    ws.batch.ego_s0[row * e + lp.dy[u]] = ty;
                }
            }
        }
        let tape = &mut ws.tape;
        tape.cf_keep = keep;
        tape.ds_extra.clear();
        self.forward(p, &ws.batch, tape, None, None);
        tape.cf_keep.clear();
        // The loss and its gradient w.r.t. s'.
        let hc = self.cols().hc;
        reuse(&mut tape.ds_extra, k * r * e);
        tape.ds_extra.fill(0.0);
        let (mut num, mut cnt) = (0f64, 0f64);
        for (i, &(m, tx, ty)) in terms.iter().enumerate() {
            if m == 0.0 {
                continue;
            }
            let (rt, u) = (i / ne, na + i % ne);
            let (ex, ey) = (
                tape.hc[rt * hc + lp.dx[u]] - tx,
                tape.hc[rt * hc + lp.dy[u]] - ty,
            );
            num += (m * (ex * ex + ey * ey)) as f64;
            cnt += m as f64;
            tape.ds_extra[rt * e + lp.dx[u]] += 2.0 * m * ex;
            tape.ds_extra[rt * e + lp.dy[u]] += 2.0 * m * ey;
        }
        let z = (2.0 * bt.whole.map_or(cnt, |w| w.s0_cf)).max(1.0);
        let kw = self.w_s0_cf / z as f32;
        for v in &mut tape.ds_extra {
            *v *= kw;
        }
        // Its backward alone: no TD gradient, no auxiliary loss (zero step mask).
        reuse(&mut ws.dq, k * r * a);
        ws.dq.fill(0.0);
        reuse(&mut ws.mask, k * r);
        ws.mask.fill(0.0);
        self.backward(p, lay, g, &ws.batch, tape, &ws.dq, &ws.mask);
        tape.ds_extra.clear();
        Some(self.w_s0_cf as f64 * num / z)
    }

    /// Adds to `g` the gradients of `sum(dq * q) + aux losses` for the last forward (with the
    /// counterfactual-s0 loss where [`CopNet::counterfactual_s0`] ran after it).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        p: View<'_>,
        lay: &Layout,
        g: &mut [f32],
        bt: &Batch,
        tape: &mut CopTape,
        dq: &[f32],
        mask: &[f32],
    ) {
        let Sizes {
            n,
            o,
            e,
            a,
            eh,
            l: zl,
            h,
            dh,
            d,
            m,
            qh,
            ..
        } = self.sz;
        let c = self.cols();
        let (b, t1) = (bt.b, bt.steps());
        let r = b * n;
        let tr = t1 * r;
        let bnn = b * n * n;
        self.stack(p, &mut tape.w);
        let td_on = self.td != TdGradient::None;
        let td_all = self.td == TdGradient::All;
        let hall = Mat::new(&tape.hs[r * h..], tr, h);
        reuse(&mut tape.dhc, tr * c.hc);
        // Q head (`dq` is sparse: one taken action per transition row).
        if td_on {
            let dqm = Mat::new(dq, tr, a);
            sparse_tn(
                self.q2.gwm(lay, g),
                dqm,
                Mat::strided(&tape.hc[e..], tr, qh, c.hc),
            );
            self.q2.grad_bias(lay, g, dqm);
            sparse_nn(
                MatMut::strided(&mut tape.dhc[e..], tr, qh, c.hc),
                dqm,
                self.q2.wm(p),
                false,
            );
            for (drow, qrow) in tape
                .dhc
                .chunks_exact_mut(c.hc)
                .zip(tape.hc.chunks_exact(c.hc))
            {
                relu_backward(&mut drow[e..], &qrow[e..]);
            }
            let dq1 = Mat::strided(&tape.dhc[e..], tr, qh, c.hc);
            self.q1
                .grad_block(lay, g, 0, dq1, Mat::new(&tape.cop, tr, e));
            self.q1.grad_bias(lay, g, dq1);
            if td_all {
                reuse(&mut tape.dcop, tr * e);
                self.q1
                    .input_grad_block(p, 0, dq1, MatMut::new(&mut tape.dcop, tr, e), false);
            }
        }
        // Auxiliary losses.
        let cnt: f32 = match bt.whole {
            Some(w) => w.mask as f32,
            None => mask.iter().sum::<f32>(),
        }
        .max(1.0);
        let (ko, ke) = (
            2.0 * self.w_lop / (cnt * o as f32),
            2.0 * self.w_cop / (cnt * e as f32),
        );
        if !tape.dloc_ready {
            let mut dloc = std::mem::take(&mut tape.dloc);
            reuse(&mut dloc, tr * e);
            dloc.fill(0.0);
            self.local_loss(bt, tape, mask, Some(&mut dloc));
            tape.dloc = dloc;
        }
        tape.dloc_ready = false;
        let local_on = self.local_loss_on();
        reuse(&mut tape.dohat, tr * o);
        for (row, &mk) in mask.iter().enumerate() {
            let dro = &mut tape.dohat[row * o..(row + 1) * o];
            let drs = &mut tape.dhc[row * c.hc..row * c.hc + e];
            if mk == 0.0 {
                dro.fill(0.0);
                drs.fill(0.0);
                continue;
            }
            let (oh, ob) = (&tape.ohat[row * o..], &bt.obs[row * o..]);
            for j in 0..o {
                dro[j] = ko * mk * (oh[j] - ob[j]);
            }
            let (sh, eg) = (&tape.hc[row * c.hc..], &bt.ego[row * e..]);
            for j in 0..e {
                drs[j] = ke * mk * (sh[j] - eg[j]);
            }
            if local_on {
                for (v, &l) in drs.iter_mut().zip(&tape.dloc[row * e..(row + 1) * e]) {
                    *v += l;
                }
            }
        }
        if !tape.ds_extra.is_empty() {
            for (row, dx) in tape.ds_extra.chunks_exact(e).enumerate().take(tr) {
                for (v, &x) in tape.dhc[row * c.hc..row * c.hc + e].iter_mut().zip(dx) {
                    *v += x;
                }
            }
        }
        // Merge (nothing reaches it unless the TD gradient flows through the COP).
        if td_all {
            match &self.merge {
                Some(mp) => {
                    for row in 0..tr {
                        let i = row % n;
                        let dc = &tape.dcop[row * e..(row + 1) * e];
                        let tk = &tape.take[row * e..(row + 1) * e];
                        let drs = &mut tape.dhc[row * c.hc..row * c.hc + e];
                        for ((s, &gv), &t) in drs.iter_mut().zip(dc).zip(tk) {
                            *s += if t { 0.0 } else { gv };
                        }
                        let dro = &mut tape.dohat[row * o..(row + 1) * o];
                        for &(kk, src) in &mp.sources[i] {
                            if tk[kk] {
                                dro[src] += dc[kk] * mp.scale[kk];
                            }
                        }
                    }
                }
                None => {
                    for (drow, dc) in tape
                        .dhc
                        .chunks_exact_mut(c.hc)
                        .zip(tape.dcop.chunks_exact(e))
                    {
                        for (s, v) in drow[..e].iter_mut().zip(dc) {
                            *s += v;
                        }
                    }
                }
            }
        }
        // State decoder and the Q head's h block: one weight-gradient GEMM, one input-gradient
        // GEMM (the Q head's part only where the TD gradient reaches h).
        let gw_len = [c.zc * zl, c.hs * h, c.hc * h, a * 3 * h, 2 * d * m]
            .into_iter()
            .max()
            .unwrap_or(0);
        reuse(&mut tape.gw, gw_len);
        let rows_w = if td_on { c.hc } else { e };
        gemm_tn(
            MatMut::new(&mut tape.gw, rows_w, h),
            Mat::strided(&tape.dhc, tr, rows_w, c.hc),
            hall,
            false,
        );
        add_to(
            self.state_dec.gwm(lay, g),
            Mat::new(&tape.gw[..e * h], e, h),
        );
        if td_on {
            add_to(
                self.q1.gwm(lay, g).cols(e, h),
                Mat::new(&tape.gw[e * h..c.hc * h], qh, h),
            );
        }
        self.state_dec
            .grad_bias(lay, g, Mat::strided(&tape.dhc, tr, e, c.hc));
        let kd = if td_all { c.hc } else { e };
        reuse(&mut tape.dh_local, tr * h);
        gemm_nn(
            MatMut::new(&mut tape.dh_local, tr, h),
            Mat::strided(&tape.dhc, tr, kd, c.hc),
            Mat::new(&tape.w.wpost[..kd * h], kd, h),
            false,
        );
        // LOP decoder: d d1 lands in the first block of dzc.
        let dom = Mat::new(&tape.dohat, tr, o);
        self.lop_d2
            .grad(lay, g, dom, Mat::strided(&tape.zc, tr, eh, c.zc));
        reuse(&mut tape.dzc, tr * c.zc);
        self.lop_d2.input_grad_block(
            p,
            0,
            dom,
            MatMut::strided(&mut tape.dzc, tr, eh, c.zc),
            false,
        );
        for (drow, zrow) in tape
            .dzc
            .chunks_exact_mut(c.zc)
            .zip(tape.zc.chunks_exact(c.zc))
        {
            relu_backward(&mut drow[..eh], &zrow[..eh]);
        }
        // The reverse loop: GRU, attention, messages.
        reuse(&mut tape.dph, tr * c.hs);
        reuse(&mut tape.dkv, tr * 2 * d);
        reuse(&mut tape.dzcop, r * d);
        reuse(&mut tape.dh_cur, r * h);
        reuse(&mut tape.carried, r * h);
        reuse(&mut tape.dsent, r * m);
        reuse(&mut tape.dalpha, n);
        tape.carried.fill(0.0);
        // The last step's messages reach nobody; nothing was sent before step 0.
        for row in 0..r {
            tape.dzc[((t1 - 1) * r + row) * c.zc + c.zm..][..m].fill(0.0);
            tape.dph[row * c.hs + c.pm..][..m].fill(0.0);
        }
        let mut dclip = vec![0f32; m];
        let wih_cop = self.gru.wih(p).cols(zl, d);
        let scale = 1.0 / (dh as f32).sqrt();
        for step in (0..t1).rev() {
            let rs = step * r;
            // d h_{step+1} = local + carried from step + 1.
            for ((cv, &l0), &cr) in tape
                .dh_cur
                .iter_mut()
                .zip(&tape.dh_local[rs * h..(rs + r) * h])
                .zip(&tape.carried)
            {
                *cv = l0 + cr;
            }
            let hr = rs * h..(rs + r) * h;
            kernels::gru_backward(
                r,
                h,
                &tape.dh_cur,
                &tape.hs[hr.clone()],
                &tape.gr[hr.clone()],
                &tape.gz[hr.clone()],
                &tape.gn[hr.clone()],
                &tape.ghn[hr],
                &mut tape.dzc[rs * c.zc + c.zgi..],
                c.zc,
                &mut tape.dph[rs * c.hs..],
                c.hs,
                &mut tape.carried,
            );
            for row in 0..r {
                tape.dzc[(rs + row) * c.zc + c.zq..][..d].fill(0.0);
            }
            // Step 0 of a training unroll has an empty inbox (no carry): nothing to attend.
            let inbox = step > 0
                && tape.links[(step - 1) * bnn..step * bnn]
                    .iter()
                    .any(|&v| v > 0.5);
            if inbox {
                gemm_nn(
                    MatMut::new(&mut tape.dzcop, r, d),
                    Mat::strided(&tape.dzc[rs * c.zc + c.zgi..], r, 3 * h, c.zc),
                    wih_cop,
                    false,
                );
                tape.dkv[rs * 2 * d..(rs + r) * 2 * d].fill(0.0);
                let ak = b * self.sz.k * n * n;
                attention_backward(
                    self.sz,
                    b,
                    &tape.alpha[step * ak..(step + 1) * ak],
                    &tape.zc[rs * c.zc..],
                    &tape.kv[rs * 2 * d..(rs + r) * 2 * d],
                    &tape.dzcop,
                    &mut tape.dzc[rs * c.zc..],
                    &mut tape.dkv[rs * 2 * d..(rs + r) * 2 * d],
                    &mut tape.dalpha,
                    (c.zc, c.zq, scale),
                );
                // d m_{step-1} through the keys and values, then the quantizer (STE + PACT).
                gemm_nn(
                    MatMut::new(&mut tape.dsent, r, m),
                    Mat::new(&tape.dkv[rs * 2 * d..(rs + r) * 2 * d], r, 2 * d),
                    Mat::new(&tape.w.wkv, 2 * d, m),
                    false,
                );
                for row in 0..r {
                    let src = (rs - r + row) * c.zc + c.zm;
                    for (kk, &cl) in tape.clip.iter().enumerate() {
                        let gv = tape.dsent[row * m + kk];
                        let x = tape.zc[src + kk];
                        let v = if x > cl {
                            dclip[kk] += gv;
                            0.0
                        } else if x < -cl {
                            dclip[kk] -= gv;
                            0.0
                        } else {
                            gv
                        };
                        tape.dzc[src + kk] = v;
                        tape.dph[(rs + row) * c.hs + c.pm + kk] = v;
                    }
                }
            } else if step > 0 {
                tape.dkv[rs * 2 * d..(rs + r) * 2 * d].fill(0.0);
                for row in 0..r {
                    tape.dzc[(rs - r + row) * c.zc + c.zm..][..m].fill(0.0);
                    tape.dph[(rs + row) * c.hs + c.pm..][..m].fill(0.0);
                }
            }
            for row in 0..r {
                let (dst, src) = ((rs + row) * c.hs + c.pq, (rs + row) * c.zc + c.zq);
                tape.dph[dst..dst + d].copy_from_slice(&tape.dzc[src..src + d]);
            }
            // d h_step += [d gh | d query | d mraw_{step-1}] W_h.
            gemm_nn(
                MatMut::new(&mut tape.carried, r, h),
                Mat::new(&tape.dph[rs * c.hs..(rs + r) * c.hs], r, c.hs),
                Mat::new(&tape.w.wh, c.hs, h),
                true,
            );
        }
        // h_0 = tanh(W_init s0 + b): carried now holds d h_0.
        for (dv, &hv) in tape.carried.iter_mut().zip(&tape.hs[..r * h]) {
            *dv *= 1.0 - hv * hv;
        }
        self.init.grad(
            lay,
            g,
            Mat::new(&tape.carried, r, h),
            Mat::new(&bt.ego_s0, r, e),
        );
        // The counterfactual-s0 loss's first step, before the weight gradients over all steps
        // (its d gi joins step 0's).
        if tape.cf.ready {
            self.counterfactual_s0_backward(p, lay, g, tape);
        }
        // Clip.
        if self.learn_clip {
            let gc = &mut g[lay.range(self.clip_raw)];
            for ((gv, &dc), &raw) in gc.iter_mut().zip(&dclip).zip(p.get(self.clip_raw)) {
                *gv += dc * softplus(raw).1;
            }
        }
        // Weight gradients over all steps. Everything that read z_lop, in one GEMM.
        let zm = Mat::new(&tape.z, tr, zl);
        let dzcm = Mat::new(&tape.dzc, tr, c.zc);
        gemm_tn(MatMut::new(&mut tape.gw, c.zc, zl), dzcm, zm, false);
        let gwz = Mat::new(&tape.gw, c.zc, zl);
        add_to(self.lop_d1.gwm(lay, g), gwz.rows(0, eh));
        add_to(self.att_q.gwm(lay, g).cols(0, zl), gwz.rows(c.zq, d));
        add_to(
            MatMut::new(&mut g[lay.range(self.gru.w_ih)], 3 * h, self.gru.i).cols(0, zl),
            gwz.rows(c.zgi, 3 * h),
        );
        add_to(self.msg.gwm(lay, g).cols(0, zl), gwz.rows(c.zm, m));
        self.lop_d1.grad_bias(lay, g, dzcm.cols(0, eh));
        bias_grad(
            &mut g[lay.range(self.gru.b_ih)],
            &tape.dzc[c.zgi..],
            tr,
            c.zc,
        );
        self.msg.grad_bias(lay, g, dzcm.cols(c.zm, m));
        // Everything that read h_t per step, in one GEMM.
        let dphm = Mat::new(&tape.dph, tr, c.hs);
        gemm_tn(
            MatMut::new(&mut tape.gw, c.hs, h),
            dphm,
            Mat::new(&tape.hs[..tr * h], tr, h),
            false,
        );
        let gwh = Mat::new(&tape.gw, c.hs, h);
        add_to(
            MatMut::new(&mut g[lay.range(self.gru.w_hh)], 3 * h, h),
            gwh.rows(0, 3 * h),
        );
        add_to(self.att_q.gwm(lay, g).cols(zl, h), gwh.rows(c.pq, d));
        add_to(self.msg.gwm(lay, g).cols(zl, h), gwh.rows(c.pm, m));
        bias_grad(&mut g[lay.range(self.gru.b_hh)], &tape.dph, tr, c.hs);
        // W_ih's z_cop and action blocks.
        let dgim = dzcm.cols(c.zgi, 3 * h);
        self.gru
            .grad_ih_block(lay, g, zl, dgim, Mat::new(&tape.zcop, tr, d));
        tape.gw[..a * 3 * h].fill(0.0);
        sparse_tn(
            MatMut::new(&mut tape.gw, a, 3 * h),
            Mat::new(&bt.last_action, tr, a),
            dgim,
        );
        add_to_t(
            MatMut::new(&mut g[lay.range(self.gru.w_ih)], 3 * h, self.gru.i).cols(zl + d, a),
            Mat::new(&tape.gw, a, 3 * h),
        );
        // Keys and values of step t come from the messages of step t - 1.
        if t1 > 1 {
            let rest = (t1 - 1) * r;
            gemm_tn(
                MatMut::new(&mut tape.gw, 2 * d, m),
                Mat::new(&tape.dkv[r * 2 * d..], rest, 2 * d),
                Mat::new(&tape.sent[..rest * m], rest, m),
                false,
            );
            add_to(self.att_k.gwm(lay, g), Mat::new(&tape.gw, d, m));
            add_to(self.att_v.gwm(lay, g), Mat::new(&tape.gw[d * m..], d, m));
        }
        // d z_lop from every layer that read it, in one GEMM; then the LOP encoder.
        reuse(&mut tape.dz, tr * zl);
        gemm_nn(
            MatMut::new(&mut tape.dz, tr, zl),
            dzcm,
            Mat::new(&tape.w.wz, c.zc, zl),
            false,
        );
        let dzm = Mat::new(&tape.dz, tr, zl);
        self.lop_e2.grad(lay, g, dzm, Mat::new(&tape.e1, tr, eh));
        reuse(&mut tape.de1, tr * eh);
        self.lop_e2
            .input_grad_block(p, 0, dzm, MatMut::new(&mut tape.de1, tr, eh), false);
        relu_backward(&mut tape.de1, &tape.e1);
        self.lop_e1.grad(
            lay,
            g,
            Mat::new(&tape.de1, tr, eh),
            Mat::new(&bt.obs, tr, o),
        );
    }
}

/// The attention of one step over the messages received (`links`: `[B, N, N]`, receiver
/// major), one head of `dh` at a time: scores `q . k_j / sqrt(dh)` over linked senders,
/// softmax, `z_cop = sum_j alpha_j v_j`. Rows of `zc` (row stride `ldz`, query at `zq`) and
/// `kv` (`[B N, 2D]`) are this step's; writes `alpha` (`[B, K, N, N]`) and `zcop`
/// (`[B N, D]`), zero for a receiver with no linked sender.
#[allow(clippy::too_many_arguments)]
fn attention_forward(
    sz: Sizes,
    b: usize,
    links: &[f32],
    zc: &[f32],
    ldz: usize,
    zq: usize,
    kv: &[f32],
    alpha: &mut [f32],
    zcop: &mut [f32],
) {
    let Sizes { n, k, dh, d, .. } = sz;
    let scale = 1.0 / (dh as f32).sqrt();
    for bi in 0..b {
        for i in 0..n {
            let lrow = bi * n + i;
            let lk = &links[lrow * n..(lrow + 1) * n];
            for hk in 0..k {
                let q = &zc[lrow * ldz + zq + hk * dh..][..dh];
                let al = &mut alpha[((bi * k + hk) * n + i) * n..][..n];
                let zc_out = &mut zcop[lrow * d + hk * dh..][..dh];
                let mut mx = f32::NEG_INFINITY;
                let mut any = false;
                for j in 0..n {
                    if lk[j] > 0.5 {
                        let kr = (bi * n + j) * 2 * d + hk * dh;
                        let sc = kernels::dot(q, &kv[kr..kr + dh]) * scale;
                        al[j] = sc;
                        mx = mx.max(sc);
                        any = true;
                    }
                }
                zc_out.fill(0.0);
                if !any {
                    al.fill(0.0);
                    continue;
                }
                let mut sum = 0f32;
                for j in 0..n {
                    if lk[j] > 0.5 {
                        al[j] = (al[j] - mx).exp();
                        sum += al[j];
                    } else {
                        al[j] = 0.0;
                    }
                }
                for j in 0..n {
                    al[j] /= sum;
                    if al[j] != 0.0 {
                        let vr = (bi * n + j) * 2 * d + d + hk * dh;
                        kernels::axpy(zc_out, al[j], &kv[vr..vr + dh]);
                    }
                }
            }
        }
    }
}

/// The backward of [`attention_forward`] for one step: from `dzcop` (`[B N, D]`) adds
/// the query gradient to `dzc`'s query block and the key and value gradients to `dkv`.
/// `(ldz, zq, scale)`: the row stride of `zc` / `dzc`, the query's column, `1 / sqrt(dh)`.
#[allow(clippy::too_many_arguments)]
fn attention_backward(
    sz: Sizes,
    b: usize,
    alpha: &[f32],
    zc: &[f32],
    kv: &[f32],
    dzcop: &[f32],
    dzc: &mut [f32],
    dkv: &mut [f32],
    dalpha: &mut [f32],
    (ldz, zq, scale): (usize, usize, f32),
) {
    let Sizes { n, k, dh, d, .. } = sz;
    for bi in 0..b {
        for i in 0..n {
            let lrow = bi * n + i;
            for hk in 0..k {
                let al = &alpha[((bi * k + hk) * n + i) * n..][..n];
                if al.iter().all(|&x| x == 0.0) {
                    continue;
                }
                let gz = &dzcop[lrow * d + hk * dh..][..dh];
                let mut dot = 0f32;
                for j in 0..n {
                    let vr = (bi * n + j) * 2 * d + d + hk * dh;
                    let da = kernels::dot(gz, &kv[vr..vr + dh]);
                    dalpha[j] = da;
                    dot += al[j] * da;
                }
                let qr = lrow * ldz + zq + hk * dh;
                for j in 0..n {
                    if al[j] == 0.0 {
                        continue;
                    }
                    let kr = (bi * n + j) * 2 * d + hk * dh;
                    kernels::axpy(&mut dkv[kr + d..kr + d + dh], al[j], gz);
                    let ds = al[j] * (dalpha[j] - dot) * scale;
                    kernels::axpy(&mut dzc[qr..qr + dh], ds, &kv[kr..kr + dh]);
                    kernels::axpy(&mut dkv[kr..kr + dh], ds, &zc[qr..qr + dh]);
                }
            }
        }
    }
}

/// Rows per block of the row-blocked passes (a block's activations, a few hundred KB, stay in
/// L2 from one layer to the next).
const ROW_BLOCK: usize = 256;

/// `(first row, rows)` of the blocks of `rows` rows.
fn row_blocks(rows: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..rows)
        .step_by(ROW_BLOCK)
        .map(move |r0| (r0, ROW_BLOCK.min(rows - r0)))
}

/// `v += b`.
#[inline(always)]
fn add_row(v: &mut [f32], b: &[f32]) {
    for (x, &y) in v.iter_mut().zip(b) {
        *x += y;
    }
}

/// `v = relu(v + b)` (a select, so it vectorises).
#[inline(always)]
fn relu_bias(v: &mut [f32], b: &[f32]) {
    for (x, &y) in v.iter_mut().zip(b) {
        let t = *x + y;
        *x = if t < 0.0 { 0.0 } else { t };
    }
}
