//! Smoke tests of the `cop-sim` binary: render writes a valid PNG, scripted prints sane JSON,
//! bad input exits non-zero with a message.

use assert_cmd::Command;

fn cop_sim() -> Command {
    Command::cargo_bin("cop-sim").unwrap()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("cop_sim_cli_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn png_size(path: &std::path::Path) -> (u32, u32) {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut reader = png::Decoder::new(file).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    // Not a blank image: several distinct colors.
    let mut colors: Vec<[u8; 3]> = buf[..info.buffer_size()]
        .chunks(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    colors.sort();
    colors.dedup();
    assert!(colors.len() > 10, "only {} colors", colors.len());
    (info.width, info.height)
}

#[test]
fn render_writes_a_png() {
    let out = tmp("one.png");
    cop_sim()
        .args([
            "render",
            "--map",
            "1o_10b_vs_1r",
            "--laydown",
            "test2",
            "--seed",
            "3",
        ])
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let (w, h) = png_size(&out);
    assert_eq!((w, h), (32 * 20 + 12, 32 * 20 + 18 + 12));
    let grid = tmp("grid.png");
    cop_sim()
        .args([
            "render",
            "--map",
            "1o_2r_vs_4r",
            "--grid",
            "4",
            "--steps",
            "3",
        ])
        .arg("--out")
        .arg(&grid)
        .assert()
        .success();
    let (w, _) = png_size(&grid);
    assert_eq!(w, 2 * (320 + 6) + 6);
}

#[test]
fn scripted_prints_sane_json_independent_of_threads() {
    let run = |threads: &str| {
        let out = cop_sim()
            .args([
                "scripted",
                "--map",
                "3s_vs_5z",
                "--laydown",
                "test1",
                "--policy",
                "kite",
                "--episodes",
                "24",
                "--seed",
                "5",
                "--json",
                "--threads",
                threads,
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v
    };
    let a = run("1");
    let b = run("2");
    for key in ["map", "laydown", "policy", "stats_version"] {
        assert!(a[key].is_string(), "{key}");
    }
    assert_eq!(a["episodes"], 24);
    let (w, lo, hi) = (
        a["win_rate"].as_f64().unwrap(),
        a["win_rate_lo"].as_f64().unwrap(),
        a["win_rate_hi"].as_f64().unwrap(),
    );
    assert!((0.0..=1.0).contains(&w) && lo <= w && w <= hi && hi <= 1.0);
    assert!(a["mean_return"].as_f64().unwrap() >= 0.0);
    assert!((0.0..=1.0).contains(&a["timeout_rate"].as_f64().unwrap()));
    for key in [
        "wins",
        "win_rate",
        "mean_return",
        "std_return",
        "timeout_rate",
        "mean_steps",
    ] {
        assert_eq!(a[key], b[key], "{key} differs between 1 and 2 threads");
    }
}

#[test]
fn bench_prints_a_json_line() {
    let out = cop_sim()
        .args([
            "bench",
            "world",
            "--map",
            "1o_10b_vs_1r",
            "--steps",
            "300",
            "--threads",
            "2",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["map"], "1o_10b_vs_1r");
    assert_eq!(v["steps"], 300);
    assert_eq!(v["threads"], 2);
    assert_eq!(v["stats_version"], "sc2_4_10");
    assert!(v["steps_per_sec"].as_f64().unwrap() > 0.0);
}

#[test]
fn bad_input_fails_with_a_message() {
    let bad = tmp("bad.toml");
    std::fs::write(
        &bad,
        "map = \"3s_vs_5z\"\nenemy_policy = \"guard\"\n[[groups]]\nkind = \"marine\"\n",
    )
    .unwrap();
    let out = cop_sim()
        .args([
            "scripted",
            "--map",
            "3s_vs_5z",
            "--policy",
            "stand",
            "--laydown",
        ])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("groups[0].kind") && err.contains("marine"),
        "{err}"
    );
    cop_sim()
        .args(["render", "--map", "4m_vs_5m", "--out", "x.png"])
        .assert()
        .failure();
    cop_sim()
        .args(["scripted", "--map", "3s_vs_5z", "--policy", "teleport"])
        .assert()
        .failure();
    cop_sim()
        .args([
            "scripted",
            "--map",
            "3s_vs_5z",
            "--policy",
            "stand",
            "--laydown",
            "test7",
        ])
        .assert()
        .failure();
}
