//! Hallucinations per time step, with the swarm's definition (`firmware_sim::swarm`, module
//! docs; `docs/SWARM.md`), measured on the trainer's float COP.
//!
//! For every alive agent `i` at step `t` and every unit slot `u != i`: the slot is *present* in
//! `i`'s merged COP when its health entry is above [`HEALTH_THRESHOLD`] (0.1 of max health, the
//! swarm's default). A present slot whose unit is dead (its true egocentric row is all zero, so
//! its true health is 0) is a hallucination, *within sight* when the COP places it closer than
//! the sight range to the agent (`32 * |(dx, dy)| < sight`, the agent could see that it is not
//! there) and *beyond sight* otherwise; an alive unit that is not present is *missed*. Counts
//! are divided by the alive agent steps (of step `t`, or of all steps for the totals), so the
//! numbers mean what `cop-sim run`'s `hallucinations` block means.

use crate::fused::FusedActor;
use crate::runner::{Actor, StepData};
use firmware_sim::world::{EgoField, EgoUnit, MapId, World, WorldConfig};
use serde::Serialize;
#[cfg(feature = "torch")]
use {
    crate::methods::{Method, MethodStep, StepInputs},
    std::cell::RefCell,
    tch::{Kind, Tensor},
};

/// Predicted health above which a unit slot counts as present (the swarm's default
/// `SwarmConfig::health_threshold`).
pub const HEALTH_THRESHOLD: f64 = 0.1;

/// Ego-state indices of every unit slot's health and position (`dx`, `dy`), from the world's
/// [`firmware_sim::world::EgoLayout`]; slots are allies in agent order, then enemies.
#[derive(Clone, Debug, PartialEq)]
pub struct UnitDims {
    /// Agents.
    pub n_agents: usize,
    /// Ego-state dim of each slot's health.
    pub health: Vec<usize>,
    /// Ego-state dim of each slot's `dx` (`(x_u - x_i) / 32`).
    pub dx: Vec<usize>,
    /// Ego-state dim of each slot's `dy`.
    pub dy: Vec<usize>,
    /// All ego-state dims of each slot, in layout order.
    pub row: Vec<Vec<usize>>,
    /// The world's sight range (cells).
    pub sight: f64,
    /// Map size the positions are divided by (32).
    pub pos_scale: f64,
}

impl UnitDims {
    /// The indices of `map`'s default world configuration.
    pub fn of_map(map: MapId) -> Self {
        let cfg = WorldConfig::new(map);
        let sight = f64::from(cfg.sight);
        let lay = World::new(cfg).ego_layout();
        let na = lay.n_agents;
        let slot = |u: EgoUnit| match u {
            EgoUnit::Ally(j) => j,
            EgoUnit::Enemy(e) => na + e,
        };
        let nu = lay.dims.iter().map(|d| slot(d.unit) + 1).max().unwrap_or(0);
        let mut u = UnitDims {
            n_agents: na,
            health: vec![usize::MAX; nu],
            dx: vec![usize::MAX; nu],
            dy: vec![usize::MAX; nu],
            row: vec![Vec::new(); nu],
            sight,
            pos_scale: f64::from(firmware_sim::world::terrain::MAP_SIZE_F),
        };
        for (k, d) in lay.dims.iter().enumerate() {
            let s = slot(d.unit);
            u.row[s].push(k);
            match d.field {
                EgoField::Health => u.health[s] = k,
                EgoField::Dx => u.dx[s] = k,
                EgoField::Dy => u.dy[s] = k,
                _ => {}
            }
        }
        u
    }

    /// Unit slots.
    pub fn n_units(&self) -> usize {
        self.health.len()
    }
}

/// Hallucination counts of one step (or summed).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct HallucinationCounts {
    /// Alive agent steps.
    pub agent_steps: f64,
    /// Dead units present in the COP within sight.
    pub within_sight: f64,
    /// Dead units present in the COP beyond sight.
    pub beyond_sight: f64,
    /// Alive units absent from the COP.
    pub missed: f64,
}

impl HallucinationCounts {
    fn add(&mut self, o: &HallucinationCounts) {
        self.agent_steps += o.agent_steps;
        self.within_sight += o.within_sight;
        self.beyond_sight += o.beyond_sight;
        self.missed += o.missed;
    }
}

/// Counts of one step's merged COPs `cop` (`[B, N, E]`, flat) against the true ego states
/// `ego` (`[B, N, E]`) over the alive agents `alive` (`[B, N]`, 0/1), in `f32` as the float
/// network computes (a slot is present when its health is above `0.1f32`, near when
/// `32 |(dx, dy)| < sight`).
pub fn count_step_host(
    cop: &[f32],
    ego: &[f32],
    alive: &[f32],
    ud: &UnitDims,
) -> HallucinationCounts {
    let (n, nu) = (ud.n_agents, ud.n_units());
    let rows = alive.len();
    let e = cop.len().checked_div(rows).unwrap_or(0);
    debug_assert_eq!(rows % n.max(1), 0);
    let (scale, sight, thr) = (
        ud.pos_scale as f32,
        ud.sight as f32,
        HEALTH_THRESHOLD as f32,
    );
    let mut c = HallucinationCounts::default();
    for (row, &al) in alive.iter().enumerate() {
        c.agent_steps += f64::from(al);
        if al == 0.0 {
            continue;
        }
        let i = row % n;
        let (cr, er) = (&cop[row * e..(row + 1) * e], &ego[row * e..(row + 1) * e]);
        for u in 0..nu {
            // Slot u == agent i is the agent itself: never counted.
            if u == i {
                continue;
            }
            let present = cr[ud.health[u]] > thr;
            let dead = er[ud.health[u]] <= 0.0;
            let (dx, dy) = (cr[ud.dx[u]] * scale, cr[ud.dy[u]] * scale);
            let near = (dx * dx + dy * dy).sqrt() < sight;
            let w = f64::from(al);
            if present && dead {
                if near {
                    c.within_sight += w;
                } else {
                    c.beyond_sight += w;
                }
            }
            if !present && !dead {
                c.missed += w;
            }
        }
    }
    c
}

/// [`count_step_host`] of tensors (feature `torch`).
#[cfg(feature = "torch")]
pub fn count_step(
    cop: &Tensor,
    ego: &Tensor,
    alive: &Tensor,
    ud: &UnitDims,
) -> HallucinationCounts {
    let host = |t: &Tensor| {
        Vec::<f32>::try_from(
            t.detach()
                .to_kind(Kind::Float)
                .to_device(tch::Device::Cpu)
                .flatten(0, -1),
        )
        .expect("f32 tensor to host")
    };
    count_step_host(&host(cop), &host(ego), &host(alive), ud)
}

/// Hallucinations of one evaluation: rates per alive agent step overall and per time step.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HallucinationSteps {
    /// Present threshold on the predicted health ([`HEALTH_THRESHOLD`]).
    pub health_threshold: f64,
    /// Sight range (cells) separating within from beyond.
    pub sight: f64,
    /// Dead units present within sight, per alive agent step (all steps).
    pub within_sight_per_agent_step: f64,
    /// Dead units present beyond sight, per alive agent step.
    pub beyond_sight_per_agent_step: f64,
    /// Alive units absent, per alive agent step.
    pub missed_per_agent_step: f64,
    /// Per time step `t` (index): within and beyond sight per alive agent step of step `t`,
    /// and the agent steps (the paper's figure "False positives across timesteps").
    pub per_step: Vec<StepRate>,
    /// Summed counts.
    pub counts: HallucinationCounts,
}

/// One time step's rates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepRate {
    /// Time step.
    pub t: usize,
    /// Alive agent steps at `t`.
    pub agent_steps: f64,
    /// Within sight per alive agent step at `t`.
    pub within_sight: f64,
    /// Beyond sight per alive agent step at `t`.
    pub beyond_sight: f64,
}

/// Accumulates [`count_step`] per time step.
#[derive(Clone, Debug, Default)]
pub struct HallucinationAccum {
    per_step: Vec<HallucinationCounts>,
}

impl HallucinationAccum {
    /// Adds the counts of time step `t`.
    pub fn add(&mut self, t: usize, c: &HallucinationCounts) {
        if self.per_step.len() <= t {
            self.per_step.resize(t + 1, HallucinationCounts::default());
        }
        self.per_step[t].add(c);
    }

    /// The rates.
    pub fn summary(&self, sight: f64) -> HallucinationSteps {
        let mut tot = HallucinationCounts::default();
        for c in &self.per_step {
            tot.add(c);
        }
        let per = |x: f64, n: f64| if n > 0.0 { x / n } else { 0.0 };
        HallucinationSteps {
            health_threshold: HEALTH_THRESHOLD,
            sight,
            within_sight_per_agent_step: per(tot.within_sight, tot.agent_steps),
            beyond_sight_per_agent_step: per(tot.beyond_sight, tot.agent_steps),
            missed_per_agent_step: per(tot.missed, tot.agent_steps),
            per_step: self
                .per_step
                .iter()
                .enumerate()
                .filter(|(_, c)| c.agent_steps > 0.0)
                .map(|(t, c)| StepRate {
                    t,
                    agent_steps: c.agent_steps,
                    within_sight: per(c.within_sight, c.agent_steps),
                    beyond_sight: per(c.beyond_sight, c.agent_steps),
                })
                .collect(),
            counts: tot,
        }
    }
}

/// A [`Method`] that runs `inner` (a COP method: its `aux[2]` is the merged COP) and counts
/// hallucinations of every step it is called on; rollouts through it are those of `inner`
/// (feature `torch`; [`HallucinationActor`] is the fused network's).
#[cfg(feature = "torch")]
pub struct HallucinationProbe<'a> {
    inner: &'a dyn Method,
    dims: UnitDims,
    acc: RefCell<HallucinationAccum>,
}

#[cfg(feature = "torch")]
impl<'a> HallucinationProbe<'a> {
    /// A probe around `inner` with the slot indices `dims`.
    pub fn new(inner: &'a dyn Method, dims: UnitDims) -> Self {
        HallucinationProbe {
            inner,
            dims,
            acc: RefCell::new(HallucinationAccum::default()),
        }
    }

    /// The rates so far.
    pub fn summary(&self) -> HallucinationSteps {
        self.acc.borrow().summary(self.dims.sight)
    }
}

#[cfg(feature = "torch")]
impl Method for HallucinationProbe<'_> {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        self.inner.initial_carry(ego_s0)
    }
    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let out = self.inner.step(inp, carry);
        if let Some(cop) = out.aux.get(2) {
            let c = count_step(cop, &inp.ego, &inp.alive, &self.dims);
            self.acc.borrow_mut().add(inp.t as usize, &c);
        }
        out
    }
    fn step_metric(&self, out: &MethodStep, inp: &StepInputs) -> Option<(f64, f64)> {
        self.inner.step_metric(out, inp)
    }
}

/// A fused COP [`FusedActor`] that counts hallucinations of every step it takes; rollouts
/// through it are those of the actor.
pub struct HallucinationActor<'a> {
    inner: FusedActor<'a>,
    dims: UnitDims,
    acc: HallucinationAccum,
    alive: Vec<f32>,
}

impl<'a> HallucinationActor<'a> {
    /// A probe around `inner` (a COP network) with the slot indices `dims`.
    pub fn new(inner: FusedActor<'a>, dims: UnitDims) -> Self {
        HallucinationActor {
            inner,
            dims,
            acc: HallucinationAccum::default(),
            alive: Vec::new(),
        }
    }

    /// The rates so far.
    pub fn summary(&self) -> HallucinationSteps {
        self.acc.summary(self.dims.sight)
    }
}

impl Actor for HallucinationActor<'_> {
    fn begin(&mut self, k: usize, ego_s0: &[f32]) {
        self.inner.begin(k, ego_s0);
    }

    fn step(&mut self, x: &StepData<'_>, q: &mut Vec<f32>) -> Option<(f64, f64)> {
        let metric = self.inner.step(x, q);
        if let Some(cop) = self.inner.last_cop() {
            self.alive.clear();
            self.alive.extend(x.alive.iter().map(|&v| f32::from(v)));
            let c = count_step_host(cop, x.ego, &self.alive, &self.dims);
            self.acc.add(x.t, &c);
        }
        metric
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_follow_the_swarm_definition() {
        let map = MapId::O1B10VsR1;
        let ud = UnitDims::of_map(map);
        let (n, nu) = (ud.n_agents, ud.n_units());
        assert_eq!((n, nu), (11, 12));
        let e = ud.row.iter().map(|r| r.len()).sum::<usize>() as i64;
        // One world, agent 0 alive, everyone else dead; truth: only unit 11 (the Roach) and
        // agent 0 alive.
        let mut ego = vec![0f32; n * e as usize];
        let mut cop = vec![0f32; n * e as usize];
        let r = |i: usize, k: usize| i * e as usize + k;
        ego[r(0, ud.health[0])] = 1.0;
        ego[r(0, ud.health[11])] = 1.0;
        ego[r(0, ud.dx[11])] = 0.5;
        // Agent 0's COP: unit 1 (dead) present at distance 4 cells (within sight), unit 2
        // (dead) present at 20 cells (beyond), unit 3 (dead) at health 0.05 (absent), the Roach
        // (alive) absent: 1 within, 1 beyond, 1 missed.
        cop[r(0, ud.health[1])] = 0.9;
        cop[r(0, ud.dx[1])] = 4.0 / 32.0;
        cop[r(0, ud.health[2])] = 0.5;
        cop[r(0, ud.dy[2])] = 20.0 / 32.0;
        cop[r(0, ud.health[3])] = 0.05;
        // Agent 1 is dead: its hallucinations are not counted.
        cop[r(1, ud.health[2])] = 1.0;
        let mut alive = vec![0f32; n];
        alive[0] = 1.0;
        let c = count_step_host(&cop, &ego, &alive, &ud);
        assert_eq!(
            c,
            HallucinationCounts {
                agent_steps: 1.0,
                within_sight: 1.0,
                beyond_sight: 1.0,
                missed: 1.0
            }
        );
        #[cfg(feature = "torch")]
        {
            let t = |v: &[f32]| Tensor::from_slice(v).reshape([1, n as i64, e]);
            let alive = Tensor::from_slice(&alive).reshape([1, n as i64]);
            assert_eq!(count_step(&t(&cop), &t(&ego), &alive, &ud), c);
        }
        let mut acc = HallucinationAccum::default();
        acc.add(3, &c);
        acc.add(3, &c);
        let s = acc.summary(ud.sight);
        assert_eq!(s.per_step.len(), 1);
        assert_eq!(s.per_step[0].t, 3);
        assert_eq!(s.within_sight_per_agent_step, 1.0);
        assert_eq!(s.counts.agent_steps, 2.0);
    }
}
