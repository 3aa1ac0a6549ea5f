//! The sweep's runs on this machine, `jobs` at a time: one `cop-train train` child process per
//! run, its evaluation and export in this process; evaluated runs are skipped, partial ones
//! resume. Progress: a bar of runs done and one bar per running job with its env steps (from
//! its `metrics.csv`); one log line per finished run (on stderr).

use super::run::{process, state, Phase, Processed, RunState, TrainStart};
use super::spec::{RunPlan, Sweep};
use super::SweepError;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::collections::VecDeque;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

/// Options of [`run_local`].
#[derive(Clone, Debug)]
pub struct LocalOptions<'a> {
    /// The `cop-train` binary the runs train with (`std::env::current_exe()` of `cop-train`).
    pub exe: &'a Path,
    /// Runs at once (at least 1).
    pub jobs: usize,
    /// Show progress bars (when stderr is a terminal).
    pub progress: bool,
}

/// What [`run_local`] did.
#[derive(Clone, Debug, Default)]
pub struct LocalReport {
    /// Runs already evaluated (skipped).
    pub skipped: usize,
    /// Runs brought to evaluated now.
    pub done: Vec<String>,
    /// Runs that failed, with the error.
    pub failed: Vec<(String, String)>,
}

/// One line about a processed run.
fn summary(run: &RunPlan, p: &Processed, t0: Instant) -> String {
    let what = match p.trained {
        Some(TrainStart::Fresh) => "trained",
        Some(TrainStart::Resumed(_)) => "resumed and trained",
        None if p.evaluated => "evaluated",
        None => "exported",
    };
    let rates: Vec<String> = p
        .eval
        .rows
        .iter()
        .map(|r| {
            format!(
                "{}{} {:.1}%",
                super::collect::laydown_title(&r.laydown, true),
                if r.messages { "" } else { " (no msgs)" },
                100.0 * r.outcome.win_rate
            )
        })
        .collect();
    let mut s = format!(
        "{} {} in {}: {}",
        what,
        run.name,
        super::run::elapsed(t0),
        rates.join(", ")
    );
    if p.exported {
        s += "; int8 model written";
    }
    s
}

/// Brings every run of `sweep` to evaluated, `opts.jobs` at a time. A failed run does not stop
/// the others; it is reported in [`LocalReport::failed`].
pub fn run_local(sweep: &Sweep, opts: &LocalOptions<'_>) -> Result<LocalReport, SweepError> {
    let states: Vec<RunState> = sweep.runs.iter().map(|r| state(sweep, r)).collect();
    let todo: VecDeque<&RunPlan> = sweep
        .runs
        .iter()
        .zip(&states)
        .filter(|(_, s)| **s != RunState::Evaluated)
        .map(|(r, _)| r)
        .collect();
    let mut report = LocalReport {
        skipped: sweep.runs.len() - todo.len(),
        ..Default::default()
    };
    let count = |f: fn(&RunState) -> bool| states.iter().filter(|s| f(s)).count();
    let mp = MultiProgress::with_draw_target(if opts.progress {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    });
    let log = |line: String| {
        if mp.is_hidden() {
            eprintln!("{line}");
        } else {
            let _ = mp.println(line);
        }
    };
    log(format!(
        "sweep {}: {} runs in {} ({} evaluated, {} finished, {} partial, {} new, {} changed); {} at a time",
        sweep.name,
        sweep.runs.len(),
        sweep.out.display(),
        count(|s| *s == RunState::Evaluated),
        count(|s| *s == RunState::Finished),
        count(|s| matches!(s, RunState::Partial { .. })),
        count(|s| *s == RunState::New),
        count(|s| matches!(s, RunState::Changed { .. })),
        opts.jobs
    ));
    if todo.is_empty() {
        return Ok(report);
    }
    let total = mp.add(ProgressBar::new(sweep.runs.len() as u64));
    total.set_style(
        ProgressStyle::with_template("runs [{bar:30}] {pos}/{len} done ({elapsed_precise})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    total.set_position(report.skipped as u64);
    let job_style = ProgressStyle::with_template(
        "  {prefix} [{bar:25}] {human_pos}/{human_len} env steps {msg}",
    )
    .expect("valid template")
    .progress_chars("=> ");
    let queue = Mutex::new(todo);
    let results: Mutex<Vec<(usize, Result<String, String>)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..opts.jobs.max(1) {
            s.spawn(|| loop {
                let Some(run) = queue.lock().expect("queue").pop_front() else {
                    break;
                };
                let bar = mp.add(ProgressBar::new(run.config.t_max));
                bar.set_style(job_style.clone());
                bar.set_prefix(run.name.clone());
                let on = |ph: Phase| match ph {
                    Phase::Train { t_env, t_max } => {
                        bar.set_length(t_max);
                        bar.set_position(t_env.min(t_max));
                    }
                    Phase::Eval => bar.set_message("evaluating"),
                    Phase::Export => bar.set_message("exporting int8"),
                };
                let t0 = Instant::now();
                let r = process(sweep, run, opts.exe, &on);
                bar.finish_and_clear();
                mp.remove(&bar);
                total.inc(1);
                let line = match &r {
                    Ok(p) => summary(run, p, t0),
                    Err(e) => format!("FAILED {}", super::error_chain(e)),
                };
                log(format!(
                    "[{}/{}] {line}",
                    total.position(),
                    sweep.runs.len()
                ));
                results.lock().expect("results").push((
                    run.index,
                    r.map(|_| run.name.clone())
                        .map_err(|e| super::error_chain(&e)),
                ));
            });
        }
    });
    total.finish_and_clear();
    let mut results = results.into_inner().expect("results");
    results.sort_by_key(|(i, _)| *i);
    for (i, r) in results {
        match r {
            Ok(name) => report.done.push(name),
            Err(e) => report.failed.push((sweep.runs[i].name.clone(), e)),
        }
    }
    Ok(report)
}
