//! The Arm DSP kernels (`cfg(cop_arm_dsp)`, see `build.rs`): SXTB16 + SMLAD loops in stable
//! `core::arch::asm!`, with the same results as the portable definitions in the parent module.
//!
//! [`dot_i8`], per 4 byte pairs: two word loads, four SXTB16 (bytes 0 and 2, then bytes 1 and
//! 3 after a rotate by 8, sign-extended into two halfwords) and two SMLAD (two 16x16 products
//! added to the accumulator). The main loop does 16 pairs per iteration (34 instructions,
//! 2.125 per MAC), then one word per iteration, then at most three scalar products.
//!
//! [`matvec_i8`] packs the input once ([`Packed`]) and runs one of the layer kernels over the
//! rows (narrow rows, four rows, two rows, one row at a time; see [`dots`]).
//!
//! The unrolled loops repeat one instruction group many times. Each group is written once, as
//! a macro expanding to its lines (one string, `\n`-separated, no trailing newline), so an
//! `asm!` template lists it once per copy; the assembled instructions are exactly those of the
//! group written out line by line. The macros name the `asm!` operands of the kernels that use
//! them (`{w}`, `{t}`, `{xl}`, ...), which every such kernel declares.

use core::arch::asm;
use core::mem::MaybeUninit;

/// [`dot_i8`], one word of each input (4 MACs): load a word of `a` and of `b` (post-increment),
/// sign-extend bytes 0 and 2 and then bytes 1 and 3 of each, and SMLAD each pair of halfword
/// pairs into `{acc}`. Operands: `{pa}`, `{pb}`, `{wa}`, `{wb}`, `{ta}`, `{tb}`, `{acc}`.
macro_rules! dot_word {
    () => {
        concat!(
            "ldr {wa}, [{pa}], #4\n",
            "ldr {wb}, [{pb}], #4\n",
            "sxtb16 {ta}, {wa}\n",
            "sxtb16 {tb}, {wb}\n",
            "smlad {acc}, {ta}, {tb}, {acc}\n",
            "sxtb16 {ta}, {wa}, ror #8\n",
            "sxtb16 {tb}, {wb}, ror #8\n",
            "smlad {acc}, {ta}, {tb}, {acc}"
        )
    };
}

/// One row against one packed 4-column group (4 MACs): load the row's word at `$addr` into
/// `{w}`, sign-extend its bytes 0 and 2 (into `{t}`) and 1 and 3 (into `{w}`), and SMLAD them
/// with the packed halfword pairs `{xl}` and `{xh}` into the accumulator `$acc` (an operand
/// such as `"{a0}"` or a fixed register such as `"r1"`).
#[rustfmt::skip]
macro_rules! row_word {
    ($acc:literal, $addr:literal) => {
        concat!(
            "ldr {w}, ", $addr, "\n",
            "sxtb16 {t}, {w}\n",
            "smlad ", $acc, ", {t}, {xl}, ", $acc, "\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad ", $acc, ", {w}, {xh}, ", $acc
        )
    };
}

/// Two rows (at `{pw}` and `{pw} + {stride}`) against the next packed group (8 MACs, 11
/// instructions): one LDRD of the group from `{px}` (post-increment), then the second row
/// into `{a1}` and the first (post-incrementing `{pw}`) into `{a0}`.
macro_rules! pair_group {
    () => {
        concat!(
            "ldrd {xl}, {xh}, [{px}], #8\n",
            row_word!("{a1}", "[{pw}, {stride}]"),
            "\n",
            row_word!("{a0}", "[{pw}], #4")
        )
    };
}

/// Four rows (at `{pw}`, `{pw} + {stride}`, `{pw2}`, `{pw2} + {stride}`) against the next
/// packed group (16 MACs, 21 instructions): one LDRD of the group from `r4` (post-increment),
/// then rows 1, 0, 3, 2 into `r1`, `r0`, `r3`, `r2`, post-incrementing `{pw}` and `{pw2}`.
macro_rules! quad_group {
    () => {
        concat!(
            "ldrd {xl}, {xh}, [r4], #8\n",
            row_word!("r1", "[{pw}, {stride}]"),
            "\n",
            row_word!("r0", "[{pw}], #4"),
            "\n",
            row_word!("r3", "[{pw2}, {stride}]"),
            "\n",
            row_word!("r2", "[{pw2}], #4")
        )
    };
}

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
                dot_word!(),
                dot_word!(),
                dot_word!(),
                dot_word!(),
                "subs {blocks}, {blocks}, #1",
                "bne 2b",
                "3:",
                "cmp {words}, #0",
                "beq 5f",
                "4:",
                dot_word!(),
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

/// Words of the packed input: two per 4 input bytes.
const PACKED_WORDS: usize = 2 * super::MATVEC_MAX_COLS.div_ceil(4);

/// `SXTB16` of one word: bytes 0 and 2 sign-extended into the low and high halfwords.
#[inline]
fn sxtb16(w: u32) -> u32 {
    let lo = (w as u8 as i8 as i16 as u16) as u32;
    let hi = ((w >> 16) as u8 as i8 as i16 as u16) as u32;
    lo | (hi << 16)
}

/// The input of a matrix-vector product, sign-extended and reordered so that one `LDRD`
/// gives the two SMLAD operands of 4 columns: word `2j` holds `x[4j]` and `x[4j + 2]`,
/// word `2j + 1` holds `x[4j + 1]` and `x[4j + 3]` (the order `SXTB16` and
/// `SXTB16 ..., ROR #8` give the weights). Columns past the input are zero.
/// Only the first `2 * groups` words (as returned by [`Packed::fill`]) are initialized
/// and only those are read (not zeroing the rest saves a memset per layer).
#[repr(C, align(8))]
struct Packed {
    words: MaybeUninit<[u32; PACKED_WORDS]>,
}

impl Packed {
    /// Packs `x` (at most `MATVEC_MAX_COLS` bytes; longer input is cut) and returns the
    /// number of 4-column groups written (`ceil(len / 4)`): words `0..2 * groups` are
    /// initialized.
    #[inline]
    fn fill(&mut self, x: &[i8]) -> usize {
        let n = x.len().min(super::MATVEC_MAX_COLS);
        let full = n / 4;
        let base = self.words.as_mut_ptr() as *mut u32;
        if full > 0 {
            // SAFETY: reads `4 * full <= x.len()` bytes from `x` (word loads at any
            // alignment, allowed on Armv7E-M / Armv8-M Mainline) and writes `2 * full <=
            // PACKED_WORDS` words from `base` with STRD, which needs 4-byte alignment:
            // `Packed` is 8-byte aligned. Only the named registers and the flags are
            // touched; no stack.
            unsafe {
                asm!(
                    "2:",
                    "ldr {w}, [{px}], #4",
                    "sxtb16 {t}, {w}",
                    "sxtb16 {w}, {w}, ror #8",
                    "strd {t}, {w}, [{pb}], #8",
                    "subs {n}, {n}, #1",
                    "bne 2b",
                    px = inout(reg) x.as_ptr() => _,
                    pb = inout(reg) base => _,
                    n = inout(reg) full => _,
                    w = out(reg) _,
                    t = out(reg) _,
                    options(nostack),
                );
            }
        }
        let rest = &x[4 * full..n];
        if rest.is_empty() {
            return full;
        }
        // Little-endian word of the 1 to 3 remaining bytes, zero above (built with shifts:
        // a byte-copy loop would become a `memcpy` call).
        let word = rest
            .iter()
            .enumerate()
            .fold(0u32, |acc, (i, &b)| acc | (u32::from(b as u8) << (8 * i)));
        // SAFETY: `rest` is non-empty, so `n > 4 * full` and `2 * full + 2 <= 2 *
        // ceil(n / 4) <= PACKED_WORDS`: both writes are inside the buffer.
        unsafe {
            base.add(2 * full).write(sxtb16(word));
            base.add(2 * full + 1).write(sxtb16(word >> 8));
        }
        full + 1
    }
}

impl Packed {
    /// [`Packed::fill`] for an int16 input (at most `MATVEC_MAX_COLS` values; longer input
    /// is cut): the same word order, halfwords taken as they are. Returns the groups written.
    #[inline]
    fn fill_i16(&mut self, x: &[i16]) -> usize {
        let n = x.len().min(super::MATVEC_MAX_COLS);
        let x = &x[..n];
        let base = self.words.as_mut_ptr() as *mut u32;
        let groups = n.div_ceil(4);
        let at = |i: usize| x.get(i).map_or(0, |&v| u32::from(v as u16));
        for g in 0..groups {
            let c = 4 * g;
            // SAFETY: `g < ceil(n / 4) <= MATVEC_MAX_COLS / 4` rounded up, so `2 * g + 1 <
            // PACKED_WORDS`: both writes are inside the buffer.
            unsafe {
                base.add(2 * g).write(at(c) | (at(c + 2) << 16));
                base.add(2 * g + 1).write(at(c + 1) | (at(c + 3) << 16));
            }
        }
        groups
    }
}

/// Two rows at `pw` and `pw + stride` against `groups` packed 4-column groups at `px`:
/// returns `(acc0 + dot(row0), acc1 + dot(row1))` over `4 * groups` columns.
///
/// # Safety
/// `4 * groups` bytes must be readable at `pw` and at `pw + stride`, and `2 * groups`
/// words at `px` (8-byte aligned).
#[inline(always)]
unsafe fn pair(
    pw: *const i8,
    stride: usize,
    px: *const u32,
    groups: usize,
    mut acc0: i32,
    mut acc1: i32,
) -> (i32, i32) {
    // Per group: one LDRD of the packed input, per row one LDR, two SXTB16 and two SMLAD
    // (11 instructions per 8 MACs); four groups per iteration of the main loop.
    // SAFETY: the caller guarantees the reads; the loads are LDR at any alignment
    // (Armv7E-M / Armv8-M Mainline) and LDRD at 8-byte aligned addresses. SMLAD may set
    // the sticky Q flag, which nothing reads; flags are clobbered; no stack.
    unsafe {
        asm!(
            "subs {n}, {n}, #4",
            "blt 3f",
            "2:",
            pair_group!(),
            pair_group!(),
            pair_group!(),
            pair_group!(),
            "subs {n}, {n}, #4",
            "bge 2b",
            "3:",
            "adds {n}, {n}, #4",
            "beq 5f",
            "4:",
            pair_group!(),
            "subs {n}, {n}, #1",
            "bne 4b",
            "5:",
            pw = inout(reg) pw => _,
            stride = in(reg) stride,
            px = inout(reg) px => _,
            n = inout(reg) groups => _,
            a0 = inout(reg) acc0,
            a1 = inout(reg) acc1,
            xl = out(reg) _,
            xh = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            options(readonly, nostack),
        );
    }
    (acc0, acc1)
}

/// One row at `pw` against `groups` packed groups at `px`: `acc + dot(row)`.
///
/// # Safety
/// `4 * groups` bytes must be readable at `pw`, and `2 * groups` words at `px` (8-byte
/// aligned).
#[inline(always)]
unsafe fn single(pw: *const i8, px: *const u32, groups: usize, mut acc: i32) -> i32 {
    if groups == 0 {
        return acc;
    }
    // SAFETY: as for `pair`, one row.
    unsafe {
        asm!(
            "2:",
            "ldrd {xl}, {xh}, [{px}], #8",
            row_word!("{a}", "[{pw}], #4"),
            "subs {n}, {n}, #1",
            "bne 2b",
            pw = inout(reg) pw => _,
            px = inout(reg) px => _,
            n = inout(reg) groups => _,
            a = inout(reg) acc,
            xl = out(reg) _,
            xh = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            options(readonly, nostack),
        );
    }
    acc
}

/// Scalar products of the row starting at `w[start]` and `x` over columns
/// `from..x.len()`, added to `acc`.
#[inline(always)]
fn tail<X: super::Lane>(w: &[i8], start: usize, x: &[X], from: usize, acc: i32) -> i32 {
    let (Some(r), Some(v)) = (w.get(start + from..start + x.len()), x.get(from..)) else {
        return acc;
    };
    r.iter()
        .zip(v)
        .fold(acc, |a, (&p, &q)| a.wrapping_add(p as i32 * q.wide()))
}

// Not inlined: the packed input and the block of sums live in this frame only while a
// layer runs, instead of in every caller's frame (the agent step calls several layers).
#[inline(never)]
pub(super) fn matvec_i8(
    w: &[i8],
    cols: usize,
    x: &[i8],
    rows: usize,
    f: impl FnMut(usize, &[i32]),
) {
    matvec_packed(w, cols, x, rows, f, Packed::fill)
}

/// [`matvec_i8`] for an int16 input: the same kernels, the input packed from halfwords
/// (no sign extension needed), so each MAC costs what it costs with an int8 input.
#[inline(never)]
pub(super) fn matvec_i16(
    w: &[i8],
    cols: usize,
    x: &[i16],
    rows: usize,
    f: impl FnMut(usize, &[i32]),
) {
    matvec_packed(w, cols, x, rows, f, Packed::fill_i16)
}

#[inline(always)]
fn matvec_packed<X: super::Lane>(
    w: &[i8],
    cols: usize,
    x: &[X],
    rows: usize,
    mut f: impl FnMut(usize, &[i32]),
    fill: impl FnOnce(&mut Packed, &[X]) -> usize,
) {
    if cols == 0 {
        return;
    }
    let k = cols.min(x.len());
    if k > super::MATVEC_MAX_COLS {
        return super::matvec_portable(w, cols, x, rows, f);
    }
    let rows = rows.min(w.len() / cols);
    let x = x.get(..k).unwrap_or(&[]);
    let mut packed = Packed {
        words: MaybeUninit::uninit(),
    };
    let groups = fill(&mut packed, x);
    // Not zeroed: `dots` writes every element of the block it is given.
    let mut acc = [MaybeUninit::<i32>::uninit(); super::MATVEC_BLOCK];
    let mut first = 0;
    while first < rows {
        let n = (rows - first).min(super::MATVEC_BLOCK);
        let Some(block) = acc.get_mut(..n) else {
            return;
        };
        dots(w, cols, x, &packed, groups, first, block);
        // SAFETY: `dots` initialized all `n` elements of `block` (see its contract), and
        // `MaybeUninit<i32>` has the layout of `i32`.
        let sums = unsafe { core::slice::from_raw_parts(block.as_ptr() as *const i32, n) };
        f(first, sums);
        first += n;
    }
}

/// What the pair loop keeps in memory (it has no free register for it).
#[repr(C)]
struct PairLoop {
    /// Packed input (group 0).
    px: *const u32,
    /// Groups per row.
    groups: usize,
    /// Added to the weight pointer after a pair: `2 * cols - 4 * groups`.
    advance: usize,
    /// Where the next pair's two sums go.
    out: *mut i32,
    /// Pairs left (at least 1 on entry).
    pairs: usize,
}

/// `rows` rows of 2 packed groups (8 columns, zero-padded) starting at `pw`, one
/// `stride` apart: `out[r] = dot(row r, x)`.
///
/// # Safety
/// 8 bytes readable at every row start; 4 initialized words at `px` (8-byte aligned);
/// `rows` writable `i32` at `out`; `rows >= 1`.
#[inline(always)]
unsafe fn narrow_kernel(pw: *const i8, stride: usize, px: *const u32, rows: usize, out: *mut i32) {
    // SAFETY: the caller guarantees the loads (LDR at any alignment, allowed on Armv7E-M
    // / Armv8-M Mainline; LDRD at 8-byte aligned addresses) and the `rows` stores to
    // `out`. SMUAD/SMLAD may set the sticky Q flag, which nothing reads; flags are
    // clobbered; no stack.
    unsafe {
        asm!(
            "ldrd {x0}, {x1}, [{px}]",
            "ldrd {x2}, {x3}, [{px}, #8]",
            "1:",
            "ldr {t}, [{pw}]",
            "ldr {w}, [{pw}, #4]",
            "add {pw}, {pw}, {stride}",
            "sxtb16 {a}, {t}",
            "smuad {a}, {a}, {x0}",
            "sxtb16 {t}, {t}, ror #8",
            "smlad {a}, {t}, {x1}, {a}",
            "sxtb16 {t}, {w}",
            "smlad {a}, {t}, {x2}, {a}",
            "sxtb16 {w}, {w}, ror #8",
            "smlad {a}, {w}, {x3}, {a}",
            "str {a}, [{out}], #4",
            "subs {n}, {n}, #1",
            "bne 1b",
            px = in(reg) px,
            pw = inout(reg) pw => _,
            stride = in(reg) stride,
            out = inout(reg) out => _,
            n = inout(reg) rows => _,
            x0 = out(reg) _,
            x1 = out(reg) _,
            x2 = out(reg) _,
            x3 = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            a = out(reg) _,
            options(nostack),
        );
    }
}

/// The four-row loop of [`quads_kernel`] for `full8 >= 8` groups done eight at a time
/// followed by the given remaining groups (written out: `groups - full8` copies of
/// [`quad_group!`]), with the frame of [`quads_kernel`] ([sp, #24] unused). Expands to the
/// `asm!` statement; the caller provides the safety argument.
macro_rules! quads_unrolled_tail {
    ($pw:expr, $stride:expr, $px:expr, $full8:expr, $out:expr, $groups:expr, $quads:expr;
     $($tail:expr),*) => {
        asm!(
            "sub sp, sp, #40",
            "str r4, [sp, #16]",
            "str {xl}, [sp, #20]",
            "str {w}, [sp, #28]",
            "str {t}, [sp, #32]",
            "str r0, [sp, #36]",
            "mov r0, #0",
            "str r0, [sp]",
            "str r0, [sp, #4]",
            "str r0, [sp, #8]",
            "str r0, [sp, #12]",
            "1:",
            "ldm sp, {{r0, r1, r2, r3, r4}}",
            "2:",
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            "ldr {t}, [sp, #20]",
            "cmp r4, {t}",
            "bne 2b",
            $($tail,)*
            "ldr {w}, [sp, #28]",
            "stmia {w}!, {{r0, r1, r2, r3}}",
            "str {w}, [sp, #28]",
            "ldrd {xl}, {xh}, [sp, #32]",
            "add {pw}, {pw}, {xl}",
            "add {pw2}, {pw2}, {xl}",
            "cmp {pw}, {xh}",
            "bne 1b",
            "add sp, sp, #40",
            pw = inout(reg) $pw => _,
            pw2 = inout(reg) $pw.wrapping_add(2 * $stride) => _,
            stride = in(reg) $stride,
            xl = inout(reg) $px.wrapping_add(2 * $full8) => _,
            xh = out(reg) _,
            w = inout(reg) $out => _,
            t = inout(reg) (4 * $stride).wrapping_sub(4 * $groups) => _,
            inout("r0") $pw.wrapping_add(4 * $stride * $quads) => _,
            out("r1") _,
            out("r2") _,
            out("r3") _,
            inout("r4") $px => _,
        )
    };
}

/// `quads` groups of four rows starting at `pw` (row `4q + i` at `pw + (4q + i) *
/// stride`), each against `groups` packed groups; the four sums of group `q` go to
/// `out[4q..4q + 4]`.
///
/// # Safety
/// For every row, `4 * groups` bytes must be readable at its start; `2 * groups`
/// initialized words at `px` (8-byte aligned); `4 * quads` writable `i32` at `out`;
/// `quads >= 1`.
// Inlined into `dots` (one copy per input type): out of line its own register saves
// measured 40 B more step stack (1,840 against 1,800 B), which issue 17's RAM figure for
// the generated model (<= 6,144 B) does not have room for.
#[inline(always)]
unsafe fn quads_kernel(
    pw: *const i8,
    stride: usize,
    px: *const u32,
    groups: usize,
    quads: usize,
    out: *mut i32,
) {
    // Four rows use all twelve allocatable registers (the sums in r0-r3, in row order,
    // so one STMIA stores them; the packed-input pointer in r4), so the loop's other state
    // lives in a 40-byte frame the asm pushes: [sp, #0..16] four zero words, [sp, #16]
    // packed start (so one `LDM sp, {r0-r4}` zeroes the sums and resets the input pointer),
    // [sp, #20] end of the groups done eight at a time, [sp, #24] end of all groups,
    // [sp, #28] output pointer, [sp, #32] weight pointer advance per quad (`4 * stride - 4 *
    // groups`, wrapping), [sp, #36] the weight pointer after the last quad (the first
    // variant below leaves [sp, #20] unused). Per group of 4
    // columns: one LDRD of the packed input and per row one LDR, two SXTB16 and two SMLAD
    // (21 instructions per 16 MACs).
    let full8 = groups & !7;
    // SAFETY: the caller guarantees every load (LDR at any alignment, allowed on
    // Armv7E-M / Armv8-M Mainline; LDRD at 8-byte aligned addresses, `groups` per row)
    // and the `4 * quads` stores to `out` (STMIA of words to the `i32` output, which is
    // 4-byte aligned). The asm moves `sp` down by 40 (a multiple of 8, so the stack stays
    // 8-byte aligned) for its own frame, reads only what it wrote there, and restores it
    // before the end. SMLAD may set the sticky Q flag, which nothing reads; flags are
    // clobbered. Between quads `{xl}`, `{xh}` and `{w}` are free (the groups only use
    // them as temporaries), so the end of a quad loads its two frame words by one LDRD.
    if full8 != 0 {
        // At least one eight-group iteration, then the `groups - full8` remaining groups
        // unrolled (one asm body per remainder): no entry check, no tail loop.
        // SAFETY: as stated above, for this shape.
        unsafe {
            match groups - full8 {
                0 => quads_unrolled_tail!(pw, stride, px, full8, out, groups, quads;),
                1 => quads_unrolled_tail!(pw, stride, px, full8, out, groups, quads; quad_group!()),
                2 => quads_unrolled_tail!(pw, stride, px, full8, out, groups, quads;
                    quad_group!(), quad_group!()),
                3 => quads_unrolled_tail!(pw, stride, px, full8, out, groups, quads;
                    quad_group!(), quad_group!(), quad_group!()),
                4 => quads_unrolled_tail!(pw, stride, px, full8, out, groups, quads;
                    quad_group!(), quad_group!(), quad_group!(), quad_group!()),
                5 => quads_unrolled_tail!(pw, stride, px, full8, out, groups, quads;
                    quad_group!(), quad_group!(), quad_group!(), quad_group!(), quad_group!()),
                6 => quads_unrolled_tail!(pw, stride, px, full8, out, groups, quads;
                    quad_group!(), quad_group!(), quad_group!(), quad_group!(), quad_group!(),
                    quad_group!()),
                _ => quads_unrolled_tail!(pw, stride, px, full8, out, groups, quads;
                    quad_group!(), quad_group!(), quad_group!(), quad_group!(), quad_group!(),
                    quad_group!(), quad_group!()),
            }
        }
        return;
    }
    // SAFETY: as stated above.
    unsafe {
        asm!(
            "sub sp, sp, #40",
            "str r4, [sp, #16]",
            "str {xl}, [sp, #20]",
            "str {xh}, [sp, #24]",
            "str {w}, [sp, #28]",
            "str {t}, [sp, #32]",
            "str r0, [sp, #36]",
            "mov r0, #0",
            "str r0, [sp]",
            "str r0, [sp, #4]",
            "str r0, [sp, #8]",
            "str r0, [sp, #12]",
            "1:",
            "ldm sp, {{r0, r1, r2, r3, r4}}",
            "ldr {t}, [sp, #20]",
            "cmp r4, {t}",
            "beq 3f",
            "2:",
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            "ldr {t}, [sp, #20]",
            "cmp r4, {t}",
            "bne 2b",
            "3:",
            "ldr {t}, [sp, #24]",
            "cmp r4, {t}",
            "beq 5f",
            "4:",
            quad_group!(),
            "ldr {t}, [sp, #24]",
            "cmp r4, {t}",
            "bne 4b",
            "5:",
            "ldr {w}, [sp, #28]",
            "stmia {w}!, {{r0, r1, r2, r3}}",
            "str {w}, [sp, #28]",
            "ldrd {xl}, {xh}, [sp, #32]",
            "add {pw}, {pw}, {xl}",
            "add {pw2}, {pw2}, {xl}",
            "cmp {pw}, {xh}",
            "bne 1b",
            "add sp, sp, #40",
            pw = inout(reg) pw => _,
            pw2 = inout(reg) pw.wrapping_add(2 * stride) => _,
            stride = in(reg) stride,
            xl = inout(reg) px.wrapping_add(2 * full8) => _,
            xh = inout(reg) px.wrapping_add(2 * groups) => _,
            w = inout(reg) out => _,
            t = inout(reg) (4 * stride).wrapping_sub(4 * groups) => _,
            inout("r0") pw.wrapping_add(4 * stride * quads) => _,
            out("r1") _,
            out("r2") _,
            out("r3") _,
            inout("r4") px => _,
        );
    }
}

/// `pairs` row pairs starting at `pw` (rows `2p` and `2p + 1` at `pw + 2p * stride` and
/// one `stride` further), each against `groups` packed groups; the two sums of pair `p`
/// go to `out[2p]` and `out[2p + 1]`.
///
/// # Safety
/// For every pair, `4 * groups` bytes must be readable at both row starts;
/// `2 * groups` initialized words at `px` (8-byte aligned); `2 * pairs` writable `i32`
/// at `out`; `pairs >= 1`.
#[inline(always)]
unsafe fn pairs_kernel(
    pw: *const i8,
    stride: usize,
    px: *const u32,
    groups: usize,
    pairs: usize,
    out: *mut i32,
) {
    let mut ctl = PairLoop {
        px,
        groups,
        // May be "negative" (wraps) for 1-column rows; the asm adds it modulo 2^32.
        advance: (2 * stride).wrapping_sub(4 * groups),
        out,
        pairs,
    };
    // Per pair: 6 setup, per group one LDRD of the packed input and per row one LDR, two
    // SXTB16 and two SMLAD (11 per 8 MACs, four groups per main-loop iteration), 9 to
    // store and advance.
    // SAFETY: the caller guarantees every load (LDR at any alignment, allowed on
    // Armv7E-M / Armv8-M Mainline; LDRD at 8-byte aligned addresses) and the stores to
    // `out`; `ctl` is a live local the asm reads and writes through `ctl` (word
    // accesses at its field offsets 0, 4, 8, 12, 16 on this 32-bit target). SMLAD may
    // set the sticky Q flag, which nothing reads; flags are clobbered; no stack.
    unsafe {
        asm!(
            "1:",
            "ldr {px}, [{ctl}]",
            "ldr {n}, [{ctl}, #4]",
            "mov {a0}, #0",
            "mov {a1}, #0",
            "subs {n}, {n}, #4",
            "blt 3f",
            "2:",
            pair_group!(),
            pair_group!(),
            pair_group!(),
            pair_group!(),
            "subs {n}, {n}, #4",
            "bge 2b",
            "3:",
            "adds {n}, {n}, #4",
            "beq 5f",
            "4:",
            pair_group!(),
            "subs {n}, {n}, #1",
            "bne 4b",
            "5:",
            "ldr {t}, [{ctl}, #12]",
            "strd {a0}, {a1}, [{t}], #8",
            "str {t}, [{ctl}, #12]",
            "ldr {t}, [{ctl}, #8]",
            "add {pw}, {pw}, {t}",
            "ldr {t}, [{ctl}, #16]",
            "subs {t}, {t}, #1",
            "str {t}, [{ctl}, #16]",
            "bne 1b",
            ctl = in(reg) &mut ctl as *mut PairLoop,
            pw = inout(reg) pw => _,
            stride = in(reg) stride,
            px = out(reg) _,
            n = out(reg) _,
            a0 = out(reg) _,
            a1 = out(reg) _,
            xl = out(reg) _,
            xh = out(reg) _,
            w = out(reg) _,
            t = out(reg) _,
            options(nostack),
        );
    }
}

/// `acc[j] = dot(row first + j, x)` for every `j`; writes every element of `acc`
/// (zeros when the arguments are inconsistent: `first + acc.len()` rows past `w`, an
/// input longer than the rows, or `groups != ceil(x.len() / 4)`). `packed` holds `groups`
/// initialized groups of `x`.
#[inline(never)]
fn dots<X: super::Lane>(
    w: &[i8],
    cols: usize,
    x: &[X],
    packed: &Packed,
    groups: usize,
    first: usize,
    acc: &mut [MaybeUninit<i32>],
) {
    let k = x.len();
    let n = acc.len();
    if cols == 0 || k > cols || groups != k.div_ceil(4) || first.saturating_add(n) > w.len() / cols
    {
        acc.iter_mut().for_each(|a| {
            a.write(0);
        });
        return;
    }
    let full = k / 4;
    let px = packed.words.as_ptr() as *const u32;
    let start = first * cols;
    // Whole groups of a row read `4 * groups` bytes from its start: with a partial last
    // group that runs up to 3 bytes past the row (into the next row, times zero-padded
    // input), allowed only while inside `w`. The `m` rows from `s` fit when the last one
    // does: `s + (m - 1) * cols + 4 * groups <= w.len()`; so the number of whole
    // `m`-row groups that fit is `(w.len() + cols - s - 4 * groups) / (m * cols)`.
    let fits = |s: usize, m: usize| (w.len() + cols).saturating_sub(s + 4 * groups) / (m * cols);
    if groups == 2 {
        // Rows of 5 to 8 columns (the attention key and value layers): the whole packed
        // input fits in four registers, one row at a time.
        let rows = n.min(fits(start, 1));
        if rows > 0 {
            // SAFETY: rows `first..first + n` exist (checked above); by `fits`, the
            // reads of 8 bytes from each of the first `rows` row starts end at or
            // before `start + (rows - 1) * cols + 8 <= w.len()`. `packed` has 4
            // initialized words; `acc` has `rows <= n` elements.
            unsafe {
                narrow_kernel(
                    w.as_ptr().add(start),
                    cols,
                    px,
                    rows,
                    acc.as_mut_ptr() as *mut i32,
                );
            }
        }
        for (j, a) in acc.iter_mut().enumerate().skip(rows) {
            let s = start + j * cols;
            // SAFETY: this row exists; the kernel reads `4 * full <= cols` bytes from
            // it; `packed` has `2 * groups >= 2 * full` initialized words.
            let d = unsafe { single(w.as_ptr().add(s), px, full, 0) };
            a.write(tail(w, s, x, 4 * full, d));
        }
        return;
    }
    let quads = (n / 4).min(fits(start, 4));
    if quads > 0 {
        // SAFETY: rows `first..first + n` exist (checked above), so the row starts are in
        // `w`; by `fits`, the reads of `4 * groups` bytes from every row start of the
        // first `quads` quads end at or before `start + (4 * quads - 1) * cols + 4 *
        // groups <= w.len()`. `packed` has `2 * groups` initialized words, 8-byte
        // aligned; `acc` has `4 * quads <= n` elements (written, never read, by the asm).
        unsafe {
            quads_kernel(
                w.as_ptr().add(start),
                cols,
                px,
                groups,
                quads,
                acc.as_mut_ptr() as *mut i32,
            );
        }
    }
    let done = 4 * quads;
    if done == n {
        // Every row in quads (the common case): no pair or single rows to set up.
        return;
    }
    let start = start + done * cols;
    let n = n - done;
    let Some(acc) = acc.get_mut(done..) else {
        return;
    };
    let pairs = n / 2;
    let fast = pairs.min(fits(start, 2));
    if fast > 0 {
        // SAFETY: as above for the rows after the quads: they exist, and by `fits` the
        // first `fast` pairs' reads end at or before `start + (2 * fast - 1) * cols + 4 *
        // groups <= w.len()`. `acc` has `2 * fast <= n` elements. `fast >= 1`.
        unsafe {
            pairs_kernel(
                w.as_ptr().add(start),
                cols,
                px,
                groups,
                fast,
                acc.as_mut_ptr() as *mut i32,
            );
        }
    }
    for p in fast..pairs {
        let s = start + 2 * p * cols;
        // SAFETY: rows at `s` and `s + cols` exist; the kernel reads `4 * full <= k <=
        // cols` bytes from each. `packed` has `2 * groups >= 2 * full` initialized words.
        let (a0, a1) = unsafe { pair(w.as_ptr().add(s), cols, px, full, 0, 0) };
        let a0 = tail(w, s, x, 4 * full, a0);
        let a1 = tail(w, s + cols, x, 4 * full, a1);
        if let Some([o0, o1]) = acc.get_mut(2 * p..2 * p + 2) {
            o0.write(a0);
            o1.write(a1);
        }
    }
    if n % 2 == 1 {
        let s = start + (n - 1) * cols;
        let g = if s + 4 * groups <= w.len() {
            groups
        } else {
            full
        };
        // SAFETY: this row exists, so `s + cols <= w.len()`; the kernel reads `4 * g`
        // bytes from `s`: `4 * full <= cols`, or `s + 4 * groups <= w.len()` as checked.
        // `packed` has `2 * groups >= 2 * g` initialized words, 8-byte aligned.
        let mut a = unsafe { single(w.as_ptr().add(s), px, g, 0) };
        if g < groups {
            a = tail(w, s, x, 4 * g, a);
        }
        if let Some(o) = acc.get_mut(n - 1) {
            o.write(a);
        }
    }
}
