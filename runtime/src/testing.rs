//! Host-side test tooling (feature `test-util`, needs `std`): float weights, a plain-f32
//! reference of the architecture, calibration, int8 export, and random models.
//!
//! `build_random_model(spec, seed)` gives the model file bytes and the float weights they were
//! quantized from, for parity tests in this and other crates (firmware, swarm, codegen). The
//! float reference [`FloatAgent`] uses `std`'s `exp`/`tanh` and a two-pass softmax; it shares
//! nothing with the runtime kernels except the message codec (the wire format itself).
//! [`fuzz`] holds the fuzz targets' bodies, run deterministically by `tests/fuzz_paths.rs`.

use std::vec;
use std::vec::Vec;

pub mod fuzz;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::codec;
use crate::model::{for_each_tensor, write_model, Part, TensorSpec, ACT_LAYER};
use crate::quant::quantize_multiplier;
use crate::spec::{ActPoint, Layer, LayerPath, Spec, NO_OBS};

/// One float dense layer, row-major `w[out][in]`.
#[derive(Clone, Debug, PartialEq)]
pub struct FloatLayer {
    /// Output size.
    pub rows: usize,
    /// Input size.
    pub cols: usize,
    /// Weights, `rows * cols`.
    pub w: Vec<f32>,
    /// Bias, `rows` (zeros for the bias-free attention layers).
    pub b: Vec<f32>,
}

impl FloatLayer {
    /// `w x + b`.
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        (0..self.rows)
            .map(|r| {
                let row = &self.w[r * self.cols..(r + 1) * self.cols];
                row.iter().zip(x).map(|(a, b)| a * b).sum::<f32>() + self.b[r]
            })
            .collect()
    }
}

/// The float weights of every layer, indexed by [`Layer`] discriminant.
#[derive(Clone, Debug, PartialEq)]
pub struct FloatWeights {
    /// Layers in [`Layer::ALL`] order.
    pub layers: Vec<FloatLayer>,
}

impl FloatWeights {
    /// One layer.
    pub fn layer(&self, l: Layer) -> &FloatLayer {
        &self.layers[l as usize]
    }

    /// The weights as the model file stores them: each row rounded to int8 with its own
    /// symmetric scale (biases unchanged).
    pub fn int8_rounded(&self) -> Self {
        self.int8_rounded_where(|_| true)
    }

    /// Like [`FloatWeights::int8_rounded`] for the layers where `pick` is true only.
    pub fn int8_rounded_where(&self, pick: impl Fn(Layer) -> bool) -> Self {
        FloatWeights {
            layers: self
                .layers
                .iter()
                .zip(Layer::ALL)
                .map(|(l, layer)| {
                    if !pick(layer) {
                        return l.clone();
                    }
                    let (q, scales) = round_rows(l);
                    dequantize_rows(l, &q, &scales)
                })
                .collect(),
        }
    }

    /// Random weights for `spec`, PyTorch-default-like `U(-1/sqrt(in), 1/sqrt(in))`.
    pub fn random(spec: &Spec, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layers = spec
            .layers()
            .iter()
            .map(|&(layer, rows, cols)| {
                let k = 1.0 / (cols as f32).sqrt();
                let w = (0..rows * cols).map(|_| rng.random_range(-k..k)).collect();
                let b = if matches!(layer.path(), LayerPath::HybridNoBias) {
                    vec![0.0; rows]
                } else {
                    (0..rows).map(|_| rng.random_range(-k..k)).collect()
                };
                FloatLayer { rows, cols, w, b }
            })
            .collect();
        FloatWeights { layers }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Which rounding steps of the deployed int8 pipeline a [`FloatAgent`] imitates, to attribute
/// the float-vs-quantized disagreement to its sources (see `cop-train export --attribute`).
///
/// The default imitates nothing (the plain f32 reference). Weight rounding is a property of
/// the weights: use [`FloatWeights::int8_rounded`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FakeQuant {
    /// Integer-path activation points rounded to their calibrated int8 grid
    /// `(point, (scale, zero point))`, as [`Calibration::quant`] gives them.
    pub points: Vec<(ActPoint, (f32, i32))>,
    /// Activation points rounded like hybrid-layer inputs (one symmetric per-call scale)
    /// instead of to a calibrated grid: a what-if for moving a layer to the hybrid path.
    pub dynamic_points: Vec<ActPoint>,
    /// Inputs of the hybrid layers rounded to int8 with one symmetric per-call scale
    /// `max|x| / 127` (what `kernels::quantize_dynamic` does).
    pub hybrid_inputs: bool,
    /// exp, sigmoid and tanh from `kernels` (the runtime's micromath-based forms) instead of
    /// `std`'s.
    pub runtime_math: bool,
}

impl FakeQuant {
    /// Every integer-path point of `cal` rounded, plus hybrid inputs and runtime math: the
    /// whole deployed pipeline in float arithmetic.
    pub fn all(cal: &Calibration) -> Self {
        FakeQuant {
            points: ActPoint::ALL.iter().map(|&p| (p, cal.quant(p))).collect(),
            dynamic_points: Vec::new(),
            hybrid_inputs: true,
            runtime_math: true,
        }
    }

    fn point(&self, p: ActPoint, x: &mut [f32]) {
        if self.dynamic_points.contains(&p) {
            let r = self.hybrid_always(x);
            x.copy_from_slice(&r);
            return;
        }
        if let Some(&(_, (s, zp))) = self.points.iter().find(|(q, _)| *q == p) {
            for v in x.iter_mut() {
                let q = crate::kernels::quantize_act(*v, s, zp);
                *v = (i32::from(q) - zp) as f32 * s;
            }
        }
    }

    fn hybrid(&self, x: &[f32]) -> Vec<f32> {
        if !self.hybrid_inputs {
            return x.to_vec();
        }
        self.hybrid_always(x)
    }

    fn hybrid_always(&self, x: &[f32]) -> Vec<f32> {
        let mut q = vec![0i8; x.len()];
        let s = crate::kernels::quantize_dynamic(x, &mut q);
        q.iter().map(|&v| f32::from(v) * s).collect()
    }

    fn sigmoid(&self, x: f32) -> f32 {
        if self.runtime_math {
            crate::kernels::sigmoid(x)
        } else {
            sigmoid(x)
        }
    }

    fn tanh(&self, x: f32) -> f32 {
        if self.runtime_math {
            crate::kernels::tanh(x)
        } else {
            x.tanh()
        }
    }

    fn exp(&self, x: f32) -> f32 {
        if self.runtime_math {
            crate::kernels::exp(x)
        } else {
            x.exp()
        }
    }
}

/// What one float reference step produced.
#[derive(Clone, Debug, PartialEq)]
pub struct FloatStep {
    /// Q-values.
    pub q: Vec<f32>,
    /// Greedy available action (lowest index on ties).
    pub action: usize,
    /// The merged COP.
    pub cop: Vec<f32>,
    /// Per unit: seen this step.
    pub seen: Vec<bool>,
    /// The message before quantization.
    pub msg: Vec<f32>,
    /// Activations at each integer-path point (for calibration), by [`ActPoint`].
    pub acts: Vec<Vec<f32>>,
    /// The input of every dense layer this step, `(layer, input)` (the attention key and
    /// value layers once per decoded message; the initial-state encoder is not stepped).
    pub inputs: Vec<(Layer, Vec<f32>)>,
}

/// A plain f32 reference agent of the architecture in `docs/RUNTIME.md`.
#[derive(Clone, Debug)]
pub struct FloatAgent<'w> {
    spec: Spec,
    w: &'w FloatWeights,
    index: usize,
    /// GRU hidden state.
    pub h: Vec<f32>,
    /// Previous action.
    pub last_action: Option<usize>,
    fq: FakeQuant,
}

impl<'w> FloatAgent<'w> {
    /// `h_0 = tanh(W_init s0 + b)`.
    pub fn new(spec: &Spec, w: &'w FloatWeights, index: usize, s0: &[f32]) -> Self {
        Self::with_fake_quant(spec, w, index, s0, FakeQuant::default())
    }

    /// Like [`FloatAgent::new`], imitating the rounding steps `fq` of the deployed pipeline.
    pub fn with_fake_quant(
        spec: &Spec,
        w: &'w FloatWeights,
        index: usize,
        s0: &[f32],
        fq: FakeQuant,
    ) -> Self {
        let h = w
            .layer(Layer::Init)
            .forward(&fq.hybrid(s0))
            .iter()
            .map(|&v| fq.tanh(v))
            .collect();
        FloatAgent {
            spec: spec.clone(),
            w,
            index,
            h,
            last_action: None,
            fq,
        }
    }

    /// One step; `inbox` holds (sender, payload) pairs already filtered to valid ones.
    pub fn step(&mut self, obs: &[f32], avail: &[bool], inbox: &[(usize, Vec<u8>)]) -> FloatStep {
        let s = &self.spec;
        let w = self.w;
        let fq = &self.fq;
        let relu = |v: Vec<f32>| v.into_iter().map(|x| x.max(0.0)).collect::<Vec<f32>>();
        let at = |p: ActPoint, mut v: Vec<f32>| {
            fq.point(p, &mut v);
            v
        };
        let inputs = core::cell::RefCell::new(Vec::new());
        let hy = |l: Layer, x: &[f32]| {
            let xi = fq.hybrid(x);
            inputs.borrow_mut().push((l, xi.clone()));
            w.layer(l).forward(&xi)
        };
        let obs_q = at(ActPoint::Obs, obs.to_vec());
        let e = at(
            ActPoint::LopEnc1,
            relu(w.layer(Layer::LopEnc1).forward(&obs_q)),
        );
        let z = at(ActPoint::ZLop, w.layer(Layer::LopEnc2).forward(&e));
        let d1 = at(ActPoint::LopDec1, relu(w.layer(Layer::LopDec1).forward(&z)));
        let ohat = at(ActPoint::ObsHat, w.layer(Layer::LopDec2).forward(&d1));
        // Attention.
        let feat: Vec<f32> = z.iter().chain(&self.h).copied().collect();
        let q = hy(Layer::AttQ, &feat);
        let (heads, dh) = (s.heads as usize, s.head_dim as usize);
        let mut zcop = vec![0.0f32; heads * dh];
        let mut keys = Vec::new();
        let mut vals = Vec::new();
        for (_, p) in inbox {
            let mut m = vec![0.0f32; s.msg_elems()];
            if codec::decode(p, &s.msg_clip, s.msg_bits, &mut m).is_ok() {
                keys.push(hy(Layer::AttK, &m));
                vals.push(hy(Layer::AttV, &m));
            }
        }
        if !keys.is_empty() {
            for hd in 0..heads {
                let r = hd * dh..(hd + 1) * dh;
                let sc: Vec<f32> = keys
                    .iter()
                    .map(|k| {
                        q[r.clone()]
                            .iter()
                            .zip(&k[r.clone()])
                            .map(|(a, b)| a * b)
                            .sum::<f32>()
                            / (dh as f32).sqrt()
                    })
                    .collect();
                let mx = sc.iter().cloned().fold(f32::MIN, f32::max);
                let ex: Vec<f32> = sc.iter().map(|v| fq.exp(v - mx)).collect();
                let tot: f32 = ex.iter().sum();
                for (a, v) in ex.iter().zip(&vals) {
                    for i in r.clone() {
                        zcop[i] += a / tot * v[i];
                    }
                }
            }
        }
        // GRU.
        let mut x: Vec<f32> = z.iter().chain(&zcop).copied().collect();
        let mut onehot = vec![0.0f32; s.n_actions as usize];
        if let Some(a) = self.last_action {
            onehot[a] = 1.0;
        }
        x.extend(onehot);
        let gi = hy(Layer::GruIh, &x);
        let gh = hy(Layer::GruHh, &self.h);
        let hn = s.hidden as usize;
        let hnew: Vec<f32> = (0..hn)
            .map(|k| {
                let r = fq.sigmoid(gi[k] + gh[k]);
                let zg = fq.sigmoid(gi[hn + k] + gh[hn + k]);
                let n = fq.tanh(gi[2 * hn + k] + r * gh[2 * hn + k]);
                (1.0 - zg) * n + zg * self.h[k]
            })
            .collect();
        self.h = hnew;
        // State decoder and merge.
        let mut cop = hy(Layer::StateDec, &self.h);
        let lay = &s.obs_layout;
        let n_agents = s.n_agents as usize;
        let me = self.index;
        let block = |u: usize| lay.block(me, u, n_agents);
        let seen: Vec<bool> = (0..s.n_units())
            .map(|u| {
                let (st, wd, own) = block(u);
                own || obs[st..st + wd].iter().any(|&v| v != 0.0)
            })
            .collect();
        for (k, e) in s.merge.iter().enumerate() {
            let u = e.unit as usize;
            if !seen[u] {
                continue;
            }
            let (st, _, own) = block(u);
            let off = if own { e.own_offset } else { e.other_offset };
            if off != NO_OBS {
                cop[k] = e.scale * ohat[st + off as usize];
            }
        }
        // Q head.
        let qin = at(ActPoint::QIn, cop.iter().chain(&self.h).copied().collect());
        let q1 = at(ActPoint::Q1, relu(w.layer(Layer::Q1).forward(&qin)));
        let qv = w.layer(Layer::Q2).forward(&q1);
        let mut action = usize::MAX;
        for (i, &ok) in avail.iter().enumerate() {
            if ok && (action == usize::MAX || qv[i] > qv[action]) {
                action = i;
            }
        }
        self.last_action = Some(action);
        let mfeat: Vec<f32> = z.iter().chain(&self.h).copied().collect();
        let msg = hy(Layer::MsgEnc, &mfeat);
        let mut inputs = inputs.into_inner();
        inputs.extend([
            (Layer::LopEnc1, obs_q.clone()),
            (Layer::LopEnc2, e.clone()),
            (Layer::LopDec1, z.clone()),
            (Layer::LopDec2, d1.clone()),
            (Layer::Q1, qin.clone()),
            (Layer::Q2, q1.clone()),
        ]);
        FloatStep {
            inputs,
            q: qv,
            action,
            cop,
            seen,
            msg,
            acts: vec![obs_q, e, z, d1, ohat, qin, q1],
        }
    }
}

/// Activation range `(min, max)` of each integer-path point, by [`ActPoint`].
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// Ranges.
    pub ranges: Vec<(f32, f32)>,
}

impl Calibration {
    /// Widens the ranges to cover `acts` (as in [`FloatStep::acts`]).
    pub fn observe(&mut self, acts: &[Vec<f32>]) {
        for (r, a) in self.ranges.iter_mut().zip(acts) {
            for &v in a {
                r.0 = r.0.min(v);
                r.1 = r.1.max(v);
            }
        }
    }
    /// Asymmetric int8 `(scale, zero point)` of point `p`, the range widened to contain 0.
    pub fn quant(&self, p: ActPoint) -> (f32, i32) {
        let (lo, hi) = self.ranges[p as usize];
        let (lo, hi) = (lo.min(0.0), hi.max(0.0));
        let scale = ((hi - lo) / 255.0).max(1e-6);
        let zp = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
        (scale, zp)
    }
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration {
            ranges: vec![(0.0, 0.0); ActPoint::COUNT],
        }
    }
}

/// A random observation in the spec's layout: each other unit visible with probability 0.6
/// (its block filled with values in [-1, 1]), the rest zero; the own block always filled.
pub fn random_obs(spec: &Spec, rng: &mut impl Rng) -> Vec<f32> {
    let mut o: Vec<f32> = (0..spec.obs_dim)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let lay = &spec.obs_layout;
    let blank = |start: u16, w: u16, o: &mut Vec<f32>| {
        for v in &mut o[start as usize..(start + w) as usize] {
            *v = 0.0;
        }
    };
    for e in 0..spec.n_enemies as u16 {
        if rng.random_bool(0.4) {
            blank(
                lay.enemy_start + e * lay.enemy_block,
                lay.enemy_block,
                &mut o,
            );
        }
    }
    for a in 0..spec.n_agents as u16 - 1 {
        if rng.random_bool(0.4) {
            blank(lay.ally_start + a * lay.ally_block, lay.ally_block, &mut o);
        }
    }
    o
}

/// A random egocentric state in [-1, 1].
pub fn random_ego(spec: &Spec, rng: &mut impl Rng) -> Vec<f32> {
    (0..spec.ego_dim)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect()
}

/// A random available-action mask with at least one action available.
pub fn random_avail(spec: &Spec, rng: &mut impl Rng) -> Vec<bool> {
    let mut a: Vec<bool> = (0..spec.n_actions).map(|_| rng.random_bool(0.7)).collect();
    let i = rng.random_range(0..a.len());
    a[i] = true;
    a
}

/// Calibrates the integer-path points by running the float reference for `episodes` short
/// episodes of random inputs (every agent index, full random inboxes).
pub fn calibrate(spec: &Spec, w: &FloatWeights, seed: u64, episodes: usize) -> Calibration {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cal = Calibration::default();
    for ep in 0..episodes {
        let idx = ep % spec.n_agents as usize;
        let mut agent = FloatAgent::new(spec, w, idx, &random_ego(spec, &mut rng));
        for _ in 0..8 {
            let inbox = random_inbox(spec, idx, &mut rng);
            let st = agent.step(
                &random_obs(spec, &mut rng),
                &random_avail(spec, &mut rng),
                &inbox,
            );
            cal.observe(&st.acts);
        }
    }
    cal
}

/// A random inbox for agent `me`: each teammate present with probability 0.7, random payload.
pub fn random_inbox(spec: &Spec, me: usize, rng: &mut impl Rng) -> Vec<(usize, Vec<u8>)> {
    let mut inbox = Vec::new();
    for j in 0..spec.n_agents as usize {
        if j != me && rng.random_bool(0.7) {
            inbox.push((j, (0..spec.msg_bytes).map(|_| rng.random()).collect()));
        }
    }
    inbox
}

/// The float layer that int8 values `q` with per-row `scales` stand for (`q * scale`; the
/// bias from `l`).
pub fn dequantize_rows(l: &FloatLayer, q: &[i8], scales: &[f32]) -> FloatLayer {
    FloatLayer {
        w: q.iter()
            .enumerate()
            .map(|(k, &v)| f32::from(v) * scales[k / l.cols.max(1)])
            .collect(),
        ..l.clone()
    }
}

/// Per-output-channel symmetric int8 rounding to nearest: row `r` gets scale
/// `max|w_r| / 127` (1 for an all-zero row).
pub fn round_rows(l: &FloatLayer) -> (Vec<i8>, Vec<f32>) {
    let mut q = Vec::with_capacity(l.w.len());
    let mut scales = Vec::with_capacity(l.rows);
    for r in 0..l.rows {
        let row = &l.w[r * l.cols..(r + 1) * l.cols];
        let amax = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let s = if amax > 0.0 { amax / 127.0 } else { 1.0 };
        scales.push(s);
        q.extend(
            row.iter()
                .map(|v| (v / s).round().clamp(-127.0, 127.0) as i8),
        );
    }
    (q, scales)
}

fn io_points(l: Layer) -> (ActPoint, Option<ActPoint>) {
    match l {
        Layer::LopEnc1 => (ActPoint::Obs, Some(ActPoint::LopEnc1)),
        Layer::LopEnc2 => (ActPoint::LopEnc1, Some(ActPoint::ZLop)),
        Layer::LopDec1 => (ActPoint::ZLop, Some(ActPoint::LopDec1)),
        Layer::LopDec2 => (ActPoint::LopDec1, Some(ActPoint::ObsHat)),
        Layer::Q1 => (ActPoint::QIn, Some(ActPoint::Q1)),
        _ => (ActPoint::Q1, None),
    }
}

fn le_i32(v: &[i32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn le_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Quantizes float weights into a model file (`QuantScheme::Int8V1`): per-output-channel
/// symmetric int8 weights; integer-path biases `round(b / (s_in s_w)) - zp_in sum(w_q)`, Q31
/// multipliers of `s_in s_w / s_out`; hybrid layers keep f32 biases and weight scales.
pub fn export_model(
    spec: &Spec,
    w: &FloatWeights,
    cal: &Calibration,
) -> Result<Vec<u8>, crate::model::WriteError> {
    export_model_with(spec, w, cal, |_, l| round_rows(l))
}

/// [`export_model`] with the int8 weights and per-row scales of each layer chosen by `round`
/// (e.g. an error-compensating rounding); `round` must return `rows * cols` values and `rows`
/// scales, each value `q` standing for `q * scale` (the default is [`round_rows`]).
pub fn export_model_with(
    spec: &Spec,
    w: &FloatWeights,
    cal: &Calibration,
    round: impl Fn(Layer, &FloatLayer) -> (Vec<i8>, Vec<f32>),
) -> Result<Vec<u8>, crate::model::WriteError> {
    let mut tensors: Vec<Vec<u8>> = Vec::new();
    let mut list: Vec<TensorSpec> = Vec::new();
    for_each_tensor(spec, |t| list.push(t));
    let mut rounded: Vec<Option<(Vec<i8>, Vec<f32>)>> = vec![None; Layer::COUNT];
    for t in &list {
        if t.id.layer == ACT_LAYER {
            let mut v = Vec::new();
            for point in ActPoint::ALL {
                let (s, zp) = cal.quant(point);
                v.push(s);
                v.push(zp as f32);
            }
            tensors.push(le_f32(&v));
            continue;
        }
        let Some(layer) = Layer::from_code(t.id.layer) else {
            return Err(crate::model::WriteError::Tensor {
                index: tensors.len(),
            });
        };
        let fl = w.layer(layer);
        let (wq, sw) = &*rounded[layer as usize].get_or_insert_with(|| round(layer, fl));
        if wq.len() != fl.rows * fl.cols || sw.len() != fl.rows {
            return Err(crate::model::WriteError::Tensor {
                index: tensors.len(),
            });
        }
        let bytes = match (layer.path(), t.id.part) {
            (_, Part::Weight) => wq.iter().map(|&x| x as u8).collect(),
            (LayerPath::Requant | LayerPath::Dequant, part) => {
                let (pin, pout) = io_points(layer);
                let (s_in, zp_in) = cal.quant(pin);
                match part {
                    Part::Bias => {
                        let b: Vec<i32> = (0..fl.rows)
                            .map(|r| {
                                let sum: i32 = wq[r * fl.cols..(r + 1) * fl.cols]
                                    .iter()
                                    .map(|&x| x as i32)
                                    .sum();
                                (fl.b[r] as f64 / (s_in as f64 * sw[r] as f64)).round() as i32
                                    - zp_in * sum
                            })
                            .collect();
                        le_i32(&b)
                    }
                    Part::Scale => le_f32(&sw.iter().map(|s| s * s_in).collect::<Vec<_>>()),
                    Part::Multiplier | Part::Shift => {
                        let s_out = pout.map_or(1.0, |p| cal.quant(p).0);
                        let ms: Vec<(i32, i32)> = sw
                            .iter()
                            .map(|s| quantize_multiplier(s_in as f64 * *s as f64 / s_out as f64))
                            .collect();
                        let v: Vec<i32> = ms
                            .iter()
                            .map(|&(m, sh)| if part == Part::Multiplier { m } else { sh })
                            .collect();
                        le_i32(&v)
                    }
                    _ => Vec::new(),
                }
            }
            (_, Part::Scale) => le_f32(sw),
            (_, Part::Bias) => le_f32(&fl.b),
            _ => Vec::new(),
        };
        tensors.push(bytes);
    }
    let len = crate::model::model_len(spec).unwrap_or(0);
    let mut out = vec![0u8; len];
    let n = write_model(spec, |i, _| tensors.get(i).map(|v| v.as_slice()), &mut out)?;
    out.truncate(n);
    Ok(out)
}

/// A random model for `spec`: random float weights, calibrated on random inputs, exported.
/// Returns the model file bytes and the float weights.
pub fn build_random_model(spec: &Spec, seed: u64) -> (Vec<u8>, FloatWeights) {
    let w = FloatWeights::random(spec, seed);
    let cal = calibrate(spec, &w, seed ^ 0x5eed, 24);
    let bytes = export_model(spec, &w, &cal).unwrap_or_default();
    (bytes, w)
}
