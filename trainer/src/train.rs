//! The training loop: rollouts, replay, learner steps, target updates, greedy tests, metrics,
//! checkpoints and resume.
//!
//! Run directory layout: `config.toml` (resolved config), `run.json` (dims and provenance),
//! `metrics.csv` (one row per test), `track.csv` (one row per test and tracked laydown,
//! `schedule.track_laydowns`), `train_curve.png`, `checkpoint/` (`state.json`,
//! `params.safetensors`, `replay.bin`), written atomically through `checkpoint.tmp/`.

use crate::backend::Backend;
use crate::config::TrainConfig;
use crate::env::{EnvDims, EnvError, MarlEnv};
use crate::learner::{LearnerError, TrainStats};
use crate::replay::{ReplayBuffer, ReplayError};
use crate::runner::{Actor, Policy, Runner};
use crate::seeds::{episode_seed, stream_seed};
use firmware_sim::outcome::{EpisodeEnd, Outcome};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fs;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Errors of a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Environment failure.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Learner failure.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// Replay file failure.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// Run directory I/O (the cause is the source).
    #[error("{path}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A run's config could not be read.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The run directory or checkpoint is not usable.
    #[error("{0}")]
    Run(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Makes one environment for worker `w`.
pub type EnvFactory<'a> = dyn Fn(usize) -> Result<Box<dyn MarlEnv>, EnvError> + Sync + 'a;

/// Provenance saved as `run.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunInfo {
    /// Environment dims.
    pub dims: EnvDims,
    /// Map name.
    pub map: String,
    /// Method name.
    pub method: String,
    /// Training laydown (name or file).
    pub laydown: String,
    /// Runner description (logged because it changes results).
    pub runner: String,
    /// The world's configuration (stats version, `bane_damage`, sight and shoot range, enemy
    /// AI knobs...), logged because it changes results; `None` for the built-in toy game.
    #[serde(default)]
    pub world: Option<firmware_sim::world::WorldConfig>,
}

/// Accumulators between two metric rows.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Window {
    episodes: u64,
    wins: u64,
    return_sum: f64,
    train_steps: u64,
    loss_sum: f64,
    td_sum: f64,
    aux_sum: Vec<(String, f64)>,
    grad_norm_sum: f64,
    q_sum: f64,
    target_sum: f64,
}

impl Window {
    fn add_stats(&mut self, s: &TrainStats) {
        self.train_steps += 1;
        self.loss_sum += s.loss;
        self.td_sum += s.td_loss;
        self.grad_norm_sum += s.grad_norm;
        self.q_sum += s.q_taken_mean;
        self.target_sum += s.target_mean;
        for (n, v) in &s.aux {
            match self.aux_sum.iter_mut().find(|(m, _)| m == n) {
                Some((_, acc)) => *acc += v,
                None => self.aux_sum.push((n.clone(), *v)),
            }
        }
    }
}

/// Counters and RNG states: everything besides tensors and replay that a resume needs.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Progress {
    /// Env steps so far.
    pub t_env: u64,
    /// Episodes collected so far.
    pub episodes: u64,
    /// Rollout batches so far (the episode-seed index).
    pub batches: u64,
    /// Episode count at the last target update.
    pub last_target_update: u64,
    /// Next test at this many env steps.
    pub next_test: u64,
    /// Next checkpoint at this many env steps.
    pub next_checkpoint: u64,
    /// Seconds of training before this process (for steps/s across resumes).
    pub elapsed_s: f64,
    /// Exploration RNG.
    pub explore_rng: ChaCha8Rng,
    /// Replay-sampling RNG.
    pub sample_rng: ChaCha8Rng,
    /// Accumulators since the last metrics row.
    pub window: Window,
}

/// The metrics CSV columns.
pub const METRIC_COLUMNS: &[&str] = &[
    "t_env",
    "episodes",
    "train_steps",
    "epsilon",
    "train_win_rate",
    "train_return",
    "test_win_rate",
    "test_return",
    "test_timeout_rate",
    "loss",
    "td_loss",
    "aux_loss",
    "grad_norm",
    "q_taken",
    "target",
    "elapsed_s",
    "env_steps_per_s",
];

/// The file of a run's tracked laydowns (`schedule.track_laydowns`), next to `metrics.csv`.
pub const TRACK_FILE: &str = "track.csv";

/// The columns of [`TRACK_FILE`]: one row per tracked laydown per test; `win_rate_lo`,
/// `win_rate_hi` the 95% Wilson interval of `win_rate` (the names of
/// [`firmware_sim::outcome::Outcome`]).
pub const TRACK_COLUMNS: &[&str] = &[
    "t_env",
    "laydown",
    "episodes",
    "win_rate",
    "win_rate_lo",
    "win_rate_hi",
    "mean_return",
    "timeout_rate",
];

/// One greedy runner (as wide as the training runner) per tracked laydown of a world map;
/// none for the toy game. Fails on a laydown the map does not have.
fn tracked_runners(cfg: &TrainConfig, map: &str) -> Result<Vec<(String, Runner)>, TrainError> {
    if firmware_sim::world::MapId::from_name(map).is_none() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for name in &cfg.schedule.track_laydowns {
        let make = crate::sim::factory_with(map, name, &cfg.world)
            .map_err(|e| TrainError::Run(format!("schedule.track_laydowns: {name}: {e}")))?;
        let envs = (0..cfg.n_envs).map(&make).collect::<Result<Vec<_>, _>>()?;
        out.push((name.clone(), Runner::new(envs)?));
    }
    Ok(out)
}

/// Results of greedy test episodes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TestResult {
    /// How the episodes ended (the shared outcome type: win rate with its Wilson interval,
    /// return, timeouts, length).
    pub outcome: Outcome,
    /// Method metric mean (sum / count), if the method has one.
    pub metric: Option<f64>,
}

/// Runs `seeds` greedily in chunks of the runner's width.
pub fn greedy_test(
    runner: &mut Runner,
    actor: &mut dyn Actor,
    seeds: &[u64],
) -> Result<TestResult, EnvError> {
    let mut ends = Vec::with_capacity(seeds.len());
    let (mut ms, mut mc) = (0.0, 0.0);
    let mut dummy = ChaCha8Rng::seed_from_u64(0);
    for chunk in seeds.chunks(runner.n_envs()) {
        for (ep, x) in runner.run_actor(actor, chunk, Policy::Greedy, &mut dummy)? {
            ends.push(EpisodeEnd {
                won: ep.won,
                timeout: ep.timeout,
                ret: ep.ret() as f64,
                steps: ep.len as u64,
            });
            ms += x.metric_sum;
            mc += x.metric_count;
        }
    }
    Ok(TestResult {
        outcome: Outcome::of(ends),
        metric: (mc > 0.0).then(|| ms / mc),
    })
}

/// Options of one `train` invocation besides the config.
pub struct TrainOptions<'a> {
    /// Run directory.
    pub out: PathBuf,
    /// Continue from `out/checkpoint`.
    pub resume: bool,
    /// With `resume`: start from an empty replay buffer instead of the checkpoint's
    /// `replay.bin` (for a checkpoint that carries none, such as a shipped model's). Parameters,
    /// optimizer moments, counters and RNG streams are restored; learning pauses until
    /// `batch_size` new episodes are in the buffer, as at the start of a run.
    pub fresh_replay: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Map/laydown provenance for `run.json`.
    pub map: String,
    /// Environment factory (worker index -> env).
    pub make_env: &'a EnvFactory<'a>,
}

/// What a finished run reports.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSummary {
    /// Env steps trained.
    pub t_env: u64,
    /// Episodes collected.
    pub episodes: u64,
    /// Training steps.
    pub train_steps: u64,
    /// Last greedy test.
    pub last_test: TestResult,
    /// Env steps per second of this process.
    pub env_steps_per_s: f64,
}

fn checkpoint_dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// The checkpoint directory of a run, falling back to `checkpoint.old` if a crash happened
/// between the two renames of an atomic checkpoint write.
pub fn find_checkpoint(out: &Path) -> Option<PathBuf> {
    let c = checkpoint_dir(out);
    if c.join("state.json").exists() {
        return Some(c);
    }
    let old = out.join("checkpoint.old");
    old.join("state.json").exists().then_some(old)
}

fn write_checkpoint(
    out: &Path,
    progress: &Progress,
    learner: &Backend,
    buffer: &ReplayBuffer,
) -> Result<(), TrainError> {
    let tmp = out.join("checkpoint.tmp");
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let st = tmp.join("state.json");
    fs::write(
        &st,
        serde_json::to_vec_pretty(progress).expect("progress serialises"),
    )
    .map_err(io_err(&st))?;
    learner.save_params(&tmp.join("params.safetensors"))?;
    let rp = tmp.join("replay.bin");
    let f = fs::File::create(&rp).map_err(io_err(&rp))?;
    let mut w = BufWriter::with_capacity(1 << 20, f);
    buffer.write_to(&mut w)?;
    w.flush().map_err(io_err(&rp))?;
    w.get_ref().sync_all().map_err(io_err(&rp))?;
    drop(w);
    let cur = checkpoint_dir(out);
    let old = out.join("checkpoint.old");
    if old.exists() {
        fs::remove_dir_all(&old).map_err(io_err(&old))?;
    }
    if cur.exists() {
        fs::rename(&cur, &old).map_err(io_err(&cur))?;
    }
    fs::rename(&tmp, &cur).map_err(io_err(&tmp))?;
    if old.exists() {
        fs::remove_dir_all(&old).map_err(io_err(&old))?;
    }
    Ok(())
}

fn fmt_row(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// Keeps the header and the rows written before a checkpoint at `t_env_ckpt`: rows are
/// written at the top of an iteration, the checkpoint after its rollouts, so rows with
/// `t_env < t_env_ckpt` precede it and the others are redone on resume.
fn truncate_metrics(path: &Path, t_env_ckpt: u64) -> Result<(), TrainError> {
    if !path.exists() {
        return Ok(());
    }
    let text = fs::read_to_string(path).map_err(io_err(path))?;
    let mut keep = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t: Option<u64> = line
            .split(',')
            .next()
            .and_then(|s| s.parse::<f64>().ok())
            .map(|x| x as u64);
        if i == 0 || t.is_some_and(|t| t < t_env_ckpt) {
            keep.push(line);
        }
    }
    fs::write(path, keep.join("\n") + "\n").map_err(io_err(path))
}

/// Trains per `cfg` into `opts.out` (or resumes the run there).
pub fn train(cfg: &TrainConfig, opts: &TrainOptions<'_>) -> Result<TrainSummary, TrainError> {
    cfg.validate().map_err(|e| TrainError::Run(e.to_string()))?;
    // A backend or device this build cannot run fails before the run directory is touched.
    Backend::check(cfg)?;
    #[cfg(feature = "torch")]
    tch::set_num_threads(cfg.torch_threads as i32);
    let out = &opts.out;
    fs::create_dir_all(out).map_err(io_err(out))?;
    let envs = (0..cfg.n_envs)
        .map(opts.make_env)
        .collect::<Result<Vec<_>, _>>()?;
    let mut runner = Runner::new(envs)?;
    let dims = runner.dims();
    let info = RunInfo {
        dims,
        map: opts.map.clone(),
        method: cfg.method.clone(),
        laydown: cfg.laydown.clone(),
        runner: format!(
            "parallel, {} worlds, {} training step{} per batch of {} episodes, {} learner{}",
            cfg.n_envs,
            cfg.learner.updates_per_batch,
            if cfg.learner.updates_per_batch == 1 {
                ""
            } else {
                "s"
            },
            cfg.n_envs,
            cfg.learner.backend.resolve(cfg).name(),
            match cfg.learner.device {
                crate::config::DeviceChoice::Cpu => "",
                crate::config::DeviceChoice::Cuda => " on cuda",
            }
        ),
        world: firmware_sim::world::MapId::from_name(&opts.map).map(|m| cfg.world.world_config(m)),
    };
    let metrics_path = out.join("metrics.csv");
    let track_path = out.join(TRACK_FILE);
    let mut tracked = tracked_runners(cfg, &opts.map)?;
    #[cfg(feature = "torch")]
    tch::manual_seed(stream_seed(cfg.seed, "torch") as i64 & i64::MAX);
    let mut learner = Backend::new(dims, cfg)?;
    learner.set_threads(cfg.torch_threads);
    let (mut progress, mut buffer) = if opts.resume {
        let ck = find_checkpoint(out).ok_or_else(|| {
            TrainError::Run(format!("--resume: no checkpoint in {}", out.display()))
        })?;
        let saved = TrainConfig::load(&out.join("config.toml"))?;
        if saved.method != cfg.method || saved.map != cfg.map {
            return Err(TrainError::Run(
                "--resume: the run's saved config differs in map or method".into(),
            ));
        }
        let st = ck.join("state.json");
        let progress: Progress = serde_json::from_slice(&fs::read(&st).map_err(io_err(&st))?)
            .map_err(|e| TrainError::Run(format!("{}: {e}", st.display())))?;
        learner.load_params(&ck.join("params.safetensors"))?;
        let rp = ck.join("replay.bin");
        let buffer = if opts.fresh_replay {
            eprintln!(
                "--fresh-replay: {} not read; the replay buffer starts empty",
                rp.display()
            );
            ReplayBuffer::new(dims, cfg.learner.buffer_size)
        } else {
            let f = fs::File::open(&rp).map_err(|e| {
                TrainError::Run(format!(
                    "{}: {e} (a checkpoint without its replay buffer resumes only with --fresh-replay)",
                    rp.display()
                ))
            })?;
            ReplayBuffer::read_from(&mut BufReader::with_capacity(1 << 20, f))?
        };
        truncate_metrics(&metrics_path, progress.t_env)?;
        truncate_metrics(&track_path, progress.t_env)?;
        eprintln!(
            "resumed {} at t_env {} ({} episodes)",
            out.display(),
            progress.t_env,
            progress.episodes
        );
        (progress, buffer)
    } else {
        if find_checkpoint(out).is_some() {
            return Err(TrainError::Run(format!(
                "{} already holds a run: use --resume to continue it or pick a new --out",
                out.display()
            )));
        }
        cfg.save(&out.join("config.toml"))?;
        let rj = out.join("run.json");
        fs::write(
            &rj,
            serde_json::to_vec_pretty(&info).expect("run info serialises"),
        )
        .map_err(io_err(&rj))?;
        fs::write(&metrics_path, METRIC_COLUMNS.join(",") + "\n").map_err(io_err(&metrics_path))?;
        if !tracked.is_empty() {
            fs::write(&track_path, TRACK_COLUMNS.join(",") + "\n").map_err(io_err(&track_path))?;
        }
        let progress = Progress {
            t_env: 0,
            episodes: 0,
            batches: 0,
            last_target_update: 0,
            next_test: 0,
            next_checkpoint: cfg.schedule.checkpoint_interval,
            elapsed_s: 0.0,
            explore_rng: ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "explore")),
            sample_rng: ChaCha8Rng::seed_from_u64(stream_seed(cfg.seed, "replay")),
            window: Window::default(),
        };
        (progress, ReplayBuffer::new(dims, cfg.learner.buffer_size))
    };
    eprintln!("{}", info.runner);
    let test_seeds: Vec<u64> = (0..cfg.schedule.test_episodes as u64)
        .map(|i| episode_seed(cfg.seed, "test", 0, i))
        .collect();
    let bar = if opts.progress {
        let b = indicatif::ProgressBar::new(cfg.t_max);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} env steps ({per_sec}) {msg}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        b.set_position(progress.t_env);
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let start = Instant::now();
    let t_env_start = progress.t_env;
    let mut metrics = fs::OpenOptions::new()
        .append(true)
        .open(&metrics_path)
        .map_err(io_err(&metrics_path))?;
    let track_seeds: Vec<u64> = (0..cfg.schedule.track_episodes as u64)
        .map(|i| episode_seed(cfg.seed, "test", 0, i))
        .collect();
    let mut track_csv = if tracked.is_empty() {
        None
    } else {
        if !track_path.exists() {
            // A run resumed from before tracking existed starts its file here.
            fs::write(&track_path, TRACK_COLUMNS.join(",") + "\n").map_err(io_err(&track_path))?;
        }
        Some(
            fs::OpenOptions::new()
                .append(true)
                .open(&track_path)
                .map_err(io_err(&track_path))?,
        )
    };
    let mut last_test = TestResult::default();
    loop {
        // Greedy test (and a metrics row) when due, also at t = 0 and at the end.
        let finished = progress.t_env >= cfg.t_max;
        if progress.t_env >= progress.next_test || finished {
            last_test = greedy_test(&mut runner, learner.actor().as_mut(), &test_seeds)?;
            let w = &progress.window;
            let ne = w.episodes.max(1) as f64;
            let ns = w.train_steps.max(1) as f64;
            let elapsed = progress.elapsed_s + start.elapsed().as_secs_f64();
            let aux_total: f64 = w.aux_sum.iter().map(|(_, v)| v).sum();
            let row = [
                progress.t_env as f64,
                progress.episodes as f64,
                learner.train_steps() as f64,
                cfg.epsilon.at(progress.t_env),
                w.wins as f64 / ne,
                w.return_sum / ne,
                last_test.outcome.win_rate,
                last_test.outcome.mean_return,
                last_test.outcome.timeout_rate,
                w.loss_sum / ns,
                w.td_sum / ns,
                aux_total / ns,
                w.grad_norm_sum / ns,
                w.q_sum / ns,
                w.target_sum / ns,
                elapsed,
                (progress.t_env - t_env_start) as f64 / start.elapsed().as_secs_f64().max(1e-9),
            ];
            writeln!(metrics, "{}", fmt_row(&row)).map_err(io_err(&metrics_path))?;
            metrics.flush().map_err(io_err(&metrics_path))?;
            let mut msg = format!(
                "test win {:.2} ret {:.2} | train win {:.2} | loss {:.4}",
                last_test.outcome.win_rate,
                last_test.outcome.mean_return,
                w.wins as f64 / ne,
                w.loss_sum / ns
            );
            if let Some(f) = track_csv.as_mut() {
                for (name, r) in tracked.iter_mut() {
                    let t = greedy_test(r, learner.actor().as_mut(), &track_seeds)?.outcome;
                    let row = [
                        progress.t_env as f64,
                        t.episodes as f64,
                        t.win_rate,
                        t.win_rate_lo,
                        t.win_rate_hi,
                        t.mean_return,
                        t.timeout_rate,
                    ];
                    // The laydown (a name or a path) is the only text column; a comma in a
                    // path is written as ';' so that the file splits on commas.
                    writeln!(
                        f,
                        "{},{},{}",
                        row[0],
                        name.replace(',', ";"),
                        fmt_row(&row[1..])
                    )
                    .map_err(io_err(&track_path))?;
                    msg.push_str(&format!(" | {name} {:.2}", t.win_rate));
                }
                f.flush().map_err(io_err(&track_path))?;
            }
            if opts.progress {
                bar.set_message(msg.clone());
            }
            bar.suspend(|| {
                eprintln!(
                    "t_env {:>9} episodes {:>7} {msg}",
                    progress.t_env, progress.episodes
                )
            });
            progress.window = Window::default();
            while progress.next_test <= progress.t_env {
                progress.next_test += cfg.schedule.test_interval.max(1);
            }
        }
        if finished {
            break;
        }
        // Rollouts.
        let eps = cfg.epsilon.at(progress.t_env);
        let seeds: Vec<u64> = (0..cfg.n_envs as u64)
            .map(|w| episode_seed(cfg.seed, "train", w, progress.batches))
            .collect();
        let episodes = runner.run_actor(
            learner.actor().as_mut(),
            &seeds,
            Policy::EpsGreedy(eps),
            &mut progress.explore_rng,
        )?;
        progress.batches += 1;
        for (ep, _) in episodes {
            progress.t_env += ep.len as u64;
            progress.episodes += 1;
            progress.window.episodes += 1;
            progress.window.wins += u64::from(ep.won);
            progress.window.return_sum += ep.ret() as f64;
            buffer.push(ep);
        }
        // `updates_per_batch` training steps (default one) per batch of episodes, at the
        // learning rate of the env steps so far (a function of `t_env`, so resumes agree).
        learner.set_lr(cfg.learner.lr_at(progress.t_env));
        for _ in 0..cfg.learner.updates_per_batch {
            if buffer.len() < cfg.learner.batch_size {
                break;
            }
            let sample = buffer.sample(cfg.learner.batch_size, &mut progress.sample_rng);
            let stats = learner.train_step(dims, &sample);
            if !stats.loss.is_finite() {
                return Err(TrainError::Run(format!(
                    "non-finite loss at t_env {}",
                    progress.t_env
                )));
            }
            progress.window.add_stats(&stats);
        }
        if progress.episodes - progress.last_target_update >= cfg.learner.target_update_episodes {
            learner.update_target()?;
            progress.last_target_update = progress.episodes;
        }
        bar.set_position(progress.t_env.min(cfg.t_max));
        if cfg.schedule.checkpoint_interval > 0 && progress.t_env >= progress.next_checkpoint {
            while progress.next_checkpoint <= progress.t_env {
                progress.next_checkpoint += cfg.schedule.checkpoint_interval;
            }
            let mut p = progress.clone();
            p.elapsed_s += start.elapsed().as_secs_f64();
            write_checkpoint(out, &p, &learner, &buffer)?;
        }
    }
    let mut p = progress.clone();
    p.elapsed_s += start.elapsed().as_secs_f64();
    write_checkpoint(out, &p, &learner, &buffer)?;
    bar.finish_and_clear();
    if let Err(e) = crate::plot::training_curve(&metrics_path, &out.join("train_curve.png")) {
        eprintln!("warning: no training curve: {e}");
    }
    Ok(TrainSummary {
        t_env: progress.t_env,
        episodes: progress.episodes,
        train_steps: learner.train_steps(),
        last_test,
        env_steps_per_s: (progress.t_env - t_env_start) as f64
            / start.elapsed().as_secs_f64().max(1e-9),
    })
}
