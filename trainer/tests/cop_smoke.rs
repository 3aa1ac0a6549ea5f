//! COP training smoke tests on 1o_10b_vs_1r: a tiny-budget run end to end (losses finite,
//! auxiliary losses present), the auxiliary losses fall on a fixed batch, and the policy can be
//! frozen (TD gradients stopped) while the COP formation trains (fused learner; also the tch
//! one with the feature `torch`).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trainer::config::{TdGradient, TrainConfig};
use trainer::env::MarlEnv;
use trainer::fused::{FusedActor, FusedLearner};
use trainer::runner::{Policy, Runner};
use trainer::train::{train, TrainOptions};
#[cfg(feature = "torch")]
use {tch::Device, trainer::learner::Learner, trainer::replay::EpisodeBatch};

fn cop_cfg() -> TrainConfig {
    let mut cfg = TrainConfig {
        method: "cop".into(),
        map: "1o_10b_vs_1r".into(),
        ..TrainConfig::default()
    };
    cfg.n_envs = 4;
    cfg.learner.batch_size = 4;
    cfg.learner.buffer_size = 64;
    cfg.schedule.test_interval = 200;
    cfg.schedule.test_episodes = 4;
    cfg.schedule.checkpoint_interval = 0;
    cfg
}

fn runner(k: usize) -> Runner {
    let f = trainer::sim::factory("1o_10b_vs_1r", "train").unwrap();
    let envs: Vec<Box<dyn MarlEnv>> = (0..k).map(|w| f(w).unwrap()).collect();
    Runner::new(envs).unwrap()
}

#[test]
fn tiny_budget_cop_run_stays_finite() {
    let mut cfg = cop_cfg();
    cfg.t_max = 400;
    let dir = tempfile::tempdir().unwrap();
    let make = trainer::sim::factory("1o_10b_vs_1r", "train").unwrap();
    let opts = TrainOptions {
        out: dir.path().join("run"),
        resume: false,
        fresh_replay: false,
        progress: false,
        map: cfg.map.clone(),
        make_env: make.as_ref(),
    };
    let s = train(&cfg, &opts).unwrap();
    assert!(s.t_env >= 400 && s.train_steps >= 1, "{s:?}");
    let csv = std::fs::read_to_string(dir.path().join("run/metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let last: Vec<f64> = csv
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    let col = |n: &str| last[header.iter().position(|h| *h == n).unwrap()];
    for n in ["loss", "td_loss", "aux_loss", "grad_norm", "q_taken"] {
        assert!(col(n).is_finite(), "{n} = {}", col(n));
    }
    assert!(col("aux_loss") > 0.0);
}

/// The fused learner (which `train` picks for COP): the auxiliary losses fall on a fixed batch,
/// and with `td_gradient = none` the Q head does not move.
#[test]
fn fused_aux_losses_fall_and_a_frozen_policy_keeps_its_q_head() {
    for td in [TdGradient::All, TdGradient::None] {
        let mut cfg = cop_cfg();
        cfg.cop.td_gradient = td;
        let mut r = runner(4);
        let mut learner = FusedLearner::new(r.dims(), &cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let eps = {
            let mut actor = FusedActor::new(&learner.nets, &learner.params);
            r.run_actor(&mut actor, &[1, 2, 3, 4], Policy::EpsGreedy(1.0), &mut rng)
                .unwrap()
        };
        let refs: Vec<_> = eps.iter().map(|(e, _)| e).collect();
        let q2 = learner.nets.layout.find("agent.q2.weight").unwrap().clone();
        let q_head = |l: &FusedLearner| l.params[q2.offset..q2.offset + q2.len].to_vec();
        let q_before = q_head(&learner);
        let first = learner.train_step(&refs);
        let aux0: f64 = first.aux.iter().map(|(_, v)| v).sum();
        assert_eq!(
            first
                .aux
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>(),
            vec!["lop", "cop", "local"]
        );
        let mut last = first.clone();
        for _ in 0..40 {
            last = learner.train_step(&refs);
            assert!(last.loss.is_finite() && last.grad_norm.is_finite());
        }
        let aux1: f64 = last.aux.iter().map(|(_, v)| v).sum();
        assert!(aux1 < 0.7 * aux0, "{td:?}: aux {aux0} -> {aux1}");
        let moved = q_head(&learner)
            .iter()
            .zip(&q_before)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        match td {
            TdGradient::None => assert_eq!(moved, 0.0, "frozen policy: Q head must not move"),
            _ => assert!(moved > 0.0),
        }
    }
}

#[cfg(feature = "torch")]
#[test]
fn aux_losses_fall_and_a_frozen_policy_keeps_its_q_head() {
    tch::set_num_threads(1);
    for td in [TdGradient::All, TdGradient::None] {
        tch::manual_seed(3);
        let mut cfg = cop_cfg();
        cfg.cop.td_gradient = td;
        let mut r = runner(4);
        let mut learner = Learner::new(&r.dims(), &cfg, Device::Cpu).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let eps = r
            .run(
                learner.online.method.as_ref(),
                &[1, 2, 3, 4],
                Policy::EpsGreedy(1.0),
                &mut rng,
            )
            .unwrap();
        let refs: Vec<_> = eps.iter().map(|(e, _)| e).collect();
        let batch = EpisodeBatch::from_episodes(r.dims(), &refs, Device::Cpu);
        let q_head = |l: &Learner| {
            l.online
                .named_params()
                .into_iter()
                .find(|(n, _)| n == "agent.q2.weight")
                .unwrap()
                .1
                .copy()
        };
        let q_before = q_head(&learner);
        let first = learner.train_step(&batch);
        let aux0: f64 = first.aux.iter().map(|(_, v)| v).sum();
        assert_eq!(
            first
                .aux
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>(),
            vec!["lop", "cop", "local"]
        );
        let mut last = first.clone();
        for _ in 0..40 {
            last = learner.train_step(&batch);
            assert!(last.loss.is_finite() && last.grad_norm.is_finite());
        }
        let aux1: f64 = last.aux.iter().map(|(_, v)| v).sum();
        assert!(aux1 < 0.7 * aux0, "{td:?}: aux {aux0} -> {aux1}");
        let moved = (q_head(&learner) - q_before).abs().max().double_value(&[]);
        match td {
            TdGradient::None => assert_eq!(moved, 0.0, "frozen policy: Q head must not move"),
            _ => assert!(moved > 0.0),
        }
    }
}
