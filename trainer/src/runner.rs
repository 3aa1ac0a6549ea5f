//! Parallel rollouts: `K` worlds stepped together, all agents of all worlds evaluated by the
//! method in one batched call per step, epsilon-greedy over available actions.

use crate::env::{EnvDims, EnvError, MarlEnv};
#[cfg(feature = "torch")]
use crate::methods::{Method, StepInputs};
use crate::replay::Episode;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
#[cfg(feature = "torch")]
use tch::{Device, Kind, Tensor};

/// How actions are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Policy {
    /// Greedy (test and evaluation): argmax over available actions, lowest index on ties.
    Greedy,
    /// Epsilon-greedy: with probability `eps` a uniformly random available action.
    EpsGreedy(f64),
}

/// Per-episode extra numbers collected during a rollout.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RolloutExtra {
    /// Sum of the method's step metric (e.g. COP squared error) over the episode.
    pub metric_sum: f64,
    /// Its count.
    pub metric_count: f64,
}

/// One step's inputs for `k` worlds, flat and row-major (world-major, then agent), as the
/// tensors of [`StepInputs`].
#[derive(Clone, Copy, Debug)]
pub struct StepData<'a> {
    /// Worlds.
    pub k: usize,
    /// Time step index.
    pub t: usize,
    /// Observations `[k, N, O]`.
    pub obs: &'a [f32],
    /// One-hot previous actions `[k, N, A]` (zero at t = 0).
    pub last_action: &'a [f32],
    /// Available actions `[k, N, A]` (0/1).
    pub avail: &'a [u8],
    /// Global states `[k, S]`.
    pub state: &'a [f32],
    /// True egocentric states `[k, N, E]`.
    pub ego: &'a [f32],
    /// Unit visibility `[k, N, U]` (0/1).
    pub vis: &'a [u8],
    /// Positions `[k, N, 2]`.
    pub pos: &'a [f32],
    /// Alive agents `[k, N]` (0/1).
    pub alive: &'a [u8],
}

/// What chooses actions in a rollout: the agent network of a learner backend, one step at a
/// time for all agents of `k` worlds.
pub trait Actor {
    /// Starts `k` episodes from their egocentric initial states `[k, N, E]`.
    fn begin(&mut self, k: usize, ego_s0: &[f32]);
    /// One step: writes Q values `[k, N, A]` into `q`; returns the method's step metric
    /// `(sum, count)` if it has one (e.g. the COP's squared error over alive agents).
    fn step(&mut self, inp: &StepData<'_>, q: &mut Vec<f32>) -> Option<(f64, f64)>;
}

/// A tch [`Method`] as an [`Actor`] (no gradients recorded; feature `torch`).
#[cfg(feature = "torch")]
pub struct MethodActor<'a> {
    method: &'a dyn Method,
    device: Device,
    dims: EnvDims,
    carry: Vec<Tensor>,
}

#[cfg(feature = "torch")]
impl<'a> MethodActor<'a> {
    /// Wraps `method` for worlds of `dims` on `device`.
    pub fn new(method: &'a dyn Method, dims: EnvDims, device: Device) -> Self {
        MethodActor {
            method,
            device,
            dims,
            carry: Vec::new(),
        }
    }
}

#[cfg(feature = "torch")]
impl Actor for MethodActor<'_> {
    fn begin(&mut self, k: usize, ego_s0: &[f32]) {
        let d = self.dims;
        let s0 = Tensor::from_slice(ego_s0)
            .reshape([k as i64, d.n_agents as i64, d.ego_dim as i64])
            .to_device(self.device);
        self.carry = tch::no_grad(|| self.method.initial_carry(&s0));
    }

    fn step(&mut self, x: &StepData<'_>, q: &mut Vec<f32>) -> Option<(f64, f64)> {
        let d = self.dims;
        let (k, n, a) = (x.k as i64, d.n_agents as i64, d.n_actions as i64);
        let dev = self.device;
        let f = |v: &[f32], shape: &[i64]| Tensor::from_slice(v).reshape(shape).to_device(dev);
        let u = |v: &[u8], shape: &[i64], kind: Kind| {
            Tensor::from_slice(v)
                .reshape(shape)
                .to_kind(kind)
                .to_device(dev)
        };
        let inp = StepInputs {
            obs: f(x.obs, &[k, n, -1]),
            last_action: f(x.last_action, &[k, n, a]),
            avail: u(x.avail, &[k, n, a], Kind::Bool),
            state: f(x.state, &[k, -1]),
            ego: f(x.ego, &[k, n, -1]),
            vis: u(x.vis, &[k, n, -1], Kind::Float),
            pos: f(x.pos, &[k, n, 2]),
            alive: u(x.alive, &[k, n], Kind::Float),
            t: x.t as i64,
        };
        let out = tch::no_grad(|| self.method.step(&inp, &self.carry));
        let metric = self.method.step_metric(&out, &inp);
        *q = Vec::<f32>::try_from(out.q.to_kind(Kind::Float).flatten(0, -1))
            .expect("q values to host");
        self.carry = out.carry;
        metric
    }
}

/// `K` environments rolled out in lockstep.
pub struct Runner {
    envs: Vec<Box<dyn MarlEnv>>,
    dims: EnvDims,
}

/// Argmax over available actions (lowest index wins ties); `None` when nothing is available.
pub fn greedy_action(q: &[f32], avail: &[bool]) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (a, (&v, &ok)) in q.iter().zip(avail).enumerate() {
        if ok && best.is_none_or(|b| v > q[b]) {
            best = Some(a);
        }
    }
    best
}

impl Runner {
    /// A runner over these environments (all with the same dims).
    pub fn new(envs: Vec<Box<dyn MarlEnv>>) -> Result<Self, EnvError> {
        let dims = envs
            .first()
            .ok_or_else(|| EnvError::Setup("no environments".into()))?
            .dims();
        if envs.iter().any(|e| e.dims() != dims) {
            return Err(EnvError::Setup("environments differ in dims".into()));
        }
        Ok(Runner { envs, dims })
    }

    /// Sizes of the environments.
    pub fn dims(&self) -> EnvDims {
        self.dims
    }

    /// Number of parallel environments.
    pub fn n_envs(&self) -> usize {
        self.envs.len()
    }

    /// Runs one episode in each of the first `seeds.len()` environments (reset with those
    /// seeds) with a tch method on the CPU and returns them in seed order. `rng` draws
    /// exploration only. Feature `torch`; [`Runner::run_actor`] takes any [`Actor`].
    #[cfg(feature = "torch")]
    pub fn run(
        &mut self,
        method: &dyn Method,
        seeds: &[u64],
        policy: Policy,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<(Episode, RolloutExtra)>, EnvError> {
        let mut actor = MethodActor::new(method, self.dims, Device::Cpu);
        self.run_actor(&mut actor, seeds, policy, rng)
    }

    /// [`Runner::run`] with any [`Actor`] choosing the actions.
    pub fn run_actor(
        &mut self,
        actor: &mut dyn Actor,
        seeds: &[u64],
        policy: Policy,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<(Episode, RolloutExtra)>, EnvError> {
        assert!(
            seeds.len() <= self.envs.len(),
            "more seeds than environments"
        );
        let d = self.dims;
        let k = seeds.len();
        let envs = &mut self.envs[..k];
        envs.par_iter_mut()
            .zip(seeds.par_iter())
            .try_for_each(|(e, &s)| e.reset(s))?;
        let mut eps: Vec<Episode> = (0..k).map(|_| Episode::empty(&d)).collect();
        let mut extra = vec![RolloutExtra::default(); k];
        let mut active = vec![true; k];
        for (e, ep) in envs.iter().zip(eps.iter_mut()) {
            for i in 0..d.n_agents {
                e.ego_s0_into(i, &mut ep.ego_s0[i * d.ego_dim..(i + 1) * d.ego_dim]);
            }
        }
        let (n, a) = (d.n_agents, d.n_actions);
        let ego_s0: Vec<f32> = eps.iter().flat_map(|e| e.ego_s0.iter().copied()).collect();
        actor.begin(k, &ego_s0);
        let mut last_actions = vec![usize::MAX; k * n];
        let mut q: Vec<f32> = Vec::new();
        let mut buf = StepBuf::default();
        for t in 0..d.episode_limit {
            // Record step t of every active episode.
            envs.par_iter_mut()
                .zip(eps.par_iter_mut())
                .zip(active.par_iter())
                .for_each(|((e, ep), &on)| {
                    if on {
                        record_step(e.as_ref(), ep, t, &d);
                    }
                });
            buf.gather(&d, &eps, t, &last_actions);
            let metric = actor.step(&buf.view(k, t), &mut q);
            if let Some((s, c)) = metric {
                // Batched metric: attribute to the active episodes evenly by count.
                let n_on = active.iter().filter(|&&x| x).count().max(1) as f64;
                for (x, &on) in extra.iter_mut().zip(&active) {
                    if on {
                        x.metric_sum += s / n_on;
                        x.metric_count += c / n_on;
                    }
                }
            }
            let mut joint = vec![0usize; k * n];
            for w in 0..k {
                if !active[w] {
                    continue;
                }
                let ep = &eps[w];
                for i in 0..n {
                    let off = (t * n + i) * a;
                    let avail: Vec<bool> = ep.avail[off..off + a].iter().map(|&x| x != 0).collect();
                    let qi = &q[(w * n + i) * a..(w * n + i + 1) * a];
                    let greedy = greedy_action(qi, &avail).unwrap_or(0);
                    let act = match policy {
                        Policy::Greedy => greedy,
                        Policy::EpsGreedy(e) => {
                            if rng.random::<f64>() < e {
                                let choices: Vec<usize> = (0..a).filter(|&x| avail[x]).collect();
                                if choices.is_empty() {
                                    0
                                } else {
                                    choices[rng.random_range(0..choices.len())]
                                }
                            } else {
                                greedy
                            }
                        }
                    };
                    joint[w * n + i] = act;
                }
            }
            let results: Vec<Option<Result<_, EnvError>>> = envs
                .par_iter_mut()
                .zip(active.par_iter())
                .enumerate()
                .map(|(w, (e, &on))| on.then(|| e.step(&joint[w * n..(w + 1) * n])))
                .collect();
            for (w, r) in results.into_iter().enumerate() {
                let Some(r) = r else { continue };
                let r = r?;
                let ep = &mut eps[w];
                for i in 0..n {
                    ep.actions[t * n + i] = joint[w * n + i] as u16;
                    last_actions[w * n + i] = joint[w * n + i];
                }
                ep.reward[t] = r.reward;
                ep.filled[t] = 1;
                ep.len = t + 1;
                let timeout = r.timeout || (t + 1 == d.episode_limit && !r.done);
                ep.terminated[t] = u8::from(r.done && !timeout);
                if r.done || t + 1 == d.episode_limit {
                    ep.won = r.won;
                    ep.timeout = timeout;
                    record_step(envs[w].as_ref(), ep, t + 1, &d);
                    active[w] = false;
                }
            }
            if !active.iter().any(|&x| x) {
                break;
            }
        }
        Ok(eps.into_iter().zip(extra).collect())
    }
}

/// Step `t`'s inputs of the episodes being recorded, gathered into flat buffers (reused
/// across steps).
#[derive(Debug, Default)]
struct StepBuf {
    obs: Vec<f32>,
    last_action: Vec<f32>,
    avail: Vec<u8>,
    state: Vec<f32>,
    ego: Vec<f32>,
    vis: Vec<u8>,
    pos: Vec<f32>,
    alive: Vec<u8>,
}

impl StepBuf {
    fn gather(&mut self, d: &EnvDims, eps: &[Episode], t: usize, last_actions: &[usize]) {
        let n = d.n_agents;
        fn take<T: Copy>(
            dst: &mut Vec<T>,
            eps: &[Episode],
            f: impl Fn(&Episode) -> &[T],
            t: usize,
            per: usize,
        ) {
            dst.clear();
            for e in eps {
                dst.extend_from_slice(&f(e)[t * per..(t + 1) * per]);
            }
        }
        take(&mut self.obs, eps, |e| &e.obs, t, n * d.obs_dim);
        take(&mut self.state, eps, |e| &e.state, t, d.state_dim);
        take(&mut self.ego, eps, |e| &e.ego, t, n * d.ego_dim);
        take(&mut self.pos, eps, |e| &e.pos, t, n * 2);
        take(&mut self.avail, eps, |e| &e.avail, t, n * d.n_actions);
        take(&mut self.vis, eps, |e| &e.vis, t, n * d.n_units);
        take(&mut self.alive, eps, |e| &e.alive, t, n);
        self.last_action.clear();
        self.last_action.resize(eps.len() * n * d.n_actions, 0.0);
        for (j, &act) in last_actions.iter().enumerate() {
            if act != usize::MAX {
                self.last_action[j * d.n_actions + act] = 1.0;
            }
        }
    }

    fn view(&self, k: usize, t: usize) -> StepData<'_> {
        StepData {
            k,
            t,
            obs: &self.obs,
            last_action: &self.last_action,
            avail: &self.avail,
            state: &self.state,
            ego: &self.ego,
            vis: &self.vis,
            pos: &self.pos,
            alive: &self.alive,
        }
    }
}

/// Writes step `t`'s observations, state, masks and positions of `e` into `ep`.
fn record_step(e: &dyn MarlEnv, ep: &mut Episode, t: usize, d: &EnvDims) {
    let n = d.n_agents;
    let mut avail = vec![false; d.n_actions];
    let mut vis = vec![false; d.n_units];
    for i in 0..n {
        let r = t * n + i;
        e.obs_into(i, &mut ep.obs[r * d.obs_dim..(r + 1) * d.obs_dim]);
        e.ego_state_into(i, &mut ep.ego[r * d.ego_dim..(r + 1) * d.ego_dim]);
        e.avail_into(i, &mut avail);
        for (dst, &v) in ep.avail[r * d.n_actions..(r + 1) * d.n_actions]
            .iter_mut()
            .zip(&avail)
        {
            *dst = u8::from(v);
        }
        e.visibility_into(i, &mut vis);
        for (dst, &v) in ep.vis[r * d.n_units..(r + 1) * d.n_units]
            .iter_mut()
            .zip(&vis)
        {
            *dst = u8::from(v);
        }
        ep.alive[r] = u8::from(e.alive(i));
    }
    e.state_into(&mut ep.state[t * d.state_dim..(t + 1) * d.state_dim]);
    e.positions_into(&mut ep.pos[t * n * 2..(t + 1) * n * 2]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use crate::env::ToyEnv;
    use crate::fused::{FusedActor, FusedLearner};
    use rand::SeedableRng;

    #[test]
    fn greedy_respects_availability_and_ties() {
        assert_eq!(
            greedy_action(&[1.0, 5.0, 5.0], &[true, true, true]),
            Some(1)
        );
        assert_eq!(
            greedy_action(&[1.0, 5.0, 0.0], &[true, false, true]),
            Some(0)
        );
        assert_eq!(greedy_action(&[1.0], &[false]), None);
    }

    #[test]
    fn rollouts_fill_episodes_consistently() {
        let envs: Vec<Box<dyn MarlEnv>> = (0..3)
            .map(|_| Box::new(ToyEnv::new(3, 4, 6)) as _)
            .collect();
        let mut r = Runner::new(envs).unwrap();
        let l = FusedLearner::new(r.dims(), &TrainConfig::default()).unwrap();
        let mut actor = FusedActor::new(&l.nets, &l.params);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let out = r
            .run_actor(&mut actor, &[1, 2, 3], Policy::EpsGreedy(0.5), &mut rng)
            .unwrap();
        assert_eq!(out.len(), 3);
        for (ep, _) in &out {
            assert!(ep.len >= 1 && ep.len <= 6);
            assert_eq!(ep.filled.iter().map(|&x| x as usize).sum::<usize>(), ep.len);
            for t in 0..ep.len {
                for i in 0..3 {
                    let a = ep.actions[t * 3 + i] as usize;
                    assert_eq!(
                        ep.avail[(t * 3 + i) * 4 + a],
                        1,
                        "chosen action must be available"
                    );
                }
            }
            // Terminal flag only on the last real transition, never on a timeout.
            let terms: usize = ep.terminated.iter().map(|&x| x as usize).sum();
            assert_eq!(terms, usize::from(!ep.timeout));
        }
        // Same seeds and RNG: same episodes.
        let mut rng2 = ChaCha8Rng::seed_from_u64(5);
        let again = r
            .run_actor(&mut actor, &[1, 2, 3], Policy::EpsGreedy(0.5), &mut rng2)
            .unwrap();
        assert_eq!(out[0].0, again[0].0);
    }
}
