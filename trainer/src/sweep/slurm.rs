//! The sweep as a Slurm job array: one array task per run, each running the same `cop-train`
//! binary as `cop-train sweep FILE --out OUT --run-index $SLURM_ARRAY_TASK_ID` (train or resume
//! that run, evaluate it, export it), the logs in `OUT/slurm/`. The run directories must be on
//! a file system every node sees; `cop-train sweep FILE --collect` then builds the table.

use super::spec::{SlurmSpec, Sweep};
use super::{io_err, SweepError};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The environment variable holding the sweep's [`Sweep::digest`] in every array task: a task
/// of a sweep file that was edited after submission (other runs or another order) refuses to
/// run.
pub const DIGEST_ENV: &str = "COP_SWEEP_DIGEST";

/// The array's resources: the sweep file's `[slurm]` with the command line's flags over it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Resources {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time`.
    pub time: Option<String>,
    /// `--cpus-per-task` (default 1).
    pub cpus: Option<u32>,
    /// `--mem`.
    pub mem: Option<String>,
    /// Array tasks at once (`%N`).
    pub jobs: Option<usize>,
    /// Extra `#SBATCH` options.
    pub sbatch: Vec<String>,
    /// Shell lines before each task.
    pub setup: Vec<String>,
}

impl From<&SlurmSpec> for Resources {
    fn from(s: &SlurmSpec) -> Self {
        Resources {
            partition: s.partition.clone(),
            time: s.time.clone(),
            cpus: s.cpus,
            mem: s.mem.clone(),
            jobs: s.jobs,
            sbatch: s.sbatch.clone(),
            setup: s.setup.clone(),
        }
    }
}

/// A word quoted for bash (single quotes).
pub fn quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@%".contains(c))
    {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Where [`script`] is written: `OUT/slurm/sweep.sbatch` (the task logs go beside it).
pub fn script_path(sweep: &Sweep) -> PathBuf {
    sweep.out.join("slurm").join("sweep.sbatch")
}

/// The batch script: `#SBATCH` lines (job name, the array `0-(N-1)[%jobs]`, the logs, the
/// resources), then the task: `exe sweep FILE --out OUT --run-index $SLURM_ARRAY_TASK_ID`, run
/// in `cwd` after the setup lines.
pub fn script(sweep: &Sweep, res: &Resources, exe: &Path, cwd: &Path) -> String {
    let n = sweep.runs.len();
    let mut s = String::from("#!/bin/bash\n");
    s += &format!(
        "# Written by `cop-train sweep {} --slurm`: one array task per run of the sweep {}\n\
         # ({} runs); task I trains (or resumes) run I, evaluates it and exports it if asked.\n\
         # When the tasks are done: cop-train sweep {} --out {} --collect\n",
        quote(&sweep.file.display().to_string()),
        sweep.name,
        n,
        quote(&sweep.file.display().to_string()),
        quote(&sweep.out.display().to_string()),
    );
    s += "# Runs (array index: name):\n";
    for r in &sweep.runs {
        s += &format!("#   {}: {}\n", r.index, r.name);
    }
    let logs = sweep.out.join("slurm");
    s += &format!("#SBATCH --job-name=cop-sweep-{}\n", sweep.name);
    s += &format!(
        "#SBATCH --array=0-{}{}\n",
        n.saturating_sub(1),
        res.jobs.map_or(String::new(), |j| format!("%{j}"))
    );
    s += &format!("#SBATCH --output={}/%A_%a.out\n", logs.display());
    s += "#SBATCH --ntasks=1\n";
    s += &format!("#SBATCH --cpus-per-task={}\n", res.cpus.unwrap_or(1));
    if let Some(p) = &res.partition {
        s += &format!("#SBATCH --partition={p}\n");
    }
    if let Some(t) = &res.time {
        s += &format!("#SBATCH --time={t}\n");
    }
    if let Some(m) = &res.mem {
        s += &format!("#SBATCH --mem={m}\n");
    }
    for x in &res.sbatch {
        s += &format!("#SBATCH {x}\n");
    }
    s += "set -euo pipefail\n";
    s += &format!("export {DIGEST_ENV}={}\n", sweep.digest());
    s += "export RAYON_NUM_THREADS=\"${SLURM_CPUS_PER_TASK:-1}\"\n";
    s += &format!("cd {}\n", quote(&cwd.display().to_string()));
    for l in &res.setup {
        s += &format!("{l}\n");
    }
    s += &format!(
        "exec {} sweep {} --out {} --run-index \"$SLURM_ARRAY_TASK_ID\" --quiet\n",
        quote(&exe.display().to_string()),
        quote(&sweep.file.display().to_string()),
        quote(&sweep.out.display().to_string()),
    );
    s
}

/// Writes `text` to [`script_path`] (creating the log directory) and submits it with
/// `sbatch --parsable`; returns the job id.
pub fn submit(sweep: &Sweep, text: &str) -> Result<String, SweepError> {
    let path = script_path(sweep);
    let dir = path.parent().expect("a directory").to_path_buf();
    std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
    runtime::host::write_atomic(&path, text.as_bytes()).map_err(io_err(&path))?;
    let out = Command::new("sbatch")
        .arg("--parsable")
        .arg(&path)
        .output()
        .map_err(|e| {
            SweepError::Slurm(format!(
                "running sbatch: {e} (is this a Slurm login node? `--slurm --dry-run` prints the script)"
            ))
        })?;
    if !out.status.success() {
        return Err(SweepError::Slurm(format!(
            "sbatch {} failed ({}): {}",
            path.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let id = String::from_utf8_lossy(&out.stdout)
        .trim()
        .split(';')
        .next()
        .unwrap_or_default()
        .to_string();
    if id.is_empty() {
        return Err(SweepError::Slurm("sbatch printed no job id".into()));
    }
    Ok(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_are_quoted_for_bash() {
        assert_eq!(quote("/a/b-c.toml"), "/a/b-c.toml");
        assert_eq!(quote("a b"), "'a b'");
        assert_eq!(quote("it's"), "'it'\\''s'");
        assert_eq!(quote(""), "''");
    }
}
