//! Methods: what the agent network sees, computes and sends. A method is a parameter of the
//! one learner ([`crate::learner::Learner`]); the learner, replay, runner, mixer and loss are
//! shared.
//!
//! # Adding a method
//! 1. Write `methods/NAME.rs` with a type implementing [`Method`]: `initial_carry` (the
//!    recurrent state at t = 0, e.g. `h_0 = mlp(s0)` for COP), `step` (one time step for all
//!    agents of all episodes in the batch: `[B, N, ...]` inputs, Q values `[B, N, A]` out, the new
//!    carry, and any tensors the auxiliary losses need), optionally `aux_losses` (added to the TD
//!    loss, already weighted) and `step_metric` (e.g. the COP MSE reported by `eval`).
//! 2. Add its name to [`METHODS`] and a match arm in [`build`].
//!
//! Messages between agents live inside `step`: it sees every agent of a world at once, so a
//! method keeps last step's outgoing messages in its carry and masks the inbox by radio range
//! from [`StepInputs::pos`].

//!
//! The [`Method`] trait and every method's tch network need the cargo feature `torch`; without
//! it this module holds the registry ([`METHODS`]) and the COP's runtime spec
//! ([`cop::cop_spec`]), which the fused learner and the export read.

pub mod cop;
#[cfg(feature = "torch")]
pub mod masia;
#[cfg(feature = "torch")]
pub mod ndq;
#[cfg(feature = "torch")]
pub mod qmix;
#[cfg(feature = "torch")]
pub mod qmix_att;
#[cfg(feature = "torch")]
pub mod qmix_wstate;
#[cfg(feature = "torch")]
pub mod tarmac;

#[cfg(feature = "torch")]
use crate::{config::TrainConfig, env::EnvDims, replay::EpisodeBatch};
#[cfg(feature = "torch")]
use tch::{nn, Kind, Tensor};

/// Method names [`build`] knows.
pub const METHODS: &[&str] = &[
    "qmix",
    "cop",
    "qmix-wstate",
    "qmix-wstate-s0",
    "qmix-wstate-st",
    "qmix-att",
    "tarmac",
    "ndq",
    "masia",
];

/// Errors of building a method.
#[derive(Debug, thiserror::Error)]
pub enum MethodError {
    /// No method has this name.
    #[error("unknown method '{0}' (known: {known})", known = METHODS.join(", "))]
    Unknown(String),
    /// The method cannot be built for this environment or config.
    #[error("method setup: {0}")]
    Setup(String),
}

#[cfg(feature = "torch")]
/// Everything a method may read at one time step, for `B` episodes (worlds) at once.
#[derive(Debug)]
pub struct StepInputs {
    /// Observations `[B, N, O]`.
    pub obs: Tensor,
    /// One-hot of each agent's previous action `[B, N, A]` (all zero at t = 0).
    pub last_action: Tensor,
    /// Available actions `[B, N, A]` (bool).
    pub avail: Tensor,
    /// Global state `[B, S]` (training-time information: only oracle baselines may use it).
    pub state: Tensor,
    /// True egocentric state `[B, N, E]` (a loss target, never an input of a deployed method).
    pub ego: Tensor,
    /// Visibility of unit slots `[B, N, U]` (float 0/1).
    pub vis: Tensor,
    /// Agent positions `[B, N, 2]` (for radio-range inbox masks).
    pub pos: Tensor,
    /// Alive agents `[B, N]` (float 0/1).
    pub alive: Tensor,
    /// Time step index.
    pub t: i64,
}

#[cfg(feature = "torch")]
impl StepInputs {
    /// The inputs of step `t` of a replay batch.
    pub fn from_batch(batch: &EpisodeBatch, t: i64) -> Self {
        let a = batch.dims.n_actions as i64;
        let last_action = if t == 0 {
            Tensor::zeros(
                [batch.b, batch.dims.n_agents as i64, a],
                (Kind::Float, batch.obs.device()),
            )
        } else {
            batch
                .actions
                .select(1, t - 1)
                .one_hot(a)
                .to_kind(Kind::Float)
        };
        StepInputs {
            obs: batch.obs.select(1, t),
            last_action,
            avail: batch.avail.select(1, t),
            state: batch.state.select(1, t),
            ego: batch.ego.select(1, t),
            vis: batch.vis.select(1, t),
            pos: batch.pos.select(1, t),
            alive: batch.alive.select(1, t),
            t,
        }
    }

    /// These inputs on `device`.
    pub fn to_device(&self, device: tch::Device) -> Self {
        StepInputs {
            obs: self.obs.to_device(device),
            last_action: self.last_action.to_device(device),
            avail: self.avail.to_device(device),
            state: self.state.to_device(device),
            ego: self.ego.to_device(device),
            vis: self.vis.to_device(device),
            pos: self.pos.to_device(device),
            alive: self.alive.to_device(device),
            t: self.t,
        }
    }
}

#[cfg(feature = "torch")]
/// What a method returns for one step.
#[derive(Debug)]
pub struct MethodStep {
    /// Per-agent Q values `[B, N, A]`.
    pub q: Tensor,
    /// The recurrent carry for the next step (method-defined: hidden states, last messages...).
    pub carry: Vec<Tensor>,
    /// Tensors kept for [`Method::aux_losses`] (method-defined; empty for plain QMIX).
    pub aux: Vec<Tensor>,
}

#[cfg(feature = "torch")]
/// A method: the agent network (and optionally its communication and auxiliary losses).
///
/// Implementations create their parameters under the `nn::Path` given to [`build`], so the
/// learner's optimiser, target copy and checkpoints cover them without further code.
pub trait Method {
    /// Registry name.
    fn name(&self) -> &'static str;
    /// The carry at t = 0 for `B` episodes; `ego_s0` is `[B, N, E]`.
    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor>;
    /// One time step for all agents of all `B` episodes.
    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep;
    /// Weighted auxiliary losses over a training unroll (`aux[t]` is step t's
    /// [`MethodStep::aux`]), named for logging. Default: none.
    fn aux_losses(
        &self,
        _aux: &[Vec<Tensor>],
        _batch: &EpisodeBatch,
    ) -> Vec<(&'static str, Tensor)> {
        Vec::new()
    }
    /// A per-step quality metric as `(sum, count)` for evaluation, e.g. the COP's squared error
    /// against the true ego state over alive agents. Default: none.
    fn step_metric(&self, _out: &MethodStep, _inp: &StepInputs) -> Option<(f64, f64)> {
        None
    }
}

#[cfg(feature = "torch")]
/// Builds method `name` with its parameters under `p`.
pub fn build(
    name: &str,
    p: &nn::Path,
    dims: &EnvDims,
    cfg: &TrainConfig,
) -> Result<Box<dyn Method>, MethodError> {
    match name {
        "qmix" => Ok(Box::new(qmix::RnnAgent::new(p, dims, &cfg.agent))),
        "cop" => Ok(Box::new(cop::CopAgent::new(p, dims, cfg)?)),
        // Baselines (docs/BASELINES.md); `qmix-wstate` takes `[qmix_wstate] state`, the
        // suffixed names fix it (and so name it in run.json).
        "qmix-wstate" => Ok(Box::new(qmix_wstate::QmixWStateAgent::new(
            p,
            dims,
            cfg,
            cfg.qmix_wstate.state,
        ))),
        "qmix-wstate-s0" => Ok(Box::new(qmix_wstate::QmixWStateAgent::new(
            p,
            dims,
            cfg,
            crate::config::WStateKind::S0,
        ))),
        "qmix-wstate-st" => Ok(Box::new(qmix_wstate::QmixWStateAgent::new(
            p,
            dims,
            cfg,
            crate::config::WStateKind::St,
        ))),
        "qmix-att" => Ok(Box::new(qmix_att::QmixAttAgent::new(p, dims, cfg)?)),
        "tarmac" => Ok(Box::new(tarmac::TarmacAgent::new(p, dims, cfg)?)),
        "ndq" => Ok(Box::new(ndq::NdqAgent::new(p, dims, cfg)?)),
        "masia" => Ok(Box::new(masia::MasiaAgent::new(p, dims, cfg)?)),
        other => Err(MethodError::Unknown(other.into())),
    }
}

#[cfg(feature = "torch")]
/// A linear layer with PyTorch's `nn.Linear` initialisation (weights and bias uniform in
/// `+-1/sqrt(fan_in)`). tch's default (Kaiming uniform, `+-sqrt(6/fan_in)`) is about 2.4x wider
/// per layer, which starts QMIX's mixer at |Q_tot| of tens and, with timeout bootstrapping,
/// never lets it come down: every network of the learner uses this instead.
pub fn linear(p: nn::Path, fan_in: i64, fan_out: i64) -> nn::Linear {
    let k = 1.0 / (fan_in as f64).sqrt();
    let init = nn::Init::Uniform { lo: -k, up: k };
    nn::linear(
        p,
        fan_in,
        fan_out,
        nn::LinearConfig {
            ws_init: init,
            bs_init: Some(init),
            bias: true,
        },
    )
}

#[cfg(feature = "torch")]
/// A GRU cell with PyTorch `GRUCell` semantics and initialisation (uniform in
/// `+-1/sqrt(hidden)`), for methods to share.
#[derive(Debug)]
pub struct GruCell {
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
}

#[cfg(feature = "torch")]
impl GruCell {
    /// A cell from `input` to `hidden` features under `p`.
    pub fn new(p: &nn::Path, input: i64, hidden: i64) -> Self {
        let k = 1.0 / (hidden as f64).sqrt();
        let init = nn::Init::Uniform { lo: -k, up: k };
        GruCell {
            w_ih: p.var("w_ih", &[3 * hidden, input], init),
            w_hh: p.var("w_hh", &[3 * hidden, hidden], init),
            b_ih: p.var("b_ih", &[3 * hidden], init),
            b_hh: p.var("b_hh", &[3 * hidden], init),
        }
    }

    /// `h' = GRUCell(x, h)` for `x: [R, input]`, `h: [R, hidden]`.
    pub fn forward(&self, x: &Tensor, h: &Tensor) -> Tensor {
        x.gru_cell(
            h,
            &self.w_ih,
            &self.w_hh,
            Some(&self.b_ih),
            Some(&self.b_hh),
        )
    }
}
