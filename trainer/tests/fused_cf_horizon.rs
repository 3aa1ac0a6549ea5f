//! The fused learner's multi-step counterfactual-s0 loss (`aux.s0_cf_horizon > 1`,
//! `CopNet::counterfactual_s0_unroll`) against the tch method's
//! (`CopAgent::counterfactual_s0_loss`) on the same parameters, episodes and points: the loss
//! value and every parameter's gradient, with the radio on so the clean-sender link masks,
//! the attention and the straight-through messages are in play (feature `torch`).
#![cfg(feature = "torch")]

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{nn, Device, Kind, Tensor};
use trainer::config::TrainConfig;
use trainer::fused::batch::Batch;
use trainer::fused::cop::CfUnroll;
use trainer::fused::learner::AgentNet;
use trainer::fused::params::View;
use trainer::fused::{FusedActor, FusedLearner};
use trainer::methods::cop::CopAgent;
use trainer::replay::{Episode, EpisodeBatch};
use trainer::runner::{Policy, Runner};

fn norm(v: &[f32]) -> f64 {
    v.iter()
        .map(|&x| (x as f64) * (x as f64))
        .sum::<f64>()
        .sqrt()
}

fn check(horizon: u32) {
    tch::set_num_threads(1);
    let mut cfg = TrainConfig {
        method: "cop".into(),
        ..TrainConfig::default()
    };
    cfg.aux.w_s0_counterfactual = 1.0;
    cfg.aux.s0_cf_horizon = horizon;
    let make = trainer::sim::factory(&cfg.map, &cfg.laydown).unwrap();
    let envs = (0..4).map(|w| make(w).unwrap()).collect();
    let mut runner = Runner::new(envs).unwrap();
    let dims = runner.dims();
    let fused = FusedLearner::new(dims, &cfg).unwrap();
    let mut actor = FusedActor::new(&fused.nets, &fused.params);
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let eps: Vec<Episode> = runner
        .run_actor(
            &mut actor,
            &[31, 32, 33, 34],
            Policy::EpsGreedy(0.5),
            &mut rng,
        )
        .unwrap()
        .into_iter()
        .map(|(e, _)| e)
        .collect();
    drop(actor);
    let refs: Vec<&Episode> = eps.iter().collect();
    let AgentNet::Cop(net) = &fused.nets.agent else {
        panic!("a COP network")
    };
    let points = net
        .draw_s0_cf_points(refs.len(), &mut ChaCha8Rng::seed_from_u64(22))
        .expect("the loss is on");
    // Fused: the unroll's value and gradient.
    let mut bt = Batch::default();
    bt.fill(dims, &refs);
    let mut g = vec![0f32; fused.params.len()];
    let v = View {
        layout: &fused.nets.layout,
        data: &fused.params,
    };
    let mut ws = CfUnroll::default();
    let lf = net
        .counterfactual_s0_unroll(v, &fused.nets.layout, &mut g, &bt, &points, &mut ws)
        .expect("K > 1");
    // tch: the same parameters (through the checkpoint format both read), episodes and points.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.safetensors");
    fused.save_params(&path).unwrap();
    let mut vs = nn::VarStore::new(Device::Cpu);
    // The checkpoint's online networks are `online.agent.*`.
    let cop = CopAgent::new(&(vs.root() / "online" / "agent"), &dims, &cfg).unwrap();
    vs.load(&path).unwrap();
    let batch = EpisodeBatch::from_episodes(dims, &refs, Device::Cpu);
    let pts = Tensor::from_slice(&points).view([refs.len() as i64, -1, 2]);
    let lt = cop.counterfactual_s0_loss(&batch, &pts);
    lt.backward();
    let lt = lt.double_value(&[]);
    assert!(lt > 1e-4, "loss {lt}: the masks must select something");
    assert!(
        (lf - lt).abs() <= 1e-4 * lt,
        "K = {horizon}: loss fused {lf} vs tch {lt}"
    );
    let mut worst = (0f64, String::new());
    for (name, t) in vs.variables() {
        let name = name.strip_prefix("online.").unwrap().to_string();
        let e = fused.nets.layout.find(&name).unwrap();
        let gf = &g[e.offset..e.offset + e.len];
        let gt: Vec<f32> = if t.grad().defined() {
            Vec::<f32>::try_from(t.grad().to_kind(Kind::Float).flatten(0, -1)).unwrap()
        } else {
            vec![0.0; e.len]
        };
        let diff: Vec<f32> = gf.iter().zip(&gt).map(|(a, b)| a - b).collect();
        let err = if norm(&gt) == 0.0 && norm(gf) == 0.0 {
            0.0
        } else {
            norm(&diff) / norm(&gt).max(1e-12)
        };
        if err > worst.0 {
            worst = (err, name.clone());
        }
        assert!(
            err <= 1e-4,
            "K = {horizon}: {name}: relative gradient error {err:.3e} (|g| tch {:.4e}, fused {:.4e})",
            norm(&gt),
            norm(gf)
        );
    }
    // Not vacuous: with K > 1 the loss reaches the message path.
    for name in [
        "agent.att_k.weight",
        "agent.msg.weight",
        "agent.init.weight",
    ] {
        let e = fused.nets.layout.find(name).unwrap();
        assert!(
            norm(&g[e.offset..e.offset + e.len]) > 0.0,
            "{name}: zero gradient"
        );
    }
    eprintln!(
        "K = {horizon}: loss {lf:.6e} (tch {lt:.6e}), worst relative gradient error {:.2e} ({})",
        worst.0, worst.1
    );
}

#[test]
fn multi_step_counterfactual_loss_matches_tch_over_3_steps() {
    check(3);
}

#[test]
fn multi_step_counterfactual_loss_matches_tch_over_20_steps() {
    check(20);
}
