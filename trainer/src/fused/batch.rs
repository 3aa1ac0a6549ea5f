//! A replay batch laid out time-major for the fused learner: the `R = B * N` agent rows of
//! step `t` are contiguous (row `(t * B + b) * N + i`), so one GEMM covers a whole step and
//! one more covers every step at once.

use crate::env::EnvDims;
use crate::replay::Episode;
use crate::runner::StepData;

/// `B` padded episodes, time-major. Per-step fields have `T + 1` steps, per-transition ones `T`.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Episodes.
    pub b: usize,
    /// Agents.
    pub n: usize,
    /// Transitions per episode (the time limit `T`).
    pub t: usize,
    /// Sizes.
    pub dims: Option<EnvDims>,
    /// Observations `[(T+1) B N, O]`.
    pub obs: Vec<f32>,
    /// One-hot previous actions `[(T+1) B N, A]` (zero at t = 0).
    pub last_action: Vec<f32>,
    /// Available actions `[(T+1) B N, A]`.
    pub avail: Vec<bool>,
    /// Actions `[T B N]`.
    pub actions: Vec<u16>,
    /// Global states `[(T+1) B, S]`.
    pub state: Vec<f32>,
    /// True egocentric states `[(T+1) B N, E]`.
    pub ego: Vec<f32>,
    /// Egocentric initial states `[B N, E]`.
    pub ego_s0: Vec<f32>,
    /// Positions `[(T+1) B N, 2]`.
    pub pos: Vec<f32>,
    /// Alive `[(T+1) B N]` (0/1).
    pub alive: Vec<f32>,
    /// The world's unit visibility `[(T+1) B N, U]` (0/1; a loss input, never a network input).
    pub vis: Vec<f32>,
    /// Rewards `[T B]`.
    pub reward: Vec<f32>,
    /// Terminated `[T B]` (0/1).
    pub terminated: Vec<f32>,
    /// Real transitions `[T B]` (0/1).
    pub filled: Vec<f32>,
    /// When this batch is one shard of a larger one (the fused learner's data-parallel update,
    /// [`crate::fused::FusedLearner::set_threads`]): the larger batch's loss normalisers, which
    /// every shard divides by so that the shards' gradients add up to the larger batch's.
    /// `None`: this batch is the whole batch (each loss normalises by its own sums).
    pub whole: Option<BatchSums>,
}

/// The sums over a batch that normalise the losses (each loss takes `max(1, sum)` or its
/// own variant of it). Shards of one batch add theirs up ([`BatchSums::add`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BatchSums {
    /// Real transitions (`filled`): the TD loss.
    pub filled: f64,
    /// The step mask ([`Batch::step_mask`]): COP's LOP and state losses.
    pub mask: f64,
    /// COP's local-consistency loss: the in-sight and the out-of-sight weights.
    pub local_seen: f64,
    /// See `local_seen`.
    pub local_unseen: f64,
    /// COP's counterfactual-s0 loss: the sum of its mask.
    pub s0_cf: f64,
}

impl BatchSums {
    /// Adds `o`'s sums to these.
    pub fn add(&mut self, o: &BatchSums) {
        self.filled += o.filled;
        self.mask += o.mask;
        self.local_seen += o.local_seen;
        self.local_unseen += o.local_unseen;
        self.s0_cf += o.s0_cf;
    }
}

impl Batch {
    /// Rows per step (`B N`).
    pub fn rows(&self) -> usize {
        self.b * self.n
    }

    /// Steps (`T + 1`).
    pub fn steps(&self) -> usize {
        self.t + 1
    }

    /// The sizes (panics on a default batch).
    pub fn dims(&self) -> EnvDims {
        self.dims.expect("a batch built from episodes")
    }

    /// Fills this batch from episodes (buffers are reused across calls of the same shape).
    pub fn fill(&mut self, dims: EnvDims, eps: &[&Episode]) {
        let (b, n, t) = (eps.len(), dims.n_agents, dims.episode_limit);
        let (o, a, s, e) = (dims.obs_dim, dims.n_actions, dims.state_dim, dims.ego_dim);
        let t1 = t + 1;
        self.b = b;
        self.n = n;
        self.t = t;
        self.dims = Some(dims);
        self.whole = None;
        let resize = |v: &mut Vec<f32>, len: usize| {
            v.clear();
            v.resize(len, 0.0);
        };
        resize(&mut self.obs, t1 * b * n * o);
        resize(&mut self.last_action, t1 * b * n * a);
        resize(&mut self.state, t1 * b * s);
        resize(&mut self.ego, t1 * b * n * e);
        resize(&mut self.ego_s0, b * n * e);
        resize(&mut self.pos, t1 * b * n * 2);
        resize(&mut self.alive, t1 * b * n);
        let u = dims.n_units;
        resize(&mut self.vis, t1 * b * n * u);
        resize(&mut self.reward, t * b);
        resize(&mut self.terminated, t * b);
        resize(&mut self.filled, t * b);
        self.avail.clear();
        self.avail.resize(t1 * b * n * a, false);
        self.actions.clear();
        self.actions.resize(t * b * n, 0);
        for (bi, ep) in eps.iter().enumerate() {
            self.ego_s0[bi * n * e..(bi + 1) * n * e].copy_from_slice(&ep.ego_s0);
            for step in 0..t1 {
                let row = (step * b + bi) * n; // first agent row of (step, bi)
                let src = step * n;
                self.obs[row * o..(row + n) * o].copy_from_slice(&ep.obs[src * o..(src + n) * o]);
                self.ego[row * e..(row + n) * e].copy_from_slice(&ep.ego[src * e..(src + n) * e]);
                self.pos[row * 2..(row + n) * 2].copy_from_slice(&ep.pos[src * 2..(src + n) * 2]);
                for k in 0..n * a {
                    self.avail[row * a + k] = ep.avail[src * a + k] != 0;
                }
                for i in 0..n {
                    self.alive[row + i] = f32::from(ep.alive[src + i]);
                }
                for k in 0..n * u {
                    self.vis[row * u + k] = f32::from(ep.vis[src * u + k]);
                }
                let sr = step * b + bi;
                self.state[sr * s..(sr + 1) * s]
                    .copy_from_slice(&ep.state[step * s..(step + 1) * s]);
                if step > 0 {
                    for i in 0..n {
                        let act = ep.actions[(step - 1) * n + i] as usize;
                        self.last_action[(row + i) * a + act] = 1.0;
                    }
                }
                if step < t {
                    for i in 0..n {
                        self.actions[row + i] = ep.actions[step * n + i];
                    }
                    self.reward[sr] = ep.reward[step];
                    self.terminated[sr] = f32::from(ep.terminated[step]);
                    self.filled[sr] = f32::from(ep.filled[step]);
                }
            }
        }
    }

    /// A one-step batch (`T = 0`) of `k` worlds from a rollout step (rows `w N + i`).
    pub fn fill_step(&mut self, dims: EnvDims, x: &StepData<'_>, ego_s0: &[f32]) {
        self.b = x.k;
        self.n = dims.n_agents;
        self.t = 0;
        self.dims = Some(dims);
        self.whole = None;
        let copy = |dst: &mut Vec<f32>, src: &[f32]| {
            dst.clear();
            dst.extend_from_slice(src);
        };
        copy(&mut self.obs, x.obs);
        copy(&mut self.last_action, x.last_action);
        copy(&mut self.state, x.state);
        copy(&mut self.ego, x.ego);
        copy(&mut self.ego_s0, ego_s0);
        copy(&mut self.pos, x.pos);
        self.alive.clear();
        self.alive.extend(x.alive.iter().map(|&v| f32::from(v)));
        self.vis.clear();
        self.vis.extend(x.vis.iter().map(|&v| f32::from(v)));
        self.avail.clear();
        self.avail.extend(x.avail.iter().map(|&v| v != 0));
        self.actions.clear();
        self.reward.clear();
        self.terminated.clear();
        self.filled.clear();
    }

    /// The first `steps` steps of this batch (`steps - 1` transitions; `1 <= steps <= T + 1`)
    /// written into `out` (its buffers reused): the unroll of the multi-step counterfactual-s0
    /// loss.
    pub fn head_into(&self, steps: usize, out: &mut Batch) {
        assert!((1..=self.steps()).contains(&steps), "head of {steps} steps");
        let (r, b) = (self.rows(), self.b);
        let cut = |dst: &mut Vec<f32>, src: &[f32], rows: usize| {
            let w = if src.is_empty() { 0 } else { src.len() / rows };
            dst.clear();
            dst.extend_from_slice(&src[..(steps * rows * w).min(src.len())]);
        };
        let tr = self.steps() * r;
        cut(&mut out.obs, &self.obs, tr);
        cut(&mut out.last_action, &self.last_action, tr);
        cut(&mut out.ego, &self.ego, tr);
        cut(&mut out.pos, &self.pos, tr);
        cut(&mut out.alive, &self.alive, tr);
        cut(&mut out.vis, &self.vis, tr);
        cut(&mut out.state, &self.state, self.steps() * b);
        let per_step = |v: usize| v / self.steps().max(1);
        out.avail.clear();
        out.avail
            .extend_from_slice(&self.avail[..steps * per_step(self.avail.len())]);
        let tt = self.t.max(1);
        let keep = steps - 1;
        out.actions.clear();
        out.actions
            .extend_from_slice(&self.actions[..keep * (self.actions.len() / tt)]);
        for (dst, src) in [
            (&mut out.reward, &self.reward),
            (&mut out.terminated, &self.terminated),
            (&mut out.filled, &self.filled),
        ] {
            dst.clear();
            dst.extend_from_slice(&src[..keep * (src.len() / tt)]);
        }
        out.ego_s0.clear();
        out.ego_s0.extend_from_slice(&self.ego_s0);
        out.b = self.b;
        out.n = self.n;
        out.t = keep;
        out.dims = self.dims;
        out.whole = None;
    }

    /// `[(T+1) B N]`: agent alive at a real step (step t is real iff `t <= len`: step 0 iff
    /// transition 0 is real, step t > 0 iff transition t - 1 is).
    pub fn step_mask(&self) -> Vec<f32> {
        let (b, n) = (self.b, self.n);
        let mut m = vec![0f32; self.steps() * b * n];
        for step in 0..self.steps() {
            for bi in 0..b {
                let valid = self.filled[step.saturating_sub(1) * b + bi];
                for i in 0..n {
                    let r = (step * b + bi) * n + i;
                    m[r] = self.alive[r] * valid;
                }
            }
        }
        m
    }
}
