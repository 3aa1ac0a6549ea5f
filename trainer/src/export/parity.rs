//! Calibration in the world and the float-vs-quantized checks: greedy-action parity
//! ([`parity_in_world`]: the candidate team in lockstep beside the float team) and its
//! attribution to the rounding steps of the int8 pipeline ([`parity_attribution`]).

use super::teams::{inboxes_of, run_episode, FloatTeam, Harness, QTeam, QuantTeam, Team};
use super::ExportError;
use crate::gptq::Grams;
use crate::seeds::episode_seed;
use firmware_sim::env::Env;
use firmware_sim::harness::{self, StepIo};
use firmware_sim::laydown::Laydown;
use firmware_sim::radio::Radio;
use firmware_sim::world::MapId;
use rayon::prelude::*;
use runtime::host::{Calibration, FakeQuant, FloatWeights};
use runtime::model::Model;
use runtime::spec::{ActPoint, Layer, LayerPath, QuantScheme, Spec};
use std::sync::Arc;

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
/// `rounded` holds the float values of the exported int8 weights (see [`super::build_model_gptq`];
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
    let scheme = spec.quant;
    let mut q2_float = wq.clone();
    q2_float.layers[Layer::Q2 as usize] = w.layers[Layer::Q2 as usize].clone();
    let per_layer: Vec<(Layer, FloatWeights)> = Layer::ALL
        .iter()
        .filter(|&&l| scheme.path(l) != LayerPath::Float)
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
    let all = FakeQuant::all_in(cal, scheme);
    for p in ActPoint::ALL.into_iter().filter(|&p| scheme.uses(p)) {
        let bits = if scheme.wide(p) { 16 } else { 8 };
        variants.push((
            format!("act point {p:?} ({bits}-bit)"),
            w,
            FakeQuant {
                points: vec![(p, cal.quant_in(scheme, p))],
                scheme,
                ..FakeQuant::default()
            },
        ));
    }
    variants.push(("all of the above".into(), wq, all.clone()));
    variants.push((
        "all, no activation point rounded (what-if: weights, hybrid inputs and math only)".into(),
        wq,
        FakeQuant {
            points: Vec::new(),
            ..all.clone()
        },
    ));
    if scheme == QuantScheme::Int8V1 {
        // What Int8V2 changes, imitated on the Int8V1 pipeline.
        variants.push((
            "all, as Int8V2 would: Q2 in f32, ZLop/QIn/Q1 unrounded (what-if)".into(),
            &q2_float,
            FakeQuant {
                points: all
                    .points
                    .iter()
                    .filter(|(p, _)| !matches!(p, ActPoint::ZLop | ActPoint::QIn | ActPoint::Q1))
                    .copied()
                    .collect(),
                ..all.clone()
            },
        ));
    }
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
