//! The COP method (the paper's method, architecture fixed in `notes/architecture.md` and
//! implemented identically by `runtime::agent::Agent`).
//!
//! Per agent `i` and step `t`, batched over `[B, N]`, parameters shared by all agents:
//! 1. LOP autoencoder: `e = relu(W_e1 o + b)`, `z_lop = W_e2 e + b`, `d = relu(W_d1 z_lop + b)`,
//!    `o' = W_d2 d + b`.
//! 2. Inbox: the messages teammates sent at `t - 1` (kept in the carry), from senders `j != i`
//!    that were alive, with `i` alive, at distance `< comm_range` at the send step (the radio
//!    emulator's rule). Single-round attention with the query `W_q [z_lop, h_{t-1}]`, keys and
//!    values `W_k m_j`, `W_v m_j` (no biases), softmax over present senders only; an empty inbox
//!    gives `z_cop = 0`. Optional message dropout in training unrolls only.
//! 3. Tracker: `h_0 = tanh(W_init s0_i + b)`, `h_t = GRUCell([z_lop, z_cop, onehot(a_{t-1})],
//!    h_{t-1})` (PyTorch gates r, z, n).
//! 4. State decoder `s' = W_s h_t + b`.
//! 5. COP merge from the model spec's merge table (built from the world's `EgoLayout` by
//!    [`cop_spec`]): `cop[k] = scale_k * o'[obs index]` where unit `u_k` is visible (its obs
//!    block is not all zero; the agent itself always) and dim `k` has an obs source, else
//!    `s'[k]`. Visibility is computed from the observation exactly as the runtime does (not from
//!    the world's visibility matrix). The agent's own position (the world's constant 0) has no
//!    obs source in the runtime's table, so it comes from `s'`.
//! 6. Q head `W_q2 relu(W_q1 [cop, h_t] + b) + b`.
//! 7. Message `m = W_m [z_lop, h_t] + b`, then [`fake_quantize_ste`]: the forward value is
//!    exactly the runtime's `dequantize(quantize(x))` per element with the clip `c_k`, the
//!    backward pass is the identity inside `[-c_k, c_k]` (zero outside), and `c_k` receives the
//!    PACT gradient (`+-1` where the element is clipped). `c_k = softplus(raw_k)` is learned
//!    (`cop.learn_clip`, start `cop.clip_init`); the exported model stores exactly these f32
//!    values, so trained and deployed messages are the same bytes.
//!
//! Auxiliary losses (weights in `[aux]`): `w_lop * MSE(o', o) + w_cop * MSE(s', ego)`, per
//! element, over alive agents of real steps, plus `w_local * (L_seen + L_unseen)`, the
//! local-consistency ("disentangle") loss of [`local_consistency_loss`] (world maps only). The
//! step metric is the merged COP's squared error against the true ego state over alive agents
//! (its mean is the COP MSE `eval` prints).
//!
//! Training the COP formation under a fixed policy: `cop.td_gradient` (`all`, `q_head`,
//! `none`; see [`crate::config::TdGradient`]).
//!
//! The tch network ([`CopAgent`] and its quantizer and losses) needs the cargo feature `torch`;
//! the runtime spec ([`cop_spec`], [`msg_bits`]) and [`pack_codes`] are always built (the fused
//! learner's network is [`crate::fused::cop::CopNet`]).

use super::MethodError;
use crate::config::{CopConfig, TrainConfig};
use firmware_sim::world::{MapId, WorldConfig};
use runtime::spec::{MsgBits, Spec};
#[cfg(feature = "torch")]
use {
    super::{linear, GruCell, Method, MethodStep, StepInputs},
    crate::{config::TdGradient, env::EnvDims, replay::EpisodeBatch},
    tch::{nn, nn::Module, Device, Kind, Tensor},
};

/// The message quantizer's code tensor (float-valued integer codes `0..=2^bits-1`) for `x`
/// (`[..., M]`) with clips `clip` (`[M]`): `floor((clamp(x, -c, c) + c) / (2c) * (L-1) + 0.5)`,
/// NaN treated as 0, op for op the runtime's `codec::quantize_elem`.
#[cfg(feature = "torch")]
pub fn message_codes(x: &Tensor, clip: &Tensor, bits: MsgBits) -> Tensor {
    let steps = bits.max_code() as f64;
    let xc = x
        .nan_to_num(0.0, None, None)
        .minimum(clip)
        .maximum(&clip.neg());
    ((xc + clip) / (clip * 2.0) * steps + 0.5)
        .floor()
        .clamp_max(steps)
}

/// The values codes decode to: `code * (2c / (L-1)) - c`, op for op `codec::dequantize_elem`.
#[cfg(feature = "torch")]
pub fn dequantize_codes(codes: &Tensor, clip: &Tensor, bits: MsgBits) -> Tensor {
    let step = clip * 2.0 / bits.max_code() as f64;
    codes * step - clip
}

/// The straight-through message quantizer: the value is exactly `dequantize(quantize(x))`
/// (what the receiver's runtime decodes), the gradient w.r.t. `x` is 1 inside `[-c, c]` and 0
/// outside, and `c` gets the gradient of `clamp(x, -c, c)` (PACT).
#[cfg(feature = "torch")]
pub fn fake_quantize_ste(x: &Tensor, clip: &Tensor, bits: MsgBits) -> Tensor {
    let deq = tch::no_grad(|| dequantize_codes(&message_codes(x, clip, bits), clip, bits));
    let xc = x.minimum(clip).maximum(&clip.neg());
    // `xc - xc.detach()` is exactly 0 in value, so the forward value is `deq` bit for bit.
    deq + (&xc - xc.detach())
}

/// Packs codes (each `< 2^bits`) into payload bytes with the runtime's layout (4-bit: element
/// `2i` in the low nibble of byte `i`).
pub fn pack_codes(codes: &[u8], bits: MsgBits) -> Vec<u8> {
    match bits {
        MsgBits::Eight => codes.to_vec(),
        MsgBits::Four => codes
            .chunks(2)
            .map(|c| (c[0] & 0x0f) | (c.get(1).copied().unwrap_or(0) << 4))
            .collect(),
    }
}

/// `softplus(raw) = clip`, inverted (the raw parameter for a wanted clip).
#[cfg(feature = "torch")]
fn softplus_inv(c: f64) -> f64 {
    if c > 20.0 {
        c
    } else {
        c.exp_m1().ln()
    }
}

/// Bits enum of a config value (validated to 8 or 4).
pub fn msg_bits(cfg: &CopConfig) -> MsgBits {
    MsgBits::from_bits(cfg.message_bits).unwrap_or(MsgBits::Eight)
}

fn setup(msg: String) -> MethodError {
    MethodError::Setup(msg)
}

/// The runtime model spec of the COP agent for `map` with the settings of `cfg` (message
/// clips all `cfg.cop.clip_init`; [`crate::export`] fills in the learned ones). The merge
/// table and observation layout come from the world's [`firmware_sim::world::EgoLayout`]; every
/// agent's sources are checked against the runtime's block rule.
pub fn cop_spec(map: MapId, cfg: &TrainConfig) -> Result<Spec, MethodError> {
    let c = &cfg.cop;
    let u16_ = |v: usize| u16::try_from(v).map_err(|_| setup(format!("{v} does not fit the spec")));
    // One definition of the world-to-runtime layout (dims, observation blocks, merge table):
    // the world adapter's, which the deployed agents are checked against.
    let mut spec = firmware_sim::adapter::spec_for_map(
        &WorldConfig::new(map),
        c.message_bytes,
        msg_bits(c),
        c.clip_init as f32,
    )
    .map_err(|e| setup(e.to_string()))?;
    spec.lop_hidden = u16_(c.lop_hidden as usize)?;
    spec.z_lop = u16_(c.z_lop as usize)?;
    spec.hidden = u16_(cfg.agent.hidden as usize)?;
    spec.heads = c.resolved_heads();
    spec.head_dim = u16_(c.head_dim as usize)?;
    spec.q_hidden = u16_(c.q_hidden as usize)?;
    spec.validate()
        .map_err(|e| setup(format!("COP spec: {e}")))?;
    Ok(spec)
}

/// The merge table as tensors (per agent `i`: gather index, source mask; per dim: scale and
/// unit; per agent and unit: the obs block as a 0/1 row).
#[derive(Debug)]
#[cfg(feature = "torch")]
pub struct MergeTables {
    gather: Tensor,
    has_src: Tensor,
    scale: Tensor,
    unit_of: Tensor,
    blocks: Tensor,
    own: Tensor,
}

#[cfg(feature = "torch")]
impl MergeTables {
    /// Tables of `spec` (the runtime's semantics, see [`Spec`] and `runtime::agent`), as
    /// tensors of the plain plan the fused learner uses ([`crate::fused::cop::MergePlan`]).
    pub fn new(spec: &Spec, device: Device) -> Self {
        let plan = crate::fused::cop::MergePlan::new(spec);
        let (na, nu, o, s) = (
            plan.n_agents,
            plan.n_units,
            spec.obs_dim as usize,
            plan.ego_dim,
        );
        let mut blocks = vec![0f32; na * nu * o];
        let mut own = vec![0f32; na * nu];
        for i in 0..na {
            for u in 0..nu {
                let (st, w) = plan.blocks[i * nu + u];
                blocks[(i * nu + u) * o + st..(i * nu + u) * o + st + w].fill(1.0);
                own[i * nu + u] = f32::from(u8::from(u == i));
            }
        }
        let gather: Vec<i64> = plan.gather.iter().map(|&g| g as i64).collect();
        let has: Vec<f32> = plan
            .has_src
            .iter()
            .map(|&h| f32::from(u8::from(h)))
            .collect();
        let unit_of: Vec<i64> = plan.unit_of.iter().map(|&u| u as i64).collect();
        let (na, nu, o, s) = (na as i64, nu as i64, o as i64, s as i64);
        MergeTables {
            gather: Tensor::from_slice(&gather)
                .reshape([na, s])
                .to_device(device),
            has_src: Tensor::from_slice(&has).reshape([na, s]).to_device(device),
            scale: Tensor::from_slice(&plan.scale).to_device(device),
            unit_of: Tensor::from_slice(&unit_of).to_device(device),
            blocks: Tensor::from_slice(&blocks)
                .reshape([na, nu, o])
                .to_device(device),
            own: Tensor::from_slice(&own).reshape([na, nu]).to_device(device),
        }
    }

    /// Unit visibility `[B, N, U]` (0/1) from observations `[B, N, O]`: the unit's obs block is
    /// not all zero, the agent itself always.
    pub fn visible(&self, obs: &Tensor) -> Tensor {
        let blocks = self.blocks.to_kind(obs.kind());
        let nz = Tensor::einsum("bio,iuo->biu", &[obs.abs(), blocks], None::<i64>);
        nz.gt(0.0)
            .to_kind(Kind::Float)
            .maximum(&self.own.unsqueeze(0))
    }

    /// The merged COP `[B, N, S]` from observations, decoded observations and state estimates.
    pub fn merge(&self, obs: &Tensor, ohat: &Tensor, s_hat: &Tensor) -> Tensor {
        let b = obs.size()[0];
        let vis = self.visible(obs).index_select(2, &self.unit_of); // [B, N, S]
        let take = (vis * self.has_src.unsqueeze(0)).gt(0.5);
        let idx = self.gather.unsqueeze(0).expand([b, -1, -1], true);
        let from_obs = ohat.gather(2, &idx, false) * self.scale.to_kind(ohat.kind());
        from_obs.where_self(&take, s_hat)
    }
}

/// The COP agent network (see the module docs). Parameter names (under the method's path):
/// `lop_e1`, `lop_e2`, `lop_d1`, `lop_d2`, `att_q`, `att_k`, `att_v` (`.weight`), `gru`
/// (`w_ih`, `w_hh`, `b_ih`, `b_hh`), `init`, `state_dec`, `q1`, `q2`, `msg`, `msg_clip_raw`.
#[derive(Debug)]
#[cfg(feature = "torch")]
pub struct CopAgent {
    lop_e1: nn::Linear,
    lop_e2: nn::Linear,
    lop_d1: nn::Linear,
    lop_d2: nn::Linear,
    att_q: Tensor,
    att_k: Tensor,
    att_v: Tensor,
    gru: GruCell,
    init: nn::Linear,
    state_dec: nn::Linear,
    q1: nn::Linear,
    q2: nn::Linear,
    msg: nn::Linear,
    clip_raw: Tensor,
    merge: Option<MergeTables>,
    spec: Option<Spec>,
    n_agents: i64,
    hidden: i64,
    heads: i64,
    head_dim: i64,
    m: i64,
    bits: MsgBits,
    comm_range: f64,
    dropout: f64,
    learn_clip: bool,
    td: TdGradient,
    w_lop: f64,
    w_cop: f64,
    w_local: f64,
    w_s0_cf: f64,
    s0_cf_horizon: i64,
    local: Option<LocalTables>,
}

#[cfg(feature = "torch")]
fn att_init(fan_in: i64) -> nn::Init {
    let k = 1.0 / (fan_in as f64).sqrt();
    nn::Init::Uniform { lo: -k, up: k }
}

#[cfg(feature = "torch")]
impl CopAgent {
    /// Creates the parameters under `p`. For a world map (`cfg.map` names one) the merge
    /// table comes from [`cop_spec`] and the dims must match; for other environments (the toy
    /// game) there is no merge table and the COP is the state estimate `s'`.
    pub fn new(p: &nn::Path, dims: &EnvDims, cfg: &TrainConfig) -> Result<Self, MethodError> {
        let c = &cfg.cop;
        let spec = match MapId::from_name(&cfg.map) {
            Some(map) => {
                let s = cop_spec(map, cfg)?;
                let ok = s.obs_dim as usize == dims.obs_dim
                    && s.ego_dim as usize == dims.ego_dim
                    && s.n_agents as usize == dims.n_agents
                    && s.n_actions as usize == dims.n_actions;
                if !ok {
                    return Err(setup(format!(
                        "env dims {dims:?} do not match the {} COP spec",
                        cfg.map
                    )));
                }
                Some(s)
            }
            None => None,
        };
        let (o, s, a) = (
            dims.obs_dim as i64,
            dims.ego_dim as i64,
            dims.n_actions as i64,
        );
        let (eh, l, h, qh) = (c.lop_hidden, c.z_lop, cfg.agent.hidden, c.q_hidden);
        let heads = c.resolved_heads() as i64;
        let d = heads * c.head_dim;
        let bits = msg_bits(c);
        let m = c.message_bytes as i64 * 8 / bits.bits() as i64;
        // PyTorch `nn.Linear` initialisation, as every network of the learner (`methods::linear`).
        let lin = |name: &str, i: i64, out: i64| linear(p / name, i, out);
        let raw = softplus_inv(c.clip_init);
        Ok(CopAgent {
            lop_e1: lin("lop_e1", o, eh),
            lop_e2: lin("lop_e2", eh, l),
            lop_d1: lin("lop_d1", l, eh),
            lop_d2: lin("lop_d2", eh, o),
            att_q: (p / "att_q").var("weight", &[d, l + h], att_init(l + h)),
            att_k: (p / "att_k").var("weight", &[d, m], att_init(m)),
            att_v: (p / "att_v").var("weight", &[d, m], att_init(m)),
            gru: GruCell::new(&(p / "gru"), l + d + a, h),
            init: lin("init", s, h),
            state_dec: lin("state_dec", h, s),
            q1: lin("q1", s + h, qh),
            q2: lin("q2", qh, a),
            msg: lin("msg", l + h, m),
            clip_raw: p.var("msg_clip_raw", &[m], nn::Init::Const(raw)),
            merge: spec.as_ref().map(|s| MergeTables::new(s, p.device())),
            local: match (MapId::from_name(&cfg.map), &spec) {
                (Some(map), Some(sp)) => Some(LocalTables::new(map, sp, p.device())),
                _ => None,
            },
            spec,
            n_agents: dims.n_agents as i64,
            hidden: h,
            heads,
            head_dim: c.head_dim,
            m,
            bits,
            comm_range: c.comm_range as f64,
            dropout: c.message_dropout,
            learn_clip: c.learn_clip,
            td: c.td_gradient,
            w_lop: cfg.aux.w_lop,
            w_cop: cfg.aux.w_cop,
            w_local: cfg.aux.w_local,
            w_s0_cf: cfg.aux.w_s0_counterfactual,
            s0_cf_horizon: i64::from(cfg.aux.s0_cf_horizon),
        })
    }

    /// The runtime spec this network implements (`None` off the world maps), clips at their
    /// initial values.
    pub fn spec(&self) -> Option<&Spec> {
        self.spec.as_ref()
    }

    /// The message clips `c_k = softplus(raw_k)` `[M]` (the values the model file stores).
    pub fn clip(&self) -> Tensor {
        let c = self.clip_raw.softplus();
        if self.learn_clip {
            c
        } else {
            c.detach()
        }
    }

    /// Bits per message element.
    pub fn bits(&self) -> MsgBits {
        self.bits
    }

    /// LOP autoencoder: `(z_lop, o')`.
    pub fn lop(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let z = self.lop_e2.forward(&self.lop_e1.forward(obs).relu());
        let ohat = self.lop_d2.forward(&self.lop_d1.forward(&z).relu());
        (z, ohat)
    }

    /// Attention over last step's messages: `z_cop [B, N, D]` from `z_lop [B, N, L]`,
    /// `h_{t-1} [B, N, H]`, messages `[B, N, M]` and the link mask `[B, N(recv), N(send)]`.
    pub fn attend(&self, z: &Tensor, h_prev: &Tensor, msgs: &Tensor, link: &Tensor) -> Tensor {
        let (b, n) = (z.size()[0], z.size()[1]);
        let (k, dh) = (self.heads, self.head_dim);
        let q = Tensor::cat(&[z, h_prev], 2)
            .matmul(&self.att_q.tr())
            .reshape([b, n, k, dh]);
        let keys = msgs.matmul(&self.att_k.tr()).reshape([b, n, k, dh]);
        let vals = msgs.matmul(&self.att_v.tr()).reshape([b, n, k, dh]);
        let scores =
            Tensor::einsum("bikd,bjkd->bkij", &[q, keys], None::<i64>) / (dh as f64).sqrt();
        let mask = link.unsqueeze(1); // [B, 1, N, N]
        let alpha = scores
            .masked_fill(&mask.le(0.5), -1e9)
            .softmax(-1, scores.kind())
            * &mask;
        Tensor::einsum("bkij,bjkd->bikd", &[alpha, vals], None::<i64>).reshape([b, n, k * dh])
    }

    /// The links of messages sent at this step `[B, N(recv), N(send)]`: both alive, `i != j`,
    /// distance `< comm_range`; with message dropout when gradients are being recorded.
    pub fn links(&self, pos: &Tensor, alive: &Tensor) -> Tensor {
        let n = self.n_agents;
        let diff = pos.unsqueeze(2) - pos.unsqueeze(1); // [B, N, N, 2]
        let d2 = diff.square().sum_dim_intlist(-1, false, Kind::Float);
        let in_range = d2
            .lt(self.comm_range * self.comm_range)
            .to_kind(Kind::Float);
        let not_self = 1.0 - Tensor::eye(n, (Kind::Float, pos.device())).unsqueeze(0);
        let mut link: Tensor = in_range * alive.unsqueeze(2) * alive.unsqueeze(1) * not_self;
        if self.dropout > 0.0 && self.recording_grads() {
            let keep = link.rand_like().ge(self.dropout).to_kind(Kind::Float);
            link *= keep;
        }
        link
    }

    /// True inside a learner unroll of the online network (gradients recorded), false in
    /// rollouts (`no_grad`) and in the frozen target network.
    fn recording_grads(&self) -> bool {
        (&self.q2.bs.as_ref().unwrap_or(&self.q2.ws).shallow_clone() * 1.0).requires_grad()
    }

    /// `h_0 = tanh(W_init s0 + b)` for `s0: [B, N, S]`.
    pub fn initial_hidden(&self, s0: &Tensor) -> Tensor {
        self.init.forward(s0).tanh()
    }

    /// One tracker step: `h_t = GRUCell([z_lop, z_cop, onehot(a_{t-1})], h_{t-1})`, all `[B, N, .]`.
    pub fn track(
        &self,
        z: &Tensor,
        zcop: &Tensor,
        last_action: &Tensor,
        h_prev: &Tensor,
    ) -> Tensor {
        let (b, n) = (z.size()[0], z.size()[1]);
        let x = Tensor::cat(&[z, zcop, last_action], 2);
        self.gru
            .forward(
                &x.reshape([b * n, -1]),
                &h_prev.reshape([b * n, self.hidden]),
            )
            .reshape([b, n, self.hidden])
    }

    /// The state decoder `s' = W_s h + b`.
    pub fn decode_state(&self, h: &Tensor) -> Tensor {
        self.state_dec.forward(h)
    }

    /// The merge tables (`None` off the world maps).
    pub fn merge_tables(&self) -> Option<&MergeTables> {
        self.merge.as_ref()
    }

    /// Q head on `[cop, h]`.
    pub fn q_head(&self, cop: &Tensor, h: &Tensor) -> Tensor {
        let x = Tensor::cat(&[cop, h], 2);
        let x = if self.td == TdGradient::QHead {
            x.detach()
        } else {
            x
        };
        self.q2.forward(&self.q1.forward(&x).relu())
    }

    /// The COP: merged by the table, or `s'` off the world maps.
    pub fn cop(&self, obs: &Tensor, ohat: &Tensor, s_hat: &Tensor) -> Tensor {
        match &self.merge {
            Some(mt) => mt.merge(obs, ohat, s_hat),
            None => s_hat.shallow_clone(),
        }
    }
}

#[cfg(feature = "torch")]
impl CopAgent {
    /// The counterfactual-s0 loss (`aux.w_s0_counterfactual`) of a replay batch, with enemy `e`
    /// of world `b` moved to the map point `points[b, e]` (cells, `[B, E, 2]`; training draws
    /// them uniformly in the map), over the first `K = aux.s0_cf_horizon` steps. `s0_cf` is
    /// `batch.ego_s0` with every present enemy row's `dx, dy` replaced by `(p_e - pos_i) / 32`
    /// (`pos_i` agent `i`'s position at `t = 0`); the network runs `K` steps from
    /// `h_0 = tanh(W_init s0_cf + b)` on the recorded inputs (step 0's inbox is empty, as every
    /// episode starts), the moved enemy following its real displacement:
    /// `target_t = ego_t[e] + (p_e - e_0) / 32`. An agent stays *clean* while it has seen no real
    /// enemy and had no moved one within sight (`clean_t = clean_{t-1} prod_e [...]`,
    /// `clean_{-1} = 1`); only clean senders' messages are delivered in this unroll, so a clean
    /// agent's picture comes from `s0_cf`, its own observations and other clean agents. With
    /// `s'_t` the state decoding and
    /// `m_t[b,i,e] = alive_t (1 - vis_t[e]) [e present] [|target_t| >= sight] clean_{t-1}`,
    /// `L = sum_t sum m_t ((s'_dx_e - target_dx)^2 + (s'_dy_e - target_dy)^2) / max(1, 2 sum m)`.
    /// `K = 1` is the first step only (the loss as first built). In training the Roach starts
    /// where the Overlord does, so `s0` alone cannot tell the tracker which of the two rows
    /// says where the Roach is, and over an episode the picture drifts back to that prior
    /// (docs/RESULTS.md, "Does the COP use s0?"); this loss shows it `s0`s where they differ,
    /// and with `K > 1` asks it to keep them. Zero off the world maps.
    pub fn counterfactual_s0_loss(&self, batch: &EpisodeBatch, points: &Tensor) -> Tensor {
        let Some(lt) = &self.local else {
            return Tensor::zeros([], (Kind::Float, batch.obs.device()));
        };
        let na = lt.n_agents;
        let ne = lt.health.size()[0] - na;
        let s0 = &batch.ego_s0; // [B, N, S]
        let pos0 = batch.pos.select(1, 0); // [B, N, 2] cells
                                           // [B, N, E, 2]: the moved enemies relative to each agent at t = 0, cells.
        let rel = points.unsqueeze(1) - pos0.unsqueeze(2);
        let dxi = lt.dx.narrow(0, na, ne);
        let dyi = lt.dy.narrow(0, na, ne);
        let hi = lt.health.narrow(0, na, ne);
        let rel_x = rel.select(3, 0) / lt.map_size;
        let rel_y = rel.select(3, 1) / lt.map_size;
        let present = s0.index_select(2, &hi).gt(0.0).to_kind(Kind::Float); // [B, N, E]
        let s0_cf = s0
            .index_copy(
                2,
                &dxi,
                &(&rel_x * &present + s0.index_select(2, &dxi) * (1.0 - &present)),
            )
            .index_copy(
                2,
                &dyi,
                &(&rel_y * &present + s0.index_select(2, &dyi) * (1.0 - &present)),
            );
        // The move of each enemy (ego units), the same for every agent that has it in s0.
        let off_x = (&rel_x - s0.index_select(2, &dxi)) * &present;
        let off_y = (&rel_y - s0.index_select(2, &dyi)) * &present;
        let steps = self.s0_cf_horizon.clamp(1, batch.obs.size()[1]);
        let valid = step_mask(batch); // [B, T+1, N]
        let sight2 = lt.sight * lt.sight;
        let mut carry = self.initial_carry(&s0_cf);
        let mut clean = Tensor::ones_like(&batch.alive.select(1, 0)); // [B, N]
        let mut sum = Tensor::zeros([], (Kind::Float, batch.obs.device()));
        let mut count = Tensor::zeros([], (Kind::Float, batch.obs.device()));
        for t in 0..steps {
            let ego = batch.ego.select(1, t);
            let (tx, ty, alive_e) = if t == 0 {
                (
                    rel_x.shallow_clone(),
                    rel_y.shallow_clone(),
                    present.shallow_clone(),
                )
            } else {
                (
                    ego.index_select(2, &dxi) + &off_x,
                    ego.index_select(2, &dyi) + &off_y,
                    ego.index_select(2, &hi).gt(0.0).to_kind(Kind::Float) * &present,
                )
            };
            let out = self.step(&StepInputs::from_batch(batch, t), &carry);
            let s_hat = &out.aux[1];
            let near = (tx.square() + ty.square())
                .lt(sight2 / (lt.map_size * lt.map_size))
                .to_kind(Kind::Float);
            let seen = batch.vis.select(1, t).narrow(2, na, ne);
            let m = valid.select(1, t).unsqueeze(2)
                * (1.0 - &seen)
                * &alive_e
                * (1.0 - &near)
                * clean.unsqueeze(2);
            let se = (s_hat.index_select(2, &dxi) - &tx).square()
                + (s_hat.index_select(2, &dyi) - &ty).square();
            sum += (se * &m).sum(Kind::Float);
            count += m.sum(Kind::Float);
            if t + 1 < steps {
                // Clean after this step: no real enemy seen, no moved one within sight.
                let hit: Tensor = &seen + &near * &alive_e;
                let spoiled = hit
                    .sum_dim_intlist(-1, false, Kind::Float)
                    .gt(0.0)
                    .to_kind(Kind::Float);
                let kept: Tensor = 1.0 - &spoiled;
                clean = (&clean * kept).detach();
                let mut next = out.carry;
                next[2] = &next[2] * clean.unsqueeze(1); // link[b, recv, send]
                carry = next;
            }
        }
        sum / (count * 2.0).clamp_min(1.0)
    }
}

#[cfg(feature = "torch")]
impl Method for CopAgent {
    fn name(&self) -> &'static str {
        "cop"
    }

    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        let b = ego_s0.size()[0];
        let dev = ego_s0.device();
        let n = self.n_agents;
        vec![
            self.initial_hidden(ego_s0),
            Tensor::zeros([b, n, self.m], (Kind::Float, dev)),
            Tensor::zeros([b, n, n], (Kind::Float, dev)),
        ]
    }

    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let (h_prev, msgs, link) = (&carry[0], &carry[1], &carry[2]);
        let (z, ohat) = self.lop(&inp.obs);
        let zcop = self.attend(&z, h_prev, msgs, link);
        let h = self.track(&z, &zcop, &inp.last_action, h_prev);
        let s_hat = self.decode_state(&h);
        let cop = self.cop(&inp.obs, &ohat, &s_hat);
        let q = self.q_head(&cop, &h);
        let q = if self.td == TdGradient::None {
            q.detach()
        } else {
            q
        };
        let raw = self.msg.forward(&Tensor::cat(&[&z, &h], 2));
        let sent = fake_quantize_ste(&raw, &self.clip(), self.bits);
        let new_link = self.links(&inp.pos, &inp.alive);
        MethodStep {
            q,
            carry: vec![h, sent, new_link],
            aux: vec![ohat, s_hat, cop],
        }
    }

    fn aux_losses(&self, aux: &[Vec<Tensor>], batch: &EpisodeBatch) -> Vec<(&'static str, Tensor)> {
        let ohat = Tensor::stack(
            &aux.iter().map(|a| a[0].shallow_clone()).collect::<Vec<_>>(),
            1,
        );
        let s_hat = Tensor::stack(
            &aux.iter().map(|a| a[1].shallow_clone()).collect::<Vec<_>>(),
            1,
        );
        let mask = step_mask(batch); // [B, T+1, N]
        let lop = masked_mse(&ohat, &batch.obs, &mask);
        let cop = masked_mse(&s_hat, &batch.ego, &mask);
        let mut out = vec![("lop", lop * self.w_lop), ("cop", cop * self.w_cop)];
        if let (Some(lt), true) = (&self.local, self.w_local > 0.0) {
            let (seen, unseen) = local_consistency_loss(&s_hat, &batch.ego, &batch.vis, &mask, lt);
            out.push(("local", (seen + unseen) * self.w_local));
        }
        if let (Some(lt), true) = (&self.local, self.w_s0_cf > 0.0) {
            let ne = lt.health.size()[0] - lt.n_agents;
            let points =
                Tensor::rand([batch.b, ne, 2], (Kind::Float, batch.obs.device())) * lt.map_size;
            let l = self.counterfactual_s0_loss(batch, &points);
            out.push(("s0_cf", l * self.w_s0_cf));
        }
        out
    }

    fn step_metric(&self, out: &MethodStep, inp: &StepInputs) -> Option<(f64, f64)> {
        let cop = &out.aux[2];
        let s = cop.size()[2] as f64;
        let se = ((cop - &inp.ego)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            * &inp.alive)
            .sum(Kind::Float)
            .double_value(&[]);
        let count = inp.alive.sum(Kind::Float).double_value(&[]) * s;
        Some((se, count))
    }
}

/// Index tables of the local-consistency loss ([`local_consistency_loss`]) for one world map.
#[derive(Debug)]
#[cfg(feature = "torch")]
pub struct LocalTables {
    /// `[N, S]`: 1 where agent `i`'s observation supplies ego dim `k` (the merge table's
    /// sources: health, position and type of every unit; not cooldowns).
    src: Tensor,
    /// `[S]`: unit slot of ego dim `k`.
    unit_of: Tensor,
    /// `[U]`: ego dims of each slot's health, `dx`, `dy`.
    health: Tensor,
    dx: Tensor,
    dy: Tensor,
    /// `[N, U]`: 0 on slot `u == i` (the agent itself), else 1.
    not_self: Tensor,
    /// `(32 / sight)^2`: turns `dx^2 + dy^2` (ego units) into (distance / sight)^2.
    inv_sight2: f64,
    /// Agents (slots `0..n_agents` are allies, the rest enemies).
    n_agents: i64,
    /// Sight range (cells).
    sight: f64,
    /// Map size (cells; ego positions are divided by it).
    map_size: f64,
}

#[cfg(feature = "torch")]
impl LocalTables {
    /// The tables of `map` (default world config: sight 9) with `spec`'s merge sources.
    pub fn new(map: MapId, spec: &Spec, device: Device) -> Self {
        let mt = MergeTables::new(spec, device);
        let ud = crate::eval::hallucination::UnitDims::of_map(map);
        let idx = |v: &[usize]| {
            Tensor::from_slice(&v.iter().map(|&k| k as i64).collect::<Vec<_>>()).to_device(device)
        };
        let (n, u) = (ud.n_agents as i64, ud.n_units() as i64);
        LocalTables {
            src: mt.has_src,
            unit_of: mt.unit_of,
            health: idx(&ud.health),
            dx: idx(&ud.dx),
            dy: idx(&ud.dy),
            not_self: 1.0 - Tensor::eye_m(n, u, (Kind::Float, device)),
            inv_sight2: (ud.pos_scale / ud.sight).powi(2),
            n_agents: n,
            sight: ud.sight,
            map_size: ud.pos_scale,
        }
    }
}

/// The local-consistency ("disentangle") loss `(L_seen, L_unseen)` of state estimates `s_hat`
/// (`s'`, `[B, T, N, S]`) against the true ego states `ego` (`[B, T, N, S]`), world visibility
/// `vis` (`[B, T, N, U]`, 0/1: unit alive and nearer than sight, the agent itself always) and
/// the step mask `mask` (`[B, T, N]`, [`step_mask`]: agent alive at a real step). With
/// `m = mask[b,t,i]`, `v_u = vis[b,t,i,u]`, `src[i,k]` (agent `i`'s observation supplies dim
/// `k`), `u(k)` the slot of dim `k`, and per slot `h_u, x_u, y_u` the decoded health, `dx`, `dy`:
///
/// - `L_seen = sum m v_{u(k)} src[i,k] (s'_k - ego_k)^2 / max(1, sum m v_{u(k)} src[i,k])`:
///   for a unit the agent sees, `s'` must equal what it observes (mean over those elements).
/// - `q_u = (x_u^2 + y_u^2) * (32 / sight)^2` (decoded distance over sight, squared) and
///   `L_unseen = sum_{u != i} m (1 - v_u) relu(h_u) relu(1 - q_u) / max(1, sum_{u != i} m (1 - v_u))`:
///   a unit the agent does not see (dead, never spawned, or beyond sight) must not be decoded
///   as present (`h_u > 0`) inside sight (`q_u < 1`); zero once either holds, so a dead slot may
///   sit at its all-zero target (health 0) and an alive hidden unit anywhere beyond sight.
///   Mean over the (agent, unseen slot) pairs.
///
/// Gradients: `d/dh_u = m (1 - v_u) relu(1 - q_u) / Z` where `h_u > 0` (pushes the decoded
/// health down), `d/dx_u = -2 m (1 - v_u) relu(h_u) x_u (32/sight)^2 / Z` where `q_u < 1`
/// (pushes the decoded position out of sight), `Z` the pair count; no `sqrt`, so nothing is
/// singular at the agent's own position.
#[cfg(feature = "torch")]
pub fn local_consistency_loss(
    s_hat: &Tensor,
    ego: &Tensor,
    vis: &Tensor,
    mask: &Tensor,
    lt: &LocalTables,
) -> (Tensor, Tensor) {
    let m = mask.unsqueeze(-1); // [B, T, N, 1]
    let vis = vis.to_kind(s_hat.kind());
    // Seen: per element k, weight m * v_{u(k)} * src[i, k].
    let v_k = vis.index_select(3, &lt.unit_of); // [B, T, N, S]
    let w_seen = &m * v_k * lt.src.to_kind(s_hat.kind());
    let seen = ((s_hat - ego).square() * &w_seen).sum(Kind::Float)
        / w_seen.sum(Kind::Float).clamp_min(1.0);
    // Unseen: per slot u != i, weight m * (1 - v_u).
    let w_un = &m * (1.0 - &vis) * lt.not_self.to_kind(s_hat.kind());
    let h = s_hat.index_select(3, &lt.health).relu();
    let q: Tensor = (s_hat.index_select(3, &lt.dx).square()
        + s_hat.index_select(3, &lt.dy).square())
        * lt.inv_sight2;
    let inside = (q.neg() + 1.0).relu();
    let unseen = (h * inside * &w_un).sum(Kind::Float) / w_un.sum(Kind::Float).clamp_min(1.0);
    (seen, unseen)
}

/// `[B, T+1, N]`: agent alive at a real step (step t is real iff `t <= len`).
#[cfg(feature = "torch")]
pub fn step_mask(batch: &EpisodeBatch) -> Tensor {
    let valid = Tensor::cat(
        &[batch.filled.narrow(1, 0, 1), batch.filled.shallow_clone()],
        1,
    );
    &batch.alive * valid.unsqueeze(2)
}

/// Per-element MSE of `x` vs `y` (`[B, T+1, N, F]`) over the rows where `mask` (`[B, T+1, N]`)
/// is 1.
#[cfg(feature = "torch")]
pub fn masked_mse(x: &Tensor, y: &Tensor, mask: &Tensor) -> Tensor {
    let f = x.size()[3] as f64;
    let se = (x - y).square().sum_dim_intlist(-1, false, Kind::Float) * mask;
    se.sum(Kind::Float) / (mask.sum(Kind::Float).clamp_min(1.0) * f)
}

#[cfg(all(test, feature = "torch"))]
mod local_tests {
    use super::*;
    use crate::eval::hallucination::UnitDims;

    /// One world, one step, 11 agents: agent 0 alive and seeing ally 1 (4 cells east), the
    /// Roach alive 20 cells north (not seen), ally 2 dead (all-zero row, not seen); the other
    /// agents dead. Returns (tables, ego, vis, mask, dims).
    fn world() -> (LocalTables, Tensor, Tensor, Tensor, UnitDims) {
        let map = MapId::O1B10VsR1;
        let cfg = TrainConfig {
            method: "cop".into(),
            ..TrainConfig::default()
        };
        let spec = cop_spec(map, &cfg).unwrap();
        let lt = LocalTables::new(map, &spec, Device::Cpu);
        let ud = UnitDims::of_map(map);
        let (n, nu, e) = (11usize, 12usize, spec.ego_dim as usize);
        let mut ego = vec![0f32; n * e];
        ego[ud.health[0]] = 1.0;
        ego[ud.health[1]] = 0.7;
        ego[ud.dx[1]] = 4.0 / 32.0;
        ego[ud.health[11]] = 1.0;
        ego[ud.dy[11]] = 20.0 / 32.0;
        let mut vis = vec![0f32; n * nu];
        vis[0] = 1.0; // itself
        vis[1] = 1.0; // ally 1
        let mut mask = vec![0f32; n];
        mask[0] = 1.0;
        let t4 = |v: Vec<f32>, last: usize| {
            Tensor::from_slice(&v).reshape([1, 1, n as i64, last as i64])
        };
        (
            lt,
            t4(ego, e),
            t4(vis, nu),
            Tensor::from_slice(&mask).reshape([1, 1, n as i64]),
            ud,
        )
    }

    #[test]
    fn local_loss_is_zero_when_consistent() {
        let (lt, ego, vis, mask, _) = world();
        let (seen, unseen) = local_consistency_loss(&ego, &ego, &vis, &mask, &lt);
        assert_eq!(seen.double_value(&[]), 0.0);
        assert_eq!(unseen.double_value(&[]), 0.0);
        // Dead agents' rows never count: garbage there changes nothing.
        let junk = ego.copy();
        let _ = junk.narrow(2, 5, 6).fill_(0.3);
        let (seen, unseen) = local_consistency_loss(&junk, &ego, &vis, &mask, &lt);
        assert_eq!(
            (seen.double_value(&[]), unseen.double_value(&[])),
            (0.0, 0.0)
        );
    }

    #[test]
    fn in_sight_hallucination_is_penalised_with_the_right_gradients() {
        let (lt, ego, vis, mask, ud) = world();
        // Agent 0 decodes dead ally 2 as present (health 0.8) 3 cells east: inside sight.
        let s = ego.copy();
        let _ = s.narrow(3, ud.health[2] as i64, 1).fill_(0.8);
        let _ = s.narrow(3, ud.dx[2] as i64, 1).fill_(3.0 / 32.0);
        let s = s.set_requires_grad(true);
        let (seen, unseen) = local_consistency_loss(&s, &ego, &vis, &mask, &lt);
        assert_eq!(seen.double_value(&[]), 0.0);
        // 10 unseen pairs of agent 0 (12 slots minus itself and ally 1).
        let want = 0.8 * (1.0 - (3.0f64 / 9.0).powi(2)) / 10.0;
        assert!(
            (unseen.double_value(&[]) - want).abs() < 1e-6,
            "{unseen:?} vs {want}"
        );
        unseen.backward();
        let g = s.grad();
        let at = |k: usize| g.double_value(&[0, 0, 0, k as i64]);
        assert!(at(ud.health[2]) > 0.0, "health is pushed down");
        assert!(
            at(ud.dx[2]) < 0.0,
            "the position is pushed out of sight (dx > 0 grows)"
        );
        // The Roach, present but decoded beyond sight, gets no gradient.
        assert_eq!(at(ud.health[11]), 0.0);
        assert_eq!(at(ud.dy[11]), 0.0);
        // Beyond sight (10 cells) the same decoding costs nothing.
        let far = ego.copy();
        let _ = far.narrow(3, ud.health[2] as i64, 1).fill_(0.8);
        let _ = far.narrow(3, ud.dx[2] as i64, 1).fill_(10.0 / 32.0);
        let (_, unseen) = local_consistency_loss(&far, &ego, &vis, &mask, &lt);
        assert_eq!(unseen.double_value(&[]), 0.0);
    }

    #[test]
    fn seen_units_must_match_the_observation() {
        let (lt, ego, vis, mask, ud) = world();
        // Ally 1 (seen) decoded 2 cells too far east: one element off by 2/32.
        let s = ego.copy();
        let _ = s.narrow(3, ud.dx[1] as i64, 1).fill_(6.0 / 32.0);
        // Cooldowns have no obs source: an error there is not L_seen's business.
        let _ = s.narrow(3, ud.health[1] as i64 + 1, 1).fill_(0.9);
        let s = s.set_requires_grad(true);
        let (seen, unseen) = local_consistency_loss(&s, &ego, &vis, &mask, &lt);
        // Seen elements: agent 0's sourced dims of its own row (health, type bits: its own
        // position has no obs source) and of ally 1's row (health, dx, dy, type bits).
        let sourced = (lt.src.get(0) * (lt.unit_of.le(1)).to_kind(Kind::Float))
            .sum(Kind::Float)
            .double_value(&[]);
        assert_eq!(sourced, 8.0);
        let want = (2.0f64 / 32.0).powi(2) / sourced;
        assert!(
            (seen.double_value(&[]) - want).abs() < 1e-9,
            "{seen:?} vs {want}"
        );
        assert_eq!(unseen.double_value(&[]), 0.0);
        seen.backward();
        assert!(s.grad().double_value(&[0, 0, 0, ud.dx[1] as i64]) > 0.0);
    }
}

#[cfg(all(test, feature = "torch"))]
mod s0_cf_tests {
    use super::*;
    use crate::runner::{Policy, Runner};
    use rand::SeedableRng;

    #[test]
    fn counterfactual_s0_loss_at_the_true_start_is_the_first_steps_unseen_error() {
        tch::manual_seed(11);
        let map = MapId::O1B10VsR1;
        let cfg = TrainConfig {
            method: "cop".into(),
            ..TrainConfig::default()
        };
        let dims = crate::export::world_dims(map);
        let vs = nn::VarStore::new(Device::Cpu);
        let cop = CopAgent::new(&(vs.root() / "agent"), &dims, &cfg).unwrap();
        let make = crate::sim::factory("1o_10b_vs_1r", "train").unwrap();
        let envs = (0..2).map(|w| make(w).unwrap()).collect();
        let mut runner = Runner::new(envs).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let eps = runner.run(&cop, &[5, 6], Policy::Greedy, &mut rng).unwrap();
        let refs: Vec<&crate::replay::Episode> = eps.iter().map(|(e, _)| e).collect();
        let batch = EpisodeBatch::from_episodes(dims, &refs, Device::Cpu);
        let ud = crate::eval::hallucination::UnitDims::of_map(map);
        let (dx, dy) = (ud.dx[11] as i64, ud.dy[11] as i64);
        // The Roach's true start, from agent 0's s0 and position: s0_cf == s0.
        let s0 = &batch.ego_s0;
        let rel = Tensor::stack(&[s0.select(2, dx), s0.select(2, dy)], 2).select(1, 0) * 32.0;
        let truth = (batch.pos.select(1, 0).select(1, 0) + rel).unsqueeze(1); // [B, 1, 2]
        let l = cop.counterfactual_s0_loss(&batch, &truth);
        // By hand: the real first step's Roach position error over alive agents not seeing it.
        let out =
            tch::no_grad(|| cop.step(&StepInputs::from_batch(&batch, 0), &cop.initial_carry(s0)));
        let s = &out.aux[1];
        let m = batch.alive.select(1, 0) * (1.0 - batch.vis.select(1, 0).select(2, 11));
        let se = (s.select(2, dx) - s0.select(2, dx)).square()
            + (s.select(2, dy) - s0.select(2, dy)).square();
        let want = (se * &m).sum(Kind::Float).double_value(&[])
            / (2.0 * m.sum(Kind::Float).double_value(&[]));
        assert!(m.sum(Kind::Float).double_value(&[]) > 0.0);
        assert!(
            (l.double_value(&[]) - want).abs() < 1e-6 * want.max(1e-3),
            "{l:?} vs {want}"
        );
        // Moved Roaches: a finite loss whose gradient reaches W_init (h_0's map from s0).
        let pts = Tensor::rand([2, 1, 2], (Kind::Float, Device::Cpu)) * 32.0;
        let l = cop.counterfactual_s0_loss(&batch, &pts);
        assert!(l.double_value(&[]).is_finite());
        l.backward();
        let g = vs.variables()["agent.init.weight"].grad();
        assert!(g.abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }

    #[test]
    fn counterfactual_s0_horizon_keeps_clean_agents_on_the_moved_enemy() {
        tch::manual_seed(12);
        let map = MapId::O1B10VsR1;
        let mut cfg = TrainConfig {
            method: "cop".into(),
            ..TrainConfig::default()
        };
        cfg.aux.w_s0_counterfactual = 1.0;
        let dims = crate::export::world_dims(map);
        let make = crate::sim::factory("1o_10b_vs_1r", "train").unwrap();
        let envs = (0..2).map(|w| make(w).unwrap()).collect();
        let mut runner = Runner::new(envs).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let vs1 = nn::VarStore::new(Device::Cpu);
        let one = CopAgent::new(&(vs1.root() / "agent"), &dims, &cfg).unwrap();
        let eps = runner.run(&one, &[7, 8], Policy::Greedy, &mut rng).unwrap();
        let refs: Vec<&crate::replay::Episode> = eps.iter().map(|(e, _)| e).collect();
        let batch = EpisodeBatch::from_episodes(dims, &refs, Device::Cpu);
        let ud = crate::eval::hallucination::UnitDims::of_map(map);
        let (dx, dy) = (ud.dx[11] as i64, ud.dy[11] as i64);
        let pts = Tensor::rand([2, 1, 2], (Kind::Float, Device::Cpu)) * 32.0;
        // The same parameters with a horizon of 3.
        cfg.aux.s0_cf_horizon = 3;
        let mut vs3 = nn::VarStore::new(Device::Cpu);
        let three = CopAgent::new(&(vs3.root() / "agent"), &dims, &cfg).unwrap();
        vs3.copy(&vs1).unwrap();
        let l1 = one.counterfactual_s0_loss(&batch, &pts);
        let l3 = three.counterfactual_s0_loss(&batch, &pts);
        // By hand, step by step: s0_cf, targets that follow the Roach's real move, clean agents
        // (never saw the Roach, never had the moved one in sight) and only their messages.
        let s0 = &batch.ego_s0;
        let pos0 = batch.pos.select(1, 0);
        let tx0 = (pts.select(2, 0) - pos0.select(2, 0)) / 32.0; // [B, N]
        let ty0 = (pts.select(2, 1) - pos0.select(2, 1)) / 32.0;
        let (ox, oy) = (&tx0 - s0.select(2, dx), &ty0 - s0.select(2, dy));
        let s0_cf = s0.copy();
        s0_cf.select(2, dx).copy_(&tx0);
        s0_cf.select(2, dy).copy_(&ty0);
        let mut carry = one.initial_carry(&s0_cf);
        let mut clean = Tensor::ones([2, 11], (Kind::Float, Device::Cpu));
        let (mut sum, mut cnt, mut first) = (0.0, 0.0, 0.0);
        for t in 0..3 {
            let ego = batch.ego.select(1, t);
            let (tx, ty) = (ego.select(2, dx) + &ox, ego.select(2, dy) + &oy);
            let roach = ego
                .select(2, ud.health[11] as i64)
                .gt(0.0)
                .to_kind(Kind::Float);
            let out = tch::no_grad(|| one.step(&StepInputs::from_batch(&batch, t), &carry));
            let s = &out.aux[1];
            let dist2 = (&tx * 32.0).square() + (&ty * 32.0).square();
            let far = dist2.ge(81.0).to_kind(Kind::Float);
            let seen = batch.vis.select(1, t).select(2, 11);
            let m = step_mask(&batch).select(1, t) * (1.0 - &seen) * &roach * &far * &clean;
            let se = (s.select(2, dx) - &tx).square() + (s.select(2, dy) - &ty).square();
            sum += (se * &m).sum(Kind::Float).double_value(&[]);
            cnt += m.sum(Kind::Float).double_value(&[]);
            if t == 0 {
                first = sum / (2.0 * cnt).max(1.0);
            }
            clean = &clean * (1.0 - &seen) * (1.0 - (1.0 - &far) * &roach);
            let mut next = out.carry;
            next[2] = &next[2] * clean.unsqueeze(1);
            carry = next;
        }
        assert!(cnt > 0.0);
        let want = sum / (2.0 * cnt);
        let (g1, g3) = (l1.double_value(&[]), l3.double_value(&[]));
        assert!(
            (g1 - first).abs() < 1e-6 * first.max(1e-3),
            "{g1} vs {first}"
        );
        assert!((g3 - want).abs() < 1e-6 * want.max(1e-3), "{g3} vs {want}");
        // Only the unroll past the first step has an inbox: with K = 1 the attention weights
        // get no gradient from this loss, with K = 3 they do.
        l1.backward();
        l3.backward();
        let q1 = vs1.variables()["agent.att_q.weight"].grad();
        let q3 = vs3.variables()["agent.att_q.weight"].grad();
        assert!(!q1.defined() || q1.abs().sum(Kind::Float).double_value(&[]) == 0.0);
        assert!(q3.abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }
}
