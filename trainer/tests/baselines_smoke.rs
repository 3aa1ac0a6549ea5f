//! Baseline smoke tests: every baseline's loss (TD plus its auxiliary losses) falls on a fixed
//! batch of the toy game, and a tiny-budget training run on 1o_10b_vs_1r stays finite end to
//! end with the method's auxiliary losses present.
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

/// The baselines and the auxiliary losses each reports.
const BASELINES: &[(&str, &[&str])] = &[
    ("qmix-wstate-s0", &[]),
    ("qmix-wstate-st", &[]),
    ("qmix-att", &[]),
    ("tarmac", &[]),
    ("ndq", &["ndq_expr", "ndq_kl"]),
    ("masia", &["masia_state", "masia_spr", "masia_reward"]),
];

fn toy_batch(method: &str) -> (Learner, EpisodeBatch) {
    let envs: Vec<Box<dyn MarlEnv>> = (0..8)
        .map(|_| Box::new(ToyEnv::new(3, 4, 8)) as _)
        .collect();
    let mut runner = Runner::new(envs).unwrap();
    let cfg = TrainConfig {
        method: method.into(),
        map: "toy".into(),
        ..TrainConfig::default()
    };
    let learner = Learner::new(&runner.dims(), &cfg, Device::Cpu).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let eps = runner
        .run(
            learner.online.method.as_ref(),
            &[1, 2, 3, 4, 5, 6, 7, 8],
            Policy::EpsGreedy(1.0),
            &mut rng,
        )
        .unwrap();
    let refs: Vec<_> = eps.iter().map(|(e, _)| e).collect();
    let batch = EpisodeBatch::from_episodes(runner.dims(), &refs, Device::Cpu);
    (learner, batch)
}

#[test]
fn every_baseline_loss_decreases_on_a_fixed_batch() {
    tch::set_num_threads(1);
    for &(method, aux_names) in BASELINES {
        tch::manual_seed(11);
        let (mut learner, batch) = toy_batch(method);
        tch::manual_seed(5);
        let before = learner.eval_loss(&batch);
        for _ in 0..150 {
            let s = learner.train_step(&batch);
            assert!(
                s.loss.is_finite() && s.grad_norm.is_finite(),
                "{method}: {s:?}"
            );
            let names: Vec<&str> = s.aux.iter().map(|(n, _)| n.as_str()).collect();
            assert_eq!(names, aux_names, "{method}");
            assert!(s.aux.iter().all(|(_, v)| v.is_finite()), "{method}: {s:?}");
        }
        tch::manual_seed(5);
        let after = learner.eval_loss(&batch);
        assert!(after < 0.5 * before, "{method}: loss {before} -> {after}");
    }
}

#[test]
fn tiny_budget_baseline_runs_on_the_real_map_stay_finite() {
    tch::set_num_threads(1);
    let make = trainer::sim::factory("1o_10b_vs_1r", "train").unwrap();
    for &(method, aux_names) in BASELINES {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = TrainConfig::from_toml_str(
            "t_max = 300\nn_envs = 2\n\
             [learner]\nbatch_size = 4\nbuffer_size = 16\n\
             [schedule]\ntest_interval = 150\ntest_episodes = 2\ncheckpoint_interval = 0\n",
            "inline",
        )
        .unwrap();
        cfg.method = method.into();
        let opts = TrainOptions {
            out: dir.path().to_path_buf(),
            resume: false,
            fresh_replay: false,
            progress: false,
            map: "1o_10b_vs_1r".into(),
            make_env: make.as_ref(),
        };
        let s = train(&cfg, &opts).unwrap();
        assert!(s.t_env >= 300 && s.train_steps > 0, "{method}: {s:?}");
        let csv = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        for r in csv.lines().skip(1) {
            for (h, v) in header.iter().zip(r.split(',')) {
                let v: f64 = v.parse().unwrap();
                assert!(v.is_finite(), "{method}: {h} = {v} in {r}");
            }
        }
        let last: Vec<f64> = csv
            .lines()
            .last()
            .unwrap()
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        let aux = last[header.iter().position(|h| *h == "aux_loss").unwrap()];
        if aux_names.is_empty() {
            assert_eq!(aux, 0.0, "{method}");
        } else {
            assert!(aux > 0.0, "{method}: aux_loss {aux}");
        }
        let info = std::fs::read_to_string(dir.path().join("run.json")).unwrap();
        assert!(info.contains(&format!("\"{method}\"")), "{info}");
        // The world's knobs (stats version, bane damage...) are logged with the run.
        assert!(info.contains("\"stats_version\": \"sc2_4_10\""), "{info}");
    }
}

/// The logged parts of the loss add up: `loss = td_loss + sum(aux)`, with `td_loss` the TD part
/// alone (an in-place add once made the logged `td_loss` equal the total).
#[test]
fn logged_td_loss_excludes_the_auxiliary_losses() {
    tch::set_num_threads(1);
    tch::manual_seed(11);
    let (mut learner, batch) = toy_batch("masia");
    let s = learner.train_step(&batch);
    let aux: f64 = s.aux.iter().map(|(_, v)| v).sum();
    assert!(aux > 0.0, "{s:?}");
    assert!(s.td_loss < s.loss, "{s:?}");
    let err = (s.loss - (s.td_loss + aux)).abs();
    assert!(err <= 1e-4 * s.loss.abs().max(1.0), "{s:?}");
}
