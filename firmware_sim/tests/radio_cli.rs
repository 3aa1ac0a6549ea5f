//! `cop-sim run` radio settings from the command line: `--burst` with the good-state loss, and
//! `--radio-config FILE` (the TOML of docs/RADIO.md) with flags overriding its fields.

use assert_cmd::Command;
use std::path::PathBuf;

fn cop_sim() -> Command {
    Command::cargo_bin("cop-sim").unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cop_sim_radio_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn run_json(extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["run", "--episodes", "2", "--threads", "1", "--json"];
    args.extend_from_slice(extra);
    let out = cop_sim()
        .args(&args)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    serde_json::from_slice(&out).expect("stdout is one JSON object")
}

fn run_err(extra: &[&str]) -> String {
    let mut args = vec!["run", "--episodes", "1", "--threads", "1"];
    args.extend_from_slice(extra);
    let out = cop_sim()
        .args(&args)
        .assert()
        .failure()
        .get_output()
        .stderr
        .clone();
    String::from_utf8(out).unwrap()
}

/// The TOML example of docs/RADIO.md, verbatim.
fn doc_example() -> String {
    let doc =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/RADIO.md")).unwrap();
    let start = doc
        .find("```toml\n")
        .expect("docs/RADIO.md has a TOML example")
        + 8;
    let len = doc[start..].find("```").unwrap();
    doc[start..start + len].to_owned()
}

#[test]
fn burst_sets_the_good_state_loss() {
    // Never bad (p_gb 0), so every burst drop is a good-state loss.
    let v = run_json(&["--burst", "0,1,1,0.5"]);
    let b = &v["radio"]["burst"];
    assert_eq!(
        (&b["p_gb"], &b["p_bg"], &b["loss_bad"], &b["loss_good"]),
        (&0.0.into(), &1.0.into(), &1.0.into(), &0.5.into())
    );
    assert!(v["messages"]["drops"]["burst"].as_u64().unwrap() > 0);
    // Three numbers keep their old meaning (loss_good 0).
    let v = run_json(&["--burst", "0.1,0.3,0.8"]);
    assert_eq!(v["radio"]["burst"]["loss_good"], 0.0);
    assert_eq!(v["radio"]["burst"]["loss_bad"], 0.8);
    let err = run_err(&["--burst", "0.1"]);
    assert!(
        err.contains("expected 2 to 4 numbers p_gb,p_bg[,loss_bad[,loss_good]]"),
        "{err}"
    );
}

#[test]
fn radio_config_file_is_read_and_flags_override_it() {
    let file = tmp("doc_example.toml");
    std::fs::write(&file, doc_example()).unwrap();
    let f = file.to_str().unwrap();
    let v = run_json(&["--radio-config", f]);
    let r = &v["radio"];
    assert_eq!(r["profile"], "nrf24");
    assert_eq!(r["range"], 9.0);
    assert_eq!(r["loss"], 0.05);
    assert_eq!(r["latency_steps"], 1);
    assert_eq!(r["burst"]["p_gb"], 0.01);
    assert_eq!(r["burst"]["p_bg"], 0.2);
    assert_eq!(r["burst"]["loss_bad"], 0.9);
    assert_eq!(r["burst"]["loss_good"], 0.0);
    assert_eq!(r["frame_check"], true);
    // Given flags replace those fields; the rest stays as the file says.
    let v = run_json(&[
        "--radio-config",
        f,
        "--loss",
        "0.2",
        "--range",
        "5",
        "--no-frame-check",
    ]);
    let r = &v["radio"];
    assert_eq!((&r["loss"], &r["range"]), (&0.2.into(), &5.0.into()));
    assert_eq!(r["frame_check"], false);
    assert_eq!(
        (&r["profile"], &r["burst"]["loss_bad"]),
        (&"nrf24".into(), &0.9.into())
    );
    let v = run_json(&["--radio-config", f, "--burst", "0.5,0.5"]);
    assert_eq!(v["radio"]["burst"]["p_gb"], 0.5);
    assert_eq!(v["radio"]["burst"]["loss_bad"], 1.0);
    // A file with only loss_good under [burst]: the rest of the table takes its defaults.
    let good = tmp("good_loss.toml");
    std::fs::write(&good, "[burst]\nloss_good = 0.25\n").unwrap();
    let v = run_json(&["--radio-config", good.to_str().unwrap()]);
    assert_eq!(v["radio"]["profile"], "ideal");
    assert_eq!(v["radio"]["burst"]["loss_good"], 0.25);
    assert_eq!(v["radio"]["burst"]["p_gb"], 0.0125);
}

#[test]
fn bad_radio_config_files_are_clear_errors() {
    let unknown = tmp("unknown.toml");
    std::fs::write(&unknown, "profile = \"nrf24\"\nlos = 0.1\n").unwrap();
    let err = run_err(&["--radio-config", unknown.to_str().unwrap()]);
    assert!(
        err.contains(&format!("--radio-config {}", unknown.display())),
        "{err}"
    );
    assert!(
        err.contains("line 2") && err.contains("unknown field `los`"),
        "{err}"
    );

    let syntax = tmp("syntax.toml");
    std::fs::write(&syntax, "loss = = 1\n").unwrap();
    let err = run_err(&["--radio-config", syntax.to_str().unwrap()]);
    assert!(
        err.contains("not a valid radio config") && err.contains("line 1"),
        "{err}"
    );

    let profile = tmp("profile.toml");
    std::fs::write(&profile, "profile = \"wifi\"\n").unwrap();
    let err = run_err(&["--radio-config", profile.to_str().unwrap()]);
    assert!(err.contains("wifi"), "{err}");

    let value = tmp("value.toml");
    std::fs::write(&value, "[burst]\nloss_good = 1.5\n").unwrap();
    let err = run_err(&["--radio-config", value.to_str().unwrap()]);
    assert!(
        err.contains(&format!("--radio-config {}", value.display()))
            && err.contains("`burst.loss_good` must be a probability in [0, 1]"),
        "{err}"
    );

    let missing = tmp("missing.toml");
    let err = run_err(&["--radio-config", missing.to_str().unwrap()]);
    assert!(err.contains("cannot read the file"), "{err}");
}
