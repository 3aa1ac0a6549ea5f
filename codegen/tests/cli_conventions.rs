//! `cop-codegen` follows docs/CLI.md: its subcommands and flags are the doc's table, the model
//! is `--model FILE`, every `--help` has an example, a bad flag is status 2 and a runtime
//! failure status 1, each with one `cop-codegen: error:` line; the old spellings (positional
//! model, `c --out-dir`) still work.

#[path = "../../firmware_sim/tests/cli_conventions_common/mod.rs"]
mod common;

use common::{assert_runtime_error, assert_usage_error, Bin};

const COP_CODEGEN: Bin = Bin {
    name: "cop-codegen",
    path: env!("CARGO_BIN_EXE_cop-codegen"),
};

const SMALL_COP: &[u8] = include_bytes!("data/small.cop");

#[test]
fn subcommands_and_flags_are_the_documented_ones() {
    common::check_matches_docs(&COP_CODEGEN);
}

#[test]
fn shared_flags_have_the_shared_names() {
    common::check_shared_flags(&COP_CODEGEN);
    for path in COP_CODEGEN.leaves() {
        let p: Vec<&str> = path.iter().map(String::as_str).collect();
        let help = COP_CODEGEN.help(&p);
        assert!(common::flags(&help).contains("--model"), "{path:?}");
        // The positional spelling is hidden.
        assert!(
            !help.contains("[MODEL]") && !help.contains("<MODEL>"),
            "{help}"
        );
    }
}

#[test]
fn every_help_has_an_example() {
    common::check_examples(&COP_CODEGEN);
}

#[test]
fn bad_flags_and_missing_models_are_usage_errors() {
    common::check_bad_flag(&COP_CODEGEN);
    assert_usage_error(
        &COP_CODEGEN,
        &["report"],
        "the following required arguments were not provided:\n  --model <FILE>",
    );
    assert_usage_error(
        &COP_CODEGEN,
        &["report", "--model", "a.cop", "b.cop"],
        "the argument '--model <FILE>' cannot be used with '[MODEL]'",
    );
    assert_usage_error(
        &COP_CODEGEN,
        &["c", "--model", "a.cop"],
        "the following required arguments were not provided:\n  --out <DIR>",
    );
}

#[test]
fn runtime_failures_are_one_error_line() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.cop");
    let m = missing.to_str().unwrap();
    let io = std::fs::read(&missing).unwrap_err();
    for sub in ["rust", "report"] {
        let msg = assert_runtime_error(&COP_CODEGEN, &[sub, "--model", m]);
        assert_eq!(msg, format!("reading {m}: {io}"), "{sub}");
    }
    let junk = dir.path().join("junk.cop");
    std::fs::write(&junk, b"not a model file, just some bytes here").unwrap();
    let j = junk.to_str().unwrap();
    let out = dir.path().join("c");
    let msg = assert_runtime_error(
        &COP_CODEGEN,
        &["c", "--model", j, "--out", out.to_str().unwrap()],
    );
    assert_eq!(
        msg,
        format!("{j}: invalid model file: not a COP model file (bad magic)")
    );
}

#[test]
fn old_spellings_still_work() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("small.cop");
    std::fs::write(&model, SMALL_COP).unwrap();
    let m = model.to_str().unwrap();
    let stdout = |args: &[&str]| {
        let o = COP_CODEGEN.run(args);
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        o.stdout
    };
    // The model as a positional argument: the same output as --model.
    for sub in [&["report"][..], &["report", "--json"], &["rust"]] {
        let mut new = sub.to_vec();
        new.extend(["--model", m]);
        let mut old = sub.to_vec();
        old.push(m);
        assert_eq!(stdout(&new), stdout(&old), "{sub:?}");
    }
    // `c --out-dir DIR`, the old spelling of `c --out DIR`: the same headers.
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    stdout(&["c", "--model", m, "--out", a.to_str().unwrap()]);
    stdout(&["c", m, "--out-dir", b.to_str().unwrap()]);
    for h in ["cop.h", "cop_model.h"] {
        assert_eq!(
            std::fs::read(a.join(h)).unwrap(),
            std::fs::read(b.join(h)).unwrap(),
            "{h}"
        );
    }
}
