//! `cop-train` follows docs/CLI.md: its subcommands and flags are the doc's table, the shared
//! flags have the shared names, every `--help` has an example, a bad flag is status 2 and a
//! runtime failure status 1, each with one `cop-train: error:` line (not anyhow's `Error:`
//! with `Caused by:`), and the old spellings still work. Nothing here trains.

#[path = "../../firmware_sim/tests/cli_conventions_common/mod.rs"]
mod common;

use common::{assert_runtime_error, assert_usage_error, Bin};

const COP_TRAIN: Bin = Bin {
    name: "cop-train",
    path: env!("CARGO_BIN_EXE_cop-train"),
};

#[test]
fn subcommands_and_flags_are_the_documented_ones() {
    common::check_matches_docs(&COP_TRAIN);
}

#[test]
fn shared_flags_have_the_shared_names() {
    common::check_shared_flags(&COP_TRAIN);
    let help = COP_TRAIN.help(&["train"]);
    for f in [
        "--map",
        "--laydown",
        "--range",
        "--threads",
        "--seed",
        "--out",
    ] {
        assert!(common::flags(&help).contains(f), "train lacks {f}");
    }
    // The maps offered are the ones that exist.
    let map = common::flag_text(&help, "--map");
    for m in ["1o_10b_vs_1r", "1o_2r_vs_4r", "3s_vs_5z", "toy"] {
        assert!(map.contains(m), "{map}");
    }
    assert!(!map.contains("bane_vs_hM"), "{map}");
    for sub in [&["eval"][..], &["diagnose-s0"]] {
        assert!(common::flags(&COP_TRAIN.help(sub)).contains("--laydowns"));
    }
}

#[test]
fn every_help_has_an_example() {
    common::check_examples(&COP_TRAIN);
}

#[test]
fn bad_flags_and_command_lines_are_usage_errors() {
    common::check_bad_flag(&COP_TRAIN);
    assert_usage_error(
        &COP_TRAIN,
        &["train", "--map", "nowhere", "--method", "qmix", "--out", "unused"],
        "invalid value 'nowhere' for '--map <MAP>': unknown map 'nowhere' (known: 1o_10b_vs_1r, 1o_2r_vs_4r, 3s_vs_5z, toy)",
    );
    assert_usage_error(
        &COP_TRAIN,
        &[
            "train", "--map", "toy", "--method", "nope", "--out", "unused",
        ],
        "invalid value 'nope' for '--method <METHOD>': unknown method 'nope'",
    );
    assert_usage_error(
        &COP_TRAIN,
        &["train", "--map", "toy", "--method", "qmix"],
        "train needs --out DIR (or --resume DIR)\n",
    );
    assert_usage_error(
        &COP_TRAIN,
        &["train", "--out", "unused"],
        "train needs --map and --method (or --resume DIR)\n",
    );
    assert_usage_error(
        &COP_TRAIN,
        &["train", "--resume", "unused", "--envs", "4", "--freeze-policy"],
        "--resume uses the run's saved config: only --steps, --threads, --backend, --device, --fresh-replay and --quiet may be given (not --envs, --freeze-policy)\n",
    );
    assert_usage_error(
        &COP_TRAIN,
        &["eval", "--run", "unused", "--episodes", "0"],
        "invalid value '0' for '--episodes <N>': must be at least 1",
    );
    assert_usage_error(
        &COP_TRAIN,
        &["plot", "--curve", "no-label", "--out", "unused.png"],
        "--curve 'no-label': expected LABEL=RUN_DIR[,RUN_DIR...]\n",
    );
}

#[test]
fn runtime_failures_are_one_error_line() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("nowhere");
    let r = run.to_str().unwrap();
    let io = std::fs::read(run.join("config.toml")).unwrap_err();
    for sub in ["eval", "diagnose-s0"] {
        let msg = assert_runtime_error(&COP_TRAIN, &[sub, "--run", r]);
        // The I/O error once, though the config error also prints it in its own message.
        assert_eq!(msg.matches(&io.to_string()).count(), 1, "{sub}: {msg}");
        assert!(msg.starts_with(&format!("--run {r}")), "{sub}: {msg}");
    }
    let msg = assert_runtime_error(
        &COP_TRAIN,
        &[
            "export",
            "--run",
            r,
            "--out",
            dir.path().join("m.cop").to_str().unwrap(),
        ],
    );
    assert!(msg.contains(r), "{msg}");
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "learner = 3\n").unwrap();
    let msg = assert_runtime_error(
        &COP_TRAIN,
        &["bench", "learner", "--config", cfg.to_str().unwrap()],
    );
    assert!(msg.contains("bad.toml"), "{msg}");
}

/// `--comm-range` (old spelling of `--range`), `--threads 0` (all cores) and `eval --laydown`
/// (a list of one): parsed and applied. The run directory already holds a run, so `train`
/// prints its resolved config and stops before training.
#[test]
fn old_spellings_still_work() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    std::fs::create_dir_all(out.join("checkpoint")).unwrap();
    std::fs::write(out.join("checkpoint/state.json"), "{}").unwrap();
    let o = COP_TRAIN.run(&[
        "train",
        "--map",
        "toy",
        "--method",
        "qmix",
        "--comm-range",
        "5",
        "--threads",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("comm_range = 5.0"), "{err}");
    let threads: usize = err
        .lines()
        .find_map(|l| l.strip_prefix("torch_threads = "))
        .unwrap_or_else(|| panic!("no torch_threads in {err}"))
        .parse()
        .unwrap();
    assert!(threads >= 1, "{err}");
    let last = err.lines().last().unwrap();
    assert_eq!(
        last,
        format!(
            "cop-train: error: {} already holds a run: use --resume to continue it or pick a new --out",
            out.display()
        )
    );
    assert_eq!(err.matches("cop-train: error:").count(), 1, "{err}");
    // The alias and the new name are one flag.
    assert_usage_error(
        &COP_TRAIN,
        &["train", "--resume", "unused", "--comm-range", "5"],
        "--resume uses the run's saved config: only --steps, --threads, --backend, --device, --fresh-replay and --quiet may be given (not --range)\n",
    );
    // `--laydown` on a list command: parsed (the failure is the missing run, status 1).
    let msg = assert_runtime_error(
        &COP_TRAIN,
        &[
            "eval",
            "--run",
            dir.path().join("none").to_str().unwrap(),
            "--laydown",
            "test1",
        ],
    );
    assert!(msg.contains("not a run directory"), "{msg}");
}
