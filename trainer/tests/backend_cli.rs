//! `cop-train train --backend`: the chosen learner is the one that trains (named in
//! `run.json`), a run resumes on the other backend from the shared checkpoint format, and a
//! backend that cannot train the method is a clear error.

use std::process::Command;

const CONFIG: &str = "n_envs = 2\n\
[learner]\nbatch_size = 4\nbuffer_size = 50\n\
[schedule]\ntest_interval = 200\ntest_episodes = 2\ncheckpoint_interval = 200\n";

fn cop_train(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cop-train"))
        .args(args)
        .output()
        .expect("cop-train runs")
}

fn runner_line(dir: &std::path::Path) -> String {
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap();
    v["runner"].as_str().unwrap().to_string()
}

#[test]
fn backend_flag_picks_the_learner_and_runs_resume_across_backends() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let (cfg_s, out) = (cfg.display().to_string(), dir.path().join("run"));
    let out_s = out.display().to_string();
    let o = cop_train(&[
        "train",
        "--map",
        "toy",
        "--method",
        "qmix",
        "--steps",
        "400",
        "--quiet",
        "--backend",
        "fused",
        "--config",
        &cfg_s,
        "--out",
        &out_s,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        runner_line(&out).ends_with("fused learner"),
        "{}",
        runner_line(&out)
    );
    // The fused checkpoint resumes on the tch learner.
    let o = cop_train(&[
        "train",
        "--resume",
        &out_s,
        "--steps",
        "800",
        "--quiet",
        "--backend",
        "tch",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("tch learner"), "{err}");
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let last: u64 = csv
        .lines()
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(last >= 800, "{csv}");
}

#[test]
fn fused_backend_rejects_a_method_it_does_not_implement() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run").display().to_string();
    let o = cop_train(&[
        "train",
        "--map",
        "toy",
        "--method",
        "qmix-att",
        "--steps",
        "100",
        "--backend",
        "fused",
        "--out",
        &out,
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("learner.backend = \"fused\" does not implement method 'qmix-att'"),
        "{err}"
    );
    let o = cop_train(&["train", "--map", "toy", "--backend", "gpu", "--out", &out]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("gpu"));
}
