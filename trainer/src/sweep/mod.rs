//! `cop-train sweep`: a grid of training runs from one sweep file (docs/SWEEP.md).
//!
//! - [`spec`]: the sweep file and its expansion into runs with stable names;
//! - [`run`]: one run's life: its state (new, partial, finished, evaluated), training or
//!   resuming it as a `cop-train train` child process (output in `RUN/train.log`), evaluating
//!   its final checkpoint (`RUN/eval.json`) and exporting it to int8 (`RUN/model.cop`);
//! - [`local`]: the runs on this machine, N at a time, with progress bars;
//! - [`slurm`]: the runs as a Slurm array (one task per run, each `cop-train sweep FILE
//!   --run-index I`);
//! - [`collect`]: one table (markdown, CSV, JSON) and plots from the runs' evaluations.

pub mod collect;
pub mod local;
pub mod run;
pub mod slurm;
pub mod spec;

pub use spec::{RunPlan, Sweep};

use std::path::PathBuf;

/// Errors of a sweep.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The sweep file is wrong (an unknown key, a wrong type, a missing base, ...).
    #[error("sweep file {path}: {message}")]
    File {
        /// The sweep file.
        path: String,
        /// What is wrong, naming the key.
        message: String,
    },
    /// A file of the sweep could not be read or written (the cause is the source).
    #[error("{path}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A run failed (training, evaluation or export).
    #[error("run {name}: {message}")]
    Run {
        /// The run's name.
        name: String,
        /// What failed.
        message: String,
    },
    /// A plot could not be drawn or written.
    #[error("plot: {0}")]
    Plot(String),
    /// Writing or submitting the Slurm script failed.
    #[error("slurm: {0}")]
    Slurm(String),
}

pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> SweepError + '_ {
    move |source| SweepError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// `e` and its causes on one line, joined by `: `, each cause once (as the CLI prints errors).
pub fn error_chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut line = String::new();
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(c) = cur {
        let text = c.to_string();
        if !text.is_empty() && !line.contains(&text) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&text);
        }
        cur = c.source();
    }
    line
}
