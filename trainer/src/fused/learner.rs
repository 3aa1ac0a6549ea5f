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

/// Why the fused learner cannot train `cfg`, if it cannot: a method it does not implement
/// (every option of the methods it implements is covered).
pub fn unsupported(cfg: &TrainConfig) -> Option<String> {
    if !FUSED_METHODS.contains(&cfg.method.as_str()) {
        return Some(format!(
            "method '{}' (fused: {})",
            cfg.method,
            FUSED_METHODS.join(", ")
        ));
    }
    if cfg.method == "cop"
        && cfg.aux.w_s0_counterfactual > 0.0
        && cfg.aux.s0_cf_horizon > 1
        && cfg.cop.message_dropout > 0.0
    {
        return Some(format!(
            "aux.s0_cf_horizon = {} with cop.message_dropout = {} (fused: the multi-step \
             counterfactual-s0 unroll without message dropout)",
            cfg.aux.s0_cf_horizon, cfg.cop.message_dropout
        ));
    }
    None
}

/// Errors of building the fused networks.
#[derive(Debug, thiserror::Error)]
pub enum FusedError {
    /// The config needs something the fused learner does not implement.
    #[error("the fused learner does not implement {0}; use learner.backend = \"tch\"")]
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

    /// Multiply-adds of one forward over a batch of `b` episodes: every weight matrix of the
    /// agent once per agent row and step (attention scores and values: `2 N D` per row), the
    /// mixer's once per transition row (`N E + E` for the mixing itself).
    pub fn forward_macs(&self, b: usize) -> u64 {
        let d = &self.dims;
        let mats = |prefix: &str| -> u64 {
            self.layout
                .entries()
                .iter()
                .filter(|e| e.name.starts_with(prefix) && e.shape.len() == 2)
                .map(|e| (e.shape[0] * e.shape[1]) as u64)
                .sum()
        };
        let mut agent = mats("agent.");
        if let AgentNet::Cop(_) = self.agent {
            let dq = self
                .layout
                .find("agent.att_q.weight")
                .map_or(0, |e| e.shape[0]);
            agent += (2 * d.n_agents * dq) as u64;
        }
        let embed = self
            .layout
            .find("mixer.hyper_b1.weight")
            .map_or(0, |e| e.shape[0]);
        let mixer = mats("mixer.") + (d.n_agents * embed + embed) as u64;
        let rows = (b * (d.episode_limit + 1) * d.n_agents) as u64;
        rows * agent + (b * d.episode_limit) as u64 * mixer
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
    /// Wall seconds of the last update: forward (both unrolls, mixers, loss), backward,
    /// clipping + Adam.
    pub last_timing: [f64; 3],
    /// The counterfactual-s0 points (`[B, E, 2]`, cells) of the next updates instead of the
    /// draw (tests that compare with the tch learner's points); `None` in training.
    pub s0_cf_points: Option<Vec<f32>>,
    cfg: TrainConfig,
    batch: Batch,
    online: Workspace,
    target_ws: Workspace,
    /// The multi-step counterfactual-s0 loss's unroll (`aux.s0_cf_horizon > 1`).
    cf_unroll: super::cop::CfUnroll,
    threads: usize,
}

/// TD targets over `[T B]` arrays (time-major), as [`crate::learner::lambda_targets`].
#[allow(clippy::too_many_arguments)]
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
        if let Some(why) = unsupported(cfg) {
            return Err(FusedError::Unsupported(why));
        }
        let nets = Nets::new(dims, cfg)?;
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "fused-init"));
        let params = nets.layout.init(&mut rng);
        let n = params.len();
        let ws = || Workspace {
            agent: nets.new_tape(),
            mixer: MixerTape::default(),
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
            last_timing: [0.0; 3],
            s0_cf_points: None,
            cfg: cfg.clone(),
            batch: Batch::default(),
            online: ws(),
            target_ws: ws(),
            cf_unroll: Default::default(),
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
        let t0 = std::time::Instant::now();
        let dims = self.nets.dims;
        self.batch.fill(dims, eps);
        let (b, n, t, a) = (eps.len(), dims.n_agents, dims.episode_limit, dims.n_actions);
        let bt = &self.batch;
        let nets = &self.nets;
        let mut rng = ChaCha8Rng::seed_from_u64(
            stream_seed(self.cfg.seed, "fused-dropout") ^ self.train_steps,
        );
        // The counterfactual-s0 loss's enemy points: the `fused-s0cf` stream of the run seed
        // xor the training step (checkpointed, so a resumed run draws the same points).
        let s0_cf_points = match &nets.agent {
            AgentNet::Cop(net) if net.s0_cf_enemies().is_some() => {
                self.s0_cf_points.clone().or_else(|| {
                    let mut r = ChaCha8Rng::seed_from_u64(
                        stream_seed(self.cfg.seed, "fused-s0cf") ^ self.train_steps,
                    );
                    net.draw_s0_cf_points(b, &mut r)
                })
            }
            _ => None,
        };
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
        let t1 = std::time::Instant::now();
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
        // The agent's backward with its large products split over the threads allowed.
        let grad = &mut self.grad;
        let online = &mut self.online.agent;
        let cf_ws = &mut self.cf_unroll;
        super::linalg::with_threads(self.threads, || match (&nets.agent, online) {
            (AgentNet::Rnn(net), AgentTape::Rnn(tape)) => {
                net.backward(vp, &nets.layout, grad, bt, tape, &dq)
            }
            (AgentNet::Cop(net), AgentTape::Cop(tape)) => {
                let mask = bt.step_mask();
                let CopAux { lop, cop, local } = net.aux_losses(bt, tape, &mask);
                aux.push(("lop".to_string(), lop));
                aux.push(("cop".to_string(), cop));
                if let Some(l) = local {
                    aux.push(("local".to_string(), l));
                }
                let horizon = net.s0_cf_horizon();
                if let (Some(pts), 1) = (&s0_cf_points, horizon) {
                    if let Some(l) = net.counterfactual_s0(vp, bt, tape, pts) {
                        aux.push(("s0_cf".to_string(), l));
                    }
                }
                net.backward(vp, &nets.layout, grad, bt, tape, &dq, &mask);
                if let (Some(pts), true) = (&s0_cf_points, horizon > 1) {
                    if let Some(l) =
                        net.counterfactual_s0_unroll(vp, &nets.layout, grad, bt, pts, cf_ws)
                    {
                        aux.push(("s0_cf".to_string(), l));
                    }
                }
            }
            _ => unreachable!("a tape of another network"),
        });
        let grad_norm = self
            .grad
            .iter()
            .map(|&g| (g as f64) * (g as f64))
            .sum::<f64>()
            .sqrt();
        let loss = td_loss as f64 + aux.iter().map(|(_, v)| v).sum::<f64>();
        self.last_timing[0] = (t1 - t0).as_secs_f64();
        self.last_timing[1] = t1.elapsed().as_secs_f64();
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
        let t0 = std::time::Instant::now();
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
        self.last_timing[2] = t0.elapsed().as_secs_f64();
    }

    /// One gradient step on `eps`.
    pub fn train_step(&mut self, eps: &[&Episode]) -> TrainStats {
        let stats = self.compute_gradients(eps);
        self.apply_gradients(stats.grad_norm);
        self.train_steps += 1;
        stats
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl FusedLearner {
    /// Writes online, target and Adam state to one safetensors file with the tch learner's
    /// names (`online.NAME`, `target.NAME`, `adam.m.NAME`, `adam.v.NAME`, `adam.steps`,
    /// `learner.train_steps`), so either backend resumes, evaluates and exports it.
    pub fn save_params(&self, path: &std::path::Path) -> Result<(), FusedError> {
        use safetensors::tensor::{Dtype, TensorView};
        let mut blobs: Vec<(String, Vec<usize>, Dtype, Vec<u8>)> = Vec::new();
        for e in self.nets.layout.entries() {
            let r = e.offset..e.offset + e.len;
            for (prefix, buf) in [
                ("online", &self.params),
                ("target", &self.target),
                ("adam.m", &self.adam_m),
                ("adam.v", &self.adam_v),
            ] {
                blobs.push((
                    format!("{prefix}.{}", e.name),
                    e.shape.clone(),
                    Dtype::F32,
                    f32_bytes(&buf[r.clone()]),
                ));
            }
        }
        for (name, v) in [
            ("adam.steps", self.adam_steps),
            ("learner.train_steps", self.train_steps),
        ] {
            blobs.push((
                name.into(),
                vec![1],
                Dtype::I64,
                (v as i64).to_le_bytes().to_vec(),
            ));
        }
        let views = blobs
            .iter()
            .map(|(n, shape, dt, bytes)| {
                TensorView::new(*dt, shape.clone(), bytes)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| FusedError::Params(format!("{n}: {e:?}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        safetensors::tensor::serialize_to_file(views, &None, path)
            .map_err(|e| FusedError::Params(format!("{}: {e:?}", path.display())))
    }

    /// Loads a file written by [`FusedLearner::save_params`] or by the tch learner.
    pub fn load_params(&mut self, path: &std::path::Path) -> Result<(), FusedError> {
        let bytes = std::fs::read(path)
            .map_err(|e| FusedError::Params(format!("{}: {e}", path.display())))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| FusedError::Params(format!("{}: {e:?}", path.display())))?;
        let layout = self.nets.layout.clone();
        for e in layout.entries() {
            for (prefix, buf) in [
                ("online", &mut self.params),
                ("target", &mut self.target),
                ("adam.m", &mut self.adam_m),
                ("adam.v", &mut self.adam_v),
            ] {
                let name = format!("{prefix}.{}", e.name);
                read_f32_into(&st, &name, &e.shape, &mut buf[e.offset..e.offset + e.len])?;
            }
        }
        self.adam_steps = read_i64(&st, "adam.steps")? as u64;
        self.train_steps = read_i64(&st, "learner.train_steps")? as u64;
        Ok(())
    }

    /// Loads only the online parameters (for evaluation) from a checkpoint file.
    pub fn load_online(nets: &Nets, path: &std::path::Path) -> Result<Vec<f32>, FusedError> {
        let bytes = std::fs::read(path)
            .map_err(|e| FusedError::Params(format!("{}: {e}", path.display())))?;
        let st = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| FusedError::Params(format!("{}: {e:?}", path.display())))?;
        let mut p = vec![0f32; nets.layout.total()];
        for e in nets.layout.entries() {
            let name = format!("online.{}", e.name);
            read_f32_into(&st, &name, &e.shape, &mut p[e.offset..e.offset + e.len])?;
        }
        Ok(p)
    }
}

fn read_f32_into(
    st: &safetensors::SafeTensors<'_>,
    name: &str,
    shape: &[usize],
    dst: &mut [f32],
) -> Result<(), FusedError> {
    let t = st
        .tensor(name)
        .map_err(|_| FusedError::Params(format!("missing tensor {name}")))?;
    if t.dtype() != safetensors::tensor::Dtype::F32 || t.shape() != shape {
        return Err(FusedError::Params(format!(
            "{name}: {:?} {:?} in file, F32 {shape:?} in network",
            t.dtype(),
            t.shape()
        )));
    }
    for (d, c) in dst.iter_mut().zip(t.data().chunks_exact(4)) {
        *d = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    Ok(())
}

fn read_i64(st: &safetensors::SafeTensors<'_>, name: &str) -> Result<i64, FusedError> {
    let t = st
        .tensor(name)
        .map_err(|_| FusedError::Params(format!("missing tensor {name}")))?;
    let d = t.data();
    if t.dtype() != safetensors::tensor::Dtype::I64 || d.len() != 8 {
        return Err(FusedError::Params(format!("{name}: not one i64")));
    }
    Ok(i64::from_le_bytes(d.try_into().expect("8 bytes")))
}
