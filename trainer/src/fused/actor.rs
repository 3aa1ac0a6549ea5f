//! The fused networks as a rollout [`Actor`]: one forward step for all agents of `k` worlds,
//! with the recurrent state (GRU hidden state; for COP also last step's messages and links)
//! carried between steps.

use super::batch::Batch;
use super::cop::CopCarry;
use super::learner::{AgentNet, AgentTape, Nets};
use super::params::View;
use crate::runner::{Actor, StepData};

/// An [`Actor`] over fused parameters.
#[derive(Debug)]
pub struct FusedActor<'a> {
    nets: &'a Nets,
    params: &'a [f32],
    batch: Batch,
    tape: AgentTape,
    ego_s0: Vec<f32>,
    cop: CopCarry,
    h: Vec<f32>,
    first: bool,
}

impl<'a> FusedActor<'a> {
    /// Acts with `params` (a buffer of `nets.layout`).
    pub fn new(nets: &'a Nets, params: &'a [f32]) -> Self {
        assert_eq!(params.len(), nets.layout.total(), "parameter buffer size");
        FusedActor {
            nets,
            params,
            batch: Batch::default(),
            tape: nets.new_tape(),
            ego_s0: Vec::new(),
            cop: CopCarry::default(),
            h: Vec::new(),
            first: true,
        }
    }
}

impl FusedActor<'_> {
    /// The merged COP `[k N, E]` of the last step (COP networks only).
    pub fn last_cop(&self) -> Option<&[f32]> {
        match &self.tape {
            AgentTape::Cop(t) if !self.first => Some(t.cop()),
            _ => None,
        }
    }

    /// The state decoder's `s'` `[k N, E]` of the last step (COP networks only).
    pub fn last_s_hat(&self) -> Option<&[f32]> {
        match &self.tape {
            AgentTape::Cop(t) if !self.first => Some(t.s_hat()),
            _ => None,
        }
    }

    /// The recurrent COP state carried to the next step (`h_t`, the messages sent at `t` and
    /// their links): a harness that delivers messages itself may replace `sent` with what its
    /// radio carried.
    pub fn cop_carry_mut(&mut self) -> &mut CopCarry {
        &mut self.cop
    }

    /// Empties every inbox of the next step (COP networks: the links of the messages sent at
    /// the last step are cleared, so `z_cop = 0`, what the runtime computes for an empty inbox).
    pub fn silence(&mut self) {
        self.cop.links.fill(0.0);
    }
}

impl Actor for FusedActor<'_> {
    fn begin(&mut self, _k: usize, ego_s0: &[f32]) {
        self.ego_s0.clear();
        self.ego_s0.extend_from_slice(ego_s0);
        self.first = true;
    }

    fn step(&mut self, x: &StepData<'_>, q: &mut Vec<f32>) -> Option<(f64, f64)> {
        let d = self.nets.dims;
        self.batch.fill_step(d, x, &self.ego_s0);
        let v = View {
            layout: &self.nets.layout,
            data: self.params,
        };
        let metric = match (&self.nets.agent, &mut self.tape) {
            (AgentNet::Rnn(net), AgentTape::Rnn(t)) => {
                let h0 = (!self.first).then_some(&self.h[..]);
                net.forward(v, &self.batch, t, h0);
                self.h.clear();
                self.h.extend_from_slice(t.h_last());
                None
            }
            (AgentNet::Cop(net), AgentTape::Cop(t)) => {
                let c = (!self.first).then_some(&self.cop);
                net.forward(v, &self.batch, t, None, c);
                t.carry_out(&mut self.cop);
                // The COP's squared error against the true ego state over alive agents.
                let e = d.ego_dim;
                let mut se = 0f64;
                let mut count = 0f64;
                for (row, &alive) in x.alive.iter().enumerate() {
                    if alive != 0 {
                        se += t.cop()[row * e..(row + 1) * e]
                            .iter()
                            .zip(&x.ego[row * e..(row + 1) * e])
                            .map(|(a, b)| ((a - b) as f64).powi(2))
                            .sum::<f64>();
                        count += e as f64;
                    }
                }
                Some((se, count))
            }
            _ => unreachable!("a tape of another network"),
        };
        self.first = false;
        q.clear();
        q.extend_from_slice(self.tape.q());
        metric
    }
}
