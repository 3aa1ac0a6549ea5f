//! Helpers of the sweep tests: a tiny toy-game sweep and the `cop-train` binary.
#![allow(dead_code)] // each test file uses its own subset

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A base config that trains the toy game in about a second per 1000 env steps.
pub const BASE: &str = "n_envs = 2\n\
[learner]\nbatch_size = 8\nbuffer_size = 200\n\
[schedule]\ntest_interval = 500\ntest_episodes = 4\ncheckpoint_interval = 500\n\
[epsilon]\nanneal_steps = 2000\n";

/// Writes `base.toml` and `sweep.toml` (`body` after the common head: toy map, qmix, the
/// base, runs under `runs/`) into `dir`; returns the sweep file.
pub fn write_sweep(dir: &Path, body: &str) -> PathBuf {
    std::fs::write(dir.join("base.toml"), BASE).unwrap();
    let f = dir.join("sweep.toml");
    std::fs::write(
        &f,
        format!("base = \"base.toml\"\nout = \"runs\"\n{body}\n[set]\nmap = \"toy\"\nmethod = \"qmix\"\n"),
    )
    .unwrap();
    f
}

/// `cop-train ARGS` (no terminal: no progress bars).
pub fn cop_train(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cop-train"))
        .args(args)
        .output()
        .expect("cop-train runs")
}

/// stdout and stderr of an output, for assertion messages.
pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `cop-train ARGS`, which must succeed; its stdout.
pub fn ok(args: &[&str]) -> String {
    let o = cop_train(args);
    assert!(o.status.success(), "cop-train {args:?}: {}", text(&o));
    String::from_utf8(o.stdout).unwrap()
}

/// The JSON file at `p`.
pub fn json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap()
}
