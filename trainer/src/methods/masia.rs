//! MASIA (baseline): multi-agent state inference by aggregating teammates' raw inputs into a
//! compact per-agent state representation, trained by state reconstruction, self-predictive
//! (latent dynamics) and reward-prediction losses.
//!
//! Per agent `i` at step `t` (parameters shared):
//! - `x_i = [obs_i, onehot(id_i), onehot(a_{t-1})]`;
//! - encoder: single-head attention `q_i = W_q x_i` (`qk_dim` 16), `k_j = W_k src_j` (16),
//!   `v_j = W_v src_j` (`v_dim` 32), bias-free, `softmax_j(q_i . k_j / sqrt(16))` over the
//!   senders linked to `i` at step `t` (alive, in radio range, itself included; see
//!   [`radio_links`]), `src_j = x_j` or, with `masia.budget`, the quantized message `fq(W_m x_j +
//!   b)` of the COP byte budget ([`Budget`]); then `g_t = GRUCell(att_i, g_{t-1})` (`hidden` 32)
//!   and `z_i = W_z g_t + b` (`z_dim` 8);
//! - policy: `h_t = GRUCell(relu(W_1 x_i + b), h_{t-1})` (`agent.hidden`), gate
//!   `sigmoid(W_g x_i + b)` (8) on `z_i`, `q = W_2 [h_t, gate * z_i] + b`. TD gradients reach the
//!   encoder through `z`.
//!
//! Auxiliary losses (each weight 1 by default: `w_state`, `w_spr`, `w_reward`):
//! - state reconstruction: `dec(z_i)` (`8 -> 64 relu -> state`) vs the global state, MSE per
//!   element over alive agents of real steps;
//! - self-predictive: the joint representation `Z_t = [z_1 .. z_N]` (8N) is projected
//!   `y_t = proj(Z_t)` (`8N -> 64 relu -> 32`); a residual transition model on the joint action
//!   `y^_{t+1} = y^_t + trans([y^_t, onehot(a_t)])` (`32 + N A -> 64 relu -> 32`) is rolled 2
//!   steps from `y^_t = y_t`; a prediction head `pred` (`32 -> 64 relu -> 32`) maps each `y^_{t+k}`
//!   onto the momentum target `ybar_{t+k} = proj_ema(Z_ema_{t+k})`, loss `2 - 2 cos` averaged
//!   over the real `(t, k)`, `k = 1, 2`. The momentum target is an exponential moving average
//!   (`momentum` 0.99, updated once per loss evaluation, i.e. per training step) of the encoder's
//!   attention, GRU and `z` head and of the projection, re-run over the batch without gradients;
//! - reward prediction: `rew([y_t, onehot(a_t)])` (`32 + N A -> 64 relu -> 1`) vs the team reward,
//!   MSE over real transitions.
//!
//! Simplifications (also in `docs/BASELINES.md`): with a budget the momentum encoder reads the
//! online messages (detached) rather than a momentum copy of the message map; the EMA is
//! advanced inside the loss hook, so [`crate::learner::Learner::eval_loss`] advances it too.

use super::cop::{masked_mse, step_mask};
use super::qmix_att::{agent_input_dim, agent_inputs, radio_links, Budget};
use super::{linear, GruCell, Method, MethodError, MethodStep, StepInputs};
use crate::config::TrainConfig;
use crate::env::EnvDims;
use crate::replay::EpisodeBatch;
use tch::{nn, nn::Module, Kind, Tensor};

fn uniform(p: &nn::Path, name: &str, dims: &[i64], fan_in: i64) -> Tensor {
    let k = 1.0 / (fan_in as f64).sqrt();
    p.var(name, dims, nn::Init::Uniform { lo: -k, up: k })
}

/// A two-layer MLP `W_2 relu(W_1 x + b_1) + b_2` with explicit tensors (so a momentum copy can
/// track it). Parameter names `w1`, `b1`, `w2`, `b2`.
#[derive(Debug)]
struct Mlp2 {
    w1: Tensor,
    b1: Tensor,
    w2: Tensor,
    b2: Tensor,
}

impl Mlp2 {
    fn new(p: &nn::Path, input: i64, hidden: i64, out: i64) -> Self {
        Mlp2 {
            w1: uniform(p, "w1", &[hidden, input], input),
            b1: uniform(p, "b1", &[hidden], input),
            w2: uniform(p, "w2", &[out, hidden], hidden),
            b2: uniform(p, "b2", &[out], hidden),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.w1, Some(&self.b1))
            .relu()
            .linear(&self.w2, Some(&self.b2))
    }

    fn params(&self) -> Vec<&Tensor> {
        vec![&self.w1, &self.b1, &self.w2, &self.b2]
    }
}

/// The state encoder: attention over linked senders, `GRUCell`, `z` head.
#[derive(Debug)]
struct Encoder {
    q: Tensor,
    k: Tensor,
    v: Tensor,
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
    wz: Tensor,
    bz: Tensor,
    qk: i64,
}

impl Encoder {
    fn new(p: &nn::Path, x: i64, src: i64, c: &crate::config::MasiaConfig) -> Self {
        let g = c.hidden;
        Encoder {
            q: uniform(&(p / "att_q"), "weight", &[c.qk_dim, x], x),
            k: uniform(&(p / "att_k"), "weight", &[c.qk_dim, src], src),
            v: uniform(&(p / "att_v"), "weight", &[c.v_dim, src], src),
            w_ih: uniform(&(p / "gru"), "w_ih", &[3 * g, c.v_dim], g),
            w_hh: uniform(&(p / "gru"), "w_hh", &[3 * g, g], g),
            b_ih: uniform(&(p / "gru"), "b_ih", &[3 * g], g),
            b_hh: uniform(&(p / "gru"), "b_hh", &[3 * g], g),
            wz: uniform(&(p / "z"), "weight", &[c.z_dim, g], g),
            bz: uniform(&(p / "z"), "bias", &[c.z_dim], g),
            qk: c.qk_dim,
        }
    }

    fn params(&self) -> Vec<&Tensor> {
        vec![
            &self.q, &self.k, &self.v, &self.w_ih, &self.w_hh, &self.b_ih, &self.b_hh, &self.wz,
            &self.bz,
        ]
    }

    /// `(g_t, z_t)` from inputs `[B, N, X]`, sources `[B, N, Src]`, links and `g_{t-1}`.
    fn forward(
        &self,
        x: &Tensor,
        src: &Tensor,
        link: &Tensor,
        g_prev: &Tensor,
    ) -> (Tensor, Tensor) {
        let (b, n) = (x.size()[0], x.size()[1]);
        let q = x.matmul(&self.q.tr());
        let k = src.matmul(&self.k.tr());
        let v = src.matmul(&self.v.tr());
        let scores = q.matmul(&k.transpose(1, 2)) / (self.qk as f64).sqrt(); // [B, recv, send]
        let alpha = scores
            .masked_fill(&link.le(0.5), -1e9)
            .softmax(-1, Kind::Float)
            * link;
        let att = alpha.matmul(&v); // [B, N, v_dim]
        let gh = g_prev.size()[2];
        let g = att
            .reshape([b * n, -1])
            .gru_cell(
                &g_prev.reshape([b * n, gh]),
                &self.w_ih,
                &self.w_hh,
                Some(&self.b_ih),
                Some(&self.b_hh),
            )
            .reshape([b, n, gh]);
        let z = g.linear(&self.wz, Some(&self.bz));
        (g, z)
    }
}

/// Non-trainable momentum copies of `src` tensors, initialised to their values.
fn momentum_copy(p: &nn::Path, names: &[&str], src: &[&Tensor]) -> Vec<Tensor> {
    names
        .iter()
        .zip(src)
        .map(|(n, t)| {
            let mut v = p.zeros_no_train(n, &t.size());
            tch::no_grad(|| v.copy_(t));
            v
        })
        .collect()
}

const ENC_NAMES: [&str; 9] = [
    "att_q", "att_k", "att_v", "gru_w_ih", "gru_w_hh", "gru_b_ih", "gru_b_hh", "z_w", "z_b",
];
const MLP_NAMES: [&str; 4] = ["proj_w1", "proj_b1", "proj_w2", "proj_b2"];

/// The MASIA agent network (see the module docs). Parameter names: policy `fc1`, `gru`, `fc2`,
/// `gate`; encoder `enc/{att_q,att_k,att_v,gru,z}`; heads `dec`, `proj`, `pred`, `trans`, `rew`
/// (`w1`, `b1`, `w2`, `b2`); momentum copies `ema/*` (not trained); with a budget `msg`,
/// `msg_clip_raw`.
#[derive(Debug)]
pub struct MasiaAgent {
    fc1: nn::Linear,
    gru: GruCell,
    fc2: nn::Linear,
    gate: nn::Linear,
    enc: Encoder,
    dec: Mlp2,
    proj: Mlp2,
    pred: Mlp2,
    trans: Mlp2,
    rew: Mlp2,
    ema_enc: Encoder,
    ema_proj: Mlp2,
    budget: Option<Budget>,
    n_agents: i64,
    n_actions: i64,
    hidden: i64,
    enc_hidden: i64,
    comm_range: f64,
    momentum: f64,
    w_state: f64,
    w_spr: f64,
    w_reward: f64,
}

impl MasiaAgent {
    /// Creates the parameters under `p` (`[masia]`; range and budget from `[cop]`).
    pub fn new(p: &nn::Path, dims: &EnvDims, cfg: &TrainConfig) -> Result<Self, MethodError> {
        let c = &cfg.masia;
        if [
            c.qk_dim,
            c.v_dim,
            c.hidden,
            c.z_dim,
            c.proj_dim,
            c.mlp_hidden,
        ]
        .iter()
        .any(|&w| w <= 0)
            || !(0.0..=1.0).contains(&c.momentum)
        {
            return Err(MethodError::Setup(
                "masia widths must be > 0 and masia.momentum in [0, 1]".into(),
            ));
        }
        let (n, a) = (dims.n_agents as i64, dims.n_actions as i64);
        let x = agent_input_dim(dims);
        let h = cfg.agent.hidden;
        let budget = c.budget.then(|| Budget::new(p, x, &cfg.cop));
        let src = budget.as_ref().map_or(x, Budget::m);
        let enc = Encoder::new(&(p / "enc"), x, src, c);
        let proj = Mlp2::new(&(p / "proj"), c.z_dim * n, c.mlp_hidden, c.proj_dim);
        let ema = p / "ema";
        let mut e = momentum_copy(&ema, &ENC_NAMES, &enc.params()).into_iter();
        let mut nx = || e.next().expect("nine encoder tensors");
        let ema_enc = Encoder {
            q: nx(),
            k: nx(),
            v: nx(),
            w_ih: nx(),
            w_hh: nx(),
            b_ih: nx(),
            b_hh: nx(),
            wz: nx(),
            bz: nx(),
            qk: c.qk_dim,
        };
        let mut m = momentum_copy(&ema, &MLP_NAMES, &proj.params()).into_iter();
        let mut mx = || m.next().expect("four projection tensors");
        let ema_proj = Mlp2 {
            w1: mx(),
            b1: mx(),
            w2: mx(),
            b2: mx(),
        };
        let hid = c.mlp_hidden;
        Ok(MasiaAgent {
            fc1: linear(p / "fc1", x, h),
            gru: GruCell::new(&(p / "gru"), h, h),
            fc2: linear(p / "fc2", h + c.z_dim, a),
            gate: linear(p / "gate", x, c.z_dim),
            enc,
            dec: Mlp2::new(&(p / "dec"), c.z_dim, hid, dims.state_dim as i64),
            proj,
            pred: Mlp2::new(&(p / "pred"), c.proj_dim, hid, c.proj_dim),
            trans: Mlp2::new(&(p / "trans"), c.proj_dim + n * a, hid, c.proj_dim),
            rew: Mlp2::new(&(p / "rew"), c.proj_dim + n * a, hid, 1),
            ema_enc,
            ema_proj,
            budget,
            n_agents: n,
            n_actions: a,
            hidden: h,
            enc_hidden: c.hidden,
            comm_range: cfg.cop.comm_range as f64,
            momentum: c.momentum,
            w_state: c.w_state,
            w_spr: c.w_spr,
            w_reward: c.w_reward,
        })
    }

    /// The budget, if messages are quantized.
    pub fn budget(&self) -> Option<&Budget> {
        self.budget.as_ref()
    }

    /// Advances the momentum copies: `ema = m * ema + (1 - m) * online`.
    fn update_momentum(&self) {
        let m = self.momentum;
        let online = self.enc.params().into_iter().chain(self.proj.params());
        let target = self
            .ema_enc
            .params()
            .into_iter()
            .chain(self.ema_proj.params());
        tch::no_grad(|| {
            for (o, t) in online.zip(target) {
                let mut t = t.shallow_clone();
                let _ = t.g_mul_scalar_(m);
                let _ = t.g_add_(&(o * (1.0 - m)));
            }
        });
    }

    /// `2 - 2 cos(pred(y^), ybar)` summed over rows where `mask` is 1, and the row count.
    fn spr_term(&self, y_hat: &Tensor, y_bar: &Tensor, mask: &Tensor) -> (Tensor, Tensor) {
        let p = self.pred.forward(y_hat);
        let pn = &p / p.norm_scalaropt_dim(2.0, [-1], true).clamp_min(1e-6);
        let tn = y_bar / y_bar.norm_scalaropt_dim(2.0, [-1], true).clamp_min(1e-6);
        let cos = (pn * tn).sum_dim_intlist(-1, false, Kind::Float);
        let l: Tensor = (2.0 - cos * 2.0) * mask;
        (l.sum(Kind::Float), mask.sum(Kind::Float))
    }
}

impl Method for MasiaAgent {
    fn name(&self) -> &'static str {
        "masia"
    }

    /// `[h_0 = 0 (policy), g_0 = 0 (encoder)]`.
    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        let b = ego_s0.size()[0];
        let dev = ego_s0.device();
        vec![
            Tensor::zeros([b, self.n_agents, self.hidden], (Kind::Float, dev)),
            Tensor::zeros([b, self.n_agents, self.enc_hidden], (Kind::Float, dev)),
        ]
    }

    /// `aux`: `[what each agent makes available [B, N, .] (raw input or budgeted message), z
    /// [B, N, z_dim]]`.
    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let x = agent_inputs(inp, self.n_agents);
        let (b, n) = (x.size()[0], self.n_agents);
        let src = match &self.budget {
            Some(bg) => bg.send(&x),
            None => x.shallow_clone(),
        };
        let link = radio_links(&inp.pos, &inp.alive, self.comm_range, true);
        let (g, z) = self.enc.forward(&x, &src, &link, &carry[1]);
        let e = self.fc1.forward(&x).relu().reshape([b * n, self.hidden]);
        let h = self
            .gru
            .forward(&e, &carry[0].reshape([b * n, self.hidden]))
            .reshape([b, n, self.hidden]);
        let gated = self.gate.forward(&x).sigmoid() * &z;
        let q = self.fc2.forward(&Tensor::cat(&[&h, &gated], 2));
        MethodStep {
            q,
            carry: vec![h, g],
            aux: vec![src, z],
        }
    }

    /// The squared error of the state decoded from each alive agent's `z` against the global
    /// state (its mean, per element, is the `masia_state` MSE).
    fn step_metric(&self, out: &MethodStep, inp: &StepInputs) -> Option<(f64, f64)> {
        let s_hat = self.dec.forward(&out.aux[1]);
        let s = s_hat.size()[2] as f64;
        let se =
            ((s_hat - inp.state.unsqueeze(1))
                .square()
                .sum_dim_intlist(-1, false, Kind::Float)
                * &inp.alive)
                .sum(Kind::Float)
                .double_value(&[]);
        Some((se, inp.alive.sum(Kind::Float).double_value(&[]) * s))
    }

    fn aux_losses(&self, aux: &[Vec<Tensor>], batch: &EpisodeBatch) -> Vec<(&'static str, Tensor)> {
        let (b, t1) = (batch.b, batch.steps());
        let t = t1 - 1;
        let (n, a) = (self.n_agents, self.n_actions);
        let z = Tensor::stack(
            &aux.iter().map(|s| s[1].shallow_clone()).collect::<Vec<_>>(),
            1,
        ); // [B, T+1, N, z]
        let mask = step_mask(batch);
        // State reconstruction from each agent's z.
        let s_hat = self.dec.forward(&z);
        let s_true = batch.state.unsqueeze(2).expand_as(&s_hat);
        let state = masked_mse(&s_hat, &s_true, &mask);
        // Momentum target over the batch.
        self.update_momentum();
        let y_bar = tch::no_grad(|| {
            let mut g = Tensor::zeros([b, n, self.enc_hidden], (Kind::Float, z.device()));
            let mut zs = Vec::with_capacity(t1 as usize);
            for s in 0..t1 {
                let inp = StepInputs::from_batch(batch, s);
                let x = agent_inputs(&inp, n);
                let link = radio_links(&inp.pos, &inp.alive, self.comm_range, true);
                let (g2, zt) = self
                    .ema_enc
                    .forward(&x, &aux[s as usize][0].detach(), &link, &g);
                g = g2;
                zs.push(zt);
            }
            self.ema_proj
                .forward(&Tensor::stack(&zs, 1).reshape([b, t1, -1]))
        });
        let y = self.proj.forward(&z.reshape([b, t1, -1])); // [B, T+1, P]
        let act = batch
            .actions
            .one_hot(a)
            .to_kind(Kind::Float)
            .reshape([b, t, n * a]);
        let step = |y_prev: &Tensor, acts: &Tensor| {
            y_prev + self.trans.forward(&Tensor::cat(&[y_prev, acts], 2))
        };
        let y1 = step(&y.narrow(1, 0, t), &act); // predicts t+1, t = 0..T-1
        let (s1, c1) = self.spr_term(&y1, &y_bar.narrow(1, 1, t), &batch.filled);
        let y2 = step(&y1.narrow(1, 0, t - 1), &act.narrow(1, 1, t - 1)); // predicts t+2
        let (s2, c2) = self.spr_term(
            &y2,
            &y_bar.narrow(1, 2, t - 1),
            &batch.filled.narrow(1, 1, t - 1),
        );
        let spr = (s1 + s2) / (c1 + c2).clamp_min(1.0);
        // Reward prediction from the joint representation and the joint action.
        let r_hat = self
            .rew
            .forward(&Tensor::cat(&[y.narrow(1, 0, t), act], 2))
            .squeeze_dim(2);
        let reward = ((r_hat - &batch.reward).square() * &batch.filled).sum(Kind::Float)
            / batch.filled.sum(Kind::Float).clamp_min(1.0);
        vec![
            ("masia_state", state * self.w_state),
            ("masia_spr", spr * self.w_spr),
            ("masia_reward", reward * self.w_reward),
        ]
    }
}
