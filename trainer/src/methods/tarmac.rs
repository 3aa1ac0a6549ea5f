//! TarMAC (baseline): targeted multi-agent communication by signature/query attention, one
//! round per step, TD loss only.
//!
//! Per agent `i` at step `t` (parameters shared):
//! - `x_i = [obs_i, onehot(id_i), onehot(a_{t-1})]`, head input `u_i = [x_i, h_{t-1}]` with the
//!   previous hidden state detached (no gradient through the message into the last step);
//! - linear heads: value `v_i = W_v u_i + b` (`value_dim`, 10), signature `k_i = W_k u_i + b`
//!   (`key_dim`, 32), query `q_i = W_q u_i + b` (`key_dim`);
//! - `alpha_ij = softmax_j(q_i . k_j / sqrt(value_dim))` over the senders linked to `i` at step
//!   `t` (alive, in radio range, itself included; see [`radio_links`]), `c_i = sum_j alpha_ij v_j`;
//! - agent: `h_t = GRUCell(relu(W_1 [x_i, c_i] + b), h_{t-1})`, `q = W_2 h_t + b`.
//!
//! Messages are those of the same step `t` (computed from `x_t` and `h_{t-1}`, so on a radio
//! they would be sent and received within the step). With `tarmac.budget`, the signature and
//! value heads become one linear map to the `M` elements of the COP byte budget, quantized with
//! the COP quantizer ([`Budget`]); the first `M / 2` elements are the signature (the query
//! width follows), the rest the value.

use super::qmix_att::{agent_input_dim, agent_inputs, masked_attention, radio_links, Budget};
use super::{linear, GruCell, Method, MethodError, MethodStep, StepInputs};
use crate::config::TrainConfig;
use crate::env::EnvDims;
use tch::{nn, nn::Module, Kind, Tensor};

/// The sender's heads: separate float heads or one budgeted, quantized message.
#[derive(Debug)]
enum Heads {
    Float { key: nn::Linear, value: nn::Linear },
    Budget(Budget),
}

/// The TarMAC agent network. Parameter names: `fc1`, `gru`, `fc2`, `query`, and `key`,
/// `value` (float messages) or `msg`, `msg_clip_raw` (budgeted messages).
#[derive(Debug)]
pub struct TarmacAgent {
    fc1: nn::Linear,
    gru: GruCell,
    fc2: nn::Linear,
    query: nn::Linear,
    heads: Heads,
    key_dim: i64,
    value_dim: i64,
    n_agents: i64,
    hidden: i64,
    comm_range: f64,
}

impl TarmacAgent {
    /// Creates the parameters under `p` (`[tarmac]` of the config; range and budget from
    /// `[cop]`).
    pub fn new(p: &nn::Path, dims: &EnvDims, cfg: &TrainConfig) -> Result<Self, MethodError> {
        let c = &cfg.tarmac;
        let x = agent_input_dim(dims);
        let h = cfg.agent.hidden;
        let u = x + h;
        let (heads, key_dim, value_dim) = if c.budget {
            let m = Budget::elems(&cfg.cop);
            if m < 2 {
                return Err(MethodError::Setup(
                    "tarmac with a budget needs at least 2 message elements".into(),
                ));
            }
            (Heads::Budget(Budget::new(p, u, &cfg.cop)), m / 2, m - m / 2)
        } else {
            if c.key_dim <= 0 || c.value_dim <= 0 {
                return Err(MethodError::Setup("tarmac widths must be > 0".into()));
            }
            (
                Heads::Float {
                    key: linear(p / "key", u, c.key_dim),
                    value: linear(p / "value", u, c.value_dim),
                },
                c.key_dim,
                c.value_dim,
            )
        };
        Ok(TarmacAgent {
            fc1: linear(p / "fc1", x + value_dim, h),
            gru: GruCell::new(&(p / "gru"), h, h),
            fc2: linear(p / "fc2", h, dims.n_actions as i64),
            query: linear(p / "query", u, key_dim),
            heads,
            key_dim,
            value_dim,
            n_agents: dims.n_agents as i64,
            hidden: h,
            comm_range: cfg.cop.comm_range as f64,
        })
    }

    /// The budget, if messages are quantized.
    pub fn budget(&self) -> Option<&Budget> {
        match &self.heads {
            Heads::Budget(b) => Some(b),
            Heads::Float { .. } => None,
        }
    }

    /// Width of a message (signature + value).
    pub fn message_dim(&self) -> i64 {
        self.key_dim + self.value_dim
    }
}

impl Method for TarmacAgent {
    fn name(&self) -> &'static str {
        "tarmac"
    }

    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        let b = ego_s0.size()[0];
        vec![Tensor::zeros(
            [b, self.n_agents, self.hidden],
            (Kind::Float, ego_s0.device()),
        )]
    }

    /// `aux[0]`: the messages sent `[B, N, key_dim + value_dim]` (signature, then value).
    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let x = agent_inputs(inp, self.n_agents);
        let (b, n) = (x.size()[0], self.n_agents);
        let h_prev = &carry[0];
        let u = Tensor::cat(&[x.shallow_clone(), h_prev.detach()], 2);
        let msg = match &self.heads {
            Heads::Float { key, value } => Tensor::cat(&[key.forward(&u), value.forward(&u)], 2),
            Heads::Budget(bg) => bg.send(&u),
        };
        let keys = msg.narrow(2, 0, self.key_dim).unsqueeze(2);
        let vals = msg.narrow(2, self.key_dim, self.value_dim).unsqueeze(2);
        let q = self.query.forward(&u).unsqueeze(2);
        let link = radio_links(&inp.pos, &inp.alive, self.comm_range, true);
        let c = masked_attention(&q, &keys, &vals, &link, (self.value_dim as f64).sqrt());
        let e = self
            .fc1
            .forward(&Tensor::cat(&[x, c], 2))
            .relu()
            .reshape([b * n, self.hidden]);
        let h = self
            .gru
            .forward(&e, &h_prev.reshape([b * n, self.hidden]))
            .reshape([b, n, self.hidden]);
        MethodStep {
            q: self.fc2.forward(&h),
            carry: vec![h],
            aux: vec![msg],
        }
    }
}
