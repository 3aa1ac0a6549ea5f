//! The dot-product stage: `runtime::arch::dot_i8` (the SXTB16 + SMLAD kernel on Armv7E-M,
//! the portable loop elsewhere) against results the host computed with the portable code,
//! and the instruction cost of both kernels on a 64x64 int8 layer.

use crate::data::{dot_cases, DotCase};
use crate::{Counter, Meter};
use runtime::arch::{dot_i8, dot_i8_portable};

/// Outcome of [`check`].
#[derive(Clone, Copy, Debug, Default)]
pub struct DotCheck {
    /// Cases read.
    pub cases: u32,
    /// Cases where `dot_i8` differs from the host's value.
    pub mismatches: u32,
    /// Cases where `dot_i8_portable` on the target differs from the host's value.
    pub portable_mismatches: u32,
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
    }
    out
}

/// Rows and columns of the benchmark layer.
pub const BENCH_DIM: usize = 64;

/// Instructions of one 64x64 matrix-vector product (4096 MACs) with `dot_i8` and with
/// `dot_i8_portable`: `(dispatched, portable)`, two [`Meter`] regions in that order. Weights
/// and input are the first 64 * 64 + 64 bytes of `w`.
pub fn bench<C: Counter>(meter: &Meter<'_, C>, w: &[i8]) -> Option<(u64, u64)> {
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
    Some((fast, portable))
}
