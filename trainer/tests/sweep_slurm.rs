//! `cop-train sweep --slurm` on a real Slurm cluster: submits a two-run toy sweep with sbatch,
//! waits for the array, collects the table and checks it.
//!
//! Runs where `sbatch` and `sinfo` are on PATH, the cluster answers, and this host is one of
//! its nodes (so that a temporary directory is seen by the jobs): the single-node cluster of
//! `scripts/slurm-local.sh`. `COP_SLURM_TEST=1` runs it on any cluster (failing if there is
//! none; `COP_SLURM_TEST_DIR` then names a directory on the shared file system), and
//! `COP_SLURM_TEST=0` skips it. When it is skipped it says why on stderr.

#[path = "sweep_common/mod.rs"]
mod common;

use common::{cop_train, json, ok, text, write_sweep};
use std::io::Write;
use std::process::Command;
use std::time::{Duration, Instant};

/// Why the test cannot run here, if it cannot.
fn skip_reason() -> Option<String> {
    let force = std::env::var("COP_SLURM_TEST").ok();
    if force.as_deref() == Some("0") {
        return Some("COP_SLURM_TEST=0".into());
    }
    let forced = force.as_deref() == Some("1");
    let answer = |cmd: &str, args: &[&str]| -> Result<String, String> {
        let o = Command::new(cmd)
            .args(args)
            .output()
            .map_err(|e| format!("{cmd} not runnable ({e}): no Slurm client on PATH"))?;
        if !o.status.success() {
            return Err(format!(
                "{cmd} {args:?} failed: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            ));
        }
        Ok(String::from_utf8_lossy(&o.stdout).into_owned())
    };
    let check = || -> Result<(), String> {
        answer("sbatch", &["--version"])?;
        let nodes = answer("sinfo", &["-h", "-o", "%n %t"])?;
        if nodes.trim().is_empty() {
            return Err("sinfo lists no nodes".into());
        }
        if !forced {
            let host = answer("hostname", &["-s"]).unwrap_or_default();
            let host = host.trim();
            if !nodes
                .lines()
                .any(|l| l.split_whitespace().next() == Some(host))
            {
                return Err(format!(
                    "this host ({host}) is not a node of the cluster (sinfo: {}); set COP_SLURM_TEST=1 and COP_SLURM_TEST_DIR=<shared dir> to run it there",
                    nodes.trim().replace('\n', "; ")
                ));
            }
        }
        Ok(())
    };
    match check() {
        Ok(()) => None,
        Err(e) if forced => panic!("COP_SLURM_TEST=1 but no usable cluster: {e}"),
        Err(e) => Some(e),
    }
}

fn say(msg: &str) {
    // Straight to stderr, past the test harness's capture, so a skip is always visible.
    let _ = writeln!(std::io::stderr(), "sweep_slurm: {msg}");
}

#[test]
fn slurm_array_trains_evaluates_and_collects_a_two_run_sweep() {
    if let Some(why) = skip_reason() {
        say(&format!(
            "SKIPPED (no Slurm cluster to submit to): {why}; scripts/slurm-local.sh starts one"
        ));
        return;
    }
    let tmp = match std::env::var("COP_SLURM_TEST_DIR") {
        Ok(d) => tempfile::tempdir_in(d).unwrap(),
        Err(_) => tempfile::tempdir().unwrap(),
    };
    let f = write_sweep(
        tmp.path(),
        "name = \"slurm_test\"\nt_max = 1500\n\
         [grid]\n\"learner.lr\" = [0.0005, 0.001]\n\
         [eval]\nlaydowns = [\"train\", \"test1\"]\nepisodes = 10\n\
         [slurm]\ntime = \"00:10:00\"\n",
    );
    let fs = f.display().to_string();
    let out = ok(&["sweep", &fs, "--slurm", "--jobs", "2"]);
    say(out.trim());
    let id = out
        .strip_prefix("submitted Slurm job ")
        .and_then(|r| r.split(':').next())
        .unwrap_or_else(|| panic!("no job id in {out}"))
        .to_string();
    let runs = tmp.path().join("runs");
    assert!(runs.join("slurm/sweep.sbatch").exists());
    // Wait for the array to leave the queue.
    let t0 = Instant::now();
    loop {
        let q = Command::new("squeue")
            .args(["-h", "-j", &id, "-o", "%i %T"])
            .output()
            .unwrap();
        let q = String::from_utf8_lossy(&q.stdout).trim().to_string();
        if q.is_empty() {
            break;
        }
        if t0.elapsed() > Duration::from_secs(300) {
            let _ = Command::new("scancel").arg(&id).status();
            panic!("job {id} still queued after 300 s: {q}");
        }
        std::thread::sleep(Duration::from_secs(1));
    }
    say(&format!(
        "job {id} done in {:.0} s",
        t0.elapsed().as_secs_f64()
    ));
    let logs: Vec<String> = std::fs::read_dir(runs.join("slurm"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "out"))
        .map(|p| format!("{}:\n{}", p.display(), std::fs::read_to_string(&p).unwrap()))
        .collect();
    assert_eq!(logs.len(), 2, "one log per array task: {logs:?}");
    for name in ["lr=0.0005", "lr=0.001"] {
        assert!(
            runs.join(name).join("eval.json").exists(),
            "{name} not evaluated; task logs:\n{}",
            logs.join("\n")
        );
    }
    let o = cop_train(&["sweep", &fs, "--collect"]);
    assert!(o.status.success(), "{}", text(&o));
    let results = runs.join("results");
    for file in [
        "table.md",
        "table.csv",
        "table.json",
        "win_rate_train.png",
        "win_rate_test1.png",
    ] {
        assert!(results.join(file).exists(), "no {file}");
    }
    let t = json(&results.join("table.json"));
    assert_eq!(t["runs_evaluated"], 2, "{t}");
    let cells = t["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 4, "two groups x two laydowns: {t}");
    let groups: Vec<&serde_json::Value> = cells.iter().map(|c| &c["group"]).collect();
    assert_eq!(groups[0], &serde_json::json!({"learner.lr": 0.0005}));
    assert_eq!(groups[2], &serde_json::json!({"learner.lr": 0.001}));
    for c in cells {
        for k in ["mean", "pooled_win_rate", "ci_lo", "ci_hi"] {
            let v = c[k].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{k} = {v} in {c}");
        }
        assert_eq!(c["pooled_episodes"], 10);
        assert_eq!(c["seeds"].as_array().unwrap().len(), 1);
    }
    let md = std::fs::read_to_string(results.join("table.md")).unwrap();
    say(&format!("collected table:\n{md}"));
}
