//! `cop-sim sweep-radio` with several models (the payload sweep): every model under every
//! radio profile it fits, at each loss rate, plus a no-messages run per model; a model whose
//! message is over a profile's payload limit is reported and not run. Random models, a few
//! episodes per point.

use assert_cmd::Command;
use firmware_sim::adapter::spec_for_map;
use firmware_sim::world::{MapId, WorldConfig};
use runtime::spec::{spec_1o_10b, MsgBits};
use runtime::testing::build_random_model;
use std::path::{Path, PathBuf};

fn cop_sim() -> Command {
    Command::cargo_bin("cop-sim").unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cop_sim_payload_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A random 1o_10b_vs_1r model with `msg_bytes`-byte messages, written to `dir/name`.
fn model(dir: &Path, name: &str, msg_bytes: u8, seed: u64) -> PathBuf {
    let (bytes, _) = build_random_model(&spec_1o_10b(msg_bytes, MsgBits::Eight, 1.0), seed);
    assert!(!bytes.is_empty());
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn payload_sweep_runs_what_fits_and_reports_what_does_not() {
    let dir = tmp("sweep");
    let small = model(&dir, "m4.cop", 4, 1);
    let large = model(&dir, "m16.cop", 16, 2);
    let out_dir = dir.join("out");
    let out = cop_sim()
        .args(["sweep-radio", "--model", s(&small), "--model", s(&large)])
        .args([
            "--radios",
            "nrf24,lora-us915-sf10",
            "--payload-losses",
            "0,0.5",
        ])
        .args(["--episodes", "2", "--threads", "2", "--out", s(&out_dir)])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let md = String::from_utf8(out).unwrap();
    assert_eq!(
        std::fs::read_to_string(out_dir.join("payload.md")).unwrap(),
        md
    );
    // Rows: model x profile, then the no-messages row of each model.
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| l.starts_with("| 4 B") || l.starts_with("| 16 B"))
        .collect();
    assert_eq!(rows.len(), 2 * 3, "{md}");
    assert!(md.contains("loss 0.5: win rate [95% CI]"), "{md}");
    let lora16 = rows
        .iter()
        .find(|l| l.starts_with("| 16 B") && l.contains("lora-us915-sf10"))
        .unwrap();
    assert_eq!(
        lora16.matches("does not fit (16 B > 11 B)").count(),
        2,
        "{lora16}"
    );
    assert!(!rows
        .iter()
        .any(|l| l.starts_with("| 4 B") && l.contains("does not fit")));
    assert_eq!(md.matches("none delivered (--no-messages)").count(), 2);

    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("payload.json")).unwrap())
            .unwrap();
    assert_eq!(v["command"], "sweep-radio");
    assert_eq!(v["mode"], "payload");
    assert_eq!(v["map"], "1o_10b_vs_1r");
    assert_eq!(v["episodes_per_point"], 2);
    assert_eq!(
        v["profiles"],
        serde_json::json!(["nrf24", "lora-us915-sf10"])
    );
    assert_eq!(v["losses"], serde_json::json!([0.0, 0.5]));
    let models = v["models"].as_array().unwrap();
    assert_eq!(models.len(), 2);
    assert_eq!(models[0]["model"]["msg_bytes"], 4);
    assert_eq!(models[1]["model"]["msg_bytes"], 16);
    for m in models {
        assert_eq!(m["no_messages"]["no_messages"], true);
        assert_eq!(m["no_messages"]["delivered"], 0);
        let profiles = m["profiles"].as_array().unwrap();
        assert_eq!(profiles.len(), 2);
        assert_eq!(profiles[0]["profile"], "nrf24");
        assert_eq!(profiles[0]["payload_limit"], 32);
        assert_eq!(profiles[0]["range"], 16.0);
        assert_eq!(profiles[1]["profile"], "lora-us915-sf10");
        assert_eq!(profiles[1]["payload_limit"], 11);
        assert_eq!(profiles[1]["range"], 64.0);
    }
    // The 4-byte model fits both profiles: two loss points each, with traffic.
    for p in models[0]["profiles"].as_array().unwrap() {
        assert_eq!(p["fits"], true);
        assert!(p["not_run"].is_null());
        let pts = p["points"].as_array().unwrap();
        assert_eq!(pts.len(), 2);
        assert_eq!(pts[0]["loss"], 0.0);
        assert_eq!(pts[1]["loss"], 0.5);
        assert!(pts[0]["offered"].as_u64().unwrap() > 0);
        let wr = pts[0]["win_rate"].as_f64().unwrap();
        assert!(pts[0]["win_rate_lo"].as_f64().unwrap() <= wr);
        assert!(wr <= pts[0]["win_rate_hi"].as_f64().unwrap());
        // Loss 0.5 drops frames the loss-0 point delivers (the same episodes).
        assert!(pts[1]["delivered"].as_u64().unwrap() < pts[0]["delivered"].as_u64().unwrap());
    }
    // The 16-byte model fits nRF24's 32 bytes, not LoRa's 11: LoRa was not run.
    let nrf = &models[1]["profiles"][0];
    assert_eq!(nrf["fits"], true);
    assert_eq!(nrf["points"].as_array().unwrap().len(), 2);
    let lora = &models[1]["profiles"][1];
    assert_eq!(lora["fits"], false);
    assert_eq!(lora["not_run"], "does not fit (16 B > 11 B)");
    assert!(lora["points"].as_array().unwrap().is_empty());

    let file = std::io::BufReader::new(std::fs::File::open(out_dir.join("payload.png")).unwrap());
    let reader = png::Decoder::new(file).read_info().unwrap();
    assert!(reader.info().width > 1000 && reader.info().height >= 400);
    // The one-model outputs are not written.
    assert!(!out_dir.join("sweep.json").exists());
}

#[test]
fn one_model_with_radios_is_a_payload_sweep() {
    let dir = tmp("one");
    let m = model(&dir, "m8.cop", 8, 3);
    let out_dir = dir.join("out");
    cop_sim()
        .args(["sweep-radio", "--model", s(&m), "--radios", "ble-adv"])
        .args(["--payload-losses", "0.2", "--range", "9", "--episodes", "1"])
        .args(["--threads", "1", "--out", s(&out_dir)])
        .assert()
        .success();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("payload.json")).unwrap())
            .unwrap();
    assert_eq!(v["range"], 9.0);
    let p = &v["models"][0]["profiles"][0];
    assert_eq!(p["profile"], "ble-adv");
    assert_eq!(p["range"], 9.0);
    assert_eq!(p["points"][0]["loss"], 0.2);
    assert_eq!(p["points"][0]["range"], 9.0);
}

/// The command fails with status `code` and `needle` on its one error line.
fn fails(args: &[&str], code: i32, needle: &str) {
    let out = cop_sim()
        .args(args)
        .assert()
        .code(code)
        .get_output()
        .clone();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(err.contains(needle), "{args:?}: {err}");
    assert!(err.starts_with("cop-sim: error: "), "{err}");
}

#[test]
fn bad_model_sets_are_clear_errors() {
    let dir = tmp("errors");
    let a = model(&dir, "a.cop", 4, 1);
    let b = model(&dir, "b.cop", 8, 2);
    let out = dir.join("out");
    let out = s(&out);
    // A model of another map.
    let other_spec = spec_for_map(
        &WorldConfig::new(MapId::from_name("3s_vs_5z").unwrap()),
        4,
        MsgBits::Eight,
        1.0,
    )
    .unwrap();
    let other = dir.join("other.cop");
    std::fs::write(&other, build_random_model(&other_spec, 4).0).unwrap();
    let msg = format!(
        "the models are for different maps: --model {} is for map 1o_10b_vs_1r, --model {} for map 3s_vs_5z",
        s(&a),
        s(&other)
    );
    fails(
        &[
            "sweep-radio",
            "--model",
            s(&a),
            "--model",
            s(&other),
            "--out",
            out,
        ],
        1,
        &msg,
    );
    // Not a model file.
    let junk = dir.join("junk.cop");
    std::fs::write(&junk, b"not a model file, just some bytes").unwrap();
    fails(
        &[
            "sweep-radio",
            "--model",
            s(&a),
            "--model",
            s(&junk),
            "--out",
            out,
        ],
        1,
        &format!("model {} is not a valid model file", s(&junk)),
    );
    // A missing file.
    let missing = dir.join("missing.cop");
    fails(
        &[
            "sweep-radio",
            "--model",
            s(&a),
            "--model",
            s(&missing),
            "--out",
            out,
        ],
        1,
        &format!("reading model {}", s(&missing)),
    );
    // The same file twice, and the same model under two names.
    fails(
        &[
            "sweep-radio",
            "--model",
            s(&a),
            "--model",
            s(&b),
            "--model",
            s(&a),
            "--out",
            out,
        ],
        2,
        "are the same file",
    );
    let copy = dir.join("copy.cop");
    std::fs::copy(&a, &copy).unwrap();
    fails(
        &[
            "sweep-radio",
            "--model",
            s(&a),
            "--model",
            s(&copy),
            "--out",
            out,
        ],
        1,
        "have identical contents",
    );
    // Options of the other sweep.
    for flag in [
        ["--losses", "0,0.5"],
        ["--ranges", "4"],
        ["--radio", "nrf24"],
    ] {
        fails(
            &[
                "sweep-radio",
                "--model",
                s(&a),
                "--model",
                s(&b),
                flag[0],
                flag[1],
                "--out",
                out,
            ],
            2,
            &format!(
                "{} is an option of the one-model loss and range sweep",
                flag[0]
            ),
        );
    }
    fails(
        &[
            "sweep-radio",
            "--model",
            s(&a),
            "--payload-losses",
            "0.3",
            "--out",
            out,
        ],
        2,
        "--payload-losses is an option of the payload sweep",
    );
    fails(
        &["sweep-radio", "--radios", "nrf24,wifi", "--out", out],
        2,
        "unknown radio profile `wifi`",
    );
    fails(
        &["sweep-radio", "--radios", "nrf24,nrf24", "--out", out],
        2,
        "--radios lists nrf24 twice",
    );
    // Nothing ran, nothing was written.
    assert!(!dir.join("out").join("payload.json").exists());
}
