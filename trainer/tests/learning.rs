//! Learner tests on the toy game: the loss falls on a fixed batch, and a tiny-budget training
//! run of QMIX stays finite end to end.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use trainer::config::TrainConfig;
use trainer::env::{MarlEnv, ToyEnv};
use trainer::fused::{FusedActor, FusedLearner};
use trainer::runner::{Policy, Runner};
use trainer::train::{train, TrainError, TrainOptions, TrainSummary};
#[cfg(feature = "torch")]
use {tch::Device, trainer::learner::Learner, trainer::replay::EpisodeBatch};

fn toy_runner(k: usize) -> Runner {
    let envs: Vec<Box<dyn MarlEnv>> = (0..k)
        .map(|_| Box::new(ToyEnv::new(3, 4, 8)) as _)
        .collect();
    Runner::new(envs).unwrap()
}

/// Serializes the tests of this file that seed torch's global generator (every `train` does):
/// run in parallel they would draw each other's initial weights and batches.
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

/// Trains `cfg` on the toy game (3 agents, 4 actions, 8-step episodes) into `out`.
fn train_toy(cfg: &TrainConfig, out: &std::path::Path) -> Result<TrainSummary, TrainError> {
    let _g = torch_rng();
    let make = |_w: usize| Ok(Box::new(ToyEnv::new(3, 4, 8)) as Box<dyn MarlEnv>);
    let opts = TrainOptions {
        out: out.to_path_buf(),
        resume: false,
        fresh_replay: false,
        progress: false,
        map: "toy".into(),
        make_env: &make,
    };
    train(cfg, &opts)
}

#[test]
fn fused_loss_decreases_on_a_fixed_batch() {
    let mut runner = toy_runner(8);
    let cfg = TrainConfig::default();
    let mut learner = FusedLearner::new(runner.dims(), &cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let eps = {
        let mut actor = FusedActor::new(&learner.nets, &learner.params);
        runner
            .run_actor(
                &mut actor,
                &[1, 2, 3, 4, 5, 6, 7, 8],
                Policy::EpsGreedy(1.0),
                &mut rng,
            )
            .unwrap()
    };
    let refs: Vec<_> = eps.iter().map(|(e, _)| e).collect();
    let before = learner.compute_gradients(&refs).loss;
    let mut last = before;
    for _ in 0..150 {
        let s = learner.train_step(&refs);
        assert!(s.loss.is_finite() && s.grad_norm.is_finite());
        last = s.loss;
    }
    let after = learner.compute_gradients(&refs).loss;
    assert!(
        after < 0.3 * before,
        "loss {before} -> {after} (last step {last})"
    );
}

#[cfg(feature = "torch")]
#[test]
fn loss_decreases_on_a_fixed_batch() {
    let _g = torch_rng();
    tch::manual_seed(11);
    tch::set_num_threads(1);
    let mut runner = toy_runner(8);
    let cfg = TrainConfig::default();
    let mut learner = Learner::new(&runner.dims(), &cfg, Device::Cpu).unwrap();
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
    let before = learner.eval_loss(&batch);
    let mut last = before;
    for _ in 0..150 {
        let s = learner.train_step(&batch);
        assert!(s.loss.is_finite() && s.grad_norm.is_finite());
        last = s.loss;
    }
    let after = learner.eval_loss(&batch);
    assert!(
        after < 0.3 * before,
        "loss {before} -> {after} (last step {last})"
    );
}

#[test]
fn tiny_qmix_training_run_is_finite_and_writes_its_artifacts() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = TrainConfig::from_toml_str(
        "method = \"qmix\"\nmap = \"toy\"\nt_max = 600\nn_envs = 4\n\
         [learner]\nbatch_size = 8\nbuffer_size = 64\ntarget_update_episodes = 200\n\
         [schedule]\ntest_interval = 200\ntest_episodes = 8\ncheckpoint_interval = 300\n\
         [epsilon]\nanneal_steps = 300\n",
        "inline",
    )
    .unwrap();
    cfg.seed = 5;
    let s = train_toy(&cfg, dir.path()).unwrap();
    assert!(s.t_env >= 600);
    assert!(s.train_steps > 0);
    let metrics = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    let rows: Vec<&str> = metrics.lines().collect();
    assert!(rows.len() >= 4, "{metrics}");
    let header: Vec<&str> = rows[0].split(',').collect();
    let li = header.iter().position(|h| *h == "loss").unwrap();
    for r in &rows[1..] {
        let v: f64 = r.split(',').nth(li).unwrap().parse().unwrap();
        assert!(v.is_finite(), "loss {v} in {r}");
    }
    for f in [
        "config.toml",
        "run.json",
        "train_curve.png",
        "checkpoint/state.json",
        "checkpoint/params.safetensors",
        "checkpoint/replay.bin",
    ] {
        assert!(dir.path().join(f).exists(), "missing {f}");
    }
    // A second `train` into the same directory without --resume is refused.
    assert!(train_toy(&cfg, dir.path()).is_err());
}

/// QMIX on the toy game with `learner_extra` added to `[learner]`: (first test return, last).
fn toy_learning(learner_extra: &str) -> (f64, f64) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrainConfig::from_toml_str(
        &format!(
            "method = \"qmix\"\nmap = \"toy\"\nt_max = 6000\nn_envs = 2\nseed = 3\n\
             [learner]\nbatch_size = 8\nbuffer_size = 200\n{learner_extra}\n\
             [schedule]\ntest_interval = 1000\ntest_episodes = 16\ncheckpoint_interval = 0\n\
             [epsilon]\nanneal_steps = 2000\n"
        ),
        "inline",
    )
    .unwrap();
    let s = train_toy(&cfg, dir.path()).unwrap();
    let metrics = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    let first: f64 = metrics
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .nth(7)
        .unwrap()
        .parse()
        .unwrap();
    (first, s.last_test.outcome.mean_return)
}

#[test]
fn qmix_learns_the_toy_game() {
    // A uniformly random policy earns about a quarter per step (about 1.5 per episode here);
    // the optimum is one per step.
    let (first, last) = toy_learning("");
    assert!(last > 2.0 * first.max(1.0), "test return {first} -> {last}");
}

#[test]
fn qmix_with_td_lambda_targets_learns_the_toy_game() {
    let (first, last) = toy_learning("td_lambda = 0.6");
    assert!(last > 2.0 * first.max(1.0), "test return {first} -> {last}");
}

#[test]
fn tiny_qmix_run_on_the_real_map_is_finite() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrainConfig::from_toml_str(
        "method = \"qmix\"\nt_max = 300\nn_envs = 2\n\
         [learner]\nbatch_size = 4\nbuffer_size = 16\n\
         [schedule]\ntest_interval = 150\ntest_episodes = 2\ncheckpoint_interval = 0\n",
        "inline",
    )
    .unwrap();
    let make = trainer::sim::factory("1o_10b_vs_1r", "train").unwrap();
    let opts = TrainOptions {
        out: dir.path().to_path_buf(),
        resume: false,
        fresh_replay: false,
        progress: false,
        map: "1o_10b_vs_1r".into(),
        make_env: make.as_ref(),
    };
    let s = {
        let _g = torch_rng();
        train(&cfg, &opts).unwrap()
    };
    assert!(s.t_env >= 300 && s.train_steps > 0);
    let metrics = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    for r in metrics.lines().skip(1) {
        for v in r.split(',') {
            assert!(v.parse::<f64>().unwrap().is_finite(), "{r}");
        }
    }
}

#[test]
fn updates_per_batch_multiplies_the_training_steps() {
    // 4 worlds give 4 episodes per rollout batch; the buffer holds a training batch of 8
    // episodes from the second rollout batch on.
    let steps = |upb: usize| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = TrainConfig::from_toml_str(
            &format!(
                "method = \"qmix\"\nmap = \"toy\"\nt_max = 320\nn_envs = 4\nseed = 2\n\
                 [learner]\nbatch_size = 8\nbuffer_size = 64\nupdates_per_batch = {upb}\n\
                 [schedule]\ntest_interval = 1000\ntest_episodes = 2\ncheckpoint_interval = 0\n"
            ),
            "inline",
        )
        .unwrap();
        let s = train_toy(&cfg, dir.path()).unwrap();
        let run = std::fs::read_to_string(dir.path().join("run.json")).unwrap();
        (s.episodes, s.train_steps, run)
    };
    let (e1, n1, run1) = steps(1);
    let (e3, n3, run3) = steps(3);
    assert_eq!(e1 % 4, 0);
    assert!(e1 >= 40 && e3 >= 40, "{e1} / {e3} episodes");
    // Every rollout batch but the first is followed by training.
    assert_eq!(n1, e1 / 4 - 1);
    assert_eq!(n3, 3 * (e3 / 4 - 1));
    assert!(run1.contains("1 training step per batch"), "{run1}");
    assert!(run3.contains("3 training steps per batch"), "{run3}");
}
