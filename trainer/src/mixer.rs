//! The QMIX mixer: `Q_tot = elu(q . |W1(s)| + b1(s)) . |W2(s)| + V(s)` with 2-layer
//! hypernetworks from the global state.

use crate::config::MixerConfig;
use crate::methods::linear;
use tch::{nn, nn::Module, Tensor};

/// QMIX's monotonic mixing network.
#[derive(Debug)]
pub struct QmixMixer {
    hyper_w1: nn::Sequential,
    hyper_w2: nn::Sequential,
    hyper_b1: nn::Linear,
    v: nn::Sequential,
    n_agents: i64,
    embed: i64,
}

impl QmixMixer {
    /// Creates the parameters under `p` for `n_agents` agents and a state of `state_dim`.
    pub fn new(p: &nn::Path, n_agents: i64, state_dim: i64, cfg: &MixerConfig) -> Self {
        let (e, hh) = (cfg.embed, cfg.hypernet_hidden);
        QmixMixer {
            hyper_w1: nn::seq()
                .add(linear(p / "hyper_w1_0", state_dim, hh))
                .add_fn(|x| x.relu())
                .add(linear(p / "hyper_w1_2", hh, e * n_agents)),
            hyper_w2: nn::seq()
                .add(linear(p / "hyper_w2_0", state_dim, hh))
                .add_fn(|x| x.relu())
                .add(linear(p / "hyper_w2_2", hh, e)),
            hyper_b1: linear(p / "hyper_b1", state_dim, e),
            v: nn::seq()
                .add(linear(p / "v_0", state_dim, e))
                .add_fn(|x| x.relu())
                .add(linear(p / "v_2", e, 1)),
            n_agents,
            embed: e,
        }
    }

    /// Mixes `qs: [B, T, N]` with `states: [B, T, S]` into `Q_tot: [B, T]`.
    pub fn forward(&self, qs: &Tensor, states: &Tensor) -> Tensor {
        let (b, t) = (qs.size()[0], qs.size()[1]);
        let bs = b * t;
        let s = states.reshape([bs, -1]);
        let q = qs.reshape([bs, 1, self.n_agents]);
        let w1 = self
            .hyper_w1
            .forward(&s)
            .abs()
            .reshape([bs, self.n_agents, self.embed]);
        let b1 = self.hyper_b1.forward(&s).reshape([bs, 1, self.embed]);
        let hidden = (q.bmm(&w1) + b1).elu();
        let w2 = self.hyper_w2.forward(&s).abs().reshape([bs, self.embed, 1]);
        let v = self.v.forward(&s).reshape([bs, 1, 1]);
        (hidden.bmm(&w2) + v).reshape([b, t])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn mixing_is_monotonic_in_every_agent_q() {
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let m = QmixMixer::new(&vs.root(), 3, 5, &MixerConfig::default());
        let qs = Tensor::randn([2, 4, 3], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let s = Tensor::randn([2, 4, 5], (Kind::Float, Device::Cpu));
        let y = m.forward(&qs, &s);
        assert_eq!(y.size(), vec![2, 4]);
        y.sum(Kind::Float).backward();
        // dQ_tot/dq_i >= 0 everywhere (abs weights, ELU is increasing).
        assert!(qs.grad().min().double_value(&[]) >= 0.0);
    }
}
