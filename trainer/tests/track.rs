//! Tracked laydowns (`schedule.track_laydowns`): every test writes one `track.csv` row per
//! tracked laydown, a resume drops the rows after its checkpoint and redoes them, and a laydown
//! the map does not have fails before the run starts.

use trainer::config::TrainConfig;
use trainer::train::{train, TrainOptions, TRACK_COLUMNS, TRACK_FILE};

fn cfg(t_max: u64) -> TrainConfig {
    let mut cfg = TrainConfig {
        method: "qmix".into(),
        map: "1o_10b_vs_1r".into(),
        t_max,
        ..TrainConfig::default()
    };
    cfg.n_envs = 2;
    cfg.learner.batch_size = 2;
    cfg.learner.buffer_size = 16;
    cfg.schedule.test_interval = 150;
    cfg.schedule.test_episodes = 2;
    cfg.schedule.checkpoint_interval = 300;
    cfg.schedule.track_laydowns = vec!["test3".into(), "test1".into()];
    cfg.schedule.track_episodes = 3;
    cfg
}

fn rows(path: &std::path::Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

fn run(cfg: &TrainConfig, dir: &std::path::Path, resume: bool) {
    let make = trainer::sim::factory("1o_10b_vs_1r", "train").unwrap();
    let opts = TrainOptions {
        out: dir.to_path_buf(),
        resume,
        fresh_replay: false,
        progress: false,
        map: cfg.map.clone(),
        make_env: make.as_ref(),
    };
    train(cfg, &opts).unwrap();
}

#[test]
fn every_test_tracks_each_laydown_and_a_resume_redoes_the_rows_after_its_checkpoint() {
    #[cfg(feature = "torch")]
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    run(&cfg(400), &out, false);
    let track = rows(&out.join(TRACK_FILE));
    assert_eq!(track[0], TRACK_COLUMNS);
    let metrics = rows(&out.join("metrics.csv"));
    let tests: Vec<&String> = metrics[1..].iter().map(|r| &r[0]).collect();
    // Two rows per test, in the tracked order, at the test's t_env.
    assert_eq!(track.len() - 1, 2 * tests.len(), "{track:?}");
    for (k, t) in tests.iter().enumerate() {
        for (j, name) in ["test3", "test1"].iter().enumerate() {
            let r = &track[1 + 2 * k + j];
            assert_eq!((&r[0], r[1].as_str(), r[2].as_str()), (*t, *name, "3"));
            let w: f64 = r[3].parse().unwrap();
            let (lo, hi): (f64, f64) = (r[4].parse().unwrap(), r[5].parse().unwrap());
            assert!((0.0..=1.0).contains(&w) && lo <= w && w <= hi, "{r:?}");
        }
    }
    // Extend the budget: the resumed run keeps the rows before its checkpoint, appends the rest.
    run(&cfg(700), &out, true);
    let after = rows(&out.join(TRACK_FILE));
    let metrics = rows(&out.join("metrics.csv"));
    assert_eq!(after.len() - 1, 2 * (metrics.len() - 1), "{after:?}");
    let ts: Vec<u64> = after[1..].iter().map(|r| r[0].parse().unwrap()).collect();
    assert!(ts.windows(2).all(|w| w[0] <= w[1]), "{ts:?}");
    // The final test's rows sit at the final checkpoint's t_env: the resume redoes them.
    let kept = track.len() - 2;
    assert_eq!(
        &after[1..kept],
        &track[1..kept],
        "rows before the checkpoint are kept"
    );
    assert!(ts.last().unwrap() >= &700);
}

#[test]
fn an_unknown_tracked_laydown_fails_before_the_run_starts() {
    let mut c = cfg(100);
    c.schedule.track_laydowns = vec!["test9".into()];
    let dir = tempfile::tempdir().unwrap();
    let make = trainer::sim::factory("1o_10b_vs_1r", "train").unwrap();
    let opts = TrainOptions {
        out: dir.path().join("run"),
        resume: false,
        fresh_replay: false,
        progress: false,
        map: c.map.clone(),
        make_env: make.as_ref(),
    };
    let e = train(&c, &opts).unwrap_err().to_string();
    assert!(e.contains("track_laydowns") && e.contains("test9"), "{e}");
    assert!(!dir.path().join("run/config.toml").exists());
}
