//! The QMIX mixer on flat parameters (same network and names as [`crate::mixer::QmixMixer`]):
//! `Q_tot = elu(q . |W1(s)| + b1(s)) . |W2(s)| + V(s)`, with `W1`, `W2`, `V` two-layer
//! hypernetworks and `b1` one layer, over `M` rows of `(q [N], s [S])` at once.

use super::layers::{relu, relu_backward, sized, Lin};
use super::linalg::{Mat, MatMut};
use super::params::{Layout, View};

/// The mixer.
#[derive(Clone, Debug)]
pub struct MixerNet {
    hw1_0: Lin,
    hw1_2: Lin,
    hw2_0: Lin,
    hw2_2: Lin,
    hb1: Lin,
    v_0: Lin,
    v_2: Lin,
    n: usize,
    e: usize,
    s: usize,
    hh: usize,
}

/// Activations of one mixer pass over `M` rows.
#[derive(Clone, Debug, Default)]
pub struct MixerTape {
    a1: Vec<f32>,
    w1raw: Vec<f32>,
    b1: Vec<f32>,
    hid: Vec<f32>,
    a2: Vec<f32>,
    w2raw: Vec<f32>,
    av: Vec<f32>,
    v: Vec<f32>,
    /// `Q_tot` per row.
    pub qtot: Vec<f32>,
    // Backward scratch.
    dw1: Vec<f32>,
    dw2: Vec<f32>,
    dpre: Vec<f32>,
    dhidden: Vec<f32>,
    dv: Vec<f32>,
}

impl MixerNet {
    /// Parameters under `mixer.` for `n` agents, state width `s`, embedding `e`, hypernet
    /// hidden `hh`.
    pub fn new(l: &mut Layout, n: usize, s: usize, e: usize, hh: usize) -> Self {
        MixerNet {
            hw1_0: Lin::new(l, "mixer.hyper_w1_0", s, hh),
            hw1_2: Lin::new(l, "mixer.hyper_w1_2", hh, e * n),
            hw2_0: Lin::new(l, "mixer.hyper_w2_0", s, hh),
            hw2_2: Lin::new(l, "mixer.hyper_w2_2", hh, e),
            hb1: Lin::new(l, "mixer.hyper_b1", s, e),
            v_0: Lin::new(l, "mixer.v_0", s, e),
            v_2: Lin::new(l, "mixer.v_2", e, 1),
            n,
            e,
            s,
            hh,
        }
    }

    /// `Q_tot` for `qs: [M, N]`, `states: [M, S]` into `tape.qtot`.
    pub fn forward(&self, p: View<'_>, qs: &[f32], states: &[f32], tape: &mut MixerTape) {
        let (n, e, s, hh) = (self.n, self.e, self.s, self.hh);
        let m = qs.len() / n;
        let sm = Mat::new(states, m, s);
        sized(&mut tape.a1, m * hh);
        self.hw1_0.forward(p, sm, &mut tape.a1);
        relu(&mut tape.a1);
        sized(&mut tape.w1raw, m * n * e);
        self.hw1_2
            .forward(p, Mat::new(&tape.a1, m, hh), &mut tape.w1raw);
        sized(&mut tape.b1, m * e);
        self.hb1.forward(p, sm, &mut tape.b1);
        sized(&mut tape.a2, m * hh);
        self.hw2_0.forward(p, sm, &mut tape.a2);
        relu(&mut tape.a2);
        sized(&mut tape.w2raw, m * e);
        self.hw2_2
            .forward(p, Mat::new(&tape.a2, m, hh), &mut tape.w2raw);
        sized(&mut tape.av, m * e);
        self.v_0.forward(p, sm, &mut tape.av);
        relu(&mut tape.av);
        sized(&mut tape.v, m);
        self.v_2.forward(p, Mat::new(&tape.av, m, e), &mut tape.v);
        sized(&mut tape.hid, m * e);
        sized(&mut tape.qtot, m);
        for row in 0..m {
            let q = &qs[row * n..(row + 1) * n];
            let w1 = &tape.w1raw[row * n * e..(row + 1) * n * e];
            let hid = &mut tape.hid[row * e..(row + 1) * e];
            hid.copy_from_slice(&tape.b1[row * e..(row + 1) * e]);
            for (i, &qi) in q.iter().enumerate() {
                for (k, hv) in hid.iter_mut().enumerate() {
                    *hv += qi * w1[i * e + k].abs();
                }
            }
            let mut acc = 0f32;
            for (k, hv) in hid.iter_mut().enumerate() {
                // ELU (alpha 1).
                if *hv <= 0.0 {
                    *hv = hv.exp_m1();
                }
                acc += *hv * tape.w2raw[row * e + k].abs();
            }
            tape.qtot[row] = acc + tape.v[row];
        }
    }

    /// Adds the parameter gradients of `sum(dqtot * Q_tot)` to `g` and writes `dqs: [M, N]`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        p: View<'_>,
        l: &Layout,
        g: &mut [f32],
        qs: &[f32],
        states: &[f32],
        tape: &mut MixerTape,
        dqtot: &[f32],
        dqs: &mut [f32],
    ) {
        let (n, e, s, hh) = (self.n, self.e, self.s, self.hh);
        let m = dqtot.len();
        let sm = Mat::new(states, m, s);
        sized(&mut tape.dw1, m * n * e);
        sized(&mut tape.dw2, m * e);
        sized(&mut tape.dpre, m * e);
        sized(&mut tape.dv, m);
        let sgn = |x: f32| {
            if x > 0.0 {
                1.0
            } else if x < 0.0 {
                -1.0
            } else {
                0.0
            }
        };
        for row in 0..m {
            let d = dqtot[row];
            tape.dv[row] = d;
            for k in 0..e {
                let o = row * e + k;
                let hid = tape.hid[o];
                let w2r = tape.w2raw[o];
                tape.dw2[o] = d * hid * sgn(w2r);
                let dh = d * w2r.abs();
                // ELU'(pre): 1 above 0, exp(pre) = hid + 1 at or below.
                let pre_pos = hid > 0.0;
                tape.dpre[o] = if pre_pos { dh } else { dh * (hid + 1.0) };
            }
            let q = &qs[row * n..(row + 1) * n];
            let w1 = &tape.w1raw[row * n * e..(row + 1) * n * e];
            let dp = &tape.dpre[row * e..(row + 1) * e];
            for i in 0..n {
                let mut dq = 0f32;
                for k in 0..e {
                    let w = w1[i * e + k];
                    dq += dp[k] * w.abs();
                    tape.dw1[row * n * e + i * e + k] = dp[k] * q[i] * sgn(w);
                }
                dqs[row * n + i] = dq;
            }
        }
        // V(s).
        let dvm = Mat::new(&tape.dv, m, 1);
        self.v_2.grad(l, g, dvm, Mat::new(&tape.av, m, e));
        sized(&mut tape.dhidden, m * e);
        self.v_2
            .input_grad_block(p, 0, dvm, MatMut::new(&mut tape.dhidden, m, e), false);
        relu_backward(&mut tape.dhidden, &tape.av);
        self.v_0.grad(l, g, Mat::new(&tape.dhidden, m, e), sm);
        // b1(s).
        self.hb1.grad(l, g, Mat::new(&tape.dpre, m, e), sm);
        // W2(s).
        let dw2m = Mat::new(&tape.dw2, m, e);
        self.hw2_2.grad(l, g, dw2m, Mat::new(&tape.a2, m, hh));
        sized(&mut tape.dhidden, m * hh);
        self.hw2_2
            .input_grad_block(p, 0, dw2m, MatMut::new(&mut tape.dhidden, m, hh), false);
        relu_backward(&mut tape.dhidden, &tape.a2);
        self.hw2_0.grad(l, g, Mat::new(&tape.dhidden, m, hh), sm);
        // W1(s).
        let dw1m = Mat::new(&tape.dw1, m, n * e);
        self.hw1_2.grad(l, g, dw1m, Mat::new(&tape.a1, m, hh));
        self.hw1_2
            .input_grad_block(p, 0, dw1m, MatMut::new(&mut tape.dhidden, m, hh), false);
        relu_backward(&mut tape.dhidden, &tape.a1);
        self.hw1_0.grad(l, g, Mat::new(&tape.dhidden, m, hh), sm);
    }
}
