//! `cop-train`: train a method on a map and evaluate trained runs.
//!
//! ```text
//! cop-train train --map 1o_10b_vs_1r --method qmix --out runs/qmix-s1
//! cop-train train --resume runs/qmix-s1
//! cop-train eval --run runs/qmix-s1 --laydowns train,test1,test2,test3 --episodes 1000
//! ```
//! Flag names, the error line and the exit statuses follow docs/CLI.md (shared with `cop-sim`
//! and `cop-codegen`); the old spelling `train --comm-range` is a hidden alias of `--range`
//! until 0.2.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use trainer::config::TrainConfig;
use trainer::env::EnvError;
use trainer::eval::{evaluate, markdown_table};
use trainer::train::{train, EnvFactory, TrainOptions};

#[derive(Parser)]
#[command(
    name = "cop-train",
    version,
    propagate_version = true,
    about = "Train QMIX-family methods (COP and baselines) and evaluate them",
    after_help = "Examples:
  cop-train train --map 1o_10b_vs_1r --method cop --seed 1 --threads 1 --out runs/cop-s1
  cop-train eval --run runs/cop-s1 --laydowns train,test1,test2,test3 --json

Exit status: 0 success, 1 runtime failure, 2 usage error. Errors print one line on stderr,
`cop-train: error: <message>: <cause>...` (docs/CLI.md)."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train a method (or resume a run with --resume DIR).
    #[command(after_help = "Examples:
  cop-train train --map 1o_10b_vs_1r --method cop --seed 1 --steps 2000000 --threads 1 --out runs/cop-s1
  cop-train train --map 3s_vs_5z --method qmix --config budget.toml --out runs/qmix-s1
  cop-train train --resume runs/cop-s1 --steps 3000000 --quiet")]
    Train(TrainArgs),
    /// Evaluate a trained run greedily on laydowns (fixed seed set).
    #[command(after_help = "Examples:
  cop-train eval --run runs/cop-s1
  cop-train eval --run runs/cop-s1 --laydowns train,my_laydown.toml --episodes 300 --json")]
    Eval(EvalArgs),
    /// Does a COP run use the initial state s0? Per laydown: the unit's s0 entry, the GRU's
    /// initial state decoded alone vs s0, the unit's COP error at chosen steps, dead-slot
    /// decoding and hallucinations per step, with or without messages (docs/RESULTS.md,
    /// "Does the COP use s0?").
    #[command(after_help = "Examples:
  cop-train diagnose-s0 --run runs/cop-s1 --laydowns train,test3 --episodes 200
  cop-train diagnose-s0 --run runs/cop-s1 --no-messages --json")]
    DiagnoseS0(DiagnoseArgs),
    /// Print the default config as TOML (a starting point for --config).
    #[command(after_help = "Example:\n  cop-train default-config > my.toml")]
    DefaultConfig,
    /// Export a trained COP run to the runtime's int8 model file (calibrated in the world,
    /// written atomically) and report float-vs-quantized greedy-action agreement.
    #[command(after_help = "Examples:
  cop-train export --run runs/cop-s1 --out models/1o_10b_vs_1r.cop
  cop-train export --run runs/cop-s1 --out my.cop --compare-episodes 500 --attribute")]
    Export(ExportArgs),
    /// Plot a metrics column against env steps for several methods (mean over seeds, min..max
    /// band) into a PNG, e.g. to compare training curves.
    #[command(after_help = "Example:
  cop-train plot --curve cop=runs/cop-s1,runs/cop-s2 --curve qmix=runs/qmix-s1 --out curves.png")]
    Plot(PlotArgs),
    /// Run a sweep file's grid of training runs (docs/SWEEP.md): on this machine --jobs at a
    /// time, or as a Slurm array (--slurm); skip evaluated runs, resume partial ones, evaluate
    /// each final checkpoint, export COP runs to int8 if asked, and collect one table
    /// (markdown, CSV, JSON: mean, std and per-seed values over seeds, pooled 95% CI) and
    /// win-rate plots into OUT/results.
    #[command(after_help = "Examples:
  cop-train sweep sweeps/message_size.toml --dry-run
  cop-train sweep sweeps/message_size.toml --jobs 4
  cop-train sweep sweeps/message_size.toml --collect
  cop-train sweep sweeps/message_size.toml --slurm --partition cpu --time 1-00:00:00 --dry-run
  cop-train sweep sweeps/message_size.toml --slurm --jobs 20 --sbatch=--account=mylab

Run states (--dry-run): new (nothing trained), partial (a checkpoint short of the budget: it
resumes; or none yet: it starts over), finished (trained, evaluation or export to do),
evaluated (done: skipped), changed (the directory holds a run of another config: refused).
Each run's directory OUT/NAME holds sweep-config.toml, the trainer's files, train.log,
eval.json, and model.cop + export.json with [export] int8 = true.")]
    Sweep(SweepArgs),
    /// Benchmarks (one JSON line per result with --json).
    #[command(
        subcommand,
        after_help = "Example:\n  cop-train bench learner --map 1o_10b_vs_1r --method cop --batch 32 --json"
    )]
    Bench(BenchCmd),
}

#[derive(Subcommand)]
enum BenchCmd {
    /// The cost of one learner update per backend, side by side on the same batch of random
    /// play (ms per update split into forward / backward / optimizer, and GFLOP/s).
    #[command(after_help = "Examples:
  cop-train bench learner --map 1o_10b_vs_1r --method cop --batch 32 --json
  cop-train bench learner --method qmix --backend fused --threads 2")]
    Learner(BenchLearnerArgs),
}

#[derive(Args)]
struct BenchLearnerArgs {
    /// Map: 1o_10b_vs_1r, 1o_2r_vs_4r, 3s_vs_5z, or `toy` (a tiny built-in test game).
    #[arg(long, value_name = "MAP", default_value = "1o_10b_vs_1r", value_parser = parse_map)]
    map: String,
    /// Method (fused: qmix, cop, qmix-wstate-s0, qmix-wstate-st; tch: all).
    #[arg(long, value_name = "METHOD", default_value = "cop", value_parser = parse_method)]
    method: String,
    /// A config file whose learner and network settings to use (map and method flags win).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Episodes per update (at least 1).
    #[arg(long, value_name = "N", default_value_t = 32, value_parser = at_least_one)]
    batch: usize,
    /// Timed updates per backend (at least 1).
    #[arg(long, value_name = "N", default_value_t = 10, value_parser = at_least_one)]
    updates: usize,
    /// Untimed updates first.
    #[arg(long, value_name = "N", default_value_t = 2)]
    warmup: usize,
    /// Compute threads of the learner (fused: the batch split into that many shards of
    /// episodes, one per thread; tch: torch threads); 0: all cores.
    #[arg(long, value_name = "N", default_value_t = 1)]
    threads: usize,
    /// Backends to run, comma-separated [default: those built in: fused, and tch with the
    /// cargo feature `torch`].
    #[arg(
        long,
        value_name = "fused,tch",
        default_value = trainer::bench::DEFAULT_BACKENDS,
        hide_default_value = true,
        value_delimiter = ','
    )]
    backend: Vec<String>,
    /// One JSON line per backend instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct SweepArgs {
    /// The sweep file (TOML, docs/SWEEP.md): the base config, fixed overrides ([set]), the
    /// grid ([grid]) and explicit points ([[points]]) of dotted config keys, seeds, budget
    /// (t_max), evaluation ([eval]), int8 export ([export]), plot ([plot]) and Slurm resources
    /// ([slurm]).
    #[arg(value_name = "SWEEP.toml")]
    file: PathBuf,
    /// Runs at once: locally, `cop-train train` processes running side by side [default: 1];
    /// with --slurm, the array's limit of tasks running at once (`--array=0-(N-1)%N`)
    /// [default: the sweep file's slurm.jobs, else no limit].
    #[arg(long, value_name = "N", value_parser = at_least_one)]
    jobs: Option<usize>,
    /// Root of the run directories (OUT/NAME, OUT/results, OUT/slurm) [default: the sweep
    /// file's `out`, relative to the sweep file; else runs/NAME beside it].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// List the runs (index, name, state, varied values) and do nothing else; with --slurm,
    /// print the batch script instead of writing and submitting it.
    #[arg(long)]
    dry_run: bool,
    /// Only collect: build the table and plots in OUT/results from the runs' eval.json files
    /// (after local runs, or after the Slurm array on the shared file system).
    #[arg(long, conflicts_with_all = ["dry_run", "run_index"])]
    collect: bool,
    /// Write a Slurm batch script (one array task per run, each `cop-train sweep SWEEP.toml
    /// --run-index I`) to OUT/slurm/sweep.sbatch and submit it with sbatch; prints the job id.
    #[arg(long, conflicts_with = "run_index")]
    slurm: bool,
    /// --slurm: the partition [default: slurm.partition, else the cluster's default].
    #[arg(long, value_name = "NAME", requires = "slurm")]
    partition: Option<String>,
    /// --slurm: the time limit per run, e.g. 12:00:00 or 1-00:00:00 [default: slurm.time,
    /// else the partition's].
    #[arg(long, value_name = "D-HH:MM:SS", requires = "slurm")]
    time: Option<String>,
    /// --slurm: CPUs per task [default: slurm.cpus, else 1].
    #[arg(long, value_name = "N", requires = "slurm", value_parser = at_least_one)]
    cpus: Option<usize>,
    /// --slurm: memory per task, e.g. 4G [default: slurm.mem, else the cluster's default].
    #[arg(long, value_name = "SIZE", requires = "slurm")]
    mem: Option<String>,
    /// --slurm: an extra #SBATCH option, repeatable, e.g. --sbatch=--account=mylab (added
    /// after the sweep file's slurm.sbatch).
    #[arg(
        long,
        value_name = "OPTION",
        requires = "slurm",
        allow_hyphen_values = true
    )]
    sbatch: Vec<String>,
    /// Bring one run (by its index in --dry-run's list) to evaluated: train or resume it,
    /// evaluate it, export it. What each Slurm array task runs.
    #[arg(long, value_name = "INDEX")]
    run_index: Option<usize>,
    /// No progress bars (log lines only).
    #[arg(long)]
    quiet: bool,
}

#[derive(Args)]
struct PlotArgs {
    /// A curve: `LABEL=RUN_DIR[,RUN_DIR...]` (one run directory per seed, each with its
    /// `metrics.csv`). Repeat for each method.
    #[arg(long = "curve", value_name = "LABEL=DIR[,DIR...]", required = true)]
    curves: Vec<String>,
    /// The `metrics.csv` column to plot (e.g. test_win_rate, test_return, train_return).
    #[arg(long, value_name = "COLUMN", default_value = "test_win_rate")]
    column: String,
    /// Right end of the x axis in env steps (default: the longest curve).
    #[arg(long, value_name = "STEPS")]
    x_max: Option<f64>,
    /// PNG file to write.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
}

#[derive(Args)]
struct ExportArgs {
    /// Run directory of a `--method cop` run.
    #[arg(long, value_name = "DIR")]
    run: PathBuf,
    /// Model file to write (e.g. MODEL.cop).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Greedy calibration episodes on the run's training laydown.
    #[arg(long, value_name = "N", default_value_t = 64)]
    calib_episodes: usize,
    /// Episodes of the float-vs-quantized action-agreement check.
    #[arg(long, value_name = "N", default_value_t = 50)]
    parity_episodes: usize,
    /// Also compare greedy win rates of the float (trainer: tch with the cargo feature `torch`,
    /// else fused) and exported models over this many episodes on the training laydown (0: skip).
    #[arg(long, value_name = "N", default_value_t = 0)]
    compare_episodes: usize,
    /// Where the float (tch) network of --compare-episodes runs: `cpu` or `cuda` (feature
    /// `torch`; docs/TRAINER.md).
    #[arg(long, value_name = "DEVICE", default_value = "cpu", value_parser = ["cpu", "cuda"])]
    device: String,
    /// Seed of the calibration / parity / comparison episode seeds.
    #[arg(long, value_name = "SEED", default_value_t = 7)]
    seed: u64,
    /// Also attribute the parity loss: the agreement of float agents that imitate one
    /// rounding step of the int8 pipeline at a time (weights, hybrid-layer inputs, runtime
    /// math, each integer-path activation point) on the parity episodes.
    #[arg(long)]
    attribute: bool,
    /// Weight rounding: `gptq` (error-compensating, on the calibration rollouts' layer
    /// inputs; docs/TRAINER.md) or `nearest` (each weight to its nearest int8 step).
    #[arg(long, value_name = "ROUNDING", value_enum, default_value_t = RoundingArg::Gptq)]
    rounding: RoundingArg,
    /// Quantization scheme of the file: `v3` (int16 activations on the whole integer path,
    /// an f32 last Q layer: the closest to the float policy), `v2` (only z_lop and the Q head
    /// input int16: 2 (obs + lop_hidden) bytes less agent scratch, a step 1-3% cheaper) or
    /// `v1` (all-int8 integer path, the smallest; docs/RUNTIME.md and docs/FORMAT.md compare
    /// them).
    #[arg(long, value_name = "SCHEME", value_enum, default_value_t = SchemeArg::V3)]
    scheme: SchemeArg,
}

/// `--scheme` values.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum SchemeArg {
    V1,
    V2,
    V3,
}

/// `--rounding` values.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum RoundingArg {
    Gptq,
    Nearest,
}

#[derive(Args)]
struct TrainArgs {
    /// Map: 1o_10b_vs_1r, 1o_2r_vs_4r, 3s_vs_5z, or `toy` (a tiny built-in test game).
    #[arg(long, value_name = "MAP", value_parser = parse_map)]
    map: Option<String>,
    /// Method name: qmix, cop, qmix-wstate (or qmix-wstate-s0 / qmix-wstate-st), qmix-att,
    /// tarmac, ndq, masia (docs/BASELINES.md).
    #[arg(long, value_name = "METHOD", value_parser = parse_method)]
    method: Option<String>,
    /// Training laydown: a built-in name (train, test1, ...) or a laydown file [default: train].
    #[arg(long, value_name = "NAME|FILE")]
    laydown: Option<String>,
    /// Total env steps to train for [default: config's t_max, 2,000,000].
    #[arg(long, value_name = "N")]
    steps: Option<u64>,
    /// Master seed of every random draw [default: 1].
    #[arg(long, value_name = "SEED")]
    seed: Option<u64>,
    /// TOML file with config overrides (see `cop-train default-config`); flags win over it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Run directory (created); holds config, metrics, curve and checkpoints.
    #[arg(long, value_name = "DIR", conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Continue the run in DIR from its last checkpoint (its saved config is used; --steps may
    /// raise the budget).
    #[arg(long, value_name = "DIR")]
    resume: Option<PathBuf>,
    /// With --resume: start from an empty replay buffer when the checkpoint has no
    /// `replay.bin` (a shipped model's checkpoint carries none). Weights, Adam moments, counters
    /// and RNG streams are restored; learning waits for a batch of new episodes.
    #[arg(long, requires = "resume")]
    fresh_replay: bool,
    /// Worlds rolled out in parallel [default: 8].
    #[arg(long, value_name = "K")]
    envs: Option<usize>,
    /// Compute threads of the learner: torch threads of the tch learner; the fused learner
    /// splits each update's batch into that many shards of episodes, one per thread (results
    /// differ from one thread's by float rounding only); 0: all cores [default: 1].
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Learner backend: `auto` (fused where it implements the method, else tch), `fused`, or
    /// `tch` [default: the config's `learner.backend`, auto]. Both write the same checkpoint
    /// format, so it may also be given with --resume to continue a run on the other backend.
    /// tch needs a build with the cargo feature `torch` (docs/TRAINER.md).
    #[arg(long, value_name = "BACKEND", value_parser = ["auto", "fused", "tch"])]
    backend: Option<String>,
    /// Where the tch learner computes: `cpu` or `cuda` (feature `torch` and a GPU libtorch
    /// finds; `auto` then picks tch) [default: the config's `learner.device`, cpu]. May be given
    /// with --resume.
    #[arg(long, value_name = "DEVICE", value_parser = ["cpu", "cuda"])]
    device: Option<String>,
    /// No progress bar (log lines only).
    #[arg(long)]
    quiet: bool,
    /// COP: message payload bytes B (1..=32) [default: 8].
    #[arg(long, value_name = "B")]
    message_bytes: Option<u8>,
    /// COP: bits per message element, 8 or 4 [default: 8].
    #[arg(long, value_name = "BITS")]
    message_bits: Option<u32>,
    /// Radio range rho in map cells (COP and the message baselines: a teammate hears a
    /// message iff d < rho; `cop.comm_range`) [default: 16].
    #[arg(long = "range", value_name = "CELLS", alias = "comm-range")]
    comm_range: Option<f32>,
    /// COP: message dropout probability in training unrolls [default: 0].
    #[arg(long, value_name = "P")]
    message_dropout: Option<f64>,
    /// COP: train only the COP formation (no TD gradient into the agent network:
    /// `cop.td_gradient = "none"`).
    #[arg(long)]
    freeze_policy: bool,
}

#[derive(Args)]
struct EvalArgs {
    /// Run directory written by `cop-train train`.
    #[arg(long, value_name = "DIR")]
    run: PathBuf,
    /// Comma-separated laydown names or files (one row each).
    #[arg(
        long,
        value_name = "NAME|FILE,...",
        default_value = "train,test1,test2,test3",
        value_delimiter = ',',
        alias = "laydown"
    )]
    laydowns: Vec<String>,
    /// Greedy episodes per laydown (at least 1).
    #[arg(long, value_name = "N", default_value_t = 1000, value_parser = at_least_one)]
    episodes: usize,
    /// Seed of the fixed evaluation seed set (the same for every run and method).
    #[arg(long, value_name = "SEED", default_value_t = 20_000)]
    seed: u64,
    /// Worlds in parallel.
    #[arg(long, value_name = "K", default_value_t = 8)]
    envs: usize,
    /// Where the networks run: `cpu`, or `cuda` (the tch networks: feature `torch`;
    /// docs/TRAINER.md).
    #[arg(long, value_name = "DEVICE", default_value = "cpu", value_parser = ["cpu", "cuda"])]
    device: String,
    /// Print JSON instead of a markdown table.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct DiagnoseArgs {
    /// Run directory of a `--method cop` run on a world map.
    #[arg(long, value_name = "DIR")]
    run: PathBuf,
    /// Comma-separated laydown names or files (one row each).
    #[arg(
        long,
        value_name = "NAME|FILE,...",
        default_value = "train,test1,test2,test3",
        value_delimiter = ',',
        alias = "laydown"
    )]
    laydowns: Vec<String>,
    /// Greedy episodes per laydown (at least 1).
    #[arg(long, value_name = "N", default_value_t = 200, value_parser = at_least_one)]
    episodes: usize,
    /// Seed of the evaluation seed set (the same episodes as `eval --seed`).
    #[arg(long, value_name = "SEED", default_value_t = 20_000)]
    seed: u64,
    /// Worlds in parallel.
    #[arg(long, value_name = "K", default_value_t = 8)]
    envs: usize,
    /// Time steps at which the unit's COP error is reported.
    #[arg(
        long,
        value_name = "T,...",
        default_value = "0,10,25",
        value_delimiter = ','
    )]
    at_steps: Vec<usize>,
    /// Empty every inbox (z_cop = 0): the same episodes without messages.
    #[arg(long)]
    no_messages: bool,
    /// Unit slot to diagnose (allies in agent order, then enemies) [default: the first enemy].
    #[arg(long, value_name = "SLOT")]
    unit: Option<usize>,
    /// Reference slot the decoded unit is compared with [default: the Overlord, if any].
    #[arg(long, value_name = "SLOT")]
    ref_unit: Option<usize>,
    /// Print JSON (one object per laydown) instead of a summary table.
    #[arg(long)]
    json: bool,
}

/// `--map`: a world map or `toy`.
fn parse_map(s: &str) -> Result<String, String> {
    use firmware_sim::world::MapId;
    if s == "toy" || MapId::from_name(s).is_some() {
        return Ok(s.to_string());
    }
    let known: Vec<&str> = MapId::ALL.iter().map(|m| m.name()).collect();
    Err(format!(
        "unknown map '{s}' (known: {}, toy)",
        known.join(", ")
    ))
}

/// `--method`: one of [`trainer::methods::METHODS`].
fn parse_method(s: &str) -> Result<String, String> {
    let known = trainer::methods::METHODS;
    if known.contains(&s) {
        return Ok(s.to_string());
    }
    Err(format!(
        "unknown method '{s}' (known: {})",
        known.join(", ")
    ))
}

/// `--device`: `cpu` or `cuda` (clap's value parser has checked it).
fn device_arg(s: &str) -> trainer::config::DeviceChoice {
    trainer::config::DeviceChoice::parse(s).unwrap_or_default()
}

/// A count that must be at least 1 (`--episodes`, `--batch`, `--updates`).
fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>().map_err(|e| e.to_string())? {
        0 => Err("must be at least 1".into()),
        n => Ok(n),
    }
}

/// `--threads N`: N compute threads, 0 for all cores (rayon's count, which
/// `RAYON_NUM_THREADS` may set), as in `cop-sim`.
fn resolve_threads(n: usize) -> usize {
    if n == 0 {
        rayon::current_num_threads()
    } else {
        n
    }
}

/// Builds the environment factory of a run of `cfg` (its map and `[world]` settings) on a
/// laydown.
fn env_factory(cfg: &TrainConfig, laydown: &str) -> Result<Box<EnvFactory<'static>>> {
    let f = trainer::sim::factory_for(cfg, laydown)
        .with_context(|| format!("map {}, laydown {laydown}", cfg.map))?;
    // Build one now so bad names fail before any run directory is written.
    f(0).map_err(|e: EnvError| anyhow::anyhow!(e))?;
    Ok(f)
}

fn cmd_train(a: TrainArgs) -> Result<()> {
    let (mut cfg, out, resume) = match (&a.resume, &a.out) {
        (Some(dir), _) => {
            let p = dir.join("config.toml");
            // Every other flag would be silently ignored: the run's saved config wins.
            let given: Vec<&str> = [
                ("--map", a.map.is_some()),
                ("--method", a.method.is_some()),
                ("--laydown", a.laydown.is_some()),
                ("--seed", a.seed.is_some()),
                ("--config", a.config.is_some()),
                ("--envs", a.envs.is_some()),
                ("--message-bytes", a.message_bytes.is_some()),
                ("--message-bits", a.message_bits.is_some()),
                ("--range", a.comm_range.is_some()),
                ("--message-dropout", a.message_dropout.is_some()),
                ("--freeze-policy", a.freeze_policy),
            ]
            .into_iter()
            .filter_map(|(flag, on)| on.then_some(flag))
            .collect();
            if !given.is_empty() {
                return Err(cli_error::usage(format!(
                    "--resume uses the run's saved config: only --steps, --threads, --backend, --device, --fresh-replay and --quiet may be given (not {})",
                    given.join(", ")
                )));
            }
            let cfg = TrainConfig::load(&p)
                .with_context(|| format!("--resume {}: not a run directory", dir.display()))?;
            (cfg, dir.clone(), true)
        }
        (None, Some(out)) => {
            let mut cfg = match &a.config {
                Some(p) => TrainConfig::load(p)?,
                None => TrainConfig::default(),
            };
            match (&a.map, &a.method) {
                (Some(m), Some(me)) => {
                    cfg.map = m.clone();
                    cfg.method = me.clone();
                }
                _ => {
                    return Err(cli_error::usage(
                        "train needs --map and --method (or --resume DIR)",
                    ))
                }
            }
            if let Some(l) = &a.laydown {
                cfg.laydown = l.clone();
            }
            if let Some(s) = a.seed {
                cfg.seed = s;
            }
            if let Some(e) = a.envs {
                cfg.n_envs = e;
            }
            if let Some(b) = a.message_bytes {
                cfg.cop.message_bytes = b;
            }
            if let Some(b) = a.message_bits {
                cfg.cop.message_bits = b;
            }
            if let Some(r) = a.comm_range {
                cfg.cop.comm_range = r;
            }
            if let Some(p) = a.message_dropout {
                cfg.cop.message_dropout = p;
            }
            if a.freeze_policy {
                cfg.cop.td_gradient = trainer::config::TdGradient::None;
            }
            (cfg, out.clone(), false)
        }
        (None, None) => return Err(cli_error::usage("train needs --out DIR (or --resume DIR)")),
    };
    if let Some(s) = a.steps {
        cfg.t_max = s;
    }
    if let Some(t) = a.threads {
        cfg.torch_threads = resolve_threads(t);
    }
    if let Some(b) = &a.backend {
        cfg.learner.backend = match b.as_str() {
            "fused" => trainer::config::BackendChoice::Fused,
            "tch" => trainer::config::BackendChoice::Tch,
            _ => trainer::config::BackendChoice::Auto,
        };
    }
    if let Some(d) = &a.device {
        cfg.learner.device = device_arg(d);
    }
    cfg.validate()?;
    if !trainer::methods::METHODS.contains(&cfg.method.as_str()) {
        bail!(
            "unknown method '{}' (known: {})",
            cfg.method,
            trainer::methods::METHODS.join(", ")
        );
    }
    // A learner or device this build cannot run: the error before anything is printed.
    trainer::backend::Backend::check(&cfg)?;
    let make = env_factory(&cfg, &cfg.laydown)?;
    eprintln!("resolved config:\n{}", cfg.to_toml());
    let opts = TrainOptions {
        out: out.clone(),
        resume,
        fresh_replay: a.fresh_replay,
        progress: !a.quiet,
        map: cfg.map.clone(),
        make_env: make.as_ref(),
    };
    let s = train(&cfg, &opts)?;
    if resume {
        // The budget may have been raised: keep the saved config in step.
        cfg.save(&out.join("config.toml"))?;
    }
    println!(
        "done: {} env steps, {} episodes, {} training steps, {:.0} env steps/s; last test win rate {:.3}, return {:.2}",
        s.t_env, s.episodes, s.train_steps, s.env_steps_per_s, s.last_test.outcome.win_rate, s.last_test.outcome.mean_return
    );
    println!("run directory: {}", out.display());
    Ok(())
}

fn cmd_eval(a: EvalArgs) -> Result<()> {
    let cfg = TrainConfig::load(&a.run.join("config.toml"))
        .with_context(|| format!("--run {}: not a run directory", a.run.display()))?;
    let factories: Vec<(String, Box<EnvFactory<'static>>)> = a
        .laydowns
        .iter()
        .map(|l| Ok((l.clone(), env_factory(&cfg, l)?)))
        .collect::<Result<_>>()?;
    let refs: Vec<(String, &EnvFactory<'static>)> = factories
        .iter()
        .map(|(n, f)| (n.clone(), f.as_ref()))
        .collect();
    let rows = evaluate(
        &a.run,
        &refs,
        a.episodes,
        a.envs,
        a.seed,
        device_arg(&a.device),
    )?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "{} on {} ({} greedy episodes per laydown, eval seed {})\n",
            cfg.method, cfg.map, a.episodes, a.seed
        );
        // COP reports the MSE of its COP, MASIA that of its state decoding.
        let metric = match cfg.method.as_str() {
            "masia" => "state MSE",
            _ => "COP MSE",
        };
        print!("{}", markdown_table(&rows, metric));
    }
    Ok(())
}

fn cmd_diagnose(a: DiagnoseArgs) -> Result<()> {
    use trainer::eval::diagnose::{diagnose_run, load_cop, DiagnoseOptions};
    let run = load_cop(&a.run).with_context(|| format!("--run {}", a.run.display()))?;
    let opts = DiagnoseOptions {
        episodes: a.episodes,
        n_envs: a.envs,
        seed: a.seed,
        at_steps: a.at_steps.clone(),
        no_messages: a.no_messages,
        unit: a.unit,
        ref_unit: a.ref_unit,
    };
    let mut rows = Vec::new();
    for l in &a.laydowns {
        let make = env_factory(&run.cfg, l)?;
        rows.push(diagnose_run(&run, l, make.as_ref(), &opts)?);
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    println!(
        "diagnose-s0 of {} ({} greedy episodes per laydown, eval seed {}, messages {})\n",
        a.run.display(),
        a.episodes,
        a.seed,
        if a.no_messages { "off" } else { "on" }
    );
    let ats = a
        .at_steps
        .iter()
        .map(|t| t.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    println!("| laydown | win % | unit in s0 / seen at t=0 | h0 decode: err cells, slope, shift unit/ref row | t=0 unseen: shift unit/ref row | unit COP MSE at t = {ats} | unseen err cells at t = {ats} | halluc. <v / >v |");
    println!("|---|---:|---|---|---|---|---|---|");
    let opt = |x: Option<f64>| x.map_or("-".to_string(), |x| format!("{x:.2}"));
    for r in &rows {
        let mses: Vec<String> = r
            .steps
            .iter()
            .map(|s| format!("{:.4}", s.cop_mse))
            .collect();
        let errs: Vec<String> = r
            .steps
            .iter()
            .map(|s| format!("{:.1}", s.hidden_pos_err_cells))
            .collect();
        println!(
            "| {} | {:.1} | {:.2} / {:.2} | {:.1}, {:.2}, {:.1}/{} | {:.1}/{} | {} | {} | {:.3} / {:.3} |",
            r.laydown,
            100.0 * r.outcome.win_rate,
            r.s0.present_fraction,
            r.s0.visible_at_t0_fraction,
            r.init.pos_err_cells,
            r.init.slope,
            r.init.ablate_shift_cells,
            opt(r.init.ablate_ref_shift_cells),
            r.first_step.unit_row_shift_cells,
            opt(r.first_step.ref_row_shift_cells),
            mses.join(" / "),
            errs.join(" / "),
            r.hallucinations.within_sight_per_agent_step,
            r.hallucinations.beyond_sight_per_agent_step
        );
    }
    Ok(())
}

fn cmd_export(a: ExportArgs) -> Result<()> {
    use std::sync::Arc;
    use trainer::export::{export_run, load_run_on, seeds, win_rate, ExportOptions, QuantTeam};
    let opts = ExportOptions {
        calib_episodes: a.calib_episodes,
        parity_episodes: a.parity_episodes,
        seed: a.seed,
        attribute: a.attribute,
        rounding: match a.rounding {
            RoundingArg::Gptq => trainer::export::Rounding::Gptq,
            RoundingArg::Nearest => trainer::export::Rounding::Nearest,
        },
        scheme: match a.scheme {
            SchemeArg::V1 => runtime::spec::QuantScheme::Int8V1,
            SchemeArg::V2 => runtime::spec::QuantScheme::Int8V2,
            SchemeArg::V3 => runtime::spec::QuantScheme::Int8V3,
        },
    };
    let device = device_arg(&a.device);
    if a.compare_episodes > 0 {
        trainer::backend::check_device(device)?;
    }
    let r = export_run(&a.run, &a.out, &opts)?;
    println!(
        "wrote {} ({} bytes, weights {} bytes); learned clips {:?}",
        r.path.display(),
        r.bytes,
        r.weight_bytes,
        r.clips
    );
    println!(
        "parity: quantized runtime agents picked the float agents' greedy action in {:.2}% of {} alive-agent steps ({} episodes, mean |dQ| {:.4})",
        100.0 * r.parity.share(),
        r.parity.steps,
        r.parity.episodes,
        r.parity.mean_abs_q_err
    );
    println!(
        "        on decisive steps (float Q lead >= {}): {:.2}% of {}",
        trainer::export::DECISIVE_GAP,
        100.0 * r.parity.decisive_share(),
        r.parity.decisive_steps
    );
    if !r.attribution.is_empty() {
        println!("parity attribution (float agents imitating one rounding step vs plain float):");
        println!("| imitated step | agreement % | decisive % | mean abs dQ |");
        println!("|---|---|---|---|");
        for (name, p) in &r.attribution {
            println!(
                "| {name} | {:.2} | {:.2} | {:.4} |",
                100.0 * p.share(),
                100.0 * p.decisive_share(),
                p.mean_abs_q_err
            );
        }
    }
    if a.compare_episodes > 0 {
        let run = load_run_on(&a.run, device)?;
        let lay = Arc::new(firmware_sim::laydown::Laydown::resolve(
            run.map,
            &run.cfg.laydown,
        )?);
        let bytes = std::fs::read(&a.out)?;
        let model =
            runtime::model::Model::new_checked(&bytes).map_err(|e| anyhow::anyhow!("{e}"))?;
        let s = seeds(a.seed, "export-compare", a.compare_episodes);
        let range = run.cfg.cop.comm_range;
        let pb = run.spec.msg_bytes as usize;
        #[cfg(feature = "torch")]
        let (float, (wf, rf)) = {
            use trainer::export::{TchTeam, Team};
            let method = run.nets.method.as_ref();
            let dev = trainer::backend::tch_device(device)?;
            // The tch model is not Sync: its episodes run one after another.
            let wr = (|| {
                let mut wins = 0usize;
                let mut ret = 0.0f64;
                let mut h = trainer::export::Harness::new(run.map, lay.clone(), range, pb)?;
                for &sd in &s {
                    let mut team = TchTeam::on(method, dev);
                    let e = trainer::export::run_episode(&mut h, &mut team as &mut dyn Team, sd)?;
                    wins += usize::from(e.info.won);
                    ret += e.ret;
                }
                Ok::<_, anyhow::Error>((wins as f64 / s.len() as f64, ret / s.len() as f64))
            })()?;
            ("tch", wr)
        };
        #[cfg(not(feature = "torch"))]
        let (float, (wf, rf)) = {
            let (nets, params) = (&run.fused, &run.params[..]);
            let wr = win_rate(run.map, lay.clone(), range, pb, &s, || {
                Box::new(trainer::export::FusedTeam::new(nets, params))
            })?;
            ("fused", wr)
        };
        let (wq, rq) = win_rate(run.map, lay, range, pb, &s, || {
            Box::new(QuantTeam::new(&model))
        })?;
        println!(
            "greedy win rate over {} episodes (train laydown): float ({float}) {:.2}% (return {:.2}), exported int8 {:.2}% (return {:.2}), difference {:+.2} points",
            s.len(),
            100.0 * wf,
            rf,
            100.0 * wq,
            rq,
            100.0 * (wq - wf)
        );
    }
    Ok(())
}

fn cmd_plot(a: PlotArgs) -> Result<()> {
    use trainer::plot::{compare_curves, CurveGroup};
    let mut groups = Vec::new();
    for c in &a.curves {
        let (label, dirs) = c.split_once('=').ok_or_else(|| {
            cli_error::usage(format!(
                "--curve '{c}': expected LABEL=RUN_DIR[,RUN_DIR...]"
            ))
        })?;
        let metrics: Vec<PathBuf> = dirs
            .split(',')
            .filter(|d| !d.is_empty())
            .map(|d| PathBuf::from(d).join("metrics.csv"))
            .collect();
        if metrics.is_empty() {
            return Err(cli_error::usage(format!(
                "--curve '{c}': no run directory given"
            )));
        }
        if let Some(m) = metrics.iter().find(|m| !m.exists()) {
            bail!("--curve '{c}': {} does not exist", m.display());
        }
        groups.push(CurveGroup {
            label: label.to_string(),
            metrics,
        });
    }
    compare_curves(&groups, &a.column, a.x_max, &a.out)?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// Writes `text` to stdout; a reader that stopped reading (`| head`) is not an error.
fn write_stdout(text: &str) -> Result<()> {
    use std::io::Write;
    match std::io::stdout().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn cmd_sweep(a: SweepArgs) -> Result<()> {
    use trainer::sweep::{collect, local, run, slurm, Sweep};
    let sweep = Sweep::load(&a.file, a.out.as_deref())?;
    let exe = std::env::current_exe().context("finding the cop-train binary")?;
    let print_table = |c: &collect::Collected| {
        print!("{}", c.table.markdown());
        println!(
            "\nwrote {}",
            c.files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    };
    if a.collect {
        let c = collect::collect(&sweep)?;
        print_table(&c);
        return Ok(());
    }
    if a.slurm {
        let mut res = slurm::Resources::from(&sweep.slurm);
        if a.partition.is_some() {
            res.partition = a.partition.clone();
        }
        if a.time.is_some() {
            res.time = a.time.clone();
        }
        if let Some(c) = a.cpus {
            res.cpus = Some(u32::try_from(c).context("--cpus")?);
        }
        if a.mem.is_some() {
            res.mem = a.mem.clone();
        }
        if a.jobs.is_some() {
            res.jobs = a.jobs;
        }
        res.sbatch.extend(a.sbatch.iter().cloned());
        let cwd = std::env::current_dir().context("the current directory")?;
        let text = slurm::script(&sweep, &res, &exe, &cwd);
        if a.dry_run {
            return write_stdout(&text);
        }
        let id = slurm::submit(&sweep, &text)?;
        println!(
            "submitted Slurm job {id}: {} array tasks ({}), logs in {}",
            sweep.runs.len(),
            slurm::script_path(&sweep).display(),
            sweep.out.join("slurm").display()
        );
        println!(
            "when they are done: cop-train sweep {} --out {} --collect",
            a.file.display(),
            sweep.out.display()
        );
        return Ok(());
    }
    if a.dry_run {
        use std::fmt::Write;
        let mut out = String::new();
        writeln!(
            out,
            "sweep {}: {} runs in {} (base {}, varied: {})",
            sweep.name,
            sweep.runs.len(),
            sweep.out.display(),
            sweep.base.display(),
            if sweep.varied.is_empty() {
                "nothing".to_string()
            } else {
                sweep.varied.join(", ")
            }
        )?;
        let w = sweep
            .runs
            .iter()
            .map(|r| r.name.len())
            .max()
            .unwrap_or(4)
            .max(4);
        writeln!(out, "{:>5}  {:w$}  {:24}  values", "index", "name", "state")?;
        for r in &sweep.runs {
            writeln!(
                out,
                "{:>5}  {:w$}  {:24}  {}",
                r.index,
                r.name,
                run::state(&sweep, r).label(),
                r.overrides()
            )?;
        }
        return write_stdout(&out);
    }
    if let Some(i) = a.run_index {
        let r = sweep.runs.get(i).ok_or_else(|| {
            cli_error::usage(format!(
                "--run-index {i}: the sweep has {} runs (0..={})",
                sweep.runs.len(),
                sweep.runs.len().saturating_sub(1)
            ))
        })?;
        if let Ok(d) = std::env::var(slurm::DIGEST_ENV) {
            if d != sweep.digest() {
                bail!(
                    "{}: the sweep file's runs changed since the Slurm array was submitted ({} {d}, now {}): resubmit it",
                    a.file.display(),
                    slurm::DIGEST_ENV,
                    sweep.digest()
                );
            }
        }
        println!(
            "run {i} of {}: {} in {}",
            sweep.runs.len(),
            r.name,
            r.dir.display()
        );
        let p = run::process(&sweep, r, &exe, &|_| {})?;
        let rates: Vec<String> = p
            .eval
            .rows
            .iter()
            .map(|x| {
                format!(
                    "{}{} {:.1}%",
                    x.laydown,
                    if x.messages { "" } else { " (no messages)" },
                    100.0 * x.outcome.win_rate
                )
            })
            .collect();
        println!("evaluated {}: {}", r.name, rates.join(", "));
        return Ok(());
    }
    let opts = local::LocalOptions {
        exe: &exe,
        jobs: a.jobs.unwrap_or(1),
        progress: !a.quiet,
    };
    let rep = local::run_local(&sweep, &opts)?;
    let c = collect::collect(&sweep)?;
    print_table(&c);
    if !rep.failed.is_empty() {
        for (name, e) in &rep.failed {
            eprintln!("cop-train: warning: failed: {name}: {e}");
        }
        bail!(
            "{} of {} runs failed (the others are in the table; rerun to retry): {}",
            rep.failed.len(),
            sweep.runs.len(),
            rep.failed
                .iter()
                .map(|(n, _)| n.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}

fn cmd_bench_learner(a: BenchLearnerArgs) -> Result<()> {
    let mut cfg = match &a.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    cfg.map = a.map.clone();
    cfg.method = a.method.clone();
    cfg.validate()?;
    let make = env_factory(&cfg, &cfg.laydown)?;
    let opts = trainer::bench::BenchOptions {
        cfg,
        batch: a.batch,
        warmup: a.warmup,
        updates: a.updates,
        threads: resolve_threads(a.threads),
        backends: a.backend.clone(),
    };
    let rows =
        trainer::bench::bench_learner(&opts, make.as_ref()).map_err(|e| anyhow::anyhow!(e))?;
    if a.json {
        for r in &rows {
            println!("{}", serde_json::to_string(r)?);
        }
    } else {
        println!("| backend | ms/update | forward | backward | optimizer | GFLOP/s |");
        println!("|---|---:|---:|---:|---:|---:|");
        for r in &rows {
            println!(
                "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
                r.backend,
                r.ms_per_update,
                r.forward_ms,
                r.backward_ms,
                r.optimizer_ms,
                r.gflop_per_s
            );
        }
        if let [f, t] = &rows[..] {
            println!(
                "{} / {}: {:.2}x",
                t.backend,
                f.backend,
                t.ms_per_update / f.ms_per_update
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return cli_error::clap_exit(e),
    };
    let result = match cli.cmd {
        Cmd::Train(a) => cmd_train(a),
        Cmd::Eval(a) => cmd_eval(a),
        Cmd::DiagnoseS0(a) => cmd_diagnose(a),
        Cmd::Export(a) => cmd_export(a),
        Cmd::Plot(a) => cmd_plot(a),
        Cmd::Sweep(a) => cmd_sweep(a),
        Cmd::Bench(BenchCmd::Learner(a)) => cmd_bench_learner(a),
        Cmd::DefaultConfig => {
            print!("{}", TrainConfig::default().to_toml());
            Ok(())
        }
    };
    cli_error::exit(result)
}

/// The error line and exit statuses of docs/CLI.md (one file for the three binaries).
#[path = "../../../cli/error.rs"]
mod cli_error;
