//! The fused learner against the tch learner on real episodes of 1o_10b_vs_1r (dead agents,
//! terminal steps and padding included): with the same parameters, every parameter's gradient,
//! the losses and the targets agree.
// tch networks and learner: the cargo feature `torch` (docs/TRAINER.md).
#![cfg(feature = "torch")]

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};
use trainer::config::TrainConfig;
use trainer::fused::FusedLearner;
use trainer::learner::Learner;
use trainer::replay::Episode;
use trainer::runner::{Policy, Runner};

static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1)).unwrap()
}

/// Episodes of `cfg`'s method under uniform random actions (eps = 1) on the map, plus the tch
/// learner that produced them.
fn setup(cfg: &TrainConfig, n_eps: usize, seed: u64) -> (Learner, Vec<Episode>) {
    tch::manual_seed(seed as i64);
    let make = trainer::sim::factory(&cfg.map, &cfg.laydown).unwrap();
    let envs = (0..n_eps).map(|w| make(w).unwrap()).collect();
    let mut runner = Runner::new(envs).unwrap();
    let learner = Learner::new(&runner.dims(), cfg, Device::Cpu).unwrap();
    let seeds: Vec<u64> = (0..n_eps as u64).map(|k| 100 + seed * 10 + k).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let eps = runner
        .run(
            learner.online.method.as_ref(),
            &seeds,
            Policy::EpsGreedy(1.0),
            &mut rng,
        )
        .unwrap()
        .into_iter()
        .map(|(e, _)| e)
        .collect();
    (learner, eps)
}

/// Copies the tch learner's online and target parameters into a fused learner.
fn fused_from(learner: &Learner, cfg: &TrainConfig, dims: trainer::env::EnvDims) -> FusedLearner {
    let mut f = FusedLearner::new(dims, cfg).unwrap();
    let layout = f.nets.layout.clone();
    let online = learner.online.named_params();
    let target = learner.target.named_params();
    assert_eq!(
        online.len(),
        layout.entries().len(),
        "parameter count: tch {:?}",
        online.iter().map(|(n, _)| n).collect::<Vec<_>>()
    );
    for (buf, src) in [(&mut f.params, &online), (&mut f.target, &target)] {
        for (name, t) in src.iter() {
            let e = layout
                .find(name)
                .unwrap_or_else(|| panic!("fused has no parameter {name}"));
            assert_eq!(
                e.shape,
                t.size().iter().map(|&s| s as usize).collect::<Vec<_>>(),
                "{name}"
            );
            buf[e.offset..e.offset + e.len].copy_from_slice(&to_vec(t));
        }
    }
    f
}

fn norm(v: &[f32]) -> f64 {
    v.iter()
        .map(|&x| (x as f64) * (x as f64))
        .sum::<f64>()
        .sqrt()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-6)
}

/// Runs one tch training step and one fused gradient computation from the same parameters and
/// compares every parameter's gradient (relative L2 error per tensor) and the statistics.
fn check(cfg: &TrainConfig, n_eps: usize, seed: u64) {
    let _g = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(1);
    let (mut learner, eps) = setup(cfg, n_eps, seed);
    let dims = eps_dims(cfg);
    let mut fused = fused_from(&learner, cfg, dims);
    // A target different from the online network, as in training.
    tch::no_grad(|| {
        for (_, p) in learner.target.named_params() {
            let _ = p.shallow_clone().g_add_(&(p.randn_like() * 0.05));
        }
    });
    let mut fused = {
        let layout = fused.nets.layout.clone();
        for (name, t) in learner.target.named_params() {
            let e = layout.find(&name).unwrap();
            fused.target[e.offset..e.offset + e.len].copy_from_slice(&to_vec(&t));
        }
        fused
    };
    // Random play on this map runs to the time limit: end two episodes early (one by a
    // terminal step, one not) so padding and terminals are in the batch.
    let mut eps = eps;
    eps[0].truncate(17, true, &dims);
    eps[1].truncate(30, false, &dims);
    let refs: Vec<&Episode> = eps.iter().collect();
    assert!(
        eps.iter().any(|e| e.len < dims.episode_limit),
        "want padded episodes"
    );
    assert!(eps.iter().any(|e| e.alive.contains(&0)), "want dead agents");
    let batch = trainer::replay::EpisodeBatch::from_episodes(dims, &refs, Device::Cpu);
    let ts = learner.train_step(&batch);
    let fs = fused.compute_gradients(&refs);
    let mut worst = (0.0, String::new());
    for (name, t) in learner.online.named_params() {
        let e = fused.nets.layout.find(&name).unwrap();
        let gf = &fused.grad[e.offset..e.offset + e.len];
        let g = t.grad();
        let gt = if g.defined() {
            to_vec(&g)
        } else {
            vec![0.0; e.len]
        };
        let diff: Vec<f32> = gf.iter().zip(&gt).map(|(a, b)| a - b).collect();
        let err = norm(&diff) / norm(&gt).max(1e-12);
        // Tensors whose gradient is exactly zero in both (e.g. an unused block) pass.
        let err = if norm(&gt) == 0.0 && norm(gf) == 0.0 {
            0.0
        } else {
            err
        };
        if err > worst.0 {
            worst = (err, name.clone());
        }
        assert!(
            err <= 1e-4,
            "{}: {name}: relative gradient error {err:.3e} (|g| tch {:.4e}, fused {:.4e})",
            cfg.method,
            norm(&gt),
            norm(gf)
        );
    }
    // The comparison is not vacuous: the recurrent message path and the learned clips carry
    // gradient.
    if cfg.method == "cop" {
        let mut names = vec![
            "agent.att_k.weight",
            "agent.att_v.weight",
            "agent.msg.weight",
            "agent.init.weight",
        ];
        if cfg.cop.clip_init < 0.5 {
            names.push("agent.msg_clip_raw");
        }
        for name in names {
            let e = fused.nets.layout.find(name).unwrap();
            assert!(
                norm(&fused.grad[e.offset..e.offset + e.len]) > 0.0,
                "{name}: zero gradient"
            );
        }
    }
    eprintln!(
        "{}: worst relative gradient error {:.2e} ({})",
        cfg.method, worst.0, worst.1
    );
    assert!(rel(fs.td_loss, ts.td_loss) < 1e-4, "td {fs:?} vs {ts:?}");
    assert!(rel(fs.loss, ts.loss) < 1e-4, "loss {fs:?} vs {ts:?}");
    assert!(
        rel(fs.q_taken_mean, ts.q_taken_mean) < 1e-4,
        "{fs:?} vs {ts:?}"
    );
    assert!(
        rel(fs.target_mean, ts.target_mean) < 1e-4,
        "{fs:?} vs {ts:?}"
    );
    assert!(rel(fs.grad_norm, ts.grad_norm) < 1e-4, "{fs:?} vs {ts:?}");
    eprintln!("aux tch {:?} fused {:?}", ts.aux, fs.aux);
    assert_eq!(fs.aux.len(), ts.aux.len());
    for ((n1, v1), (n2, v2)) in fs.aux.iter().zip(&ts.aux) {
        assert_eq!(n1, n2);
        assert!(rel(*v1, *v2) < 1e-4, "{n1}: {v1} vs {v2}");
    }
}

fn eps_dims(cfg: &TrainConfig) -> trainer::env::EnvDims {
    let make = trainer::sim::factory(&cfg.map, &cfg.laydown).unwrap();
    make(0).unwrap().dims()
}

fn base(method: &str) -> TrainConfig {
    let mut cfg = TrainConfig {
        method: method.into(),
        ..TrainConfig::default()
    };
    // No clipping: compare the raw gradients.
    cfg.learner.grad_norm_clip = 1e9;
    cfg
}

#[test]
fn cop_gradients_match_tch_with_td_lambda() {
    let mut cfg = base("cop");
    cfg.learner.td_lambda = 0.6;
    check(&cfg, 6, 1);
}

#[test]
fn cop_gradients_match_tch_one_step_targets_no_timeout_bootstrap() {
    let mut cfg = base("cop");
    cfg.learner.bootstrap_timeouts = false;
    cfg.cop.message_bits = 4;
    cfg.cop.clip_init = 0.3; // many clipped message elements: the PACT gradient is exercised
    check(&cfg, 4, 2);
}

#[test]
fn cop_gradients_match_tch_when_td_trains_the_q_head_only() {
    let mut cfg = base("cop");
    cfg.cop.td_gradient = trainer::config::TdGradient::QHead;
    cfg.aux.w_local = 0.0; // the local-consistency loss off
    check(&cfg, 3, 3);
}

#[test]
fn qmix_gradients_match_tch() {
    let mut cfg = base("qmix");
    cfg.learner.double_q = false;
    check(&cfg, 6, 4);
}

#[test]
fn qmix_wstate_s0_gradients_match_tch() {
    let mut cfg = base("qmix-wstate-s0");
    cfg.learner.td_lambda = 0.8;
    check(&cfg, 6, 5);
}

#[test]
fn qmix_wstate_st_gradients_match_tch() {
    check(&base("qmix-wstate-st"), 6, 6);
}

/// The fused actor, stepping one step at a time with its carried state, gives the Q values of
/// the batched training unroll, and greedy rollouts with it play the same episodes as the tch
/// method with the same parameters.
fn check_actor(cfg: &TrainConfig, seed: u64) {
    let _g = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(1);
    let (learner, eps) = setup(cfg, 4, seed);
    let dims = eps_dims(cfg);
    let mut fused = fused_from(&learner, cfg, dims);
    let make = trainer::sim::factory(&cfg.map, &cfg.laydown).unwrap();
    let envs = (0..4).map(|w| make(w).unwrap()).collect();
    let mut runner = Runner::new(envs).unwrap();
    let seeds = [7u64, 8, 9, 10];
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let by_tch = runner
        .run(
            learner.online.method.as_ref(),
            &seeds,
            Policy::Greedy,
            &mut rng,
        )
        .unwrap();
    let mut actor = trainer::fused::FusedActor::new(&fused.nets, &fused.params);
    let by_fused = runner
        .run_actor(&mut actor, &seeds, Policy::Greedy, &mut rng)
        .unwrap();
    let (mut same, mut total) = (0usize, 0usize);
    for ((a, xa), (b, xb)) in by_tch.iter().zip(&by_fused) {
        let steps = a.len.min(b.len) * dims.n_agents;
        same += a.actions[..steps]
            .iter()
            .zip(&b.actions[..steps])
            .filter(|(x, y)| x == y)
            .count();
        total += steps;
        if cfg.method == "cop" {
            assert!(rel(xb.metric_sum, xa.metric_sum) < 1e-3, "{xa:?} vs {xb:?}");
        }
    }
    assert!(
        same as f64 >= 0.99 * total as f64,
        "{}: greedy actions agree on {same} of {total} agent steps",
        cfg.method
    );
    // Step-by-step Q equals the batched unroll's Q on recorded episodes.
    let refs: Vec<&Episode> = eps.iter().collect();
    fused.compute_gradients(&refs);
    let q_batched = fused_q(&mut fused, &refs);
    let q_steps = stepwise_q(&fused, &eps, dims);
    let diff: Vec<f32> = q_batched.iter().zip(&q_steps).map(|(a, b)| a - b).collect();
    let err = norm(&diff) / norm(&q_batched);
    assert!(
        err < 1e-5,
        "{}: stepwise vs batched Q: {err:.2e}",
        cfg.method
    );
}

/// The batched unroll's Q `[(T+1) B N, A]` of the online network.
fn fused_q(f: &mut FusedLearner, refs: &[&Episode]) -> Vec<f32> {
    let mut bt = trainer::fused::batch::Batch::default();
    bt.fill(f.nets.dims, refs);
    let mut tape = f.nets.new_tape();
    f.nets.forward(&f.params, &bt, &mut tape, None);
    tape.q().to_vec()
}

/// The same Q from the actor stepping through the recorded episodes (time-major rows).
fn stepwise_q(f: &FusedLearner, eps: &[Episode], d: trainer::env::EnvDims) -> Vec<f32> {
    use trainer::runner::{Actor, StepData};
    let k = eps.len();
    let n = d.n_agents;
    let mut actor = trainer::fused::FusedActor::new(&f.nets, &f.params);
    let s0: Vec<f32> = eps.iter().flat_map(|e| e.ego_s0.iter().copied()).collect();
    actor.begin(k, &s0);
    let mut out = Vec::new();
    let mut q = Vec::new();
    for t in 0..=d.episode_limit {
        let cat_f = |f: &dyn Fn(&Episode) -> &[f32], per: usize| -> Vec<f32> {
            eps.iter()
                .flat_map(|e| f(e)[t * per..(t + 1) * per].to_vec())
                .collect()
        };
        let cat_u = |f: &dyn Fn(&Episode) -> &[u8], per: usize| -> Vec<u8> {
            eps.iter()
                .flat_map(|e| f(e)[t * per..(t + 1) * per].to_vec())
                .collect()
        };
        let mut la = vec![0f32; k * n * d.n_actions];
        if t > 0 {
            for (w, e) in eps.iter().enumerate() {
                for i in 0..n {
                    la[(w * n + i) * d.n_actions + e.actions[(t - 1) * n + i] as usize] = 1.0;
                }
            }
        }
        let (obs, state, ego, pos) = (
            cat_f(&|e| &e.obs, n * d.obs_dim),
            cat_f(&|e| &e.state, d.state_dim),
            cat_f(&|e| &e.ego, n * d.ego_dim),
            cat_f(&|e| &e.pos, n * 2),
        );
        let (avail, vis, alive) = (
            cat_u(&|e| &e.avail, n * d.n_actions),
            cat_u(&|e| &e.vis, n * d.n_units),
            cat_u(&|e| &e.alive, n),
        );
        let x = StepData {
            k,
            t,
            obs: &obs,
            last_action: &la,
            avail: &avail,
            state: &state,
            ego: &ego,
            vis: &vis,
            pos: &pos,
            alive: &alive,
        };
        actor.step(&x, &mut q);
        out.extend_from_slice(&q);
    }
    out
}

#[test]
fn fused_cop_actor_matches_the_unroll_and_tch_rollouts() {
    check_actor(&base("cop"), 7);
}

#[test]
fn fused_qmix_actor_matches_the_unroll_and_tch_rollouts() {
    check_actor(&base("qmix-wstate-s0"), 8);
}
