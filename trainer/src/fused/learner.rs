//! The fused learner: the same loss, targets and optimiser as [`crate::learner::Learner`]
//! (double-Q targets from the target network, QMIX mixing, one-step or TD(lambda) targets,
//! the masked TD loss plus the method's auxiliary losses, global grad-norm clipping, PyTorch's
//! Adam), on flat parameter buffers and hand-written backward passes.

use super::batch::{Batch, BatchSums};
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
    /// The batch's shards (one per thread of an update; one when it runs on one thread).
    shards: Vec<Shard>,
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
            shards: vec![Shard::new(&nets)],
            threads: cfg.torch_threads.max(1),
            nets,
        })
    }

    /// Threads for one update. 1: everything on the calling thread. `k > 1`: the batch is
    /// split into `k` shards of consecutive episodes (as many as there are episodes at most),
    /// each unrolled, differentiated and normalised by the whole batch's sums on its own
    /// thread, and their gradients added up ([`FusedLearner::compute_gradients`]).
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
    ///
    /// With `threads > 1` ([`FusedLearner::set_threads`]) the batch is split into that many
    /// shards of consecutive episodes, one per thread, each normalising its losses by the whole
    /// batch's sums ([`BatchSums`]): the shards' gradients add up to the whole batch's (to float
    /// rounding). Message dropout draws stream `s` of the update's generator in shard `s`.
    pub fn compute_gradients(&mut self, eps: &[&Episode]) -> TrainStats {
        let t0 = std::time::Instant::now();
        let dims = self.nets.dims;
        let b = eps.len();
        let nets = &self.nets;
        // The counterfactual-s0 loss's enemy points: the `fused-s0cf` stream of the run seed
        // xor the training step (checkpointed, so a resumed run draws the same points), for
        // the whole batch whatever the shards.
        let (s0_cf_points, s0_cf_enemies) = match &nets.agent {
            AgentNet::Cop(net) if net.s0_cf_enemies().is_some() => (
                self.s0_cf_points.clone().or_else(|| {
                    let mut r = ChaCha8Rng::seed_from_u64(
                        stream_seed(self.cfg.seed, "fused-s0cf") ^ self.train_steps,
                    );
                    net.draw_s0_cf_points(b, &mut r)
                }),
                net.s0_cf_enemies().unwrap_or(0),
            ),
            _ => (None, 0),
        };
        let n_shards = self.threads.min(b).max(1);
        while self.shards.len() < n_shards {
            self.shards.push(Shard::new(nets));
        }
        let ranges = shard_ranges(b, n_shards);
        let pts_of = |rg: &std::ops::Range<usize>| {
            s0_cf_points
                .as_deref()
                .map(|p| &p[rg.start * s0_cf_enemies * 2..rg.end * s0_cf_enemies * 2])
        };
        let ctx = PassCtx {
            nets,
            cfg: &self.cfg,
            params: &self.params,
            target: &self.target,
            train_steps: self.train_steps,
            // One shard: its GEMMs and its target unroll may use the threads; several: one
            // thread each.
            threads: if n_shards == 1 { self.threads } else { 1 },
        };
        let shards = &mut self.shards[..n_shards];
        let parts: Vec<PassStats> = if n_shards == 1 {
            shards[0].batch.fill(dims, eps);
            vec![ctx.pass(&mut shards[0], 0, pts_of(&ranges[0]))]
        } else {
            // Fill every shard and add up the loss normalisers, then the passes.
            let fill = |sh: &mut Shard, rg: &std::ops::Range<usize>| {
                sh.batch.fill(dims, &eps[rg.clone()]);
                ctx.batch_sums(&sh.batch, pts_of(rg))
            };
            let sums: Vec<BatchSums> = std::thread::scope(|s| {
                let (first, rest) = shards.split_first_mut().expect("a shard");
                let handles: Vec<_> = rest
                    .iter_mut()
                    .zip(&ranges[1..])
                    .map(|(sh, rg)| s.spawn(move || fill(sh, rg)))
                    .collect();
                let mut v = vec![fill(first, &ranges[0])];
                v.extend(handles.into_iter().map(|h| h.join().expect("shard fill")));
                v
            });
            let mut whole = BatchSums::default();
            for x in &sums {
                whole.add(x);
            }
            for sh in shards.iter_mut() {
                sh.batch.whole = Some(whole);
            }
            let ctx = &ctx;
            let parts = std::thread::scope(|s| {
                let (first, rest) = shards.split_first_mut().expect("a shard");
                let handles: Vec<_> = rest
                    .iter_mut()
                    .zip(&ranges[1..])
                    .enumerate()
                    .map(|(k, (sh, rg))| s.spawn(move || ctx.pass(sh, k + 1, pts_of(rg))))
                    .collect();
                let mut v = vec![ctx.pass(first, 0, pts_of(&ranges[0]))];
                v.extend(handles.into_iter().map(|h| h.join().expect("shard pass")));
                v
            });
            let (first, rest) = shards.split_first_mut().expect("a shard");
            for sh in rest.iter() {
                for (g, &x) in first.grad.iter_mut().zip(&sh.grad) {
                    *g += x;
                }
            }
            parts
        };
        std::mem::swap(&mut self.grad, &mut self.shards[0].grad);
        let grad_norm = self
            .grad
            .iter()
            .map(|&g| (g as f64) * (g as f64))
            .sum::<f64>()
            .sqrt();
        let mut total = PassStats::default();
        for p in &parts {
            total.td_loss += p.td_loss;
            total.q_mean += p.q_mean;
            total.y_mean += p.y_mean;
            for (name, v) in &p.aux {
                match total.aux.iter_mut().find(|(n, _)| n == name) {
                    Some((_, t)) => *t += v,
                    None => total.aux.push((name.clone(), *v)),
                }
            }
        }
        let loss = total.td_loss + total.aux.iter().map(|(_, v)| v).sum::<f64>();
        // The first shard's backward (the others ran beside it); everything before it.
        self.last_timing[1] = parts[0].backward_s;
        self.last_timing[0] = (t0.elapsed().as_secs_f64() - parts[0].backward_s).max(0.0);
        TrainStats {
            loss,
            td_loss: total.td_loss,
            aux: total.aux,
            grad_norm,
            q_taken_mean: total.q_mean,
            target_mean: total.y_mean,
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

/// One shard's batch, the activations of its unrolls and its gradient (the whole batch when an
/// update runs on one thread), reused across updates.
#[derive(Debug)]
struct Shard {
    batch: Batch,
    online: Workspace,
    target_ws: Workspace,
    /// The multi-step counterfactual-s0 loss's unroll (`aux.s0_cf_horizon > 1`).
    cf_unroll: super::cop::CfUnroll,
    grad: Vec<f32>,
}

impl Shard {
    fn new(nets: &Nets) -> Self {
        let ws = || Workspace {
            agent: nets.new_tape(),
            mixer: MixerTape::default(),
        };
        Shard {
            batch: Batch::default(),
            online: ws(),
            target_ws: ws(),
            cf_unroll: Default::default(),
            grad: vec![0.0; nets.layout.total()],
        }
    }
}

/// `b` episodes as `k` ranges of consecutive ones, sizes differing by at most one.
fn shard_ranges(b: usize, k: usize) -> Vec<std::ops::Range<usize>> {
    let k = k.clamp(1, b.max(1));
    let (q, rem) = (b / k, b % k);
    let mut at = 0;
    (0..k)
        .map(|i| {
            let len = q + usize::from(i < rem);
            let r = at..at + len;
            at += len;
            r
        })
        .collect()
}

/// The statistics of one shard's pass, each already divided by the whole batch's normaliser
/// (so the shards' values add up).
#[derive(Debug, Default)]
struct PassStats {
    td_loss: f64,
    q_mean: f64,
    y_mean: f64,
    aux: Vec<(String, f64)>,
    backward_s: f64,
}

/// What every shard's pass reads.
struct PassCtx<'a> {
    nets: &'a Nets,
    cfg: &'a TrainConfig,
    params: &'a [f32],
    target: &'a [f32],
    train_steps: u64,
    threads: usize,
}

impl PassCtx<'_> {
    /// The loss normalisers of `bt` (`points`: its counterfactual-s0 points).
    fn batch_sums(&self, bt: &Batch, points: Option<&[f32]>) -> BatchSums {
        match &self.nets.agent {
            AgentNet::Cop(net) => net.batch_sums(bt, points),
            AgentNet::Rnn(_) => BatchSums {
                filled: bt.filled.iter().map(|&v| v as f64).sum(),
                ..BatchSums::default()
            },
        }
    }

    /// Forward, loss and backward of the shard's filled batch into `shard.grad`; shard `index`
    /// draws its message dropout from stream `index` of the update's dropout generator.
    fn pass(&self, shard: &mut Shard, index: usize, s0_cf_points: Option<&[f32]>) -> PassStats {
        let nets = self.nets;
        let dims = nets.dims;
        let bt = &shard.batch;
        let (b, n, t, a) = (bt.b, dims.n_agents, dims.episode_limit, dims.n_actions);
        let mut rng = ChaCha8Rng::seed_from_u64(
            stream_seed(self.cfg.seed, "fused-dropout") ^ self.train_steps,
        );
        if index > 0 {
            rng.set_stream(index as u64);
        }
        // Online and target unrolls (the target beside the online one when threads allow).
        {
            let (on, tg) = (&mut shard.online, &mut shard.target_ws);
            let (pp, tp) = (self.params, self.target);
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
        let q_on = shard.online.agent.q();
        let q_tg = shard.target_ws.agent.q();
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
            data: self.params,
        };
        let vt = View {
            layout: &nets.layout,
            data: self.target,
        };
        nets.mixer.forward(
            vp,
            &chosen,
            &bt.state[..tb * s_dim],
            &mut shard.online.mixer,
        );
        nets.mixer.forward(
            vt,
            &tmax,
            &bt.state[b * s_dim..],
            &mut shard.target_ws.mixer,
        );
        let q_tot = &shard.online.mixer.qtot;
        let target_tot = &shard.target_ws.mixer.qtot;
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
        let n_real = match bt.whole {
            Some(w) => w.filled as f32,
            None => bt.filled.iter().sum::<f32>(),
        }
        .max(1.0);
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
        shard.grad.resize(nets.layout.total(), 0.0);
        shard.grad.fill(0.0);
        let mut dchosen = vec![0f32; tb * n];
        nets.mixer.backward(
            vp,
            &nets.layout,
            &mut shard.grad,
            &chosen,
            &bt.state[..tb * s_dim],
            &mut shard.online.mixer,
            &dqtot,
            &mut dchosen,
        );
        let mut dq = vec![0f32; bt.steps() * b * n * a];
        for (row, &dc) in dchosen.iter().enumerate() {
            dq[row * a + bt.actions[row] as usize] = dc;
        }
        let mut aux = Vec::new();
        // The agent's backward with its large products split over the threads allowed.
        let grad = &mut shard.grad;
        let online = &mut shard.online.agent;
        let cf_ws = &mut shard.cf_unroll;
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
                if let (Some(pts), 1) = (s0_cf_points, horizon) {
                    if let Some(l) = net.counterfactual_s0(vp, bt, tape, pts) {
                        aux.push(("s0_cf".to_string(), l));
                    }
                }
                net.backward(vp, &nets.layout, grad, bt, tape, &dq, &mask);
                if let (Some(pts), true) = (s0_cf_points, horizon > 1) {
                    if let Some(l) =
                        net.counterfactual_s0_unroll(vp, &nets.layout, grad, bt, pts, cf_ws)
                    {
                        aux.push(("s0_cf".to_string(), l));
                    }
                }
            }
            _ => unreachable!("a tape of another network"),
        });
        PassStats {
            td_loss: td_loss as f64,
            q_mean: (q_sum / n_real) as f64,
            y_mean: (y_sum / n_real) as f64,
            aux,
            backward_s: t1.elapsed().as_secs_f64(),
        }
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
