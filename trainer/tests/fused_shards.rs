//! The fused learner's data-parallel update (`FusedLearner::set_threads(k)`, `k > 1`: the batch
//! split into shards of consecutive episodes, each normalising its losses by the whole batch's
//! sums) gives the one-thread update's gradient and statistics, to float rounding: for COP with
//! every auxiliary loss (local consistency, the counterfactual-s0 loss over 1 and over 20 steps,
//! the radio on) and for QMIX and QMIX_wState, on episodes of different lengths (7 of them, so
//! the shards are uneven, and more threads than episodes). No libtorch needed.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trainer::config::TrainConfig;
use trainer::fused::{FusedActor, FusedLearner};
use trainer::learner::TrainStats;
use trainer::replay::Episode;
use trainer::runner::{Policy, Runner};

const EPISODES: usize = 7;

fn episodes(cfg: &TrainConfig) -> (trainer::env::EnvDims, Vec<Episode>) {
    let make = trainer::sim::factory(&cfg.map, &cfg.laydown).unwrap();
    let envs = (0..EPISODES).map(|w| make(w).unwrap()).collect();
    let mut runner = Runner::new(envs).unwrap();
    let dims = runner.dims();
    let learner = FusedLearner::new(dims, cfg).unwrap();
    let mut actor = FusedActor::new(&learner.nets, &learner.params);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let seeds: Vec<u64> = (0..EPISODES as u64).map(|s| 100 + s).collect();
    let eps = runner
        .run_actor(&mut actor, &seeds, Policy::EpsGreedy(0.3), &mut rng)
        .unwrap()
        .into_iter()
        .map(|(e, _)| e)
        .collect::<Vec<Episode>>();
    // Cut short: one terminal, one not, one after its first step.
    let mut eps = eps;
    eps[1].truncate(17, true, &dims);
    eps[3].truncate(30, false, &dims);
    eps[5].truncate(1, true, &dims);
    (dims, eps)
}

fn grads(
    dims: trainer::env::EnvDims,
    cfg: &TrainConfig,
    eps: &[Episode],
    threads: usize,
) -> (Vec<f32>, TrainStats) {
    let mut l = FusedLearner::new(dims, cfg).unwrap();
    l.set_threads(threads);
    let refs: Vec<&Episode> = eps.iter().collect();
    // Twice: the second update reuses the shards' buffers.
    l.compute_gradients(&refs);
    let stats = l.compute_gradients(&refs);
    (l.grad.clone(), stats)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-12)
}

fn check(name: &str, cfg: TrainConfig) {
    let (dims, eps) = episodes(&cfg);
    let lens: Vec<usize> = eps.iter().map(|e| e.len).collect();
    assert!(
        lens.iter().any(|&l| l != lens[0]),
        "{name}: episodes of one length {lens:?} would not test the padding"
    );
    let (g1, s1) = grads(dims, &cfg, &eps, 1);
    let norm1 = g1.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
    assert!(norm1 > 0.0, "{name}: zero gradient");
    for threads in [2, 3, EPISODES + 2] {
        let (gk, sk) = grads(dims, &cfg, &eps, threads);
        let learner = FusedLearner::new(dims, &cfg).unwrap();
        let mut worst = (0f64, String::new());
        for e in learner.nets.layout.entries() {
            let r = e.offset..e.offset + e.len;
            let (a, b) = (&g1[r.clone()], &gk[r]);
            let diff = a
                .iter()
                .zip(b)
                .map(|(&x, &y)| (x as f64 - y as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            let n = a.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
            // Relative to the tensor's norm, or to the whole gradient's for a tensor that
            // gets (next to) nothing.
            let err = diff / n.max(1e-3 * norm1);
            if err > worst.0 {
                worst = (err, e.name.clone());
            }
        }
        println!(
            "{name}, {threads} threads: worst tensor {} rel. error {:.2e}",
            worst.1, worst.0
        );
        assert!(
            worst.0 <= 1e-5,
            "{name}, {threads} threads: {} differs by {:.2e}",
            worst.1,
            worst.0
        );
        for (what, a, b) in [
            ("loss", s1.loss, sk.loss),
            ("td_loss", s1.td_loss, sk.td_loss),
            ("grad_norm", s1.grad_norm, sk.grad_norm),
            ("q_taken_mean", s1.q_taken_mean, sk.q_taken_mean),
            ("target_mean", s1.target_mean, sk.target_mean),
        ] {
            assert!(
                rel(a, b) <= 1e-5,
                "{name}, {threads} threads: {what} {a} vs {b}"
            );
        }
        assert_eq!(s1.aux.len(), sk.aux.len(), "{name}: aux losses");
        for ((n1, a), (nk, b)) in s1.aux.iter().zip(&sk.aux) {
            assert_eq!(n1, nk);
            assert!(
                rel(*a, *b) <= 1e-5,
                "{name}, {threads} threads: {n1} {a} vs {b}"
            );
        }
    }
}

fn cop(horizon: u32) -> TrainConfig {
    let mut cfg = TrainConfig {
        method: "cop".into(),
        ..TrainConfig::default()
    };
    cfg.aux.w_local = 1.0;
    cfg.aux.w_s0_counterfactual = 1.0;
    cfg.aux.s0_cf_horizon = horizon;
    cfg.learner.td_lambda = 0.6;
    cfg
}

#[test]
fn cop_every_loss_multi_step_counterfactual() {
    check("cop, s0_cf_horizon 20", cop(20));
}

#[test]
fn cop_one_step_counterfactual() {
    check("cop, s0_cf_horizon 1", cop(1));
}

#[test]
fn qmix_and_qmix_wstate() {
    for method in ["qmix", "qmix-wstate-s0"] {
        let cfg = TrainConfig {
            method: method.into(),
            ..TrainConfig::default()
        };
        check(method, cfg);
    }
}
