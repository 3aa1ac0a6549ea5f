//! Calibration and int8 export: activation ranges observed by the float reference
//! ([`Calibration`]) and the quantization of float weights into a model file
//! ([`export_model`], schemes `Int8V1` and `Int8V2` by the spec, layout in `docs/FORMAT.md`).

use std::vec;
use std::vec::Vec;

use super::float::{FloatLayer, FloatWeights};
use crate::model::{for_each_tensor, write_model, Part, TensorSpec, ACT_LAYER};
use crate::quant::quantize_multiplier;
use crate::spec::{ActPoint, Layer, LayerPath, QuantScheme, Spec};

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

    /// `(scale, zero point)` of point `p` under `scheme`: [`Calibration::quant`] for an int8
    /// point, the same range on the int16 grid (65,535 steps) for a wide one, and `(1, 0)`
    /// for a point the scheme does not use.
    pub fn quant_in(&self, scheme: QuantScheme, p: ActPoint) -> (f32, i32) {
        if !scheme.uses(p) {
            return (1.0, 0);
        }
        if !scheme.wide(p) {
            return self.quant(p);
        }
        let (lo, hi) = self.ranges[p as usize];
        let (lo, hi) = (lo.min(0.0), hi.max(0.0));
        let scale = ((hi - lo) / 65535.0).max(1e-9);
        let zp = (-32768.0 - lo / scale).round().clamp(-32768.0, 32767.0) as i32;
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
                let (s, zp) = cal.quant_in(spec.quant, point);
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
        let path = spec.quant.path(layer);
        if path == LayerPath::Float {
            // f32 weights and bias as they are: nothing to round.
            tensors.push(match t.id.part {
                Part::Weight => le_f32(&fl.w),
                _ => le_f32(&fl.b),
            });
            continue;
        }
        let (wq, sw) = &*rounded[layer as usize].get_or_insert_with(|| round(layer, fl));
        if wq.len() != fl.rows * fl.cols || sw.len() != fl.rows {
            return Err(crate::model::WriteError::Tensor {
                index: tensors.len(),
            });
        }
        let bytes = match (path, t.id.part) {
            (_, Part::Weight) => wq.iter().map(|&x| x as u8).collect(),
            (LayerPath::Requant | LayerPath::Dequant, part) => {
                let (pin, pout) = io_points(layer);
                let (s_in, zp_in) = cal.quant_in(spec.quant, pin);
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
                        let s_out = pout.map_or(1.0, |p| cal.quant_in(spec.quant, p).0);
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
