//! The fused learner: the same loss, targets and optimiser as [`crate::learner::Learner`]
//! (double-Q targets from the target network, QMIX mixing, one-step or TD(lambda) targets,
//! the masked TD loss plus the method's auxiliary losses, global grad-norm clipping, PyTorch's
//! Adam), on flat parameter buffers and hand-written backward passes.

use super::batch::Batch;
use super::cop::{CopAux, CopNet, CopTape};
use super::mixer::{MixerNet, MixerTape};
use super::params::{Layout, View};
use super::rnn::{Extra, RnnNet, RnnTape};
use crate::config::{TrainConfig, WStateKind};
use crate::env::EnvDims;
use crate::learner::TrainStats;
use crate::replay::Episode;
use crate::seeds::stream_seed;
use firmware_sim::world::MapId;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Methods the fused learner implements.
pub const FUSED_METHODS: &[&str] = &[
    "qmix",
    "cop",
    "qmix-wstate",
    "qmix-wstate-s0",
    "qmix-wstate-st",
];

/// Errors of building the fused networks.
#[derive(Debug, thiserror::Error)]
pub enum FusedError {
    /// The method has no fused implementation.
    #[error(
        "method '{0}' has no fused implementation (fused: {known}); use the tch backend",
        known = FUSED_METHODS.join(", ")
    )]
    Unsupported(String),
    /// The COP spec could not be built for this map and config.
    #[error("method setup: {0}")]
    Setup(String),
    /// A parameter file does not match the networks.
    #[error("parameter file: {0}")]
    Params(String),
}

/// The agent network of a method.
#[derive(Clone, Debug)]
pub enum AgentNet {
    /// QMIX and QMIX_wState.
    Rnn(RnnNet),
    /// COP.
    Cop(Box<CopNet>),
}

/// The activations of one agent unroll.
#[derive(Clone, Debug)]
pub enum AgentTape {
    /// Of [`AgentNet::Rnn`].
    Rnn(Box<RnnTape>),
    /// Of [`AgentNet::Cop`].
    Cop(Box<CopTape>),
}

impl AgentTape {
    /// The Q values `[(T+1) B N, A]` of the last forward.
    pub fn q(&self) -> &[f32] {
        match self {
            AgentTape::Rnn(t) => &t.q,
            AgentTape::Cop(t) => &t.q,
        }
    }
}

/// Method plus mixer: the layout and the networks that read it.
#[derive(Clone, Debug)]
pub struct Nets {
    /// Parameter names, shapes and offsets.
    pub layout: Layout,
    /// The agent network.
    pub agent: AgentNet,
    /// The mixer.
    pub mixer: MixerNet,
    /// Sizes.
    pub dims: EnvDims,
}

impl Nets {
    /// The networks of `cfg.method` for `dims`.
    pub fn new(dims: EnvDims, cfg: &TrainConfig) -> Result<Self, FusedError> {
        let mut l = Layout::new();
        let h = cfg.agent.hidden as usize;
        let agent = match cfg.method.as_str() {
            "qmix" => AgentNet::Rnn(RnnNet::new(
                &mut l,
                dims,
                h,
                cfg.agent.agent_id,
                cfg.agent.last_action,
                Extra::None,
            )),
            m @ ("qmix-wstate" | "qmix-wstate-s0" | "qmix-wstate-st") => {
                let kind = match m {
                    "qmix-wstate-s0" => WStateKind::S0,
                    "qmix-wstate-st" => WStateKind::St,
                    _ => cfg.qmix_wstate.state,
                };
                let extra = match kind {
                    WStateKind::S0 => Extra::S0,
                    WStateKind::St => Extra::St,
                };
                AgentNet::Rnn(RnnNet::new(&mut l, dims, h, true, true, extra))
            }
            "cop" => {
                let spec = match MapId::from_name(&cfg.map) {
                    Some(map) => {
                        let s = crate::methods::cop::cop_spec(map, cfg)
                            .map_err(|e| FusedError::Setup(e.to_string()))?;
                        let ok = s.obs_dim as usize == dims.obs_dim
                            && s.ego_dim as usize == dims.ego_dim
                            && s.n_agents as usize == dims.n_agents
                            && s.n_actions as usize == dims.n_actions;
                        if !ok {
                            return Err(FusedError::Setup(format!(
                                "env dims {dims:?} do not match the {} COP spec",
                                cfg.map
                            )));
                        }
                        Some(s)
                    }
                    None => None,
                };
                AgentNet::Cop(Box::new(CopNet::new(&mut l, dims, cfg, spec.as_ref())))
            }
            other => return Err(FusedError::Unsupported(other.into())),
        };
        let mixer = MixerNet::new(
            &mut l,
            dims.n_agents,
            dims.state_dim,
            cfg.mixer.embed as usize,
            cfg.mixer.hypernet_hidden as usize,
        );
        Ok(Nets {
            layout: l,
            agent,
            mixer,
            dims,
        })
    }

    /// A tape for this agent network.
    pub fn new_tape(&self) -> AgentTape {
        match self.agent {
            AgentNet::Rnn(_) => AgentTape::Rnn(Box::default()),
            AgentNet::Cop(_) => AgentTape::Cop(Box::default()),
        }
    }

    /// Unrolls the agent network over `bt` into `tape`.
    pub fn forward(
        &self,
        p: &[f32],
        bt: &Batch,
        tape: &mut AgentTape,
        dropout: Option<&mut ChaCha8Rng>,
    ) {
        let v = View {
            layout: &self.layout,
            data: p,
        };
        match (&self.agent, tape) {
            (AgentNet::Rnn(n), AgentTape::Rnn(t)) => n.forward(v, bt, t, None),
            (AgentNet::Cop(n), AgentTape::Cop(t)) => n.forward(v, bt, t, dropout, None),
            _ => unreachable!("a tape of another network"),
        }
    }
}

/// Everything one unroll of the online or target network needs, reused across updates.
#[derive(Clone, Debug)]
struct Workspace {
    agent: AgentTape,
    mixer: MixerTape,
    /// Chosen (online) or target-max (target) per-agent Q `[T B, N]`.
    qs: Vec<f32>,
}

/// The fused learner: online and target parameters, gradient and Adam state, all flat.
#[derive(Debug)]
pub struct FusedLearner {
    /// The networks.
    pub nets: Nets,
    /// Online parameters.
    pub params: Vec<f32>,
    /// Target parameters.
    pub target: Vec<f32>,
    /// Gradient of the last [`FusedLearner::compute_gradients`].
    pub grad: Vec<f32>,
    /// Adam first moments.
    pub adam_m: Vec<f32>,
    /// Adam second moments.
    pub adam_v: Vec<f32>,
    /// Adam steps taken.
    pub adam_steps: u64,
    /// Learning rate of the next steps.
    pub lr: f64,
    /// Training steps taken.
    pub train_steps: u64,
    cfg: TrainConfig,
    batch: Batch,
    online: Workspace,
    target_ws: Workspace,
    threads: usize,
}

/// TD targets over `[T B]` arrays (time-major), as [`crate::learner::lambda_targets`].
pub fn lambda_targets(
    b: usize,
    t: usize,
    reward: &[f32],
    not_done: &[f32],
    next_value: &[f32],
    next_filled: &[f32],
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let mut y = vec![0f32; t * b];
    for bi in 0..b {
        for s in (0..t).rev() {
            let i = s * b + bi;
            let nv = next_value[i];
            let mix = if lambda == 0.0 || s + 1 == t {
                nv
            } else {
                nv + next_filled[i] * lambda * (y[i + b] - nv)
            };
            y[i] = reward[i] + gamma * not_done[i] * mix;
        }
    }
    y
}

impl FusedLearner {
    /// Fresh networks (target = online) for `dims` per `cfg`, initialised from the named seed
    /// stream `fused-init` of `cfg.seed`.
    pub fn new(dims: EnvDims, cfg: &TrainConfig) -> Result<Self, FusedError> {
        let nets = Nets::new(dims, cfg)?;
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "fused-init"));
        let params = nets.layout.init(&mut rng);
        let n = params.len();
        let ws = || Workspace {
            agent: nets.new_tape(),
            mixer: MixerTape::default(),
            qs: Vec::new(),
        };
        Ok(FusedLearner {
            target: params.clone(),
            params,
            grad: vec![0.0; n],
            adam_m: vec![0.0; n],
            adam_v: vec![0.0; n],
            adam_steps: 0,
            lr: cfg.learner.lr,
            train_steps: 0,
            cfg: cfg.clone(),
            batch: Batch::default(),
            online: ws(),
            target_ws: ws(),
            threads: cfg.torch_threads.max(1),
            nets,
        })
    }

    /// Threads for one update (1: everything on the calling thread; 2+: the target unroll
    /// runs beside the online one).
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Copies the online parameters into the target network.
    pub fn update_target(&mut self) {
        self.target.copy_from_slice(&self.params);
    }

    /// Sets the learning rate of the next steps.
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Parameters as `(name, shape, values)` in layout order.
    pub fn named(&self, buf: &[f32]) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        self.nets
            .layout
            .entries()
            .iter()
            .map(|e| {
                (
                    e.name.clone(),
                    e.shape.clone(),
                    buf[e.offset..e.offset + e.len].to_vec(),
                )
            })
            .collect()
    }

    /// Computes the loss and the gradient of `eps` into [`FusedLearner::grad`] (no clipping,
    /// no update). Returns the statistics with `grad_norm` the unclipped norm.
    pub fn compute_gradients(&mut self, eps: &[&Episode]) -> TrainStats {
        let dims = self.nets.dims;
        self.batch.fill(dims, eps);
        let (b, n, t, a) = (eps.len(), dims.n_agents, dims.episode_limit, dims.n_actions);
        let bt = &self.batch;
        let nets = &self.nets;
        let mut rng = ChaCha8Rng::seed_from_u64(
            stream_seed(self.cfg.seed, "fused-dropout") ^ self.train_steps,
        );
        // Online and target unrolls (the target beside the online one when threads allow).
        {
            let (on, tg) = (&mut self.online, &mut self.target_ws);
            let (pp, tp) = (&self.params, &self.target);
            if self.threads > 1 {
                std::thread::scope(|s| {
                    s.spawn(|| nets.forward(tp, bt, &mut tg.agent, None));
                    nets.forward(pp, bt, &mut on.agent, Some(&mut rng));
                });
            } else {
                nets.forward(pp, bt, &mut on.agent, Some(&mut rng));
                nets.forward(tp, bt, &mut tg.agent, None);
            }
        }
        let q_on = self.online.agent.q();
        let q_tg = self.target_ws.agent.q();
        // Chosen Q and target max per (t, b, i).
        let tb = t * b;
        let mut chosen = vec![0f32; tb * n];
        let mut tmax = vec![0f32; tb * n];
        for s in 0..t {
            for bi in 0..b {
                for i in 0..n {
                    let row = (s * b + bi) * n + i;
                    let act = bt.actions[row] as usize;
                    chosen[row] = q_on[row * a + act];
                    let next = ((s + 1) * b + bi) * n + i;
                    let avail = &bt.avail[next * a..(next + 1) * a];
                    let masked =
                        |q: &[f32], k: usize| if avail[k] { q[next * a + k] } else { -1e9 };
                    tmax[row] = if self.cfg.learner.double_q {
                        let mut best = 0;
                        for k in 1..a {
                            if masked(q_on, k) > masked(q_on, best) {
                                best = k;
                            }
                        }
                        q_tg[next * a + best]
                    } else {
                        (0..a)
                            .map(|k| masked(q_tg, k))
                            .fold(f32::NEG_INFINITY, f32::max)
                    };
                }
            }
        }
        let s_dim = dims.state_dim;
        let vp = View {
            layout: &nets.layout,
            data: &self.params,
        };
        let vt = View {
            layout: &nets.layout,
            data: &self.target,
        };
        nets.mixer
            .forward(vp, &chosen, &bt.state[..tb * s_dim], &mut self.online.mixer);
        nets.mixer
            .forward(vt, &tmax, &bt.state[b * s_dim..], &mut self.target_ws.mixer);
        let q_tot = &self.online.mixer.qtot;
        let target_tot = &self.target_ws.mixer.qtot;
        // Targets.
        let mut next_filled = vec![0f32; tb];
        next_filled[..(t - 1) * b].copy_from_slice(&bt.filled[b..]);
        let not_done: Vec<f32> = (0..tb)
            .map(|i| {
                let term = if self.cfg.learner.bootstrap_timeouts {
                    bt.terminated[i]
                } else {
                    (bt.filled[i] * (1.0 - next_filled[i])).max(bt.terminated[i])
                };
                1.0 - term
            })
            .collect();
        let y = lambda_targets(
            b,
            t,
            &bt.reward,
            &not_done,
            target_tot,
            &next_filled,
            self.cfg.learner.gamma as f32,
            self.cfg.learner.td_lambda as f32,
        );
        let n_real = bt.filled.iter().sum::<f32>().max(1.0);
        let mut td_loss = 0f32;
        let mut q_sum = 0f32;
        let mut y_sum = 0f32;
        let mut dqtot = vec![0f32; tb];
        for i in 0..tb {
            let mk = bt.filled[i];
            let td = (q_tot[i] - y[i]) * mk;
            td_loss += td * td;
            q_sum += q_tot[i] * mk;
            y_sum += y[i] * mk;
            dqtot[i] = 2.0 * td * mk / n_real;
        }
        let td_loss = td_loss / n_real;
        // Backward.
        self.grad.fill(0.0);
        let mut dchosen = vec![0f32; tb * n];
        nets.mixer.backward(
            vp,
            &nets.layout,
            &mut self.grad,
            &chosen,
            &bt.state[..tb * s_dim],
            &mut self.online.mixer,
            &dqtot,
            &mut dchosen,
        );
        let mut dq = vec![0f32; bt.steps() * b * n * a];
        for (row, &dc) in dchosen.iter().enumerate() {
            dq[row * a + bt.actions[row] as usize] = dc;
        }
        let mut aux = Vec::new();
        match (&nets.agent, &mut self.online.agent) {
            (AgentNet::Rnn(net), AgentTape::Rnn(tape)) => {
                net.backward(vp, &nets.layout, &mut self.grad, bt, tape, &dq)
            }
            (AgentNet::Cop(net), AgentTape::Cop(tape)) => {
                let mask = bt.step_mask();
                let CopAux { lop, cop } = net.aux_losses(bt, tape, &mask);
                aux.push(("lop".to_string(), lop));
                aux.push(("cop".to_string(), cop));
                net.backward(vp, &nets.layout, &mut self.grad, bt, tape, &dq, &mask);
            }
            _ => unreachable!("a tape of another network"),
        }
        let grad_norm = self
            .grad
            .iter()
            .map(|&g| (g as f64) * (g as f64))
            .sum::<f64>()
            .sqrt();
        let loss = td_loss as f64 + aux.iter().map(|(_, v)| v).sum::<f64>();
        self.online.qs = chosen;
        self.target_ws.qs = tmax;
        TrainStats {
            loss,
            td_loss: td_loss as f64,
            aux,
            grad_norm,
            q_taken_mean: (q_sum / n_real) as f64,
            target_mean: (y_sum / n_real) as f64,
        }
    }

    /// Clips the gradient to the global norm `grad_norm_clip` (given its norm) and takes one
    /// Adam step (PyTorch's rule with bias correction).
    pub fn apply_gradients(&mut self, grad_norm: f64) {
        let coef = self.cfg.learner.grad_norm_clip / (grad_norm + 1e-6);
        if coef < 1.0 {
            let c = coef as f32;
            for g in &mut self.grad {
                *g *= c;
            }
        }
        let l = &self.cfg.learner;
        self.adam_steps += 1;
        let bc1 = 1.0 - l.adam_beta1.powi(self.adam_steps as i32);
        let bc2 = 1.0 - l.adam_beta2.powi(self.adam_steps as i32);
        let (b1, b2) = (l.adam_beta1 as f32, l.adam_beta2 as f32);
        let (sbc2, eps) = (bc2.sqrt() as f32, l.adam_eps as f32);
        let step = (self.lr / bc1) as f32;
        for (((p, &g), m), v) in self
            .params
            .iter_mut()
            .zip(&self.grad)
            .zip(&mut self.adam_m)
            .zip(&mut self.adam_v)
        {
            *m = *m * b1 + g * (1.0 - b1);
            *v = *v * b2 + g * g * (1.0 - b2);
            *p -= step * *m / (v.sqrt() / sbc2 + eps);
        }
    }

    /// One gradient step on `eps`.
    pub fn train_step(&mut self, eps: &[&Episode]) -> TrainStats {
        let stats = self.compute_gradients(eps);
        self.apply_gradients(stats.grad_norm);
        self.train_steps += 1;
        stats
    }
}
