//! Teams that run in the world through the one episode harness: the float reference
//! ([`FloatTeam`]), the deployed int8 agents ([`QuantTeam`]), the trainer's fused network
//! ([`FusedTeam`]) and its tch network ([`TchTeam`], feature `torch`), a [`Harness`] (world plus
//! ideal radio) and [`run_episode`] / [`win_rate`].

use super::ExportError;
use crate::fused::FusedActor;
use crate::gptq::Grams;
use crate::runner::{greedy_action, Actor, StepData};
use firmware_sim::env::Env;
use firmware_sim::harness::{self, EpisodeEnd, StepIo};
use firmware_sim::laydown::Laydown;
use firmware_sim::radio::{Profile, Radio, RadioConfig};
use firmware_sim::world::{MapId, World, WorldConfig};
use rayon::prelude::*;
use runtime::agent::{Agent, Inbox, Received};
use runtime::codec::{self};
use runtime::host::{Calibration, FakeQuant, FloatAgent, FloatWeights};
use runtime::model::Model;
use runtime::spec::{Layer, Spec};
use std::sync::Arc;
#[cfg(feature = "torch")]
use {
    super::tensor_f32,
    crate::methods::{Method, StepInputs},
    tch::{Kind, Tensor},
};

/// One world with its laydown (`firmware_sim::env::Env`, the trainer's episode seeding) and a
/// radio configuration, for running teams of agents.
pub struct Harness {
    pub(super) env: Env,
    pub(super) radio: Radio,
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
pub(super) fn inboxes_of(radio: &Radio, n: usize) -> Vec<Msgs> {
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

/// One world's step inputs at step `t` as the trainer's runner records them (`k = 1`), owned;
/// [`WorldStep::view`] lends them as [`StepData`].
#[derive(Clone, Debug, Default)]
pub struct WorldStep {
    t: usize,
    obs: Vec<f32>,
    last_action: Vec<f32>,
    avail: Vec<u8>,
    state: Vec<f32>,
    ego: Vec<f32>,
    vis: Vec<u8>,
    pos: Vec<f32>,
    alive: Vec<u8>,
}

impl WorldStep {
    /// The inputs of `world` at step `t` after the actions `last` (`None`: no action yet).
    pub fn of(world: &World, t: usize, last: &[Option<usize>]) -> Self {
        let (n, o, a, e) = (
            world.n_agents(),
            world.obs_dim(),
            world.n_actions(),
            world.ego_state_dim(),
        );
        let nu = n + world.n_enemies();
        let (mut obs, mut avail, mut ego) =
            (vec![0f32; n * o], vec![false; n * a], vec![0f32; n * e]);
        for i in 0..n {
            world.obs_into(i, &mut obs[i * o..(i + 1) * o]);
            world.avail_actions_into(i, &mut avail[i * a..(i + 1) * a]);
            world.ego_state_into(i, &mut ego[i * e..(i + 1) * e]);
        }
        let mut state = vec![0f32; world.state_dim()];
        world.state_into(&mut state);
        let mut vis = vec![false; n * nu];
        world.visibility_into(&mut vis);
        let mut last_action = vec![0f32; n * a];
        for (i, l) in last.iter().enumerate() {
            if let Some(x) = l {
                last_action[i * a + x] = 1.0;
            }
        }
        let units: Vec<_> = world.units().take(n).collect();
        WorldStep {
            t,
            obs,
            last_action,
            avail: avail.iter().map(|&x| u8::from(x)).collect(),
            state,
            ego,
            vis: vis.iter().map(|&x| u8::from(x)).collect(),
            pos: units.iter().flat_map(|u| [u.x, u.y]).collect(),
            alive: units.iter().map(|u| u8::from(u.alive)).collect(),
        }
    }

    /// The inputs as the runner hands them to an [`Actor`].
    pub fn view(&self) -> StepData<'_> {
        StepData {
            k: 1,
            t: self.t,
            obs: &self.obs,
            last_action: &self.last_action,
            avail: &self.avail,
            state: &self.state,
            ego: &self.ego,
            vis: &self.vis,
            pos: &self.pos,
            alive: &self.alive,
        }
    }
}

/// The trainer's fused network driving the world, one world per call, greedy, exactly as a
/// greedy rollout of the trainer runs it. It forms its inbox itself (messages in its carry,
/// radio-range mask from positions), so the harness's inboxes are ignored; its payloads are
/// empty.
pub struct FusedTeam<'m> {
    actor: FusedActor<'m>,
    last: Vec<Option<usize>>,
    q: Vec<f32>,
}

impl<'m> FusedTeam<'m> {
    /// A team of the fused networks `nets` with parameters `params`.
    pub fn new(nets: &'m crate::fused::Nets, params: &'m [f32]) -> Self {
        FusedTeam {
            actor: FusedActor::new(nets, params),
            last: Vec::new(),
            q: Vec::new(),
        }
    }
}

impl Team for FusedTeam<'_> {
    fn reset(&mut self, world: &World) -> Result<(), ExportError> {
        let n = world.n_agents();
        let s0: Vec<f32> = (0..n).flat_map(|i| world.ego_s0(i).to_vec()).collect();
        self.actor.begin(1, &s0);
        self.last = vec![None; n];
        Ok(())
    }

    fn act(
        &mut self,
        world: &World,
        t: usize,
        _inboxes: &[Msgs],
    ) -> Result<(Vec<usize>, Vec<Vec<u8>>), ExportError> {
        let inp = WorldStep::of(world, t, &self.last);
        self.actor.step(&inp.view(), &mut self.q);
        let (n, a) = (world.n_agents(), world.n_actions());
        let mut avail = vec![false; a];
        let mut actions = Vec::with_capacity(n);
        for i in 0..n {
            world.avail_actions_into(i, &mut avail);
            let act = greedy_action(&self.q[i * a..(i + 1) * a], &avail).unwrap_or(0);
            actions.push(act);
            self.last[i] = Some(act);
        }
        Ok((actions, vec![Vec::new(); n]))
    }
}

/// The trainer's tch network (any [`Method`]) driving the world, one world per call, greedy.
/// It forms its inbox itself (messages in its carry, radio-range mask from positions), so the
/// harness's inboxes are ignored; its payloads are empty (feature `torch`).
#[cfg(feature = "torch")]
pub struct TchTeam<'m> {
    method: &'m dyn Method,
    device: tch::Device,
    carry: Vec<Tensor>,
    last: Vec<Option<usize>>,
}

#[cfg(feature = "torch")]
impl<'m> TchTeam<'m> {
    /// A team of `method` (parameters on the CPU).
    pub fn new(method: &'m dyn Method) -> Self {
        Self::on(method, tch::Device::Cpu)
    }

    /// A team of `method` whose parameters live on `device`.
    pub fn on(method: &'m dyn Method, device: tch::Device) -> Self {
        TchTeam {
            method,
            device,
            carry: Vec::new(),
            last: Vec::new(),
        }
    }
}

/// The trainer's [`StepInputs`] for one world (`B = 1`) at step `t` (feature `torch`).
#[cfg(feature = "torch")]
pub fn world_inputs(world: &World, t: usize, last: &[Option<usize>]) -> StepInputs {
    let w = WorldStep::of(world, t, last);
    let (n, o, a, e) = (
        world.n_agents() as i64,
        world.obs_dim() as i64,
        world.n_actions() as i64,
        world.ego_state_dim() as i64,
    );
    let nu = n + world.n_enemies() as i64;
    let alive: Vec<f32> = w.alive.iter().map(|&x| f32::from(x)).collect();
    StepInputs {
        obs: Tensor::from_slice(&w.obs).reshape([1, n, o]),
        last_action: Tensor::from_slice(&w.last_action).reshape([1, n, a]),
        avail: Tensor::from_slice(&w.avail)
            .reshape([1, n, a])
            .to_kind(Kind::Bool),
        state: Tensor::from_slice(&w.state).reshape([1, -1]),
        ego: Tensor::from_slice(&w.ego).reshape([1, n, e]),
        vis: Tensor::from_slice(&w.vis)
            .reshape([1, n, nu])
            .to_kind(Kind::Float),
        pos: Tensor::from_slice(&w.pos).reshape([1, n, 2]),
        alive: Tensor::from_slice(&alive).reshape([1, n]),
        t: t as i64,
    }
}

#[cfg(feature = "torch")]
impl Team for TchTeam<'_> {
    fn reset(&mut self, world: &World) -> Result<(), ExportError> {
        let (n, e) = (world.n_agents(), world.ego_state_dim());
        let s0: Vec<f32> = (0..n).flat_map(|i| world.ego_s0(i).to_vec()).collect();
        let s0 = Tensor::from_slice(&s0)
            .reshape([1, n as i64, e as i64])
            .to_device(self.device);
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
        let mut inp = world_inputs(world, t, &self.last);
        if self.device != tch::Device::Cpu {
            inp = inp.to_device(self.device);
        }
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
