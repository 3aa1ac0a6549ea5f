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
pub const MATVEC_BLOCK: usize = 64;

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
    /// The slice as `&[i8]` when the lane type is `i8` (the kernels with an int8-only form).
    #[inline(always)]
    fn as_i8(x: &[Self]) -> Option<&[i8]> {
        let _ = x;
        None
    }
}

impl Lane for i8 {
    #[inline(always)]
    fn wide(self) -> i32 {
        i32::from(self)
    }
    #[inline(always)]
    fn as_i8(x: &[i8]) -> Option<&[i8]> {
        Some(x)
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

/// Rows per pass of the portable kernel: four, or two on Armv6-M / Armv8-M Baseline
/// (`cfg(cop_thumb1)`: eight low registers, where four rows spill their row pointers).
#[cfg(not(cop_thumb1))]
const PASS_ROWS: usize = 4;
#[cfg(cop_thumb1)]
const PASS_ROWS: usize = 2;

/// Sums of `PASS_ROWS` consecutive rows of `pass` (`cols` each, the first `x.len()` columns)
/// with `x`, into `sums` (`PASS_ROWS` entries): each input element loaded once per pass.
#[inline(always)]
fn rows_pass<X: Lane>(pass: &[i8], cols: usize, x: &[X], sums: &mut [i32]) {
    let k = x.len();
    #[cfg(not(cop_thumb1))]
    {
        let (r0, rest) = pass.split_at(cols);
        let (r1, rest) = rest.split_at(cols);
        let (r2, r3) = rest.split_at(cols);
        let (r0, r1, r2, r3) = (&r0[..k], &r1[..k], &r2[..k], &r3[..k]);
        let (mut s0, mut s1, mut s2, mut s3) = (0i32, 0i32, 0i32, 0i32);
        for j in 0..k {
            let v = x[j].wide();
            s0 = s0.wrapping_add(i32::from(r0[j]) * v);
            s1 = s1.wrapping_add(i32::from(r1[j]) * v);
            s2 = s2.wrapping_add(i32::from(r2[j]) * v);
            s3 = s3.wrapping_add(i32::from(r3[j]) * v);
        }
        sums.copy_from_slice(&[s0, s1, s2, s3]);
    }
    #[cfg(cop_thumb1)]
    {
        let (r0, r1) = pass.split_at(cols);
        let (s0, s1) = match X::as_i8(x) {
            // int8 input: the Thumb-1 asm loop (4.5 instructions per MAC).
            Some(x8) => thumb1::pair(r0, r1, x8),
            None => {
                let (r0, r1) = (&r0[..k], &r1[..k]);
                let (mut s0, mut s1) = (0i32, 0i32);
                for j in 0..k {
                    let v = x[j].wide();
                    s0 = s0.wrapping_add(i32::from(r0[j]) * v);
                    s1 = s1.wrapping_add(i32::from(r1[j]) * v);
                }
                (s0, s1)
            }
        };
        sums.copy_from_slice(&[s0, s1]);
    }
}

/// [`matvec_i8_portable`] for any [`Lane`] input: the kernel of cores without DSP
/// instructions (Cortex-M0, RISC-V rv32imac), [`PASS_ROWS`] rows at a time.
///
/// Each input element is loaded once per pass and the row sums stay in registers (one weight
/// load, one multiply and one add per MAC); the last rows of a block that do not fill a pass
/// take the same loop one row at a time. The sums are the same as one dot product per row
/// (int32 modulo 2^32 does not depend on the order): `matvec_matches_row_dots_for_all_shapes`,
/// `matvec_i16_matches_row_dots`.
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
    // Columns that take part: a shorter input multiplies the rest of each row by nothing.
    let k = cols.min(x.len());
    let x = &x[..k];
    while first < rows {
        let n = (rows - first).min(MATVEC_BLOCK);
        let block = &mut acc[..n];
        let wb = &w[first * cols..(first + n) * cols];
        let passes = n / PASS_ROWS;
        let (wq, wt) = wb.split_at(passes * PASS_ROWS * cols);
        let (aq, at) = block.split_at_mut(passes * PASS_ROWS);
        for (pass, sums) in wq
            .chunks_exact(PASS_ROWS * cols)
            .zip(aq.chunks_exact_mut(PASS_ROWS))
        {
            rows_pass(pass, cols, x, sums);
        }
        for (row, a) in wt.chunks_exact(cols).zip(at.iter_mut()) {
            *a = row
                .iter()
                .zip(x)
                .fold(0i32, |s, (&p, &q)| s.wrapping_add(i32::from(p) * q.wide()));
        }
        f(first, block);
        first += n;
    }
}

// The SXTB16 + SMLAD kernels behind `dot_i8` and `matvec_i8` on DSP-capable Arm targets.
#[cfg(cop_arm_dsp)]
mod dsp;

// The two-row asm loop of the portable kernel on Armv6-M / Armv8-M Baseline.
#[cfg(cop_thumb1)]
mod thumb1;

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
