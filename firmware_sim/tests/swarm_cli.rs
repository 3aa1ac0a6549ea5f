//! Smoke tests of `cop-sim run` and `cop-sim sweep-radio` on tiny episode counts.

use assert_cmd::Command;
use std::path::PathBuf;

fn cop_sim() -> Command {
    Command::cargo_bin("cop-sim").unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cop_sim_swarm_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn json(out: &[u8]) -> serde_json::Value {
    serde_json::from_slice(out).expect("stdout is one JSON object")
}

#[test]
fn run_json_reports_every_metric() {
    let out = cop_sim()
        .args([
            "run",
            "--map",
            "1o_10b_vs_1r",
            "--episodes",
            "3",
            "--threads",
            "1",
            "--range",
            "9",
            "--loss",
            "0.1",
            "--json",
        ])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v = json(&out);
    assert_eq!(v["command"], "run");
    assert_eq!(v["map"], "1o_10b_vs_1r");
    assert_eq!(v["episodes"], 3);
    assert_eq!(v["outcome"]["episodes"], 3);
    let wr = v["outcome"]["win_rate"].as_f64().unwrap();
    let (lo, hi) = (
        v["outcome"]["win_rate_lo"].as_f64().unwrap(),
        v["outcome"]["win_rate_hi"].as_f64().unwrap(),
    );
    assert!(lo <= wr && wr <= hi);
    assert!(v["cop"]["mse"].as_f64().unwrap() > 0.0);
    assert!(v["cop"]["mse_seen"].is_number() && v["cop"]["mse_tracked"].is_number());
    assert!(v["hallucinations"]["within_sight_per_agent_step"].is_number());
    assert!(v["messages"]["frames_on_air"].as_u64().unwrap() > 0);
    assert!(v["messages"]["drops"]["loss"].as_u64().unwrap() > 0);
    assert!(v["timing"]["inference"]["p50_us"].as_f64().unwrap() > 0.0);
    assert_eq!(v["radio"]["range"], 9.0);
    // The world's knobs are logged with the result.
    assert_eq!(v["world"]["stats_version"], "sc2_4_10");
    assert!(v["world"]["sight"].is_number());
    // Whichever model was picked, its provenance is stated.
    assert!(v["model"]["untrained"].is_boolean());
}

#[test]
fn run_same_seed_same_numbers_and_no_messages_is_silent() {
    let run = |extra: &[&str]| {
        let mut args = vec!["run", "--episodes", "2", "--json", "--seed", "5"];
        args.extend_from_slice(extra);
        json(&cop_sim().args(&args).assert().success().get_output().stdout)
    };
    let a = run(&["--threads", "1"]);
    let b = run(&["--threads", "2"]);
    for k in ["outcome", "cop", "hallucinations", "messages"] {
        assert_eq!(a[k], b[k], "{k}");
    }
    let q = run(&["--no-messages"]);
    assert_eq!(q["no_messages"], true);
    assert_eq!(q["messages"]["frames_on_air"], 0);
    assert_eq!(q["messages"]["inbox"]["received"], 0);
    assert_eq!(q["messages"]["inbox"]["empty"], q["agent_steps"]);
}

#[test]
fn run_renders_an_episode() {
    let dir = tmp("render");
    cop_sim()
        .args([
            "run",
            "--episodes",
            "1",
            "--render-episode",
            "0",
            "--px",
            "4",
            "--out",
        ])
        .arg(&dir)
        .assert()
        .success();
    let pngs: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
        .collect();
    assert!(pngs.len() > 5, "{} PNGs", pngs.len());
    assert!(dir.join("episode0_t000.png").is_file());
}

#[test]
fn bad_input_is_a_clear_error() {
    let fails = |args: &[&str], needle: &str| {
        let out = cop_sim().args(args).assert().failure().get_output().clone();
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(err.contains(needle), "{args:?}: {err}");
    };
    fails(&["run", "--loss", "1.5", "--episodes", "1"], "loss");
    fails(&["run", "--radio", "wifi"], "unknown radio profile");
    fails(&["run", "--burst", "0.1"], "p_gb,p_bg");
    fails(&["run", "--episodes", "0"], "--episodes");
    fails(&["run", "--hard", "--episodes", "1"], "obs_dim");
    fails(&["run", "--model", "/nonexistent.cop"], "reading model");
    fails(&["run", "--render-episode", "0"], "--out");
    fails(
        &["sweep-radio", "--losses", "0,2", "--out", "/tmp/x"],
        "probability",
    );
}

#[test]
fn sweep_radio_writes_table_json_and_plots() {
    let dir = tmp("sweep");
    let out = cop_sim()
        .args([
            "sweep-radio",
            "--episodes",
            "2",
            "--losses",
            "0,0.5",
            "--ranges",
            "4,46",
            "--threads",
            "2",
            "--out",
        ])
        .arg(&dir)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let md = String::from_utf8(out).unwrap();
    assert!(
        md.contains("## Loss rate") && md.contains("## Range"),
        "{md}"
    );
    assert_eq!(std::fs::read_to_string(dir.join("sweep.md")).unwrap(), md);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(v["loss_sweep"].as_array().unwrap().len(), 2);
    assert_eq!(v["range_sweep"].as_array().unwrap().len(), 2);
    // At loss 0.5 about half the frames that reach the loss stage are lost.
    let p = &v["loss_sweep"][1];
    assert!(p["delivered"].as_u64().unwrap() < v["loss_sweep"][0]["delivered"].as_u64().unwrap());
    assert_eq!(v["no_messages"]["delivered"], 0);
    for f in ["sweep_loss.png", "sweep_range.png"] {
        let file = std::io::BufReader::new(std::fs::File::open(dir.join(f)).unwrap());
        let reader = png::Decoder::new(file).read_info().unwrap();
        assert!(reader.info().width > 500, "{f}");
    }
}
