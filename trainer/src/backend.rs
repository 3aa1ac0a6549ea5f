//! The learner backend of a run: the fused learner or the tch one, behind one interface for
//! the training loop (acting, updates, target updates, learning rate, checkpoints).

use crate::config::{BackendChoice, TrainConfig};
use crate::env::EnvDims;
use crate::fused::{FusedActor, FusedLearner};
use crate::learner::{Learner, LearnerError, TrainStats};
use crate::replay::{Episode, EpisodeBatch};
use crate::runner::{Actor, MethodActor};
use std::path::Path;
use tch::Device;

/// A run's learner.
#[allow(clippy::large_enum_variant)]
pub enum Backend {
    /// The fused (plain Rust) learner.
    Fused(Box<FusedLearner>),
    /// The tch (libtorch) learner.
    Tch(Box<Learner>),
}

impl Backend {
    /// The backend `cfg.learner.backend` resolves to for `cfg.method`, with fresh networks.
    /// The tch learner draws its initial parameters from torch's generator (seed it first);
    /// the fused one from the `fused-init` stream of `cfg.seed`.
    pub fn new(dims: EnvDims, cfg: &TrainConfig) -> Result<Self, LearnerError> {
        match cfg.learner.backend.resolve(cfg) {
            BackendChoice::Fused => Ok(Backend::Fused(Box::new(
                FusedLearner::new(dims, cfg).map_err(|e| LearnerError::Params(e.to_string()))?,
            ))),
            _ => Ok(Backend::Tch(Box::new(Learner::new(
                &dims,
                cfg,
                Device::Cpu,
            )?))),
        }
    }

    /// `fused` or `tch`.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Fused(_) => "fused",
            Backend::Tch(_) => "tch",
        }
    }

    /// The online network as a rollout actor.
    pub fn actor(&self) -> Box<dyn Actor + '_> {
        match self {
            Backend::Fused(l) => Box::new(FusedActor::new(&l.nets, &l.params)),
            Backend::Tch(l) => Box::new(MethodActor::new(
                l.online.method.as_ref(),
                l.dims(),
                Device::Cpu,
            )),
        }
    }

    /// One gradient step on `eps`.
    pub fn train_step(&mut self, dims: EnvDims, eps: &[&Episode]) -> TrainStats {
        match self {
            Backend::Fused(l) => l.train_step(eps),
            Backend::Tch(l) => l.train_step(&EpisodeBatch::from_episodes(dims, eps, Device::Cpu)),
        }
    }

    /// The learning rate of the next steps.
    pub fn set_lr(&mut self, lr: f64) {
        match self {
            Backend::Fused(l) => l.set_lr(lr),
            Backend::Tch(l) => l.opt.set_lr(lr),
        }
    }

    /// Copies the online parameters into the target network.
    pub fn update_target(&mut self) -> Result<(), LearnerError> {
        match self {
            Backend::Fused(l) => {
                l.update_target();
                Ok(())
            }
            Backend::Tch(l) => l.update_target(),
        }
    }

    /// Training steps taken.
    pub fn train_steps(&self) -> u64 {
        match self {
            Backend::Fused(l) => l.train_steps,
            Backend::Tch(l) => l.train_steps,
        }
    }

    /// Writes the checkpoint tensors (one format for both backends).
    pub fn save_params(&self, path: &Path) -> Result<(), LearnerError> {
        match self {
            Backend::Fused(l) => l
                .save_params(path)
                .map_err(|e| LearnerError::Params(e.to_string())),
            Backend::Tch(l) => l.save_params(path),
        }
    }

    /// Loads checkpoint tensors written by either backend.
    pub fn load_params(&mut self, path: &Path) -> Result<(), LearnerError> {
        match self {
            Backend::Fused(l) => l
                .load_params(path)
                .map_err(|e| LearnerError::Params(e.to_string())),
            Backend::Tch(l) => l.load_params(path),
        }
    }
}
