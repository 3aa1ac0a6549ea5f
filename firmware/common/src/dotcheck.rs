//! The dot-product stage: `runtime::arch::dot_i8` (the SXTB16 + SMLAD kernel on Armv7E-M,
//! the portable loop elsewhere) against results the host computed with the portable code,
//! and the instruction cost of both kernels on a 64x64 int8 layer.

use crate::data::{dot_cases, DotCase};
use crate::{Counter, Meter};
use runtime::arch::{dot_i8, dot_i8_portable, matvec_i8, matvec_i8_portable, MATVEC_BLOCK};

/// Outcome of [`check`].
#[derive(Clone, Copy, Debug, Default)]
pub struct DotCheck {
    /// Cases read.
    pub cases: u32,
    /// Cases where `dot_i8` differs from the host's value.
    pub mismatches: u32,
    /// Cases where `dot_i8_portable` on the target differs from the host's value.
    pub portable_mismatches: u32,
    /// Matrix-vector products compared (see [`matvec_cases`]).
    pub matvec_cases: u32,
    /// Of those, products where `matvec_i8` (the two-row DSP kernel on Armv7E-M) differs from
    /// `matvec_i8_portable` in any row or in its block calls.
    pub matvec_mismatches: u32,
    /// False if the file was malformed.
    pub well_formed: bool,
}

/// Runs every case of a `dot.bin` file through both kernels.
pub fn check(bytes: &[u8]) -> DotCheck {
    let mut out = DotCheck::default();
    let Some(cases) = dot_cases(bytes) else {
        return out;
    };
    out.well_formed = true;
    for case in cases {
        let Ok(DotCase { a, b, expected }) = case else {
            out.well_formed = false;
            break;
        };
        out.cases += 1;
        if dot_i8(core::hint::black_box(a), b) != expected {
            out.mismatches += 1;
        }
        if dot_i8_portable(core::hint::black_box(a), b) != expected {
            out.portable_mismatches += 1;
        }
        let (n, bad) = matvec_cases(a, b);
        out.matvec_cases += n;
        out.matvec_mismatches += bad;
    }
    out
}

/// Column counts tried per vector pair: short rows, every tail length, the model's widths.
const MATVEC_COLS: [usize; 12] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 16, 33];

/// Treats `a` as row-major matrices of several widths (all the rows that fit, plus a row
/// count past the end) and `b` (cut to the width, and one shorter: an input shorter than the
/// rows) as the input; compares `matvec_i8` with `matvec_i8_portable` row by row, including
/// the block boundaries. Returns `(cases, mismatches)`.
pub fn matvec_cases(a: &[i8], b: &[i8]) -> (u32, u32) {
    let (mut cases, mut bad) = (0u32, 0u32);
    let mut widths = MATVEC_COLS.iter().copied().chain(core::iter::once(a.len()));
    for cols in &mut widths {
        if cols == 0 || cols > a.len() || cols > b.len() {
            continue;
        }
        let rows = a.len() / cols;
        for x in [&b[..cols], &b[..cols - 1]] {
            for want_rows in [rows, rows + 3] {
                cases += 1;
                if !same_products(a, cols, x, want_rows) {
                    bad += 1;
                }
            }
        }
    }
    (cases, bad)
}

/// Runs both kernels over the same problem and compares every reported block.
fn same_products(w: &[i8], cols: usize, x: &[i8], rows: usize) -> bool {
    const MAX_ROWS: usize = 160;
    let mut fast = [0i32; MAX_ROWS];
    let mut slow = [0i32; MAX_ROWS];
    let (mut fast_rows, mut slow_rows) = (0usize, 0usize);
    let mut ok = true;
    matvec_i8(core::hint::black_box(w), cols, x, rows, |first, sums| {
        ok &= first == fast_rows && sums.len() <= MATVEC_BLOCK;
        for (o, &s) in fast.iter_mut().skip(first).zip(sums) {
            *o = s;
        }
        fast_rows = first + sums.len();
    });
    matvec_i8_portable(core::hint::black_box(w), cols, x, rows, |first, sums| {
        ok &= first == slow_rows;
        for (o, &s) in slow.iter_mut().skip(first).zip(sums) {
            *o = s;
        }
        slow_rows = first + sums.len();
    });
    let n = fast_rows.min(MAX_ROWS);
    ok && fast_rows == slow_rows && fast[..n] == slow[..n]
}

/// Rows and columns of the benchmark layer.
pub const BENCH_DIM: usize = 64;

/// Instructions of one 64x64 matrix-vector product (4096 MACs) with `dot_i8` per row, with
/// `dot_i8_portable` per row and with `matvec_i8` (the runtime's layer kernel):
/// `(dispatched, portable, matvec)`, three [`Meter`] regions in that order. Weights and input
/// are the first 64 * 64 + 64 bytes of `w`.
pub fn bench<C: Counter>(meter: &Meter<'_, C>, w: &[i8]) -> Option<(u64, u64, u64)> {
    let (m, rest) = w.split_at_checked(BENCH_DIM * BENCH_DIM)?;
    let x = rest.get(..BENCH_DIM)?;
    let mut out = [0i32; BENCH_DIM];
    let mut run = |f: fn(&[i8], &[i8]) -> i32| {
        let ((), n) = meter.measure(|| {
            for (o, row) in out.iter_mut().zip(m.chunks_exact(BENCH_DIM)) {
                *o = f(core::hint::black_box(row), x);
            }
        });
        core::hint::black_box(&out);
        n
    };
    let fast = run(dot_i8);
    let portable = run(dot_i8_portable);
    let ((), matvec) = meter.measure(|| {
        matvec_i8(
            core::hint::black_box(m),
            BENCH_DIM,
            x,
            BENCH_DIM,
            |first, sums| {
                for (o, &s) in out.iter_mut().skip(first).zip(sums) {
                    *o = s;
                }
            },
        );
    });
    core::hint::black_box(&out);
    Some((fast, portable, matvec))
}
