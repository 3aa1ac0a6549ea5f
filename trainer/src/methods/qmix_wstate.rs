//! QMIX_wState (baseline): PyMARL's recurrent agent whose input also carries a state vector,
//! `[obs, onehot(id), onehot(a_{t-1}), state] -> fc(H) relu -> GRUCell(H) -> fc(A)`.
//!
//! Which state (`qmix_wstate.state`, or the method names `qmix-wstate-s0` / `qmix-wstate-st`,
//! which fix it and so name it in `run.json`):
//! - [`WStateKind::S0`]: the agent's egocentric initial state `s0_i` (the same knowledge COP's
//!   `h_0 = tanh(W s0 + b)` gets), held in the carry and repeated at every step. Decentralized:
//!   nothing but what the agent knows at t = 0.
//! - [`WStateKind::St`]: the current global state `s_t` (an oracle: training-time information
//!   that no deployed agent has).

use super::qmix_att::{agent_input_dim, agent_inputs};
use super::{linear, GruCell, Method, MethodStep, StepInputs};
use crate::config::{TrainConfig, WStateKind};
use crate::env::EnvDims;
use tch::{nn, nn::Module, Kind, Tensor};

/// The QMIX_wState agent network. Parameter names: `fc1`, `gru`, `fc2`.
#[derive(Debug)]
pub struct QmixWStateAgent {
    fc1: nn::Linear,
    gru: GruCell,
    fc2: nn::Linear,
    kind: WStateKind,
    n_agents: i64,
    hidden: i64,
}

impl QmixWStateAgent {
    /// Creates the parameters under `p` for the state `kind`.
    pub fn new(p: &nn::Path, dims: &EnvDims, cfg: &TrainConfig, kind: WStateKind) -> Self {
        let extra = match kind {
            WStateKind::S0 => dims.ego_dim,
            WStateKind::St => dims.state_dim,
        } as i64;
        let h = cfg.agent.hidden;
        QmixWStateAgent {
            fc1: linear(p / "fc1", agent_input_dim(dims) + extra, h),
            gru: GruCell::new(&(p / "gru"), h, h),
            fc2: linear(p / "fc2", h, dims.n_actions as i64),
            kind,
            n_agents: dims.n_agents as i64,
            hidden: h,
        }
    }

    /// Which state the agent sees.
    pub fn kind(&self) -> WStateKind {
        self.kind
    }
}

impl Method for QmixWStateAgent {
    fn name(&self) -> &'static str {
        match self.kind {
            WStateKind::S0 => "qmix-wstate-s0",
            WStateKind::St => "qmix-wstate-st",
        }
    }

    /// `[h_0 = 0, s0]` (the egocentric initial state stays in the carry).
    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        let b = ego_s0.size()[0];
        vec![
            Tensor::zeros(
                [b, self.n_agents, self.hidden],
                (Kind::Float, ego_s0.device()),
            ),
            ego_s0.shallow_clone(),
        ]
    }

    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let (b, n) = (inp.obs.size()[0], self.n_agents);
        let extra = match self.kind {
            WStateKind::S0 => carry[1].shallow_clone(),
            WStateKind::St => inp.state.unsqueeze(1).expand([b, n, -1], true),
        };
        let x = Tensor::cat(&[agent_inputs(inp, n), extra], 2);
        let e = self.fc1.forward(&x).relu().reshape([b * n, self.hidden]);
        let h = self
            .gru
            .forward(&e, &carry[0].reshape([b * n, self.hidden]))
            .reshape([b, n, self.hidden]);
        let q = self.fc2.forward(&h);
        MethodStep {
            q,
            carry: vec![h, carry[1].shallow_clone()],
            aux: Vec::new(),
        }
    }
}
