//! `cop-codegen` on good and bad input: typed parser errors as clear messages, non-zero exit,
//! nothing half-written at `--out`; `build::embed_to` tracks its input.

use std::path::Path;
use std::process::{Command, Output};

use runtime::model::crc32;

const SMALL_COP: &[u8] = include_bytes!("data/small.cop");

fn cli(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cop-codegen"))
        .args(args)
        .output()
        .unwrap()
}

fn reseal(mut b: Vec<u8>) -> Vec<u8> {
    let n = b.len();
    let c = crc32(&b[..n - 4]);
    b[n - 4..].copy_from_slice(&c.to_le_bytes());
    b
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn bad_models_fail_cleanly_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mut flipped = SMALL_COP.to_vec();
    flipped[200] ^= 0x10;
    let mut v2 = SMALL_COP.to_vec();
    v2[4] = 2;
    let v2 = reseal(v2);
    let mut badval = SMALL_COP.to_vec();
    // Corrupt the spec's n_agents (offset 32 + 1 + name length) to 0, resealed: a spec error.
    let name_len = badval[32] as usize;
    badval[33 + name_len] = 0;
    let badval = reseal(badval);
    let cases: [(&str, &[u8], &str); 5] = [
        ("flip.cop", &flipped, "CRC-32 mismatch"),
        ("v2.cop", &v2, "unsupported model format version 2"),
        ("spec.cop", &badval, "model spec is invalid"),
        ("short.cop", &SMALL_COP[..100], "model file truncated"),
        (
            "magic.cop",
            b"not a model file, just some bytes here",
            "bad magic",
        ),
    ];
    for (name, bytes, msg) in cases {
        let model = d.join(name);
        std::fs::write(&model, bytes).unwrap();
        let m = model.to_str().unwrap();
        // A fresh --out is not created; an existing one is left as it was.
        let out = d.join("out.rs");
        let o = cli(&["rust", "--model", m, "--out", out.to_str().unwrap()]);
        assert!(!o.status.success(), "{name}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(msg), "{name}: {err}");
        assert!(err.contains(name), "{name}: names the file: {err}");
        assert!(!out.exists(), "{name}: wrote {out:?}");
        std::fs::write(&out, "previous").unwrap();
        assert!(
            !cli(&["rust", "--model", m, "--out", out.to_str().unwrap()])
                .status
                .success()
        );
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous");
        std::fs::remove_file(&out).unwrap();
        let cdir = d.join("c");
        assert!(!cli(&["c", "--model", m, "--out", cdir.to_str().unwrap()])
            .status
            .success());
        assert!(!cdir.exists() || files_in(&cdir).is_empty());
        let o = cli(&["report", "--model", m, "--json"]);
        assert!(!o.status.success() && o.stdout.is_empty(), "{name}");
    }
    let o = cli(&["rust", "--model", d.join("missing.cop").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.cop"));
    // No temporary file was left behind anywhere.
    assert!(
        files_in(d).iter().all(|f| !f.contains(".tmp-")),
        "{:?}",
        files_in(d)
    );
}

/// Each cause appears exactly once on the one error line (issue 16: the chain printer and the
/// `Display` strings both added it, so it was printed twice).
#[test]
fn error_line_names_each_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let magic = d.join("magic.cop");
    std::fs::write(&magic, b"not a model file, just some bytes here").unwrap();
    let m = magic.to_str().unwrap();
    for args in [
        vec!["rust", "--model", m],
        vec!["c", "--model", m, "--out", d.join("c").to_str().unwrap()],
        vec!["report", "--model", m],
    ] {
        let o = cli(&args);
        assert!(!o.status.success());
        assert_eq!(
            String::from_utf8_lossy(&o.stderr),
            format!(
                "cop-codegen: error: {m}: invalid model file: not a COP model file (bad magic)\n"
            ),
            "{args:?}"
        );
    }
    let missing = d.join("missing.cop");
    let m = missing.to_str().unwrap();
    let o = cli(&["report", "--model", m]);
    let io = std::fs::read(&missing).unwrap_err();
    assert_eq!(
        String::from_utf8_lossy(&o.stderr),
        format!("cop-codegen: error: reading {m}: {io}\n")
    );
    // A write error: the output's directory does not exist.
    let small = d.join("small.cop");
    std::fs::write(&small, SMALL_COP).unwrap();
    let out = d.join("no-such-dir").join("model.rs");
    let o = cli(&[
        "rust",
        "--model",
        small.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let line = String::from_utf8_lossy(&o.stderr).into_owned();
    let prefix = format!("cop-codegen: error: writing {}: ", out.display());
    assert!(line.starts_with(&prefix), "{line}");
    let cause = line[prefix.len()..].trim_end();
    assert!(!cause.is_empty() && !cause.contains(": writing"), "{line}");
    assert_eq!(line.matches(cause).count(), 1, "{line}");
    // The same chain, once each, for callers without a chain printer (build scripts).
    let bytes = std::fs::read(&magic).unwrap();
    let e = codegen::rust::generate(&bytes).unwrap_err();
    assert_eq!(e.to_string(), "invalid model file");
    assert_eq!(
        e.display_chain(),
        "invalid model file: not a COP model file (bad magic)"
    );
}

#[test]
fn good_model_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = d.join("small.cop");
    std::fs::write(&model, SMALL_COP).unwrap();
    let m = model.to_str().unwrap();
    let out = d.join("model.rs");
    assert!(cli(&["rust", "--model", m, "--out", out.to_str().unwrap()])
        .status
        .success());
    assert_eq!(
        std::fs::read_to_string(&out).unwrap(),
        codegen::rust::generate(SMALL_COP).unwrap()
    );
    let cdir = d.join("c");
    assert!(cli(&["c", "--model", m, "--out", cdir.to_str().unwrap()])
        .status
        .success());
    assert_eq!(files_in(&cdir), ["cop.h", "cop_model.h"]);
    let o = cli(&["report", "--model", m, "--json"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let spec = runtime::model::Model::new_checked(SMALL_COP)
        .unwrap()
        .spec()
        .clone();
    assert_eq!(v["macs"]["per_step_full_inbox"], spec.macs_per_step());
    assert_eq!(v["flash"]["weight_bytes"], spec.weight_bytes());
    assert_eq!(v["message"]["payload_bytes"], 4);
    assert_eq!(v["targets"].as_array().unwrap().len(), 3);
    let by_layer: u64 = v["macs"]["by_layer"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["per_step"].as_u64().unwrap())
        .sum();
    assert_eq!(by_layer as usize, spec.macs_per_step());
    let o = cli(&["report", "--model", m]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("STM32F103"));
    assert!(files_in(d).iter().all(|f| !f.contains(".tmp-")));
}

#[test]
fn embed_tracks_the_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = d.join("m.cop");
    std::fs::write(&model, SMALL_COP).unwrap();
    let out = d.join("cop_model.rs");
    let mut directives = Vec::new();
    let opts = codegen::rust::Options::default();
    codegen::build::embed_to(&model, &out, &opts, &mut directives).unwrap();
    let text = String::from_utf8(directives).unwrap();
    assert_eq!(
        text,
        format!("cargo:rerun-if-changed={}\n", model.display())
    );
    let first = std::fs::read(&out).unwrap();
    assert_eq!(
        first,
        codegen::rust::generate(SMALL_COP).unwrap().as_bytes()
    );
    // A rejected model keeps the old output and still prints the directive (so fixing the
    // file re-runs the build script).
    let mut other = SMALL_COP.to_vec();
    other[40] ^= 1;
    std::fs::write(&model, &other).unwrap();
    let mut directives = Vec::new();
    assert!(codegen::build::embed_to(&model, &out, &opts, &mut directives).is_err());
    assert!(String::from_utf8(directives)
        .unwrap()
        .contains("rerun-if-changed"));
    assert_eq!(std::fs::read(&out).unwrap(), first);
}
