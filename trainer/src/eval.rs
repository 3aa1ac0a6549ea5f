//! Greedy evaluation of a trained run on a fixed seed set per laydown: win rate with a 95%
//! Wilson interval, return mean and std, timeout rate, the method's metric (COP MSE) and, for
//! COP runs on a world map, hallucinations per time step ([`hallucination`]).
//! [`diagnose`] is `cop-train diagnose-s0` (does the COP use `s0`?).
//!
//! With the cargo feature `torch` these run the run's tch networks (any method, `--device
//! cpu|cuda`), as they always did; without it the fused networks, which load the same
//! checkpoint (one format for both learners) of a COP, QMIX or QMIX_wState run trained by
//! either learner; a run of a method only tch implements is a clear error naming the fix.

pub mod diagnose;
pub mod hallucination;

use crate::config::{DeviceChoice, TrainConfig};
use crate::learner::LearnerError;
use crate::runner::Runner;
use crate::seeds::episode_seed;
use crate::train::{find_checkpoint, greedy_test, EnvFactory, TrainError};
use firmware_sim::outcome::Outcome;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The result on one laydown.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct LaydownEval {
    /// Laydown name or file.
    pub laydown: String,
    /// How the episodes ended (the shared outcome: `episodes`, `wins`, `win_rate`,
    /// `win_rate_lo`, `win_rate_hi`, `mean_return`, `std_return`, `timeout_rate`,
    /// `mean_steps`, flattened into this record's JSON).
    #[serde(flatten)]
    pub outcome: Outcome,
    /// The method's metric (e.g. COP MSE), when it has one.
    pub metric: Option<f64>,
    /// Hallucinations within / beyond sight per alive agent step, overall and per time step
    /// (COP runs on world maps; the swarm's definition, [`hallucination`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hallucinations: Option<hallucination::HallucinationSteps>,
}

/// Which network an evaluation (or diagnosis, or export) runs: the fused one (COP, QMIX,
/// QMIX_wState; always built) or the tch one (every method; feature `torch`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EvalBackend {
    /// The fused (plain Rust) networks.
    Fused,
    /// The tch networks on a device (feature `torch`).
    Tch(DeviceChoice),
}

impl EvalBackend {
    /// The default for a run of `cfg` evaluated on `device`: with the feature `torch` the tch
    /// networks (what `eval` always ran), without it the fused ones, which need the method to
    /// be one the fused learner implements and the device to be the CPU.
    pub fn for_run(
        cfg: &TrainConfig,
        device: DeviceChoice,
        what: &str,
    ) -> Result<Self, LearnerError> {
        crate::backend::check_device(device)?;
        if cfg!(feature = "torch") {
            return Ok(EvalBackend::Tch(device));
        }
        if !crate::fused::FUSED_METHODS.contains(&cfg.method.as_str()) {
            return Err(LearnerError::NeedsTorch(format!(
                "{what} (method '{}', which only the tch learner implements)",
                cfg.method
            )));
        }
        Ok(EvalBackend::Fused)
    }
}

/// The config and checkpoint directory of the run in `run_dir`.
pub fn load_run_config(run_dir: &Path) -> Result<(TrainConfig, PathBuf), TrainError> {
    let cfg = TrainConfig::load(&run_dir.join("config.toml"))?;
    let ck = find_checkpoint(run_dir).ok_or_else(|| {
        TrainError::Run(format!(
            "{}: no checkpoint (not a finished run?)",
            run_dir.display()
        ))
    })?;
    Ok((cfg, ck))
}

/// Evaluates the run in `run_dir` on each `(laydown, env factory)` with `episodes` greedy
/// episodes from the seeds `episode_seed(seed, laydown, 0, i)`, `n_envs` worlds in parallel,
/// with the networks of [`EvalBackend::for_run`] on `device`.
pub fn evaluate(
    run_dir: &Path,
    laydowns: &[(String, &EnvFactory<'_>)],
    episodes: usize,
    n_envs: usize,
    seed: u64,
    device: DeviceChoice,
) -> Result<Vec<LaydownEval>, TrainError> {
    let (cfg, _) = load_run_config(run_dir)?;
    let what = format!("evaluating {}", run_dir.display());
    let backend = EvalBackend::for_run(&cfg, device, &what)?;
    evaluate_with(run_dir, laydowns, episodes, n_envs, seed, backend)
}

/// [`evaluate`] with the networks of `backend`.
pub fn evaluate_with(
    run_dir: &Path,
    laydowns: &[(String, &EnvFactory<'_>)],
    episodes: usize,
    n_envs: usize,
    seed: u64,
    backend: EvalBackend,
) -> Result<Vec<LaydownEval>, TrainError> {
    let (cfg, ck) = load_run_config(run_dir)?;
    let params = ck.join("params.safetensors");
    #[cfg(feature = "torch")]
    tch::set_num_threads(cfg.torch_threads as i32);
    let mut results = Vec::new();
    for (name, make) in laydowns {
        let envs = (0..n_envs.max(1))
            .map(make)
            .collect::<Result<Vec<_>, _>>()?;
        let mut runner = Runner::new(envs)?;
        let seeds: Vec<u64> = (0..episodes as u64)
            .map(|i| episode_seed(seed, name, 0, i))
            .collect();
        let (r, hallucinations) = match backend {
            EvalBackend::Fused => eval_fused(&cfg, &params, &mut runner, &seeds)?,
            #[cfg(feature = "torch")]
            EvalBackend::Tch(device) => eval_tch(&cfg, &params, &mut runner, &seeds, device)?,
            #[cfg(not(feature = "torch"))]
            EvalBackend::Tch(_) => {
                return Err(
                    LearnerError::NeedsTorch("evaluating with the tch networks".into()).into(),
                )
            }
        };
        results.push(LaydownEval {
            laydown: name.clone(),
            outcome: r.outcome,
            metric: r.metric,
            hallucinations,
        });
    }
    Ok(results)
}

type EvalOut = (
    crate::train::TestResult,
    Option<hallucination::HallucinationSteps>,
);

/// One laydown's greedy episodes with the fused networks.
fn eval_fused(
    cfg: &TrainConfig,
    params: &Path,
    runner: &mut Runner,
    seeds: &[u64],
) -> Result<EvalOut, TrainError> {
    use crate::fused::{FusedActor, FusedLearner, Nets};
    if !crate::fused::FUSED_METHODS.contains(&cfg.method.as_str()) {
        return Err(LearnerError::NeedsTorch(format!(
            "evaluating method '{}' (only the tch learner implements it)",
            cfg.method
        ))
        .into());
    }
    let fe = |e: crate::fused::FusedError| TrainError::Run(e.to_string());
    let nets = Nets::new(runner.dims(), cfg).map_err(fe)?;
    let p = FusedLearner::load_online(&nets, params).map_err(fe)?;
    let actor = FusedActor::new(&nets, &p);
    match firmware_sim::world::MapId::from_name(&cfg.map) {
        Some(map) if cfg.method == "cop" => {
            let mut probe =
                hallucination::HallucinationActor::new(actor, hallucination::UnitDims::of_map(map));
            let r = greedy_test(runner, &mut probe, seeds)?;
            Ok((r, Some(probe.summary())))
        }
        _ => {
            let mut actor = actor;
            Ok((greedy_test(runner, &mut actor, seeds)?, None))
        }
    }
}

/// One laydown's greedy episodes with the tch networks on `device`.
#[cfg(feature = "torch")]
fn eval_tch(
    cfg: &TrainConfig,
    params: &Path,
    runner: &mut Runner,
    seeds: &[u64],
    device: DeviceChoice,
) -> Result<EvalOut, TrainError> {
    use crate::learner::{Learner, Nets};
    let device = crate::backend::tch_device(device)?;
    let nets = Nets::new(&runner.dims(), cfg, device)?;
    Learner::load_online(&nets, params)?;
    let world = firmware_sim::world::MapId::from_name(&cfg.map);
    let probe = match world {
        Some(map) if cfg.method == "cop" => Some(hallucination::HallucinationProbe::new(
            nets.method.as_ref(),
            hallucination::UnitDims::of_map(map),
        )),
        _ => None,
    };
    let method: &dyn crate::methods::Method = match &probe {
        Some(p) => p,
        None => nets.method.as_ref(),
    };
    let mut actor = crate::runner::MethodActor::new(method, runner.dims(), device);
    let r = greedy_test(runner, &mut actor, seeds)?;
    Ok((r, probe.map(|p| p.summary())))
}

/// A markdown table of evaluation results (`metric_name` heads the metric column if any row
/// has one).
pub fn markdown_table(rows: &[LaydownEval], metric_name: &str) -> String {
    let has_metric = rows.iter().any(|r| r.metric.is_some());
    let has_h = rows.iter().any(|r| r.hallucinations.is_some());
    let mut s = String::from("| laydown | episodes | win rate (95% CI) | return | timeout rate |");
    if has_metric {
        s += &format!(" {metric_name} |");
    }
    if has_h {
        s += " halluc. within / beyond sight per agent step |";
    }
    s += "\n|---|---:|---|---|---:|";
    if has_metric {
        s += "---:|";
    }
    if has_h {
        s += "---:|";
    }
    s.push('\n');
    for r in rows {
        s += &format!(
            "| {} | {} | {:.1}% [{:.1}, {:.1}] | {:.2} +- {:.2} | {:.1}% |",
            r.laydown,
            r.outcome.episodes,
            100.0 * r.outcome.win_rate,
            100.0 * r.outcome.win_rate_lo,
            100.0 * r.outcome.win_rate_hi,
            r.outcome.mean_return,
            r.outcome.std_return,
            100.0 * r.outcome.timeout_rate
        );
        if has_metric {
            s += &match r.metric {
                Some(m) => format!(" {m:.4} |"),
                None => " - |".into(),
            };
        }
        if has_h {
            s += &match &r.hallucinations {
                Some(h) => format!(
                    " {:.3} / {:.3} |",
                    h.within_sight_per_agent_step, h.beyond_sight_per_agent_step
                ),
                None => " - |".into(),
            };
        }
        s.push('\n');
    }
    s
}
