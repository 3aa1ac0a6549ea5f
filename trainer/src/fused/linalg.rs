//! Strided matrix views and the three GEMM shapes of a linear layer's forward and backward,
//! on `matrixmultiply::sgemm` (packed SIMD kernels, any row and column stride).
//!
//! A linear layer `y = x W^T + b` with `W: [out, in]` row-major needs:
//! - forward `Y (+)= X W^T` ([`gemm_nt`]),
//! - input gradient `dX (+)= dY W` ([`gemm_nn`]),
//! - weight gradient `dW (+)= dY^T X` ([`gemm_tn`]).
//!
//! A view may be a column block of a wider matrix (`ld > cols`): a layer whose input is a
//! concatenation `[a, b]` is two GEMMs on the column blocks of `W`, never a copied `[a, b]`.

/// A read-only row-major matrix view: `rows x cols`, row `r` starting at `r * ld`.
#[derive(Clone, Copy, Debug)]
pub struct Mat<'a> {
    /// The elements (at least `(rows - 1) * ld + cols` of them).
    pub data: &'a [f32],
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Row stride.
    pub ld: usize,
}

/// A mutable row-major matrix view.
#[derive(Debug)]
pub struct MatMut<'a> {
    /// The elements.
    pub data: &'a mut [f32],
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Row stride.
    pub ld: usize,
}

fn need(rows: usize, cols: usize, ld: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * ld + cols
    }
}

impl<'a> Mat<'a> {
    /// A dense `rows x cols` view of `data`.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::strided(data, rows, cols, cols)
    }

    /// A view with row stride `ld`.
    pub fn strided(data: &'a [f32], rows: usize, cols: usize, ld: usize) -> Self {
        assert!(cols <= ld || rows <= 1, "row stride {ld} < cols {cols}");
        assert!(
            data.len() >= need(rows, cols, ld),
            "view {rows}x{cols} (ld {ld}) over {} elements",
            data.len()
        );
        Mat {
            data,
            rows,
            cols,
            ld,
        }
    }

    /// Columns `c0 .. c0 + n` of this view.
    pub fn cols(&self, c0: usize, n: usize) -> Mat<'a> {
        assert!(c0 + n <= self.cols);
        let data = if self.rows == 0 || n == 0 {
            &self.data[..0]
        } else {
            &self.data[c0..]
        };
        Mat::strided(data, self.rows, n, self.ld)
    }

    /// Rows `r0 .. r0 + n` of this view.
    pub fn rows(&self, r0: usize, n: usize) -> Mat<'a> {
        assert!(r0 + n <= self.rows);
        let data = if n == 0 {
            &self.data[..0]
        } else {
            &self.data[r0 * self.ld..]
        };
        Mat::strided(data, n, self.cols, self.ld)
    }
}

impl<'a> MatMut<'a> {
    /// A dense `rows x cols` view of `data`.
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        Self::strided(data, rows, cols, cols)
    }

    /// A view with row stride `ld`.
    pub fn strided(data: &'a mut [f32], rows: usize, cols: usize, ld: usize) -> Self {
        assert!(cols <= ld || rows <= 1, "row stride {ld} < cols {cols}");
        assert!(
            data.len() >= need(rows, cols, ld),
            "view {rows}x{cols} (ld {ld}) over {} elements",
            data.len()
        );
        MatMut {
            data,
            rows,
            cols,
            ld,
        }
    }

    /// Columns `c0 .. c0 + n` of this view.
    pub fn cols(self, c0: usize, n: usize) -> MatMut<'a> {
        assert!(c0 + n <= self.cols);
        let (rows, ld) = (self.rows, self.ld);
        let data = if rows == 0 || n == 0 {
            &mut self.data[..0]
        } else {
            &mut self.data[c0..]
        };
        MatMut::strided(data, rows, n, ld)
    }
}

/// `C = alpha A B + beta C` for `A: m x k`, `B: k x n` given by element strides.
#[allow(clippy::too_many_arguments)]
fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: (&[f32], isize, isize),
    b: (&[f32], isize, isize),
    beta: f32,
    c: (&mut [f32], isize, isize),
) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        // C = beta C.
        for r in 0..m {
            for col in 0..n {
                let i = r as isize * c.1 + col as isize * c.2;
                c.0[i as usize] *= beta;
            }
        }
        return;
    }
    let (ap, bp, cp) = (a.0.as_ptr(), b.0.as_ptr(), c.0.as_mut_ptr());
    // Rows of C are disjoint memory when its columns are contiguous within a row.
    let rows_disjoint = c.2 == 1 && c.1 >= n as isize;
    if rows_disjoint && m >= 16 && m * k * n >= PAR_MIN_MACS && threads() > 1 {
        // Two halves of C's rows, the second on a scoped thread: every element is computed
        // exactly as in one call (same inner loop), so the result does not depend on it.
        let m1 = (m / 2).div_ceil(8) * 8;
        // SAFETY: as below; the two calls write disjoint row ranges of C.
        let (a2, c2) = unsafe {
            (
                SendPtr(ap.offset(m1 as isize * a.1) as *mut f32),
                SendPtr(cp.offset(m1 as isize * c.1)),
            )
        };
        let b2 = SendPtr(bp as *mut f32);
        std::thread::scope(|s| {
            s.spawn(move || {
                let (a2, b2, c2) = (a2.get(), b2.get(), c2.get());
                // SAFETY: rows m1..m of the caller's checked views.
                unsafe { raw_sgemm(m - m1, k, n, a2, a, b2, b, beta, c2, c.1, c.2) }
            });
            // SAFETY: rows 0..m1 of the caller's checked views.
            unsafe { raw_sgemm(m1, k, n, ap, a, bp, b, beta, cp, c.1, c.2) }
        });
        return;
    }
    // SAFETY: the callers' views checked that every index `r * rs + c * cs` for r < rows,
    // c < cols lies inside its slice (`Mat::strided` / `MatMut::strided`), and the shapes
    // passed here are those views' shapes; `c` is a unique borrow, so it aliases nothing.
    unsafe { raw_sgemm(m, k, n, ap, a, bp, b, beta, cp, c.1, c.2) }
}

/// Products of at least this many multiply-adds split their rows over two threads when the
/// calling thread allows it ([`with_threads`]).
const PAR_MIN_MACS: usize = 16 << 20;

thread_local! {
    static THREADS: std::cell::Cell<usize> = const { std::cell::Cell::new(1) };
}

fn threads() -> usize {
    THREADS.with(|t| t.get())
}

/// Runs `f` with the GEMMs it calls on this thread allowed `n` threads (1 or 2 are used;
/// other threads keep their own setting, 1 by default).
pub fn with_threads<R>(n: usize, f: impl FnOnce() -> R) -> R {
    let old = THREADS.with(|t| t.replace(n.max(1)));
    let out = f();
    THREADS.with(|t| t.set(old));
    out
}

/// A raw pointer that may cross to a scoped thread (the caller keeps the borrows alive and
/// the written ranges disjoint).
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);

// SAFETY: only used for disjoint row ranges of one GEMM inside `std::thread::scope`.
unsafe impl Send for SendPtr {}

impl SendPtr {
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// `matrixmultiply::sgemm` with `alpha = 1`; strides of `A` and `B` from `a`, `b`.
///
/// # Safety
/// Every `r * rs + c * cs` of the three matrices is in bounds of its pointer's allocation, and
/// `C` aliases neither `A` nor `B`.
#[allow(clippy::too_many_arguments)]
unsafe fn raw_sgemm(
    m: usize,
    k: usize,
    n: usize,
    ap: *const f32,
    a: (&[f32], isize, isize),
    bp: *const f32,
    b: (&[f32], isize, isize),
    beta: f32,
    cp: *mut f32,
    rsc: isize,
    csc: isize,
) {
    unsafe {
        matrixmultiply::sgemm(m, k, n, 1.0, ap, a.1, a.2, bp, b.1, b.2, beta, cp, rsc, csc);
    }
}

fn beta(accumulate: bool) -> f32 {
    if accumulate {
        1.0
    } else {
        0.0
    }
}

/// `Y (+)= X W^T`: `x: [R, I]`, `w: [O, I]`, `y: [R, O]`.
pub fn gemm_nt(y: MatMut<'_>, x: Mat<'_>, w: Mat<'_>, accumulate: bool) {
    assert_eq!(x.cols, w.cols, "gemm_nt: inner dims");
    assert_eq!((y.rows, y.cols), (x.rows, w.rows), "gemm_nt: output shape");
    sgemm(
        x.rows,
        x.cols,
        w.rows,
        (x.data, x.ld as isize, 1),
        (w.data, 1, w.ld as isize),
        beta(accumulate),
        (y.data, y.ld as isize, 1),
    );
}

/// `dX (+)= dY W`: `dy: [R, O]`, `w: [O, I]`, `dx: [R, I]`.
pub fn gemm_nn(dx: MatMut<'_>, dy: Mat<'_>, w: Mat<'_>, accumulate: bool) {
    assert_eq!(dy.cols, w.rows, "gemm_nn: inner dims");
    assert_eq!(
        (dx.rows, dx.cols),
        (dy.rows, w.cols),
        "gemm_nn: output shape"
    );
    sgemm(
        dy.rows,
        dy.cols,
        w.cols,
        (dy.data, dy.ld as isize, 1),
        (w.data, w.ld as isize, 1),
        beta(accumulate),
        (dx.data, dx.ld as isize, 1),
    );
}

/// `dW (+)= dY^T X`: `dy: [R, O]`, `x: [R, I]`, `dw: [O, I]`.
pub fn gemm_tn(dw: MatMut<'_>, dy: Mat<'_>, x: Mat<'_>, accumulate: bool) {
    assert_eq!(dy.rows, x.rows, "gemm_tn: inner dims");
    assert_eq!(
        (dw.rows, dw.cols),
        (dy.cols, x.cols),
        "gemm_tn: output shape"
    );
    sgemm(
        dy.cols,
        dy.rows,
        x.cols,
        (dy.data, 1, dy.ld as isize),
        (x.data, x.ld as isize, 1),
        beta(accumulate),
        (dw.data, dw.ld as isize, 1),
    );
}

/// Adds `b` to every row of `y: [R, b.len()]` (row stride `ld`).
pub fn add_bias(y: &mut [f32], rows: usize, ld: usize, b: &[f32]) {
    for r in 0..rows {
        let row = &mut y[r * ld..r * ld + b.len()];
        for (v, bb) in row.iter_mut().zip(b) {
            *v += bb;
        }
    }
}

/// `db += column sums of dy: [R, db.len()]` (row stride `ld`).
pub fn bias_grad(db: &mut [f32], dy: &[f32], rows: usize, ld: usize) {
    let w = db.len();
    for r in 0..rows {
        for (g, v) in db.iter_mut().zip(&dy[r * ld..r * ld + w]) {
            *g += v;
        }
    }
}

/// `dst += src` (same shapes).
pub fn add_to(dst: MatMut<'_>, src: Mat<'_>) {
    assert_eq!((dst.rows, dst.cols), (src.rows, src.cols), "add_to: shapes");
    for r in 0..src.rows {
        let d = &mut dst.data[r * dst.ld..r * dst.ld + src.cols];
        for (v, &s) in d
            .iter_mut()
            .zip(&src.data[r * src.ld..r * src.ld + src.cols])
        {
            *v += s;
        }
    }
}

/// `dst += src^T` (`dst: [c, r]` for `src: [r, c]`).
pub fn add_to_t(dst: MatMut<'_>, src: Mat<'_>) {
    assert_eq!(
        (dst.rows, dst.cols),
        (src.cols, src.rows),
        "add_to_t: shapes"
    );
    for r in 0..src.rows {
        for c in 0..src.cols {
            dst.data[c * dst.ld + r] += src.data[r * src.ld + c];
        }
    }
}

/// Writes `src` densely (row stride `src.cols`) into the front of `dst`.
pub fn put(dst: &mut [f32], src: Mat<'_>) {
    for r in 0..src.rows {
        dst[r * src.cols..(r + 1) * src.cols]
            .copy_from_slice(&src.data[r * src.ld..r * src.ld + src.cols]);
    }
}

/// `dX (+)= dY W` for a sparse `dy: [R, O]` (`w: [O, I]`), skipping its zeros: one `axpy` of
/// a row of `W` per non-zero. For a row with one non-zero (a one-hot action, the taken
/// action's TD gradient) the result is bit-identical to the dense product's.
pub fn sparse_nn(dx: MatMut<'_>, dy: Mat<'_>, w: Mat<'_>, accumulate: bool) {
    assert_eq!(dy.cols, w.rows, "sparse_nn: inner dims");
    assert_eq!(
        (dx.rows, dx.cols),
        (dy.rows, w.cols),
        "sparse_nn: output shape"
    );
    let n = w.cols;
    for r in 0..dy.rows {
        let out = &mut dx.data[r * dx.ld..r * dx.ld + n];
        if !accumulate {
            out.fill(0.0);
        }
        for (c, &v) in dy.data[r * dy.ld..r * dy.ld + dy.cols].iter().enumerate() {
            if v != 0.0 {
                super::kernels::axpy(out, v, &w.data[c * w.ld..c * w.ld + n]);
            }
        }
    }
}

/// `dW += dY^T X` for a sparse `dy: [R, O]` (`x: [R, I]`, `dw: [O, I]`), skipping its zeros.
pub fn sparse_tn(dw: MatMut<'_>, dy: Mat<'_>, x: Mat<'_>) {
    assert_eq!(dy.rows, x.rows, "sparse_tn: inner dims");
    assert_eq!(
        (dw.rows, dw.cols),
        (dy.cols, x.cols),
        "sparse_tn: output shape"
    );
    let n = x.cols;
    for r in 0..dy.rows {
        let xr = &x.data[r * x.ld..r * x.ld + n];
        for (c, &v) in dy.data[r * dy.ld..r * dy.ld + dy.cols].iter().enumerate() {
            if v != 0.0 {
                super::kernels::axpy(&mut dw.data[c * dw.ld..c * dw.ld + n], v, xr);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive_nt(x: &[f32], w: &[f32], r: usize, i: usize, o: usize) -> Vec<f32> {
        let mut y = vec![0.0; r * o];
        for a in 0..r {
            for b in 0..o {
                y[a * o + b] = (0..i).map(|k| x[a * i + k] * w[b * i + k]).sum();
            }
        }
        y
    }

    fn seq(n: usize, s: f32) -> Vec<f32> {
        (0..n).map(|k| (k as f32 * 0.37 + s).sin()).collect()
    }

    #[test]
    fn the_three_shapes_agree_with_naive_loops() {
        let (r, i, o) = (5, 7, 3);
        let x = seq(r * i, 0.1);
        let w = seq(o * i, 0.7);
        let dy = seq(r * o, 1.3);
        let mut y = vec![0.0; r * o];
        gemm_nt(
            MatMut::new(&mut y, r, o),
            Mat::new(&x, r, i),
            Mat::new(&w, o, i),
            false,
        );
        let want = naive_nt(&x, &w, r, i, o);
        assert!(y.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-5));
        // dX = dY W.
        let mut dx = vec![1.0; r * i];
        gemm_nn(
            MatMut::new(&mut dx, r, i),
            Mat::new(&dy, r, o),
            Mat::new(&w, o, i),
            true,
        );
        for a in 0..r {
            for k in 0..i {
                let v: f32 = 1.0 + (0..o).map(|b| dy[a * o + b] * w[b * i + k]).sum::<f32>();
                assert!((dx[a * i + k] - v).abs() < 1e-5);
            }
        }
        // dW = dY^T X.
        let mut dw = vec![0.0; o * i];
        gemm_tn(
            MatMut::new(&mut dw, o, i),
            Mat::new(&dy, r, o),
            Mat::new(&x, r, i),
            false,
        );
        for b in 0..o {
            for k in 0..i {
                let v: f32 = (0..r).map(|a| dy[a * o + b] * x[a * i + k]).sum();
                assert!((dw[b * i + k] - v).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn column_blocks_compute_a_concatenated_input() {
        // y = [a, b] W^T equals a W[:, :2]^T + b W[:, 2:]^T.
        let (r, o) = (4, 3);
        let ab = seq(r * 5, 0.2);
        let w = seq(o * 5, 0.9);
        let full = naive_nt(&ab, &w, r, 5, o);
        let mut y = vec![0.0; r * o];
        let abm = Mat::new(&ab, r, 5);
        let wm = Mat::new(&w, o, 5);
        gemm_nt(
            MatMut::new(&mut y, r, o),
            abm.cols(0, 2),
            wm.cols(0, 2),
            false,
        );
        gemm_nt(
            MatMut::new(&mut y, r, o),
            abm.cols(2, 3),
            wm.cols(2, 3),
            true,
        );
        assert!(y.iter().zip(&full).all(|(a, b)| (a - b).abs() < 1e-5));
    }

    #[test]
    fn sparse_products_match_the_dense_ones() {
        let (r, o, i) = (6, 5, 4);
        // Rows with no, one and two non-zeros.
        let mut dy = vec![0f32; r * o];
        for (row, cols) in [
            (0, vec![]),
            (1, vec![2]),
            (2, vec![0, 4]),
            (3, vec![1]),
            (5, vec![3]),
        ] {
            for c in cols {
                dy[row * o + c] = 0.5 + c as f32;
            }
        }
        let w = seq(o * i, 0.3);
        let x = seq(r * i, 0.8);
        let (mut dense, mut sparse) = (vec![0.0; r * i], vec![1.0; r * i]);
        gemm_nn(
            MatMut::new(&mut dense, r, i),
            Mat::new(&dy, r, o),
            Mat::new(&w, o, i),
            false,
        );
        sparse_nn(
            MatMut::new(&mut sparse, r, i),
            Mat::new(&dy, r, o),
            Mat::new(&w, o, i),
            false,
        );
        assert!(dense.iter().zip(&sparse).all(|(a, b)| (a - b).abs() < 1e-6));
        let (mut dense, mut sparse) = (vec![0.25; o * i], vec![0.25; o * i]);
        gemm_tn(
            MatMut::new(&mut dense, o, i),
            Mat::new(&dy, r, o),
            Mat::new(&x, r, i),
            true,
        );
        sparse_tn(
            MatMut::new(&mut sparse, o, i),
            Mat::new(&dy, r, o),
            Mat::new(&x, r, i),
        );
        assert!(dense.iter().zip(&sparse).all(|(a, b)| (a - b).abs() < 1e-6));
    }
}
