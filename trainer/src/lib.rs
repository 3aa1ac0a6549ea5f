//! The COP toolkit's trainer: one QMIX-family learner (recurrent agents with shared
//! parameters, a QMIX mixer, an episode replay buffer, epsilon-greedy exploration, a target
//! network, double Q, a masked TD loss) whose agent network is chosen by a [`methods::Method`].
//!
//! Two learners implement it: the fused one ([`fused`], plain Rust; COP, QMIX and QMIX_wState),
//! always built, and the tch one ([`learner`]'s `Learner`, libtorch; every method, including the
//! baselines QMIX-Att, TarMAC, NDQ and MASIA) behind the cargo feature `torch`, which needs
//! libtorch 2.13.0: run `scripts/setup-torch.sh` (see `docs/TRAINER.md`).
#![deny(missing_docs)]

pub mod backend;
pub mod bench;
pub mod config;
pub mod env;
pub mod eval;
pub mod export;
pub mod fused;
pub mod gptq;
pub mod learner;
pub mod methods;
#[cfg(feature = "torch")]
pub mod mixer;
pub mod plot;
pub mod replay;
pub mod runner;
pub mod seeds;
pub mod sim;
pub mod sweep;
pub mod train;

#[cfg(all(test, feature = "torch"))]
mod tch_smoke {
    use tch::{nn, nn::Module, Device, Kind, Tensor};

    #[test]
    fn libtorch_links_and_computes_gradients() {
        let vs = nn::VarStore::new(Device::Cpu);
        let lin = nn::linear(vs.root(), 3, 1, Default::default());
        let x = Tensor::ones([4, 3], (Kind::Float, Device::Cpu));
        let y = lin.forward(&x).sum(Kind::Float);
        y.backward();
        let g = lin.ws.grad();
        assert_eq!(g.size(), vec![1, 3]);
        // d(sum_b w.x_b + b)/dw = sum_b x_b = 4 for every weight.
        assert!((g - 4.0).abs().max().double_value(&[]) < 1e-6);
    }
}
