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
//! element, over alive agents of real steps. The step metric is the merged COP's squared error
//! against the true ego state over alive agents (its mean is the COP MSE `eval` prints).
//!
//! Training the COP formation under a fixed policy: `cop.td_gradient` (`all`, `q_head`,
//! `none`; see [`TdGradient`]).

use super::{linear, GruCell, Method, MethodError, MethodStep, StepInputs};
use crate::config::{CopConfig, TdGradient, TrainConfig};
use crate::env::EnvDims;
use crate::replay::EpisodeBatch;
use firmware_sim::world::{MapId, WorldConfig};
use runtime::spec::{MsgBits, Spec, NO_OBS};
use tch::{nn, nn::Module, Device, Kind, Tensor};

/// The message quantizer's code tensor (float-valued integer codes `0..=2^bits-1`) for `x`
/// (`[..., M]`) with clips `clip` (`[M]`): `floor((clamp(x, -c, c) + c) / (2c) * (L-1) + 0.5)`,
/// NaN treated as 0, op for op the runtime's `codec::quantize_elem`.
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
pub fn dequantize_codes(codes: &Tensor, clip: &Tensor, bits: MsgBits) -> Tensor {
    let step = clip * 2.0 / bits.max_code() as f64;
    codes * step - clip
}

/// The straight-through message quantizer: the value is exactly `dequantize(quantize(x))`
/// (what the receiver's runtime decodes), the gradient w.r.t. `x` is 1 inside `[-c, c]` and 0
/// outside, and `c` gets the gradient of `clamp(x, -c, c)` (PACT).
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
    // the swarm's, which the deployed agents are checked against.
    let mut spec = firmware_sim::swarm::spec_for_map(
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
pub struct MergeTables {
    gather: Tensor,
    has_src: Tensor,
    scale: Tensor,
    unit_of: Tensor,
    blocks: Tensor,
    own: Tensor,
}

impl MergeTables {
    /// Tables of `spec` (the runtime's semantics, see [`Spec`] and `runtime::agent`).
    pub fn new(spec: &Spec, device: Device) -> Self {
        let (na, nu, o, s) = (
            spec.n_agents as usize,
            spec.n_units(),
            spec.obs_dim as usize,
            spec.ego_dim as usize,
        );
        let lay = &spec.obs_layout;
        let block = |i: usize, u: usize| -> (usize, usize, bool) {
            if u == i {
                (lay.own_start as usize, lay.own_block as usize, true)
            } else if u < na {
                let slot = if u < i { u } else { u - 1 };
                (
                    lay.ally_start as usize + slot * lay.ally_block as usize,
                    lay.ally_block as usize,
                    false,
                )
            } else {
                let w = lay.enemy_block as usize;
                (lay.enemy_start as usize + (u - na) * w, w, false)
            }
        };
        let mut gather = vec![0i64; na * s];
        let mut has = vec![0f32; na * s];
        let mut blocks = vec![0f32; na * nu * o];
        let mut own = vec![0f32; na * nu];
        for i in 0..na {
            for u in 0..nu {
                let (st, w, is_own) = block(i, u);
                blocks[(i * nu + u) * o + st..(i * nu + u) * o + st + w].fill(1.0);
                own[i * nu + u] = f32::from(u8::from(is_own));
            }
            for (k, e) in spec.merge.iter().enumerate() {
                let (st, _, is_own) = block(i, e.unit as usize);
                let off = if is_own { e.own_offset } else { e.other_offset };
                if off != NO_OBS {
                    gather[i * s + k] = (st + off as usize) as i64;
                    has[i * s + k] = 1.0;
                }
            }
        }
        let scale: Vec<f32> = spec.merge.iter().map(|e| e.scale).collect();
        let unit_of: Vec<i64> = spec.merge.iter().map(|e| e.unit as i64).collect();
        let (na, nu, o, s) = (na as i64, nu as i64, o as i64, s as i64);
        MergeTables {
            gather: Tensor::from_slice(&gather)
                .reshape([na, s])
                .to_device(device),
            has_src: Tensor::from_slice(&has).reshape([na, s]).to_device(device),
            scale: Tensor::from_slice(&scale).to_device(device),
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
}

fn att_init(fan_in: i64) -> nn::Init {
    let k = 1.0 / (fan_in as f64).sqrt();
    nn::Init::Uniform { lo: -k, up: k }
}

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
        vec![("lop", lop * self.w_lop), ("cop", cop * self.w_cop)]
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

/// `[B, T+1, N]`: agent alive at a real step (step t is real iff `t <= len`).
pub fn step_mask(batch: &EpisodeBatch) -> Tensor {
    let valid = Tensor::cat(
        &[batch.filled.narrow(1, 0, 1), batch.filled.shallow_clone()],
        1,
    );
    &batch.alive * valid.unsqueeze(2)
}

/// Per-element MSE of `x` vs `y` (`[B, T+1, N, F]`) over the rows where `mask` (`[B, T+1, N]`)
/// is 1.
pub fn masked_mse(x: &Tensor, y: &Tensor, mask: &Tensor) -> Tensor {
    let f = x.size()[3] as f64;
    let se = (x - y).square().sum_dim_intlist(-1, false, Kind::Float) * mask;
    se.sum(Kind::Float) / (mask.sum(Kind::Float).clamp_min(1.0) * f)
}
