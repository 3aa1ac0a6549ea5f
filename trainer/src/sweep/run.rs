//! One run of a sweep: its state, its training (a `cop-train train` child process, resumed from
//! the trainer's checkpoint where there is one), the evaluation of its final checkpoint and its
//! int8 export.
//!
//! Files in the run directory besides the trainer's own (`config.toml`, `metrics.csv`,
//! `checkpoint/`, ...): [`SWEEP_CONFIG`] (the run's full config as the sweep made it),
//! [`TRAIN_LOG`] (the trainer's output, appended per start), [`EVAL_FILE`] (the evaluation,
//! written atomically), [`MODEL_FILE`] and [`EXPORT_FILE`] (the int8 model and its report),
//! [`LOCK_FILE`] (the pid of the training process while it runs).

use super::spec::{config_table, get_key, RoundingSpec, RunPlan, Sweep};
use super::{io_err, SweepError};
use crate::config::{DeviceChoice, TrainConfig};
use crate::env::EnvDims;
use crate::runner::{Actor, StepData};
use crate::train::{find_checkpoint, EnvFactory};
use firmware_sim::outcome::Outcome;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use toml::{Table, Value};

/// The run's full config as the sweep made it (the trainer's `config.toml` is its copy).
pub const SWEEP_CONFIG: &str = "sweep-config.toml";
/// The trainer's stdout and stderr, appended at every start.
pub const TRAIN_LOG: &str = "train.log";
/// The evaluation of the final checkpoint ([`EvalFile`]).
pub const EVAL_FILE: &str = "eval.json";
/// The int8 model of a COP run (`[export] int8 = true`).
pub const MODEL_FILE: &str = "model.cop";
/// The export's settings and report.
pub const EXPORT_FILE: &str = "export.json";
/// The pid of the `cop-train train` process while it trains the run.
pub const LOCK_FILE: &str = "sweep.lock";

/// Where a run stands.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RunState {
    /// Nothing trained yet.
    New,
    /// Started and not finished: `t_env` of its last checkpoint (`None`: no checkpoint yet, it
    /// starts over).
    Partial {
        /// Env steps of the last checkpoint.
        t_env: Option<u64>,
    },
    /// Trained to its budget; the evaluation (or the export) is still to do.
    Finished,
    /// Trained, evaluated with the sweep's `[eval]` settings and exported if asked.
    Evaluated,
    /// Its directory holds a run of another config (the sweep file changed): these keys differ
    /// (`t_max` may grow: that resumes).
    Changed {
        /// The dotted keys whose values differ.
        keys: Vec<String>,
    },
}

impl RunState {
    /// `new`, `partial`, `finished`, `evaluated` or `changed` with details.
    pub fn label(&self) -> String {
        match self {
            RunState::New => "new".into(),
            RunState::Partial { t_env: Some(t) } => format!("partial ({t} env steps)"),
            RunState::Partial { t_env: None } => "partial (no checkpoint)".into(),
            RunState::Finished => "finished".into(),
            RunState::Evaluated => "evaluated".into(),
            RunState::Changed { keys } => format!("changed ({})", keys.join(", ")),
        }
    }
}

/// The evaluation settings an [`EvalFile`] was made with (a file with other settings is
/// redone).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSettings {
    /// Laydowns.
    pub laydowns: Vec<String>,
    /// Episodes per laydown.
    pub episodes: usize,
    /// Evaluation seed.
    pub seed: u64,
    /// Also without messages (COP runs).
    pub no_messages: bool,
    /// Env steps of the evaluated checkpoint.
    pub t_env: u64,
}

/// One laydown's result in an [`EvalFile`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    /// Laydown name or file.
    pub laydown: String,
    /// Messages delivered (false: every inbox emptied, `[eval] no_messages`).
    pub messages: bool,
    /// How the episodes ended (`episodes`, `wins`, `win_rate`, its Wilson interval, ...).
    #[serde(flatten)]
    pub outcome: Outcome,
    /// The method's metric (COP MSE), if it has one.
    pub metric: Option<f64>,
}

/// `RUN/eval.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalFile {
    /// How it was made.
    pub settings: EvalSettings,
    /// One row per laydown (and per laydown without messages).
    pub rows: Vec<EvalRow>,
}

/// The export settings an `export.json` was made with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExportSettings {
    /// Calibration episodes.
    pub calib_episodes: usize,
    /// Parity episodes.
    pub parity_episodes: usize,
    /// Seed.
    pub seed: u64,
    /// Rounding.
    pub rounding: RoundingSpec,
    /// Env steps of the exported checkpoint.
    pub t_env: u64,
}

/// What one step of [`process`] is doing (for progress bars).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Training: env steps so far (from `metrics.csv`) of the budget.
    Train {
        /// Env steps of the last metrics row.
        t_env: u64,
        /// The budget.
        t_max: u64,
    },
    /// Evaluating.
    Eval,
    /// Exporting.
    Export,
}

/// What [`process`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct Processed {
    /// How it was trained now (`None`: it was trained already).
    pub trained: Option<TrainStart>,
    /// Evaluated now (false: its evaluation was current).
    pub evaluated: bool,
    /// Exported now.
    pub exported: bool,
    /// The evaluation.
    pub eval: EvalFile,
}

/// How a run's training started in [`process`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrainStart {
    /// From scratch.
    Fresh,
    /// Resumed from a checkpoint at this many env steps.
    Resumed(u64),
}

/// Env steps of the run's checkpoint.
pub fn checkpoint_t_env(dir: &Path) -> Option<u64> {
    let ck = find_checkpoint(dir)?;
    let s = std::fs::read_to_string(ck.join("state.json")).ok()?;
    let v: serde_json::Value = serde_json::from_str(&s).ok()?;
    v["t_env"].as_u64()
}

/// Env steps of the last row of the run's `metrics.csv` (0 if none).
pub fn metrics_t_env(dir: &Path) -> u64 {
    let Ok(text) = std::fs::read_to_string(dir.join("metrics.csv")) else {
        return 0;
    };
    text.lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.parse::<f64>().ok())
        .last()
        .map_or(0, |t| t as u64)
}

/// The run's evaluation file, if it parses.
pub fn read_eval(dir: &Path) -> Option<EvalFile> {
    let b = std::fs::read(dir.join(EVAL_FILE)).ok()?;
    serde_json::from_slice(&b).ok()
}

/// The settings of the run's export file, if it parses.
fn read_export_settings(dir: &Path) -> Option<ExportSettings> {
    let b = std::fs::read(dir.join(EXPORT_FILE)).ok()?;
    let v: serde_json::Value = serde_json::from_slice(&b).ok()?;
    serde_json::from_value(v.get("settings")?.clone()).ok()
}

fn eval_settings(sweep: &Sweep, t_env: u64) -> EvalSettings {
    EvalSettings {
        laydowns: sweep.eval.laydowns.clone(),
        episodes: sweep.eval.episodes,
        seed: sweep.eval.seed,
        no_messages: sweep.eval.no_messages,
        t_env,
    }
}

fn export_settings(sweep: &Sweep, t_env: u64) -> ExportSettings {
    let e = &sweep.export;
    ExportSettings {
        calib_episodes: e.calib_episodes,
        parity_episodes: e.parity_episodes,
        seed: e.seed,
        rounding: e.rounding,
        t_env,
    }
}

/// Whether `run` gets an int8 export (asked for, a COP run on a world map).
pub fn wants_export(sweep: &Sweep, run: &RunPlan) -> bool {
    sweep.export.int8
        && run.config.method == "cop"
        && firmware_sim::world::MapId::from_name(&run.config.map).is_some()
}

/// Dotted keys whose values differ between two configs, `t_max` left out.
fn changed_keys(a: &TrainConfig, b: &TrainConfig) -> Vec<String> {
    fn walk(prefix: &str, a: &Table, b: &Table, out: &mut Vec<String>) {
        let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
        keys.sort();
        keys.dedup();
        for k in keys {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match (a.get(k), b.get(k)) {
                (Some(Value::Table(x)), Some(Value::Table(y))) => walk(&key, x, y, out),
                (x, y) if x != y => out.push(key),
                _ => {}
            }
        }
    }
    let (mut ta, mut tb) = (config_table(a), config_table(b));
    ta.remove("t_max");
    tb.remove("t_max");
    let mut out = Vec::new();
    walk("", &ta, &tb, &mut out);
    out
}

/// The config stored in the run directory (the sweep's copy, else the trainer's), if any.
fn stored_config(dir: &Path) -> Option<Result<TrainConfig, String>> {
    let p = [SWEEP_CONFIG, "config.toml"]
        .iter()
        .map(|f| dir.join(f))
        .find(|p| p.exists())?;
    Some(
        std::fs::read_to_string(&p)
            .map_err(|e| e.to_string())
            .and_then(|t| toml::from_str(&t).map_err(|e| e.to_string())),
    )
}

/// Where `run` stands.
pub fn state(sweep: &Sweep, run: &RunPlan) -> RunState {
    let dir = &run.dir;
    let stored = stored_config(dir);
    match &stored {
        Some(Ok(c)) => {
            let keys = changed_keys(c, &run.config);
            if !keys.is_empty() {
                return RunState::Changed { keys };
            }
        }
        Some(Err(e)) => {
            return RunState::Changed {
                keys: vec![format!("its stored config does not parse: {e}")],
            }
        }
        None => {}
    }
    let Some(t) = checkpoint_t_env(dir) else {
        return if stored.is_some() {
            RunState::Partial { t_env: None }
        } else {
            RunState::New
        };
    };
    if t < run.config.t_max {
        return RunState::Partial { t_env: Some(t) };
    }
    let eval_ok = read_eval(dir).is_some_and(|e| e.settings == eval_settings(sweep, t));
    let export_ok = !wants_export(sweep, run)
        || (dir.join(MODEL_FILE).exists()
            && read_export_settings(dir) == Some(export_settings(sweep, t)));
    if eval_ok && export_ok {
        RunState::Evaluated
    } else {
        RunState::Finished
    }
}

/// A running trainer's pid from the run's lock file, if that process still exists (Linux:
/// `/proc`; elsewhere the lock is not checked).
fn live_lock(dir: &Path) -> Option<u32> {
    let pid: u32 = std::fs::read_to_string(dir.join(LOCK_FILE))
        .ok()?
        .trim()
        .parse()
        .ok()?;
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let text = String::from_utf8_lossy(&cmdline);
    (text.contains("cop-train") || text.contains("train")).then_some(pid)
}

/// The last `n` non-empty lines of a file.
fn tail(path: &Path, n: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines[lines.len().saturating_sub(n)..].join(" | ")
}

/// Trains `run` to its budget (from scratch, or resumed from its checkpoint) with the
/// `cop-train` binary `exe`, its output appended to `RUN/train.log`; `on` hears the env steps
/// every half second.
fn train_run(
    run: &RunPlan,
    exe: &Path,
    start: TrainStart,
    on: &(dyn Fn(Phase) + Sync),
) -> Result<(), SweepError> {
    let dir = &run.dir;
    let fail = |message: String| SweepError::Run {
        name: run.name.clone(),
        message,
    };
    if let Some(pid) = live_lock(dir) {
        return Err(fail(format!(
            "process {pid} is training it (see {}): stop it or wait for it",
            dir.join(LOCK_FILE).display()
        )));
    }
    let log_path = dir.join(TRAIN_LOG);
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(io_err(&log_path))?;
    let t_max = run.config.t_max.to_string();
    let dir_s = dir.display().to_string();
    let mut cmd = Command::new(exe);
    match start {
        TrainStart::Resumed(t) => {
            use std::io::Write;
            writeln!(
                log,
                "== cop-train sweep: resuming {} at {t} env steps",
                run.name
            )
            .map_err(io_err(&log_path))?;
            cmd.args(["train", "--resume", &dir_s, "--steps", &t_max, "--quiet"]);
        }
        TrainStart::Fresh => {
            use std::io::Write;
            writeln!(log, "== cop-train sweep: starting {}", run.name)
                .map_err(io_err(&log_path))?;
            let cfg = dir.join(SWEEP_CONFIG).display().to_string();
            cmd.args([
                "train",
                "--config",
                &cfg,
                "--map",
                &run.config.map,
                "--method",
                &run.config.method,
                "--out",
                &dir_s,
                "--steps",
                &t_max,
                "--quiet",
            ]);
        }
    }
    let err_log = log.try_clone().map_err(io_err(&log_path))?;
    cmd.stdin(Stdio::null())
        .stdout(Stdio::from(log))
        .stderr(Stdio::from(err_log));
    let mut child = cmd
        .spawn()
        .map_err(|e| fail(format!("starting {}: {e}", exe.display())))?;
    let lock = dir.join(LOCK_FILE);
    std::fs::write(&lock, child.id().to_string()).map_err(io_err(&lock))?;
    let status = loop {
        match child.try_wait() {
            Ok(Some(st)) => break st,
            Ok(None) => {
                on(Phase::Train {
                    t_env: metrics_t_env(dir),
                    t_max: run.config.t_max,
                });
                std::thread::sleep(Duration::from_millis(500));
            }
            Err(e) => {
                let _ = child.kill();
                let _ = std::fs::remove_file(&lock);
                return Err(fail(format!("waiting for the trainer: {e}")));
            }
        }
    };
    let _ = std::fs::remove_file(&lock);
    if !status.success() {
        return Err(fail(format!(
            "cop-train train failed ({status}); the end of {}: {}",
            log_path.display(),
            tail(&log_path, 2)
        )));
    }
    match checkpoint_t_env(dir) {
        Some(t) if t >= run.config.t_max => Ok(()),
        other => Err(fail(format!(
            "the trainer exited without a final checkpoint ({other:?} env steps of {})",
            run.config.t_max
        ))),
    }
}

/// Empties every inbox of the next step after each step of a fused COP actor (the
/// evaluation's `no_messages`).
struct Silent<'a>(crate::fused::FusedActor<'a>);

impl Actor for Silent<'_> {
    fn begin(&mut self, k: usize, ego_s0: &[f32]) {
        self.0.begin(k, ego_s0);
        self.0.silence();
    }

    fn step(&mut self, x: &StepData<'_>, q: &mut Vec<f32>) -> Option<(f64, f64)> {
        let m = self.0.step(x, q);
        self.0.silence();
        m
    }
}

/// The evaluation of the run in `dir` with the sweep's `[eval]` settings (the trainer's
/// [`crate::eval::evaluate`]: greedy, the fixed seed set; and with every inbox empty for COP
/// runs if asked, the same episodes with the fused networks).
fn evaluate_run(sweep: &Sweep, dir: &Path, t_env: u64) -> Result<EvalFile, String> {
    let cfg = TrainConfig::load(&dir.join("config.toml")).map_err(|e| e.to_string())?;
    let e = &sweep.eval;
    let factories: Vec<(String, Box<EnvFactory<'static>>)> = e
        .laydowns
        .iter()
        .map(|l| {
            crate::sim::factory_for(&cfg, l)
                .map(|f| (l.clone(), f))
                .map_err(|err| format!("laydown {l}: {err}"))
        })
        .collect::<Result<_, _>>()?;
    let refs: Vec<(String, &EnvFactory<'static>)> = factories
        .iter()
        .map(|(n, f)| (n.clone(), f.as_ref()))
        .collect();
    let rows = crate::eval::evaluate(dir, &refs, e.episodes, e.envs, e.seed, DeviceChoice::Cpu)
        .map_err(|err| err.to_string())?;
    let mut out: Vec<EvalRow> = rows
        .into_iter()
        .map(|r| EvalRow {
            laydown: r.laydown,
            messages: true,
            outcome: r.outcome,
            metric: r.metric,
        })
        .collect();
    if e.no_messages && cfg.method == "cop" {
        use crate::fused::{FusedActor, FusedLearner, Nets};
        let (_, ck) = crate::eval::load_run_config(dir).map_err(|err| err.to_string())?;
        let params = ck.join("params.safetensors");
        for (name, make) in &refs {
            let envs = (0..e.envs)
                .map(make)
                .collect::<Result<Vec<_>, _>>()
                .map_err(|err| err.to_string())?;
            let mut runner = crate::runner::Runner::new(envs).map_err(|err| err.to_string())?;
            let dims: EnvDims = runner.dims();
            let nets = Nets::new(dims, &cfg).map_err(|err| err.to_string())?;
            let p = FusedLearner::load_online(&nets, &params).map_err(|err| err.to_string())?;
            let mut actor = Silent(FusedActor::new(&nets, &p));
            let seeds: Vec<u64> = (0..e.episodes as u64)
                .map(|i| crate::seeds::episode_seed(e.seed, name, 0, i))
                .collect();
            let r = crate::train::greedy_test(&mut runner, &mut actor, &seeds)
                .map_err(|err| err.to_string())?;
            out.push(EvalRow {
                laydown: name.clone(),
                messages: false,
                outcome: r.outcome,
                metric: r.metric,
            });
        }
    }
    Ok(EvalFile {
        settings: eval_settings(sweep, t_env),
        rows: out,
    })
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<(), SweepError> {
    let bytes = serde_json::to_vec_pretty(v).expect("serialises");
    runtime::host::write_atomic(path, &bytes).map_err(io_err(path))
}

/// Writes the run's [`SWEEP_CONFIG`] (the full config; its `t_max` follows the sweep).
pub fn write_config(run: &RunPlan) -> Result<(), SweepError> {
    std::fs::create_dir_all(&run.dir).map_err(io_err(&run.dir))?;
    let p = run.dir.join(SWEEP_CONFIG);
    runtime::host::write_atomic(&p, run.config.to_toml().as_bytes()).map_err(io_err(&p))
}

/// Brings `run` to [`RunState::Evaluated`]: trains it (or resumes it) to its budget with the
/// `cop-train` binary `exe`, evaluates its final checkpoint and exports it if asked. A run whose
/// directory holds another config is an error (nothing is touched).
pub fn process(
    sweep: &Sweep,
    run: &RunPlan,
    exe: &Path,
    on: &(dyn Fn(Phase) + Sync),
) -> Result<Processed, SweepError> {
    let fail = |message: String| SweepError::Run {
        name: run.name.clone(),
        message,
    };
    let st = state(sweep, run);
    if let RunState::Changed { keys } = &st {
        return Err(fail(format!(
            "{} holds a run of another config ({}): restore the sweep file, or move the directory away to train it anew",
            run.dir.display(),
            keys.join(", ")
        )));
    }
    write_config(run)?;
    let trained = match st {
        RunState::New | RunState::Partial { t_env: None } => Some(TrainStart::Fresh),
        RunState::Partial { t_env: Some(t) } => Some(TrainStart::Resumed(t)),
        _ => None,
    };
    if let Some(start) = trained {
        train_run(run, exe, start, on)?;
    }
    let t_env =
        checkpoint_t_env(&run.dir).ok_or_else(|| fail("no checkpoint after training".into()))?;
    let mut evaluated = false;
    let eval = match read_eval(&run.dir) {
        Some(e) if e.settings == eval_settings(sweep, t_env) => e,
        _ => {
            on(Phase::Eval);
            let e = evaluate_run(sweep, &run.dir, t_env)
                .map_err(|m| fail(format!("evaluation: {m}")))?;
            write_json(&run.dir.join(EVAL_FILE), &e)?;
            evaluated = true;
            e
        }
    };
    let mut exported = false;
    if wants_export(sweep, run) {
        let settings = export_settings(sweep, t_env);
        let model = run.dir.join(MODEL_FILE);
        if !(model.exists() && read_export_settings(&run.dir).as_ref() == Some(&settings)) {
            on(Phase::Export);
            let x = &sweep.export;
            let opts = crate::export::ExportOptions {
                calib_episodes: x.calib_episodes,
                parity_episodes: x.parity_episodes,
                seed: x.seed,
                attribute: false,
                rounding: match x.rounding {
                    RoundingSpec::Gptq => crate::export::Rounding::Gptq,
                    RoundingSpec::Nearest => crate::export::Rounding::Nearest,
                },
                ..crate::export::ExportOptions::default()
            };
            let report = crate::export::export_run(&run.dir, &model, &opts)
                .map_err(|e| fail(format!("export: {e}")))?;
            #[derive(Serialize)]
            struct ExportFile<'a> {
                settings: &'a ExportSettings,
                report: &'a crate::export::ExportReport,
            }
            write_json(
                &run.dir.join(EXPORT_FILE),
                &ExportFile {
                    settings: &settings,
                    report: &report,
                },
            )?;
            exported = true;
        }
    }
    Ok(Processed {
        trained,
        evaluated,
        exported,
        eval,
    })
}

/// The value of a dotted config key of a run's config (for the table and the plots).
pub fn config_value(cfg: &TrainConfig, key: &str) -> Option<Value> {
    get_key(&config_table(cfg), key).cloned()
}

/// Seconds since `t`, as minutes and seconds (`12m05s`).
pub fn elapsed(t: Instant) -> String {
    let s = t.elapsed().as_secs();
    format!("{}m{:02}s", s / 60, s % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn changed_keys_name_the_differing_keys_but_not_the_budget() {
        let a = TrainConfig::default();
        let mut b = a.clone();
        b.t_max = 5;
        assert!(changed_keys(&a, &b).is_empty());
        b.cop.message_bytes = 4;
        b.learner.lr = 1e-3;
        assert_eq!(changed_keys(&a, &b), ["cop.message_bytes", "learner.lr"]);
    }
}
