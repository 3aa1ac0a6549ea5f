//! NDQ (baseline): nearly decomposable Q functions with stochastic messages regularised to be
//! expressive and compact.
//!
//! Per agent `i` at step `t` (parameters shared):
//! - `x_i = [obs_i, onehot(id_i), onehot(a_{t-1})]`;
//! - message encoder `mu_i = fc(64 -> 3N)(relu fc(64 -> 64)(relu fc(in -> 64)(x_i)))`: `N` parts
//!   of `msg_dim` (3) elements, part `r` addressed to receiver `r`; the message is sampled
//!   `m_i = mu_i + eps`, `eps ~ N(0, 1)` (sigma fixed at 1, reparameterised; `ndq.sample =
//!   false` sends `mu`). The noise comes from torch's generator, which the trainer seeds from
//!   the run seed (as COP's message dropout does), so runs are reproducible from their start;
//!   a resumed run is not bit-identical to an uninterrupted one;
//! - receiver `r` concatenates the parts addressed to it by every sender `j` linked to it at step
//!   `t` (alive, in radio range, itself included; see [`radio_links`]), zeros for the others:
//!   `m_in_r` (`3N`);
//! - agent: `h_t = GRUCell(relu(W_1 x_r + b), h_{t-1})`, `q = W_2 [h_t, m_in_r] + b`.
//!
//! Losses (added to TD): `comm_weight * (expr_weight * L_expr + kl_weight * L_kl)`, defaults 0.1,
//! 1, 1e-4:
//! - expressiveness `L_expr`: cross-entropy of the greedy action (over available actions) of the
//!   agent's own detached Q values, predicted by an inference MLP `[h_t (detached), m_in] -> 64
//!   relu -> A`. The learner's aux-loss hook sees the online network only, so "target-greedy"
//!   is the detached online Q's greedy action (documented deviation);
//! - compactness `L_kl = KL(N(mu, 1) || N(0, 1)) = 0.5 sum_k mu_k^2` per sender.
//!
//! Both are averaged over alive agents of real steps.
//!
//! With `ndq.budget`, the 3N addressed parts (33 floats on 1o_10b_vs_1r) cannot fit the COP byte
//! budget, so the encoder's last layer emits one broadcast message of the budget's `M` elements,
//! quantized with the COP quantizer ([`Budget`]) after sampling; every receiver concatenates the
//! `M` elements of each linked sender (`N * M` inputs).

use super::cop::step_mask;
use super::qmix_att::{agent_input_dim, agent_inputs, radio_links, Budget};
use super::{linear, GruCell, Method, MethodError, MethodStep, StepInputs};
use crate::config::TrainConfig;
use crate::env::EnvDims;
use crate::replay::EpisodeBatch;
use tch::{nn, nn::Module, Kind, Tensor};

/// The NDQ agent network. Parameter names: `fc1`, `gru`, `fc2`, `enc1`, `enc2`, `enc3`, `inf1`,
/// `inf2`, with a budget `msg_clip_raw`.
#[derive(Debug)]
pub struct NdqAgent {
    fc1: nn::Linear,
    gru: GruCell,
    fc2: nn::Linear,
    enc1: nn::Linear,
    enc2: nn::Linear,
    enc3: nn::Linear,
    inf1: nn::Linear,
    inf2: nn::Linear,
    budget: Option<Budget>,
    n_agents: i64,
    hidden: i64,
    msg_dim: i64,
    sample: bool,
    comm_range: f64,
    w_comm: f64,
    w_expr: f64,
    w_kl: f64,
}

impl NdqAgent {
    /// Creates the parameters under `p` (`[ndq]`; range and budget from `[cop]`).
    pub fn new(p: &nn::Path, dims: &EnvDims, cfg: &TrainConfig) -> Result<Self, MethodError> {
        let c = &cfg.ndq;
        if c.msg_dim <= 0 || c.enc_hidden <= 0 {
            return Err(MethodError::Setup("ndq widths must be > 0".into()));
        }
        let n = dims.n_agents as i64;
        let x = agent_input_dim(dims);
        let h = cfg.agent.hidden;
        let a = dims.n_actions as i64;
        let budget = c.budget.then(|| Budget::quantizer(p, &cfg.cop));
        // Elements one sender emits, and the width of a receiver's inbox.
        let (out, msg_dim) = match &budget {
            Some(b) => (b.m(), b.m()),
            None => (c.msg_dim * n, c.msg_dim),
        };
        let inbox = msg_dim * n;
        Ok(NdqAgent {
            fc1: linear(p / "fc1", x, h),
            gru: GruCell::new(&(p / "gru"), h, h),
            fc2: linear(p / "fc2", h + inbox, a),
            enc1: linear(p / "enc1", x, c.enc_hidden),
            enc2: linear(p / "enc2", c.enc_hidden, c.enc_hidden),
            enc3: linear(p / "enc3", c.enc_hidden, out),
            inf1: linear(p / "inf1", h + inbox, c.enc_hidden),
            inf2: linear(p / "inf2", c.enc_hidden, a),
            budget,
            n_agents: n,
            hidden: h,
            msg_dim,
            sample: c.sample,
            comm_range: cfg.cop.comm_range as f64,
            w_comm: c.comm_weight,
            w_expr: c.expr_weight,
            w_kl: c.kl_weight,
        })
    }

    /// The budget, if messages are quantized.
    pub fn budget(&self) -> Option<&Budget> {
        self.budget.as_ref()
    }

    /// Elements one agent sends per step (`3N`, or `M` with a budget).
    pub fn message_dim(&self) -> i64 {
        match &self.budget {
            Some(b) => b.m(),
            None => self.msg_dim * self.n_agents,
        }
    }
}

impl Method for NdqAgent {
    fn name(&self) -> &'static str {
        "ndq"
    }

    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        let b = ego_s0.size()[0];
        vec![Tensor::zeros(
            [b, self.n_agents, self.hidden],
            (Kind::Float, ego_s0.device()),
        )]
    }

    /// `aux`: `[sent messages [B, N, message_dim], inference logits [B, N, A], greedy action
    /// [B, N] (int64), mu [B, N, message_dim]]`.
    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let x = agent_inputs(inp, self.n_agents);
        let (b, n) = (x.size()[0], self.n_agents);
        let mu = self
            .enc3
            .forward(&self.enc2.forward(&self.enc1.forward(&x).relu()).relu());
        let sampled = if self.sample {
            &mu + mu.randn_like()
        } else {
            mu.shallow_clone()
        };
        let sent = match &self.budget {
            Some(bg) => bg.quantize(&sampled),
            None => sampled,
        };
        let link = radio_links(&inp.pos, &inp.alive, self.comm_range, true); // [B, recv, send]
        let parts = match &self.budget {
            // Broadcast: every receiver gets the sender's whole message.
            Some(_) => sent.unsqueeze(1).expand([b, n, n, self.msg_dim], true),
            // Addressed: sender j's part r goes to receiver r.
            None => sent.reshape([b, n, n, self.msg_dim]).permute([0, 2, 1, 3]),
        };
        let inbox = (parts * link.unsqueeze(3)).reshape([b, n, n * self.msg_dim]);
        let e = self.fc1.forward(&x).relu().reshape([b * n, self.hidden]);
        let h = self
            .gru
            .forward(&e, &carry[0].reshape([b * n, self.hidden]))
            .reshape([b, n, self.hidden]);
        let q = self.fc2.forward(&Tensor::cat(&[&h, &inbox], 2));
        let logits = self.inf2.forward(
            &self
                .inf1
                .forward(&Tensor::cat(&[h.detach(), inbox], 2))
                .relu(),
        );
        let greedy = q
            .detach()
            .masked_fill(&inp.avail.logical_not(), -1e9)
            .argmax(2, false);
        MethodStep {
            q,
            carry: vec![h],
            aux: vec![sent, logits, greedy, mu],
        }
    }

    fn aux_losses(&self, aux: &[Vec<Tensor>], batch: &EpisodeBatch) -> Vec<(&'static str, Tensor)> {
        let stack = |k: usize| {
            Tensor::stack(
                &aux.iter().map(|a| a[k].shallow_clone()).collect::<Vec<_>>(),
                1,
            )
        };
        let (logits, greedy, mu) = (stack(1), stack(2), stack(3)); // [B, T+1, N, .]
        let mask = step_mask(batch); // [B, T+1, N]
        let count = mask.sum(Kind::Float).clamp_min(1.0);
        let nll = -logits
            .log_softmax(-1, Kind::Float)
            .gather(3, &greedy.unsqueeze(3), false)
            .squeeze_dim(3);
        let expr = (nll * &mask).sum(Kind::Float) / &count;
        let kl = (mu.square().sum_dim_intlist(-1, false, Kind::Float) * 0.5 * &mask)
            .sum(Kind::Float)
            / &count;
        vec![
            ("ndq_expr", expr * (self.w_comm * self.w_expr)),
            ("ndq_kl", kl * (self.w_comm * self.w_kl)),
        ]
    }
}
