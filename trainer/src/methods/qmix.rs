//! Plain QMIX's agent: `[obs, agent id one-hot, last action one-hot] -> fc(H) relu ->
//! GRUCell(H) -> fc(A)`, parameters shared by all agents, no communication.

use super::{linear, GruCell, Method, MethodStep, StepInputs};
use crate::config::AgentConfig;
use crate::env::EnvDims;
use tch::{nn, nn::Module, Kind, Tensor};

/// The recurrent agent network of PyMARL's `rnn` agent.
#[derive(Debug)]
pub struct RnnAgent {
    fc1: nn::Linear,
    gru: GruCell,
    fc2: nn::Linear,
    n_agents: i64,
    hidden: i64,
    agent_id: bool,
    last_action: bool,
}

impl RnnAgent {
    /// Input width for these dims and settings.
    pub fn input_dim(dims: &EnvDims, cfg: &AgentConfig) -> i64 {
        let mut d = dims.obs_dim as i64;
        if cfg.agent_id {
            d += dims.n_agents as i64;
        }
        if cfg.last_action {
            d += dims.n_actions as i64;
        }
        d
    }

    /// Creates the parameters under `p`.
    pub fn new(p: &nn::Path, dims: &EnvDims, cfg: &AgentConfig) -> Self {
        let h = cfg.hidden;
        RnnAgent {
            fc1: linear(p / "fc1", Self::input_dim(dims, cfg), h),
            gru: GruCell::new(&(p / "gru"), h, h),
            fc2: linear(p / "fc2", h, dims.n_actions as i64),
            n_agents: dims.n_agents as i64,
            hidden: h,
            agent_id: cfg.agent_id,
            last_action: cfg.last_action,
        }
    }

    /// The agent input `[B, N, input_dim]`.
    pub fn inputs(&self, inp: &StepInputs) -> Tensor {
        let b = inp.obs.size()[0];
        let mut parts = vec![inp.obs.shallow_clone()];
        if self.agent_id {
            let eye = Tensor::eye(self.n_agents, (Kind::Float, inp.obs.device()));
            parts.push(
                eye.unsqueeze(0)
                    .expand([b, self.n_agents, self.n_agents], true),
            );
        }
        if self.last_action {
            parts.push(inp.last_action.shallow_clone());
        }
        Tensor::cat(&parts, 2)
    }
}

impl Method for RnnAgent {
    fn name(&self) -> &'static str {
        "qmix"
    }

    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        let b = ego_s0.size()[0];
        vec![Tensor::zeros(
            [b, self.n_agents, self.hidden],
            (Kind::Float, ego_s0.device()),
        )]
    }

    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let x = self.inputs(inp);
        let b = x.size()[0];
        let rows = b * self.n_agents;
        let e = self.fc1.forward(&x.reshape([rows, -1])).relu();
        let h = self.gru.forward(&e, &carry[0].reshape([rows, self.hidden]));
        let q = self.fc2.forward(&h).reshape([b, self.n_agents, -1]);
        MethodStep {
            q,
            carry: vec![h.reshape([b, self.n_agents, self.hidden])],
            aux: Vec::new(),
        }
    }
}
