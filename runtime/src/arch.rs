//! Target-specific inner loops. Every function here has a portable definition; DSP-capable
//! targets may provide faster versions with identical results.
//!
//! Kernel selection is made by `build.rs` from the target name (stable rustc never sets
//! `cfg(target_feature = "dsp")`): on `thumbv7em-*` and `thumbv8m.main-*` it emits
//! `cfg(cop_arm_dsp)` and [`dot_i8`] runs an SXTB16 + SMLAD loop written with stable
//! `core::arch::asm!`. Everywhere else (and with `COP_NO_DSP=1` at build time) [`dot_i8`] is
//! [`dot_i8_portable`]. Both are bit-identical, including int32 wrap-around: SMLAD adds its
//! two 16x16 products to the accumulator modulo 2^32 exactly like `wrapping_add`.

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

#[cfg(cop_arm_dsp)]
mod dsp {
    //! SXTB16 + SMLAD kernel. Per 4 byte pairs: two word loads, four SXTB16 (bytes 0 and 2,
    //! then bytes 1 and 3 after a rotate by 8, sign-extended into two halfwords) and two SMLAD
    //! (two 16x16 products added to the accumulator). The main loop does 16 pairs per
    //! iteration (34 instructions, 2.125 per MAC), then one word per iteration, then at most
    //! three scalar products.

    use core::arch::asm;

    #[inline]
    pub(super) fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
        let n = a.len().min(b.len());
        let blocks = n / 16;
        let words = (n / 4) % 4;
        let mut acc: i32 = 0;
        if n >= 4 {
            // SAFETY: the asm reads exactly `16 * blocks + 4 * words = 4 * (n / 4) <= n` bytes
            // from each of `a` and `b` starting at their first element, so every load is inside
            // both slices. The loads are word loads at any alignment: Armv7E-M and Armv8-M
            // Mainline allow unaligned LDR to normal memory (CCR.UNALIGN_TRP is clear out of
            // reset and never set here). The asm uses only the named registers, clobbers the
            // flags (SMLAD may set the sticky Q flag, which nothing reads) and no stack.
            unsafe {
                asm!(
                    "cmp {blocks}, #0",
                    "beq 3f",
                    "2:",
                    "ldr {wa}, [{pa}], #4",
                    "ldr {wb}, [{pb}], #4",
                    "sxtb16 {ta}, {wa}",
                    "sxtb16 {tb}, {wb}",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "sxtb16 {ta}, {wa}, ror #8",
                    "sxtb16 {tb}, {wb}, ror #8",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "ldr {wa}, [{pa}], #4",
                    "ldr {wb}, [{pb}], #4",
                    "sxtb16 {ta}, {wa}",
                    "sxtb16 {tb}, {wb}",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "sxtb16 {ta}, {wa}, ror #8",
                    "sxtb16 {tb}, {wb}, ror #8",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "ldr {wa}, [{pa}], #4",
                    "ldr {wb}, [{pb}], #4",
                    "sxtb16 {ta}, {wa}",
                    "sxtb16 {tb}, {wb}",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "sxtb16 {ta}, {wa}, ror #8",
                    "sxtb16 {tb}, {wb}, ror #8",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "ldr {wa}, [{pa}], #4",
                    "ldr {wb}, [{pb}], #4",
                    "sxtb16 {ta}, {wa}",
                    "sxtb16 {tb}, {wb}",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "sxtb16 {ta}, {wa}, ror #8",
                    "sxtb16 {tb}, {wb}, ror #8",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "subs {blocks}, {blocks}, #1",
                    "bne 2b",
                    "3:",
                    "cmp {words}, #0",
                    "beq 5f",
                    "4:",
                    "ldr {wa}, [{pa}], #4",
                    "ldr {wb}, [{pb}], #4",
                    "sxtb16 {ta}, {wa}",
                    "sxtb16 {tb}, {wb}",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "sxtb16 {ta}, {wa}, ror #8",
                    "sxtb16 {tb}, {wb}, ror #8",
                    "smlad {acc}, {ta}, {tb}, {acc}",
                    "subs {words}, {words}, #1",
                    "bne 4b",
                    "5:",
                    pa = inout(reg) a.as_ptr() => _,
                    pb = inout(reg) b.as_ptr() => _,
                    blocks = inout(reg) blocks => _,
                    words = inout(reg) words => _,
                    acc = inout(reg) acc,
                    wa = out(reg) _,
                    wb = out(reg) _,
                    ta = out(reg) _,
                    tb = out(reg) _,
                    options(readonly, nostack),
                );
            }
        }
        let done = n & !3;
        for (&x, &y) in a[done..n].iter().zip(&b[done..n]) {
            acc = acc.wrapping_add(x as i32 * y as i32);
        }
        acc
    }
}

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

    #[test]
    fn dot_wraps_like_int32() {
        // 2^17 products of 16384 sum to 2^31: one past i32::MAX, wrapping to i32::MIN.
        static BIG: [i8; 1 << 17] = [-128; 1 << 17];
        assert_eq!(dot_i8(&BIG, &BIG), i32::MIN);
        assert_eq!(dot_i8_portable(&BIG, &BIG), i32::MIN);
        assert_eq!(dot_i8(&BIG[1..], &BIG[1..]), i32::MAX - 16383);
    }
}
