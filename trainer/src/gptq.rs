//! Error-compensating int8 weight rounding for export (GPTQ, Frantar et al. 2022, "GPTQ:
//! Accurate Post-Training Quantization for Generative Pre-trained Transformers").
//!
//! Rounding each weight to the nearest int8 step is optimal weight by weight but not for the
//! layer's output: the rounding errors of one row add up along the inputs the layer actually
//! sees. GPTQ rounds the columns of a layer one at a time and moves each column's rounding
//! error onto the columns not yet rounded, weighted by the inverse of the input second-moment
//! matrix `H = E[x x^T]` measured on calibration rollouts, so that `W_q x` stays close to `W x`
//! for those inputs. The result is an ordinary per-row symmetric int8 tensor (same scales as
//! round-to-nearest, values in [-127, 127]): the model file format and the runtime do not
//! change, only which grid point each weight takes.
//!
//! On the shipped 1o_10b_vs_1r model it raised the float-vs-int8 greedy agreement from 96.4%
//! to the figure in `docs/TRAINER.md` (the Q head's weights were the largest single source
//! of disagreement; `cop-train export --attribute` shows the breakdown).

use runtime::host::{dequantize_rows, round_rows, FloatLayer, FloatWeights};
use runtime::spec::Layer;

/// Second moments `sum x x^T` of one layer's inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct Gram {
    /// Input size.
    pub cols: usize,
    /// Samples seen.
    pub n: u64,
    /// `sum x x^T`, row-major `cols * cols`.
    pub xx: Vec<f64>,
}

impl Gram {
    /// An empty accumulator for inputs of size `cols`.
    pub fn new(cols: usize) -> Self {
        Gram {
            cols,
            n: 0,
            xx: vec![0.0; cols * cols],
        }
    }

    /// Adds one input vector (ignored unless it has `cols` entries).
    pub fn observe(&mut self, x: &[f32]) {
        if x.len() != self.cols {
            return;
        }
        let c = self.cols;
        for (i, &a) in x.iter().enumerate() {
            if a == 0.0 {
                continue;
            }
            let a = f64::from(a);
            let row = &mut self.xx[i * c..(i + 1) * c];
            for (r, &b) in row.iter_mut().zip(x) {
                *r += a * f64::from(b);
            }
        }
        self.n += 1;
    }

    /// Adds another accumulator of the same size.
    pub fn merge(&mut self, o: &Gram) {
        if o.cols != self.cols {
            return;
        }
        for (a, b) in self.xx.iter_mut().zip(&o.xx) {
            *a += b;
        }
        self.n += o.n;
    }
}

/// One [`Gram`] per layer, in [`Layer::ALL`] order (`None` until a layer's first input).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Grams {
    /// Per layer.
    pub layers: Vec<Option<Gram>>,
}

impl Grams {
    /// Adds `x` as an input of `layer`.
    pub fn observe(&mut self, layer: Layer, x: &[f32]) {
        if self.layers.len() < Layer::COUNT {
            self.layers.resize(Layer::COUNT, None);
        }
        self.layers[layer as usize]
            .get_or_insert_with(|| Gram::new(x.len()))
            .observe(x);
    }

    /// Adds every layer of `o`.
    pub fn merge(&mut self, o: &Grams) {
        if self.layers.len() < Layer::COUNT {
            self.layers.resize(Layer::COUNT, None);
        }
        for (a, b) in self.layers.iter_mut().zip(&o.layers) {
            match (a.as_mut(), b) {
                (Some(a), Some(b)) => a.merge(b),
                (None, Some(b)) => *a = Some(b.clone()),
                _ => {}
            }
        }
    }

    /// The accumulator of `layer`, if it saw inputs.
    pub fn get(&self, layer: Layer) -> Option<&Gram> {
        self.layers.get(layer as usize).and_then(|g| g.as_ref())
    }
}

/// Dampening added to the diagonal of `H`, as a fraction of its mean diagonal (GPTQ's 1%).
pub const DAMP: f64 = 0.01;

/// In-place lower Cholesky factor of the symmetric positive definite `a` (`n * n`,
/// row-major); `false` if a pivot is not positive.
fn cholesky(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        // A non-positive (or NaN) pivot: not positive definite.
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for k in 0..j {
                v -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = v / d;
        }
        for i in 0..j {
            a[i * n + j] = 0.0;
        }
    }
    true
}

/// Inverse of a symmetric positive definite matrix through its Cholesky factor.
fn spd_inverse(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = a.to_vec();
    if !cholesky(&mut l, n) {
        return None;
    }
    // Solve L L^T X = I column by column.
    let mut inv = vec![0.0; n * n];
    let mut y = vec![0.0; n];
    for c in 0..n {
        for i in 0..n {
            let mut v = if i == c { 1.0 } else { 0.0 };
            for k in 0..i {
                v -= l[i * n + k] * y[k];
            }
            y[i] = v / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = y[i];
            for k in i + 1..n {
                v -= l[k * n + i] * inv[k * n + c];
            }
            inv[i * n + c] = v / l[i * n + i];
        }
    }
    Some(inv)
}

/// GPTQ rounding of `l` for inputs with second moments `g`: per-row symmetric int8 values
/// and the per-row scales of [`round_rows`]. Falls back to round-to-nearest when `g` is empty
/// or of the wrong size, or `H` cannot be factored.
pub fn gptq_rows(l: &FloatLayer, g: &Gram) -> (Vec<i8>, Vec<f32>) {
    let (rows, n) = (l.rows, l.cols);
    let (_, scales) = round_rows(l);
    if g.cols != n || g.n == 0 || n == 0 {
        return round_rows(l);
    }
    // H = E[x x^T] + damp; inputs that never fire get a unit diagonal (their weights are
    // rounded to nearest and carry no compensation).
    let mut h: Vec<f64> = g.xx.iter().map(|v| v / g.n as f64).collect();
    let mean_diag = (0..n).map(|i| h[i * n + i]).sum::<f64>() / n as f64;
    let damp = DAMP * mean_diag.max(1e-12);
    for i in 0..n {
        if h[i * n + i] == 0.0 {
            for k in 0..n {
                h[i * n + k] = 0.0;
                h[k * n + i] = 0.0;
            }
            h[i * n + i] = 1.0;
        } else {
            h[i * n + i] += damp;
        }
    }
    // U: upper Cholesky factor of H^-1 (H^-1 = U^T U), i.e. the transpose of the lower
    // factor of H^-1.
    let Some(mut u) = spd_inverse(&h, n) else {
        return round_rows(l);
    };
    if !cholesky(&mut u, n) {
        return round_rows(l);
    }
    let ut = |i: usize, j: usize| u[j * n + i];
    let mut q = vec![0i8; rows * n];
    for r in 0..rows {
        let s = f64::from(scales[r]);
        let mut w: Vec<f64> = l.w[r * n..(r + 1) * n]
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        for i in 0..n {
            let qi = (w[i] / s).round().clamp(-127.0, 127.0);
            q[r * n + i] = qi as i8;
            let err = (w[i] - qi * s) / ut(i, i);
            for (j, wj) in w.iter_mut().enumerate().skip(i + 1) {
                *wj -= err * ut(i, j);
            }
        }
    }
    (q, scales)
}

/// Every layer of `w` rounded by GPTQ where `grams` has its inputs (to nearest otherwise),
/// as `(int8 values, scales)` in [`Layer::ALL`] order.
pub fn round_all(w: &FloatWeights, grams: &Grams) -> Vec<(Vec<i8>, Vec<f32>)> {
    Layer::ALL
        .iter()
        .map(|&layer| {
            let l = w.layer(layer);
            match grams.get(layer) {
                Some(g) => gptq_rows(l, g),
                None => round_rows(l),
            }
        })
        .collect()
}

/// The float weights the rounding `rows` (from [`round_all`]) stands for.
pub fn rounded_weights(w: &FloatWeights, rows: &[(Vec<i8>, Vec<f32>)]) -> FloatWeights {
    FloatWeights {
        layers: w
            .layers
            .iter()
            .zip(rows)
            .map(|(l, (q, s))| dequantize_rows(l, q, s))
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn layer(rows: usize, cols: usize, rng: &mut impl Rng) -> FloatLayer {
        FloatLayer {
            rows,
            cols,
            w: (0..rows * cols)
                .map(|_| rng.random_range(-0.3..0.3))
                .collect(),
            b: vec![0.0; rows],
        }
    }

    /// Correlated inputs (a few latent factors plus noise), like real activations.
    fn inputs(cols: usize, n: usize, rng: &mut impl Rng) -> Vec<Vec<f32>> {
        let mix: Vec<f32> = (0..cols * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
        (0..n)
            .map(|_| {
                let f: [f32; 3] = [rng.random(), rng.random(), rng.random()];
                (0..cols)
                    .map(|c| {
                        (0..3).map(|k| mix[c * 3 + k] * f[k]).sum::<f32>()
                            + 0.05 * rng.random::<f32>()
                    })
                    .collect()
            })
            .collect()
    }

    fn output_error(l: &FloatLayer, q: &[i8], s: &[f32], xs: &[Vec<f32>]) -> f64 {
        let d = dequantize_rows(l, q, s);
        xs.iter()
            .map(|x| {
                l.forward(x)
                    .iter()
                    .zip(d.forward(x))
                    .map(|(a, b)| f64::from(a - b).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / xs.len() as f64
    }

    #[test]
    fn cholesky_inverse_is_an_inverse() {
        let a = [4.0, 2.0, 0.6, 2.0, 5.0, 1.0, 0.6, 1.0, 3.0];
        let inv = spd_inverse(&a, 3).unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| a[i * 3 + k] * inv[k * 3 + j]).sum();
                assert!(
                    (v - f64::from(u8::from(i == j))).abs() < 1e-12,
                    "{i},{j}: {v}"
                );
            }
        }
        assert!(spd_inverse(&[1.0, 2.0, 2.0, 1.0], 2).is_none());
    }

    #[test]
    fn gptq_beats_nearest_rounding_on_the_inputs_it_saw_and_keeps_the_grid() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let l = layer(16, 40, &mut rng);
        let xs = inputs(40, 3000, &mut rng);
        let (seen, held_out) = xs.split_at(2000);
        let mut g = Gram::new(40);
        seen.iter().for_each(|x| g.observe(x));
        let (qn, sn) = round_rows(&l);
        let (qg, sg) = gptq_rows(&l, &g);
        assert_eq!(sn, sg, "same per-row scales");
        assert!(qg.iter().all(|&v| (-127..=127).contains(&v)));
        let en = output_error(&l, &qn, &sn, held_out);
        let eg = output_error(&l, &qg, &sg, held_out);
        assert!(eg < 0.5 * en, "gptq {eg} vs nearest {en}");
        // A different rounding, not a copy of round-to-nearest.
        assert_ne!(qn, qg);
    }

    #[test]
    fn empty_or_mismatched_statistics_fall_back_to_nearest() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let l = layer(4, 8, &mut rng);
        assert_eq!(gptq_rows(&l, &Gram::new(8)), round_rows(&l));
        let mut g = Gram::new(3);
        g.observe(&[1.0, 2.0, 3.0]);
        assert_eq!(gptq_rows(&l, &g), round_rows(&l));
    }

    #[test]
    fn grams_merge_adds_samples() {
        let mut a = Grams::default();
        a.observe(Layer::Q2, &[1.0, 2.0]);
        let mut b = Grams::default();
        b.observe(Layer::Q2, &[3.0, 0.0]);
        b.observe(Layer::Q1, &[1.0]);
        a.merge(&b);
        let g = a.get(Layer::Q2).unwrap();
        assert_eq!(g.n, 2);
        assert_eq!(g.xx, vec![10.0, 2.0, 2.0, 4.0]);
        assert_eq!(a.get(Layer::Q1).unwrap().n, 1);
        assert!(a.get(Layer::GruIh).is_none());
    }
}
