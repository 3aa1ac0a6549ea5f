//! Greedy evaluation of a trained run on a fixed seed set per laydown: win rate with a 95%
//! Wilson interval, return mean and std, timeout rate, the method's metric (COP MSE) and, for
//! COP runs on a world map, hallucinations per time step ([`hallucination`]).
//! [`diagnose`] is `cop-train diagnose-s0` (does the COP use `s0`?).

pub mod diagnose;
pub mod hallucination;

use crate::config::TrainConfig;
use crate::learner::{Learner, Nets};
use crate::runner::Runner;
use crate::seeds::episode_seed;
use crate::train::{find_checkpoint, greedy_test, EnvFactory, TrainError};
use firmware_sim::outcome::Outcome;
use serde::Serialize;
use std::path::Path;
use tch::Device;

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

/// Evaluates the run in `run_dir` on each `(laydown, env factory)` with `episodes` greedy
/// episodes from the seeds `episode_seed(seed, laydown, 0, i)`, `n_envs` worlds in parallel.
pub fn evaluate(
    run_dir: &Path,
    laydowns: &[(String, &EnvFactory<'_>)],
    episodes: usize,
    n_envs: usize,
    seed: u64,
) -> Result<Vec<LaydownEval>, TrainError> {
    let cfg = TrainConfig::load(&run_dir.join("config.toml"))?;
    let ck = find_checkpoint(run_dir).ok_or_else(|| {
        TrainError::Run(format!(
            "{}: no checkpoint (not a finished run?)",
            run_dir.display()
        ))
    })?;
    tch::set_num_threads(cfg.torch_threads as i32);
    let mut results = Vec::new();
    for (name, make) in laydowns {
        let envs = (0..n_envs.max(1))
            .map(make)
            .collect::<Result<Vec<_>, _>>()?;
        let mut runner = Runner::new(envs, Device::Cpu)?;
        let nets = Nets::new(&runner.dims(), &cfg, Device::Cpu)?;
        Learner::load_online(&nets, &ck.join("params.safetensors"))?;
        let seeds: Vec<u64> = (0..episodes as u64)
            .map(|i| episode_seed(seed, name, 0, i))
            .collect();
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
        let mut actor = crate::runner::MethodActor::new(method, runner.dims(), Device::Cpu);
        let r = greedy_test(&mut runner, &mut actor, &seeds)?;
        results.push(LaydownEval {
            laydown: name.clone(),
            outcome: r.outcome,
            metric: r.metric,
            hallucinations: probe.map(|p| p.summary()),
        });
    }
    Ok(results)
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
