//! The shared learner: online and target networks (method + QMIX mixer), double-Q targets,
//! the masked TD loss (one-step or TD(lambda) targets) plus the method's auxiliary losses,
//! global grad-norm clipping and Adam (implemented here so its state is checkpointed exactly).
//!
//! The tch learner itself is built with the cargo feature `torch`; [`TrainStats`] and
//! [`LearnerError`] are shared with the fused learner and always built.

use crate::methods::MethodError;
#[cfg(feature = "torch")]
use crate::{
    config::TrainConfig,
    env::EnvDims,
    methods::{self, Method, StepInputs},
    mixer::QmixMixer,
    replay::EpisodeBatch,
};
#[cfg(feature = "torch")]
use std::path::Path;
#[cfg(feature = "torch")]
use tch::{nn, Device, Kind, Tensor};

/// How to get the tch learner into a build that lacks it (the end of [`LearnerError::NeedsTorch`]).
pub const TORCH_FIX: &str = "rebuild with `--features torch` (`cargo build --release -p trainer \
--features torch`, libtorch from scripts/setup-torch.sh; see docs/TRAINER.md)";

/// Errors of the learner.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The method could not be built.
    #[error(transparent)]
    Method(#[from] MethodError),
    /// A libtorch call failed (file I/O of parameters, shapes of a loaded file...).
    #[cfg(feature = "torch")]
    #[error("torch: {0}")]
    Torch(#[from] tch::TchError),
    /// What was asked for needs the tch learner, and this build has no `torch` feature (the
    /// message names what and the fix, [`TORCH_FIX`]).
    #[error("{0} needs the tch learner, which this build does not include: {fix}", fix = TORCH_FIX)]
    NeedsTorch(String),
    /// The requested device cannot be used (`--device cuda` without a usable GPU, or with the
    /// fused learner).
    #[error("{0}")]
    Device(String),
    /// A parameter file does not match the networks.
    #[error("parameter file: {0}")]
    Params(String),
}

/// Statistics of one training step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainStats {
    /// Total loss.
    pub loss: f64,
    /// Masked TD loss.
    pub td_loss: f64,
    /// Named auxiliary losses (weighted).
    pub aux: Vec<(String, f64)>,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Mean chosen Q_tot over real transitions.
    pub q_taken_mean: f64,
    /// Mean TD target over real transitions.
    pub target_mean: f64,
}

#[cfg(feature = "torch")]
/// One method with its mixer: the online or the target network.
pub struct Nets {
    /// The parameters.
    pub vs: nn::VarStore,
    /// The agent network.
    pub method: Box<dyn Method>,
    /// The QMIX mixer.
    pub mixer: QmixMixer,
}

#[cfg(feature = "torch")]
impl Nets {
    /// Builds method `cfg.method` and a mixer on `device`.
    pub fn new(dims: &EnvDims, cfg: &TrainConfig, device: Device) -> Result<Self, LearnerError> {
        let vs = nn::VarStore::new(device);
        let method = methods::build(&cfg.method, &(vs.root() / "agent"), dims, cfg)?;
        let mixer = QmixMixer::new(
            &(vs.root() / "mixer"),
            dims.n_agents as i64,
            dims.state_dim as i64,
            &cfg.mixer,
        );
        Ok(Nets { vs, method, mixer })
    }

    /// Per-agent Q values `[B, T+1, N, A]` over a batch, and the method's aux tensors per step.
    pub fn unroll(&self, batch: &EpisodeBatch) -> (Tensor, Vec<Vec<Tensor>>) {
        let mut carry = self.method.initial_carry(&batch.ego_s0);
        let mut qs = Vec::with_capacity(batch.steps() as usize);
        let mut aux = Vec::with_capacity(batch.steps() as usize);
        for t in 0..batch.steps() {
            let out = self.method.step(&StepInputs::from_batch(batch, t), &carry);
            qs.push(out.q);
            carry = out.carry;
            aux.push(out.aux);
        }
        (Tensor::stack(&qs, 1), aux)
    }

    /// Parameters sorted by name (a deterministic order for the optimiser and files).
    pub fn named_params(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
}

#[cfg(feature = "torch")]
/// Adam with PyTorch's update rule and bias correction; state kept per parameter by name.
#[derive(Debug)]
pub struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Steps taken.
    pub steps: u64,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

#[cfg(feature = "torch")]
impl Adam {
    /// Zero state for `params`.
    pub fn new(params: &[(String, Tensor)], lr: f64, beta1: f64, beta2: f64, eps: f64) -> Self {
        let zeros = || params.iter().map(|(_, p)| p.zeros_like()).collect();
        Adam {
            lr,
            beta1,
            beta2,
            eps,
            steps: 0,
            m: zeros(),
            v: zeros(),
        }
    }

    /// Sets the learning rate of the next steps (the moment estimates are kept).
    pub fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Applies one update from the gradients of `params` (same order as at creation).
    pub fn step(&mut self, params: &[(String, Tensor)]) {
        self.steps += 1;
        let bc1 = 1.0 - self.beta1.powi(self.steps as i32);
        let bc2 = 1.0 - self.beta2.powi(self.steps as i32);
        tch::no_grad(|| {
            for (i, (_, p)) in params.iter().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let m = &mut self.m[i];
                let v = &mut self.v[i];
                let _ = m.g_mul_scalar_(self.beta1);
                let _ = m.g_add_(&(&g * (1.0 - self.beta1)));
                let _ = v.g_mul_scalar_(self.beta2);
                let _ = v.g_add_(&(&g * &g * (1.0 - self.beta2)));
                let denom = v.sqrt() / bc2.sqrt() + self.eps;
                let upd = &*m / denom * (self.lr / bc1);
                let mut p = p.shallow_clone();
                let _ = p.g_sub_(&upd);
            }
        });
    }

    /// The state as named tensors (`adam.m.NAME`, `adam.v.NAME`).
    pub fn named_state(&self, params: &[(String, Tensor)]) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (i, (n, _)) in params.iter().enumerate() {
            out.push((format!("adam.m.{n}"), self.m[i].shallow_clone()));
            out.push((format!("adam.v.{n}"), self.v[i].shallow_clone()));
        }
        out
    }
}

#[cfg(feature = "torch")]
/// Sets every gradient to zero (or leaves undefined ones).
fn zero_grads(params: &[(String, Tensor)]) {
    for (_, p) in params {
        let mut g = p.grad();
        if g.defined() {
            let _ = g.zero_();
        }
    }
}

#[cfg(feature = "torch")]
/// Scales all gradients so their global L2 norm is at most `max`; returns the norm before.
pub fn clip_global_grad_norm(params: &[(String, Tensor)], max: f64) -> f64 {
    let grads: Vec<Tensor> = params
        .iter()
        .map(|(_, p)| p.grad())
        .filter(|g| g.defined())
        .collect();
    if grads.is_empty() {
        return 0.0;
    }
    let sq: Vec<Tensor> = grads.iter().map(|g| g.square().sum(Kind::Float)).collect();
    let total = Tensor::stack(&sq, 0)
        .sum(Kind::Float)
        .sqrt()
        .double_value(&[]);
    let coef = max / (total + 1e-6);
    if coef < 1.0 {
        tch::no_grad(|| {
            for g in &grads {
                let mut g = g.shallow_clone();
                let _ = g.g_mul_scalar_(coef);
            }
        });
    }
    total
}

#[cfg(feature = "torch")]
/// TD targets over `[B, T]` tensors: `reward_t`, `not_done_t` (0 where the transition ends
/// the episode without bootstrapping), `next_value_t` (the target network's value of the state
/// after step t) and `next_filled_t` (1 where step t + 1 is a real step of the same episode).
///
/// `lambda = 0` gives one-step targets `r_t + gamma not_done_t next_value_t`; otherwise
/// `y_t = r_t + gamma not_done_t [(1 - lambda) next_value_t + lambda y_{t+1}]`, with
/// `y_{t+1}` replaced by `next_value_t` where step t + 1 is not real (the episode's end).
pub fn lambda_targets(
    reward: &Tensor,
    not_done: &Tensor,
    next_value: &Tensor,
    next_filled: &Tensor,
    gamma: f64,
    lambda: f64,
) -> Tensor {
    if lambda == 0.0 {
        return reward + gamma * not_done * next_value;
    }
    let t = reward.size()[1];
    // Built backwards: `out.last()` is y_{t+1}.
    let mut out: Vec<Tensor> = Vec::with_capacity(t as usize);
    for i in (0..t).rev() {
        let nv = next_value.select(1, i);
        let mix = match out.last() {
            Some(y_next) => &nv + next_filled.select(1, i) * lambda * (y_next - &nv),
            None => nv,
        };
        out.push(reward.select(1, i) + gamma * not_done.select(1, i) * mix);
    }
    out.reverse();
    Tensor::stack(&out, 1)
}

#[cfg(feature = "torch")]
/// The learner: online and target networks and the optimiser.
pub struct Learner {
    /// Online networks.
    pub online: Nets,
    /// Target networks.
    pub target: Nets,
    /// Optimiser.
    pub opt: Adam,
    params: Vec<(String, Tensor)>,
    cfg: TrainConfig,
    dims: EnvDims,
    /// Training steps taken.
    pub train_steps: u64,
}

#[cfg(feature = "torch")]
impl Learner {
    /// Fresh networks (target = online) for `dims` per `cfg`. Parameter initialisation draws
    /// from torch's generator: call `tch::manual_seed` first for reproducible runs.
    pub fn new(dims: &EnvDims, cfg: &TrainConfig, device: Device) -> Result<Self, LearnerError> {
        let online = Nets::new(dims, cfg, device)?;
        let mut target = Nets::new(dims, cfg, device)?;
        target.vs.copy(&online.vs)?;
        target.vs.freeze();
        let params = online.named_params();
        let l = &cfg.learner;
        let opt = Adam::new(&params, l.lr, l.adam_beta1, l.adam_beta2, l.adam_eps);
        Ok(Learner {
            online,
            target,
            opt,
            params,
            cfg: cfg.clone(),
            dims: *dims,
            train_steps: 0,
        })
    }

    /// The environment sizes the networks were built for.
    pub fn dims(&self) -> EnvDims {
        self.dims
    }

    /// Copies the online parameters into the target networks.
    pub fn update_target(&mut self) -> Result<(), LearnerError> {
        self.target.vs.copy(&self.online.vs)?;
        Ok(())
    }

    /// The loss of a batch: `(total, td, aux, q_taken_mean, target_mean)`.
    fn loss(
        &self,
        batch: &EpisodeBatch,
    ) -> (Tensor, Tensor, Vec<(&'static str, Tensor)>, f64, f64) {
        let t = batch.dims.episode_limit as i64;
        let gamma = self.cfg.learner.gamma;
        let (q_all, aux) = self.online.unroll(batch);
        // Q of the actions taken at t = 0..T-1: [B, T, N].
        let chosen = q_all
            .narrow(1, 0, t)
            .gather(3, &batch.actions.unsqueeze(3), false)
            .squeeze_dim(3);
        let target_max = tch::no_grad(|| {
            let (tq, _) = self.target.unroll(batch);
            let next_avail = batch.avail.narrow(1, 1, t);
            let tq_next = tq.narrow(1, 1, t);
            if self.cfg.learner.double_q {
                let online_next = q_all
                    .detach()
                    .narrow(1, 1, t)
                    .masked_fill(&next_avail.logical_not(), -1e9);
                let best = online_next.argmax(3, true);
                tq_next.gather(3, &best, false).squeeze_dim(3)
            } else {
                tq_next
                    .masked_fill(&next_avail.logical_not(), -1e9)
                    .amax([3], false)
            }
        });
        let q_tot = self
            .online
            .mixer
            .forward(&chosen, &batch.state.narrow(1, 0, t));
        let target_tot = tch::no_grad(|| {
            self.target
                .mixer
                .forward(&target_max, &batch.state.narrow(1, 1, t))
        });
        // Whether step t + 1 is a real transition of the same episode.
        let next_filled = Tensor::cat(
            &[
                batch.filled.narrow(1, 1, t - 1),
                batch.filled.narrow(1, 0, 1).zeros_like(),
            ],
            1,
        );
        let terminal: Tensor = if self.cfg.learner.bootstrap_timeouts {
            batch.terminated.shallow_clone()
        } else {
            // The last real transition of every episode is terminal.
            let not_next: Tensor = 1.0 - &next_filled;
            let last: Tensor = &batch.filled * not_next;
            last.maximum(&batch.terminated)
        };
        let not_done: Tensor = 1.0 - terminal;
        let y = lambda_targets(
            &batch.reward,
            &not_done,
            &target_tot,
            &next_filled,
            gamma,
            self.cfg.learner.td_lambda,
        );
        let mask = &batch.filled;
        let n_real = mask.sum(Kind::Float).clamp_min(1.0);
        let td = (&q_tot - y.detach()) * mask;
        let td_loss = td.square().sum(Kind::Float) / &n_real;
        let q_mean = ((&q_tot * mask).sum(Kind::Float) / &n_real).double_value(&[]);
        let y_mean = ((&y * mask).sum(Kind::Float) / &n_real).double_value(&[]);
        let aux_losses = self.online.method.aux_losses(&aux, batch);
        // A new tensor (not an in-place add on a shallow clone, which would also overwrite the
        // logged `td_loss`).
        let total = aux_losses
            .iter()
            .fold(&td_loss * 1.0, |acc, (_, l)| acc + l);
        (total, td_loss, aux_losses, q_mean, y_mean)
    }

    /// The loss of a batch without updating anything.
    pub fn eval_loss(&self, batch: &EpisodeBatch) -> f64 {
        self.loss(batch).0.double_value(&[])
    }

    /// One gradient step on `batch`.
    pub fn train_step(&mut self, batch: &EpisodeBatch) -> TrainStats {
        self.train_step_timed(batch).0
    }

    /// [`Learner::train_step`] with its wall time split: seconds of forward (both unrolls,
    /// mixers, loss), backward, and clipping + Adam.
    pub fn train_step_timed(&mut self, batch: &EpisodeBatch) -> (TrainStats, [f64; 3]) {
        let t0 = std::time::Instant::now();
        zero_grads(&self.params);
        let (total, td, aux, q_taken_mean, target_mean) = self.loss(batch);
        let t1 = std::time::Instant::now();
        total.backward();
        let t2 = std::time::Instant::now();
        let grad_norm = clip_global_grad_norm(&self.params, self.cfg.learner.grad_norm_clip);
        self.opt.step(&self.params);
        let t3 = std::time::Instant::now();
        self.train_steps += 1;
        let secs = [
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            (t3 - t2).as_secs_f64(),
        ];
        let stats = TrainStats {
            loss: total.double_value(&[]),
            td_loss: td.double_value(&[]),
            aux: aux
                .into_iter()
                .map(|(n, l)| (n.to_string(), l.double_value(&[])))
                .collect(),
            grad_norm,
            q_taken_mean,
            target_mean,
        };
        (stats, secs)
    }

    /// Writes online, target and optimiser tensors to one safetensors file.
    pub fn save_params(&self, path: &Path) -> Result<(), LearnerError> {
        let mut all: Vec<(String, Tensor)> = self
            .params
            .iter()
            .map(|(n, p)| (format!("online.{n}"), p.shallow_clone()))
            .collect();
        for (n, p) in self.target.named_params() {
            all.push((format!("target.{n}"), p));
        }
        all.extend(self.opt.named_state(&self.params));
        all.push((
            "adam.steps".into(),
            Tensor::from_slice(&[self.opt.steps as i64]),
        ));
        all.push((
            "learner.train_steps".into(),
            Tensor::from_slice(&[self.train_steps as i64]),
        ));
        Tensor::write_safetensors(&all, path)?;
        Ok(())
    }

    /// Loads a file written by [`Learner::save_params`] into these networks.
    pub fn load_params(&mut self, path: &Path) -> Result<(), LearnerError> {
        let map: std::collections::HashMap<String, Tensor> =
            Tensor::read_safetensors(path)?.into_iter().collect();
        let get = |k: &str| {
            map.get(k)
                .ok_or_else(|| LearnerError::Params(format!("missing tensor {k}")))
        };
        let copy_into = |dst: &Tensor, src: &Tensor, k: &str| -> Result<(), LearnerError> {
            if dst.size() != src.size() {
                return Err(LearnerError::Params(format!(
                    "{k}: shape {:?} in file, {:?} in network",
                    src.size(),
                    dst.size()
                )));
            }
            tch::no_grad(|| dst.shallow_clone().copy_(src));
            Ok(())
        };
        for (n, p) in &self.params {
            copy_into(p, get(&format!("online.{n}"))?, n)?;
        }
        for (n, p) in self.target.named_params() {
            copy_into(&p, get(&format!("target.{n}"))?, &n)?;
        }
        for (i, (n, _)) in self.params.iter().enumerate() {
            copy_into(&self.opt.m[i], get(&format!("adam.m.{n}"))?, n)?;
            copy_into(&self.opt.v[i], get(&format!("adam.v.{n}"))?, n)?;
        }
        self.opt.steps = get("adam.steps")?.int64_value(&[0]) as u64;
        self.train_steps = get("learner.train_steps")?.int64_value(&[0]) as u64;
        Ok(())
    }

    /// Loads only the online networks from a [`Learner::save_params`] file (for evaluation).
    pub fn load_online(nets: &Nets, path: &Path) -> Result<(), LearnerError> {
        let map: std::collections::HashMap<String, Tensor> =
            Tensor::read_safetensors(path)?.into_iter().collect();
        for (n, p) in nets.named_params() {
            let src = map
                .get(&format!("online.{n}"))
                .ok_or_else(|| LearnerError::Params(format!("missing tensor online.{n}")))?;
            if src.size() != p.size() {
                return Err(LearnerError::Params(format!("online.{n}: shape mismatch")));
            }
            tch::no_grad(|| p.shallow_clone().copy_(src));
        }
        Ok(())
    }
}

#[cfg(all(test, feature = "torch"))]
mod tests {
    use super::lambda_targets;
    use tch::Tensor;

    fn t2(rows: &[&[f32]]) -> Tensor {
        let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
        Tensor::from_slice(&flat).reshape([rows.len() as i64, rows[0].len() as i64])
    }

    fn rows(x: &Tensor) -> Vec<Vec<f32>> {
        let (b, t) = (x.size()[0], x.size()[1]);
        (0..b)
            .map(|i| (0..t).map(|j| x.double_value(&[i, j]) as f32).collect())
            .collect()
    }

    fn close(a: &[Vec<f32>], b: &[Vec<f32>]) -> bool {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .all(|(x, y)| (x - y).abs() < 1e-5)
    }

    // Episode 0: three real steps, the third terminates. Episode 1: two real steps, then a
    // padded step; its second step ends by the time limit (bootstrapped).
    fn batch() -> [Tensor; 4] {
        [
            t2(&[&[1.0, 0.5, 2.0], &[0.0, 1.0, 9.0]]), // reward
            t2(&[&[1.0, 1.0, 0.0], &[1.0, 1.0, 1.0]]), // not_done
            t2(&[&[3.0, 4.0, 7.0], &[2.0, 6.0, 8.0]]), // next_value
            t2(&[&[1.0, 1.0, 0.0], &[1.0, 0.0, 0.0]]), // next_filled
        ]
    }

    #[test]
    fn lambda_zero_is_the_one_step_target() {
        let [r, nd, nv, nf] = batch();
        let y = rows(&lambda_targets(&r, &nd, &nv, &nf, 0.5, 0.0));
        let want = vec![vec![2.5, 2.5, 2.0], vec![1.0, 4.0, 13.0]];
        assert!(close(&y, &want), "{y:?}");
    }

    #[test]
    fn lambda_targets_match_the_recursion_by_hand() {
        let [r, nd, nv, nf] = batch();
        let (g, l) = (0.5_f32, 0.6_f32);
        let y = rows(&lambda_targets(&r, &nd, &nv, &nf, g as f64, l as f64));
        // Episode 0, backwards: y2 = 2 (terminal); y1 = 0.5 + g (0.4 * 4 + 0.6 * y2);
        // y0 = 1 + g (0.4 * 3 + 0.6 * y1).
        let y2 = 2.0;
        let y1 = 0.5 + g * ((1.0 - l) * 4.0 + l * y2);
        let y0 = 1.0 + g * ((1.0 - l) * 3.0 + l * y1);
        // Episode 1: its last real step (1) bootstraps from next_value 6 alone; step 0 mixes.
        let e1 = 1.0 + g * 6.0;
        let e0 = g * ((1.0 - l) * 2.0 + l * e1);
        assert!(close(&y[..1], &[vec![y0, y1, y2]]), "{y:?}");
        assert!(close(&[y[1][..2].to_vec()], &[vec![e0, e1]]), "{:?}", y[1]);
    }

    #[test]
    fn lambda_one_is_the_discounted_return_bootstrapped_at_the_end() {
        let [r, nd, nv, nf] = batch();
        let y = rows(&lambda_targets(&r, &nd, &nv, &nf, 0.5, 1.0));
        // Episode 0: 1 + 0.5 * 0.5 + 0.25 * 2; episode 1: 0 + 0.5 * (1 + 0.5 * 6).
        assert!((y[0][0] - 1.75).abs() < 1e-6, "{y:?}");
        assert!((y[1][0] - 2.0).abs() < 1e-6, "{y:?}");
    }
}
