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

/// The counterfactual-s0 loss term alone (`aux.w_s0_counterfactual = 1`, every other loss
/// weight 0 and no TD gradient, so the backward is the term's gradient) of a tiny COP network
/// on real 1o_10b_vs_1r episodes (the loss needs a world map), against central finite
/// differences of the term: 12 coordinates of each tensor it reaches (`W_init`, the GRU, the
/// state decoder, the LOP encoder; fewer where a tensor has fewer), distinct, drawn among
/// those with a gradient above 1e-3 of the tensor's largest; all but at most 3 must pass the
/// rule of [`check`] with the floor of the tolerance at 1e-3 instead of 1e-2. Every other
/// tensor's gradient must be exactly zero. With `horizon > 1` the same for the multi-step loss
/// (`CopNet::counterfactual_s0_unroll`; its message path is checked against tch in
/// `fused_cf_horizon.rs`).
fn counterfactual_s0_check(horizon: u32) {
    use trainer::fused::batch::Batch;
    use trainer::fused::cop::CfUnroll;
    use trainer::fused::learner::{AgentNet, AgentTape};
    use trainer::fused::params::View;
    let mut cfg = tiny("cop");
    cfg.map = "1o_10b_vs_1r".into();
    cfg.aux.w_s0_counterfactual = 1.0;
    cfg.aux.s0_cf_horizon = horizon;
    cfg.aux.w_lop = 0.0;
    cfg.aux.w_cop = 0.0;
    cfg.aux.w_local = 0.0;
    let make = trainer::sim::factory(&cfg.map, &cfg.laydown).unwrap();
    let envs = (0..4).map(|w| make(w).unwrap()).collect();
    let mut runner = Runner::new(envs).unwrap();
    let dims = runner.dims();
    let mut l = FusedLearner::new(dims, &cfg).unwrap();
    let mut actor = FusedActor::new(&l.nets, &l.params);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let eps: Vec<Episode> = runner
        .run_actor(
            &mut actor,
            &[11, 12, 13, 14],
            Policy::EpsGreedy(1.0),
            &mut rng,
        )
        .unwrap()
        .into_iter()
        .map(|(e, _)| e)
        .collect();
    drop(actor);
    let refs: Vec<&Episode> = eps.iter().collect();
    let mut bt = Batch::default();
    bt.fill(dims, &refs);
    let nets = l.nets.clone();
    let AgentNet::Cop(net) = &nets.agent else {
        panic!("a COP network")
    };
    let points = net
        .draw_s0_cf_points(bt.b, &mut ChaCha8Rng::seed_from_u64(4))
        .expect("the loss is on");
    let mut tape = nets.new_tape();
    let mut ws = CfUnroll::default();
    let mut scratch = vec![0f32; l.params.len()];
    let mut term = |params: &[f32], grad: Option<&mut Vec<f32>>| -> f64 {
        let AgentTape::Cop(t) = &mut tape else {
            unreachable!()
        };
        let v = View {
            layout: &nets.layout,
            data: params,
        };
        if horizon > 1 {
            let g = grad.unwrap_or(&mut scratch);
            g.fill(0.0);
            return net
                .counterfactual_s0_unroll(v, &nets.layout, g, &bt, &points, &mut ws)
                .unwrap();
        }
        net.forward(v, &bt, t, None, None);
        let loss = net.counterfactual_s0(v, &bt, t, &points).unwrap();
        if let Some(g) = grad {
            g.fill(0.0);
            let dq = vec![0f32; bt.steps() * bt.rows() * dims.n_actions];
            net.backward(v, &nets.layout, g, &bt, t, &dq, &bt.step_mask());
        }
        loss
    };
    let mut grad = vec![0f32; l.params.len()];
    let l0 = term(&l.params, Some(&mut grad));
    assert!(
        l0 > 1e-3,
        "loss {l0}: the mask must select some (agent, enemy) pairs"
    );
    let reached = [
        "agent.init.weight",
        "agent.init.bias",
        "agent.gru.w_ih",
        "agent.gru.w_hh",
        "agent.gru.b_ih",
        "agent.gru.b_hh",
        "agent.state_dec.weight",
        "agent.state_dec.bias",
        "agent.lop_e1.weight",
        "agent.lop_e1.bias",
        "agent.lop_e2.weight",
        "agent.lop_e2.bias",
    ];
    for e in nets.layout.entries() {
        let gn = grad[e.offset..e.offset + e.len]
            .iter()
            .map(|v| v.abs())
            .fold(0f32, f32::max);
        if reached.contains(&e.name.as_str()) {
            assert!(gn > 0.0, "{}: zero gradient", e.name);
        } else {
            assert!(gn == 0.0, "{}: gradient {gn} from the term", e.name);
        }
    }
    let h = 3e-3f32;
    let (mut pass, mut total) = (0, 0);
    let mut report = Vec::new();
    for name in reached {
        let e = nets.layout.find(name).unwrap().clone();
        let gmax = grad[e.offset..e.offset + e.len]
            .iter()
            .map(|v| v.abs())
            .fold(0f32, f32::max);
        let cands: Vec<usize> = (e.offset..e.offset + e.len)
            .filter(|&k| grad[k].abs() > 1e-3 * gmax)
            .collect();
        for c in rand::seq::index::sample(&mut rng, cands.len(), cands.len().min(12)) {
            let k = cands[c];
            let p0 = l.params[k];
            l.params[k] = p0 + h;
            let up = term(&l.params, None);
            l.params[k] = p0 - h;
            let down = term(&l.params, None);
            l.params[k] = p0;
            let fd = (up - down) / (2.0 * h as f64);
            let g = grad[k] as f64;
            let (left, right) = ((l0 - down) / h as f64, (up - l0) / h as f64);
            // A floor of 1e-3 (the term's gradients are small): 1e-5 absolute.
            let tol = g.abs().max(1e-3);
            let ok = (fd - g).abs() <= 1e-2 * tol
                || (left - g).abs() <= 3e-2 * tol
                || (right - g).abs() <= 3e-2 * tol;
            pass += usize::from(ok);
            total += 1;
            report.push(format!(
                "{name}[{}]: grad {g:.5e} fd {fd:.5e}{}",
                k - e.offset,
                if ok { "" } else { " MISS" }
            ));
        }
    }
    eprintln!("s0_cf loss (K = {horizon}) {l0:.5e}; {pass}/{total}");
    eprintln!("{}", report.join("\n"));
    assert!(pass + 3 >= total, "{pass}/{total}\n{}", report.join("\n"));
}

#[test]
fn cop_counterfactual_s0_gradient_matches_finite_differences() {
    counterfactual_s0_check(1);
}

#[test]
fn cop_multi_step_counterfactual_s0_gradient_matches_finite_differences() {
    counterfactual_s0_check(6);
}
