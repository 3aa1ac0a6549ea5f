//! The fused learner's gradient against central finite differences of its own loss, on tiny
//! networks and toy-game episodes (no reference implementation involved). The COP config has
//! radio range 0: its messages are straight-through estimates whose true derivative is zero
//! almost everywhere, so the message path is checked against tch instead (`fused_grads.rs`).
//! Double Q is off: its argmax over the online network's Q values is piecewise constant in the
//! parameters, and a finite-difference step that flips it measures the jump, not the gradient
//! (also covered against tch).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use trainer::config::TrainConfig;
use trainer::env::{MarlEnv, ToyEnv};
use trainer::fused::{FusedActor, FusedLearner};
use trainer::replay::Episode;
use trainer::runner::{Policy, Runner};

fn episodes(cfg: &TrainConfig) -> Vec<Episode> {
    let envs: Vec<Box<dyn MarlEnv>> = (0..6)
        .map(|_| Box::new(ToyEnv::new(3, 4, 8)) as _)
        .collect();
    let mut runner = Runner::new(envs).unwrap();
    let l = FusedLearner::new(runner.dims(), cfg).unwrap();
    let mut actor = FusedActor::new(&l.nets, &l.params);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    runner
        .run_actor(
            &mut actor,
            &[1, 2, 3, 4, 5, 6],
            Policy::EpsGreedy(1.0),
            &mut rng,
        )
        .unwrap()
        .into_iter()
        .map(|(e, _)| e)
        .collect()
}

/// Compares `dL/dp` with `(L(p + h) - L(p - h)) / 2h` on 40 random coordinates; a coordinate
/// passes within `1e-2 * max(|g|, 1e-2)`, or, where a kink of ReLU or `|.|` (the mixer's
/// hypernetworks) lies inside the step, when one of the one-sided differences (the slope on the
/// side the gradient is taken) agrees within `3e-2 * max(|g|, 1e-2)`; at least 38 of 40 must
/// pass.
fn check(cfg: &TrainConfig) {
    let eps = episodes(cfg);
    let refs: Vec<&Episode> = eps.iter().collect();
    let dims = trainer::env::MarlEnv::dims(&ToyEnv::new(3, 4, 8));
    let mut l = FusedLearner::new(dims, cfg).unwrap();
    // A target network different from the online one.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for t in &mut l.target {
        *t += rng.random_range(-0.05..0.05f32);
    }
    let l0 = l.compute_gradients(&refs).loss;
    let grad = l.grad.clone();
    let h = 3e-3f32;
    let mut pass = 0;
    let mut report = Vec::new();
    for _ in 0..40 {
        let k = rng.random_range(0..l.params.len());
        let p0 = l.params[k];
        l.params[k] = p0 + h;
        let up = l.compute_gradients(&refs).loss;
        l.params[k] = p0 - h;
        let down = l.compute_gradients(&refs).loss;
        l.params[k] = p0;
        let fd = (up - down) / (2.0 * h as f64);
        let g = grad[k] as f64;
        let (left, right) = ((l0 - down) / h as f64, (up - l0) / h as f64);
        let tol = g.abs().max(1e-2);
        let ok = (fd - g).abs() <= 1e-2 * tol
            || (left - g).abs() <= 3e-2 * tol
            || (right - g).abs() <= 3e-2 * tol;
        pass += usize::from(ok);
        let name = l
            .nets
            .layout
            .entries()
            .iter()
            .find(|e| (e.offset..e.offset + e.len).contains(&k))
            .map_or("?".to_string(), |e| format!("{}[{}]", e.name, k - e.offset));
        report.push(format!(
            "{name}: grad {g:.5e} fd {fd:.5e}{}",
            if ok { "" } else { " MISS" }
        ));
    }
    assert!(
        pass >= 38,
        "{}: {pass}/40\n{}",
        cfg.method,
        report.join("\n")
    );
}

fn tiny(method: &str) -> TrainConfig {
    let mut cfg = TrainConfig {
        method: method.into(),
        map: "toy".into(),
        ..TrainConfig::default()
    };
    cfg.agent.hidden = 8;
    cfg.mixer.embed = 4;
    cfg.mixer.hypernet_hidden = 8;
    cfg.cop.lop_hidden = 8;
    cfg.cop.z_lop = 4;
    cfg.cop.q_hidden = 8;
    cfg.cop.head_dim = 4;
    cfg.cop.comm_range = 0.0;
    cfg.learner.td_lambda = 0.5;
    cfg.learner.double_q = false;
    cfg
}

#[test]
fn qmix_gradient_matches_finite_differences() {
    check(&tiny("qmix"));
}

#[test]
fn qmix_wstate_gradient_matches_finite_differences() {
    check(&tiny("qmix-wstate-st"));
}

#[test]
fn cop_gradient_matches_finite_differences() {
    check(&tiny("cop"));
}
