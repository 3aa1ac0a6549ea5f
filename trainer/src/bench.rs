//! `cop-train bench learner`: the cost of one learner update, per backend, side by side on the
//! same replay batch.
//!
//! Episodes come from uniform random play (epsilon 1) on the map; each backend starts from its
//! own fresh parameters (the update's cost does not depend on their values), runs `warmup`
//! untimed updates and then `updates` timed ones on the same batch. Reported per backend: mean
//! milliseconds per update and its split (forward: both unrolls, mixers and loss; backward;
//! optimizer: clipping and Adam), and GFLOP/s from the model's multiply-adds
//! ([`crate::fused::Nets::forward_macs`]; an update counts 4 forwards: online, target, and
//! backward as twice a forward).

use crate::config::TrainConfig;
use crate::env::EnvError;
use crate::fused::{FusedActor, FusedLearner};
use crate::replay::Episode;
use crate::runner::{Policy, Runner};
use crate::seeds::stream_seed;
use crate::train::EnvFactory;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// The backends `bench learner` runs by default: every one this build has (`tch` with the
/// feature `torch`).
pub const DEFAULT_BACKENDS: &str = if cfg!(feature = "torch") {
    "fused,tch"
} else {
    "fused"
};

/// One backend's numbers.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct LearnerBench {
    /// `fused` or `tch`.
    pub backend: String,
    /// Map.
    pub map: String,
    /// Method.
    pub method: String,
    /// Episodes per update.
    pub batch: usize,
    /// Threads (fused: the batch split into that many shards, one per thread; tch: torch
    /// threads).
    pub threads: usize,
    /// Timed updates.
    pub updates: usize,
    /// Mean wall milliseconds per update.
    pub ms_per_update: f64,
    /// Of which forward (unrolls, mixers, loss).
    pub forward_ms: f64,
    /// Of which backward.
    pub backward_ms: f64,
    /// Of which clipping and Adam.
    pub optimizer_ms: f64,
    /// Model GFLOP per update (`8 x` forward multiply-adds).
    pub gflop: f64,
    /// `gflop / seconds per update`.
    pub gflop_per_s: f64,
}

/// Options of [`bench_learner`].
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// The run config (map, method, learner options).
    pub cfg: TrainConfig,
    /// Episodes per update.
    pub batch: usize,
    /// Untimed updates first.
    pub warmup: usize,
    /// Timed updates.
    pub updates: usize,
    /// Threads.
    pub threads: usize,
    /// Which backends to run (`fused`, `tch`).
    pub backends: Vec<String>,
}

/// `batch` episodes of uniform random play, seeded from `cfg.seed`'s `bench` stream.
pub fn random_episodes(
    cfg: &TrainConfig,
    make_env: &EnvFactory<'_>,
    batch: usize,
) -> Result<Vec<Episode>, EnvError> {
    let envs = (0..batch).map(make_env).collect::<Result<Vec<_>, _>>()?;
    let mut runner = Runner::new(envs)?;
    let dims = runner.dims();
    let learner = FusedLearner::new(dims, cfg).map_err(|e| EnvError::Setup(e.to_string()))?;
    let mut actor = FusedActor::new(&learner.nets, &learner.params);
    let base = stream_seed(cfg.seed, "bench");
    let seeds: Vec<u64> = (0..batch as u64).map(|k| base.wrapping_add(k)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(base);
    Ok(runner
        .run_actor(&mut actor, &seeds, Policy::EpsGreedy(1.0), &mut rng)?
        .into_iter()
        .map(|(e, _)| e)
        .collect())
}

fn summarize(
    o: &BenchOptions,
    backend: &str,
    secs: &[[f64; 3]],
    wall: f64,
    gflop: f64,
) -> LearnerBench {
    let k = secs.len().max(1) as f64;
    let mean = |j: usize| secs.iter().map(|s| s[j]).sum::<f64>() / k * 1e3;
    let per = wall / k;
    LearnerBench {
        backend: backend.into(),
        map: o.cfg.map.clone(),
        method: o.cfg.method.clone(),
        batch: o.batch,
        threads: o.threads,
        updates: secs.len(),
        ms_per_update: per * 1e3,
        forward_ms: mean(0),
        backward_ms: mean(1),
        optimizer_ms: mean(2),
        gflop,
        gflop_per_s: gflop / per,
    }
}

/// Runs the benchmark for each backend in `o.backends` on the same episodes.
pub fn bench_learner(
    o: &BenchOptions,
    make_env: &EnvFactory<'_>,
) -> Result<Vec<LearnerBench>, Box<dyn std::error::Error + Send + Sync>> {
    for b in &o.backends {
        match b.as_str() {
            "fused" => {}
            "tch" if cfg!(feature = "torch") => {}
            "tch" => {
                return Err(Box::new(crate::learner::LearnerError::NeedsTorch(
                    "bench learner --backend tch".into(),
                )))
            }
            other => return Err(format!("unknown backend '{other}' (fused, tch)").into()),
        }
    }
    let eps = random_episodes(&o.cfg, make_env, o.batch)?;
    let refs: Vec<&Episode> = eps.iter().collect();
    let dims = make_env(0)?.dims();
    let mut out = Vec::new();
    let macs = crate::fused::Nets::new(dims, &o.cfg)
        .map(|n| n.forward_macs(o.batch))
        .unwrap_or(0);
    let gflop = 8.0 * macs as f64 / 1e9;
    for backend in &o.backends {
        match backend.as_str() {
            "fused" => {
                let mut l = FusedLearner::new(dims, &o.cfg)?;
                l.set_threads(o.threads);
                for _ in 0..o.warmup {
                    l.train_step(&refs);
                }
                let mut secs = Vec::with_capacity(o.updates);
                let t0 = Instant::now();
                for _ in 0..o.updates {
                    l.train_step(&refs);
                    secs.push(l.last_timing);
                }
                let wall = t0.elapsed().as_secs_f64();
                out.push(summarize(o, "fused", &secs, wall, gflop));
            }
            #[cfg(feature = "torch")]
            "tch" => {
                use crate::{learner::Learner, replay::EpisodeBatch};
                tch::set_num_threads(o.threads as i32);
                tch::manual_seed(stream_seed(o.cfg.seed, "torch") as i64 & i64::MAX);
                let mut l = Learner::new(&dims, &o.cfg, tch::Device::Cpu)?;
                let batch = EpisodeBatch::from_episodes(dims, &refs, tch::Device::Cpu);
                for _ in 0..o.warmup {
                    l.train_step(&batch);
                }
                let mut secs = Vec::with_capacity(o.updates);
                let t0 = Instant::now();
                for _ in 0..o.updates {
                    secs.push(l.train_step_timed(&batch).1);
                }
                let wall = t0.elapsed().as_secs_f64();
                out.push(summarize(o, "tch", &secs, wall, gflop));
            }
            other => return Err(format!("unknown backend '{other}' (fused, tch)").into()),
        }
    }
    Ok(out)
}
