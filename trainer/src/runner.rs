//! Parallel rollouts: `K` worlds stepped together, all agents of all worlds evaluated by the
//! method in one batched call per step, epsilon-greedy over available actions.

use crate::env::{EnvDims, EnvError, MarlEnv};
use crate::methods::{Method, StepInputs};
use crate::replay::Episode;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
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

/// `K` environments rolled out in lockstep.
pub struct Runner {
    envs: Vec<Box<dyn MarlEnv>>,
    dims: EnvDims,
    device: Device,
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
    pub fn new(envs: Vec<Box<dyn MarlEnv>>, device: Device) -> Result<Self, EnvError> {
        let dims = envs
            .first()
            .ok_or_else(|| EnvError::Setup("no environments".into()))?
            .dims();
        if envs.iter().any(|e| e.dims() != dims) {
            return Err(EnvError::Setup("environments differ in dims".into()));
        }
        Ok(Runner { envs, dims, device })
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
    /// seeds) and returns them in seed order. `rng` draws exploration only.
    pub fn run(
        &mut self,
        method: &dyn Method,
        seeds: &[u64],
        policy: Policy,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<(Episode, RolloutExtra)>, EnvError> {
        assert!(
            seeds.len() <= self.envs.len(),
            "more seeds than environments"
        );
        let d = self.dims;
        let device = self.device;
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
        let ego_s0 = Tensor::from_slice(
            &eps.iter()
                .flat_map(|e| e.ego_s0.clone())
                .collect::<Vec<f32>>(),
        )
        .reshape([k as i64, n as i64, d.ego_dim as i64])
        .to_device(device);
        let mut carry = tch::no_grad(|| method.initial_carry(&ego_s0));
        let mut last_actions = vec![usize::MAX; k * n];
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
            let inp = step_inputs(&d, device, &eps, t, &last_actions);
            let out = tch::no_grad(|| method.step(&inp, &carry));
            if let Some((s, c)) = method.step_metric(&out, &inp) {
                // Batched metric: attribute to the active episodes evenly by count.
                let n_on = active.iter().filter(|&&x| x).count().max(1) as f64;
                for (x, &on) in extra.iter_mut().zip(&active) {
                    if on {
                        x.metric_sum += s / n_on;
                        x.metric_count += c / n_on;
                    }
                }
            }
            let q: Vec<f32> = Vec::<f32>::try_from(out.q.to_kind(Kind::Float).flatten(0, -1))
                .expect("q values to host");
            carry = out.carry;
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

/// Step `t`'s inputs of the episodes being recorded, with their last actions.
fn step_inputs(
    d: &EnvDims,
    dev: Device,
    eps: &[Episode],
    t: usize,
    last_actions: &[usize],
) -> StepInputs {
    {
        let (k, n, a) = (eps.len() as i64, d.n_agents as i64, d.n_actions as i64);
        let gather_f = |f: &dyn Fn(&Episode) -> &[f32], per: usize| -> Vec<f32> {
            eps.iter()
                .flat_map(|e| f(e)[t * per..(t + 1) * per].iter().copied())
                .collect()
        };
        let gather_u = |f: &dyn Fn(&Episode) -> &[u8], per: usize| -> Vec<u8> {
            eps.iter()
                .flat_map(|e| f(e)[t * per..(t + 1) * per].iter().copied())
                .collect()
        };
        let nn_ = d.n_agents;
        let obs = Tensor::from_slice(&gather_f(&|e| &e.obs, nn_ * d.obs_dim)).reshape([k, n, -1]);
        let state = Tensor::from_slice(&gather_f(&|e| &e.state, d.state_dim)).reshape([k, -1]);
        let ego = Tensor::from_slice(&gather_f(&|e| &e.ego, nn_ * d.ego_dim)).reshape([k, n, -1]);
        let pos = Tensor::from_slice(&gather_f(&|e| &e.pos, nn_ * 2)).reshape([k, n, 2]);
        let avail = Tensor::from_slice(&gather_u(&|e| &e.avail, nn_ * d.n_actions))
            .reshape([k, n, a])
            .to_kind(Kind::Bool);
        let vis = Tensor::from_slice(&gather_u(&|e| &e.vis, nn_ * d.n_units))
            .reshape([k, n, -1])
            .to_kind(Kind::Float);
        let alive = Tensor::from_slice(&gather_u(&|e| &e.alive, nn_))
            .reshape([k, n])
            .to_kind(Kind::Float);
        let mut la = vec![0f32; (k * n * a) as usize];
        for (j, &act) in last_actions.iter().enumerate() {
            if act != usize::MAX {
                la[j * d.n_actions + act] = 1.0;
            }
        }
        let last_action = Tensor::from_slice(&la).reshape([k, n, a]);
        StepInputs {
            obs: obs.to_device(dev),
            last_action: last_action.to_device(dev),
            avail: avail.to_device(dev),
            state: state.to_device(dev),
            ego: ego.to_device(dev),
            vis: vis.to_device(dev),
            pos: pos.to_device(dev),
            alive: alive.to_device(dev),
            t: t as i64,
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
    use crate::learner::Nets;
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
        tch::manual_seed(0);
        let envs: Vec<Box<dyn MarlEnv>> = (0..3)
            .map(|_| Box::new(ToyEnv::new(3, 4, 6)) as _)
            .collect();
        let mut r = Runner::new(envs, Device::Cpu).unwrap();
        let nets = Nets::new(&r.dims(), &TrainConfig::default(), Device::Cpu).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let out = r
            .run(
                nets.method.as_ref(),
                &[1, 2, 3],
                Policy::EpsGreedy(0.5),
                &mut rng,
            )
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
            .run(
                nets.method.as_ref(),
                &[1, 2, 3],
                Policy::EpsGreedy(0.5),
                &mut rng2,
            )
            .unwrap();
        assert_eq!(out[0].0, again[0].0);
    }
}
