//! The host-emulated swarm: one deployed [`runtime::agent::Agent`] per ally, in the world,
//! talking through the radio emulator. This runs the deployed artifact itself (the model file,
//! the int8 kernels, the message codec), not the trainer's float model.
//!
//! # One env step `t` (what each agent computer sees)
//! 1. Every alive agent `i` reads its own observation and action mask from the world, and its
//!    own inbox from the radio (what teammates in range sent at `t - 1`, after faults). The
//!    harness turns radio frames into [`Received`] messages (sender and age are frame fields),
//!    keeping the first frame per sender: on-time frames come first, so a frame held back by
//!    reordering loses to its sender's newer one, and a duplicate copy is dropped (both counted
//!    as `harness_dropped`).
//! 2. `Agent::step(obs, avail, inbox)` gives the greedy action and the outgoing payload; the
//!    runtime forms the COP itself (merging its decoded observation with its state estimate by
//!    its own visibility rule). Only this call is timed as inference.
//! 3. The harness scores the COP against the true egocentric state (never shown to the agent).
//! 4. The radio puts the payloads on air (positions and alive flags of step `t`); dead agents
//!    neither step nor send.
//! 5. The world advances with everyone's action (dead agents take no-op).
//!
//! # Metrics (per episode in [`EpisodeStats`], summed in episode order by [`summarize`])
//! - Win, timeout, return, length (SMAC semantics from the world).
//! - COP error: squared error of every COP entry against [`World::ego_state_into`] of the same
//!   agent and step, per element, split by the provenance of the entry's unit slot (seen this
//!   step or tracked). Alive agents only.
//! - Hallucinations: a unit slot `u != i` is *present* in agent `i`'s COP when its predicted
//!   health is above [`SwarmConfig::health_threshold`] (default 0.1 of max health). A present
//!   slot whose unit is dead (or was never spawned) is a hallucination, counted *within sight*
//!   when the COP places it closer than the sight range to the agent (the agent could see that it
//!   is not there) and *beyond sight* otherwise. The converse (alive unit absent from the COP) is
//!   counted as `missed`.
//! - Messages: the radio's statistics (on air, offered, delivered, drops by cause, corrupted),
//!   and what the agents did with their inboxes ([`runtime::agent::InboxStats`]).
//! - Inference time: wall clock of each `Agent::step`, as a histogram, and the time of the world,
//!   the radio and the rest of the harness. These are the only non-deterministic outputs and live
//!   in [`Timing`], apart from [`EpisodeStats`].
//!
//! # Determinism
//! Episode `k` starts from `episode_seed(seed, laydown name, 0, k)` (the same episodes as the
//! `scripted` evaluator) and its radio is reset with `splitmix64(episode seed ^ RADIO_SALT)`.
//! Episodes are independent, run in parallel with rayon, and are collected in episode order, so
//! [`EpisodeStats`] and the summary are identical for every thread count.
//!
//! ```no_run
//! use firmware_sim::laydown::Laydown;
//! use firmware_sim::radio::RadioConfig;
//! use firmware_sim::swarm::{untrained_model, Swarm, SwarmConfig};
//! use firmware_sim::world::{MapId, WorldConfig};
//! use runtime::model::Model;
//!
//! let map = MapId::O1B10VsR1;
//! let model = Model::new_checked(untrained_model(map)).unwrap();
//! let cfg = SwarmConfig::new(WorldConfig::new(map), Laydown::builtin(map, "train").unwrap(),
//!                            RadioConfig::default());
//! let swarm = Swarm::new(&model, cfg).unwrap();
//! let runs = swarm.run(8, 0, &|| {}).unwrap();
//! let summary = firmware_sim::swarm::summarize(&runs);
//! println!("win rate {:.3}", summary.outcome.win_rate);
//! ```

mod draw;
mod stats;

pub use draw::render_step;
pub use stats::{
    summarize, CopError, Hallucinations, Histogram, InboxCounts, InferenceSummary, MessageStats,
    NonWins, SwarmSummary, TimingSummary,
};

use crate::adapter::{check_model, AdapterError, UnitIndex};
use crate::env::{episode_seed, splitmix64, Env, EnvError};
use crate::harness::{self, StepIo, Team};
use crate::laydown::Laydown;
use crate::radio::{Radio, RadioConfig, RadioError};
use crate::world::terrain::MAP_SIZE_F;
use crate::world::{MapId, Side, World, WorldConfig};
use rayon::prelude::*;
use runtime::agent::{Agent, AgentError, Cop, Payload, Provenance, Received};
use runtime::model::Model;
use runtime::spec::MAX_AGENTS;
use serde::Serialize;
use std::time::Instant;

/// Salt mixed into the episode seed for the episode's radio seed.
pub const RADIO_SALT: u64 = 0x5241_4449_4F5F_5258; // "RADIO_RX"

/// Seed of the shipped untrained models (`models/untrained/<map>.cop`).
pub const UNTRAINED_SEED: u64 = 0xC0FF_EE00;

/// Payload size of the shipped untrained models.
pub const UNTRAINED_MSG_BYTES: u8 = 8;

/// Message clip range of the shipped untrained models.
pub const UNTRAINED_CLIP: f32 = 1.0;

/// The shipped untrained (random-weight) model of `map`: plumbing only, its actions are
/// meaningless. Generated by `COP_WRITE_UNTRAINED=1 cargo test -p firmware_sim --test
/// swarm_untrained` from [`crate::adapter::spec_for_map`] (8-byte, 8-bit messages, clip 1) and
/// `runtime::testing::build_random_model(spec, UNTRAINED_SEED)`; that test also checks the
/// shipped bytes are what the command makes.
pub fn untrained_model(map: MapId) -> &'static [u8] {
    match map {
        MapId::O1B10VsR1 => include_bytes!("../../../models/untrained/1o_10b_vs_1r.cop"),
        MapId::O1R2VsR4 => include_bytes!("../../../models/untrained/1o_2r_vs_4r.cop"),
        MapId::S3VsZ5 => include_bytes!("../../../models/untrained/3s_vs_5z.cop"),
    }
}

/// What can go wrong setting up or running the swarm.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SwarmError {
    /// Setup: the model does not fit the world, or the world's layout does not fit the
    /// runtime ([`crate::adapter`]).
    #[error(transparent)]
    Adapter(#[from] AdapterError),
    /// Setup: the world config and laydown disagree, or a reset failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// Setup or step: the radio refused the config (e.g. the payload is over the profile's
    /// limit) or an input.
    #[error(transparent)]
    Radio(#[from] RadioError),
    /// Step: the runtime agent returned an error (a harness bug: inputs come from the world).
    #[error("agent {agent}: {error}")]
    Agent {
        /// Agent index.
        agent: usize,
        /// The runtime's error.
        error: AgentError,
    },
}

/// Everything a swarm run needs besides the model.
#[derive(Clone, Debug)]
pub struct SwarmConfig {
    /// The world (map, observation preset).
    pub world: WorldConfig,
    /// Initial-state distribution.
    pub laydown: Laydown,
    /// Radio profile, range and faults.
    pub radio: RadioConfig,
    /// Deliver nothing: every inbox is empty (the paper's message-dropping test). Payloads are
    /// still computed (and counted as `suppressed`), but never go on air.
    pub no_messages: bool,
    /// Master seed of the episodes.
    pub seed: u64,
    /// A unit slot is present in a COP when its predicted health fraction exceeds this.
    pub health_threshold: f32,
}

impl SwarmConfig {
    /// Seed 0, messages on, health threshold 0.1.
    pub fn new(world: WorldConfig, laydown: Laydown, radio: RadioConfig) -> SwarmConfig {
        SwarmConfig {
            world,
            laydown,
            radio,
            no_messages: false,
            seed: 0,
            health_threshold: 0.1,
        }
    }
}

/// A radio range above the map's diagonal reaches every cell of the map.
const WHOLE_MAP_RANGE: f32 = MAP_SIZE_F * core::f32::consts::SQRT_2;

/// Deterministic results of one episode (identical for any thread count).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct EpisodeStats {
    /// Episode index.
    pub episode: u64,
    /// Its seed.
    pub seed: u64,
    /// Won.
    pub won: bool,
    /// Ended at the step limit.
    pub timeout: bool,
    /// Sum of rewards.
    pub ret: f64,
    /// Env steps.
    pub steps: u32,
    /// Dead allies at the end.
    pub dead_allies: usize,
    /// Dead enemies at the end.
    pub dead_enemies: usize,
    /// Hit points plus shields the enemies have left at the end (summed over enemies).
    pub enemy_hp_left: f32,
    /// The enemies' total maximum hit points plus shields.
    pub enemy_hp_max: f32,
    /// Steps taken by alive agents (the denominator of per-agent-step rates).
    pub agent_steps: u64,
    /// COP error sums.
    pub cop: CopError,
    /// Hallucination counts.
    pub hallucinations: Hallucinations,
    /// Radio and inbox counters.
    pub messages: MessageStats,
    /// Sum over agent steps of the actions (a cheap fingerprint of the whole trajectory).
    pub action_checksum: u64,
}

/// Wall-clock costs of one episode (not deterministic).
#[derive(Clone, Debug, Default)]
pub struct Timing {
    /// Per `Agent::step` call, nanoseconds.
    pub agent_step: Histogram,
    /// Time in world calls (obs, masks, true ego state, step), nanoseconds.
    pub world_ns: u64,
    /// Time in the radio (inbox reading, `Radio::step`), nanoseconds.
    pub radio_ns: u64,
    /// The whole episode, nanoseconds.
    pub total_ns: u64,
}

/// One episode's results.
#[derive(Clone, Debug)]
pub struct EpisodeRun {
    /// Deterministic part.
    pub stats: EpisodeStats,
    /// Wall-clock part.
    pub timing: Timing,
}

/// What an observer sees at each step (before the world advances): the world at step `t` and
/// every agent's COP formed at `t`.
pub struct StepView<'v, 'm, 'a> {
    /// Step index.
    pub step: u32,
    /// The env (world at step `t`).
    pub env: &'v Env,
    /// The agents (their COPs are of step `t` for alive ones).
    pub agents: &'v [Agent<'m, 'a>],
    /// Alive at step `t` (dead agents did not step; their COPs are stale).
    pub alive: &'v [bool],
    /// Actions chosen at `t`.
    pub actions: &'v [usize],
}

/// Per-worker buffers: an env, a radio and step scratch.
struct Worker {
    env: Env,
    radio: Radio,
}

/// The swarm of one model in one world behind one radio config.
pub struct Swarm<'m, 'a> {
    model: &'m Model<'a>,
    cfg: SwarmConfig,
    index: UnitIndex,
    warnings: Vec<String>,
}

impl<'m, 'a> Swarm<'m, 'a> {
    /// Checks the model against the world ([`crate::adapter::check_model`]) and the radio config against the
    /// model's payload size (a payload over the profile's limit is
    /// [`RadioError::PayloadOverProfileLimit`]).
    pub fn new(model: &'m Model<'a>, cfg: SwarmConfig) -> Result<Self, SwarmError> {
        let mut warnings = check_model(model.spec(), &cfg.world)?;
        let range = cfg.radio.resolved_range();
        if !cfg.no_messages && range > WHOLE_MAP_RANGE {
            warnings.push(format!(
                "radio range {range} covers the whole map, so every ally hears every other; a model \
                 trained with a finite range (the trainer's default is 16 cells) can do much worse \
                 hearing teammates beyond it: give the training range (cop-sim --range R)"
            ));
        }
        Env::new(cfg.world.clone(), cfg.laydown.clone())?;
        let spec = model.spec();
        Radio::new(
            cfg.radio.clone(),
            spec.msg_bytes as usize,
            spec.n_agents as usize,
            0,
        )?;
        let w = World::new(cfg.world.clone());
        let index = UnitIndex::new(&w.ego_layout(), w.n_agents(), spec.n_units());
        Ok(Swarm {
            model,
            cfg,
            index,
            warnings,
        })
    }

    /// [`summarize`] with this swarm's health threshold filled in.
    pub fn summarize(&self, runs: &[EpisodeRun]) -> SwarmSummary {
        let mut s = summarize(runs);
        s.hallucinations.health_threshold = self.cfg.health_threshold;
        s
    }

    /// Non-fatal findings of [`crate::adapter::check_model`].
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The config.
    pub fn config(&self) -> &SwarmConfig {
        &self.cfg
    }

    /// The model.
    pub fn model(&self) -> &'m Model<'a> {
        self.model
    }

    /// The resolved radio config (range filled in).
    pub fn radio_config(&self) -> RadioConfig {
        let mut r = self.cfg.radio.clone();
        r.range = Some(r.resolved_range());
        r
    }

    fn worker(&self) -> Result<Worker, SwarmError> {
        let spec = self.model.spec();
        Ok(Worker {
            env: Env::new(self.cfg.world.clone(), self.cfg.laydown.clone())?,
            radio: Radio::new(
                self.cfg.radio.clone(),
                spec.msg_bytes as usize,
                spec.n_agents as usize,
                0,
            )?,
        })
    }

    /// Seed of episode `k`.
    pub fn episode_seed(&self, k: u64) -> u64 {
        episode_seed(self.cfg.seed, self.cfg.laydown.name(), 0, k)
    }

    /// Runs episodes `0..episodes` on `threads` threads (0: all cores), calling `progress`
    /// after each. Results are in episode order; their [`EpisodeStats`] do not depend on
    /// `threads`.
    pub fn run(
        &self,
        episodes: usize,
        threads: usize,
        progress: &(dyn Fn() + Sync),
    ) -> Result<Vec<EpisodeRun>, SwarmError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("building a rayon pool without a custom spawn handler cannot fail");
        self.worker()?;
        pool.install(|| {
            (0..episodes as u64)
                .into_par_iter()
                .map_init(
                    || self.worker().expect("checked above"),
                    |w, k| {
                        let r = self.run_in(w, k, None);
                        progress();
                        r
                    },
                )
                .collect()
        })
    }

    /// Runs episode `k` alone, calling `observe` at every step (for pictures and tests).
    pub fn run_episode(
        &self,
        k: u64,
        observe: Option<&mut dyn FnMut(&StepView<'_, 'm, 'a>)>,
    ) -> Result<EpisodeRun, SwarmError> {
        let mut w = self.worker()?;
        self.run_in(&mut w, k, observe)
    }

    fn run_in(
        &self,
        w: &mut Worker,
        k: u64,
        observe: Option<&mut dyn FnMut(&StepView<'_, 'm, 'a>)>,
    ) -> Result<EpisodeRun, SwarmError> {
        let t_start = Instant::now();
        let spec = self.model.spec();
        let seed = self.episode_seed(k);
        let mut team = SwarmTeam {
            swarm: self,
            agents: Vec::with_capacity(spec.n_agents as usize),
            obs: vec![0.0f32; w.env.obs_dim()],
            avail: vec![false; w.env.n_actions()],
            truth: vec![0.0f32; spec.ego_dim as usize],
            inbox: Vec::with_capacity(MAX_AGENTS),
            unit_alive: vec![false; spec.n_units()],
            st: EpisodeStats {
                episode: k,
                seed,
                ..EpisodeStats::default()
            },
            timing: Timing::default(),
            observe,
        };
        let end = harness::run_episode(
            &mut w.env,
            &mut w.radio,
            &mut team,
            seed,
            splitmix64(seed ^ RADIO_SALT),
        )?;
        let (mut st, mut timing) = (team.st, team.timing);
        st.won = end.info.won;
        st.timeout = end.info.timeout;
        st.dead_allies = end.info.dead_allies;
        st.dead_enemies = end.info.dead_enemies;
        st.ret = end.ret;
        for v in w.env.units().filter(|v| v.side == Side::Enemy) {
            st.enemy_hp_max += v.hp_max + v.shield_max;
            if v.alive {
                st.enemy_hp_left += v.hp + v.shield;
            }
        }
        st.steps = end.steps;
        st.messages.add_radio(w.radio.stats());
        timing.world_ns += end.world_ns;
        timing.radio_ns += end.radio_ns;
        timing.total_ns = t_start.elapsed().as_nanos() as u64;
        Ok(EpisodeRun { stats: st, timing })
    }

    #[allow(clippy::too_many_arguments)]
    fn score(
        &self,
        cop: &Cop,
        me: usize,
        truth: &[f32],
        unit_alive: &[bool],
        sight: f32,
        thr: f32,
        st: &mut EpisodeStats,
    ) {
        let vals = cop.values();
        let units = cop.units();
        for (k, (&c, &tv)) in vals.iter().zip(truth).enumerate() {
            let e = f64::from(c - tv).powi(2);
            let u = self.index.dim_unit[k];
            if units.get(u) == Some(&Provenance::Seen) {
                st.cop.sum_sq_seen += e;
                st.cop.n_seen += 1;
            } else {
                st.cop.sum_sq_tracked += e;
                st.cop.n_tracked += 1;
            }
        }
        let h = &mut st.hallucinations;
        for (u, &is_alive) in unit_alive.iter().enumerate() {
            if u == me {
                continue;
            }
            let hd = self.index.health[u];
            let Some(&health) = vals.get(hd) else {
                continue;
            };
            let present = health > thr;
            if present && !is_alive {
                let dx = vals.get(self.index.dx[u]).copied().unwrap_or(0.0) * 32.0;
                let dy = vals.get(self.index.dy[u]).copied().unwrap_or(0.0) * 32.0;
                if (dx * dx + dy * dy).sqrt() < sight {
                    h.within_sight += 1;
                } else {
                    h.beyond_sight += 1;
                }
            } else if !present && is_alive {
                h.missed += 1;
            }
        }
    }
}

/// The deployed runtime agents of one swarm episode as a [`harness::Team`]: they act through
/// [`Agent::step`], and the team scores their COPs and counts their messages as they go.
struct SwarmTeam<'s, 'm, 'a, 'o> {
    swarm: &'s Swarm<'m, 'a>,
    agents: Vec<Agent<'m, 'a>>,
    obs: Vec<f32>,
    avail: Vec<bool>,
    truth: Vec<f32>,
    inbox: Vec<Received>,
    unit_alive: Vec<bool>,
    st: EpisodeStats,
    timing: Timing,
    observe: Option<&'o mut dyn FnMut(&StepView<'_, 'm, 'a>)>,
}

impl<'m, 'a> Team for SwarmTeam<'_, 'm, 'a, '_> {
    type Error = SwarmError;

    fn reset(&mut self, env: &Env) -> Result<(), SwarmError> {
        let model = self.swarm.model;
        let n = model.spec().n_agents as usize;
        self.agents.clear();
        for i in 0..n {
            let a = Agent::new(model, i, env.world().ego_s0(i))
                .map_err(|error| SwarmError::Agent { agent: i, error })?;
            self.agents.push(a);
        }
        Ok(())
    }

    fn act(
        &mut self,
        io: &StepIo<'_>,
        actions: &mut [usize],
        payloads: &mut [Vec<u8>],
    ) -> Result<(), SwarmError> {
        let (env, radio) = (io.env, io.radio);
        let cfg = &self.swarm.cfg;
        let (sight, thr) = (cfg.world.sight, cfg.health_threshold);
        let t0 = Instant::now();
        for (u, v) in env.units().enumerate() {
            self.unit_alive[u] = v.alive;
        }
        self.timing.world_ns += t0.elapsed().as_nanos() as u64;
        let st = &mut self.st;
        for i in 0..self.agents.len() {
            if !io.alive[i] {
                continue;
            }
            let t0 = Instant::now();
            env.obs_into(i, &mut self.obs);
            env.avail_actions_into(i, &mut self.avail);
            let t1 = Instant::now();
            self.timing.world_ns += (t1 - t0).as_nanos() as u64;
            self.inbox.clear();
            let mut senders = 0u32;
            if !cfg.no_messages {
                for d in radio.inbox(i) {
                    let bit = 1u32 << (d.sender % 32);
                    if d.sender >= MAX_AGENTS || senders & bit != 0 {
                        st.messages.inbox.harness_dropped += 1;
                        continue;
                    }
                    let Ok(payload) = Payload::from_slice(d.payload) else {
                        st.messages.inbox.harness_dropped += 1;
                        continue;
                    };
                    senders |= bit;
                    self.inbox.push(Received {
                        sender: d.sender as u8,
                        age: d.age_steps.min(255) as u8,
                        payload,
                    });
                }
            }
            let t2 = Instant::now();
            self.timing.radio_ns += (t2 - t1).as_nanos() as u64;
            let out = self.agents[i]
                .step(&self.obs, &self.avail, &self.inbox)
                .map_err(|error| SwarmError::Agent { agent: i, error })?;
            self.timing
                .agent_step
                .record((Instant::now() - t2).as_nanos() as u64);
            st.agent_steps += 1;
            st.action_checksum = st
                .action_checksum
                .wrapping_mul(31)
                .wrapping_add(u64::from(out.action) + 1);
            actions[i] = out.action as usize;
            let ib = &mut st.messages.inbox;
            ib.received += self.inbox.len() as u64;
            ib.empty += u64::from(self.inbox.is_empty());
            ib.accepted += u64::from(out.inbox.accepted);
            ib.wrong_len += u64::from(out.inbox.wrong_len);
            ib.bad_sender += u64::from(out.inbox.bad_sender);
            ib.duplicate += u64::from(out.inbox.duplicate);
            if cfg.no_messages {
                st.messages.suppressed += 1;
            } else {
                payloads[i].extend_from_slice(&out.payload);
            }
            // Score the COP against the truth.
            let t3 = Instant::now();
            env.ego_state_into(i, &mut self.truth);
            self.timing.world_ns += t3.elapsed().as_nanos() as u64;
            self.swarm.score(
                self.agents[i].cop(),
                i,
                &self.truth,
                &self.unit_alive,
                sight,
                thr,
                st,
            );
        }
        if let Some(f) = self.observe.as_mut() {
            f(&StepView {
                step: io.t,
                env,
                agents: &self.agents,
                alive: io.alive,
                actions,
            });
        }
        Ok(())
    }
}
