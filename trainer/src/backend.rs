//! The learner backend of a run: the fused learner or the tch one, behind one interface for
//! the training loop (acting, updates, target updates, learning rate, checkpoints).
//!
//! The tch learner is built with the cargo feature `torch`; without it [`Backend::check`] (and
//! [`Backend::new`]) turn every request for it (`learner.backend = "tch"`, a method only tch
//! implements, `learner.device = "cuda"`) into [`LearnerError::NeedsTorch`], which names the fix.

use crate::config::{BackendChoice, DeviceChoice, TrainConfig};
use crate::env::EnvDims;
use crate::fused::{FusedActor, FusedLearner};
use crate::learner::{LearnerError, TrainStats};
use crate::replay::Episode;
use crate::runner::Actor;
use std::path::Path;
#[cfg(feature = "torch")]
use {
    crate::config::InitChoice, crate::learner::Learner, crate::replay::EpisodeBatch,
    crate::runner::MethodActor, tch::Device,
};

/// A run's learner.
#[allow(clippy::large_enum_variant)]
pub enum Backend {
    /// The fused (plain Rust) learner.
    Fused(Box<FusedLearner>),
    /// The tch (libtorch) learner (feature `torch`), on its device.
    #[cfg(feature = "torch")]
    Tch(Box<Learner>),
}

/// Why `cfg` needs the tch learner, if it does (the subject of [`LearnerError::NeedsTorch`]).
pub fn why_tch(cfg: &TrainConfig) -> Option<String> {
    if cfg.learner.backend.resolve(cfg) != BackendChoice::Tch {
        return None;
    }
    Some(if cfg.learner.backend == BackendChoice::Tch {
        "learner.backend = \"tch\" (--backend tch)".to_string()
    } else if cfg.learner.device == DeviceChoice::Cuda {
        "learner.device = \"cuda\" (--device cuda)".to_string()
    } else {
        crate::fused::unsupported(cfg).unwrap_or_else(|| format!("method '{}'", cfg.method))
    })
}

/// The tch device of `d`: `cuda` only where libtorch finds a CUDA device
/// (`tch::Cuda::is_available()`), else an error saying why not and what to do.
#[cfg(feature = "torch")]
pub fn tch_device(d: DeviceChoice) -> Result<Device, LearnerError> {
    match d {
        DeviceChoice::Cpu => Ok(Device::Cpu),
        DeviceChoice::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        DeviceChoice::Cuda => Err(LearnerError::Device(if cfg!(feature = "cuda") {
            "--device cuda: libtorch finds no CUDA device (tch::Cuda::is_available() is false: \
             no GPU or no NVIDIA driver here); use --device cpu"
                .into()
        } else {
            "--device cuda: this build does not link libtorch_cuda, so libtorch finds no CUDA \
             device (tch::Cuda::is_available() is false): rebuild with `--features cuda` \
             (docs/TRAINER.md) on a machine with a GPU, or use --device cpu"
                .into()
        })),
    }
}

/// Checks that `device` can be used by an evaluation or export, without building anything:
/// `cpu` always, `cuda` per [`tch_device`] (an error without the feature `torch`).
pub fn check_device(device: DeviceChoice) -> Result<(), LearnerError> {
    match device {
        DeviceChoice::Cpu => Ok(()),
        #[cfg(feature = "torch")]
        DeviceChoice::Cuda => tch_device(device).map(|_| ()),
        #[cfg(not(feature = "torch"))]
        DeviceChoice::Cuda => Err(LearnerError::NeedsTorch("--device cuda".into())),
    }
}

/// `learner.init = "fused"` for the tch learner: the fused learner's fresh networks (the
/// `fused-init` stream of `cfg.seed`; target = online, Adam state zero) written to a temporary
/// checkpoint file and loaded into `l`, the one parameter format both backends read.
#[cfg(feature = "torch")]
fn load_fused_init(l: &mut Learner, dims: EnvDims, cfg: &TrainConfig) -> Result<(), LearnerError> {
    // The networks do not depend on the options only tch implements (a longer
    // counterfactual-s0 unroll), so build them without those.
    let mut fc = cfg.clone();
    fc.learner.backend = BackendChoice::Fused;
    fc.learner.device = DeviceChoice::Cpu;
    fc.aux.s0_cf_horizon = 1;
    if let Some(why) = crate::fused::unsupported(&fc) {
        return Err(LearnerError::Params(format!(
            "learner.init = \"fused\": the fused learner has no initialisation for {why}"
        )));
    }
    let f = FusedLearner::new(dims, &fc).map_err(|e| LearnerError::Params(e.to_string()))?;
    let dir = std::env::temp_dir();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let path = dir.join(format!(
        "cop-fused-init-{}-{nanos}.safetensors",
        std::process::id()
    ));
    let res = f
        .save_params(&path)
        .map_err(|e| LearnerError::Params(e.to_string()))
        .and_then(|_| l.load_params(&path));
    let _ = std::fs::remove_file(&path);
    res
}

impl Backend {
    /// Fails where `cfg` asks for the tch learner and this build lacks it, or for a device that
    /// cannot be used; `Backend::new` would fail the same way (this builds nothing).
    pub fn check(cfg: &TrainConfig) -> Result<(), LearnerError> {
        match cfg.learner.backend.resolve(cfg) {
            BackendChoice::Fused => {
                if cfg.learner.device == DeviceChoice::Cuda {
                    return Err(LearnerError::Device(
                        "learner.device = \"cuda\" (--device cuda) needs the tch learner: the \
                         fused learner runs on the CPU"
                            .into(),
                    ));
                }
                Ok(())
            }
            #[cfg(feature = "torch")]
            _ => tch_device(cfg.learner.device).map(|_| ()),
            #[cfg(not(feature = "torch"))]
            _ => Err(LearnerError::NeedsTorch(
                why_tch(cfg).unwrap_or_else(|| "this config".into()),
            )),
        }
    }

    /// The backend `cfg.learner.backend` resolves to for `cfg.method`, with fresh networks.
    /// The tch learner draws its initial parameters from torch's generator (seed it first);
    /// the fused one from the `fused-init` stream of `cfg.seed`.
    pub fn new(dims: EnvDims, cfg: &TrainConfig) -> Result<Self, LearnerError> {
        Self::check(cfg)?;
        match cfg.learner.backend.resolve(cfg) {
            BackendChoice::Fused => Ok(Backend::Fused(Box::new(
                FusedLearner::new(dims, cfg).map_err(|e| LearnerError::Params(e.to_string()))?,
            ))),
            #[cfg(feature = "torch")]
            _ => {
                let mut l = Learner::new(&dims, cfg, tch_device(cfg.learner.device)?)?;
                if cfg.learner.init == InitChoice::Fused {
                    load_fused_init(&mut l, dims, cfg)?;
                }
                Ok(Backend::Tch(Box::new(l)))
            }
            #[cfg(not(feature = "torch"))]
            _ => unreachable!("Backend::check refuses the tch learner without the feature"),
        }
    }

    /// `fused` or `tch`.
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Fused(_) => "fused",
            #[cfg(feature = "torch")]
            Backend::Tch(_) => "tch",
        }
    }

    /// The online network as a rollout actor.
    pub fn actor(&self) -> Box<dyn Actor + '_> {
        match self {
            Backend::Fused(l) => Box::new(FusedActor::new(&l.nets, &l.params)),
            #[cfg(feature = "torch")]
            Backend::Tch(l) => Box::new(MethodActor::new(
                l.online.method.as_ref(),
                l.dims(),
                l.online.vs.device(),
            )),
        }
    }

    /// One gradient step on `eps`.
    pub fn train_step(&mut self, dims: EnvDims, eps: &[&Episode]) -> TrainStats {
        #[cfg(not(feature = "torch"))]
        let _ = dims;
        match self {
            Backend::Fused(l) => l.train_step(eps),
            #[cfg(feature = "torch")]
            Backend::Tch(l) => {
                let device = l.online.vs.device();
                l.train_step(&EpisodeBatch::from_episodes(dims, eps, device))
            }
        }
    }

    /// Threads of the fused learner's updates ([`FusedLearner::set_threads`]; the tch learner
    /// takes torch's thread count, `tch::set_num_threads`).
    pub fn set_threads(&mut self, threads: usize) {
        match self {
            Backend::Fused(l) => l.set_threads(threads),
            #[cfg(feature = "torch")]
            Backend::Tch(_) => {}
        }
    }

    /// The learning rate of the next steps.
    pub fn set_lr(&mut self, lr: f64) {
        match self {
            Backend::Fused(l) => l.set_lr(lr),
            #[cfg(feature = "torch")]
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
            #[cfg(feature = "torch")]
            Backend::Tch(l) => l.update_target(),
        }
    }

    /// Training steps taken.
    pub fn train_steps(&self) -> u64 {
        match self {
            Backend::Fused(l) => l.train_steps,
            #[cfg(feature = "torch")]
            Backend::Tch(l) => l.train_steps,
        }
    }

    /// Writes the checkpoint tensors (one format for both backends).
    pub fn save_params(&self, path: &Path) -> Result<(), LearnerError> {
        match self {
            Backend::Fused(l) => l
                .save_params(path)
                .map_err(|e| LearnerError::Params(e.to_string())),
            #[cfg(feature = "torch")]
            Backend::Tch(l) => l.save_params(path),
        }
    }

    /// Loads checkpoint tensors written by either backend.
    pub fn load_params(&mut self, path: &Path) -> Result<(), LearnerError> {
        match self {
            Backend::Fused(l) => l
                .load_params(path)
                .map_err(|e| LearnerError::Params(e.to_string())),
            #[cfg(feature = "torch")]
            Backend::Tch(l) => l.load_params(path),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(method: &str, backend: BackendChoice, device: DeviceChoice) -> TrainConfig {
        let mut c = TrainConfig {
            method: method.into(),
            ..TrainConfig::default()
        };
        c.learner.backend = backend;
        c.learner.device = device;
        c
    }

    #[test]
    fn the_fused_learner_needs_no_torch_and_only_tch_does() {
        use BackendChoice::*;
        use DeviceChoice::*;
        for m in crate::fused::FUSED_METHODS {
            assert!(why_tch(&cfg(m, Auto, Cpu)).is_none(), "{m}");
            assert!(Backend::check(&cfg(m, Fused, Cpu)).is_ok(), "{m}");
        }
        let e = Backend::check(&cfg("cop", Fused, Cuda)).unwrap_err();
        assert!(
            e.to_string().contains("fused learner runs on the CPU"),
            "{e}"
        );
        let w = why_tch(&cfg("tarmac", Auto, Cpu)).unwrap();
        assert!(w.contains("method 'tarmac'"), "{w}");
        assert!(why_tch(&cfg("qmix", Tch, Cpu))
            .unwrap()
            .contains("--backend tch"));
        assert!(why_tch(&cfg("qmix", Auto, Cuda))
            .unwrap()
            .contains("--device cuda"));
        #[cfg(not(feature = "torch"))]
        for c in [
            cfg("tarmac", Auto, Cpu),
            cfg("qmix", Tch, Cpu),
            cfg("qmix", Auto, Cuda),
        ] {
            let e = Backend::check(&c).unwrap_err();
            assert!(matches!(e, LearnerError::NeedsTorch(_)), "{e:?}");
            assert!(e.to_string().contains("--features torch"), "{e}");
        }
        #[cfg(feature = "torch")]
        assert!(Backend::check(&cfg("tarmac", Auto, Cpu)).is_ok());
        // A counterfactual-s0 horizon beyond the first step runs on the fused learner, except
        // with message dropout (tch's alone).
        let mut c = cfg("cop", Auto, Cpu);
        c.aux.w_s0_counterfactual = 1.0;
        c.aux.s0_cf_horizon = 20;
        assert!(why_tch(&c).is_none());
        c.cop.message_dropout = 0.5;
        let w = why_tch(&c).unwrap();
        assert!(w.contains("aux.s0_cf_horizon = 20"), "{w}");
        c.aux.w_s0_counterfactual = 0.0;
        assert!(why_tch(&c).is_none(), "the horizon of a loss that is off");
    }

    #[cfg(feature = "torch")]
    #[test]
    fn fused_init_gives_the_tch_learner_the_fused_networks() {
        use rand::SeedableRng;
        let mut c = cfg("cop", BackendChoice::Tch, DeviceChoice::Cpu);
        c.seed = 5;
        c.learner.init = InitChoice::Fused;
        let make = crate::sim::factory(&c.map, &c.laydown).unwrap();
        let envs = (0..3).map(|w| make(w).unwrap()).collect();
        let mut runner = crate::runner::Runner::new(envs).unwrap();
        let dims = runner.dims();
        let mut tch_l = Backend::new(dims, &c).unwrap();
        let mut fc = c.clone();
        fc.learner.backend = BackendChoice::Fused;
        let mut fused_l = Backend::new(dims, &fc).unwrap();
        assert_eq!((tch_l.name(), fused_l.name()), ("tch", "fused"));
        // Every tensor of the two checkpoints is equal.
        let dir = tempfile::tempdir().unwrap();
        let (pt, pf) = (dir.path().join("t"), dir.path().join("f"));
        tch_l.save_params(&pt).unwrap();
        fused_l.save_params(&pf).unwrap();
        let read = |p: &Path| -> std::collections::BTreeMap<String, Vec<f64>> {
            tch::Tensor::read_safetensors(p)
                .unwrap()
                .into_iter()
                .map(|(n, t)| {
                    let v = Vec::<f64>::try_from(t.to_kind(tch::Kind::Double).flatten(0, -1));
                    (n, v.unwrap())
                })
                .collect()
        };
        let (a, b) = (read(&pt), read(&pf));
        assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
        assert!(a.len() > 20);
        assert_eq!(a, b);
        // ... unlike the native tch initialisation.
        c.learner.init = InitChoice::Native;
        Backend::new(dims, &c).unwrap().save_params(&pt).unwrap();
        assert_ne!(read(&pt), b);
        // So the first update on one batch agrees to float rounding.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let eps = runner
            .run_actor(
                fused_l.actor().as_mut(),
                &[31, 32, 33],
                crate::runner::Policy::EpsGreedy(1.0),
                &mut rng,
            )
            .unwrap();
        let refs: Vec<&Episode> = eps.iter().map(|(e, _)| e).collect();
        let (st, sf) = (
            tch_l.train_step(dims, &refs),
            fused_l.train_step(dims, &refs),
        );
        let close = |x: f64, y: f64| (x - y).abs() <= 1e-4 * x.abs().max(y.abs()).max(1e-3);
        assert!(close(st.loss, sf.loss), "{} vs {}", st.loss, sf.loss);
        assert!(
            close(st.grad_norm, sf.grad_norm),
            "{} vs {}",
            st.grad_norm,
            sf.grad_norm
        );
    }

    #[cfg(feature = "torch")]
    #[test]
    fn fused_init_is_refused_for_a_method_without_one() {
        let mut c = cfg("tarmac", BackendChoice::Tch, DeviceChoice::Cpu);
        c.learner.init = InitChoice::Fused;
        let dims = crate::export::world_dims(firmware_sim::world::MapId::O1B10VsR1);
        let e = Backend::new(dims, &c).err().expect("refused").to_string();
        assert!(e.contains("learner.init") && e.contains("tarmac"), "{e}");
    }

    #[cfg(feature = "torch")]
    #[test]
    fn cuda_is_refused_with_the_reason_where_libtorch_finds_none() {
        if tch::Cuda::is_available() {
            assert_eq!(tch_device(DeviceChoice::Cuda).unwrap(), Device::Cuda(0));
            return;
        }
        let e = tch_device(DeviceChoice::Cuda).unwrap_err();
        assert!(matches!(e, LearnerError::Device(_)), "{e:?}");
        assert!(e.to_string().contains("is_available() is false"), "{e}");
        assert_eq!(tch_device(DeviceChoice::Cpu).unwrap(), Device::Cpu);
        assert!(Backend::check(&cfg("cop", BackendChoice::Tch, DeviceChoice::Cuda)).is_err());
        assert!(check_device(DeviceChoice::Cuda).is_err());
    }
}
