//! QMIX-Att (baseline): each agent attends over the raw inputs of the agents it can hear at the
//! same step, and its Q head sees the attention output next to its recurrent features.
//!
//! Per agent `i` at step `t` (parameters shared by all agents):
//! - raw input `x_i = [obs_i, onehot(id_i), onehot(a_{t-1})]`;
//! - recurrent features `h_t = GRUCell(relu(W_1 x_i + b), h_{t-1})` (width `agent.hidden`);
//! - attention with `heads` heads over a total embed width `embed` (head dim `embed / heads`),
//!   bias-free `q_i = W_q x_i`, `k_j = W_k src_j`, `v_j = W_v src_j`, softmax over the senders
//!   `j` linked to `i` at step `t` (itself included, see [`radio_links`]); `src_j = x_j`, or with
//!   `qmix_att.budget` the quantized message `fq(W_m x_j + b)` of the COP byte budget;
//! - `q = MLP([h_t, att_i])` with hidden widths `mlp_hidden1` (128), `mlp_hidden2` (64), relu.
//!
//! This file also holds the pieces the other message-carrying baselines share: the agent input
//! ([`agent_inputs`]), the radio-range links ([`radio_links`]), masked multi-head attention
//! ([`masked_attention`]) and the byte-budget message quantizer ([`Budget`]).

use super::cop::{fake_quantize_ste, msg_bits};
use super::{linear, GruCell, Method, MethodError, MethodStep, StepInputs};
use crate::config::{CopConfig, TrainConfig};
use crate::env::EnvDims;
use runtime::spec::MsgBits;
use tch::{nn, nn::Module, Kind, Tensor};

/// The raw agent input `[obs, onehot(id), onehot(a_{t-1})]` `[B, N, O + N + A]`.
pub fn agent_inputs(inp: &StepInputs, n_agents: i64) -> Tensor {
    let b = inp.obs.size()[0];
    let eye = Tensor::eye(n_agents, (Kind::Float, inp.obs.device()))
        .unsqueeze(0)
        .expand([b, n_agents, n_agents], true);
    Tensor::cat(
        &[
            inp.obs.shallow_clone(),
            eye,
            inp.last_action.shallow_clone(),
        ],
        2,
    )
}

/// Width of [`agent_inputs`].
pub fn agent_input_dim(dims: &EnvDims) -> i64 {
    (dims.obs_dim + dims.n_agents + dims.n_actions) as i64
}

/// Radio links `[B, N(receiver), N(sender)]` (float 0/1) at one step: `link[i][j] = 1` iff
/// both are alive and `d(i, j) < range` (the radio emulator's rule). The diagonal (an agent
/// hearing itself) is 1 for alive agents if `include_self`, else 0.
pub fn radio_links(pos: &Tensor, alive: &Tensor, range: f64, include_self: bool) -> Tensor {
    let n = pos.size()[1];
    let d2 = (pos.unsqueeze(2) - pos.unsqueeze(1))
        .square()
        .sum_dim_intlist(-1, false, Kind::Float);
    let eye = Tensor::eye(n, (Kind::Float, pos.device())).unsqueeze(0);
    let in_range = d2.lt(range * range).to_kind(Kind::Float);
    let reach = if include_self {
        in_range.maximum(&eye)
    } else {
        in_range * (1.0 - &eye)
    };
    reach * alive.unsqueeze(2) * alive.unsqueeze(1)
}

/// Multi-head attention of receivers over linked senders: `q`, `k` `[B, N, K, dk]`, `v`
/// `[B, N, K, dv]`, `link` `[B, N(recv), N(send)]`; scores `q_i . k_j / scale`, softmax over
/// linked senders only (unlinked ones get weight exactly 0, so their keys and values cannot
/// change the output); a receiver with no link gets 0. Returns `[B, N, K * dv]`.
pub fn masked_attention(q: &Tensor, k: &Tensor, v: &Tensor, link: &Tensor, scale: f64) -> Tensor {
    let s = q.size();
    let (b, n, heads) = (s[0], s[1], s[2]);
    let dv = v.size()[3];
    let scores = Tensor::einsum("bikd,bjkd->bkij", &[q, k], None::<i64>) / scale;
    let mask = link.unsqueeze(1);
    let alpha = scores
        .masked_fill(&mask.le(0.5), -1e9)
        .softmax(-1, Kind::Float)
        * &mask;
    Tensor::einsum("bkij,bjkd->bikd", &[alpha, v.shallow_clone()], None::<i64>).reshape([
        b,
        n,
        heads * dv,
    ])
}

fn softplus_inv(c: f64) -> f64 {
    if c > 20.0 {
        c
    } else {
        c.exp_m1().ln()
    }
}

/// The COP byte budget for a baseline's messages: a linear map to the `M = B * 8 / bits`
/// message elements of the COP config (`cop.message_bytes`, `cop.message_bits`), then the COP
/// quantizer ([`fake_quantize_ste`]: forward exactly the runtime codec's
/// `dequantize(quantize(x))`, straight-through gradient) with learned clips
/// `c_k = softplus(raw_k)` (start `cop.clip_init`, learned iff `cop.learn_clip`). Parameters:
/// `msg` (the linear map) and `msg_clip_raw` under the given path.
#[derive(Debug)]
pub struct Budget {
    lin: Option<nn::Linear>,
    clip_raw: Tensor,
    bits: MsgBits,
    learn_clip: bool,
    m: i64,
}

impl Budget {
    /// Message elements `M` of the COP config.
    pub fn elems(cop: &CopConfig) -> i64 {
        cop.message_bytes as i64 * 8 / msg_bits(cop).bits() as i64
    }

    /// A budget from `in_dim` features under `p`.
    pub fn new(p: &nn::Path, in_dim: i64, cop: &CopConfig) -> Self {
        let m = Self::elems(cop);
        let mut b = Self::quantizer(p, cop);
        b.lin = Some(linear(p / "msg", in_dim, m));
        b
    }

    /// Only the quantizer (clips `msg_clip_raw`), for methods whose own network already
    /// produces the `M` message elements ([`Budget::send`] is then [`Budget::quantize`]).
    pub fn quantizer(p: &nn::Path, cop: &CopConfig) -> Self {
        let m = Self::elems(cop);
        Budget {
            lin: None,
            clip_raw: p.var(
                "msg_clip_raw",
                &[m],
                nn::Init::Const(softplus_inv(cop.clip_init)),
            ),
            bits: msg_bits(cop),
            learn_clip: cop.learn_clip,
            m,
        }
    }

    /// Message elements `M`.
    pub fn m(&self) -> i64 {
        self.m
    }

    /// Bits per element.
    pub fn bits(&self) -> MsgBits {
        self.bits
    }

    /// The clips `c_k` `[M]`.
    pub fn clip(&self) -> Tensor {
        let c = self.clip_raw.softplus();
        if self.learn_clip {
            c
        } else {
            c.detach()
        }
    }

    /// Quantizes an already `M`-wide message `[..., M]` (values on the codec's grid).
    pub fn quantize(&self, x: &Tensor) -> Tensor {
        fake_quantize_ste(x, &self.clip(), self.bits)
    }

    /// The message of features `x` `[..., in_dim]`: `fq(W x + b)` `[..., M]` (`fq(x)` for a
    /// [`Budget::quantizer`]).
    pub fn send(&self, x: &Tensor) -> Tensor {
        match &self.lin {
            Some(l) => self.quantize(&l.forward(x)),
            None => self.quantize(x),
        }
    }
}

/// The QMIX-Att agent network (see the module docs). Parameter names: `fc1`, `gru`, `att_q`,
/// `att_k`, `att_v` (`.weight`, no bias), `mlp1`, `mlp2`, `mlp3`, and with a budget `msg`,
/// `msg_clip_raw`.
#[derive(Debug)]
pub struct QmixAttAgent {
    fc1: nn::Linear,
    gru: GruCell,
    att_q: Tensor,
    att_k: Tensor,
    att_v: Tensor,
    mlp1: nn::Linear,
    mlp2: nn::Linear,
    mlp3: nn::Linear,
    budget: Option<Budget>,
    n_agents: i64,
    hidden: i64,
    heads: i64,
    head_dim: i64,
    comm_range: f64,
}

/// A bias-free projection `[out, in]` with PyTorch's `nn.Linear` weight init.
pub fn bias_free(p: &nn::Path, name: &str, fan_in: i64, fan_out: i64) -> Tensor {
    let k = 1.0 / (fan_in as f64).sqrt();
    (p / name).var(
        "weight",
        &[fan_out, fan_in],
        nn::Init::Uniform { lo: -k, up: k },
    )
}

impl QmixAttAgent {
    /// Creates the parameters under `p` (`[qmix_att]` of the config; the radio range and the
    /// byte budget are the COP config's).
    pub fn new(p: &nn::Path, dims: &EnvDims, cfg: &TrainConfig) -> Result<Self, MethodError> {
        let c = &cfg.qmix_att;
        if c.heads <= 0 || c.embed <= 0 || c.embed % c.heads != 0 {
            return Err(MethodError::Setup(
                "qmix_att.embed must be a positive multiple of qmix_att.heads".into(),
            ));
        }
        let x = agent_input_dim(dims);
        let h = cfg.agent.hidden;
        let budget = c.budget.then(|| Budget::new(p, x, &cfg.cop));
        let src = budget.as_ref().map_or(x, Budget::m);
        Ok(QmixAttAgent {
            fc1: linear(p / "fc1", x, h),
            gru: GruCell::new(&(p / "gru"), h, h),
            att_q: bias_free(p, "att_q", x, c.embed),
            att_k: bias_free(p, "att_k", src, c.embed),
            att_v: bias_free(p, "att_v", src, c.embed),
            mlp1: linear(p / "mlp1", h + c.embed, c.mlp_hidden1),
            mlp2: linear(p / "mlp2", c.mlp_hidden1, c.mlp_hidden2),
            mlp3: linear(p / "mlp3", c.mlp_hidden2, dims.n_actions as i64),
            budget,
            n_agents: dims.n_agents as i64,
            hidden: h,
            heads: c.heads,
            head_dim: c.embed / c.heads,
            comm_range: cfg.cop.comm_range as f64,
        })
    }

    /// The byte budget, if messages are quantized.
    pub fn budget(&self) -> Option<&Budget> {
        self.budget.as_ref()
    }
}

impl Method for QmixAttAgent {
    fn name(&self) -> &'static str {
        "qmix-att"
    }

    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        let b = ego_s0.size()[0];
        vec![Tensor::zeros(
            [b, self.n_agents, self.hidden],
            (Kind::Float, ego_s0.device()),
        )]
    }

    /// `aux[0]`: what each agent makes available to the others `[B, N, .]` (its raw input, or
    /// its quantized message with a budget).
    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let x = agent_inputs(inp, self.n_agents);
        let (b, n) = (x.size()[0], self.n_agents);
        let e = self.fc1.forward(&x).relu();
        let h = self
            .gru
            .forward(
                &e.reshape([b * n, self.hidden]),
                &carry[0].reshape([b * n, self.hidden]),
            )
            .reshape([b, n, self.hidden]);
        let src = match &self.budget {
            Some(bg) => bg.send(&x),
            None => x.shallow_clone(),
        };
        let (k, dh) = (self.heads, self.head_dim);
        let q = x.matmul(&self.att_q.tr()).reshape([b, n, k, dh]);
        let keys = src.matmul(&self.att_k.tr()).reshape([b, n, k, dh]);
        let vals = src.matmul(&self.att_v.tr()).reshape([b, n, k, dh]);
        let link = radio_links(&inp.pos, &inp.alive, self.comm_range, true);
        let att = masked_attention(&q, &keys, &vals, &link, (dh as f64).sqrt());
        let y = self
            .mlp1
            .forward(&Tensor::cat(&[&h, &att], 2))
            .relu()
            .apply(&self.mlp2)
            .relu();
        let qv = self.mlp3.forward(&y);
        MethodStep {
            q: qv,
            carry: vec![h],
            aux: vec![src],
        }
    }
}
