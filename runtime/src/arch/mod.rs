//! Target-specific inner loops. Every function here has a portable definition; DSP-capable
//! targets may provide faster versions with identical results.
//!
//! Kernel selection is made by `build.rs` from the target name (stable rustc never sets
//! `cfg(target_feature = "dsp")`): on `thumbv7em-*` and `thumbv8m.main-*` it emits
//! `cfg(cop_arm_dsp)` and [`dot_i8`] runs an SXTB16 + SMLAD loop written with stable
//! `core::arch::asm!`. Everywhere else (and with `COP_NO_DSP=1` at build time) [`dot_i8`] is
//! [`dot_i8_portable`]. Both are bit-identical, including int32 wrap-around: SMLAD adds its
//! two 16x16 products to the accumulator modulo 2^32 exactly like `wrapping_add`.
//!
//! This file holds the dispatch and the portable definitions (the reference on every target);
//! the Arm DSP kernels are in `dsp.rs`, compiled only with `cfg(cop_arm_dsp)`.

/// True when this build's [`dot_i8`] is the Arm DSP (SXTB16 + SMLAD) kernel.
pub const DSP_KERNELS: bool = cfg!(cop_arm_dsp);

/// Dot product of two int8 vectors with int32 accumulation (wrapping on overflow). Extra
/// elements of the longer slice are ignored.
///
/// Dispatches to the DSP kernel on DSP-capable Arm targets (see [`DSP_KERNELS`]), otherwise
/// to [`dot_i8_portable`]; the results are identical.
#[inline]
pub fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    #[cfg(cop_arm_dsp)]
    {
        dsp::dot_i8(a, b)
    }
    #[cfg(not(cop_arm_dsp))]
    {
        dot_i8_portable(a, b)
    }
}

/// Portable dot product: the reference definition of [`dot_i8`] on every target.
#[inline]
pub fn dot_i8_portable(a: &[i8], b: &[i8]) -> i32 {
    a.iter()
        .zip(b)
        .fold(0i32, |acc, (&x, &y)| acc.wrapping_add(x as i32 * y as i32))
}

/// Most columns [`matvec_i8`] handles with the DSP kernel (longer inputs take the per-row
/// path, with the same results): the longest layer input of any valid spec.
pub const MATVEC_MAX_COLS: usize = crate::spec::MAX_LAYER_IN;

/// Rows per block of [`matvec_i8`]: its sums go to a stack array of this many `i32`.
pub const MATVEC_BLOCK: usize = 32;

/// Matrix-vector product of an int8 row-major matrix (`cols` per row) with an int8 vector,
/// int32 accumulation (wrapping), in blocks: for rows `first..first + n` (`n <=`
/// [`MATVEC_BLOCK`], blocks in order, covering rows `0..min(rows, w.len() / cols)`) it calls
/// `f(first, sums)` with `sums[j] = dot_i8(&w[(first + j) * cols..][..cols], x)`.
///
/// Same results as [`matvec_i8_portable`] on every target. On DSP-capable Arm targets the
/// input is sign-extended once into halfword pairs and rows are processed two at a time in
/// one asm loop, sharing those activation loads (about 1.45 instructions per MAC on 64-wide
/// rows instead of 2.1 for [`dot_i8`] per row).
#[inline]
pub fn matvec_i8(w: &[i8], cols: usize, x: &[i8], rows: usize, f: impl FnMut(usize, &[i32])) {
    #[cfg(cop_arm_dsp)]
    {
        dsp::matvec_i8(w, cols, x, rows, f)
    }
    #[cfg(not(cop_arm_dsp))]
    {
        matvec_i8_portable(w, cols, x, rows, f)
    }
}

/// An input element of the int8-weight matrix-vector products: int8 or int16.
pub trait Lane: Copy + 'static {
    /// The value as i32.
    fn wide(self) -> i32;
}

impl Lane for i8 {
    #[inline(always)]
    fn wide(self) -> i32 {
        i32::from(self)
    }
}

impl Lane for i16 {
    #[inline(always)]
    fn wide(self) -> i32 {
        i32::from(self)
    }
}

/// [`matvec_i8`] for an int16 input (int8 weights, int32 accumulation, wrapping): the wide
/// points of [`crate::spec::QuantScheme::Int8V2`]. Same blocks and results on every target;
/// the DSP build packs the halfwords into the same kernels, so a MAC costs what it costs with
/// an int8 input.
#[inline]
pub fn matvec_i16(w: &[i8], cols: usize, x: &[i16], rows: usize, f: impl FnMut(usize, &[i32])) {
    #[cfg(cop_arm_dsp)]
    {
        dsp::matvec_i16(w, cols, x, rows, f)
    }
    #[cfg(not(cop_arm_dsp))]
    {
        matvec_portable(w, cols, x, rows, f)
    }
}

/// Portable matrix-vector product: the reference definition of [`matvec_i8`] (one
/// [`dot_i8_portable`] per row, the same blocks).
#[inline]
pub fn matvec_i8_portable(
    w: &[i8],
    cols: usize,
    x: &[i8],
    rows: usize,
    f: impl FnMut(usize, &[i32]),
) {
    matvec_portable(w, cols, x, rows, f)
}

/// [`matvec_i8_portable`] for any [`Lane`] input.
#[inline]
pub fn matvec_portable<X: Lane>(
    w: &[i8],
    cols: usize,
    x: &[X],
    rows: usize,
    mut f: impl FnMut(usize, &[i32]),
) {
    if cols == 0 {
        return;
    }
    let mut acc = [0i32; MATVEC_BLOCK];
    let mut first = 0;
    let rows = rows.min(w.len() / cols);
    while first < rows {
        let n = (rows - first).min(MATVEC_BLOCK);
        let block = &mut acc[..n];
        for (j, a) in block.iter_mut().enumerate() {
            let r = first + j;
            *a = w.get(r * cols..(r + 1) * cols).map_or(0, |row| {
                row.iter().zip(x).fold(0i32, |acc, (&p, &q)| {
                    acc.wrapping_add(i32::from(p) * q.wide())
                })
            });
        }
        f(first, block);
        first += n;
    }
}

// The SXTB16 + SMLAD kernels behind `dot_i8` and `matvec_i8` on DSP-capable Arm targets.
#[cfg(cop_arm_dsp)]
mod dsp;

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference: exact i64 sum reduced mod 2^32.
    fn reference(a: &[i8], b: &[i8]) -> i32 {
        let s: i64 = a.iter().zip(b).map(|(&x, &y)| x as i64 * y as i64).sum();
        s as i32
    }

    /// Deterministic byte pattern covering all 256 values over a sweep (no RNG in this crate's
    /// dev-dependencies; the random-vector check of the DSP kernel runs under QEMU, see
    /// `firmware/`).
    fn pattern(len: usize, mul: usize, add: usize) -> [i8; 300] {
        let mut v = [0i8; 300];
        for (k, x) in v.iter_mut().enumerate().take(len) {
            *x = ((k * mul + add) % 256) as u8 as i8;
        }
        v
    }

    #[test]
    fn dot_matches_reference_all_lengths() {
        for len in 0..=300 {
            let a = pattern(len, 37, len * 11);
            let b = pattern(len, 101, 7 + len);
            assert_eq!(
                dot_i8(&a[..len], &b[..len]),
                reference(&a[..len], &b[..len]),
                "len {len}"
            );
            assert_eq!(
                dot_i8(&a[..len], &b[..len]),
                dot_i8_portable(&a[..len], &b[..len])
            );
        }
    }

    #[test]
    fn dot_extremes_and_known_values() {
        assert_eq!(dot_i8(&[], &[]), 0);
        assert_eq!(dot_i8(&[1, 2, 3], &[4, 5, 6]), 32);
        assert_eq!(dot_i8(&[-128; 64], &[-128; 64]), 64 * 16384);
        assert_eq!(dot_i8(&[-128; 64], &[127; 64]), -64 * 16256);
        assert_eq!(dot_i8(&[127; 7], &[127; 7]), 7 * 16129);
    }

    #[test]
    fn dot_ignores_extra_elements_of_longer_slice() {
        assert_eq!(dot_i8(&[1, 2, 3, 4, 5], &[1, 1]), 3);
        assert_eq!(dot_i8(&[2], &[3, 100, 100]), 6);
    }

    /// Runs `matvec_i8` and returns the sums it reported, checking the block protocol.
    fn matvec_all(w: &[i8], cols: usize, x: &[i8], rows: usize) -> std::vec::Vec<i32> {
        let mut got = std::vec::Vec::new();
        matvec_i8(w, cols, x, rows, |first, sums| {
            assert_eq!(first, got.len(), "blocks in order, none skipped");
            assert!(!sums.is_empty() && sums.len() <= MATVEC_BLOCK);
            got.extend_from_slice(sums);
        });
        got
    }

    #[test]
    fn matvec_matches_row_dots_for_all_shapes() {
        let w = pattern(300, 53, 9);
        let x = pattern(300, 29, 200);
        for cols in [1usize, 2, 3, 4, 5, 7, 8, 9, 15, 16, 17, 33, 64, 71, 135] {
            let avail = 300 / cols;
            for rows in [0, 1, 2, 3, avail.min(40), avail, avail + 5] {
                for k in [cols, cols.saturating_sub(1), cols + 2] {
                    let got = matvec_all(&w, cols, &x[..k], rows);
                    let want: std::vec::Vec<i32> = w
                        .chunks_exact(cols)
                        .take(rows)
                        .map(|row| reference(row, &x[..k]))
                        .collect();
                    assert_eq!(got, want, "cols {cols} rows {rows} k {k}");
                    let mut portable = std::vec::Vec::new();
                    matvec_i8_portable(&w, cols, &x[..k], rows, |_, s| {
                        portable.extend_from_slice(s)
                    });
                    assert_eq!(portable, want);
                }
            }
        }
        assert!(matvec_all(&w, 0, &x, 10).is_empty());
    }

    #[test]
    fn matvec_i16_matches_row_dots() {
        let w = pattern(300, 53, 9);
        let mut x = [0i16; 300];
        for (k, v) in x.iter_mut().enumerate() {
            *v = ((k * 7919 + 13) % 65536) as u16 as i16;
        }
        x[0] = i16::MIN;
        x[1] = i16::MAX;
        for cols in [1usize, 2, 3, 4, 5, 7, 8, 9, 16, 17, 33, 64, 71, 135] {
            let avail = 300 / cols;
            for rows in [0, 1, 2, 3, 5, avail.min(40), avail] {
                for k in [cols, cols.saturating_sub(1)] {
                    let mut got = std::vec::Vec::new();
                    matvec_i16(&w, cols, &x[..k], rows, |first, s| {
                        assert_eq!(first, got.len());
                        got.extend_from_slice(s)
                    });
                    let want: std::vec::Vec<i32> = w
                        .chunks_exact(cols)
                        .take(rows)
                        .map(|row| {
                            row.iter()
                                .zip(&x[..k])
                                .map(|(&a, &b)| a as i64 * b as i64)
                                .sum::<i64>() as i32
                        })
                        .collect();
                    assert_eq!(got, want, "cols {cols} rows {rows} k {k}");
                }
            }
        }
    }

    #[test]
    fn matvec_wraps_like_int32() {
        static BIG: [i8; 1 << 17] = [-128; 1 << 17];
        let got = matvec_all(&BIG, 1 << 16, &BIG, 2);
        assert_eq!(got, [1 << 30, 1 << 30]);
        let got = matvec_all(&BIG, 1 << 17, &BIG, 1);
        assert_eq!(got, [i32::MIN]);
    }

    #[test]
    fn dot_wraps_like_int32() {
        // 2^17 products of 16384 sum to 2^31: one past i32::MAX, wrapping to i32::MIN.
        static BIG: [i8; 1 << 17] = [-128; 1 << 17];
        assert_eq!(dot_i8(&BIG, &BIG), i32::MIN);
        assert_eq!(dot_i8_portable(&BIG, &BIG), i32::MIN);
        assert_eq!(dot_i8(&BIG[1..], &BIG[1..]), i32::MAX - 16383);
    }
}
