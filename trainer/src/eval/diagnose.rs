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
//!   decoded `u` is nearer the true `r` than the true `u` there.
//! - **Dead slots** ([`DeadSlots`]): the true row of a dead (or never spawned) unit is all zero,
//!   i.e. health 0 *at the agent's own position*; what the COP decodes for such slots.
//! - **Hallucinations** per time step ([`super::hallucination`], the swarm's definition).

use super::hallucination::{count_step, HallucinationAccum, HallucinationSteps, UnitDims};
use crate::config::TrainConfig;
use crate::env::EnvDims;
use crate::methods::cop::CopAgent;
use crate::methods::{Method, MethodStep, StepInputs};
use crate::runner::{Policy, Runner};
use crate::seeds::episode_seed;
use crate::train::{find_checkpoint, EnvFactory, TrainError};
use firmware_sim::outcome::{EpisodeEnd, Outcome};
use firmware_sim::world::{MapId, UnitKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::cell::RefCell;
use std::path::Path;
use tch::{nn, Device, Kind, Tensor};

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
    steps: Vec<[f64; 17]>,
    // first-step ablation: hidden agents, unit-row shift, ref-row shift
    first: [f64; 3],
    dead: [f64; 5],
    halluc: HallucinationAccum,
}

struct Probe<'a> {
    cop: &'a CopAgent,
    ud: &'a UnitDims,
    unit: usize,
    ref_unit: Option<usize>,
    at_steps: &'a [usize],
    silence: bool,
    sums: RefCell<Sums>,
}

fn sum(x: &Tensor) -> f64 {
    x.sum(Kind::Float).double_value(&[])
}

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
        let mut r = [0f64; 17];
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
        if s.steps.len() < self.at_steps.len() {
            s.steps.resize(self.at_steps.len(), [0.0; 17]);
        }
        for (a, b) in s.steps[k].iter_mut().zip(r) {
            *a += b;
        }
    }
}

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

/// Diagnoses `cop` (a COP agent network for `map`) on the laydown `name` built by `make`.
pub fn diagnose(
    cop: &CopAgent,
    map: MapId,
    name: &str,
    make: &EnvFactory<'_>,
    opts: &DiagnoseOptions,
) -> Result<S0Diagnosis, TrainError> {
    let ud = UnitDims::of_map(map);
    let unit = opts.unit.unwrap_or(ud.n_agents);
    let ref_unit = opts.ref_unit.or_else(|| default_ref_unit(map));
    if unit >= ud.n_units() || ref_unit.is_some_and(|r| r >= ud.n_units() || r == unit) {
        return Err(TrainError::Run(format!(
            "unit {unit} / reference {ref_unit:?}: need distinct slots below {}",
            ud.n_units()
        )));
    }
    let envs = (0..opts.n_envs.max(1))
        .map(make)
        .collect::<Result<Vec<_>, _>>()?;
    let mut runner = Runner::new(envs, Device::Cpu)?;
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
    let div = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
    let (mx, my) = (div(s.sx, s.m), div(s.sy, s.m));
    let cov = div(s.sxy, s.m) - mx * my;
    let (vx, vy) = (div(s.sxx, s.m) - mx * mx, div(s.syy, s.m) - my * my);
    let steps = opts
        .at_steps
        .iter()
        .enumerate()
        .map(|(k, &t)| {
            let r = s.steps.get(k).copied().unwrap_or([0.0; 17]);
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
            }
        })
        .collect();
    Ok(S0Diagnosis {
        laydown: name.to_string(),
        no_messages: opts.no_messages,
        unit,
        ref_unit,
        outcome: Outcome::of(ends),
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
    })
}

/// A run's online COP network, loaded from its checkpoint (`online.agent.*` of
/// `params.safetensors`, as `Learner::load_online` reads them).
pub struct LoadedCop {
    /// The run's config.
    pub cfg: TrainConfig,
    /// The map.
    pub map: MapId,
    /// Its parameters.
    pub vs: nn::VarStore,
    /// The network.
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
    let vs = nn::VarStore::new(Device::Cpu);
    let cop = CopAgent::new(&(vs.root() / "agent"), &dims, &cfg)
        .map_err(|e| TrainError::Run(e.to_string()))?;
    let path = ck.join("params.safetensors");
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
    Ok(LoadedCop { cfg, map, vs, cop })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fresh() -> (nn::VarStore, CopAgent, MapId) {
        tch::manual_seed(3);
        let map = MapId::O1B10VsR1;
        let cfg = TrainConfig {
            method: "cop".into(),
            ..TrainConfig::default()
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let cop = CopAgent::new(
            &(vs.root() / "agent"),
            &crate::export::world_dims(map),
            &cfg,
        )
        .unwrap();
        (vs, cop, map)
    }

    #[test]
    fn diagnose_reports_consistent_numbers() {
        let (vs, cop, map) = fresh();
        let make = crate::sim::factory("1o_10b_vs_1r", "train").unwrap();
        let opts = DiagnoseOptions {
            episodes: 2,
            n_envs: 2,
            at_steps: vec![0, 3],
            ..DiagnoseOptions::default()
        };
        let d = diagnose(&cop, map, "train", make.as_ref(), &opts).unwrap();
        assert_eq!((d.unit, d.ref_unit), (11, Some(10)));
        // Every agent's s0 holds the Roach (alive at reset), exactly the ego state at t = 0.
        assert_eq!(d.s0.agents, 22);
        assert_eq!(d.s0.present_fraction, 1.0);
        assert_eq!(d.s0.max_abs_diff_to_ego_t0, 0.0);
        assert_eq!(d.init.agents, 22);
        assert_eq!(d.steps[0].agent_steps, 22.0);
        assert!(d.init.pos_err_cells > 0.0 && d.init.ablate_shift_cells > 0.0);
        // A dead slot is the all-zero row.
        assert_eq!(d.dead_slots.true_row_max_abs, 0.0);
        assert_eq!(d.hallucinations.per_step[0].t, 0);
        // Zeroing W_init's columns of the Roach's row: s0's Roach entry can no longer matter.
        let row = UnitDims::of_map(map).row[11].clone();
        tch::no_grad(|| {
            let w = vs.variables()["agent.init.weight"].shallow_clone();
            for k in row {
                let _ = w.narrow(1, k as i64, 1).fill_(0.0);
            }
        });
        let d2 = diagnose(&cop, map, "train", make.as_ref(), &opts).unwrap();
        assert!(d2.init.ablate_shift_cells < 1e-6, "{:?}", d2.init);
        assert!(
            d2.first_step.unit_row_shift_cells < 1e-6,
            "{:?}",
            d2.first_step
        );
        assert!(d.first_step.hidden_agents > 0.0);
        // No messages: the same initial decode, episodes still run.
        let d3 = diagnose(
            &cop,
            map,
            "train",
            make.as_ref(),
            &DiagnoseOptions {
                no_messages: true,
                ..opts.clone()
            },
        )
        .unwrap();
        assert_eq!(d3.init, d2.init);
        assert!(d3.no_messages);
    }

    #[test]
    fn default_reference_is_the_overlord() {
        assert_eq!(default_ref_unit(MapId::O1B10VsR1), Some(10));
        assert_eq!(default_ref_unit(MapId::O1R2VsR4), Some(0));
        assert_eq!(default_ref_unit(MapId::S3VsZ5), None);
    }
}
