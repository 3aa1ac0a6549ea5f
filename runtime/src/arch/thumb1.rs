//! The Armv6-M / Armv8-M Baseline layer kernel (`cfg(cop_thumb1)`, see `build.rs`): two rows
//! per pass in one `asm!` loop, with the same sums as the portable definition.
//!
//! Thumb-1 loads take a register offset but no immediate one for signed bytes (`LDRSB Rt,
//! [Rn, Rm]`), and most instructions reach only r0-r7, of which `asm!` may use r0-r5 (r6 and
//! r7 are LLVM's). LLVM's own code for two or four rows unrolls the column loop and spills
//! the row pointers to the stack (measured 6.9 instructions per MAC for four rows, 6.4 for one
//! row at a time). The loop here keeps everything in registers: the three base pointers point
//! past the last column and one negative index counts up to zero, so a column of two rows is
//! nine instructions (4.5 per MAC), the two sums in r8 and r10 (`ADD Rdn, Rm` reaches
//! them).
//!
//! `MULS` and `ADD` compute modulo 2^32, as `wrapping_add` of the products does: the sums are
//! bit-identical to [`super::matvec_portable`] (checked under QEMU on the Cortex-M0 image,
//! `docs/EMBEDDED.md`).

use core::arch::asm;

/// Sums of two rows with `x` over `k = x.len()` columns: `r0` and `r1` are the rows (at
/// least `k` bytes each).
#[inline(always)]
pub(super) fn pair(r0: &[i8], r1: &[i8], x: &[i8]) -> (i32, i32) {
    let k = x.len();
    let (Some(r0), Some(r1)) = (r0.get(..k), r1.get(..k)) else {
        return (0, 0);
    };
    if k == 0 {
        return (0, 0);
    }
    let (a0, a1): (i32, i32);
    // SAFETY: the loop reads `ptr.offset(j)` for `j` in `-k..0` of three pointers one past the
    // end of slices of exactly `k` bytes: every read is inside those slices. It writes only
    // its register operands and the clobbered r8 and r10 and touches no memory otherwise
    // (`readonly`, `nostack`). High registers can only be clobbers in Thumb-1 `asm!`: the
    // sums live in r8 and r10 and are moved to the scratch operands at the end.
    unsafe {
        asm!(
            "movs {u}, #0",
            "mov r8, {u}",
            "mov r10, {u}",
            "2:",
            "ldrsb {t}, [{x}, {j}]",
            "ldrsb {u}, [{w0}, {j}]",
            "muls {u}, {t}, {u}",
            "add r8, {u}",
            "ldrsb {u}, [{w1}, {j}]",
            "muls {u}, {t}, {u}",
            "add r10, {u}",
            "adds {j}, #1",
            "bne 2b",
            "mov {t}, r8",
            "mov {u}, r10",
            x = in(reg) x.as_ptr().add(k),
            w0 = in(reg) r0.as_ptr().add(k),
            w1 = in(reg) r1.as_ptr().add(k),
            j = inout(reg) -(k as isize) => _,
            t = out(reg) a0,
            u = out(reg) a1,
            out("r8") _,
            out("r10") _,
            options(nostack, readonly),
        );
    }
    (a0, a1)
}
