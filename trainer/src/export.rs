//! Export of a trained COP run to the runtime's model file, and the world harness that checks
//! the exported model against the float one.
//!
//! `cop-train export --run DIR --out MODEL.cop`:
//! 1. loads the run's config and checkpoint (online parameters), builds the runtime [`Spec`]
//!    from the world's ego layout ([`cop_spec`]) with the learned message clips
//!    `c_k = softplus(msg_clip_raw_k)`;
//! 2. maps the tch parameters to [`FloatWeights`] ([`float_weights`]: tch `Linear` weights are
//!    `[out, in]` row-major like the runtime's; GRU `w_ih`/`w_hh` rows are gates r, z, n in both);
//! 3. calibrates the integer path's activation ranges with the runtime's float reference on
//!    greedy episodes in the world on the run's training laydown ([`calibrate_in_world`]);
//! 4. quantizes (`runtime::host::export_model`, int8 `Int8V1`), validates the bytes with
//!    `Model::new_checked`, writes `MODEL.cop.tmp` and renames it over `MODEL.cop`;
//! 5. measures greedy-action agreement of the quantized runtime agents with the float agents
//!    ([`parity_in_world`]).
//!
//! Teams run through the one episode harness, `firmware_sim::harness` (the swarm's): a
//! [`Harness`] holds a world and an ideal radio (range `cop.comm_range`, latency 1), and
//! [`run_episode`] steps a [`Team`] there; a message sent at step t is in the receivers' inbox
//! at t + 1, exactly the inbox the trainer's COP method attends over. The parity check runs
//! the quantized team in lockstep beside the float team (each hearing its own messages) as
//! one harness team.

use crate::config::{ConfigError, TrainConfig};
use crate::env::EnvDims;
use crate::gptq::Grams;
use crate::learner::{Learner, LearnerError, Nets};
use crate::methods::cop::cop_spec;
use crate::methods::{Method, MethodError, StepInputs};
use crate::runner::greedy_action;
use crate::seeds::episode_seed;
use firmware_sim::env::{Env, EnvError};
use firmware_sim::harness::{self, EpisodeEnd, StepIo};
use firmware_sim::laydown::{Laydown, LaydownError};
use firmware_sim::radio::{Profile, Radio, RadioConfig, RadioError};
use firmware_sim::world::{MapId, World, WorldConfig};
use rayon::prelude::*;
use runtime::agent::{Agent, AgentError, Inbox, Received};
use runtime::codec::{self, CodecError};
use runtime::host::{
    export_model, export_model_with, Calibration, FakeQuant, FloatAgent, FloatLayer, FloatWeights,
};
use runtime::model::{Model, ModelError, WriteError};
use runtime::spec::{ActPoint, Layer, Spec, SpecError};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tch::{Device, Kind, Tensor};

/// Errors of exporting or of the world harness.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The run directory is not a usable COP run.
    #[error("{0}")]
    Run(String),
    /// The run's `config.toml` could not be loaded (the error names the file).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The networks could not be built or loaded.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// The method could not be built (spec from the world layout).
    #[error(transparent)]
    Method(#[from] MethodError),
    /// A parameter is missing or has the wrong shape for the spec.
    #[error("parameter {name}: {why}")]
    Param {
        /// Parameter name.
        name: String,
        /// What is wrong.
        why: String,
    },
    /// The learned clips do not fit the runtime's clip table.
    #[error("runtime model: {got} message clips, the runtime holds at most {max}")]
    TooManyClips {
        /// Clips given.
        got: usize,
        /// The runtime's capacity (`MAX_MSG_ELEMS`).
        max: usize,
    },
    /// The runtime rejected the spec (`Spec::validate`).
    #[error("runtime spec")]
    Spec(#[from] SpecError),
    /// The runtime's model writer failed.
    #[error("runtime model writer")]
    Write(#[from] WriteError),
    /// The runtime's validating parser rejected the model.
    #[error("runtime model")]
    Model(#[from] ModelError),
    /// The runtime agent failed to be created or to step.
    #[error("runtime agent")]
    Agent(#[from] AgentError),
    /// The runtime message codec refused a message (element or payload count).
    #[error("runtime message codec")]
    Codec(#[from] CodecError),
    /// The laydown did not resolve.
    #[error("world: laydown")]
    Laydown(#[from] LaydownError),
    /// The world environment could not be built or reset.
    #[error("world: environment")]
    Env(#[from] EnvError),
    /// The radio could not be built or stepped.
    #[error("world: radio")]
    Radio(#[from] RadioError),
    /// File I/O.
    #[error("{path}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

fn tensor_f32(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(
        t.detach()
            .to_kind(Kind::Float)
            .to_device(Device::Cpu)
            .flatten(0, -1),
    )
    .expect("f32 tensor to host")
}

/// The message clips `c_k = softplus(raw_k)` of a COP parameter set (the exact f32 values the
/// training forward pass used).
pub fn learned_clips(
    params: &HashMap<String, Tensor>,
    prefix: &str,
) -> Result<Vec<f32>, ExportError> {
    let name = format!("{prefix}msg_clip_raw");
    let raw = params.get(&name).ok_or(ExportError::Param {
        name,
        why: "missing".into(),
    })?;
    Ok(tensor_f32(&tch::no_grad(|| raw.softplus())))
}

/// Maps COP parameters (names as in [`crate::methods::cop::CopAgent`], under `prefix`, e.g.
/// `"agent."`) to the runtime's float weights for `spec`, checking every shape.
pub fn float_weights(
    params: &HashMap<String, Tensor>,
    prefix: &str,
    spec: &Spec,
) -> Result<FloatWeights, ExportError> {
    let get = |n: &str, rows: usize, cols: Option<usize>| -> Result<Vec<f32>, ExportError> {
        let name = format!("{prefix}{n}");
        let t = params.get(&name).ok_or_else(|| ExportError::Param {
            name: name.clone(),
            why: "missing".into(),
        })?;
        let want: Vec<i64> = match cols {
            Some(c) => vec![rows as i64, c as i64],
            None => vec![rows as i64],
        };
        if t.size() != want {
            return Err(ExportError::Param {
                name,
                why: format!("shape {:?}, spec wants {want:?}", t.size()),
            });
        }
        Ok(tensor_f32(t))
    };
    let mut layers = Vec::with_capacity(Layer::COUNT);
    for (layer, rows, cols) in spec.layers() {
        let (w, b) = match layer {
            Layer::LopEnc1 => ("lop_e1.weight", Some("lop_e1.bias")),
            Layer::LopEnc2 => ("lop_e2.weight", Some("lop_e2.bias")),
            Layer::LopDec1 => ("lop_d1.weight", Some("lop_d1.bias")),
            Layer::LopDec2 => ("lop_d2.weight", Some("lop_d2.bias")),
            Layer::Q1 => ("q1.weight", Some("q1.bias")),
            Layer::Q2 => ("q2.weight", Some("q2.bias")),
            Layer::AttQ => ("att_q.weight", None),
            Layer::AttK => ("att_k.weight", None),
            Layer::AttV => ("att_v.weight", None),
            // PyTorch GRUCell rows are gates (r, z, n), the runtime's order.
            Layer::GruIh => ("gru.w_ih", Some("gru.b_ih")),
            Layer::GruHh => ("gru.w_hh", Some("gru.b_hh")),
            Layer::Init => ("init.weight", Some("init.bias")),
            Layer::StateDec => ("state_dec.weight", Some("state_dec.bias")),
            Layer::MsgEnc => ("msg.weight", Some("msg.bias")),
        };
        let w = get(w, rows, Some(cols))?;
        let b = match b {
            Some(b) => get(b, rows, None)?,
            None => vec![0.0; rows],
        };
        layers.push(FloatLayer { rows, cols, w, b });
    }
    Ok(FloatWeights { layers })
}

/// `spec` with its message clip table replaced by `clips`.
pub fn with_clips(spec: &Spec, clips: &[f32]) -> Result<Spec, ExportError> {
    let mut s = spec.clone();
    s.msg_clip.clear();
    for &c in clips {
        s.msg_clip.push(c).map_err(|_| ExportError::TooManyClips {
            got: clips.len(),
            max: runtime::spec::MAX_MSG_ELEMS,
        })?;
    }
    s.validate()?;
    Ok(s)
}

/// A trained COP run loaded for export: config, spec (learned clips), float weights and the
/// tch networks.
pub struct LoadedRun {
    /// The run's resolved config.
    pub cfg: TrainConfig,
    /// The map.
    pub map: MapId,
    /// The runtime spec with the learned clips.
    pub spec: Spec,
    /// The float weights in the runtime's layout.
    pub weights: FloatWeights,
    /// The tch networks (online parameters of the checkpoint).
    pub nets: Nets,
}

/// The trainer's environment dims of a world map (as `crate::sim` reports them).
pub fn world_dims(map: MapId) -> EnvDims {
    let w = World::new(WorldConfig::new(map));
    EnvDims {
        n_agents: w.n_agents(),
        n_actions: w.n_actions(),
        obs_dim: w.obs_dim(),
        state_dim: w.state_dim(),
        ego_dim: w.ego_state_dim(),
        n_units: w.n_agents() + w.n_enemies(),
        episode_limit: map.limit() as usize,
    }
}

/// Loads the online COP networks of the run in `run_dir`.
pub fn load_run(run_dir: &Path) -> Result<LoadedRun, ExportError> {
    let cfg = TrainConfig::load(&run_dir.join("config.toml"))?;
    if cfg.method != "cop" {
        return Err(ExportError::Run(format!(
            "{}: method is '{}', only cop runs export",
            run_dir.display(),
            cfg.method
        )));
    }
    let map = MapId::from_name(&cfg.map)
        .ok_or_else(|| ExportError::Run(format!("map '{}' has no world", cfg.map)))?;
    let ck = crate::train::find_checkpoint(run_dir)
        .ok_or_else(|| ExportError::Run(format!("{}: no checkpoint", run_dir.display())))?;
    // The training laydown must resolve (calibration runs on it).
    Laydown::resolve(map, &cfg.laydown)?;
    let dims = world_dims(map);
    let nets = Nets::new(&dims, &cfg, Device::Cpu)?;
    Learner::load_online(&nets, &ck.join("params.safetensors"))?;
    let (spec, weights) = spec_and_weights(&nets, map, &cfg)?;
    Ok(LoadedRun {
        cfg,
        map,
        spec,
        weights,
        nets,
    })
}

/// The spec (with learned clips) and float weights of COP networks.
pub fn spec_and_weights(
    nets: &Nets,
    map: MapId,
    cfg: &TrainConfig,
) -> Result<(Spec, FloatWeights), ExportError> {
    let params: HashMap<String, Tensor> = nets.vs.variables();
    let spec = with_clips(&cop_spec(map, cfg)?, &learned_clips(&params, "agent.")?)?;
    let weights = float_weights(&params, "agent.", &spec)?;
    Ok((spec, weights))
}

/// One world with its laydown (`firmware_sim::env::Env`, the trainer's episode seeding) and a
/// radio configuration, for running teams of agents.
pub struct Harness {
    env: Env,
    radio: Radio,
    radio_cfg: RadioConfig,
    payload_bytes: usize,
    limit: usize,
}

/// An inbox as the harness hands it to a team: `(sender, payload)` per delivered message.
pub type Msgs = Vec<(usize, Vec<u8>)>;

impl Harness {
    /// A world of `map` on `laydown`, radio range `comm_range` for payloads of
    /// `payload_bytes`.
    pub fn new(
        map: MapId,
        laydown: Arc<Laydown>,
        comm_range: f32,
        payload_bytes: usize,
    ) -> Result<Self, ExportError> {
        let radio_cfg = RadioConfig {
            range: Some(comm_range),
            ..RadioConfig::for_profile(Profile::Ideal)
        };
        let env = Env::new(WorldConfig::new(map), (*laydown).clone())?;
        let radio = Radio::new(radio_cfg.clone(), payload_bytes, env.n_agents(), 0)?;
        Ok(Harness {
            env,
            radio,
            radio_cfg,
            payload_bytes,
            limit: map.limit() as usize,
        })
    }

    /// The world.
    pub fn world(&self) -> &World {
        self.env.world()
    }

    /// A fresh radio (fault-free: the seed changes nothing).
    pub fn radio(&self) -> Result<Radio, ExportError> {
        Radio::new(
            self.radio_cfg.clone(),
            self.payload_bytes,
            self.world().n_agents(),
            0,
        )
        .map_err(ExportError::from)
    }

    /// Resets the world to episode `seed` exactly as the trainer's environments do.
    pub fn reset(&mut self, seed: u64) -> Result<(), ExportError> {
        self.env.reset(seed).map_err(ExportError::from)
    }

    /// Steps the world.
    pub fn step(&mut self, actions: &[usize]) -> firmware_sim::world::StepOutcome {
        self.env.step(actions)
    }

    /// The episode limit.
    pub fn limit(&self) -> usize {
        self.limit
    }

    /// Positions and alive flags of the agents now.
    pub fn positions(&self) -> (Vec<(f32, f32)>, Vec<bool>) {
        self.world()
            .units()
            .take(self.world().n_agents())
            .map(|u| ((u.x, u.y), u.alive))
            .unzip()
    }
}

/// Every agent's inbox in `radio` now, as `(sender, payload)` lists.
fn inboxes_of(radio: &Radio, n: usize) -> Vec<Msgs> {
    (0..n)
        .map(|i| {
            radio
                .inbox(i)
                .map(|d| (d.sender, d.payload.to_vec()))
                .collect()
        })
        .collect()
}

/// A team of agents controlled together, handed its inboxes as [`Msgs`]: one action and one
/// payload per agent per step. It runs in the world through the one episode harness,
/// [`firmware_sim::harness`] ([`run_episode`] adapts it with [`AsHarnessTeam`]).
pub trait Team {
    /// Starts an episode in `world` (after its reset).
    fn reset(&mut self, world: &World) -> Result<(), ExportError>;
    /// Actions and payloads of step `t` given each agent's inbox.
    fn act(
        &mut self,
        world: &World,
        t: usize,
        inboxes: &[Msgs],
    ) -> Result<(Vec<usize>, Vec<Vec<u8>>), ExportError>;
}

/// A team whose agents expose the Q-values of their last step (for parity checks).
pub trait QTeam: Team {
    /// Q-values of agent `i` at the last step.
    fn q(&self, i: usize) -> &[f32];
}

impl QTeam for FloatTeam<'_> {
    fn q(&self, i: usize) -> &[f32] {
        &self.last_q[i]
    }
}

impl QTeam for QuantTeam<'_, '_> {
    fn q(&self, i: usize) -> &[f32] {
        self.agents[i].q_values()
    }
}

fn observe(world: &World, i: usize, obs: &mut Vec<f32>, avail: &mut Vec<bool>) {
    obs.resize(world.obs_dim(), 0.0);
    avail.resize(world.n_actions(), false);
    world.obs_into(i, obs);
    world.avail_actions_into(i, avail);
}

/// The runtime's float reference agents (`runtime::host::FloatAgent`), optionally
/// recording calibration ranges.
pub struct FloatTeam<'w> {
    spec: Spec,
    w: &'w FloatWeights,
    fq: FakeQuant,
    agents: Vec<FloatAgent<'w>>,
    /// Calibration ranges observed so far (when recording).
    pub calibration: Option<Calibration>,
    /// Second moments of every layer's inputs observed so far (when recording).
    pub grams: Option<Grams>,
    /// Q-values of the last step per agent.
    pub last_q: Vec<Vec<f32>>,
}

impl<'w> FloatTeam<'w> {
    /// A team for `spec` with weights `w`; `calibrate` records activation ranges.
    pub fn new(spec: &Spec, w: &'w FloatWeights, calibrate: bool) -> Self {
        Self::with_fake_quant(spec, w, calibrate, FakeQuant::default())
    }

    /// A team whose agents imitate the rounding steps `fq` of the deployed pipeline.
    pub fn with_fake_quant(
        spec: &Spec,
        w: &'w FloatWeights,
        calibrate: bool,
        fq: FakeQuant,
    ) -> Self {
        FloatTeam {
            spec: spec.clone(),
            w,
            fq,
            agents: Vec::new(),
            calibration: calibrate.then(Calibration::default),
            grams: calibrate.then(Grams::default),
            last_q: Vec::new(),
        }
    }
}

impl Team for FloatTeam<'_> {
    fn reset(&mut self, world: &World) -> Result<(), ExportError> {
        let (spec, w) = (&self.spec, self.w);
        self.agents = (0..world.n_agents())
            .map(|i| FloatAgent::with_fake_quant(spec, w, i, world.ego_s0(i), self.fq.clone()))
            .collect();
        if let Some(g) = self.grams.as_mut() {
            for i in 0..world.n_agents() {
                g.observe(Layer::Init, world.ego_s0(i));
            }
        }
        Ok(())
    }

    fn act(
        &mut self,
        world: &World,
        _t: usize,
        inboxes: &[Msgs],
    ) -> Result<(Vec<usize>, Vec<Vec<u8>>), ExportError> {
        let (mut obs, mut avail) = (Vec::new(), Vec::new());
        let mut actions = Vec::new();
        let mut payloads = Vec::new();
        self.last_q.clear();
        for (i, agent) in self.agents.iter_mut().enumerate() {
            observe(world, i, &mut obs, &mut avail);
            let st = agent.step(&obs, &avail, &inboxes[i]);
            if world.unit(i).alive {
                if let Some(c) = self.calibration.as_mut() {
                    c.observe(&st.acts);
                }
                if let Some(g) = self.grams.as_mut() {
                    for (l, x) in &st.inputs {
                        g.observe(*l, x);
                    }
                }
            }
            let mut p = vec![0u8; self.spec.msg_bytes as usize];
            codec::encode(&st.msg, &self.spec.msg_clip, self.spec.msg_bits, &mut p)?;
            actions.push(st.action);
            payloads.push(p);
            self.last_q.push(st.q);
        }
        Ok((actions, payloads))
    }
}

/// The deployed runtime agents (quantized model).
pub struct QuantTeam<'m, 'a> {
    model: &'m Model<'a>,
    agents: Vec<Agent<'m, 'a>>,
}

impl<'m, 'a> QuantTeam<'m, 'a> {
    /// A team running `model`.
    pub fn new(model: &'m Model<'a>) -> Self {
        QuantTeam {
            model,
            agents: Vec::new(),
        }
    }

    /// The runtime agents (for Q-values and COPs).
    pub fn agents(&self) -> &[Agent<'m, 'a>] {
        &self.agents
    }
}

impl Team for QuantTeam<'_, '_> {
    fn reset(&mut self, world: &World) -> Result<(), ExportError> {
        let m = self.model;
        self.agents = (0..world.n_agents())
            .map(|i| Agent::new(m, i, world.ego_s0(i)).map_err(ExportError::from))
            .collect::<Result<_, _>>()?;
        Ok(())
    }

    fn act(
        &mut self,
        world: &World,
        _t: usize,
        inboxes: &[Msgs],
    ) -> Result<(Vec<usize>, Vec<Vec<u8>>), ExportError> {
        let (mut obs, mut avail) = (Vec::new(), Vec::new());
        let mut actions = Vec::new();
        let mut payloads = Vec::new();
        for (i, agent) in self.agents.iter_mut().enumerate() {
            observe(world, i, &mut obs, &mut avail);
            let mut inbox = Inbox::new();
            for (s, p) in &inboxes[i] {
                let mut payload = heapless::Vec::new();
                for &b in p {
                    let _ = payload.push(b);
                }
                let _ = inbox.push(Received {
                    sender: *s as u8,
                    age: 1,
                    payload,
                });
            }
            let out = agent.step(&obs, &avail, &inbox)?;
            actions.push(out.action as usize);
            payloads.push(out.payload.to_vec());
        }
        Ok((actions, payloads))
    }
}

/// The trainer's tch network (any [`Method`]) driving the world, one world per call, greedy.
/// It forms its inbox itself (messages in its carry, radio-range mask from positions), so the
/// harness's inboxes are ignored; its payloads are empty.
pub struct TchTeam<'m> {
    method: &'m dyn Method,
    carry: Vec<Tensor>,
    last: Vec<Option<usize>>,
}

impl<'m> TchTeam<'m> {
    /// A team of `method`.
    pub fn new(method: &'m dyn Method) -> Self {
        TchTeam {
            method,
            carry: Vec::new(),
            last: Vec::new(),
        }
    }
}

/// The trainer's [`StepInputs`] for one world (`B = 1`) at step `t`.
pub fn world_inputs(world: &World, t: usize, last: &[Option<usize>]) -> StepInputs {
    let (n, o, a, e) = (
        world.n_agents(),
        world.obs_dim(),
        world.n_actions(),
        world.ego_state_dim(),
    );
    let nu = n + world.n_enemies();
    let (mut obs, mut avail, mut ego) = (vec![0f32; n * o], vec![false; n * a], vec![0f32; n * e]);
    for i in 0..n {
        world.obs_into(i, &mut obs[i * o..(i + 1) * o]);
        world.avail_actions_into(i, &mut avail[i * a..(i + 1) * a]);
        world.ego_state_into(i, &mut ego[i * e..(i + 1) * e]);
    }
    let mut state = vec![0f32; world.state_dim()];
    world.state_into(&mut state);
    let mut vis = vec![false; n * nu];
    world.visibility_into(&mut vis);
    let mut la = vec![0f32; n * a];
    for (i, l) in last.iter().enumerate() {
        if let Some(x) = l {
            la[i * a + x] = 1.0;
        }
    }
    let units: Vec<_> = world.units().take(n).collect();
    let pos: Vec<f32> = units.iter().flat_map(|u| [u.x, u.y]).collect();
    let alive: Vec<f32> = units.iter().map(|u| f32::from(u8::from(u.alive))).collect();
    let (n, o, a, e, nu) = (n as i64, o as i64, a as i64, e as i64, nu as i64);
    let b = |v: &[bool]| Tensor::from_slice(&v.iter().map(|&x| u8::from(x)).collect::<Vec<u8>>());
    StepInputs {
        obs: Tensor::from_slice(&obs).reshape([1, n, o]),
        last_action: Tensor::from_slice(&la).reshape([1, n, a]),
        avail: b(&avail).reshape([1, n, a]).to_kind(Kind::Bool),
        state: Tensor::from_slice(&state).reshape([1, -1]),
        ego: Tensor::from_slice(&ego).reshape([1, n, e]),
        vis: b(&vis).reshape([1, n, nu]).to_kind(Kind::Float),
        pos: Tensor::from_slice(&pos).reshape([1, n, 2]),
        alive: Tensor::from_slice(&alive).reshape([1, n]),
        t: t as i64,
    }
}

impl Team for TchTeam<'_> {
    fn reset(&mut self, world: &World) -> Result<(), ExportError> {
        let (n, e) = (world.n_agents(), world.ego_state_dim());
        let s0: Vec<f32> = (0..n).flat_map(|i| world.ego_s0(i).to_vec()).collect();
        let s0 = Tensor::from_slice(&s0).reshape([1, n as i64, e as i64]);
        self.carry = tch::no_grad(|| self.method.initial_carry(&s0));
        self.last = vec![None; n];
        Ok(())
    }

    fn act(
        &mut self,
        world: &World,
        t: usize,
        _inboxes: &[Msgs],
    ) -> Result<(Vec<usize>, Vec<Vec<u8>>), ExportError> {
        let inp = world_inputs(world, t, &self.last);
        let out = tch::no_grad(|| self.method.step(&inp, &self.carry));
        let q = tensor_f32(&out.q);
        self.carry = out.carry;
        let (n, a) = (world.n_agents(), world.n_actions());
        let mut avail = vec![false; a];
        let mut actions = Vec::with_capacity(n);
        for i in 0..n {
            world.avail_actions_into(i, &mut avail);
            let act = greedy_action(&q[i * a..(i + 1) * a], &avail).unwrap_or(0);
            actions.push(act);
            self.last[i] = Some(act);
        }
        Ok((actions, vec![Vec::new(); n]))
    }
}

/// A [`Team`] as a [`firmware_sim::harness::Team`]: each step it reads every agent's inbox
/// from the harness's radio.
pub struct AsHarnessTeam<'t, 'u>(pub &'t mut (dyn Team + 'u));

impl harness::Team for AsHarnessTeam<'_, '_> {
    type Error = ExportError;

    fn reset(&mut self, env: &Env) -> Result<(), ExportError> {
        self.0.reset(env.world())
    }

    fn act(
        &mut self,
        io: &StepIo<'_>,
        actions: &mut [usize],
        payloads: &mut [Vec<u8>],
    ) -> Result<(), ExportError> {
        let inboxes = inboxes_of(io.radio, io.alive.len());
        let (a, p) = self.0.act(io.env.world(), io.t as usize, &inboxes)?;
        actions.copy_from_slice(&a);
        for (dst, src) in payloads.iter_mut().zip(p) {
            *dst = src;
        }
        Ok(())
    }
}

/// Runs episode `seed` with `team` in the harness's world and radio (the one episode harness,
/// [`firmware_sim::harness::run_episode`]; the ideal radio's seed changes nothing).
pub fn run_episode(
    h: &mut Harness,
    team: &mut dyn Team,
    seed: u64,
) -> Result<EpisodeEnd, ExportError> {
    harness::run_episode(&mut h.env, &mut h.radio, &mut AsHarnessTeam(team), seed, 0)
}

/// Episode seeds of a named stream (`episode_seed(seed, stream, 0, i)`).
pub fn seeds(seed: u64, stream: &str, episodes: usize) -> Vec<u64> {
    (0..episodes as u64)
        .map(|i| episode_seed(seed, stream, 0, i))
        .collect()
}

/// Calibrates the integer-path activation ranges with the float reference agents on greedy
/// episodes (alive agents' steps only).
pub fn calibrate_in_world(
    spec: &Spec,
    w: &FloatWeights,
    map: MapId,
    laydown: Arc<Laydown>,
    comm_range: f32,
    episode_seeds: &[u64],
) -> Result<Calibration, ExportError> {
    Ok(record_in_world(spec, w, map, laydown, comm_range, episode_seeds)?.0)
}

/// [`calibrate_in_world`] that also returns the second moments of every layer's inputs on
/// the same steps (for [`crate::gptq`]).
pub fn record_in_world(
    spec: &Spec,
    w: &FloatWeights,
    map: MapId,
    laydown: Arc<Laydown>,
    comm_range: f32,
    episode_seeds: &[u64],
) -> Result<(Calibration, Grams), ExportError> {
    let parts: Vec<(Calibration, Grams)> = episode_seeds
        .par_iter()
        .map(|&s| {
            let mut h = Harness::new(map, laydown.clone(), comm_range, spec.msg_bytes as usize)?;
            let mut team = FloatTeam::new(spec, w, true);
            run_episode(&mut h, &mut team, s)?;
            Ok((
                team.calibration.unwrap_or_default(),
                team.grams.unwrap_or_default(),
            ))
        })
        .collect::<Result<_, ExportError>>()?;
    let mut cal = Calibration::default();
    let mut grams = Grams::default();
    for (p, g) in parts {
        for (r, q) in cal.ranges.iter_mut().zip(&p.ranges) {
            r.0 = r.0.min(q.0);
            r.1 = r.1.max(q.1);
        }
        grams.merge(&g);
    }
    Ok((cal, grams))
}

/// Greedy-action agreement of the quantized runtime agents with the float agents.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Parity {
    /// Alive-agent steps compared.
    pub steps: u64,
    /// Steps where the runtime agent picked the float agent's action.
    pub agree: u64,
    /// Mean |Q_quant - Q_float| over compared steps and actions.
    pub mean_abs_q_err: f64,
    /// Episodes.
    pub episodes: usize,
    /// Compared steps where the float agent's best available action leads the second best by
    /// at least [`DECISIVE_GAP`] (or is the only one available).
    pub decisive_steps: u64,
    /// Of those, steps where the runtime agent agreed.
    pub decisive_agree: u64,
}

/// Q-value lead of the float agent's greedy action that makes a step "decisive" in [`Parity`].
pub const DECISIVE_GAP: f32 = 0.05;

/// The lead of the best available Q value over the second best (infinite with one action).
pub fn q_gap(q: &[f32], avail: &[bool]) -> f32 {
    let mut v: Vec<f32> = q
        .iter()
        .zip(avail)
        .filter(|(_, &a)| a)
        .map(|(&x, _)| x)
        .collect();
    v.sort_by(|a, b| b.total_cmp(a));
    if v.len() < 2 {
        f32::INFINITY
    } else {
        v[0] - v[1]
    }
}

impl Parity {
    /// `decisive_agree / decisive_steps`.
    pub fn decisive_share(&self) -> f64 {
        self.decisive_agree as f64 / self.decisive_steps.max(1) as f64
    }

    /// `agree / steps`.
    pub fn share(&self) -> f64 {
        self.agree as f64 / self.steps.max(1) as f64
    }
    fn add(&mut self, o: &Parity) {
        self.steps += o.steps;
        self.agree += o.agree;
        self.mean_abs_q_err += o.mean_abs_q_err;
        self.episodes += o.episodes;
        self.decisive_steps += o.decisive_steps;
        self.decisive_agree += o.decisive_agree;
    }
}

/// Runs the float agents in the world (they choose the actions) and, on the same
/// observations, the quantized runtime agents with their own real inboxes (their own payloads
/// through a second radio); counts greedy-action agreement over alive agents.
pub fn parity_in_world(
    spec: &Spec,
    w: &FloatWeights,
    model_bytes: &[u8],
    map: MapId,
    laydown: Arc<Laydown>,
    comm_range: f32,
    episode_seeds: &[u64],
) -> Result<Parity, ExportError> {
    let model = Model::new_checked(model_bytes)?;
    agreement_in_world(
        spec,
        w,
        || QuantTeam::new(&model),
        map,
        laydown,
        comm_range,
        episode_seeds,
    )
}

/// The float team driving the world with a candidate team in lockstep beside it: both see the
/// same world every step (the float team's actions move it), each hears its own team's messages
/// (the candidate over its own radio, stepped with the same positions), and the candidate's
/// actions and Q-values are compared with the float team's on alive agents.
struct Lockstep<'w, T> {
    float: FloatTeam<'w>,
    cand: T,
    cand_radio: Radio,
    parity: Parity,
    qerr: f64,
}

impl<T: QTeam> harness::Team for Lockstep<'_, T> {
    type Error = ExportError;

    fn reset(&mut self, env: &Env) -> Result<(), ExportError> {
        self.cand_radio.reset(0);
        self.float.reset(env.world())?;
        self.cand.reset(env.world())
    }

    fn act(
        &mut self,
        io: &StepIo<'_>,
        actions: &mut [usize],
        payloads: &mut [Vec<u8>],
    ) -> Result<(), ExportError> {
        let (world, t, n) = (io.env.world(), io.t as usize, io.alive.len());
        let (fa, fp) = self.float.act(world, t, &inboxes_of(io.radio, n))?;
        let (qa, qp) = self.cand.act(world, t, &inboxes_of(&self.cand_radio, n))?;
        let p = &mut self.parity;
        let mut avail = vec![false; world.n_actions()];
        for i in (0..n).filter(|&i| io.alive[i]) {
            p.steps += 1;
            p.agree += u64::from(fa[i] == qa[i]);
            world.avail_actions_into(i, &mut avail);
            if q_gap(&self.float.last_q[i], &avail) >= DECISIVE_GAP {
                p.decisive_steps += 1;
                p.decisive_agree += u64::from(fa[i] == qa[i]);
            }
            let qq = self.cand.q(i);
            self.qerr += self.float.last_q[i]
                .iter()
                .zip(qq)
                .map(|(a, b)| f64::from((a - b).abs()))
                .sum::<f64>()
                / qq.len() as f64;
        }
        // The candidate's messages go out over its own radio, as the harness sends the float
        // team's: alive senders with a payload, this step's positions.
        let units: Vec<_> = world.units().take(n).collect();
        let pos: Vec<(f32, f32)> = units.iter().map(|u| (u.x, u.y)).collect();
        let out: Vec<Option<&[u8]>> = qp
            .iter()
            .zip(io.alive)
            .map(|(p, &a)| (a && !p.is_empty()).then_some(p.as_slice()))
            .collect();
        self.cand_radio.step(io.t, &pos, io.alive, &out)?;
        actions.copy_from_slice(&fa);
        for (dst, src) in payloads.iter_mut().zip(fp) {
            *dst = src;
        }
        Ok(())
    }
}

/// Like [`parity_in_world`] with any candidate team (made fresh per episode by `make`) in
/// place of the quantized runtime agents.
pub fn agreement_in_world<T: QTeam>(
    spec: &Spec,
    w: &FloatWeights,
    make: impl Fn() -> T + Sync,
    map: MapId,
    laydown: Arc<Laydown>,
    comm_range: f32,
    episode_seeds: &[u64],
) -> Result<Parity, ExportError> {
    let parts: Vec<Parity> = episode_seeds
        .par_iter()
        .map(|&seed| {
            let mut h = Harness::new(map, laydown.clone(), comm_range, spec.msg_bytes as usize)?;
            let mut lock = Lockstep {
                float: FloatTeam::new(spec, w, false),
                cand: make(),
                cand_radio: h.radio()?,
                parity: Parity {
                    episodes: 1,
                    ..Parity::default()
                },
                qerr: 0.0,
            };
            harness::run_episode(&mut h.env, &mut h.radio, &mut lock, seed, 0)?;
            let mut p = lock.parity;
            p.mean_abs_q_err = lock.qerr;
            Ok(p)
        })
        .collect::<Result<_, ExportError>>()?;
    let mut total = Parity::default();
    for p in &parts {
        total.add(p);
    }
    total.mean_abs_q_err /= total.steps.max(1) as f64;
    Ok(total)
}

/// Where the float-vs-quantized disagreement comes from: the agreement of float agents that
/// imitate one rounding step of the deployed pipeline at a time (and all of them together),
/// each against the plain float agents on the same episodes as [`parity_in_world`].
///
/// `rounded` holds the float values of the exported int8 weights (see [`build_model_gptq`];
/// `w.int8_rounded()` for round-to-nearest).
#[allow(clippy::too_many_arguments)]
pub fn parity_attribution(
    spec: &Spec,
    w: &FloatWeights,
    rounded: &FloatWeights,
    cal: &Calibration,
    map: MapId,
    laydown: Arc<Laydown>,
    comm_range: f32,
    episode_seeds: &[u64],
) -> Result<Vec<(String, Parity)>, ExportError> {
    let wq = rounded;
    let per_layer: Vec<(Layer, FloatWeights)> = Layer::ALL
        .iter()
        .map(|&l| {
            let mut one = w.clone();
            one.layers[l as usize] = rounded.layers[l as usize].clone();
            (l, one)
        })
        .collect();
    let mut variants: Vec<(String, &FloatWeights, FakeQuant)> = vec![
        ("int8 weights".into(), wq, FakeQuant::default()),
        (
            "hybrid-layer inputs".into(),
            w,
            FakeQuant {
                hybrid_inputs: true,
                ..FakeQuant::default()
            },
        ),
        (
            "runtime exp/sigmoid/tanh".into(),
            w,
            FakeQuant {
                runtime_math: true,
                ..FakeQuant::default()
            },
        ),
    ];
    for (l, lw) in &per_layer {
        variants.push((format!("int8 weights of {l:?}"), lw, FakeQuant::default()));
    }
    for p in ActPoint::ALL {
        variants.push((
            format!("act point {p:?}"),
            w,
            FakeQuant {
                points: vec![(p, cal.quant(p))],
                ..FakeQuant::default()
            },
        ));
    }
    variants.push(("all of the above".into(), wq, FakeQuant::all(cal)));
    variants.push((
        "all, Q head on the hybrid path (what-if)".into(),
        wq,
        FakeQuant {
            dynamic_points: vec![ActPoint::QIn, ActPoint::Q1],
            ..FakeQuant::all(cal)
        },
    ));
    variants.push((
        "all, LOP and Q head on the hybrid path (what-if)".into(),
        wq,
        FakeQuant {
            dynamic_points: ActPoint::ALL.to_vec(),
            ..FakeQuant::all(cal)
        },
    ));
    variants
        .into_iter()
        .map(|(name, vw, fq)| {
            let p = agreement_in_world(
                spec,
                w,
                || FloatTeam::with_fake_quant(spec, vw, false, fq.clone()),
                map,
                laydown.clone(),
                comm_range,
                episode_seeds,
            )?;
            Ok((name, p))
        })
        .collect()
}

/// Greedy win rate and mean return of a team made by `make` (one per episode) over the seeds.
pub fn win_rate<'t>(
    map: MapId,
    laydown: Arc<Laydown>,
    comm_range: f32,
    payload_bytes: usize,
    episode_seeds: &[u64],
    make: impl Fn() -> Box<dyn Team + 't> + Sync,
) -> Result<(f64, f64), ExportError> {
    let ends: Vec<EpisodeEnd> = episode_seeds
        .par_iter()
        .map(|&s| {
            let mut h = Harness::new(map, laydown.clone(), comm_range, payload_bytes)?;
            let mut team = make();
            run_episode(&mut h, team.as_mut(), s)
        })
        .collect::<Result<_, _>>()?;
    let n = ends.len().max(1) as f64;
    Ok((
        ends.iter().filter(|e| e.info.won).count() as f64 / n,
        ends.iter().map(|e| e.ret).sum::<f64>() / n,
    ))
}

/// Options of [`export_run`].
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Greedy calibration episodes on the training laydown. Default 64.
    pub calib_episodes: usize,
    /// Episodes of the parity check after writing. Default 50.
    pub parity_episodes: usize,
    /// Seed of the calibration and parity episode seeds. Default 7.
    pub seed: u64,
    /// Also run [`parity_attribution`] on the parity episodes. Default false.
    pub attribute: bool,
    /// Weight rounding. Default [`Rounding::Gptq`].
    pub rounding: Rounding,
}

/// How [`export_run`] rounds the weights to int8 (per-row symmetric scales either way).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum Rounding {
    /// Each weight to its nearest int8 step.
    Nearest,
    /// GPTQ on the calibration rollouts' layer inputs ([`crate::gptq`]).
    #[default]
    Gptq,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            calib_episodes: 64,
            parity_episodes: 50,
            seed: 7,
            attribute: false,
            rounding: Rounding::default(),
        }
    }
}

/// What [`export_run`] did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ExportReport {
    /// The model file written.
    pub path: PathBuf,
    /// Its size in bytes.
    pub bytes: usize,
    /// int8 weight bytes (the spec's count).
    pub weight_bytes: usize,
    /// The learned message clips.
    pub clips: Vec<f32>,
    /// Greedy-action agreement, quantized vs float.
    pub parity: Parity,
    /// With [`ExportOptions::attribute`]: [`parity_attribution`]'s rows.
    pub attribution: Vec<(String, Parity)>,
}

/// Quantizes `weights` for `spec` with `cal` and checks the bytes with the runtime's parser.
pub fn build_model(
    spec: &Spec,
    weights: &FloatWeights,
    cal: &Calibration,
) -> Result<Vec<u8>, ExportError> {
    let bytes = export_model(spec, weights, cal)?;
    Model::new_checked(&bytes)?;
    Ok(bytes)
}

/// Like [`build_model`] with the weights rounded by GPTQ on the recorded input statistics
/// `grams` ([`crate::gptq`]); also returns the float weights the int8 values stand for.
pub fn build_model_gptq(
    spec: &Spec,
    weights: &FloatWeights,
    cal: &Calibration,
    grams: &Grams,
) -> Result<(Vec<u8>, FloatWeights), ExportError> {
    let rows = crate::gptq::round_all(weights, grams);
    let bytes = export_model_with(spec, weights, cal, |l, _| rows[l as usize].clone())?;
    Model::new_checked(&bytes)?;
    Ok((bytes, crate::gptq::rounded_weights(weights, &rows)))
}

/// [`runtime::host::write_atomic`] with the export error type.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    runtime::host::write_atomic(path, bytes).map_err(|source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Exports the COP run in `run_dir` to the model file `out` (see the module docs).
pub fn export_run(
    run_dir: &Path,
    out: &Path,
    opts: &ExportOptions,
) -> Result<ExportReport, ExportError> {
    let run = load_run(run_dir)?;
    let lay = Arc::new(Laydown::resolve(run.map, &run.cfg.laydown)?);
    let range = run.cfg.cop.comm_range;
    let (cal, grams) = record_in_world(
        &run.spec,
        &run.weights,
        run.map,
        lay.clone(),
        range,
        &seeds(opts.seed, "export-calibration", opts.calib_episodes),
    )?;
    let (bytes, rounded) = match opts.rounding {
        Rounding::Nearest => (
            build_model(&run.spec, &run.weights, &cal)?,
            run.weights.int8_rounded(),
        ),
        Rounding::Gptq => build_model_gptq(&run.spec, &run.weights, &cal, &grams)?,
    };
    write_atomic(out, &bytes)?;
    let parity_seeds = seeds(opts.seed, "export-parity", opts.parity_episodes);
    let parity = parity_in_world(
        &run.spec,
        &run.weights,
        &bytes,
        run.map,
        lay.clone(),
        range,
        &parity_seeds,
    )?;
    let attribution = if opts.attribute {
        parity_attribution(
            &run.spec,
            &run.weights,
            &rounded,
            &cal,
            run.map,
            lay,
            range,
            &parity_seeds,
        )?
    } else {
        Vec::new()
    };
    Ok(ExportReport {
        path: out.to_path_buf(),
        bytes: bytes.len(),
        weight_bytes: run.spec.weight_bytes(),
        clips: run.spec.msg_clip.iter().copied().collect(),
        parity,
        attribution,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::spec::{spec_1o_10b, MsgBits};
    use std::error::Error as _;

    /// `{:#}` of anyhow: each cause once, `": "`-separated.
    fn chain(e: ExportError) -> String {
        format!("{:#}", anyhow::Error::from(e))
    }

    /// Issue 16: the runtime and world errors were flattened to strings; the typed cause is now
    /// kept (matchable, and reachable through `source()`), and printed once.
    #[test]
    fn export_errors_keep_the_typed_source() {
        let spec = spec_1o_10b(8, MsgBits::Eight, 1.0);
        let mut clips = vec![1.0f32; 8];
        clips[7] = 1.9e38;
        let e = with_clips(&spec, &clips).unwrap_err();
        assert!(matches!(
            e,
            ExportError::Spec(SpecError::ClipValue { index: 7 })
        ));
        assert_eq!(
            e.source().and_then(|s| s.downcast_ref::<SpecError>()),
            Some(&SpecError::ClipValue { index: 7 })
        );
        assert_eq!(
            chain(e),
            "runtime spec: message clip 7 is not a finite value in (0, 1e6]"
        );
        let e = with_clips(&spec, &[1.0; 65]).unwrap_err();
        assert!(matches!(e, ExportError::TooManyClips { got: 65, max: 64 }));

        // The validating parser, before any world work.
        let lay = Arc::new(Laydown::resolve(MapId::O1B10VsR1, "train").unwrap());
        let w = FloatWeights::random(&spec, 0);
        let e = parity_in_world(
            &spec,
            &w,
            b"junk",
            MapId::O1B10VsR1,
            lay.clone(),
            16.0,
            &[1],
        )
        .unwrap_err();
        let m = match &e {
            ExportError::Model(m) => *m,
            _ => panic!("{e:?}"),
        };
        assert!(matches!(m, ModelError::HeaderTruncated { .. }), "{m:?}");
        assert_eq!(chain(e), format!("runtime model: {m}"));

        // The world side: laydown, environment, radio.
        let le = Laydown::resolve(MapId::O1B10VsR1, "no-such-laydown").unwrap_err();
        let text = le.to_string();
        let e = ExportError::from(le);
        assert!(e
            .source()
            .is_some_and(|s| s.downcast_ref::<LaydownError>().is_some()));
        let c = chain(e);
        assert!(c.starts_with(&format!("world: laydown: {text}")), "{c}");
        assert_eq!(c.matches(&text).count(), 1, "{c}");
        let other = Laydown::resolve(MapId::O1R2VsR4, "train").unwrap();
        let Err(e) = Harness::new(MapId::O1B10VsR1, Arc::new(other), 16.0, 8) else {
            panic!("a 1o_2r_vs_4r laydown in a 1o_10b_vs_1r world")
        };
        assert!(matches!(e, ExportError::Env(_)), "{e:?}");
        let Ok(h) = Harness::new(MapId::O1B10VsR1, lay, -1.0, 8) else {
            panic!("harness")
        };
        let Err(e) = h.radio() else {
            panic!("range -1 accepted")
        };
        assert!(
            matches!(
                e,
                ExportError::Radio(RadioError::InvalidConfig { field: "range", .. })
            ),
            "{e:?}"
        );

        // The runtime agent and codec.
        let e = ExportError::from(AgentError::NoAvailableAction);
        assert!(e
            .source()
            .is_some_and(|s| s.downcast_ref::<AgentError>().is_some()));
        assert_eq!(chain(e), "runtime agent: no action is available");
        let ce = CodecError::PayloadLen { got: 3, want: 8 };
        assert_eq!(
            chain(ExportError::from(ce)),
            format!("runtime message codec: {ce}")
        );

        // A run directory without config.toml: the config error, naming the file, once.
        let dir = tempfile::tempdir().unwrap();
        let Err(e) = load_run(dir.path()) else {
            panic!("loaded an empty run directory")
        };
        assert!(
            matches!(e, ExportError::Config(ConfigError::Io { .. })),
            "{e:?}"
        );
        assert!(chain(e).contains("config.toml"));
    }
}
