//! `cop-train train --backend`: the chosen learner is the one that trains (named in
//! `run.json`), a run resumes on the other backend from the shared checkpoint format (with the
//! feature `torch`), and a backend that cannot train the method is a clear error. Without the
//! feature every request for the tch learner is a clear error naming the fix; a COP run
//! trained by the tch learner still evaluates, diagnoses and exports with the fused networks.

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
    if cfg!(not(feature = "torch")) {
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
        assert_eq!(o.status.code(), Some(1));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("--features torch"), "{err}");
        return;
    }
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

/// The message of a failed `cop-train` run: status 1, one error line naming the fix.
#[cfg(not(feature = "torch"))]
fn needs_torch(o: &std::process::Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(1), "{err}");
    let line = err.lines().last().unwrap_or_default().to_string();
    assert!(line.starts_with("cop-train: error: "), "{err}");
    assert!(
        line.contains("needs the tch learner, which this build does not include")
            && line.contains("--features torch")
            && line.contains("docs/TRAINER.md"),
        "{err}"
    );
    line
}

#[cfg(not(feature = "torch"))]
#[test]
fn without_the_feature_tch_requests_fail_naming_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, CONFIG).unwrap();
    let cfg_s = cfg.display().to_string();
    let out = |n: &str| dir.path().join(n).display().to_string();
    let train = |extra: &[&str], o: &str| {
        let mut a = vec![
            "train", "--map", "toy", "--steps", "100", "--quiet", "--config", &cfg_s,
        ];
        a.extend_from_slice(extra);
        a.extend_from_slice(&["--out", o]);
        cop_train(&a)
    };
    let l = needs_torch(&train(&["--method", "qmix", "--backend", "tch"], &out("a")));
    assert!(l.contains("learner.backend = \"tch\""), "{l}");
    let l = needs_torch(&train(&["--method", "tarmac"], &out("b")));
    assert!(l.contains("method 'tarmac'"), "{l}");
    let l = needs_torch(&train(&["--method", "qmix", "--device", "cuda"], &out("c")));
    assert!(l.contains("--device cuda"), "{l}");
    // Nothing was written for the refused runs.
    for n in ["a", "b", "c"] {
        assert!(!dir.path().join(n).exists(), "{n}");
    }
    // A config asking for tch.
    std::fs::write(
        &cfg,
        CONFIG.replace("[schedule]", "backend = \"tch\"\n[schedule]"),
    )
    .unwrap();
    let l = needs_torch(&train(&["--method", "qmix"], &out("d")));
    assert!(l.contains("learner.backend"), "{l}");
    // A run of a method only tch implements (as a tch build writes it): eval names the fix.
    let run = dir.path().join("tarmac_run");
    std::fs::create_dir_all(run.join("checkpoint")).unwrap();
    std::fs::write(
        run.join("config.toml"),
        "map = \"toy\"\nmethod = \"tarmac\"\n",
    )
    .unwrap();
    std::fs::write(run.join("checkpoint/state.json"), "{}").unwrap();
    let r = run.display().to_string();
    let l = needs_torch(&cop_train(&[
        "eval",
        "--run",
        &r,
        "--laydowns",
        "a",
        "--episodes",
        "2",
    ]));
    assert!(l.contains("method 'tarmac'"), "{l}");
    needs_torch(&cop_train(&[
        "bench",
        "learner",
        "--map",
        "toy",
        "--method",
        "qmix",
        "--backend",
        "tch",
    ]));
}

/// `--device cuda` where libtorch finds no GPU (this build without `cuda`, or no GPU here):
/// a clear error before anything runs.
#[cfg(feature = "torch")]
#[test]
fn device_cuda_without_a_gpu_is_a_clear_error() {
    if tch::Cuda::is_available() {
        eprintln!("a CUDA device is available: the error path is not reachable here");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run").display().to_string();
    for backend in ["tch", "auto"] {
        let o = cop_train(&[
            "train",
            "--map",
            "toy",
            "--method",
            "qmix",
            "--steps",
            "100",
            "--quiet",
            "--backend",
            backend,
            "--device",
            "cuda",
            "--out",
            &out,
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(
            err.contains("--device cuda:") && err.contains("tch::Cuda::is_available() is false"),
            "{err}"
        );
        assert!(!dir.path().join("run").exists());
    }
    let o = cop_train(&[
        "train",
        "--map",
        "toy",
        "--method",
        "qmix",
        "--backend",
        "fused",
        "--device",
        "cuda",
        "--out",
        &out,
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("the fused learner runs on the CPU"));
}

/// The shipped model's run was trained by the tch learner for its first 1.75M env steps (then
/// by the fused one): it evaluates with the networks this build has (fused without the feature
/// `torch`) and its COP metrics are there.
#[test]
fn a_tch_trained_cop_run_evaluates_and_diagnoses() {
    let run = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/1o_10b_vs_1r");
    let r = run.display().to_string();
    let o = cop_train(&[
        "eval",
        "--run",
        &r,
        "--laydowns",
        "train",
        "--episodes",
        "4",
        "--envs",
        "4",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v[0]["episodes"], 4);
    assert!(v[0]["metric"].as_f64().unwrap() > 0.0);
    assert!(
        v[0]["hallucinations"]["counts"]["agent_steps"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    let o = cop_train(&[
        "diagnose-s0",
        "--run",
        &r,
        "--laydowns",
        "train",
        "--episodes",
        "2",
        "--envs",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v[0]["s0"]["agents"], 22);
}
