//! Baselines beyond smoke: each one learns the toy game (as QMIX does in `learning.rs`), and
//! MASIA's momentum target moves, takes no gradient and survives a parameter save/load.
// tch networks and learner: the cargo feature `torch` (docs/TRAINER.md).
#![cfg(feature = "torch")]

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::Device;
use trainer::config::TrainConfig;
use trainer::env::{MarlEnv, ToyEnv};
use trainer::learner::Learner;
use trainer::replay::EpisodeBatch;
use trainer::runner::{Policy, Runner};
use trainer::train::{train, TrainOptions};

#[test]
fn every_baseline_learns_the_toy_game() {
    for method in [
        "qmix-wstate-s0",
        "qmix-wstate-st",
        "qmix-att",
        "tarmac",
        "ndq",
        "masia",
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = TrainConfig::from_toml_str(
            "map = \"toy\"\nt_max = 6000\nn_envs = 2\nseed = 3\n\
             [learner]\nbatch_size = 8\nbuffer_size = 200\n\
             [schedule]\ntest_interval = 1000\ntest_episodes = 16\ncheckpoint_interval = 0\n\
             [epsilon]\nanneal_steps = 2000\n",
            "inline",
        )
        .unwrap();
        cfg.method = method.into();
        let make = |_w: usize| Ok(Box::new(ToyEnv::new(3, 4, 8)) as Box<dyn MarlEnv>);
        let opts = TrainOptions {
            out: dir.path().to_path_buf(),
            resume: false,
            fresh_replay: false,
            progress: false,
            map: "toy".into(),
            make_env: &make,
        };
        let s = train(&cfg, &opts).unwrap();
        let metrics = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
        let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
        let col = header.iter().position(|h| *h == "test_return").unwrap();
        let first: f64 = metrics
            .lines()
            .nth(1)
            .unwrap()
            .split(',')
            .nth(col)
            .unwrap()
            .parse()
            .unwrap();
        eprintln!(
            "{method}: test return {first:.3} -> {:.3}",
            s.last_test.outcome.mean_return
        );
        // A uniformly random policy earns about a quarter per step; the optimum is one per step.
        assert!(
            s.last_test.outcome.mean_return > 2.0 * first.max(1.0),
            "{method}: test return {first} -> {}",
            s.last_test.outcome.mean_return
        );
    }
}

#[test]
fn masia_momentum_target_moves_takes_no_gradient_and_is_saved() {
    tch::set_num_threads(1);
    tch::manual_seed(4);
    let envs: Vec<Box<dyn MarlEnv>> = (0..4)
        .map(|_| Box::new(ToyEnv::new(3, 4, 8)) as _)
        .collect();
    let mut runner = Runner::new(envs).unwrap();
    let cfg = TrainConfig {
        method: "masia".into(),
        map: "toy".into(),
        ..TrainConfig::default()
    };
    let mut learner = Learner::new(&runner.dims(), &cfg, Device::Cpu).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let eps = runner
        .run(
            learner.online.method.as_ref(),
            &[1, 2, 3, 4],
            Policy::EpsGreedy(1.0),
            &mut rng,
        )
        .unwrap();
    let refs: Vec<_> = eps.iter().map(|(e, _)| e).collect();
    let batch = EpisodeBatch::from_episodes(runner.dims(), &refs, Device::Cpu);
    let param = |l: &Learner, name: &str| {
        l.online
            .named_params()
            .into_iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no {name}"))
            .1
    };
    let ema0 = param(&learner, "agent.ema.att_q").copy();
    let online0 = param(&learner, "agent.enc.att_q.weight").copy();
    assert_eq!((&ema0 - &online0).abs().max().double_value(&[]), 0.0);
    for _ in 0..20 {
        learner.train_step(&batch);
    }
    let ema = param(&learner, "agent.ema.att_q");
    let online = param(&learner, "agent.enc.att_q.weight");
    assert!(!ema.requires_grad() && !ema.grad().defined());
    let moved = (&ema - &ema0).abs().max().double_value(&[]);
    let online_moved = (&online - &online0).abs().max().double_value(&[]);
    assert!(
        moved > 0.0 && moved < online_moved,
        "ema {moved}, online {online_moved}"
    );
    // The momentum copy lags the online weights.
    let gap = (&ema - &online).abs().max().double_value(&[]);
    assert!(gap > 0.0);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.safetensors");
    learner.save_params(&path).unwrap();
    tch::manual_seed(99);
    let mut other = Learner::new(&runner.dims(), &cfg, Device::Cpu).unwrap();
    other.load_params(&path).unwrap();
    let back = param(&other, "agent.ema.att_q");
    assert_eq!((&back - &ema).abs().max().double_value(&[]), 0.0);
}
