//! The float reference of the architecture: float weights ([`FloatWeights`]), a plain-f32
//! agent ([`FloatAgent`]) that computes what the runtime's int8 agent approximates, and the
//! fake quantization ([`FakeQuant`]) that lets it mimic the integer path. It uses `std`'s
//! `exp`/`tanh` and a two-pass softmax and shares nothing with the runtime kernels but the
//! message codec (the wire format itself).

use std::vec;
use std::vec::Vec;

use super::export::{dequantize_rows, round_rows, Calibration};
use crate::codec;
use crate::spec::{ActPoint, Layer, LayerPath, QuantScheme, Spec, NO_OBS};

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

    /// [`FloatWeights::int8_rounded`] for the layers `scheme` stores as int8 (an f32 layer,
    /// Q head 2 of `Int8V2`, keeps its weights).
    pub fn int8_rounded_in(&self, scheme: QuantScheme) -> Self {
        self.int8_rounded_where(|l| scheme.path(l) != LayerPath::Float)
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
    /// Integer-path activation points rounded to their calibrated grid
    /// `(point, (scale, zero point))`, as [`Calibration::quant_in`] gives them (int8, or int16
    /// for the points `scheme` makes wide).
    pub points: Vec<(ActPoint, (f32, i32))>,
    /// The scheme whose grids `points` are on (which points are int16).
    pub scheme: QuantScheme,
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
        Self::all_in(cal, QuantScheme::Int8V1)
    }

    /// [`FakeQuant::all`] for the pipeline of `scheme`: its points on their grids (int16 for
    /// the wide ones), the points it does not use left alone.
    pub fn all_in(cal: &Calibration, scheme: QuantScheme) -> Self {
        FakeQuant {
            points: ActPoint::ALL
                .iter()
                .filter(|&&p| scheme.uses(p))
                .map(|&p| (p, cal.quant_in(scheme, p)))
                .collect(),
            scheme,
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
            let wide = self.scheme.wide(p);
            // The runtime's rounding: by the reciprocal of the scale.
            let inv = crate::kernels::recip(s);
            for v in x.iter_mut() {
                let q = if wide {
                    i32::from(crate::kernels::quantize_act16_recip(*v, inv, zp))
                } else {
                    i32::from(crate::kernels::quantize_act_recip(*v, inv, zp))
                };
                *v = (q - zp) as f32 * s;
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
