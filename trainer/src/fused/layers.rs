//! Linear layers and the GRU cell on flat parameters: forward over a block of rows, backward
//! split into the per-step part (input gradients) and the batched part (weight gradients over
//! all time steps in one GEMM).

use super::linalg::{add_bias, bias_grad, gemm_nn, gemm_nt, gemm_tn, Mat, MatMut};
use super::params::{Init, Layout, Pid, View};

/// `y = x W^T + b` with `W: [o, i]` (PyTorch `nn.Linear` layout and initialisation).
#[derive(Clone, Copy, Debug)]
pub struct Lin {
    /// Weight `[o, i]`.
    pub w: Pid,
    /// Bias `[o]`, if any.
    pub b: Option<Pid>,
    /// Input features.
    pub i: usize,
    /// Output features.
    pub o: usize,
}

impl Lin {
    /// `name.weight` and `name.bias`, uniform in `+-1/sqrt(i)` (PyTorch's rule).
    pub fn new(l: &mut Layout, name: &str, i: usize, o: usize) -> Self {
        let k = 1.0 / (i as f64).sqrt();
        Lin {
            w: l.add(&format!("{name}.weight"), &[o, i], Init::Uniform(k)),
            b: Some(l.add(&format!("{name}.bias"), &[o], Init::Uniform(k))),
            i,
            o,
        }
    }

    /// `name.weight` only, uniform in `+-1/sqrt(i)`.
    pub fn no_bias(l: &mut Layout, name: &str, i: usize, o: usize) -> Self {
        let k = 1.0 / (i as f64).sqrt();
        Lin {
            w: l.add(&format!("{name}.weight"), &[o, i], Init::Uniform(k)),
            b: None,
            i,
            o,
        }
    }

    /// The weight as a matrix view.
    pub fn wm<'a>(&self, p: View<'a>) -> Mat<'a> {
        Mat::new(p.get(self.w), self.o, self.i)
    }

    /// The weight gradient as a mutable view of the gradient buffer `g`.
    pub fn gwm<'a>(&self, l: &Layout, g: &'a mut [f32]) -> MatMut<'a> {
        MatMut::new(&mut g[l.range(self.w)], self.o, self.i)
    }

    /// `y = x W^T + b` (dense `y: [x.rows, o]`).
    pub fn forward(&self, p: View<'_>, x: Mat<'_>, y: &mut [f32]) {
        let rows = x.rows;
        gemm_nt(MatMut::new(y, rows, self.o), x, self.wm(p), false);
        if let Some(b) = self.b {
            add_bias(y, rows, self.o, p.get(b));
        }
    }

    /// `y (+)= x_block W[:, c0 .. c0 + x.cols]^T` (no bias): one column block of the input.
    pub fn forward_block(&self, p: View<'_>, c0: usize, x: Mat<'_>, y: MatMut<'_>, acc: bool) {
        gemm_nt(y, x, self.wm(p).cols(c0, x.cols), acc);
    }

    /// Adds the bias to `y: [rows, o]`.
    pub fn add_bias(&self, p: View<'_>, y: &mut [f32], rows: usize) {
        if let Some(b) = self.b {
            add_bias(y, rows, self.o, p.get(b));
        }
    }

    /// Weight (and bias) gradients of a whole input: `dW += dy^T x`, `db += sum dy`.
    pub fn grad(&self, l: &Layout, g: &mut [f32], dy: Mat<'_>, x: Mat<'_>) {
        gemm_tn(self.gwm(l, g), dy, x, true);
        self.grad_bias(l, g, dy);
    }

    /// Weight gradient of one column block: `dW[:, c0 ..] += dy^T x_block`.
    pub fn grad_block(&self, l: &Layout, g: &mut [f32], c0: usize, dy: Mat<'_>, x: Mat<'_>) {
        gemm_tn(self.gwm(l, g).cols(c0, x.cols), dy, x, true);
    }

    /// Bias gradient `db += sum dy` (no-op without a bias).
    pub fn grad_bias(&self, l: &Layout, g: &mut [f32], dy: Mat<'_>) {
        if let Some(b) = self.b {
            bias_grad(&mut g[l.range(b)], dy.data, dy.rows, dy.ld);
        }
    }

    /// Input gradient of one column block: `dx_block (+)= dy W[:, c0 .. c0 + dx.cols]`.
    pub fn input_grad_block(&self, p: View<'_>, c0: usize, dy: Mat<'_>, dx: MatMut<'_>, acc: bool) {
        let n = dx.cols;
        gemm_nn(dx, dy, self.wm(p).cols(c0, n), acc);
    }
}

/// A PyTorch `GRUCell` (gates r, z, n in that order; `n = tanh(W_in x + b_in + r (W_hn h +
/// b_hn))`, `h' = (1 - z) n + z h`), uniform init in `+-1/sqrt(hidden)`.
#[derive(Clone, Copy, Debug)]
pub struct Gru {
    /// `[3H, I]`.
    pub w_ih: Pid,
    /// `[3H, H]`.
    pub w_hh: Pid,
    /// `[3H]`.
    pub b_ih: Pid,
    /// `[3H]`.
    pub b_hh: Pid,
    /// Input features.
    pub i: usize,
    /// Hidden features.
    pub h: usize,
}

/// The gate activations of one GRU step over `R` rows, kept for its backward.
#[derive(Debug)]
pub struct GruStepTape<'a> {
    /// Reset gate `[R, H]`.
    pub r: &'a mut [f32],
    /// Update gate `[R, H]`.
    pub z: &'a mut [f32],
    /// Candidate `[R, H]`.
    pub n: &'a mut [f32],
    /// `W_hn h + b_hn` `[R, H]`.
    pub ghn: &'a mut [f32],
}

pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl Gru {
    /// `name.w_ih`, `name.w_hh`, `name.b_ih`, `name.b_hh`.
    pub fn new(l: &mut Layout, name: &str, i: usize, h: usize) -> Self {
        let k = Init::Uniform(1.0 / (h as f64).sqrt());
        Gru {
            w_ih: l.add(&format!("{name}.w_ih"), &[3 * h, i], k),
            w_hh: l.add(&format!("{name}.w_hh"), &[3 * h, h], k),
            b_ih: l.add(&format!("{name}.b_ih"), &[3 * h], k),
            b_hh: l.add(&format!("{name}.b_hh"), &[3 * h], k),
            i,
            h,
        }
    }

    /// `W_ih` as a view.
    pub fn wih<'a>(&self, p: View<'a>) -> Mat<'a> {
        Mat::new(p.get(self.w_ih), 3 * self.h, self.i)
    }

    /// `W_hh` as a view.
    pub fn whh<'a>(&self, p: View<'a>) -> Mat<'a> {
        Mat::new(p.get(self.w_hh), 3 * self.h, self.h)
    }

    /// One step: `gi: [R, 3H]` (`W_ih x + b_ih`, computed by the caller), `h_prev: [R, H]`;
    /// writes `h_out` and the gates. `gh: [R, 3H]` is scratch.
    pub fn step(
        &self,
        p: View<'_>,
        gi: &[f32],
        h_prev: &[f32],
        h_out: &mut [f32],
        gh: &mut [f32],
        tape: GruStepTape<'_>,
    ) {
        let h = self.h;
        let rows = h_prev.len() / h;
        gemm_nt(
            MatMut::new(gh, rows, 3 * h),
            Mat::new(h_prev, rows, h),
            self.whh(p),
            false,
        );
        super::kernels::gru_forward(
            rows,
            h,
            gi,
            3 * h,
            gh,
            3 * h,
            p.get(self.b_hh),
            h_prev,
            h_out,
            tape.r,
            tape.z,
            tape.n,
            tape.ghn,
        );
    }

    /// The elementwise backward of one step: from `dh: [R, H]` (gradient of `h_out`) writes
    /// `dgi`, `dgh` (`[R, 3H]`, gradients of `W_ih x + b_ih` and `W_hh h + b_hh`) and
    /// `dh_prev = dh z + dgh W_hh`.
    #[allow(clippy::too_many_arguments)]
    pub fn step_backward(
        &self,
        p: View<'_>,
        dh: &[f32],
        h_prev: &[f32],
        r: &[f32],
        z: &[f32],
        n: &[f32],
        ghn: &[f32],
        dgi: &mut [f32],
        dgh: &mut [f32],
        dh_prev: &mut [f32],
    ) {
        let h = self.h;
        let rows = dh.len() / h;
        super::kernels::gru_backward(
            rows,
            h,
            dh,
            h_prev,
            r,
            z,
            n,
            ghn,
            dgi,
            3 * h,
            dgh,
            3 * h,
            dh_prev,
        );
        gemm_nn(
            MatMut::new(dh_prev, rows, h),
            Mat::new(dgh, rows, 3 * h),
            self.whh(p),
            true,
        );
    }

    /// Batched weight gradients over all steps: `dW_hh += dgh^T h_prev`, `db_hh += sum dgh`,
    /// `db_ih += sum dgi` (the caller adds `dW_ih` per input block).
    pub fn grad_hh(&self, l: &Layout, g: &mut [f32], dgi: &[f32], dgh: &[f32], h_prev: &[f32]) {
        let h = self.h;
        let rows = dgh.len() / (3 * h);
        gemm_tn(
            MatMut::new(&mut g[l.range(self.w_hh)], 3 * h, h),
            Mat::new(dgh, rows, 3 * h),
            Mat::new(h_prev, rows, h),
            true,
        );
        bias_grad(&mut g[l.range(self.b_hh)], dgh, rows, 3 * h);
        bias_grad(&mut g[l.range(self.b_ih)], dgi, rows, 3 * h);
    }

    /// `dW_ih[:, c0 ..] += dgi^T x_block`.
    pub fn grad_ih_block(&self, l: &Layout, g: &mut [f32], c0: usize, dgi: Mat<'_>, x: Mat<'_>) {
        gemm_tn(
            MatMut::new(&mut g[l.range(self.w_ih)], 3 * self.h, self.i).cols(c0, x.cols),
            dgi,
            x,
            true,
        );
    }
}

/// Resizes `v` to `len` elements, all `T::default()` (buffers are reused across updates, so
/// this rarely allocates).
pub fn sized<T: Clone + Default>(v: &mut Vec<T>, len: usize) {
    v.clear();
    v.resize(len, T::default());
}

/// Sizes `v` to `len` elements without clearing it (buffers fully overwritten by their pass:
/// after the first batch of a shape their contents are stale, never read).
pub fn reuse<T: Clone + Default>(v: &mut Vec<T>, len: usize) {
    if v.len() != len {
        v.clear();
        v.resize(len, T::default());
    }
}

/// `max(x, 0)` in place.
pub fn relu(x: &mut [f32]) {
    for v in x {
        // A select, not a branch: vectorises.
        *v = if *v < 0.0 { 0.0 } else { *v };
    }
}

/// `dx *= (y > 0)` (ReLU backward from its output, PyTorch's rule: zero gradient at 0).
pub fn relu_backward(dx: &mut [f32], y: &[f32]) {
    for (d, &v) in dx.iter_mut().zip(y) {
        *d = if v <= 0.0 { 0.0 } else { *d };
    }
}
