//! Resume after a kill: a run killed after a checkpoint and resumed produces the same metrics
//! rows (all but the wall-clock columns) as an uninterrupted run of the same config.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

const CONFIG: &str = "n_envs = 2\n\
[learner]\nbatch_size = 8\nbuffer_size = 200\ntarget_update_episodes = 200\n\
[schedule]\ntest_interval = 500\ntest_episodes = 4\ncheckpoint_interval = 500\n\
[epsilon]\nanneal_steps = 2000\n";
const STEPS: &str = "6000";

fn cop_train() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cop-train"))
}

fn start_args(out: &Path, cfg: &Path) -> Vec<String> {
    [
        "train", "--map", "toy", "--method", "qmix", "--seed", "3", "--quiet", "--steps", STEPS,
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([
        "--config".into(),
        cfg.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ])
    .collect()
}

/// Metrics rows without the wall-clock columns (`elapsed_s`, `env_steps_per_s`).
fn rows(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    text.lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            f[..f.len() - 2].join(",")
        })
        .collect()
}

fn checkpoint_t_env(dir: &Path) -> Option<u64> {
    let s = std::fs::read_to_string(dir.join("checkpoint/state.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&s).ok()?;
    v["t_env"].as_u64()
}

/// Trains the toy run of `start_args` for `steps` env steps into `tmp/run` and returns its dir.
fn train_toy(tmp: &Path, steps: &str) -> std::path::PathBuf {
    let cfg = tmp.join("cfg.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let out = tmp.join("run");
    let mut args = start_args(&out, &cfg);
    let i = args.iter().position(|a| a == STEPS).unwrap();
    args[i] = steps.into();
    assert!(cop_train().args(&args).status().unwrap().success());
    out
}

#[test]
fn killed_run_resumes_without_losing_or_repeating_data() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("cfg.toml");
    std::fs::write(&cfg, CONFIG).unwrap();

    let full = tmp.path().join("full");
    let st = cop_train().args(start_args(&full, &cfg)).status().unwrap();
    assert!(st.success());

    let cut = tmp.path().join("cut");
    let mut child = cop_train().args(start_args(&cut, &cfg)).spawn().unwrap();
    let t0 = Instant::now();
    // Kill after the second checkpoint so the replay, RNG and optimiser state matter.
    while checkpoint_t_env(&cut).is_none_or(|t| t < 1000) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no checkpoint in time"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "run ended before it could be killed"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let at_kill = checkpoint_t_env(&cut).unwrap();
    assert!(at_kill < 6000, "the run had finished: nothing was tested");

    // Resuming with other settings is refused with a clear error.
    let bad = cop_train()
        .args(["train", "--resume", cut.to_str().unwrap(), "--seed", "4"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--resume uses the run's saved config"));

    let st = cop_train()
        .args(["train", "--resume", cut.to_str().unwrap(), "--quiet"])
        .status()
        .unwrap();
    assert!(st.success());
    assert_eq!(
        rows(&cut),
        rows(&full),
        "resumed metrics differ from the uninterrupted run"
    );
    assert_eq!(checkpoint_t_env(&cut), checkpoint_t_env(&full));
}

#[test]
fn bad_flags_and_files_give_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x");
    let o = cop_train()
        .args([
            "train",
            "--map",
            "toy",
            "--method",
            "nope",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown method 'nope'"));
    let o = cop_train()
        .args([
            "train",
            "--map",
            "nowhere",
            "--method",
            "qmix",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown map 'nowhere'"));
    let cfg = tmp.path().join("bad.toml");
    std::fs::write(&cfg, "learner = 3\n").unwrap();
    let o = cop_train()
        .args([
            "train",
            "--map",
            "toy",
            "--method",
            "qmix",
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.toml"));
    let o = cop_train()
        .args(["eval", "--run", tmp.path().to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a run directory"));
    let o = cop_train().args(["train", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&o.stdout);
    for flag in [
        "--map",
        "--method",
        "--laydown",
        "--steps",
        "--seed",
        "--config",
        "--out",
        "--resume",
    ] {
        assert!(help.contains(flag), "--help lacks {flag}");
    }
}

#[test]
fn eval_reports_every_laydown() {
    let tmp = tempfile::tempdir().unwrap();
    let out = train_toy(tmp.path(), "600");
    let o = cop_train()
        .args([
            "eval",
            "--run",
            out.to_str().unwrap(),
            "--laydowns",
            "a,b",
            "--episodes",
            "10",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 2);
    for r in v.as_array().unwrap() {
        assert_eq!(r["episodes"], 10);
        let (lo, w, hi) = (
            r["win_rate_lo"].as_f64().unwrap(),
            r["win_rate"].as_f64().unwrap(),
            r["win_rate_hi"].as_f64().unwrap(),
        );
        assert!(lo <= w && w <= hi);
    }
    let md = cop_train()
        .args([
            "eval",
            "--run",
            out.to_str().unwrap(),
            "--laydowns",
            "a",
            "--episodes",
            "5",
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&md.stdout).contains("| laydown |"));
}

/// A checkpoint without its `replay.bin` (as shipped models carry) is refused by a plain
/// `--resume` with an error naming the way out, and resumes with `--fresh-replay`: the budget is
/// reached, the metrics rows before the checkpoint are kept, and training goes on past it.
#[test]
fn a_checkpoint_without_replay_resumes_only_with_fresh_replay() {
    let tmp = tempfile::tempdir().unwrap();
    let out = train_toy(tmp.path(), "1000");
    let ck = checkpoint_t_env(&out).unwrap();
    // The rows a resume keeps: the header and those before the checkpoint.
    let before: Vec<String> = rows(&out)
        .into_iter()
        .filter(|r| {
            r.split(',')
                .next()
                .unwrap()
                .parse::<f64>()
                .map_or(true, |t| (t as u64) < ck)
        })
        .collect();
    std::fs::remove_file(out.join("checkpoint/replay.bin")).unwrap();

    let run = out.to_str().unwrap();
    let o = cop_train()
        .args(["train", "--resume", run, "--steps", "2000", "--quiet"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--fresh-replay"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    let o = cop_train()
        .args(["train", "--fresh-replay", "--steps", "2000"])
        .output()
        .unwrap();
    assert!(
        !o.status.success(),
        "--fresh-replay without --resume was accepted"
    );

    let o = cop_train()
        .args([
            "train",
            "--resume",
            run,
            "--fresh-replay",
            "--steps",
            "2000",
            "--quiet",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(checkpoint_t_env(&out).unwrap() >= 2000 && ck < 2000);
    let after = rows(&out);
    assert!(after.len() > before.len(), "no rows after the resume");
    assert_eq!(
        after[..before.len()],
        before[..],
        "rows before the checkpoint changed"
    );
    assert!(out.join("checkpoint/replay.bin").is_file());
}
