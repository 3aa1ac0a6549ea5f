//! The recurrent QMIX agent and QMIX_wState on flat parameters:
//! `q = fc2(GRUCell(relu(fc1(x)), h))` with `x = [obs, onehot(id), onehot(a_{t-1}), extra]`
//! (`extra`: nothing, the egocentric s0, or the global state s_t), `h_{-1} = 0`.
//!
//! Only the GRU's hidden-state product is per step; `fc1`, the GRU's input product and `fc2`
//! run over every step at once, forward and backward.

use super::batch::Batch;
use super::layers::{relu, relu_backward, sized, Gru, GruStepTape, Lin};
use super::linalg::{Mat, MatMut};
use super::params::{Layout, View};
use crate::env::EnvDims;

/// What is appended to the agent's input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Extra {
    /// Plain QMIX.
    None,
    /// The agent's egocentric initial state (QMIX_wState s0).
    S0,
    /// The global state of the step (QMIX_wState s_t).
    St,
}

/// The network.
#[derive(Clone, Debug)]
pub struct RnnNet {
    fc1: Lin,
    gru: Gru,
    fc2: Lin,
    agent_id: bool,
    last_action: bool,
    extra: Extra,
    dims: EnvDims,
    hidden: usize,
    din: usize,
}

/// Activations of one unroll.
#[derive(Clone, Debug, Default)]
pub struct RnnTape {
    x: Vec<f32>,
    e: Vec<f32>,
    gi: Vec<f32>,
    r: Vec<f32>,
    z: Vec<f32>,
    n: Vec<f32>,
    ghn: Vec<f32>,
    /// `h_{t-1}` for step t at rows `t R ..`, `h_t` at `(t + 1) R ..`.
    hs: Vec<f32>,
    gh: Vec<f32>,
    /// Q values `[(T+1) B N, A]`.
    pub q: Vec<f32>,
    // Backward scratch.
    dh_local: Vec<f32>,
    dgi: Vec<f32>,
    dgh: Vec<f32>,
    dh_cur: Vec<f32>,
    dh_prev: Vec<f32>,
    de: Vec<f32>,
}

impl RnnTape {
    /// The hidden state after the last step of the last forward (`[B N, H]`).
    pub fn h_last(&self) -> &[f32] {
        // hs holds T+2 blocks of R H, gi T+1 blocks of 3 R H: the last block starts where the
        // first T+1 end.
        &self.hs[self.gi.len() / 3..]
    }
}

impl RnnNet {
    /// Parameters under `agent.` (`fc1`, `gru`, `fc2`: the tch learner's names).
    pub fn new(
        l: &mut Layout,
        dims: EnvDims,
        hidden: usize,
        agent_id: bool,
        last_action: bool,
        extra: Extra,
    ) -> Self {
        let mut din = dims.obs_dim;
        if agent_id {
            din += dims.n_agents;
        }
        if last_action {
            din += dims.n_actions;
        }
        din += match extra {
            Extra::None => 0,
            Extra::S0 => dims.ego_dim,
            Extra::St => dims.state_dim,
        };
        RnnNet {
            fc1: Lin::new(l, "agent.fc1", din, hidden),
            gru: Gru::new(l, "agent.gru", hidden, hidden),
            fc2: Lin::new(l, "agent.fc2", hidden, dims.n_actions),
            agent_id,
            last_action,
            extra,
            dims,
            hidden,
            din,
        }
    }

    fn build_inputs(&self, bt: &Batch, x: &mut [f32]) {
        let d = &self.dims;
        let (n, o, a) = (d.n_agents, d.obs_dim, d.n_actions);
        let (b, t1) = (bt.b, bt.steps());
        for step in 0..t1 {
            for bi in 0..b {
                for i in 0..n {
                    let row = (step * b + bi) * n + i;
                    let dst = &mut x[row * self.din..(row + 1) * self.din];
                    dst[..o].copy_from_slice(&bt.obs[row * o..(row + 1) * o]);
                    let mut c = o;
                    if self.agent_id {
                        dst[c..c + n].fill(0.0);
                        dst[c + i] = 1.0;
                        c += n;
                    }
                    if self.last_action {
                        dst[c..c + a].copy_from_slice(&bt.last_action[row * a..(row + 1) * a]);
                        c += a;
                    }
                    match self.extra {
                        Extra::None => {}
                        Extra::S0 => {
                            let e = d.ego_dim;
                            let src = (bi * n + i) * e;
                            dst[c..c + e].copy_from_slice(&bt.ego_s0[src..src + e]);
                        }
                        Extra::St => {
                            let s = d.state_dim;
                            let src = (step * b + bi) * s;
                            dst[c..c + s].copy_from_slice(&bt.state[src..src + s]);
                        }
                    }
                }
            }
        }
    }

    /// Unrolls the batch; Q values land in `tape.q`. `h_init`: the hidden state before the
    /// first step (`[B N, H]`, rollouts one step at a time); `None`: zero (an episode's start).
    pub fn forward(&self, p: View<'_>, bt: &Batch, tape: &mut RnnTape, h_init: Option<&[f32]>) {
        let (h, a) = (self.hidden, self.dims.n_actions);
        let r = bt.rows();
        let tr = bt.steps() * r;
        sized(&mut tape.x, tr * self.din);
        self.build_inputs(bt, &mut tape.x);
        sized(&mut tape.e, tr * h);
        self.fc1
            .forward(p, Mat::new(&tape.x, tr, self.din), &mut tape.e);
        relu(&mut tape.e);
        sized(&mut tape.gi, tr * 3 * h);
        super::linalg::gemm_nt(
            MatMut::new(&mut tape.gi, tr, 3 * h),
            Mat::new(&tape.e, tr, h),
            self.gru.wih(p),
            false,
        );
        super::linalg::add_bias(&mut tape.gi, tr, 3 * h, p.get(self.gru.b_ih));
        for v in [&mut tape.r, &mut tape.z, &mut tape.n, &mut tape.ghn] {
            sized(v, tr * h);
        }
        sized(&mut tape.hs, (bt.steps() + 1) * r * h);
        if let Some(h0) = h_init {
            tape.hs[..r * h].copy_from_slice(h0);
        }
        sized(&mut tape.gh, r * 3 * h);
        for step in 0..bt.steps() {
            let (prev, cur) = tape.hs.split_at_mut((step + 1) * r * h);
            let rows = step * r * h..(step + 1) * r * h;
            self.gru.step(
                p,
                &tape.gi[step * r * 3 * h..(step + 1) * r * 3 * h],
                &prev[step * r * h..],
                &mut cur[..r * h],
                &mut tape.gh,
                GruStepTape {
                    r: &mut tape.r[rows.clone()],
                    z: &mut tape.z[rows.clone()],
                    n: &mut tape.n[rows.clone()],
                    ghn: &mut tape.ghn[rows],
                },
            );
        }
        sized(&mut tape.q, tr * a);
        self.fc2
            .forward(p, Mat::new(&tape.hs[r * h..], tr, h), &mut tape.q);
    }

    /// Adds the gradients of `sum(dq * q)` to `g` (`dq: [(T+1) B N, A]`).
    pub fn backward(
        &self,
        p: View<'_>,
        l: &Layout,
        g: &mut [f32],
        bt: &Batch,
        tape: &mut RnnTape,
        dq: &[f32],
    ) {
        let (h, a) = (self.hidden, self.dims.n_actions);
        let r = bt.rows();
        let t1 = bt.steps();
        let tr = t1 * r;
        let hs_cur = Mat::new(&tape.hs[r * h..], tr, h);
        let dqm = Mat::new(dq, tr, a);
        self.fc2.grad(l, g, dqm, hs_cur);
        sized(&mut tape.dh_local, tr * h);
        self.fc2
            .input_grad_block(p, 0, dqm, MatMut::new(&mut tape.dh_local, tr, h), false);
        sized(&mut tape.dgi, tr * 3 * h);
        sized(&mut tape.dgh, tr * 3 * h);
        sized(&mut tape.dh_cur, r * h);
        sized(&mut tape.dh_prev, r * h);
        for step in (0..t1).rev() {
            let rows = step * r * h..(step + 1) * r * h;
            for (c, (&l0, &carry)) in tape
                .dh_cur
                .iter_mut()
                .zip(tape.dh_local[rows.clone()].iter().zip(&tape.dh_prev))
            {
                *c = l0 + carry;
            }
            let g3 = step * r * 3 * h..(step + 1) * r * 3 * h;
            self.gru.step_backward(
                p,
                &tape.dh_cur,
                &tape.hs[rows.clone()],
                &tape.r[rows.clone()],
                &tape.z[rows.clone()],
                &tape.n[rows.clone()],
                &tape.ghn[rows],
                &mut tape.dgi[g3.clone()],
                &mut tape.dgh[g3],
                &mut tape.dh_prev,
            );
        }
        // h_{-1} = 0 is a constant: its gradient (dh_prev) is dropped.
        self.gru
            .grad_hh(l, g, &tape.dgi, &tape.dgh, &tape.hs[..tr * h]);
        let dgim = Mat::new(&tape.dgi, tr, 3 * h);
        self.gru
            .grad_ih_block(l, g, 0, dgim, Mat::new(&tape.e, tr, h));
        sized(&mut tape.de, tr * h);
        super::linalg::gemm_nn(
            MatMut::new(&mut tape.de, tr, h),
            dgim,
            self.gru.wih(p),
            false,
        );
        relu_backward(&mut tape.de, &tape.e);
        self.fc1.grad(
            l,
            g,
            Mat::new(&tape.de, tr, h),
            Mat::new(&tape.x, tr, self.din),
        );
    }
}
