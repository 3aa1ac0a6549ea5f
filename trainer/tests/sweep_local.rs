//! `cop-train sweep` on this machine, end to end on tiny toy-game sweeps: `--dry-run` lists the
//! runs and touches nothing, the runs train `--jobs` at a time, are evaluated and collected into
//! a table; a rerun skips them; a raised budget resumes them; a killed sweep resumes; a changed
//! config is refused; `--collect` computes the table's numbers from the runs' eval.json files;
//! `--slurm --dry-run` prints the batch script; bad sweep files are one clear error line.

#[path = "sweep_common/mod.rs"]
mod common;

use common::{cop_train, json, ok, text, write_sweep};
use std::path::Path;
use std::time::{Duration, Instant};

const TWO_SEEDS: &str = "t_max = 1500\nseeds = [1, 2]\n\
[eval]\nlaydowns = [\"train\", \"test1\"]\nepisodes = 10\n";

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// The state column of `--dry-run` for each run, in order.
fn states(sweep: &Path) -> Vec<String> {
    let out = ok(&["sweep", &s(sweep), "--dry-run"]);
    out.lines()
        .skip(2)
        .map(|l| {
            let f: Vec<&str> = l.split("  ").filter(|x| !x.trim().is_empty()).collect();
            f[2].trim().to_string()
        })
        .collect()
}

fn checkpoint_t_env(dir: &Path) -> Option<u64> {
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("checkpoint/state.json")).ok()?).ok()?;
    v["t_env"].as_u64()
}

#[test]
fn local_sweep_runs_skips_evaluated_runs_and_resumes_a_raised_budget() {
    let tmp = tempfile::tempdir().unwrap();
    let f = write_sweep(tmp.path(), TWO_SEEDS);
    let runs = tmp.path().join("runs");

    // --dry-run: the runs, all new, and nothing written.
    let dry = ok(&["sweep", &s(&f), "--dry-run"]);
    assert!(dry.starts_with("sweep sweep: 2 runs in "), "{dry}");
    assert!(dry.contains("varied: seed"), "{dry}");
    assert!(dry.contains("    0  seed=1"), "{dry}");
    assert!(dry.contains("    1  seed=2"), "{dry}");
    assert_eq!(states(&f), ["new", "new"]);
    assert!(!runs.exists(), "--dry-run wrote {}", runs.display());

    // Both runs at once: trained, evaluated, collected.
    let o = cop_train(&["sweep", &s(&f), "--jobs", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("2 new"), "{err}");
    assert_eq!(err.matches("] trained seed=").count(), 2, "{err}");
    for name in ["seed=1", "seed=2"] {
        let d = runs.join(name);
        for file in [
            "sweep-config.toml",
            "config.toml",
            "train.log",
            "eval.json",
            "metrics.csv",
        ] {
            assert!(d.join(file).exists(), "{name}: no {file}");
        }
        assert!(!d.join("sweep.lock").exists(), "{name}: the lock stayed");
        assert!(checkpoint_t_env(&d).unwrap() >= 1500);
        let e = json(&d.join("eval.json"));
        assert_eq!(e["settings"]["episodes"], 10);
        assert_eq!(e["rows"].as_array().unwrap().len(), 2);
    }
    for file in ["table.md", "table.csv", "table.json"] {
        assert!(runs.join("results").join(file).exists(), "no {file}");
    }
    let t = json(&runs.join("results/table.json"));
    assert_eq!(t["runs_evaluated"], 2);
    assert_eq!(
        t["cells"].as_array().unwrap().len(),
        2,
        "one group, two laydowns"
    );
    assert_eq!(t["cells"][0]["seeds"].as_array().unwrap().len(), 2);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("| seeds | train | test1 |"), "{stdout}");
    assert_eq!(states(&f), ["evaluated", "evaluated"]);

    // A rerun skips both.
    let log = std::fs::read_to_string(runs.join("seed=1/train.log")).unwrap();
    let o = cop_train(&["sweep", &s(&f), "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("(2 evaluated, 0 finished, 0 partial, 0 new, 0 changed)"),
        "{err}"
    );
    assert!(!err.contains("trained"), "{err}");
    assert_eq!(
        std::fs::read_to_string(runs.join("seed=1/train.log")).unwrap(),
        log
    );

    // A raised budget: partial, resumed from the checkpoint, evaluated again.
    let raised = std::fs::read_to_string(&f)
        .unwrap()
        .replace("t_max = 1500", "t_max = 2500");
    std::fs::write(&f, raised).unwrap();
    let st = states(&f);
    assert!(st.iter().all(|x| x.starts_with("partial (")), "{st:?}");
    let o = cop_train(&["sweep", &s(&f), "--jobs", "1", "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(
        err.matches("] resumed and trained seed=").count(),
        2,
        "{err}"
    );
    for name in ["seed=1", "seed=2"] {
        let d = runs.join(name);
        assert!(checkpoint_t_env(&d).unwrap() >= 2500);
        let log = std::fs::read_to_string(d.join("train.log")).unwrap();
        assert!(log.contains("== cop-train sweep: resuming"), "{log}");
        assert!(log.contains("resumed "), "the trainer resumed: {log}");
        assert!(
            json(&d.join("eval.json"))["settings"]["t_env"]
                .as_u64()
                .unwrap()
                >= 2500
        );
    }
    assert_eq!(states(&f), ["evaluated", "evaluated"]);

    // Another config in the run directories: refused, naming the key.
    let changed = std::fs::read_to_string(&f)
        .unwrap()
        .replace("[set]\n", "[set]\n\"learner.lr\" = 0.001\n");
    std::fs::write(&f, changed).unwrap();
    assert_eq!(states(&f), ["changed (learner.lr)", "changed (learner.lr)"]);
    let o = cop_train(&["sweep", &s(&f), "--quiet"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("holds a run of another config (learner.lr)"),
        "{err}"
    );
    assert!(
        err.lines()
            .last()
            .unwrap()
            .starts_with("cop-train: error: 2 of 2 runs failed"),
        "{err}"
    );
}

#[test]
fn a_killed_sweep_resumes_its_partial_run() {
    use std::os::unix::process::CommandExt;
    let tmp = tempfile::tempdir().unwrap();
    let f = write_sweep(
        tmp.path(),
        "t_max = 6000\n[eval]\nlaydowns = [\"train\"]\nepisodes = 5\n",
    );
    let run = tmp.path().join("runs/base");
    // The sweep and its trainer in their own process group, killed together.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_cop-train"))
        .args(["sweep", &s(&f), "--quiet"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .process_group(0)
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while checkpoint_t_env(&run).is_none_or(|t| t < 1000) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no checkpoint in time"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the sweep ended before the kill"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // The shell's kill (always there, unlike procps' /usr/bin/kill) signals the whole group.
    let st = std::process::Command::new("sh")
        .args(["-c", &format!("kill -s KILL -- -{}", child.id())])
        .status()
        .unwrap();
    assert!(st.success());
    child.wait().unwrap();
    let at_kill = checkpoint_t_env(&run).unwrap();
    assert!(at_kill < 6000, "the run had finished: nothing was tested");
    // The trainer may need a moment to be gone.
    let t0 = Instant::now();
    loop {
        let st = states(&f);
        if st[0].starts_with("partial (") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "{st:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
    let o = cop_train(&["sweep", &s(&f), "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("] resumed and trained base"), "{err}");
    assert!(checkpoint_t_env(&run).unwrap() >= 6000);
    let log = std::fs::read_to_string(run.join("train.log")).unwrap();
    assert!(
        log.contains(&format!(
            "== cop-train sweep: resuming base at {at_kill} env steps"
        )),
        "{log}"
    );
    assert_eq!(states(&f), ["evaluated"]);
}

/// An eval.json of `wins` of `episodes` on each laydown of `rows`.
fn eval_json(t_env: u64, rows: &[(&str, usize, usize)]) -> String {
    let rows: Vec<serde_json::Value> = rows
        .iter()
        .map(|(l, wins, n)| {
            let (lo, hi) = firmware_sim::outcome::wilson(*wins, *n);
            serde_json::json!({
                "laydown": l, "messages": true, "episodes": n, "wins": wins,
                "win_rate": *wins as f64 / *n as f64, "win_rate_lo": lo, "win_rate_hi": hi,
                "mean_return": 1.0, "std_return": 0.0, "timeout_rate": 0.0, "mean_steps": 8.0,
                "metric": null
            })
        })
        .collect();
    serde_json::json!({
        "settings": {"laydowns": ["train", "test1"], "episodes": 10, "seed": 20000,
                     "no_messages": false, "t_env": t_env},
        "rows": rows
    })
    .to_string()
}

#[test]
fn collected_table_numbers_are_the_hand_computed_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let f = write_sweep(
        tmp.path(),
        "t_max = 1000\nseeds = [1, 2, 3]\n\
         [grid]\n\"cop.message_bytes\" = [4, 8]\n\
         [eval]\nlaydowns = [\"train\", \"test1\"]\nepisodes = 10\n",
    );
    let runs = tmp.path().join("runs");
    // bytes 4: train 8, 9, 10 of 10 wins, test1 4, 5, 6; bytes 8: train 3, 0, test1 0, 10 (its
    // seed 3 has only an evaluation of a checkpoint short of the budget: missing).
    let put = |name: &str, text: String| {
        let d = runs.join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("eval.json"), text).unwrap();
    };
    for (seed, w_train, w_test) in [(1, 8, 4), (2, 9, 5), (3, 10, 6)] {
        put(
            &format!("message_bytes=4+seed={seed}"),
            eval_json(1000, &[("train", w_train, 10), ("test1", w_test, 10)]),
        );
    }
    put(
        "message_bytes=8+seed=1",
        eval_json(1000, &[("train", 3, 10), ("test1", 0, 10)]),
    );
    put(
        "message_bytes=8+seed=2",
        eval_json(1000, &[("train", 0, 10), ("test1", 10, 10)]),
    );
    // An evaluation of a checkpoint short of the budget does not count.
    put(
        "message_bytes=8+seed=3",
        eval_json(500, &[("train", 10, 10), ("test1", 10, 10)]),
    );

    let out = ok(&["sweep", &s(&f), "--collect"]);
    let dir = runs.join("results");
    let t = json(&dir.join("table.json"));
    assert_eq!(t["runs_total"], 6);
    assert_eq!(t["runs_evaluated"], 5);
    assert_eq!(t["missing"], serde_json::json!(["message_bytes=8+seed=3"]));
    let cells = t["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 4);
    let near = |v: &serde_json::Value, x: f64| {
        assert!((v.as_f64().unwrap() - x).abs() < 1e-9, "{v} vs {x}")
    };
    // bytes 4, train: 0.8, 0.9, 1.0 -> mean 0.9, sample std 0.1, pooled 27/30, Wilson
    // [0.743789, 0.965400] (z = 1.96: p = 0.9, n = 30).
    let c = &cells[0];
    assert_eq!(c["group"], serde_json::json!({"cop.message_bytes": 4}));
    assert_eq!(c["laydown"], "train");
    near(&c["mean"], 0.9);
    near(&c["std"], 0.1);
    assert_eq!(
        (c["pooled_wins"].as_u64(), c["pooled_episodes"].as_u64()),
        (Some(27), Some(30))
    );
    near(&c["pooled_win_rate"], 0.9);
    assert!(
        (c["ci_lo"].as_f64().unwrap() - 0.743789).abs() < 1e-6,
        "{c}"
    );
    assert!(
        (c["ci_hi"].as_f64().unwrap() - 0.965400).abs() < 1e-6,
        "{c}"
    );
    let per_seed: Vec<f64> = c["seeds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["win_rate"].as_f64().unwrap())
        .collect();
    assert_eq!(per_seed, [0.8, 0.9, 1.0]);
    // bytes 4, test1: 0.4, 0.5, 0.6 -> 0.5, 0.1, 15/30 -> [0.331541, 0.668459].
    let c = &cells[1];
    near(&c["mean"], 0.5);
    near(&c["std"], 0.1);
    assert!(
        (c["ci_lo"].as_f64().unwrap() - 0.331541).abs() < 1e-6,
        "{c}"
    );
    assert!(
        (c["ci_hi"].as_f64().unwrap() - 0.668459).abs() < 1e-6,
        "{c}"
    );
    // bytes 8, train: 0.3 and 0.0 -> 0.15, std sqrt(0.045) = 0.212132, 3/20 pooled.
    let c = &cells[2];
    assert_eq!(c["group"], serde_json::json!({"cop.message_bytes": 8}));
    assert_eq!(c["seeds"].as_array().unwrap().len(), 2);
    near(&c["mean"], 0.15);
    near(&c["std"], 0.045f64.sqrt());
    near(&c["pooled_win_rate"], 0.15);
    // bytes 8, test1: 0 and 1 -> 0.5, std 0.707107; pooled 10/20: [0.299298, 0.700702].
    let c = &cells[3];
    near(&c["mean"], 0.5);
    near(&c["std"], 0.5f64.sqrt());
    assert!(
        (c["ci_lo"].as_f64().unwrap() - 0.299298).abs() < 1e-6,
        "{c}"
    );
    assert!(
        (c["ci_hi"].as_f64().unwrap() - 0.700702).abs() < 1e-6,
        "{c}"
    );

    // The CSV: the same numbers, long form, per-seed pairs.
    let csv = std::fs::read_to_string(dir.join("table.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "cop.message_bytes,laydown,messages,n_seeds,mean,std,pooled_episodes,pooled_wins,pooled_win_rate,ci_lo,ci_hi,per_seed"
    );
    assert_eq!(lines.len(), 5);
    assert!(lines[1].starts_with("4,train,true,3,0.9"), "{}", lines[1]);
    assert!(lines[1].ends_with(",1:0.8;2:0.9;3:1"), "{}", lines[1]);
    assert!(lines[3].starts_with("8,train,true,2,0.15"), "{}", lines[3]);
    // The markdown: percent, mean ± std [pooled CI], the missing run named.
    let md = std::fs::read_to_string(dir.join("table.md")).unwrap();
    assert_eq!(md, out.split("\nwrote ").next().unwrap());
    assert!(
        md.contains("| message_bytes | seeds | train | test1 |"),
        "{md}"
    );
    assert!(
        md.contains("| 4 | 3 | 90.0 ± 10.0 [74.4, 96.5] | 50.0 ± 10.0 [33.2, 66.8] |"),
        "{md}"
    );
    assert!(md.contains("| 8 | 2 | 15.0 ± 21.2 ["), "{md}");
    assert!(
        md.contains("| message_bytes=4+seed=2 | 2 | 90.0 | 50.0 |"),
        "{md}"
    );
    assert!(
        md.contains("Not evaluated yet (1 of 6): message_bytes=8+seed=3"),
        "{md}"
    );
    // Plots: win rate vs message bytes, one per laydown.
    for p in ["win_rate_train.png", "win_rate_test1.png", "win_rate.png"] {
        assert!(dir.join(p).exists(), "no {p}");
    }
}

#[test]
fn slurm_dry_run_prints_the_batch_script_and_submits_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let f = write_sweep(
        tmp.path(),
        "t_max = 1500\nseeds = [1, 2]\n\
         [slurm]\npartition = \"cpu\"\ntime = \"02:00:00\"\nmem = \"2G\"\n\
         sbatch = [\"--account=lab\"]\nsetup = [\"module load rust\"]\n",
    );
    let out = ok(&[
        "sweep",
        &s(&f),
        "--slurm",
        "--dry-run",
        "--jobs",
        "1",
        "--time",
        "00:30:00",
        "--cpus",
        "2",
        "--sbatch=--qos=short",
    ]);
    let runs = std::path::absolute(tmp.path().join("runs")).unwrap();
    let exe = env!("CARGO_BIN_EXE_cop-train");
    assert!(out.starts_with("#!/bin/bash\n"), "{out}");
    for line in [
        "#   0: seed=1".to_string(),
        "#   1: seed=2".to_string(),
        "#SBATCH --job-name=cop-sweep-sweep".to_string(),
        "#SBATCH --array=0-1%1".to_string(),
        format!("#SBATCH --output={}/slurm/%A_%a.out", runs.display()),
        "#SBATCH --cpus-per-task=2".to_string(),
        "#SBATCH --partition=cpu".to_string(),
        "#SBATCH --time=00:30:00".to_string(),
        "#SBATCH --mem=2G".to_string(),
        "#SBATCH --account=lab".to_string(),
        "#SBATCH --qos=short".to_string(),
        "export COP_SWEEP_DIGEST=".to_string(),
        "module load rust".to_string(),
        format!(
            "exec {exe} sweep {} --out {} --run-index \"$SLURM_ARRAY_TASK_ID\" --quiet",
            std::path::absolute(&f).unwrap().display(),
            runs.display()
        ),
    ] {
        assert!(
            out.lines().any(|l| l.starts_with(&line)),
            "no line {line:?} in\n{out}"
        );
    }
    // Every #SBATCH line comes before the first command.
    let first_cmd = out.lines().position(|l| l.starts_with("set -euo")).unwrap();
    assert!(out
        .lines()
        .skip(first_cmd)
        .all(|l| !l.starts_with("#SBATCH")));
    assert!(!runs.exists(), "--dry-run wrote {}", runs.display());

    // A task of an edited sweep file refuses to run; an index out of range is a usage error.
    let o = std::process::Command::new(exe)
        .args(["sweep", &s(&f), "--run-index", "0"])
        .env("COP_SWEEP_DIGEST", "0000000000000000")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("changed since the Slurm array was submitted"),
        "{}",
        text(&o)
    );
    let o = cop_train(&["sweep", &s(&f), "--run-index", "2"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--run-index 2: the sweep has 2 runs (0..=1)"),
        "{}",
        text(&o)
    );
    assert!(!runs.exists());
}

#[test]
fn bad_sweep_files_are_one_clear_error_line() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        (
            "[grid]\n\"cop.mesage_bytes\" = [4, 8]\n",
            "[grid]: unknown config key `cop.mesage_bytes` (known keys of [cop]: ",
        ),
        (
            "[grid]\n\"cop.message_bytes\" = [\"four\"]\n",
            "[grid]: `cop.message_bytes` takes an integer, not a string (\"four\")",
        ),
        (
            "[grid]\n\"learner.lr\" = []\n",
            "[grid] learner.lr = []: no values",
        ),
        ("budget = 3\n", "unknown field `budget`"),
        (
            "[grid]\n\"world.sight\" = [5.0]\n[[points]]\n\"world.sight\" = 5\n",
            "two runs have the same name sight=5",
        ),
    ];
    for (body, want) in cases {
        let f = write_sweep(tmp.path(), body);
        let o = cop_train(&["sweep", &s(&f), "--dry-run"]);
        assert_eq!(o.status.code(), Some(1), "{body}: {}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.starts_with("cop-train: error: sweep file "),
            "{body}: {err}"
        );
        assert!(err.contains(want), "{body}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // No base, and a base that is not there.
    let f = tmp.path().join("nobase.toml");
    std::fs::write(&f, "[set]\nmap = \"toy\"\n").unwrap();
    let o = cop_train(&["sweep", &s(&f), "--dry-run"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no `base`: the TrainConfig TOML file"));
    std::fs::write(&f, "base = \"nowhere.toml\"\n").unwrap();
    let o = cop_train(&["sweep", &s(&f), "--dry-run"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("nowhere.toml: No such file"),
        "{}",
        text(&o)
    );
    // A sweep file that is not there.
    let o = cop_train(&["sweep", "/nonexistent/sweep.toml", "--dry-run"]);
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(
        String::from_utf8_lossy(&o.stderr),
        "cop-train: error: /nonexistent/sweep.toml: No such file or directory (os error 2)\n"
    );
}

/// `cop-train diagnose-s0 --json` of a run: per laydown, its COP MSE.
fn diagnose_mse(run: &Path, no_messages: bool) -> Vec<f64> {
    let mut args = vec![
        "diagnose-s0".to_string(),
        "--run".into(),
        s(run),
        "--laydowns".into(),
        "train,test3".into(),
        "--episodes".into(),
        "4".into(),
        "--envs".into(),
        "2".into(),
        "--json".into(),
    ];
    if no_messages {
        args.push("--no-messages".into());
    }
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let v: serde_json::Value = serde_json::from_str(&ok(&a)).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| r["cop_mse"].as_f64().unwrap())
        .collect()
}

#[test]
fn a_cop_world_run_is_evaluated_with_and_without_messages_and_exported() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(
        tmp.path().join("base.toml"),
        "n_envs = 2\n[learner]\nbatch_size = 2\nbuffer_size = 20\n\
         [schedule]\ntest_interval = 200\ntest_episodes = 2\ncheckpoint_interval = 200\ntrack_laydowns = []\n",
    )
    .unwrap();
    let body = "base = \"base.toml\"\nout = \"runs\"\nt_max = 300\n\
                [set]\nmap = \"1o_10b_vs_1r\"\nmethod = \"cop\"\n\
                [grid]\n\"cop.message_bytes\" = [4]\n\
                [eval]\nlaydowns = [\"train\", \"test3\"]\nepisodes = 4\nenvs = 2\nno_messages = true\n\
                [export]\nint8 = true\ncalib_episodes = 2\nparity_episodes = 2\n";
    let f = tmp.path().join("cop.toml");
    std::fs::write(&f, body).unwrap();
    let o = cop_train(&["sweep", &s(&f), "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    let run = tmp.path().join("runs/message_bytes=4");
    let model = run.join("model.cop");
    let bytes = std::fs::read(&model).unwrap();
    runtime::model::Model::new_checked(&bytes).expect("the exported model parses");
    let x = json(&run.join("export.json"));
    assert_eq!(x["settings"]["parity_episodes"], 2);
    assert_eq!(x["report"]["bytes"].as_u64(), Some(bytes.len() as u64));
    // Four rows: each laydown with and without messages; the COP MSEs are diagnose-s0's on the
    // same episodes, with and without messages.
    let e = json(&run.join("eval.json"));
    let rows = e["rows"].as_array().unwrap();
    let got: Vec<(String, bool)> = rows
        .iter()
        .map(|r| {
            (
                r["laydown"].as_str().unwrap().to_string(),
                r["messages"].as_bool().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        got,
        [
            ("train".into(), true),
            ("test3".into(), true),
            ("train".into(), false),
            ("test3".into(), false)
        ]
    );
    let mse: Vec<f64> = rows.iter().map(|r| r["metric"].as_f64().unwrap()).collect();
    let (with, without) = (diagnose_mse(&run, false), diagnose_mse(&run, true));
    // Without the torch feature all of these run the fused networks (equal); with it, eval and
    // diagnose-s0 run the tch networks and the sweep's no-message rows the fused ones, which
    // agree to float rounding (measured 1e-9 here).
    let tol = if cfg!(feature = "torch") { 1e-6 } else { 1e-12 };
    for i in 0..2 {
        assert!((mse[i] - with[i]).abs() < tol, "{mse:?} vs {with:?}");
        assert!(
            (mse[2 + i] - without[i]).abs() < tol,
            "{mse:?} vs {without:?}"
        );
        assert_ne!(mse[i], mse[2 + i], "no-message rows equal the message rows");
    }
    let md = std::fs::read_to_string(tmp.path().join("runs/results/table.md")).unwrap();
    assert!(
        md.contains(
            "| message_bytes | seeds | train | test3 | train (no messages) | test3 (no messages) |"
        ),
        "{md}"
    );
    // Other export settings: only the export is redone.
    let t0 = std::fs::metadata(run.join("eval.json"))
        .unwrap()
        .modified()
        .unwrap();
    std::fs::write(
        &f,
        body.replace("parity_episodes = 2", "parity_episodes = 3"),
    )
    .unwrap();
    assert_eq!(states(&f), ["finished"]);
    let o = cop_train(&["sweep", &s(&f), "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("] exported message_bytes=4"),
        "{}",
        text(&o)
    );
    assert_eq!(
        json(&run.join("export.json"))["settings"]["parity_episodes"],
        3
    );
    assert_eq!(
        std::fs::metadata(run.join("eval.json"))
            .unwrap()
            .modified()
            .unwrap(),
        t0
    );
    assert_eq!(states(&f), ["evaluated"]);
    // COP needs the default sight.
    std::fs::write(
        &f,
        body.replace("[grid]\n", "[grid]\n\"world.sight\" = [5.0]\n"),
    )
    .unwrap();
    let o = cop_train(&["sweep", &s(&f), "--dry-run"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr)
            .contains("world.sight = 5: the COP method needs the default sight 9"),
        "{}",
        text(&o)
    );
}

#[test]
fn world_sight_reaches_the_worlds_a_run_trains_and_evaluates_in() {
    use trainer::config::WorldSettings;
    // The same episode seen with sight 9 and 30: the far units enter the observation.
    let obs = |sight: f32| {
        let make =
            trainer::sim::factory_with("1o_10b_vs_1r", "train", &WorldSettings { sight }).unwrap();
        let mut env = make(0).unwrap();
        env.reset(5).unwrap();
        let d = env.dims();
        let mut o = vec![0.0f32; d.obs_dim];
        let mut seen = 0;
        for a in 0..d.n_agents {
            env.obs_into(a, &mut o);
            seen += o.iter().filter(|x| **x != 0.0).count();
        }
        (d.obs_dim, seen)
    };
    let (d9, seen9) = obs(9.0);
    let (d30, seen30) = obs(30.0);
    assert_eq!(d9, d30, "sight does not change the observation's size");
    assert!(
        seen30 > seen9,
        "sight 30 sees no more than sight 9: {seen30} vs {seen9}"
    );
    // A run's [world] sight is the world it trains in (run.json logs it).
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("c.toml");
    std::fs::write(
        &cfg,
        "n_envs = 2\n[learner]\nbatch_size = 2\nbuffer_size = 20\n\
         [schedule]\ntest_interval = 100\ntest_episodes = 1\ncheckpoint_interval = 0\n\
         track_laydowns = [\"test3\"]\ntrack_episodes = 1\n[world]\nsight = 15.0\n",
    )
    .unwrap();
    let out = tmp.path().join("run");
    ok(&[
        "train",
        "--map",
        "1o_10b_vs_1r",
        "--method",
        "qmix",
        "--steps",
        "100",
        "--quiet",
        "--config",
        &s(&cfg),
        "--out",
        &s(&out),
    ]);
    assert_eq!(json(&out.join("run.json"))["world"]["sight"], 15.0);
}
