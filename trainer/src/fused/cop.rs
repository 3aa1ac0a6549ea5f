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

use super::batch::Batch;
use super::layers::{relu, relu_backward, sigmoid, sized, Gru, GruStepTape, Lin};
use super::linalg::{add_bias, gemm_nn, gemm_nt, Mat, MatMut};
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
        MergePlan {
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
}

/// Activations of one unroll (all `[(T+1) B N, width]` unless noted).
#[derive(Clone, Debug, Default)]
pub struct CopTape {
    e1: Vec<f32>,
    z: Vec<f32>,
    d1: Vec<f32>,
    ohat: Vec<f32>,
    qp: Vec<f32>,
    keys: Vec<f32>,
    vals: Vec<f32>,
    /// `[(T+1), B, K, N, N]`.
    alpha: Vec<f32>,
    zcop: Vec<f32>,
    gi: Vec<f32>,
    gr: Vec<f32>,
    gz: Vec<f32>,
    gn: Vec<f32>,
    ghn: Vec<f32>,
    /// `h_0` at rows `0 ..`, `h_t` at `(t + 1) R ..`.
    hs: Vec<f32>,
    mraw: Vec<f32>,
    sent: Vec<f32>,
    /// Links of messages sent at step t `[(T+1), B, N(recv), N(send)]`.
    links: Vec<f32>,
    /// Messages and links before the first step `[B N, M]`, `[B, N, N]` (zero in training).
    sent0: Vec<f32>,
    links0: Vec<f32>,
    s_hat: Vec<f32>,
    take: Vec<bool>,
    cop: Vec<f32>,
    q1: Vec<f32>,
    /// Q values `[(T+1) B N, A]`.
    pub q: Vec<f32>,
    /// `[T + 1, B N, H, M]` of the last forward.
    shape: [usize; 4],
    clip: Vec<f32>,
    gh: Vec<f32>,
    vis: Vec<bool>,
    // Backward scratch.
    dq1: Vec<f32>,
    dcop: Vec<f32>,
    dh_local: Vec<f32>,
    ds_hat: Vec<f32>,
    dohat: Vec<f32>,
    dz: Vec<f32>,
    draw: Vec<f32>,
    dgi: Vec<f32>,
    dgh: Vec<f32>,
    dqp: Vec<f32>,
    dkeys: Vec<f32>,
    dvals: Vec<f32>,
    dzcop: Vec<f32>,
    dh_cur: Vec<f32>,
    dh_prev: Vec<f32>,
    dsent: Vec<f32>,
    dd1: Vec<f32>,
    dalpha: Vec<f32>,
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
        }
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
            dh,
            d,
            m,
            qh,
        } = self.sz;
        let (b, t1) = (bt.b, bt.steps());
        let r = b * n;
        let tr = t1 * r;
        // Clips.
        sized(&mut tape.clip, m);
        for (c, &raw) in tape.clip.iter_mut().zip(p.get(self.clip_raw)) {
            *c = softplus(raw).0;
        }
        // LOP autoencoder over all steps.
        let obs = Mat::new(&bt.obs, tr, o);
        sized(&mut tape.e1, tr * eh);
        self.lop_e1.forward(p, obs, &mut tape.e1);
        relu(&mut tape.e1);
        sized(&mut tape.z, tr * zl);
        self.lop_e2
            .forward(p, Mat::new(&tape.e1, tr, eh), &mut tape.z);
        sized(&mut tape.d1, tr * eh);
        self.lop_d1
            .forward(p, Mat::new(&tape.z, tr, zl), &mut tape.d1);
        relu(&mut tape.d1);
        sized(&mut tape.ohat, tr * o);
        self.lop_d2
            .forward(p, Mat::new(&tape.d1, tr, eh), &mut tape.ohat);
        // The z_lop / action blocks of the query, GRU input and message, all steps at once.
        let zm = Mat::new(&tape.z, tr, zl);
        sized(&mut tape.qp, tr * d);
        self.att_q
            .forward_block(p, 0, zm, MatMut::new(&mut tape.qp, tr, d), false);
        sized(&mut tape.gi, tr * 3 * h);
        gemm_nt(
            MatMut::new(&mut tape.gi, tr, 3 * h),
            zm,
            self.gru.wih(p).cols(0, zl),
            false,
        );
        gemm_nt(
            MatMut::new(&mut tape.gi, tr, 3 * h),
            Mat::new(&bt.last_action, tr, a),
            self.gru.wih(p).cols(zl + d, a),
            true,
        );
        add_bias(&mut tape.gi, tr, 3 * h, p.get(self.gru.b_ih));
        sized(&mut tape.mraw, tr * m);
        self.msg
            .forward_block(p, 0, zm, MatMut::new(&mut tape.mraw, tr, m), false);
        self.msg.add_bias(p, &mut tape.mraw, tr);
        sized(&mut tape.hs, (t1 + 1) * r * h);
        sized(&mut tape.sent0, r * m);
        sized(&mut tape.links0, b * n * n);
        match carry {
            Some(c) => {
                tape.hs[..r * h].copy_from_slice(&c.h);
                tape.sent0.copy_from_slice(&c.sent);
                tape.links0.copy_from_slice(&c.links);
            }
            None => {
                // h_0 = tanh(W_init s0 + b).
                self.init
                    .forward(p, Mat::new(&bt.ego_s0, r, e), &mut tape.hs[..r * h]);
                for v in &mut tape.hs[..r * h] {
                    *v = v.tanh();
                }
            }
        }
        for v in [&mut tape.keys, &mut tape.vals, &mut tape.zcop] {
            sized(v, tr * d);
        }
        sized(&mut tape.alpha, t1 * b * k * n * n);
        for v in [&mut tape.gr, &mut tape.gz, &mut tape.gn, &mut tape.ghn] {
            sized(v, tr * h);
        }
        sized(&mut tape.sent, tr * m);
        sized(&mut tape.links, t1 * b * n * n);
        sized(&mut tape.gh, r * 3 * h);
        let wq_h = self.att_q.wm(p).cols(zl, h);
        let scale = 1.0 / (dh as f32).sqrt();
        for step in 0..t1 {
            let rs = step * r;
            let h_prev = &tape.hs[rs * h..(rs + r) * h];
            // Attention over the messages sent at step - 1 (at step 0: the carried inbox,
            // empty at an episode's start).
            let (prev_sent, links) = if step == 0 {
                (&tape.sent0[..], &tape.links0[..])
            } else {
                (
                    &tape.sent[(rs - r) * m..rs * m],
                    &tape.links[(step - 1) * b * n * n..step * b * n * n],
                )
            };
            if links.iter().any(|&v| v > 0.5) {
                gemm_nt(
                    MatMut::new(&mut tape.qp[rs * d..(rs + r) * d], r, d),
                    Mat::new(h_prev, r, h),
                    wq_h,
                    true,
                );
                let prev_sent = Mat::new(prev_sent, r, m);
                self.att_k
                    .forward(p, prev_sent, &mut tape.keys[rs * d..(rs + r) * d]);
                self.att_v
                    .forward(p, prev_sent, &mut tape.vals[rs * d..(rs + r) * d]);
                for bi in 0..b {
                    for i in 0..n {
                        let row = rs + bi * n + i;
                        for hk in 0..k {
                            let q = &tape.qp[row * d + hk * dh..row * d + (hk + 1) * dh];
                            let al =
                                &mut tape.alpha[(((step * b + bi) * k + hk) * n + i) * n..][..n];
                            let mut mx = f32::NEG_INFINITY;
                            let mut any = false;
                            for j in 0..n {
                                if links[(bi * n + i) * n + j] > 0.5 {
                                    let kr = (rs + bi * n + j) * d + hk * dh;
                                    let kv = &tape.keys[kr..kr + dh];
                                    let sc: f32 =
                                        q.iter().zip(kv).map(|(x, y)| x * y).sum::<f32>() * scale;
                                    al[j] = sc;
                                    mx = mx.max(sc);
                                    any = true;
                                }
                            }
                            if !any {
                                al.fill(0.0);
                                continue;
                            }
                            let mut sum = 0f32;
                            for j in 0..n {
                                if links[(bi * n + i) * n + j] > 0.5 {
                                    al[j] = (al[j] - mx).exp();
                                    sum += al[j];
                                } else {
                                    al[j] = 0.0;
                                }
                            }
                            let zc = &mut tape.zcop[row * d + hk * dh..row * d + (hk + 1) * dh];
                            zc.fill(0.0);
                            for j in 0..n {
                                al[j] /= sum;
                                if al[j] != 0.0 {
                                    let vr = (rs + bi * n + j) * d + hk * dh;
                                    for (z, v) in zc.iter_mut().zip(&tape.vals[vr..vr + dh]) {
                                        *z += al[j] * v;
                                    }
                                }
                            }
                        }
                    }
                }
                gemm_nt(
                    MatMut::new(&mut tape.gi[rs * 3 * h..(rs + r) * 3 * h], r, 3 * h),
                    Mat::new(&tape.zcop[rs * d..(rs + r) * d], r, d),
                    self.gru.wih(p).cols(zl, d),
                    true,
                );
            }
            // GRU.
            let (prev, cur) = tape.hs.split_at_mut((rs + r) * h);
            let hr = rs * h..(rs + r) * h;
            self.gru.step(
                p,
                &tape.gi[rs * 3 * h..(rs + r) * 3 * h],
                &prev[rs * h..],
                &mut cur[..r * h],
                &mut tape.gh,
                GruStepTape {
                    r: &mut tape.gr[hr.clone()],
                    z: &mut tape.gz[hr.clone()],
                    n: &mut tape.gn[hr.clone()],
                    ghn: &mut tape.ghn[hr],
                },
            );
            // Message of h_t, fake-quantized.
            let h_t = &tape.hs[(rs + r) * h..(rs + 2 * r) * h];
            self.msg.forward_block(
                p,
                zl,
                Mat::new(h_t, r, h),
                MatMut::new(&mut tape.mraw[rs * m..(rs + r) * m], r, m),
                true,
            );
            let steps = self.bits.max_code() as f32;
            for row in 0..r {
                for (kk, c) in tape.clip.iter().enumerate() {
                    let x = tape.mraw[(rs + row) * m + kk];
                    let x0 = if x.is_nan() { 0.0 } else { x };
                    let xc = x0.min(*c).max(-c);
                    let code = ((xc + c) / (c * 2.0) * steps + 0.5).floor().min(steps);
                    tape.sent[(rs + row) * m + kk] = code * (c * 2.0 / steps) - c;
                }
            }
            // Links of these messages (received at step + 1).
            let lk = &mut tape.links[step * b * n * n..(step + 1) * b * n * n];
            let r2 = self.comm_range * self.comm_range;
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
                        if on && self.dropout > 0.0 {
                            if let Some(rng) = dropout_rng.as_deref_mut() {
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
        // State decoder, merge and Q head over all steps.
        let hall = Mat::new(&tape.hs[r * h..], tr, h);
        sized(&mut tape.s_hat, tr * e);
        self.state_dec.forward(p, hall, &mut tape.s_hat);
        sized(&mut tape.cop, tr * e);
        sized(&mut tape.take, tr * e);
        match &self.merge {
            Some(mp) => {
                sized(&mut tape.vis, mp.n_units);
                for row in 0..tr {
                    let i = row % n;
                    mp.visible(i, &bt.obs[row * o..(row + 1) * o], &mut tape.vis);
                    for kk in 0..e {
                        let take = mp.has_src[i * e + kk] && tape.vis[mp.unit_of[kk]];
                        tape.take[row * e + kk] = take;
                        tape.cop[row * e + kk] = if take {
                            tape.ohat[row * o + mp.gather[i * e + kk]] * mp.scale[kk]
                        } else {
                            tape.s_hat[row * e + kk]
                        };
                    }
                }
            }
            None => tape.cop.copy_from_slice(&tape.s_hat),
        }
        sized(&mut tape.q1, tr * qh);
        self.q1.forward_block(
            p,
            0,
            Mat::new(&tape.cop, tr, e),
            MatMut::new(&mut tape.q1, tr, qh),
            false,
        );
        self.q1
            .forward_block(p, e, hall, MatMut::new(&mut tape.q1, tr, qh), true);
        self.q1.add_bias(p, &mut tape.q1, tr);
        relu(&mut tape.q1);
        sized(&mut tape.q, tr * a);
        tape.shape = [t1, r, h, m];
        self.q2.forward(p, Mat::new(&tape.q1, tr, qh), &mut tape.q);
    }

    /// The auxiliary losses of the last forward (weighted) given the step mask.
    pub fn aux_losses(&self, bt: &Batch, tape: &CopTape, mask: &[f32]) -> CopAux {
        let (o, e) = (self.sz.o, self.sz.e);
        let cnt: f64 = mask.iter().map(|&v| v as f64).sum::<f64>().max(1.0);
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
                .map(|j| (tape.s_hat[row * e + j] - bt.ego[row * e + j]).powi(2))
                .sum();
            lop += (se_o * mk) as f64;
            cop += (se_e * mk) as f64;
        }
        CopAux {
            lop: self.w_lop as f64 * lop / (cnt * o as f64),
            cop: self.w_cop as f64 * cop / (cnt * e as f64),
            local: self.local_loss(bt, tape, mask, None),
        }
    }

    /// The local-consistency loss `w_local (L_seen + L_unseen)` (definition in
    /// [`crate::methods::cop::local_consistency_loss`]) of the last forward's `s'`; with
    /// `grad`, adds its gradient w.r.t. `s'` (`[(T+1) B N, E]`). `None` when off.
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
        let rows = mask.len();
        // Normalisers first.
        let (mut den_seen, mut den_un) = (0f64, 0f64);
        for row in 0..rows {
            let m = mask[row];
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
            let sh = &tape.s_hat[row * e..(row + 1) * e];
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

    /// Adds to `g` the gradients of `sum(dq * q) + aux losses` for the last forward.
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
            k,
            dh,
            d,
            m,
            qh,
        } = self.sz;
        let (b, t1) = (bt.b, bt.steps());
        let r = b * n;
        let tr = t1 * r;
        let hall = Mat::new(&tape.hs[r * h..], tr, h);
        sized(&mut tape.dh_local, tr * h);
        sized(&mut tape.dcop, tr * e);
        // Q head.
        if self.td != TdGradient::None {
            let dqm = Mat::new(dq, tr, a);
            self.q2.grad(lay, g, dqm, Mat::new(&tape.q1, tr, qh));
            sized(&mut tape.dq1, tr * qh);
            self.q2
                .input_grad_block(p, 0, dqm, MatMut::new(&mut tape.dq1, tr, qh), false);
            relu_backward(&mut tape.dq1, &tape.q1);
            let dq1 = Mat::new(&tape.dq1, tr, qh);
            self.q1
                .grad_block(lay, g, 0, dq1, Mat::new(&tape.cop, tr, e));
            self.q1.grad_block(lay, g, e, dq1, hall);
            self.q1.grad_bias(lay, g, dq1);
            if self.td == TdGradient::All {
                self.q1
                    .input_grad_block(p, 0, dq1, MatMut::new(&mut tape.dcop, tr, e), false);
                self.q1
                    .input_grad_block(p, e, dq1, MatMut::new(&mut tape.dh_local, tr, h), false);
            }
        }
        // Auxiliary losses.
        let cnt: f32 = mask.iter().sum::<f32>().max(1.0);
        let (ko, ke) = (
            2.0 * self.w_lop / (cnt * o as f32),
            2.0 * self.w_cop / (cnt * e as f32),
        );
        sized(&mut tape.dohat, tr * o);
        sized(&mut tape.ds_hat, tr * e);
        for (row, &mk) in mask.iter().enumerate() {
            if mk == 0.0 {
                continue;
            }
            for j in 0..o {
                tape.dohat[row * o + j] = ko * mk * (tape.ohat[row * o + j] - bt.obs[row * o + j]);
            }
            for j in 0..e {
                tape.ds_hat[row * e + j] =
                    ke * mk * (tape.s_hat[row * e + j] - bt.ego[row * e + j]);
            }
        }
        {
            let mut ds = std::mem::take(&mut tape.ds_hat);
            self.local_loss(bt, tape, mask, Some(&mut ds));
            tape.ds_hat = ds;
        }
        // Merge.
        match &self.merge {
            Some(mp) => {
                for row in 0..tr {
                    let i = row % n;
                    for kk in 0..e {
                        let gv = tape.dcop[row * e + kk];
                        if tape.take[row * e + kk] {
                            tape.dohat[row * o + mp.gather[i * e + kk]] += gv * mp.scale[kk];
                        } else {
                            tape.ds_hat[row * e + kk] += gv;
                        }
                    }
                }
            }
            None => {
                for (s, c) in tape.ds_hat.iter_mut().zip(&tape.dcop) {
                    *s += c;
                }
            }
        }
        // State decoder.
        let dsm = Mat::new(&tape.ds_hat, tr, e);
        self.state_dec.grad(lay, g, dsm, hall);
        self.state_dec
            .input_grad_block(p, 0, dsm, MatMut::new(&mut tape.dh_local, tr, h), true);
        // The reverse loop: messages, GRU, attention.
        sized(&mut tape.draw, tr * m);
        sized(&mut tape.dgi, tr * 3 * h);
        sized(&mut tape.dgh, tr * 3 * h);
        for v in [&mut tape.dqp, &mut tape.dkeys, &mut tape.dvals] {
            sized(v, tr * d);
        }
        sized(&mut tape.dzcop, r * d);
        sized(&mut tape.dh_cur, r * h);
        sized(&mut tape.dh_prev, r * h);
        sized(&mut tape.dsent, r * m);
        sized(&mut tape.dalpha, n);
        let mut dclip = vec![0f32; m];
        let wm_h = self.msg.wm(p).cols(zl, h);
        let wq_h = self.att_q.wm(p).cols(zl, h);
        let scale = 1.0 / (dh as f32).sqrt();
        for step in (0..t1).rev() {
            let rs = step * r;
            // dh_t = local + carried from step + 1 (zero at the last step).
            for (c, (&l0, &carry)) in tape.dh_cur.iter_mut().zip(
                tape.dh_local[rs * h..(rs + r) * h]
                    .iter()
                    .zip(&tape.dh_prev),
            ) {
                *c = l0 + carry;
            }
            // Quantizer STE + PACT: dsent (from step + 1's keys and values) -> d raw.
            if step + 1 < t1 {
                for row in 0..r {
                    for (kk, c) in tape.clip.iter().enumerate() {
                        let idx = (rs + row) * m + kk;
                        let gv = tape.dsent[row * m + kk];
                        let x = tape.mraw[idx];
                        if x > *c {
                            dclip[kk] += gv;
                        } else if x < -c {
                            dclip[kk] -= gv;
                        } else {
                            tape.draw[idx] = gv;
                        }
                    }
                }
                gemm_nn(
                    MatMut::new(&mut tape.dh_cur, r, h),
                    Mat::new(&tape.draw[rs * m..(rs + r) * m], r, m),
                    wm_h,
                    true,
                );
            }
            // GRU.
            let hr = rs * h..(rs + r) * h;
            let g3 = rs * 3 * h..(rs + r) * 3 * h;
            self.gru.step_backward(
                p,
                &tape.dh_cur,
                &tape.hs[hr.clone()],
                &tape.gr[hr.clone()],
                &tape.gz[hr.clone()],
                &tape.gn[hr.clone()],
                &tape.ghn[hr],
                &mut tape.dgi[g3.clone()],
                &mut tape.dgh[g3.clone()],
                &mut tape.dh_prev,
            );
            // Step 0 of a training unroll has an empty inbox (no carry): nothing to attend.
            if step == 0 {
                break;
            }
            // Attention.
            gemm_nn(
                MatMut::new(&mut tape.dzcop, r, d),
                Mat::new(&tape.dgi[g3], r, 3 * h),
                self.gru.wih(p).cols(zl, d),
                false,
            );
            for bi in 0..b {
                for i in 0..n {
                    let row = rs + bi * n + i;
                    for hk in 0..k {
                        let al = &tape.alpha[(((step * b + bi) * k + hk) * n + i) * n..][..n];
                        if al.iter().all(|&x| x == 0.0) {
                            continue;
                        }
                        let gz = &tape.dzcop[(bi * n + i) * d + hk * dh..][..dh];
                        let mut dot = 0f32;
                        for j in 0..n {
                            let vr = (rs + bi * n + j) * d + hk * dh;
                            let da: f32 = gz
                                .iter()
                                .zip(&tape.vals[vr..vr + dh])
                                .map(|(x, y)| x * y)
                                .sum();
                            tape.dalpha[j] = da;
                            dot += al[j] * da;
                        }
                        for j in 0..n {
                            if al[j] == 0.0 {
                                continue;
                            }
                            let vr = (rs + bi * n + j) * d + hk * dh;
                            for (dv, gv) in tape.dvals[vr..vr + dh].iter_mut().zip(gz) {
                                *dv += al[j] * gv;
                            }
                            let ds = al[j] * (tape.dalpha[j] - dot) * scale;
                            let qr = row * d + hk * dh;
                            for x in 0..dh {
                                tape.dqp[qr + x] += ds * tape.keys[vr + x];
                                tape.dkeys[vr + x] += ds * tape.qp[qr + x];
                            }
                        }
                    }
                }
            }
            gemm_nn(
                MatMut::new(&mut tape.dh_prev, r, h),
                Mat::new(&tape.dqp[rs * d..(rs + r) * d], r, d),
                wq_h,
                true,
            );
            // d m_{step-1} for the next iteration.
            self.att_k.input_grad_block(
                p,
                0,
                Mat::new(&tape.dkeys[rs * d..(rs + r) * d], r, d),
                MatMut::new(&mut tape.dsent, r, m),
                false,
            );
            self.att_v.input_grad_block(
                p,
                0,
                Mat::new(&tape.dvals[rs * d..(rs + r) * d], r, d),
                MatMut::new(&mut tape.dsent, r, m),
                true,
            );
        }
        // h_0 = tanh(W_init s0 + b): dh_prev now holds d h_0.
        for (dv, &hv) in tape.dh_prev.iter_mut().zip(&tape.hs[..r * h]) {
            *dv *= 1.0 - hv * hv;
        }
        self.init.grad(
            lay,
            g,
            Mat::new(&tape.dh_prev, r, h),
            Mat::new(&bt.ego_s0, r, e),
        );
        // Clip.
        if self.learn_clip {
            let gc = &mut g[lay.range(self.clip_raw)];
            for ((gv, &dc), &raw) in gc.iter_mut().zip(&dclip).zip(p.get(self.clip_raw)) {
                *gv += dc * softplus(raw).1;
            }
        }
        // Batched weight gradients of the recurrent blocks.
        let zm = Mat::new(&tape.z, tr, zl);
        let h_prev_all = Mat::new(&tape.hs[..tr * h], tr, h);
        let drm = Mat::new(&tape.draw, tr, m);
        self.msg.grad_block(lay, g, 0, drm, zm);
        self.msg.grad_block(lay, g, zl, drm, hall);
        self.msg.grad_bias(lay, g, drm);
        let dgim = Mat::new(&tape.dgi, tr, 3 * h);
        self.gru
            .grad_hh(lay, g, &tape.dgi, &tape.dgh, &tape.hs[..tr * h]);
        self.gru.grad_ih_block(lay, g, 0, dgim, zm);
        self.gru
            .grad_ih_block(lay, g, zl, dgim, Mat::new(&tape.zcop, tr, d));
        self.gru
            .grad_ih_block(lay, g, zl + d, dgim, Mat::new(&bt.last_action, tr, a));
        let dqpm = Mat::new(&tape.dqp, tr, d);
        self.att_q.grad_block(lay, g, 0, dqpm, zm);
        self.att_q.grad_block(lay, g, zl, dqpm, h_prev_all);
        // Keys and values of step t come from the messages of step t - 1.
        if t1 > 1 {
            let rest = (t1 - 1) * r;
            let sent_prev = Mat::new(&tape.sent[..rest * m], rest, m);
            self.att_k
                .grad(lay, g, Mat::new(&tape.dkeys[r * d..], rest, d), sent_prev);
            self.att_v
                .grad(lay, g, Mat::new(&tape.dvals[r * d..], rest, d), sent_prev);
        }
        // dz_lop from the message, GRU input and query blocks, then the LOP decoder.
        sized(&mut tape.dz, tr * zl);
        self.msg
            .input_grad_block(p, 0, drm, MatMut::new(&mut tape.dz, tr, zl), false);
        gemm_nn(
            MatMut::new(&mut tape.dz, tr, zl),
            dgim,
            self.gru.wih(p).cols(0, zl),
            true,
        );
        self.att_q
            .input_grad_block(p, 0, dqpm, MatMut::new(&mut tape.dz, tr, zl), true);
        let dom = Mat::new(&tape.dohat, tr, o);
        self.lop_d2.grad(lay, g, dom, Mat::new(&tape.d1, tr, eh));
        sized(&mut tape.dd1, tr * eh);
        self.lop_d2
            .input_grad_block(p, 0, dom, MatMut::new(&mut tape.dd1, tr, eh), false);
        relu_backward(&mut tape.dd1, &tape.d1);
        let dd1 = Mat::new(&tape.dd1, tr, eh);
        self.lop_d1.grad(lay, g, dd1, zm);
        self.lop_d1
            .input_grad_block(p, 0, dd1, MatMut::new(&mut tape.dz, tr, zl), true);
        // Encoder (dd1 is reused as d e1).
        let dzm = Mat::new(&tape.dz, tr, zl);
        self.lop_e2.grad(lay, g, dzm, Mat::new(&tape.e1, tr, eh));
        self.lop_e2
            .input_grad_block(p, 0, dzm, MatMut::new(&mut tape.dd1, tr, eh), false);
        relu_backward(&mut tape.dd1, &tape.e1);
        self.lop_e1.grad(
            lay,
            g,
            Mat::new(&tape.dd1, tr, eh),
            Mat::new(&bt.obs, tr, o),
        );
    }
}
