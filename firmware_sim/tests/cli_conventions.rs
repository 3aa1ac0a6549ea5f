//! `cop-sim` follows docs/CLI.md: its subcommands and flags are the doc's table, the shared
//! flags have the shared names and value names, every `--help` has an example, a bad flag is
//! status 2 and a runtime failure status 1, each with one `cop-sim: error:` line.

#[path = "cli_conventions_common/mod.rs"]
mod common;

use common::{assert_runtime_error, assert_usage_error, Bin};

const COP_SIM: Bin = Bin {
    name: "cop-sim",
    path: env!("CARGO_BIN_EXE_cop-sim"),
};

#[test]
fn subcommands_and_flags_are_the_documented_ones() {
    common::check_matches_docs(&COP_SIM);
}

#[test]
fn shared_flags_have_the_shared_names() {
    common::check_shared_flags(&COP_SIM);
    // The concepts cop-sim has at all.
    let mut all = std::collections::BTreeSet::new();
    for path in COP_SIM.leaves() {
        let p: Vec<&str> = path.iter().map(String::as_str).collect();
        all.extend(common::flags(&COP_SIM.help(&p)));
    }
    for f in [
        "--model",
        "--map",
        "--laydown",
        "--range",
        "--threads",
        "--seed",
        "--json",
        "--out",
        "--episodes",
    ] {
        assert!(all.contains(f), "no cop-sim command has {f}");
    }
}

#[test]
fn every_help_has_an_example() {
    common::check_examples(&COP_SIM);
}

#[test]
fn bad_flags_and_values_are_usage_errors() {
    common::check_bad_flag(&COP_SIM);
    assert_usage_error(
        &COP_SIM,
        &["scripted", "--map", "nowhere", "--policy", "stand"],
        "invalid value 'nowhere' for '--map <MAP>': unknown map \"nowhere\"",
    );
    assert_usage_error(
        &COP_SIM,
        &["run", "--episodes", "0"],
        "invalid value '0' for '--episodes <N>': must be at least 1",
    );
    assert_usage_error(
        &COP_SIM,
        &["bench", "world", "--map", "3s_vs_5z", "--steps", "0"],
        "invalid value '0' for '--steps <N>': must be at least 1",
    );
    assert_usage_error(
        &COP_SIM,
        &["sweep-radio", "--ranges", "4,0", "--out", "unused"],
        "invalid value '0' for '--ranges <CELLS,...>': 0 must be a finite number > 0",
    );
    assert_usage_error(
        &COP_SIM,
        &[
            "render",
            "--map",
            "3s_vs_5z",
            "--px",
            "2",
            "--out",
            "unused.png",
        ],
        "invalid value '2' for '--px <PX>'",
    );
}

#[test]
fn runtime_failures_are_one_error_line() {
    let dir = std::env::temp_dir().join(format!("cop_sim_conventions_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("missing.cop");
    let m = missing.to_str().unwrap();
    let io = std::fs::read(&missing).unwrap_err();
    let msg = assert_runtime_error(&COP_SIM, &["run", "--model", m]);
    assert_eq!(msg, format!("reading model {m}: {io}"));
    // Not a model file: the parser's reason, once.
    let junk = dir.join("junk.cop");
    std::fs::write(&junk, b"not a model file, just some bytes here").unwrap();
    let msg = assert_runtime_error(
        &COP_SIM,
        &[
            "sweep-radio",
            "--model",
            junk.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ],
    );
    assert!(msg.contains("is not a valid model file"), "{msg}");
    // A laydown file that does not exist.
    let lay = dir.join("missing.toml");
    let msg = assert_runtime_error(
        &COP_SIM,
        &[
            "scripted",
            "--map",
            "3s_vs_5z",
            "--policy",
            "stand",
            "--episodes",
            "1",
            "--laydown",
            lay.to_str().unwrap(),
        ],
    );
    assert_eq!(msg.matches("missing.toml").count(), 1, "{msg}");
}

#[test]
fn threads_zero_means_all_cores_everywhere() {
    let all = |args: &[&str]| -> u64 {
        let o = COP_SIM.run(args);
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v["threads"].as_u64().unwrap()
    };
    let bench = all(&[
        "bench",
        "world",
        "--map",
        "3s_vs_5z",
        "--steps",
        "50",
        "--threads",
        "0",
        "--json",
    ]);
    let scripted = all(&[
        "scripted",
        "--map",
        "3s_vs_5z",
        "--policy",
        "stand",
        "--episodes",
        "2",
        "--threads",
        "0",
        "--json",
    ]);
    let run = all(&["run", "--episodes", "1", "--threads", "0", "--json"]);
    assert!(bench >= 1);
    assert_eq!((bench, scripted), (run, run));
}
