//! `cop-train diagnose-s0`: does a trained COP agent use the initial state `s0`?
//!
//! Greedy episodes of a COP run on a laydown (the evaluation's seed set,
//! `episode_seed(seed, laydown, 0, k)`), optionally with every inbox emptied (`no_messages`:
//! the link mask is zeroed after every step, so `z_cop = 0`, what the runtime computes for an
//! empty inbox). For one unit slot `u` (default: the first enemy, the Roach on 1o_10b_vs_1r) and
//! a reference slot `r` (default: the Overlord on the `1o` maps) it reports, over alive agents:
//!
//! - **s0 entry** ([`S0Entry`]): whether `u`'s row of the egocentric `s0` is filled (health > 0)
//!   and equals the true ego state at `t = 0`, and how often `u` is within sight at `t = 0` (what
//!   the observation alone could supply).
//! - **Initial decode** ([`InitDecode`]): `s'_init = state_dec(tanh(W_init s0 + b))` (the GRU's
//!   initial state decoded, before any observation or message) against `s0`: position MSE and
//!   error in cells, the least-squares slope and correlation of decoded on true position
//!   (pooled over `dx`, `dy`: 1 = follows `s0`, 0 = ignores it), the distance from the decoded
//!   `u` to the true `r` (small: the decoder puts `u` where `r` is, the training prior on
//!   1o_10b_vs_1r), and `ablate_shift_cells`: how far the decoded `u` moves when `u`'s own row of
//!   `s0` is zeroed (0: that entry is not used at all).
//! - **Per step** ([`SlotStep`], at `at_steps`): MSE of `u`'s row of the merged COP (all its
//!   dims, and the position dims of the COP and of `s'` alone), the position error in cells
//!   where `u` is alive, split for agents that do not see `u` (`hidden_*`), and how often the
//!   decoded `u` is nearer the true `r` than the true `u` there; and where the policy has
//!   taken the agents, their true mean distance to `u` and to `r` (a picture can be right
//!   while the agents rally at `r`).
//! - **Dead slots** ([`DeadSlots`]): the true row of a dead (or never spawned) unit is all zero,
//!   i.e. health 0 *at the agent's own position*; what the COP decodes for such slots.
//! - **Hallucinations** per time step ([`super::hallucination`], the swarm's definition).
//!
//! Two probes compute these numbers: the tch one around [`crate::methods::cop::CopAgent`]
//! (feature `torch`; `cop-train diagnose-s0` runs it when the feature is on, as it always did)
//! and the fused one around [`crate::fused::cop::CopNet`] ([`diagnose_fused`], the same sums
//! on host arrays; run without the feature).

use super::hallucination::{count_step_host, HallucinationAccum, HallucinationSteps, UnitDims};
use crate::config::TrainConfig;
use crate::env::EnvDims;
use crate::fused::cop::CopNet;
use crate::fused::learner::AgentNet;
use crate::fused::params::View;
use crate::fused::{FusedActor, FusedLearner};
use crate::runner::{Actor, Policy, Runner, StepData};
use crate::seeds::episode_seed;
use crate::train::{find_checkpoint, EnvFactory, TrainError};
use firmware_sim::outcome::{EpisodeEnd, Outcome};
use firmware_sim::world::{MapId, UnitKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::Path;
#[cfg(feature = "torch")]
use {
    super::hallucination::count_step,
    crate::methods::cop::CopAgent,
    crate::methods::{Method, MethodStep, StepInputs},
    std::cell::RefCell,
    tch::{nn, Device, Kind, Tensor},
};

/// What to run.
#[derive(Clone, Debug, PartialEq)]
pub struct DiagnoseOptions {
    /// Greedy episodes.
    pub episodes: usize,
    /// Worlds in parallel.
    pub n_envs: usize,
    /// Evaluation seed (episode seeds `episode_seed(seed, laydown, 0, k)`, as `eval`).
    pub seed: u64,
    /// Time steps of the per-step rows.
    pub at_steps: Vec<usize>,
    /// Empty every inbox (no messages).
    pub no_messages: bool,
    /// Unit slot to diagnose (`None`: the first enemy).
    pub unit: Option<usize>,
    /// Reference slot (`None`: the Overlord where the map has one).
    pub ref_unit: Option<usize>,
}

impl Default for DiagnoseOptions {
    fn default() -> Self {
        DiagnoseOptions {
            episodes: 200,
            n_envs: 8,
            seed: 20_000,
            at_steps: vec![0, 10, 25],
            no_messages: false,
            unit: None,
            ref_unit: None,
        }
    }
}

/// The unit's row of the egocentric `s0`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct S0Entry {
    /// Agents (all alive at `t = 0`).
    pub agents: usize,
    /// Share of agents whose `s0` row of the unit is filled (health > 0).
    pub present_fraction: f64,
    /// Largest `|s0 - ego_0|` over the unit's row (0: `s0` is the true state at `t = 0`).
    pub max_abs_diff_to_ego_t0: f64,
    /// Share of agents that see the unit at `t = 0` (alive and nearer than sight).
    pub visible_at_t0_fraction: f64,
}

/// The GRU's initial state decoded (`s'_init`) vs `s0`, for the unit's position.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct InitDecode {
    /// Agents.
    pub agents: usize,
    /// MSE of the position dims (`dx`, `dy`, ego units of 1/32 map).
    pub pos_mse: f64,
    /// Mean Euclidean error of the decoded position, cells.
    pub pos_err_cells: f64,
    /// Least-squares slope of decoded on true position (pooled `dx`, `dy`, centred).
    pub slope: f64,
    /// Correlation of decoded and true position.
    pub corr: f64,
    /// Mean distance from the decoded unit to the true reference unit, cells (`None`: no
    /// reference).
    pub err_to_ref_cells: Option<f64>,
    /// Mean true distance between the unit and the reference unit, cells.
    pub true_unit_to_ref_cells: Option<f64>,
    /// Mean shift of the decoded position when the unit's own `s0` row is zeroed, cells.
    pub ablate_shift_cells: f64,
    /// Mean shift of the decoded unit's position when the reference unit's `s0` row is zeroed
    /// instead, cells (large next to `ablate_shift_cells`: the decoder reads the unit's position
    /// off the reference unit).
    pub ablate_ref_shift_cells: Option<f64>,
    /// Mean decoded health of the unit.
    pub health_mean: f64,
}

/// The unit's slot at one time step, over alive agents.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SlotStep {
    /// Time step.
    pub t: usize,
    /// Alive agent steps.
    pub agent_steps: f64,
    /// Share of them where the unit is alive.
    pub unit_alive_fraction: f64,
    /// Share of them that see the unit.
    pub visible_fraction: f64,
    /// MSE of the unit's whole row of the merged COP vs the true ego state.
    pub cop_mse: f64,
    /// MSE of the position dims of the merged COP.
    pub cop_pos_mse: f64,
    /// MSE of the position dims of the state decoder `s'` alone.
    pub state_pos_mse: f64,
    /// Mean position error of the merged COP where the unit is alive, cells.
    pub pos_err_cells: f64,
    /// Alive agent steps where the unit is alive and not seen.
    pub hidden_agent_steps: f64,
    /// Mean position error there, cells.
    pub hidden_pos_err_cells: f64,
    /// Share of those where the decoded unit is nearer the true reference unit than the true
    /// unit (`None`: no reference).
    pub hidden_nearer_ref_fraction: Option<f64>,
    /// Least-squares slope of the decoded on the true position there (pooled `dx`, `dy`).
    pub hidden_slope: f64,
    /// Their correlation.
    pub hidden_corr: f64,
    /// Where the policy takes the agents: their mean true distance to the unit (alive agents
    /// other than the reference unit, the unit alive), cells.
    pub agent_dist_cells: f64,
    /// The same agents' mean true distance to the reference unit, cells (`None`: no reference).
    pub agent_dist_to_ref_cells: Option<f64>,
}

/// At `t = 0`, for the agents that do not see the unit (their only source of it is `s0`: no
/// message has arrived yet), how far the decoded unit of the real first step moves when a row
/// of `s0` is zeroed before `h_0 = tanh(W_init s0 + b)`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FirstStepAblation {
    /// Agents (not seeing the unit at `t = 0`, unit alive).
    pub hidden_agents: f64,
    /// Mean shift when the unit's own row is zeroed, cells.
    pub unit_row_shift_cells: f64,
    /// Mean shift when the reference unit's row is zeroed, cells.
    pub ref_row_shift_cells: Option<f64>,
}

/// What the COP decodes for slots whose unit is dead (or never spawned), agents alive, the
/// agent's own slot excluded, all steps.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct DeadSlots {
    /// Dead-slot agent steps.
    pub slot_steps: f64,
    /// Largest `|ego|` over their true rows (0: a dead unit is the all-zero row, i.e. health 0
    /// at the agent's own position).
    pub true_row_max_abs: f64,
    /// Mean decoded health.
    pub cop_health_mean: f64,
    /// Share decoded as present (health > 0.1: a hallucination).
    pub present_fraction: f64,
    /// Mean decoded distance from the agent, cells.
    pub cop_dist_cells_mean: f64,
}

/// The diagnosis of one laydown.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct S0Diagnosis {
    /// Laydown name or file.
    pub laydown: String,
    /// Inboxes emptied.
    pub no_messages: bool,
    /// Unit slot diagnosed.
    pub unit: usize,
    /// Reference slot.
    pub ref_unit: Option<usize>,
    /// How the greedy episodes ended (the shared outcome, flattened into the JSON).
    #[serde(flatten)]
    pub outcome: Outcome,
    /// Merged-COP MSE over all dims, alive agents, all steps (the `eval` metric).
    pub cop_mse: f64,
    /// The unit's `s0` row.
    pub s0: S0Entry,
    /// `s'_init` vs `s0`.
    pub init: InitDecode,
    /// Row ablations of `s0` seen through the real first step.
    pub first_step: FirstStepAblation,
    /// Per step.
    pub steps: Vec<SlotStep>,
    /// Dead slots.
    pub dead_slots: DeadSlots,
    /// Hallucinations per time step.
    pub hallucinations: HallucinationSteps,
}

/// The default reference slot of a map: its Overlord (the unit that training starts next to the
/// Roach on 1o_10b_vs_1r), if any.
pub fn default_ref_unit(map: MapId) -> Option<usize> {
    let mut k = 0;
    for &(kind, count) in map.allies() {
        if kind == UnitKind::Overlord {
            return Some(k);
        }
        k += count;
    }
    None
}

#[derive(Default)]
struct Sums {
    // s0 entry
    s0_agents: f64,
    s0_present: f64,
    s0_diff: f64,
    vis0: f64,
    #[cfg(feature = "torch")]
    s0: Option<Tensor>,
    // init decode
    n: f64,
    se: f64,
    err: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
    m: f64,
    to_ref: f64,
    true_to_ref: f64,
    shift: f64,
    ref_shift: f64,
    health: f64,
    // per step: [agent steps, unit alive, visible, cop se, cop pos se, state pos se,
    // err sum (alive), alive n, hidden n, hidden err, hidden nearer]
    steps: Vec<[f64; NSUM]>,
    // first-step ablation: hidden agents, unit-row shift, ref-row shift
    first: [f64; 3],
    dead: [f64; 5],
    halluc: HallucinationAccum,
}

#[cfg(feature = "torch")]
struct Probe<'a> {
    cop: &'a CopAgent,
    ud: &'a UnitDims,
    unit: usize,
    ref_unit: Option<usize>,
    at_steps: &'a [usize],
    silence: bool,
    sums: RefCell<Sums>,
}

/// Sums per at-step (`Sums::steps`).
const NSUM: usize = 20;

#[cfg(feature = "torch")]
fn sum(x: &Tensor) -> f64 {
    x.sum(Kind::Float).double_value(&[])
}

#[cfg(feature = "torch")]
impl Probe<'_> {
    fn pos(&self, x: &Tensor, u: usize) -> Tensor {
        let idx = Tensor::from_slice(&[self.ud.dx[u] as i64, self.ud.dy[u] as i64]);
        x.index_select(2, &idx) * self.ud.pos_scale // [B, N, 2] cells
    }

    fn dist(a: &Tensor, b: &Tensor) -> Tensor {
        (a - b)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .sqrt()
    }

    fn not_self(&self, b: i64) -> Tensor {
        let n = self.ud.n_agents as i64;
        let mut v = vec![1f32; n as usize];
        if self.unit < self.ud.n_agents {
            v[self.unit] = 0.0;
        }
        Tensor::from_slice(&v).reshape([1, n]).expand([b, n], true)
    }

    fn record_init(&self, s0: &Tensor) {
        let h0 = self.cop.initial_hidden(s0);
        let s_init = self.cop.decode_state(&h0);
        let ablated = |u: usize| {
            let row =
                Tensor::from_slice(&self.ud.row[u].iter().map(|&k| k as i64).collect::<Vec<_>>());
            let keep =
                Tensor::ones([s0.size()[2]], (Kind::Float, s0.device())).index_fill(0, &row, 0.0);
            self.cop
                .decode_state(&self.cop.initial_hidden(&(s0 * keep)))
        };
        let s_abl = ablated(self.unit);
        let w = self.not_self(s0.size()[0]);
        let (pt, pd, pa) = (
            self.pos(s0, self.unit),
            self.pos(&s_init, self.unit),
            self.pos(&s_abl, self.unit),
        );
        let wl = w.unsqueeze(2);
        let mut s = self.sums.borrow_mut();
        s.n += sum(&w);
        s.se += sum(&((&pd - &pt).square() * &wl)) / (self.ud.pos_scale * self.ud.pos_scale);
        s.err += sum(&(Self::dist(&pd, &pt) * &w));
        s.sx += sum(&(&pt * &wl));
        s.sy += sum(&(&pd * &wl));
        s.sxx += sum(&(pt.square() * &wl));
        s.syy += sum(&(pd.square() * &wl));
        s.sxy += sum(&(&pt * &pd * &wl));
        s.m += 2.0 * sum(&w);
        s.shift += sum(&(Self::dist(&pd, &pa) * &w));
        s.health += sum(&(s_init.select(2, self.ud.health[self.unit] as i64) * &w));
        if let Some(r) = self.ref_unit {
            let pr = self.pos(s0, r);
            s.to_ref += sum(&(Self::dist(&pd, &pr) * &w));
            s.true_to_ref += sum(&(Self::dist(&pt, &pr) * &w));
            let pra = self.pos(&ablated(r), self.unit);
            s.ref_shift += sum(&(Self::dist(&pd, &pra) * &w));
        }
        s.s0_agents += sum(&w);
        s.s0_present += sum(&(s0.select(2, self.ud.health[self.unit] as i64).gt(0.0) * &w));
        s.s0 = Some(s0.shallow_clone());
    }

    /// `s'` of step 0 with `h_0` from `s0` with slot `u`'s row zeroed.
    fn first_step_ablated(
        &self,
        inp: &StepInputs,
        carry: &[Tensor],
        s0: &Tensor,
        u: usize,
    ) -> Tensor {
        let row = Tensor::from_slice(&self.ud.row[u].iter().map(|&k| k as i64).collect::<Vec<_>>());
        let keep =
            Tensor::ones([s0.size()[2]], (Kind::Float, s0.device())).index_fill(0, &row, 0.0);
        let mut c: Vec<Tensor> = carry.iter().map(|t| t.shallow_clone()).collect();
        c[0] = self.cop.initial_hidden(&(s0 * keep));
        self.cop.step(inp, &c).aux[1].shallow_clone()
    }

    fn record_first(&self, inp: &StepInputs, carry: &[Tensor], out: &MethodStep) {
        let Some(s0) = self.sums.borrow().s0.as_ref().map(|t| t.shallow_clone()) else {
            return;
        };
        let u = self.unit;
        let b = inp.alive.size()[0];
        let alive = &inp.alive * self.not_self(b);
        let hidden = inp
            .ego
            .select(2, self.ud.health[u] as i64)
            .gt(0.0)
            .to_kind(Kind::Float)
            * (1.0 - inp.vis.select(2, u as i64))
            * alive;
        let p = self.pos(&out.aux[1], u);
        let pa = self.pos(&self.first_step_ablated(inp, carry, &s0, u), u);
        let shift_ref = self.ref_unit.map(|r| {
            let pr = self.pos(&self.first_step_ablated(inp, carry, &s0, r), u);
            sum(&(Self::dist(&p, &pr) * &hidden))
        });
        let mut s = self.sums.borrow_mut();
        s.first[0] += sum(&hidden);
        s.first[1] += sum(&(Self::dist(&p, &pa) * &hidden));
        s.first[2] += shift_ref.unwrap_or(0.0);
    }

    fn record_step(&self, inp: &StepInputs, out: &MethodStep) {
        let (s_hat, cop) = (&out.aux[1], &out.aux[2]);
        let t = inp.t as usize;
        let b = inp.alive.size()[0];
        let alive = &inp.alive * self.not_self(b); // [B, N]
        let mut s = self.sums.borrow_mut();
        if t == 0 {
            if let Some(s0) = s.s0.take() {
                let row = Tensor::from_slice(
                    &self.ud.row[self.unit]
                        .iter()
                        .map(|&k| k as i64)
                        .collect::<Vec<_>>(),
                );
                let d = (s0.index_select(2, &row) - inp.ego.index_select(2, &row)).abs()
                    * alive.unsqueeze(2);
                s.s0_diff = s.s0_diff.max(d.max().double_value(&[]));
            }
            s.vis0 += sum(&(inp.vis.select(2, self.unit as i64) * &alive));
        }
        // Hallucinations and dead slots: every step.
        let c = count_step(cop, &inp.ego, &inp.alive, self.ud);
        s.halluc.add(t, &c);
        {
            let dev = cop.device();
            let n = self.ud.n_agents as i64;
            let nu = self.ud.n_units() as i64;
            let hi =
                Tensor::from_slice(&self.ud.health.iter().map(|&k| k as i64).collect::<Vec<_>>())
                    .to_device(dev);
            let idx = |v: &[usize]| {
                Tensor::from_slice(&v.iter().map(|&k| k as i64).collect::<Vec<_>>()).to_device(dev)
            };
            let not_self = 1.0 - Tensor::eye_m(n, nu, (Kind::Float, dev)).unsqueeze(0);
            let dead = inp.ego.index_select(2, &hi).le(0.0).to_kind(Kind::Float)
                * inp.alive.unsqueeze(2)
                * not_self; // [B, N, U]
            let ch = cop.index_select(2, &hi);
            let cd = (cop.index_select(2, &idx(&self.ud.dx)).square()
                + cop.index_select(2, &idx(&self.ud.dy)).square())
            .sqrt()
                * self.ud.pos_scale;
            s.dead[0] += sum(&dead);
            for (u, r) in self.ud.row.iter().enumerate() {
                let m = dead.select(2, u as i64).unsqueeze(2);
                let v = (inp.ego.index_select(2, &idx(r)).abs() * m)
                    .max()
                    .double_value(&[]);
                s.dead[1] = s.dead[1].max(v);
            }
            s.dead[2] += sum(&(&ch * &dead));
            s.dead[3] += sum(&(ch.gt(super::hallucination::HEALTH_THRESHOLD) * &dead));
            s.dead[4] += sum(&(cd * &dead));
        }
        let Some(k) = self.at_steps.iter().position(|&x| x == t) else {
            return;
        };
        let u = self.unit;
        let row = Tensor::from_slice(&self.ud.row[u].iter().map(|&k| k as i64).collect::<Vec<_>>());
        let f = self.ud.row[u].len() as f64;
        let (pt, pc, ps) = (self.pos(&inp.ego, u), self.pos(cop, u), self.pos(s_hat, u));
        let sc2 = self.ud.pos_scale * self.ud.pos_scale;
        let ualive = inp
            .ego
            .select(2, self.ud.health[u] as i64)
            .gt(0.0)
            .to_kind(Kind::Float)
            * &alive;
        let vis = inp.vis.select(2, u as i64) * &alive;
        let hidden = &ualive * (1.0 - inp.vis.select(2, u as i64));
        let wl = alive.unsqueeze(2);
        let err = Self::dist(&pc, &pt);
        let mut r = [0f64; NSUM];
        r[0] = sum(&alive);
        r[1] = sum(&ualive);
        r[2] = sum(&vis);
        r[3] =
            sum(&((cop.index_select(2, &row) - inp.ego.index_select(2, &row)).square() * &wl)) / f;
        r[4] = sum(&((&pc - &pt).square() * &wl)) / (2.0 * sc2);
        r[5] = sum(&((&ps - &pt).square() * &wl)) / (2.0 * sc2);
        r[6] = sum(&(&err * &ualive));
        r[7] = sum(&ualive);
        r[8] = sum(&hidden);
        r[9] = sum(&(&err * &hidden));
        if let Some(ru) = self.ref_unit {
            let pr = self.pos(&inp.ego, ru);
            let nearer = Self::dist(&pc, &pr).lt_tensor(&err).to_kind(Kind::Float);
            r[10] = sum(&(nearer * &hidden));
        }
        let hl = hidden.unsqueeze(2);
        r[11] = sum(&(&pt * &hl));
        r[12] = sum(&(&pc * &hl));
        r[13] = sum(&(pt.square() * &hl));
        r[14] = sum(&(pc.square() * &hl));
        r[15] = sum(&(&pt * &pc * &hl));
        r[16] = 2.0 * sum(&hidden);
        // Where the agents are (the policy, not the picture): true distance to the unit and
        // to the reference unit, over agents other than the reference unit itself.
        let mover = match self.ref_unit {
            Some(ru) if ru < self.ud.n_agents => {
                let n = self.ud.n_agents as i64;
                let mut v = vec![1f32; n as usize];
                v[ru] = 0.0;
                &ualive * Tensor::from_slice(&v).reshape([1, n])
            }
            _ => ualive.shallow_clone(),
        };
        let origin = pt.zeros_like();
        r[17] = sum(&(Self::dist(&pt, &origin) * &mover));
        if let Some(ru) = self.ref_unit {
            r[18] = sum(&(Self::dist(&self.pos(&inp.ego, ru), &origin) * &mover));
        }
        r[19] = sum(&mover);
        if s.steps.len() < self.at_steps.len() {
            s.steps.resize(self.at_steps.len(), [0.0; NSUM]);
        }
        for (a, b) in s.steps[k].iter_mut().zip(r) {
            *a += b;
        }
    }
}

#[cfg(feature = "torch")]
impl Method for Probe<'_> {
    fn name(&self) -> &'static str {
        "cop"
    }
    fn initial_carry(&self, ego_s0: &Tensor) -> Vec<Tensor> {
        self.record_init(ego_s0);
        self.cop.initial_carry(ego_s0)
    }
    fn step(&self, inp: &StepInputs, carry: &[Tensor]) -> MethodStep {
        let mut out = self.cop.step(inp, carry);
        if inp.t == 0 {
            self.record_first(inp, carry, &out);
        }
        self.record_step(inp, &out);
        if self.silence {
            // carry = [h, sent messages, links]: no links, so the next inbox is empty.
            out.carry[2] = out.carry[2].zeros_like();
        }
        out
    }
    fn step_metric(&self, out: &MethodStep, inp: &StepInputs) -> Option<(f64, f64)> {
        self.cop.step_metric(out, inp)
    }
}

/// The unit and reference slots of `opts` on `map` (defaults filled in), checked.
fn slots(
    ud: &UnitDims,
    map: MapId,
    opts: &DiagnoseOptions,
) -> Result<(usize, Option<usize>), TrainError> {
    let unit = opts.unit.unwrap_or(ud.n_agents);
    let ref_unit = opts.ref_unit.or_else(|| default_ref_unit(map));
    if unit >= ud.n_units() || ref_unit.is_some_and(|r| r >= ud.n_units() || r == unit) {
        return Err(TrainError::Run(format!(
            "unit {unit} / reference {ref_unit:?}: need distinct slots below {}",
            ud.n_units()
        )));
    }
    Ok((unit, ref_unit))
}

/// Diagnoses `cop` (a tch COP agent network for `map`) on the laydown `name` built by `make`
/// (feature `torch`; [`diagnose_fused`] is the fused network's).
#[cfg(feature = "torch")]
pub fn diagnose(
    cop: &CopAgent,
    map: MapId,
    name: &str,
    make: &EnvFactory<'_>,
    opts: &DiagnoseOptions,
) -> Result<S0Diagnosis, TrainError> {
    let ud = UnitDims::of_map(map);
    let (unit, ref_unit) = slots(&ud, map, opts)?;
    let envs = (0..opts.n_envs.max(1))
        .map(make)
        .collect::<Result<Vec<_>, _>>()?;
    let mut runner = Runner::new(envs)?;
    let probe = Probe {
        cop,
        ud: &ud,
        unit,
        ref_unit,
        at_steps: &opts.at_steps,
        silence: opts.no_messages,
        sums: RefCell::new(Sums::default()),
    };
    let seeds: Vec<u64> = (0..opts.episodes as u64)
        .map(|i| episode_seed(opts.seed, name, 0, i))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (mut ends, mut ms, mut mc) = (Vec::new(), 0.0f64, 0.0f64);
    for chunk in seeds.chunks(runner.n_envs()) {
        for (ep, x) in runner.run(&probe, chunk, Policy::Greedy, &mut rng)? {
            ends.push(EpisodeEnd {
                won: ep.won,
                timeout: ep.timeout,
                ret: f64::from(ep.ret()),
                steps: ep.len as u64,
            });
            ms += x.metric_sum;
            mc += x.metric_count;
        }
    }
    let s = probe.sums.into_inner();
    Ok(summarize(
        s,
        name,
        opts,
        (unit, ref_unit),
        Outcome::of(ends),
        (ms, mc),
        &ud,
    ))
}

/// The diagnosis from the probe's sums.
fn summarize(
    s: Sums,
    name: &str,
    opts: &DiagnoseOptions,
    (unit, ref_unit): (usize, Option<usize>),
    outcome: Outcome,
    (ms, mc): (f64, f64),
    ud: &UnitDims,
) -> S0Diagnosis {
    let div = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
    let (mx, my) = (div(s.sx, s.m), div(s.sy, s.m));
    let cov = div(s.sxy, s.m) - mx * my;
    let (vx, vy) = (div(s.sxx, s.m) - mx * mx, div(s.syy, s.m) - my * my);
    let steps = opts
        .at_steps
        .iter()
        .enumerate()
        .map(|(k, &t)| {
            let r = s.steps.get(k).copied().unwrap_or([0.0; NSUM]);
            let (hx, hy) = (div(r[11], r[16]), div(r[12], r[16]));
            let hcov = div(r[15], r[16]) - hx * hy;
            let (hvx, hvy) = (div(r[13], r[16]) - hx * hx, div(r[14], r[16]) - hy * hy);
            SlotStep {
                t,
                agent_steps: r[0],
                unit_alive_fraction: div(r[1], r[0]),
                visible_fraction: div(r[2], r[0]),
                cop_mse: div(r[3], r[0]),
                cop_pos_mse: div(r[4], r[0]),
                state_pos_mse: div(r[5], r[0]),
                pos_err_cells: div(r[6], r[7]),
                hidden_agent_steps: r[8],
                hidden_pos_err_cells: div(r[9], r[8]),
                hidden_nearer_ref_fraction: ref_unit.map(|_| div(r[10], r[8])),
                hidden_slope: div(hcov, hvx),
                hidden_corr: div(hcov, (hvx * hvy).sqrt()),
                agent_dist_cells: div(r[17], r[19]),
                agent_dist_to_ref_cells: ref_unit.map(|_| div(r[18], r[19])),
            }
        })
        .collect();
    S0Diagnosis {
        laydown: name.to_string(),
        no_messages: opts.no_messages,
        unit,
        ref_unit,
        outcome,
        cop_mse: div(ms, mc),
        s0: S0Entry {
            agents: s.s0_agents as usize,
            present_fraction: div(s.s0_present, s.s0_agents),
            max_abs_diff_to_ego_t0: s.s0_diff,
            visible_at_t0_fraction: div(s.vis0, s.s0_agents),
        },
        init: InitDecode {
            agents: s.n as usize,
            pos_mse: div(s.se, s.m),
            pos_err_cells: div(s.err, s.n),
            slope: div(cov, vx),
            corr: div(cov, (vx * vy).sqrt()),
            err_to_ref_cells: ref_unit.map(|_| div(s.to_ref, s.n)),
            true_unit_to_ref_cells: ref_unit.map(|_| div(s.true_to_ref, s.n)),
            ablate_shift_cells: div(s.shift, s.n),
            ablate_ref_shift_cells: ref_unit.map(|_| div(s.ref_shift, s.n)),
            health_mean: div(s.health, s.n),
        },
        first_step: FirstStepAblation {
            hidden_agents: s.first[0],
            unit_row_shift_cells: div(s.first[1], s.first[0]),
            ref_row_shift_cells: ref_unit.map(|_| div(s.first[2], s.first[0])),
        },
        steps,
        dead_slots: DeadSlots {
            slot_steps: s.dead[0],
            true_row_max_abs: s.dead[1],
            cop_health_mean: div(s.dead[2], s.dead[0]),
            present_fraction: div(s.dead[3], s.dead[0]),
            cop_dist_cells_mean: div(s.dead[4], s.dead[0]),
        },
        hallucinations: s.halluc.summary(ud.sight),
    }
}

/// The fused probe: a [`FusedActor`] whose steps feed the same sums as the tch [`Probe`],
/// computed on host arrays in `f32` per element and `f64` sums.
struct FusedProbe<'a> {
    net: &'a CopNet,
    view: View<'a>,
    inner: FusedActor<'a>,
    /// Acts on the first step from an `s0` with one slot's row zeroed.
    ablated: FusedActor<'a>,
    e: usize,
    n_units: usize,
    ud: &'a UnitDims,
    unit: usize,
    ref_unit: Option<usize>,
    at_steps: &'a [usize],
    silence: bool,
    sums: Sums,
    s0: Vec<f32>,
    s0_pending: bool,
    s_hat: Vec<f32>,
    cop: Vec<f32>,
    alive: Vec<f32>,
    h: Vec<f32>,
    q: Vec<f32>,
}

/// Position of slot `u` in row `r` of `x` (`[R, E]`), cells.
fn pos_of(x: &[f32], e: usize, r: usize, ud: &UnitDims, u: usize) -> [f32; 2] {
    let sc = ud.pos_scale as f32;
    [x[r * e + ud.dx[u]] * sc, x[r * e + ud.dy[u]] * sc]
}

fn dist2(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

impl FusedProbe<'_> {
    fn not_self(&self, r: usize) -> f64 {
        let i = r % self.ud.n_agents;
        if self.unit < self.ud.n_agents && i == self.unit {
            0.0
        } else {
            1.0
        }
    }

    /// `s0` with slot `u`'s row zeroed.
    fn ablate(&self, s0: &[f32], u: usize) -> Vec<f32> {
        let mut x = s0.to_vec();
        for r in 0..x.len() / self.e {
            for &k in &self.ud.row[u] {
                x[r * self.e + k] = 0.0;
            }
        }
        x
    }

    /// `s'_init = state_dec(tanh(W_init s0 + b))`.
    fn decode_init(&mut self, s0: &[f32]) -> Vec<f32> {
        let rows = s0.len() / self.e;
        self.net.initial_hidden(self.view, s0, rows, &mut self.h);
        let mut out = Vec::new();
        self.net.decode_state(self.view, &self.h, rows, &mut out);
        out
    }

    fn record_init(&mut self, s0: &[f32]) {
        let (e, u) = (self.e, self.unit);
        let s_init = self.decode_init(s0);
        let s_abl = self.decode_init(&self.ablate(s0, u));
        let s_abl_ref = self.ref_unit.map(|r| self.decode_init(&self.ablate(s0, r)));
        let ud = self.ud;
        let sc2 = ud.pos_scale * ud.pos_scale;
        for r in 0..s0.len() / e {
            let w = self.not_self(r);
            let (pt, pd, pa) = (
                pos_of(s0, e, r, ud, u),
                pos_of(&s_init, e, r, ud, u),
                pos_of(&s_abl, e, r, ud, u),
            );
            let s = &mut self.sums;
            s.n += w;
            s.se += w * f64::from((pd[0] - pt[0]).powi(2) + (pd[1] - pt[1]).powi(2)) / sc2;
            s.err += w * f64::from(dist2(pd, pt));
            for c in 0..2 {
                let (x, y) = (f64::from(pt[c]), f64::from(pd[c]));
                s.sx += w * x;
                s.sy += w * y;
                s.sxx += w * x * x;
                s.syy += w * y * y;
                s.sxy += w * x * y;
            }
            s.m += 2.0 * w;
            s.shift += w * f64::from(dist2(pd, pa));
            s.health += w * f64::from(s_init[r * e + ud.health[u]]);
            if let (Some(ru), Some(sar)) = (self.ref_unit, &s_abl_ref) {
                let pr = pos_of(s0, e, r, ud, ru);
                s.to_ref += w * f64::from(dist2(pd, pr));
                s.true_to_ref += w * f64::from(dist2(pt, pr));
                s.ref_shift += w * f64::from(dist2(pd, pos_of(sar, e, r, ud, u)));
            }
            s.s0_agents += w;
            s.s0_present += w * f64::from(u8::from(s0[r * e + ud.health[u]] > 0.0));
        }
    }

    /// `s'` of the first step with `h_0` from `s0` with slot `u`'s row zeroed.
    fn first_step_ablated(&mut self, x: &StepData<'_>, u: usize) -> Vec<f32> {
        let s0 = self.ablate(&self.s0, u);
        self.ablated.begin(x.k, &s0);
        self.ablated.step(x, &mut self.q);
        self.ablated.last_s_hat().expect("a COP step").to_vec()
    }

    fn record_first(&mut self, x: &StepData<'_>) {
        if !self.s0_pending {
            return;
        }
        let (e, u, nu) = (self.e, self.unit, self.n_units);
        let pa_all = self.first_step_ablated(x, u);
        let pr_all = self.ref_unit.map(|r| self.first_step_ablated(x, r));
        let ud = self.ud;
        for r in 0..self.alive.len() {
            let alive = f64::from(self.alive[r]) * self.not_self(r);
            let hidden = f64::from(u8::from(x.ego[r * e + ud.health[u]] > 0.0))
                * (1.0 - f64::from(x.vis[r * nu + u]))
                * alive;
            let p = pos_of(&self.s_hat, e, r, ud, u);
            let pa = pos_of(&pa_all, e, r, ud, u);
            let s = &mut self.sums;
            s.first[0] += hidden;
            s.first[1] += f64::from(dist2(p, pa)) * hidden;
            if let Some(pr) = &pr_all {
                s.first[2] += f64::from(dist2(p, pos_of(pr, e, r, ud, u))) * hidden;
            }
        }
    }

    fn record_step(&mut self, x: &StepData<'_>) {
        let (e, u, nu, n) = (self.e, self.unit, self.n_units, self.ud.n_agents);
        let ud = self.ud;
        let t = x.t;
        let rows = self.alive.len();
        if t == 0 {
            if self.s0_pending {
                self.s0_pending = false;
                for r in 0..rows {
                    let w = self.alive[r] * self.not_self(r) as f32;
                    for &k in &ud.row[u] {
                        let d = (self.s0[r * e + k] - x.ego[r * e + k]).abs() * w;
                        self.sums.s0_diff = self.sums.s0_diff.max(f64::from(d));
                    }
                }
            }
            for r in 0..rows {
                self.sums.vis0 +=
                    f64::from(x.vis[r * nu + u]) * f64::from(self.alive[r]) * self.not_self(r);
            }
        }
        // Hallucinations and dead slots: every step.
        let c = count_step_host(&self.cop, x.ego, &self.alive, ud);
        self.sums.halluc.add(t, &c);
        let (sc, thr) = (
            ud.pos_scale as f32,
            super::hallucination::HEALTH_THRESHOLD as f32,
        );
        for r in 0..rows {
            let i = r % n;
            for uu in 0..ud.n_units() {
                if uu == i || x.ego[r * e + ud.health[uu]] > 0.0 || self.alive[r] == 0.0 {
                    continue;
                }
                let dead = f64::from(self.alive[r]);
                let ch = self.cop[r * e + ud.health[uu]];
                let (cx, cy) = (self.cop[r * e + ud.dx[uu]], self.cop[r * e + ud.dy[uu]]);
                let cd = (cx * cx + cy * cy).sqrt() * sc;
                let s = &mut self.sums;
                s.dead[0] += dead;
                for &k in &ud.row[uu] {
                    s.dead[1] = s.dead[1].max(f64::from(x.ego[r * e + k].abs()) * dead);
                }
                s.dead[2] += f64::from(ch) * dead;
                s.dead[3] += f64::from(u8::from(ch > thr)) * dead;
                s.dead[4] += f64::from(cd) * dead;
            }
        }
        let Some(k) = self.at_steps.iter().position(|&s| s == t) else {
            return;
        };
        let f = ud.row[u].len() as f64;
        let sc2 = ud.pos_scale * ud.pos_scale;
        let mut acc = [0f64; NSUM];
        for r in 0..rows {
            let alive = f64::from(self.alive[r]) * self.not_self(r);
            let ualive = f64::from(u8::from(x.ego[r * e + ud.health[u]] > 0.0)) * alive;
            let seen = f64::from(x.vis[r * nu + u]);
            let hidden = ualive * (1.0 - seen);
            let (pt, pc, ps) = (
                pos_of(x.ego, e, r, ud, u),
                pos_of(&self.cop, e, r, ud, u),
                pos_of(&self.s_hat, e, r, ud, u),
            );
            let err = dist2(pc, pt);
            let sq =
                |a: [f32; 2], b: [f32; 2]| f64::from((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2));
            acc[0] += alive;
            acc[1] += ualive;
            acc[2] += seen * alive;
            let row_se: f32 = ud.row[u]
                .iter()
                .map(|&kk| (self.cop[r * e + kk] - x.ego[r * e + kk]).powi(2))
                .sum();
            acc[3] += f64::from(row_se) * alive / f;
            acc[4] += sq(pc, pt) * alive / (2.0 * sc2);
            acc[5] += sq(ps, pt) * alive / (2.0 * sc2);
            acc[6] += f64::from(err) * ualive;
            acc[7] += ualive;
            acc[8] += hidden;
            acc[9] += f64::from(err) * hidden;
            if let Some(ru) = self.ref_unit {
                let pr = pos_of(x.ego, e, r, ud, ru);
                acc[10] += f64::from(u8::from(dist2(pc, pr) < err)) * hidden;
            }
            for c in 0..2 {
                let (a, b) = (f64::from(pt[c]), f64::from(pc[c]));
                acc[11] += a * hidden;
                acc[12] += b * hidden;
                acc[13] += a * a * hidden;
                acc[14] += b * b * hidden;
                acc[15] += a * b * hidden;
            }
            acc[16] += 2.0 * hidden;
            let mover = match self.ref_unit {
                Some(ru) if ru < n && r % n == ru => 0.0,
                _ => ualive,
            };
            acc[17] += f64::from(dist2(pt, [0.0, 0.0])) * mover;
            if let Some(ru) = self.ref_unit {
                acc[18] += f64::from(dist2(pos_of(x.ego, e, r, ud, ru), [0.0, 0.0])) * mover;
            }
            acc[19] += mover;
        }
        let s = &mut self.sums;
        if s.steps.len() < self.at_steps.len() {
            s.steps.resize(self.at_steps.len(), [0.0; NSUM]);
        }
        for (a, b) in s.steps[k].iter_mut().zip(acc) {
            *a += b;
        }
    }
}

impl Actor for FusedProbe<'_> {
    fn begin(&mut self, k: usize, ego_s0: &[f32]) {
        self.record_init(ego_s0);
        self.s0.clear();
        self.s0.extend_from_slice(ego_s0);
        self.s0_pending = true;
        self.inner.begin(k, ego_s0);
    }

    fn step(&mut self, x: &StepData<'_>, q: &mut Vec<f32>) -> Option<(f64, f64)> {
        let metric = self.inner.step(x, q);
        self.s_hat.clear();
        self.s_hat
            .extend_from_slice(self.inner.last_s_hat().expect("a COP step"));
        self.cop.clear();
        self.cop
            .extend_from_slice(self.inner.last_cop().expect("a COP step"));
        self.alive.clear();
        self.alive.extend(x.alive.iter().map(|&v| f32::from(v)));
        if x.t == 0 {
            self.record_first(x);
        }
        self.record_step(x);
        if self.silence {
            self.inner.silence();
        }
        metric
    }
}

/// Diagnoses the fused COP network `nets` with parameters `params` (a buffer of
/// `nets.layout`) for `map` on the laydown `name` built by `make`: the numbers of the tch
/// [`Probe`], the same episodes.
pub fn diagnose_fused(
    nets: &crate::fused::Nets,
    params: &[f32],
    map: MapId,
    name: &str,
    make: &EnvFactory<'_>,
    opts: &DiagnoseOptions,
) -> Result<S0Diagnosis, TrainError> {
    let AgentNet::Cop(net) = &nets.agent else {
        return Err(TrainError::Run("diagnose-s0 needs a COP network".into()));
    };
    let ud = UnitDims::of_map(map);
    let (unit, ref_unit) = slots(&ud, map, opts)?;
    let envs = (0..opts.n_envs.max(1))
        .map(make)
        .collect::<Result<Vec<_>, _>>()?;
    let mut runner = Runner::new(envs)?;
    let mut probe = FusedProbe {
        net,
        view: View {
            layout: &nets.layout,
            data: params,
        },
        inner: FusedActor::new(nets, params),
        ablated: FusedActor::new(nets, params),
        e: nets.dims.ego_dim,
        n_units: nets.dims.n_units,
        ud: &ud,
        unit,
        ref_unit,
        at_steps: &opts.at_steps,
        silence: opts.no_messages,
        sums: Sums::default(),
        s0: Vec::new(),
        s0_pending: false,
        s_hat: Vec::new(),
        cop: Vec::new(),
        alive: Vec::new(),
        h: Vec::new(),
        q: Vec::new(),
    };
    let seeds: Vec<u64> = (0..opts.episodes as u64)
        .map(|i| episode_seed(opts.seed, name, 0, i))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (mut ends, mut ms, mut mc) = (Vec::new(), 0.0f64, 0.0f64);
    for chunk in seeds.chunks(runner.n_envs()) {
        for (ep, x) in runner.run_actor(&mut probe, chunk, Policy::Greedy, &mut rng)? {
            ends.push(EpisodeEnd {
                won: ep.won,
                timeout: ep.timeout,
                ret: f64::from(ep.ret()),
                steps: ep.len as u64,
            });
            ms += x.metric_sum;
            mc += x.metric_count;
        }
    }
    Ok(summarize(
        probe.sums,
        name,
        opts,
        (unit, ref_unit),
        Outcome::of(ends),
        (ms, mc),
        &ud,
    ))
}

/// A run's online COP network, loaded from its checkpoint (`online.agent.*` of
/// `params.safetensors`, as `Learner::load_online` reads them): the fused network always, the
/// tch one with the feature `torch`.
pub struct LoadedCop {
    /// The run's config.
    pub cfg: TrainConfig,
    /// The map.
    pub map: MapId,
    /// The fused networks.
    pub nets: crate::fused::Nets,
    /// Their online parameters.
    pub params: Vec<f32>,
    /// The tch parameters.
    #[cfg(feature = "torch")]
    pub vs: nn::VarStore,
    /// The tch network.
    #[cfg(feature = "torch")]
    pub cop: CopAgent,
}

/// Loads the COP network of the run in `run_dir`.
pub fn load_cop(run_dir: &Path) -> Result<LoadedCop, TrainError> {
    let cfg = TrainConfig::load(&run_dir.join("config.toml"))?;
    if cfg.method != "cop" {
        return Err(TrainError::Run(format!(
            "{}: method is '{}', diagnose-s0 needs a cop run",
            run_dir.display(),
            cfg.method
        )));
    }
    let map = MapId::from_name(&cfg.map)
        .ok_or_else(|| TrainError::Run(format!("map '{}' has no world", cfg.map)))?;
    let ck = find_checkpoint(run_dir)
        .ok_or_else(|| TrainError::Run(format!("{}: no checkpoint", run_dir.display())))?;
    let dims: EnvDims = crate::export::world_dims(map);
    let path = ck.join("params.safetensors");
    let fe = |e: crate::fused::FusedError| TrainError::Run(e.to_string());
    let nets = crate::fused::Nets::new(dims, &cfg).map_err(fe)?;
    let params = FusedLearner::load_online(&nets, &path).map_err(fe)?;
    #[cfg(feature = "torch")]
    let (vs, cop) = {
        let vs = nn::VarStore::new(Device::Cpu);
        let cop = CopAgent::new(&(vs.root() / "agent"), &dims, &cfg)
            .map_err(|e| TrainError::Run(e.to_string()))?;
        let saved: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&path)
            .map_err(|e| TrainError::Run(format!("{}: {e}", path.display())))?
            .into_iter()
            .collect();
        for (n, p) in vs.variables() {
            let src = saved
                .get(&format!("online.{n}"))
                .ok_or_else(|| TrainError::Run(format!("missing tensor online.{n}")))?;
            if src.size() != p.size() {
                return Err(TrainError::Run(format!("online.{n}: shape mismatch")));
            }
            tch::no_grad(|| p.shallow_clone().copy_(src));
        }
        (vs, cop)
    };
    Ok(LoadedCop {
        cfg,
        map,
        nets,
        params,
        #[cfg(feature = "torch")]
        vs,
        #[cfg(feature = "torch")]
        cop,
    })
}

/// Diagnoses a loaded run on the laydown `name`: with the feature `torch` the tch network (as
/// `diagnose-s0` always did), without it the fused one.
pub fn diagnose_run(
    run: &LoadedCop,
    name: &str,
    make: &EnvFactory<'_>,
    opts: &DiagnoseOptions,
) -> Result<S0Diagnosis, TrainError> {
    #[cfg(feature = "torch")]
    {
        tch::set_num_threads(run.cfg.torch_threads as i32);
        diagnose(&run.cop, run.map, name, make, opts)
    }
    #[cfg(not(feature = "torch"))]
    diagnose_fused(&run.nets, &run.params, run.map, name, make, opts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> TrainConfig {
        TrainConfig {
            method: "cop".into(),
            ..TrainConfig::default()
        }
    }

    fn opts() -> DiagnoseOptions {
        DiagnoseOptions {
            episodes: 2,
            n_envs: 2,
            at_steps: vec![0, 3],
            ..DiagnoseOptions::default()
        }
    }

    /// The invariants of a fresh network's diagnosis `d`, `d2` after zeroing `W_init`'s columns
    /// of the Roach's row, `d3` of `d2`'s network without messages.
    fn check(d: &S0Diagnosis, d2: &S0Diagnosis, d3: &S0Diagnosis) {
        assert_eq!((d.unit, d.ref_unit), (11, Some(10)));
        // Every agent's s0 holds the Roach (alive at reset), exactly the ego state at t = 0.
        assert_eq!(d.s0.agents, 22);
        assert_eq!(d.s0.present_fraction, 1.0);
        assert_eq!(d.s0.max_abs_diff_to_ego_t0, 0.0);
        assert_eq!(d.init.agents, 22);
        assert_eq!(d.steps[0].agent_steps, 22.0);
        assert!(d.init.pos_err_cells > 0.0 && d.init.ablate_shift_cells > 0.0);
        // The training laydown starts the Roach and the Overlord at one corner: the Banelings
        // are as far from one as from the other at t = 0.
        let (a, b) = (
            d.steps[0].agent_dist_cells,
            d.steps[0].agent_dist_to_ref_cells.unwrap(),
        );
        assert!(a > 3.0 && (a - b).abs() < 3.0, "{a} {b}");
        // A dead slot is the all-zero row.
        assert_eq!(d.dead_slots.true_row_max_abs, 0.0);
        assert_eq!(d.hallucinations.per_step[0].t, 0);
        // With W_init's Roach columns zeroed, s0's Roach entry can no longer matter.
        assert!(d2.init.ablate_shift_cells < 1e-6, "{:?}", d2.init);
        assert!(
            d2.first_step.unit_row_shift_cells < 1e-6,
            "{:?}",
            d2.first_step
        );
        assert!(d.first_step.hidden_agents > 0.0);
        // No messages: the same initial decode, episodes still run.
        assert_eq!(d3.init, d2.init);
        assert!(d3.no_messages);
    }

    #[test]
    fn fused_diagnose_reports_consistent_numbers() {
        let map = MapId::O1B10VsR1;
        let mut l = FusedLearner::new(crate::export::world_dims(map), &cfg()).unwrap();
        let make = crate::sim::factory("1o_10b_vs_1r", "train").unwrap();
        let run = |l: &FusedLearner, o: &DiagnoseOptions| {
            diagnose_fused(&l.nets, &l.params, map, "train", make.as_ref(), o).unwrap()
        };
        let d = run(&l, &opts());
        let e = l.nets.layout.find("agent.init.weight").unwrap().clone();
        for r in 0..e.shape[0] {
            for &k in &UnitDims::of_map(map).row[11] {
                l.params[e.offset + r * e.shape[1] + k] = 0.0;
            }
        }
        let d2 = run(&l, &opts());
        let d3 = run(
            &l,
            &DiagnoseOptions {
                no_messages: true,
                ..opts()
            },
        );
        check(&d, &d2, &d3);
    }

    #[cfg(feature = "torch")]
    fn fresh() -> (nn::VarStore, CopAgent, MapId) {
        tch::manual_seed(3);
        let map = MapId::O1B10VsR1;
        let vs = nn::VarStore::new(Device::Cpu);
        let cop = CopAgent::new(
            &(vs.root() / "agent"),
            &crate::export::world_dims(map),
            &cfg(),
        )
        .unwrap();
        (vs, cop, map)
    }

    #[cfg(feature = "torch")]
    #[test]
    fn diagnose_reports_consistent_numbers() {
        let (vs, cop, map) = fresh();
        let make = crate::sim::factory("1o_10b_vs_1r", "train").unwrap();
        let d = diagnose(&cop, map, "train", make.as_ref(), &opts()).unwrap();
        let row = UnitDims::of_map(map).row[11].clone();
        tch::no_grad(|| {
            let w = vs.variables()["agent.init.weight"].shallow_clone();
            for k in row {
                let _ = w.narrow(1, k as i64, 1).fill_(0.0);
            }
        });
        let d2 = diagnose(&cop, map, "train", make.as_ref(), &opts()).unwrap();
        let d3 = diagnose(
            &cop,
            map,
            "train",
            make.as_ref(),
            &DiagnoseOptions {
                no_messages: true,
                ..opts()
            },
        )
        .unwrap();
        check(&d, &d2, &d3);
    }

    /// The fused probe against the tch one on the same parameters: the same episodes, and every
    /// number equal to float rounding.
    #[cfg(feature = "torch")]
    #[test]
    fn fused_and_tch_diagnoses_agree() {
        let (vs, cop, map) = fresh();
        let nets = crate::fused::Nets::new(crate::export::world_dims(map), &cfg()).unwrap();
        let mut p = vec![0f32; nets.layout.total()];
        for (name, t) in vs.variables() {
            let e = nets.layout.find(&name).unwrap();
            let v = Vec::<f32>::try_from(t.flatten(0, -1)).unwrap();
            p[e.offset..e.offset + e.len].copy_from_slice(&v);
        }
        let make = crate::sim::factory("1o_10b_vs_1r", "train").unwrap();
        for o in [
            opts(),
            DiagnoseOptions {
                no_messages: true,
                ..opts()
            },
        ] {
            let t = diagnose(&cop, map, "train", make.as_ref(), &o).unwrap();
            let f = diagnose_fused(&nets, &p, map, "train", make.as_ref(), &o).unwrap();
            assert_eq!(t.outcome, f.outcome);
            let (tj, fj) = (
                serde_json::to_value(&t).unwrap(),
                serde_json::to_value(&f).unwrap(),
            );
            fn walk(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
                use serde_json::Value::*;
                match (a, b) {
                    (Number(x), Number(y)) => {
                        let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                        assert!(
                            (x - y).abs() <= 1e-4 * (1.0 + x.abs().max(y.abs())),
                            "{at}: tch {x} vs fused {y}"
                        );
                    }
                    (Array(x), Array(y)) => {
                        assert_eq!(x.len(), y.len(), "{at}");
                        for (i, (x, y)) in x.iter().zip(y).enumerate() {
                            walk(x, y, &format!("{at}[{i}]"));
                        }
                    }
                    (Object(x), Object(y)) => {
                        assert_eq!(x.len(), y.len(), "{at}");
                        for (k, v) in x {
                            walk(v, &y[k], &format!("{at}.{k}"));
                        }
                    }
                    _ => assert_eq!(a, b, "{at}"),
                }
            }
            walk(&tj, &fj, "diagnosis");
        }
    }

    #[test]
    fn default_reference_is_the_overlord() {
        assert_eq!(default_ref_unit(MapId::O1B10VsR1), Some(10));
        assert_eq!(default_ref_unit(MapId::O1R2VsR4), Some(0));
        assert_eq!(default_ref_unit(MapId::S3VsZ5), None);
    }
}
