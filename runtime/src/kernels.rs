//! Compute kernels: int8 dense (integer requantized and dequantizing), the hybrid dense
//! (f32 activations quantized per call, int8 weights), activations, attention, GRU, argmax.
//!
//! Every MAC of every dense layer goes through [`crate::arch::matvec_i8`] (the DSP two-row
//! kernel on Armv7E-M, one [`crate::arch::dot_i8_portable`] per row elsewhere), with
//! identical results on every target. Kernels never panic: mismatched lengths make
//! them process the common prefix (the model loader guarantees the lengths match).

use crate::arch::{matvec_i16, matvec_i8, Lane};
use crate::quant::requantize;

/// Read access to a vector of numbers stored in some layout (a plain slice, or little-endian
/// bytes inside a model file). Out-of-range reads give zero.
pub trait Values<T> {
    /// Element `i`, or zero when `i` is out of range.
    fn at(&self, i: usize) -> T;

    /// Elements `first..first + n` as little-endian 4-byte words, when the values are stored
    /// that way and all of them are in range (the kernels' fast path: one slice check per
    /// block of rows instead of one per element). `None` otherwise; then the kernels use
    /// [`Values::at`]. Either way the values are the same.
    #[inline]
    fn words(&self, first: usize, n: usize) -> Option<&[[u8; 4]]> {
        let _ = (first, n);
        None
    }
}

/// The words `first..first + n` of little-endian bytes, if all are in range.
#[inline]
fn le_words(bytes: &[u8], first: usize, n: usize) -> Option<&[[u8; 4]]> {
    let (words, _) = bytes.as_chunks::<4>();
    words.get(first..first.checked_add(n)?)
}

impl Values<i32> for &[i32] {
    #[inline]
    fn at(&self, i: usize) -> i32 {
        self.get(i).copied().unwrap_or(0)
    }
}

impl Values<f32> for &[f32] {
    #[inline]
    fn at(&self, i: usize) -> f32 {
        self.get(i).copied().unwrap_or(0.0)
    }
}

/// Little-endian `i32`s borrowed from bytes (a model file tensor).
#[derive(Clone, Copy, Debug)]
pub struct LeI32<'a>(pub &'a [u8]);

/// Little-endian `f32`s borrowed from bytes (a model file tensor).
#[derive(Clone, Copy, Debug)]
pub struct LeF32<'a>(pub &'a [u8]);

/// The 4 bytes of element `i`, or zeros when out of range. One bounds check and (on
/// little-endian targets with unaligned loads, like Armv7E-M) one word load.
#[inline]
fn le4(bytes: &[u8], i: usize) -> [u8; 4] {
    let (words, _) = bytes.as_chunks::<4>();
    words.get(i).copied().unwrap_or([0; 4])
}

impl LeI32<'_> {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.0.len() / 4
    }
    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl LeF32<'_> {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.0.len() / 4
    }
    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Values<i32> for LeI32<'_> {
    #[inline]
    fn at(&self, i: usize) -> i32 {
        i32::from_le_bytes(le4(self.0, i))
    }
    #[inline]
    fn words(&self, first: usize, n: usize) -> Option<&[[u8; 4]]> {
        le_words(self.0, first, n)
    }
}

impl Values<f32> for LeF32<'_> {
    #[inline]
    fn at(&self, i: usize) -> f32 {
        f32::from_le_bytes(le4(self.0, i))
    }
    #[inline]
    fn words(&self, first: usize, n: usize) -> Option<&[[u8; 4]]> {
        le_words(self.0, first, n)
    }
}

/// Integer dense layer, int8 in and out (TFLite Micro / CMSIS-NN fully-connected semantics):
/// `out[c] = clamp(requantize(dot(w[c], x) + bias[c], mult[c], shift[c]) + out_zp, lo, 127)`
/// with `lo = out_zp` when `relu` (ReLU in the quantized domain) else `-128`.
///
/// `w` is row-major `[out.len()][cols]`. The input zero point is folded into `bias` by the
/// exporter (`bias[c] = round(b / (s_in s_w[c])) - zp_in * sum_j w[c][j]`).
#[allow(clippy::too_many_arguments)]
pub fn dense_requant(
    w: &[i8],
    cols: usize,
    x: &[i8],
    bias: impl Values<i32>,
    mult: impl Values<i32>,
    shift: impl Values<i32>,
    out_zp: i32,
    relu: bool,
    out: &mut [i8],
) {
    dense_requant_with(w, cols, x, bias, mult, shift, out_zp, relu, out)
}

/// The integer type of an integer-path activation: int8, or int16 for the wide points of
/// [`crate::spec::QuantScheme::Int8V2`] and [`crate::spec::QuantScheme::Int8V3`].
pub trait QuantInt: Lane {
    /// Smallest value.
    const MIN: i32;
    /// Largest value.
    const MAX: i32;
    /// `v`, which the caller has clamped to `MIN..=MAX`.
    fn narrow(v: i32) -> Self;
    /// The matrix-vector product with int8 weights for this input type.
    fn matvec(w: &[i8], cols: usize, x: &[Self], rows: usize, f: impl FnMut(usize, &[i32]));
    /// `x` on this type's grid by a reciprocal scale ([`quantize_act_recip`] or
    /// [`quantize_act16_recip`]).
    fn quantize_recip(x: f32, inv_scale: f32, zero_point: i32) -> Self;
}

impl QuantInt for i8 {
    const MIN: i32 = -128;
    const MAX: i32 = 127;
    #[inline(always)]
    fn narrow(v: i32) -> Self {
        v as i8
    }
    #[inline(always)]
    fn matvec(w: &[i8], cols: usize, x: &[i8], rows: usize, f: impl FnMut(usize, &[i32])) {
        matvec_i8(w, cols, x, rows, f)
    }
    #[inline(always)]
    fn quantize_recip(x: f32, inv_scale: f32, zero_point: i32) -> Self {
        quantize_act_recip(x, inv_scale, zero_point)
    }
}

impl QuantInt for i16 {
    const MIN: i32 = -32768;
    const MAX: i32 = 32767;
    #[inline(always)]
    fn narrow(v: i32) -> Self {
        v as i16
    }
    #[inline(always)]
    fn matvec(w: &[i8], cols: usize, x: &[i16], rows: usize, f: impl FnMut(usize, &[i32])) {
        matvec_i16(w, cols, x, rows, f)
    }
    #[inline(always)]
    fn quantize_recip(x: f32, inv_scale: f32, zero_point: i32) -> Self {
        quantize_act16_recip(x, inv_scale, zero_point)
    }
}

/// [`dense_requant`] for int8 or int16 input `X` and output `Y` (the wide points of
/// `Int8V2`): the output clamps to `Y`'s range (`lo = out_zp` when `relu`).
#[allow(clippy::too_many_arguments)]
pub fn dense_requant_with<X: QuantInt, Y: QuantInt>(
    w: &[i8],
    cols: usize,
    x: &[X],
    bias: impl Values<i32>,
    mult: impl Values<i32>,
    shift: impl Values<i32>,
    out_zp: i32,
    relu: bool,
    out: &mut [Y],
) {
    if cols == 0 {
        return;
    }
    let lo = if relu {
        out_zp.max(Y::MIN).min(Y::MAX)
    } else {
        Y::MIN
    };
    // `Y::MIN <= lo <= Y::MAX`, so `clamp(y, lo, MAX)` is `max(clamp(y, MIN, MAX), lo)`:
    // the clamp to `Y`'s range is one SSAT, the ReLU one comparison.
    let row = move |dot: i32, b: i32, m: i32, s: i32| -> Y {
        let acc = dot.wrapping_add(b);
        let y = requantize_fast(acc, m, s)
            .saturating_add(out_zp)
            .clamp(Y::MIN, Y::MAX);
        Y::narrow(if relu { y.max(lo) } else { y })
    };
    let rows = out.len();
    X::matvec(w, cols, x, rows, move |first, dots| {
        let n = dots.len();
        let Some(out) = out.get_mut(first..first + n) else {
            return;
        };
        if let (Some(bw), Some(mw), Some(sw)) = (
            bias.words(first, n),
            mult.words(first, n),
            shift.words(first, n),
        ) {
            for ((o, &d), ((b, m), s)) in out.iter_mut().zip(dots).zip(bw.iter().zip(mw).zip(sw)) {
                *o = row(
                    d,
                    i32::from_le_bytes(*b),
                    i32::from_le_bytes(*m),
                    i32::from_le_bytes(*s),
                );
            }
        } else {
            for (j, (o, &d)) in out.iter_mut().zip(dots).enumerate() {
                let c = first + j;
                *o = row(d, bias.at(c), mult.at(c), shift.at(c));
            }
        }
    });
}

/// [`requantize`] (CMSIS-NN `arm_nn_requantize`) with its two roundings merged into one
/// 64-bit add and shift: the same value for every input (`requantize_fast_matches` tests it,
/// including all shifts and the extremes).
///
/// `requantize` computes `hm = (x m + 2^30) >> 31` (x the left-shifted input), then rounds
/// `hm / 2^e` half away from zero by adding 1 when the remainder exceeds `2^(e-1) - 1 +
/// [hm < 0]`. That is `(hm + 2^(e-1) - [hm < 0]) >> e` for `e >= 1`, and floors of powers of
/// two compose, so the result is `(x m + 2^30 + (2^(e-1) - [hm < 0]) 2^31) >> (31 + e)`.
/// The one input where `hm` wraps in 32 bits (`x == m == i32::MIN`) goes to `requantize`.
///
/// The common case of a layer epilogue, a right shift by 1 to 30 of an input below 2^30 in
/// magnitude, takes a shorter path: `hm = (2 val m + 2^31) >> 32` (the same `hm`: `2 val`
/// does not overflow, and `floor((2 v m + 2^31) / 2^32) = floor((v m + 2^30) / 2^31)`; one
/// rounding high multiply) and `(hm + 2^(e-1) - [hm < 0]) >> e`, the rounding divide with
/// `[hm < 0]` as `hm >> 31` (`|hm| <= 2^30` and `2^(e-1) <= 2^29`: the sum cannot overflow),
/// computed as `(((hm - [hm < 0]) >> (e - 1)) + 1) >> 1` (the same value, see the code).
#[inline(always)]
pub fn requantize_fast(val: i32, multiplier: i32, shift: i32) -> i32 {
    if (-30..0).contains(&shift) && multiplier != i32::MIN && val.wrapping_shl(1) >> 1 == val {
        let e = shift.unsigned_abs();
        let hm = ((i64::from(val << 1) * i64::from(multiplier) + (1 << 31)) >> 32) as i32;
        // `(t + 2^(e-1)) >> e` with `t = hm + (hm >> 31)`, as `((t >> (e-1)) + 1) >> 1`: for
        // `t = a 2^(e-1) + b`, `0 <= b < 2^(e-1)`, both are `floor((a + 1) / 2)` (no
        // constant `2^(e-1)` to build per row).
        let t = hm + (hm >> 31);
        return ((t >> (e - 1)) + 1) >> 1;
    }
    requantize_general(val, multiplier, shift)
}

/// [`requantize_fast`] outside its short path (other shifts, inputs of 2^30 and more in
/// magnitude, `multiplier == i32::MIN`): out of line and cold, so that a layer epilogue's
/// loop keeps its registers for the short path (no model in this repository takes it).
#[inline(never)]
#[cold]
fn requantize_general(val: i32, multiplier: i32, shift: i32) -> i32 {
    if multiplier == i32::MIN {
        return requantize(val, multiplier, shift);
    }
    let left = shift.clamp(0, 31) as u32;
    let right = (-(shift.clamp(-31, 0))) as u32;
    let p = i64::from(val.wrapping_shl(left)) * i64::from(multiplier) + (1 << 30);
    if right == 0 {
        return (p >> 31) as i32;
    }
    // In 32-bit halves (what Cortex-M does well): `c = 2^(e-1) - [hm < 0]` fits in i32
    // (`hi >> 31` is -1 exactly when `hm < 0`); `p + c 2^31` adds `c << 31` to the low
    // word and `c >> 1` plus the carry to the high word; a shift by `31 + e >= 32` is the
    // high word shifted by `e - 1`.
    let (lo, hi) = (p as u32, (p >> 32) as i32);
    let c = (1i32 << (right - 1)) + (hi >> 31);
    let (_, carry) = lo.overflowing_add((c as u32) << 31);
    let hi = hi.wrapping_add(c >> 1).wrapping_add(i32::from(carry));
    hi >> (right - 1)
}

/// Integer dense layer, int8 in, f32 out: `out[c] = (dot(w[c], x) + bias[c]) * scale[c]`,
/// where `scale[c] = s_in * s_w[c]` (the Q head's last layer: Q-values need no int8 output).
pub fn dense_dequant(
    w: &[i8],
    cols: usize,
    x: &[i8],
    bias: impl Values<i32>,
    scale: impl Values<f32>,
    out: &mut [f32],
) {
    dense_dequant_with(w, cols, x, bias, scale, false, out)
}

/// [`dense_dequant`] for an int8 or int16 input, with an optional ReLU on the f32 output
/// (`max(y, 0)`; Q head 1 of `Int8V2`).
pub fn dense_dequant_with<X: QuantInt>(
    w: &[i8],
    cols: usize,
    x: &[X],
    bias: impl Values<i32>,
    scale: impl Values<f32>,
    relu: bool,
    out: &mut [f32],
) {
    if cols == 0 {
        return;
    }
    let rows = out.len();
    // ReLU as a comparison (no `fmaxf` call): `max(y, 0)` for every `y` but -0.0, which gives
    // 0.0 here (and NaN gives 0.0 like `max`).
    let act = move |y: f32| {
        if relu && y.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater) {
            0.0
        } else {
            y
        }
    };
    X::matvec(w, cols, x, rows, move |first, dots| {
        let n = dots.len();
        let Some(out) = out.get_mut(first..first + n) else {
            return;
        };
        let words = bias
            .words(first, n)
            .zip(scale.words(first, n).and_then(as_f32s));
        if let Some((bw, sf)) = words {
            // Aligned scales: one slice check per block, a word load per parameter (the same
            // values as `at`).
            for ((o, &d), (b, &sc)) in out.iter_mut().zip(dots).zip(bw.iter().zip(sf)) {
                *o = act(d.wrapping_add(i32::from_le_bytes(*b)) as f32 * sc);
            }
        } else {
            for (j, (o, &d)) in out.iter_mut().zip(dots).enumerate() {
                let c = first + j;
                *o = act(d.wrapping_add(bias.at(c)) as f32 * scale.at(c));
            }
        }
    });
}

/// Plain f32 dense layer (Q head 2 of `Int8V2`): `out[c] = bias[c] + sum_j w[c][j] x[j]`,
/// summed in column order. `w` is row-major `[out.len()][cols]`; missing weights read as 0.
pub fn dense_f32(
    w: impl Values<f32>,
    cols: usize,
    x: &[f32],
    bias: impl Values<f32>,
    out: &mut [f32],
) {
    let k = cols.min(x.len());
    let rows = out.len();
    // Fast path: every weight in range and the words aligned, read as one `&[f32]` (the same
    // values and the same summation order as the element reads below).
    let all = rows.checked_mul(cols);
    let fast = all.filter(|_| cols > 0).and_then(|n| w.words(0, n));
    if let Some(wf) = fast.and_then(as_f32s) {
        for ((o, row), c) in out.iter_mut().zip(wf.chunks_exact(cols)).zip(0..) {
            let dot = row[..k]
                .iter()
                .zip(&x[..k])
                .fold(0.0f32, |acc, (&wv, &v)| acc + wv * v);
            *o = dot + bias.at(c);
        }
        return;
    }
    for (c, o) in out.iter_mut().enumerate() {
        let row = c * cols;
        let dot = x[..k]
            .iter()
            .enumerate()
            .fold(0.0f32, |acc, (j, &v)| acc + w.at(row + j) * v);
        *o = dot + bias.at(c);
    }
}

/// A bias of zeros: `+ 0.0` is kept in the arithmetic (it turns `-0.0` into `0.0`), so a
/// layer without bias computes exactly what it computed with an explicit zero bias.
#[derive(Clone, Copy, Debug, Default)]
pub struct ZeroBias;

/// Word-aligned storage for [`ZERO_WORDS`] (so the aligned fast path takes it).
#[repr(C, align(4))]
struct AlignedWords([[u8; 4]; crate::arch::MATVEC_BLOCK]);

/// `MATVEC_BLOCK` words of zero bytes (`0.0f32` and `0i32`), the [`ZeroBias`] fast path.
static ZERO_WORDS: AlignedWords = AlignedWords([[0; 4]; crate::arch::MATVEC_BLOCK]);

/// Little-endian f32 words as `&[f32]` when they are 4-byte aligned on a little-endian
/// target (then the bytes are the native representation); `None` otherwise.
#[inline]
fn as_f32s(words: &[[u8; 4]]) -> Option<&[f32]> {
    if cfg!(target_endian = "big")
        || !(words.as_ptr() as usize).is_multiple_of(core::mem::align_of::<f32>())
    {
        return None;
    }
    // SAFETY: the pointer is aligned for f32 (checked), `[u8; 4]` and `f32` have the same
    // size, so `words.len()` f32s cover exactly the same initialized bytes for the same
    // lifetime, and every bit pattern is a valid f32. On little-endian targets each value
    // equals `f32::from_le_bytes` of its word.
    Some(unsafe { core::slice::from_raw_parts(words.as_ptr() as *const f32, words.len()) })
}

impl Values<f32> for ZeroBias {
    #[inline]
    fn at(&self, _i: usize) -> f32 {
        0.0
    }
    #[inline]
    fn words(&self, _first: usize, n: usize) -> Option<&[[u8; 4]]> {
        ZERO_WORDS.0.get(..n)
    }
}

/// A `dyn` bias as a [`Values`] (the public [`dense_hybrid`] takes one).
struct DynValues<'b>(&'b dyn Values<f32>);

impl Values<f32> for DynValues<'_> {
    #[inline]
    fn at(&self, i: usize) -> f32 {
        self.0.at(i)
    }
}

/// Symmetric per-call int8 quantization of an f32 vector: returns the scale `max|x| / 127`
/// (0 when `x` is all zero or not finite, then `xq` is all zero). NaN elements are skipped by
/// the maximum (as `f32::max` does), with a plain comparison instead of a `fmaxf` call.
pub fn quantize_dynamic(x: &[f32], xq: &mut [i8]) -> f32 {
    quantize_dynamic_with_max(x, abs_max_bits(x), xq)
}

/// The maximum of `v.to_bits() & 0x7fff_ffff` over `x` (0 when empty): for non-NaN floats
/// the order of |v| is the unsigned order of these bits, and a NaN's are above infinity's.
/// The maximum over a concatenation is the maximum of the parts' maxima.
#[inline]
pub fn abs_max_bits(x: &[f32]) -> u32 {
    x.iter().fold(0u32, |m, v| m.max(v.to_bits() & 0x7fff_ffff))
}

/// [`quantize_dynamic`] given `max_bits = abs_max_bits(x)` (computed once for inputs that
/// several layers share in part): the same scale and values.
#[inline]
pub fn quantize_dynamic_with_max(x: &[f32], max_bits: u32, xq: &mut [i8]) -> f32 {
    // max |v| over the non-NaN elements (0 when none), as integers: for non-NaN floats the
    // order of |v| is the unsigned order of their bits without the sign. A NaN (bits above
    // infinity's) only wins this integer maximum if present; then the float fold, which
    // skips NaN, gives the value instead.
    let amax = if max_bits <= f32::INFINITY.to_bits() {
        f32::from_bits(max_bits)
    } else {
        x.iter().fold(0.0f32, |m, v| {
            let a = v.abs();
            if a > m {
                a
            } else {
                m
            }
        })
    };
    if !(amax.is_finite() && amax > 0.0) {
        xq.iter_mut().for_each(|q| *q = 0);
        return 0.0;
    }
    let inv = 127.0 / amax;
    if inv.is_finite() {
        // `inv` is 127 / amax correctly rounded and |v| <= amax, so |v * inv| <= 127 (1 +
        // 2^-24) after rounding, below 127.5: every rounded value is within [-127, 127]
        // (NaN gives 0; `quantize_dynamic_stays_within_127` checks the bound). So the
        // value's low byte (`as i8`, no saturation instruction) is exactly what
        // `clamp(-127, 127)` would store.
        for (q, v) in xq.iter_mut().zip(x) {
            *q = round_half_away(v * inv) as i8;
        }
    } else {
        // amax below 127 / f32::MAX: `v * inv` is infinite.
        for (q, v) in xq.iter_mut().zip(x) {
            *q = round_half_away(v * inv).clamp(-127, 127) as i8;
        }
    }
    // `amax / 127` as a multiply by the constant reciprocal (within an ulp of the quotient;
    // the layers multiply by this scale, so nothing needs the exact quotient).
    amax * (1.0 / 127.0)
}

/// [`crate::quant::round_i32`] (round half away from zero, saturating, NaN to 0) computed
/// as `(x + copysign(0.5, x)) as i32`: the same value for every input (`-0.0` and NaN
/// included: both give 0), without the two-way select.
#[inline]
pub fn round_half_away(x: f32) -> i32 {
    (x + 0.5f32.copysign(x)) as i32
}

/// [`crate::quant::quantize_i8`] with [`round_half_away`]: the same value for every input.
#[inline]
pub fn quantize_act(x: f32, scale: f32, zero_point: i32) -> i8 {
    (round_half_away(x / scale).saturating_add(zero_point)).clamp(-128, 127) as i8
}

/// [`quantize_act`] onto the int16 grid (a wide point of `Int8V2`):
/// `clamp(round(x / scale) + zp, -32768, 32767)`.
#[inline]
pub fn quantize_act16(x: f32, scale: f32, zero_point: i32) -> i16 {
    (round_half_away(x / scale).saturating_add(zero_point)).clamp(-32768, 32767) as i16
}

/// [`quantize_act`] by a reciprocal: `clamp(round(x * inv_scale) + zp, -128, 127)` with
/// `inv_scale = 1 / scale` computed once per activation point ([`recip`]), so a vector costs
/// one division instead of one per element (a division is 14 cycles on a Cortex-M4 FPU and a
/// soft-float call on cores without one). `x * (1 / scale)` can differ from `x / scale` by an
/// ulp or two, which moves the rounded value by one step only when `x / scale` lies within a
/// few ulps of a rounding boundary (`quantize_by_reciprocal_is_within_one_step` measures it).
#[inline]
pub fn quantize_act_recip(x: f32, inv_scale: f32, zero_point: i32) -> i8 {
    (round_half_away(x * inv_scale).saturating_add(zero_point)).clamp(-128, 127) as i8
}

/// [`quantize_act16`] by a reciprocal, like [`quantize_act_recip`].
#[inline]
pub fn quantize_act16_recip(x: f32, inv_scale: f32, zero_point: i32) -> i16 {
    (round_half_away(x * inv_scale).saturating_add(zero_point)).clamp(-32768, 32767) as i16
}

/// `1 / scale` for [`quantize_act_recip`] (0 for a zero or non-finite scale, which no
/// validated model has; then every value quantizes to the zero point).
#[inline]
pub fn recip(scale: f32) -> f32 {
    let r = 1.0 / scale;
    if r.is_finite() {
        r
    } else {
        0.0
    }
}

/// Hybrid dense layer (TFLite's "hybrid" kernels): f32 input quantized per call to int8
/// (symmetric, one scale), int8 weights, f32 output:
/// `out[c] = dot(w[c], xq) * (s_x * w_scale[c]) + bias[c]`. `xq` is scratch of at least
/// `cols` bytes.
pub fn dense_hybrid(
    w: &[i8],
    cols: usize,
    x: &[f32],
    w_scale: impl Values<f32>,
    bias: Option<&dyn Values<f32>>,
    xq: &mut [i8],
    out: &mut [f32],
) {
    match bias {
        Some(b) => dense_hybrid_with(w, cols, x, w_scale, DynValues(b), xq, out),
        None => dense_hybrid_with(w, cols, x, w_scale, ZeroBias, xq, out),
    }
}

/// [`dense_hybrid`] with a statically known bias type (no dynamic call per row); a layer
/// without bias passes [`ZeroBias`]. Same results as [`dense_hybrid`].
pub fn dense_hybrid_with(
    w: &[i8],
    cols: usize,
    x: &[f32],
    w_scale: impl Values<f32>,
    bias: impl Values<f32>,
    xq: &mut [i8],
    out: &mut [f32],
) {
    if cols == 0 {
        return;
    }
    let n = cols.min(x.len()).min(xq.len());
    let (xq, _) = xq.split_at_mut(n);
    let (x, _) = x.split_at(n);
    let s_x = quantize_dynamic(x, xq);
    dense_hybrid_quantized(w, cols, xq, s_x, w_scale, bias, out);
}

/// The part of [`dense_hybrid_with`] after the input quantization: `xq` is the input already
/// quantized by [`quantize_dynamic`] with scale `s_x` (so two layers reading the same input
/// quantize it once). `out[c] = dot(w[c], xq) * (s_x * w_scale[c]) + bias[c]`.
pub fn dense_hybrid_quantized(
    w: &[i8],
    cols: usize,
    xq: &[i8],
    s_x: f32,
    w_scale: impl Values<f32>,
    bias: impl Values<f32>,
    out: &mut [f32],
) {
    if cols == 0 {
        return;
    }
    let rows = out.len();
    // By value (`move`): `s_x` stays in a register instead of being reloaded per row.
    matvec_i8(w, cols, xq, rows, move |first, dots| {
        let n = dots.len();
        let Some(out) = out.get_mut(first..first + n) else {
            return;
        };
        if let (Some(sw), Some(bw)) = (w_scale.words(first, n), bias.words(first, n)) {
            if let (Some(sf), Some(bf)) = (as_f32s(sw), as_f32s(bw)) {
                // Aligned: one VLDR per parameter.
                for ((o, &d), (&sc, &b)) in out.iter_mut().zip(dots).zip(sf.iter().zip(bf)) {
                    *o = d as f32 * (s_x * sc) + b;
                }
            } else {
                for ((o, &d), (sc, b)) in out.iter_mut().zip(dots).zip(sw.iter().zip(bw)) {
                    *o = d as f32 * (s_x * f32::from_le_bytes(*sc)) + f32::from_le_bytes(*b);
                }
            }
        } else {
            for (j, (o, &d)) in out.iter_mut().zip(dots).enumerate() {
                let c = first + j;
                *o = d as f32 * (s_x * w_scale.at(c)) + bias.at(c);
            }
        }
    });
}

/// In-place ReLU on f32.
pub fn relu(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = v.max(0.0));
}

/// `e^x` exactly as micromath computes it (`F32Ext::exp`, i.e. `exp_ln2_approx(4)`), the only
/// transcendental the runtime uses. Its error on [-16, 16] is measured by the
/// `exp_error_is_bounded` test (see `docs/RUNTIME.md`).
///
/// For `|x| < 64` (every call of the agent's GRU gates, and attention weights near the
/// maximum) it runs micromath's algorithm with the same float operations in the same order,
/// but takes the integer and fractional parts of `x log2(e)` by a float-to-int conversion
/// (exact there) instead of micromath's bit manipulation, inline. The results are the same
/// bits for every such `x` (`exp_matches_micromath_*` tests, exhaustive one included);
/// everything else (larger `|x|`, NaN) calls micromath itself.
#[inline]
pub fn exp(x: f32) -> f32 {
    if x.abs() < 64.0 {
        exp_small(x)
    } else {
        // Large |x| and NaN.
        micromath::F32Ext::exp(x)
    }
}

/// micromath's `exp_ln2_approx(x, 4)` for `|x| < 64` (see [`exp`]).
#[inline]
fn exp_small(x: f32) -> f32 {
    use core::f32::consts::{E, LN_2, LOG2_E};
    const EXPONENT_MASK: u32 = 0x7F80_0000;
    // micromath first returns 1 for x == 0 (the series below gives exactly 1.0 there too,
    // for both zeros, so that test is left out), then `E` when |x - 1| < EPSILON and `1 / E`
    // when |x + 1| < EPSILON: x in {1 - 2^-24, 1} and {-1, -1 + 2^-24}, which is
    // ||x| - 1| < EPSILON (exact subtraction there) split by sign.
    if (x.abs() - 1.0).abs() < f32::EPSILON {
        return if x > 0.0 { E } else { 1.0 / E };
    }
    let t = x * LOG2_E;
    // |t| < 93: `t as i32` is trunc(t) and `t - trunc(t)` is exact, equal to micromath's
    // bit-level `fract` (up to the sign of an exact zero, which the series below maps to
    // the same 1.0).
    let whole = t as i32;
    let fract = (t - whole as f32) * LN_2;
    // micromath's `exp_smallx(4)`: 1 + x/4 (1 + x/3 (1 + x/2 (1 + x))) from the inside out.
    let mut total = 1.0f32;
    total = 1.0 + ((fract / 4.0) * total);
    total = 1.0 + ((fract / 3.0) * total);
    total = 1.0 + ((fract / 2.0) * total);
    total = 1.0 + (fract * total);
    let bits = total.to_bits();
    let exponent = (((bits & EXPONENT_MASK) >> 23) as i32 - 127).saturating_add(whole);
    if exponent < -127 {
        return 0.0;
    }
    if exponent > 128 {
        return f32::INFINITY;
    }
    f32::from_bits((bits & !EXPONENT_MASK) | (((exponent + 127) as u32) << 23))
}

/// Knots of [`SIGMOID_TABLE`] per unit of `x` (step `1/16`).
const SIG_KNOTS_PER_UNIT: i32 = 16;
/// Fractional bits between two knots (the interpolation weight's resolution).
const SIG_FRAC_BITS: u32 = 12;
/// Number of table segments: `x` in `[-16, 16)`.
const SIG_SEGMENTS: usize = 32 * SIG_KNOTS_PER_UNIT as usize;

/// `e^x` in f64 at compile time for `|x| <= 16`: `exp(x / 64)` by its Taylor series
/// (|x / 64| <= 1/4, 24 terms: below f64 rounding), squared six times (relative error about
/// 64 f64 epsilons, far below the f32 table's rounding).
const fn exp_f64_const(x: f64) -> f64 {
    let y = x / 64.0;
    let mut term = 1.0f64;
    let mut sum = 1.0f64;
    let mut k = 1;
    while k < 24 {
        term = term * y / k as f64;
        sum += term;
        k += 1;
    }
    let mut i = 0;
    while i < 6 {
        sum *= sum;
        i += 1;
    }
    sum
}

/// `sigmoid(x)` in f64 at compile time.
const fn sigmoid_f64_const(x: f64) -> f64 {
    1.0 / (1.0 + exp_f64_const(-x))
}

/// The sigmoid table: per segment `i` (`x_i = -16 + i / 16`) the value `sigmoid(x_i)` and the
/// slope per fraction step, `(sigmoid(x_{i+1}) - sigmoid(x_i)) / 2^SIG_FRAC_BITS`, both f32
/// (`SIG_SEGMENTS` x 8 bytes = 4 KiB of flash), computed at compile time.
static SIGMOID_TABLE: [[f32; 2]; SIG_SEGMENTS] = {
    let mut t = [[0.0f32; 2]; SIG_SEGMENTS];
    let mut i = 0;
    while i < SIG_SEGMENTS {
        let x0 = -16.0 + i as f64 / SIG_KNOTS_PER_UNIT as f64;
        let x1 = x0 + 1.0 / SIG_KNOTS_PER_UNIT as f64;
        let (v0, v1) = (sigmoid_f64_const(x0), sigmoid_f64_const(x1));
        t[i] = [
            v0 as f32,
            ((v1 - v0) / (1u32 << SIG_FRAC_BITS) as f64) as f32,
        ];
        i += 1;
    }
    t
};

/// `sigmoid(x)` for `x = q / 2^(4 + SIG_FRAC_BITS)`: the table segment of `q`'s integer part
/// and linear interpolation by its fraction. `q` is saturated to 21 bits (`x` in `[-16, 16)`,
/// one SSAT on Armv7-M).
#[inline(always)]
fn sigmoid_fixed(q: i32) -> f32 {
    const LIM: i32 = 1 << (8 + SIG_FRAC_BITS);
    // Offset by `LIM` (a multiple of `2^SIG_FRAC_BITS`): the same segment `(q >> FRAC) +
    // SEGMENTS / 2` and fraction, with the table's start as the base address.
    let q = q.clamp(-LIM, LIM - 1) + LIM;
    let i = (q >> SIG_FRAC_BITS) as usize;
    let f = (q & ((1 << SIG_FRAC_BITS) - 1)) as f32;
    // `i` is in 0..SIG_SEGMENTS by the clamp; `get` keeps that free of a panic path.
    let [v, s] = SIGMOID_TABLE.get(i).copied().unwrap_or([0.5, 0.0]);
    v + s * f
}

/// Scale from `x` to [`sigmoid_fixed`]'s fixed-point input.
const SIG_Q: f32 = (SIG_KNOTS_PER_UNIT << SIG_FRAC_BITS) as f32;

/// Logistic sigmoid `1 / (1 + e^-x)` by table: `x` in fixed point (`x * 2^16` converted with
/// saturation, NaN to 0), clamped to `[-16, 16)`, the segment of 1/16 found by a shift and
/// linearly interpolated with 12 fractional bits. About a dozen instructions, no `exp`, no
/// division. Measured max abs error 4.70e-5 on [-20, 20] (`sigmoid_and_tanh_errors_are_bounded`,
/// see `docs/RUNTIME.md`); NaN gives 0.5.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    sigmoid_fixed((x * SIG_Q) as i32)
}

/// Hyperbolic tangent as `2 sigmoid(2x) - 1` on the same table (`|x|` clamped to 8, where
/// tanh is 1 within 2.3e-7). Measured max abs error 9.40e-5 on [-20, 20]; `tanh(0) = 0`
/// exactly, NaN gives 0.
#[inline]
pub fn tanh(x: f32) -> f32 {
    2.0 * sigmoid_fixed((x * (2.0 * SIG_Q)) as i32) - 1.0
}

/// The sigmoid and tanh of the runtime before the table (from micromath's `exp` with a
/// division): kept as a reference for tests and comparisons.
pub mod exp_based {
    use super::exp_small;

    /// `1 / (1 + e^-x)`, `x` clamped to [-16, 16], NaN to 0.5 (the runtime's sigmoid before
    /// the table, operation for operation).
    pub fn sigmoid(x: f32) -> f32 {
        // `clamp(-16, 16)`, NaN to 0, with the common case first.
        let x = if x >= -16.0 {
            if x <= 16.0 {
                x
            } else {
                16.0
            }
        } else if x < -16.0 {
            -16.0
        } else {
            0.0
        };
        // |x| <= 16: `exp`'s inline path.
        1.0 / (1.0 + exp_small(-x))
    }

    /// `sign(x) (1 - e^{-2|x|}) / (1 + e^{-2|x|})`, `|x|` clamped to 9, NaN to 0 (the
    /// runtime's tanh before the table, operation for operation).
    pub fn tanh(x: f32) -> f32 {
        if x.is_nan() {
            return 0.0;
        }
        // `min(9.0)` by comparison (no `fminf` call; `a` is not NaN here).
        let a = x.abs();
        let a = if a < 9.0 { a } else { 9.0 };
        // |2a| <= 18: `exp`'s inline path.
        let e = exp_small(-2.0 * a);
        let t = (1.0 - e) / (1.0 + e);
        if x < 0.0 {
            -t
        } else {
            t
        }
    }
}

/// One PyTorch `GRUCell` update from precomputed gate pre-activations.
///
/// `gi = W_ih x + b_ih` and `gh = W_hh h + b_hh`, each `3H` in gate order r, z, n:
/// `r = σ(gi_r + gh_r)`, `z = σ(gi_z + gh_z)`, `n = tanh(gi_n + r * gh_n)`,
/// `h' = (1 - z) * n + z * h`. `h` (length H) is updated in place.
pub fn gru_update(gi: &[f32], gh: &[f32], h: &mut [f32]) {
    let hn = h.len();
    if gi.len() < 3 * hn || gh.len() < 3 * hn {
        return;
    }
    let (gi_r, rest) = gi.split_at(hn);
    let (gi_z, gi_n) = rest.split_at(hn);
    let (gh_r, rest) = gh.split_at(hn);
    let (gh_z, gh_n) = rest.split_at(hn);
    // Zipped slices: one pointer per stream, no index arithmetic per element.
    let gates = gi_r
        .iter()
        .zip(gi_z)
        .zip(gi_n)
        .zip(gh_r.iter().zip(gh_z).zip(gh_n));
    for (hk, (((&ir, &iz), &i_n), ((&hr, &hz), &h_n))) in h.iter_mut().zip(gates) {
        let r = sigmoid(ir + hr);
        let z = sigmoid(iz + hz);
        let n = tanh(i_n + r * h_n);
        *hk = (1.0 - z) * n + z * *hk;
    }
}

/// Square root: micromath's fast estimate refined by three Newton steps (micromath's `sqrt`
/// alone is a few percent off). Non-positive or non-finite input gives 0.
pub fn sqrt(x: f32) -> f32 {
    if !(x.is_finite() && x > 0.0) {
        return 0.0;
    }
    let mut y = micromath::F32Ext::sqrt(x);
    for _ in 0..3 {
        y = 0.5 * (y + x / y);
    }
    y
}

/// Multi-head dot-product attention over a stream of (key, value) pairs with a streaming
/// ("online") softmax, so no per-message storage is needed: per head
/// `alpha_j = softmax_j(q . k_j / sqrt(Dh))`, output `sum_j alpha_j v_j`. Only pushed pairs
/// take part (absent senders are masked by not being pushed); with none, the output is zero.
#[derive(Clone, Debug)]
pub struct OnlineAttention {
    heads: usize,
    head_dim: usize,
    inv_sqrt_dh: f32,
    max: [f32; crate::spec::MAX_HEADS],
    sum: [f32; crate::spec::MAX_HEADS],
    acc: [f32; crate::spec::MAX_COP_DIM],
    count: usize,
}

impl OnlineAttention {
    /// Starts an empty attention with `heads` x `head_dim` (clamped to the capacities).
    pub fn new(heads: usize, head_dim: usize) -> Self {
        let heads = heads.clamp(1, crate::spec::MAX_HEADS);
        let head_dim = head_dim.clamp(1, crate::spec::MAX_HEAD_DIM);
        OnlineAttention {
            heads,
            head_dim,
            inv_sqrt_dh: 1.0 / sqrt(head_dim as f32),
            max: [f32::NEG_INFINITY; crate::spec::MAX_HEADS],
            sum: [0.0; crate::spec::MAX_HEADS],
            acc: [0.0; crate::spec::MAX_COP_DIM],
            count: 0,
        }
    }

    /// Adds one present sender's key and value (each `heads * head_dim`), scored against `q`.
    pub fn push(&mut self, q: &[f32], k: &[f32], v: &[f32]) {
        let dh = self.head_dim;
        for h in 0..self.heads {
            let lo = h * dh;
            let (Some(qh), Some(kh), Some(vh)) =
                (q.get(lo..lo + dh), k.get(lo..lo + dh), v.get(lo..lo + dh))
            else {
                return;
            };
            let score = qh.iter().zip(kh).map(|(a, b)| a * b).sum::<f32>() * self.inv_sqrt_dh;
            let score = if score.is_finite() { score } else { 0.0 };
            let acc = &mut self.acc[lo..lo + dh];
            let weight = if score > self.max[h] {
                // Rescale what was accumulated under the old maximum.
                let r = if self.max[h] == f32::NEG_INFINITY {
                    0.0
                } else {
                    exp(self.max[h] - score)
                };
                self.sum[h] *= r;
                acc.iter_mut().for_each(|a| *a *= r);
                self.max[h] = score;
                1.0
            } else {
                exp(score - self.max[h])
            };
            self.sum[h] += weight;
            acc.iter_mut().zip(vh).for_each(|(a, x)| *a += weight * x);
        }
        self.count += 1;
    }

    /// Number of pairs pushed.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Writes the `heads * head_dim` output (zero when nothing was pushed).
    pub fn finish(&self, out: &mut [f32]) {
        let dh = self.head_dim;
        for (i, o) in out.iter_mut().enumerate().take(self.heads * dh) {
            let s = self.sum[i / dh];
            *o = if self.count == 0 || s <= 0.0 {
                0.0
            } else {
                self.acc[i] / s
            };
        }
    }
}

/// [`OnlineAttention`] with the key and value layers folded into the query and the output,
/// for bias-free hybrid key/value layers (`AttK`, `AttV`: `k = s_m diag(s_k) W_k xq`, the
/// same for `v`, `xq` the message quantized with scale `s_m`).
///
/// The key layer is linear, so per head `q_h . k = s_m (W_k^T diag(s_k) q)_h . xq`: the
/// query is folded once per step into `u_h = W_k,h^T diag(s_k,h) q_h / sqrt(Dh)` (`m` floats
/// per head, [`FoldedAttention::fold_query`]), and a message's score is `u_h . (s_m xq)`.
/// Likewise `sum_j alpha_j v_j = diag(s_v) W_v (sum_j alpha_j s_m,j xq_j)` per head: the
/// softmax-weighted sum is kept of the `m`-element dequantized messages (`y_h`) and the value
/// layer runs once at the end ([`FoldedAttention::finish`]). Per message that is `2 heads m`
/// float MACs instead of the key and value layers' `2 D m` int8 MACs, their `2 D` epilogues
/// and `2 D` float MACs; per step `2 D m` float MACs more. The same quantities in real
/// arithmetic as [`OnlineAttention`] over the hybrid layers' outputs, rounded differently
/// (`folded_attention_matches_layers_then_attention` bounds the difference).
///
/// `u` and `y` are caller buffers of at least `heads * m` floats each; the fold applies when
/// that fits ([`FoldedAttention::fits`]).
#[derive(Clone, Debug)]
pub struct FoldedAttention {
    heads: usize,
    head_dim: usize,
    m: usize,
    max: [f32; crate::spec::MAX_HEADS],
    sum: [f32; crate::spec::MAX_HEADS],
    count: usize,
}

/// The message length [`FoldedAttention`]'s loops are unrolled for (8 elements: an 8-byte
/// payload of 8-bit elements); other lengths take the general loops, with the same results.
const FOLD_M: usize = 8;

impl FoldedAttention {
    /// True when buffers of `cap` floats hold `u` and `y` for `heads` heads and `m`-element
    /// messages (`heads * m <= cap`), and the heads are within the capacity.
    pub fn fits(heads: usize, m: usize, cap: usize) -> bool {
        heads <= crate::spec::MAX_HEADS && heads.saturating_mul(m) <= cap
    }

    /// Starts an empty attention with `heads` x `head_dim` over `m`-element messages (heads
    /// and head dim clamped to the capacities, as [`OnlineAttention::new`] does).
    pub fn new(heads: usize, head_dim: usize, m: usize) -> Self {
        FoldedAttention {
            heads: heads.clamp(1, crate::spec::MAX_HEADS),
            head_dim: head_dim.clamp(1, crate::spec::MAX_HEAD_DIM),
            m,
            max: [f32::NEG_INFINITY; crate::spec::MAX_HEADS],
            sum: [0.0; crate::spec::MAX_HEADS],
            count: 0,
        }
    }

    /// `u[h m + j] = sum_{r in head h} q[r] s_k[r] W_k[r][j] / sqrt(Dh)` for the key layer's
    /// weights `wk` (`heads * head_dim` rows of `m`) and scales `sk`.
    pub fn fold_query(&self, wk: &[i8], sk: impl Values<f32>, q: &[f32], u: &mut [f32]) {
        let (m, dh) = (self.m, self.head_dim);
        let inv_sqrt_dh = 1.0 / sqrt(dh as f32);
        let Some(u) = u.get_mut(..self.heads * m) else {
            return;
        };
        u.iter_mut().for_each(|v| *v = 0.0);
        if m == 0 {
            return;
        }
        for (h, uh) in u.chunks_exact_mut(m).enumerate() {
            if m == FOLD_M {
                // The common message length: the head's row sums in registers (the same
                // products added in the same row order as the loop below).
                let mut acc = [0.0f32; FOLD_M];
                let mut complete = true;
                for r in h * dh..(h + 1) * dh {
                    let (Some(&qr), Some(row)) = (q.get(r), wk.get(r * m..(r + 1) * m)) else {
                        complete = false;
                        break;
                    };
                    let c = qr * sk.at(r) * inv_sqrt_dh;
                    for (a, &w) in acc.iter_mut().zip(row) {
                        *a += c * f32::from(w);
                    }
                }
                uh.copy_from_slice(&acc);
                if !complete {
                    return;
                }
                continue;
            }
            for r in h * dh..(h + 1) * dh {
                let (Some(&qr), Some(row)) = (q.get(r), wk.get(r * m..(r + 1) * m)) else {
                    return;
                };
                let c = qr * sk.at(r) * inv_sqrt_dh;
                for (a, &w) in uh.iter_mut().zip(row) {
                    *a += c * f32::from(w);
                }
            }
        }
    }

    /// Adds one present sender's dequantized message `xm = s_m xq` (`m` floats), scored
    /// against the folded query `u`; `y` (`heads * m`) is the running weighted sum.
    pub fn push(&mut self, u: &[f32], xm: &[f32], y: &mut [f32]) {
        let m = self.m;
        let (Some(u), Some(y), Some(xm)) = (
            u.get(..self.heads * m),
            y.get_mut(..self.heads * m),
            xm.get(..m),
        ) else {
            return;
        };
        if m == 0 {
            return;
        }
        for (h, (uh, yh)) in u.chunks_exact(m).zip(y.chunks_exact_mut(m)).enumerate() {
            let score = uh.iter().zip(xm).map(|(a, b)| a * b).sum::<f32>();
            let score = if score.is_finite() { score } else { 0.0 };
            let weight = if self.max[h] == f32::NEG_INFINITY {
                // The first message of this head: the sum starts here.
                yh.iter_mut().for_each(|a| *a = 0.0);
                self.max[h] = score;
                1.0
            } else if score > self.max[h] {
                // Rescale what was accumulated under the old maximum.
                let r = exp(self.max[h] - score);
                self.sum[h] *= r;
                yh.iter_mut().for_each(|a| *a *= r);
                self.max[h] = score;
                1.0
            } else {
                exp(score - self.max[h])
            };
            self.sum[h] += weight;
            yh.iter_mut().zip(xm).for_each(|(a, x)| *a += weight * x);
        }
        self.count += 1;
    }

    /// Number of messages pushed.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Writes the `heads * head_dim` output `out[r] = s_v[r] (W_v[r] . y_h) / sum_h` for the
    /// value layer's weights `wv` and scales `sv` (zero when nothing was pushed).
    pub fn finish(&self, wv: &[i8], sv: impl Values<f32>, y: &[f32], out: &mut [f32]) {
        let (m, dh) = (self.m, self.head_dim);
        // One reciprocal per head instead of a division per output.
        let mut inv = [0.0f32; crate::spec::MAX_HEADS];
        for (i, &s) in inv.iter_mut().zip(&self.sum) {
            *i = if s > 0.0 { 1.0 / s } else { 0.0 };
        }
        let n = out.len().min(self.heads * dh);
        for (h, oh) in out[..n].chunks_mut(dh).enumerate() {
            let s = self.sum.get(h).copied().unwrap_or(0.0);
            let inv_h = inv.get(h).copied().unwrap_or(0.0);
            let yh = y.get(h * m..(h + 1) * m);
            let (Some(yh), false) = (yh, self.count == 0 || s <= 0.0) else {
                oh.iter_mut().for_each(|o| *o = 0.0);
                continue;
            };
            if let Ok(&y8) = <&[f32; FOLD_M]>::try_from(yh) {
                // The common message length: the head's weighted sum `y8` in registers
                // across its rows (the same products and sums as below).
                for (j, o) in oh.iter_mut().enumerate() {
                    let r = h * dh + j;
                    *o = match wv.get(r * FOLD_M..(r + 1) * FOLD_M) {
                        Some(row) => {
                            let acc = row
                                .iter()
                                .zip(&y8)
                                .map(|(&w, &v)| f32::from(w) * v)
                                .sum::<f32>();
                            sv.at(r) * acc * inv_h
                        }
                        None => 0.0,
                    };
                }
                continue;
            }
            for (j, o) in oh.iter_mut().enumerate() {
                let r = h * dh + j;
                *o = match wv.get(r * m..(r + 1) * m) {
                    Some(row) => {
                        let acc = row
                            .iter()
                            .zip(yh)
                            .map(|(&w, &v)| f32::from(w) * v)
                            .sum::<f32>();
                        sv.at(r) * acc * inv_h
                    }
                    None => 0.0,
                };
            }
        }
    }
}

/// Index of the largest `q[i]` with `avail[i]`, lowest index on ties; `None` when no action is
/// available. NaN Q-values never win over a number.
pub fn argmax_available(q: &[f32], avail: &[bool]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (i, (&v, &ok)) in q.iter().zip(avail).enumerate() {
        if !ok {
            continue;
        }
        match best {
            None => best = Some((i, v)),
            Some((_, b)) if v > b || (b.is_nan() && !v.is_nan()) => best = Some((i, v)),
            _ => {}
        }
    }
    best.map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_lowest_index_wins_ties_and_respects_mask() {
        assert_eq!(
            argmax_available(&[1.0, 3.0, 3.0], &[true, true, true]),
            Some(1)
        );
        assert_eq!(
            argmax_available(&[1.0, 3.0, 3.0], &[true, false, true]),
            Some(2)
        );
        assert_eq!(argmax_available(&[1.0, 3.0], &[false, false]), None);
        assert_eq!(argmax_available(&[f32::NAN, -5.0], &[true, true]), Some(1));
    }

    #[test]
    fn dense_requant_relu_clamps_at_zero_point() {
        // 2x2 weights, x = [10, -10], bias 0, multiplier 0.5.
        let w = [1i8, 0, 0, 1];
        let (m, s) = crate::quant::quantize_multiplier(0.5);
        let mut out = [0i8; 2];
        let b: &[i32] = &[0, 0];
        let mm: &[i32] = &[m, m];
        let ss: &[i32] = &[s, s];
        dense_requant(&w, 2, &[10, -10], b, mm, ss, 3, true, &mut out);
        assert_eq!(out, [8, 3]);
        dense_requant(&w, 2, &[10, -10], b, mm, ss, 3, false, &mut out);
        assert_eq!(out, [8, -2]);
    }

    #[test]
    fn le_views_read_little_endian_and_zero_past_the_end() {
        let bytes = [1u8, 0, 0, 0, 0xff, 0xff, 0xff, 0xff];
        assert_eq!(LeI32(&bytes).at(0), 1);
        assert_eq!(LeI32(&bytes).at(1), -1);
        assert_eq!(LeI32(&bytes).at(2), 0);
        assert_eq!(LeF32(&1.5f32.to_le_bytes()).at(0), 1.5);
    }

    #[test]
    fn quantize_dynamic_max_skips_nan_like_the_float_fold() {
        let mut xq = [0i8; 4];
        let s = quantize_dynamic(&[1.0, f32::NAN, -3.0, 2.0], &mut xq);
        assert_eq!(s, 3.0 / 127.0);
        assert_eq!(xq, [42, 0, -127, 85]);
        assert_eq!(quantize_dynamic(&[f32::NAN, -f32::NAN], &mut xq[..2]), 0.0);
        assert_eq!(quantize_dynamic(&[-0.0, 0.0], &mut xq[..2]), 0.0);
        assert_eq!(
            quantize_dynamic(&[f32::NEG_INFINITY, 1.0], &mut xq[..2]),
            0.0
        );
        assert_eq!(
            quantize_dynamic(&[1e-45, -2e-45], &mut xq[..2]),
            2e-45 / 127.0
        );
    }

    #[test]
    fn quantize_dynamic_stays_within_127() {
        // The bound quantize_dynamic relies on (it stores the low byte, no saturation), at
        // its edges (a value past 127 would wrap and fail here): the element equal
        // to the maximum, both signs, many magnitudes (near-ties of the rounding included).
        let mut bits = 0x0000_0001u32;
        let mut xq = [0i8; 4];
        while bits < 0x7f80_0000 {
            let a = f32::from_bits(bits);
            for x in [[a, -a, a * 0.999_999, -a * 0.5], [-a, a * 0.75, a, 0.0]] {
                quantize_dynamic(&x, &mut xq);
                assert!(xq.iter().all(|&q| q >= -127), "{x:?} {xq:?}");
                for (&q, &v) in xq.iter().zip(&x) {
                    let want =
                        crate::quant::round_i32(v * (127.0 / a.abs())).clamp(-127, 127) as i8;
                    assert_eq!(q, want, "{x:?}");
                }
            }
            bits += 0x0001_3579;
        }
    }

    #[test]
    fn requantize_fast_matches() {
        let vals = [
            0,
            1,
            -1,
            2,
            -2,
            3,
            -3,
            7,
            -7,
            100,
            -100,
            12345,
            -12345,
            1 << 20,
            -(1 << 20),
            (1 << 30) - 1,
            -(1 << 30),
            i32::MAX,
            i32::MIN,
            i32::MAX - 1,
            i32::MIN + 1,
        ];
        let mults = [
            0,
            1,
            -1,
            1 << 30,
            (1 << 30) + 1,
            1_518_500_250,
            i32::MAX,
            i32::MIN,
            i32::MIN + 1,
            -(1 << 30),
            12345,
        ];
        let mut state = 0x2545_f491_u32;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state as i32
        };
        for shift in (-40..=40).chain([i32::MIN, i32::MIN + 1, -1000, 1000, i32::MAX]) {
            for &m in &mults {
                for &v in &vals {
                    assert_eq!(
                        requantize_fast(v, m, shift),
                        requantize(v, m, shift),
                        "{v} {m} {shift}"
                    );
                }
                for _ in 0..300 {
                    let v = next() >> (next() as u32 & 31);
                    assert_eq!(
                        requantize_fast(v, m, shift),
                        requantize(v, m, shift),
                        "{v} {m} {shift}"
                    );
                }
            }
            for _ in 0..3000 {
                let (v, m) = (next() >> (next() as u32 & 31), next());
                assert_eq!(
                    requantize_fast(v, m, shift),
                    requantize(v, m, shift),
                    "{v} {m} {shift}"
                );
            }
        }
    }

    #[test]
    fn round_and_quantize_match_quant_module() {
        use crate::quant::{quantize_i8, round_i32};
        let mut special = std::vec![
            0.0f32,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            -2.5,
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            2147483520.0,
            -2147483648.0,
            4.0e9,
            -4.0e9,
        ];
        // A deterministic sweep over bit patterns (every sign, exponent and many mantissas).
        let mut bits = 0u32;
        for _ in 0..200_000 {
            special.push(f32::from_bits(bits));
            bits = bits.wrapping_add(0x0000_5A5B);
        }
        for &x in &special {
            assert_eq!(
                round_half_away(x),
                round_i32(x),
                "{x:e} ({:#x})",
                x.to_bits()
            );
            for (scale, zp) in [(0.03f32, -5), (1.0, 0), (2.5e-4, 127), (7.0, -128)] {
                assert_eq!(quantize_act(x, scale, zp), quantize_i8(x, scale, zp));
            }
        }
    }

    #[test]
    fn quantize_by_reciprocal_is_within_one_step() {
        // Dense sweeps of x/scale over the whole int8 and int16 grids (every thousandth and
        // every eighth of a step: many exact ties), for scales of every magnitude the
        // exporter writes. The two forms may differ only where x/scale (exactly, in f64) is
        // within a few ulps of a rounding boundary, and then by one step.
        let mut differ = 0usize;
        let mut total = 0usize;
        let near_tie = |x: f32, scale: f32| {
            let t = (f64::from(x) / f64::from(scale)).abs();
            (t.fract() - 0.5).abs() <= 4.0 * f64::from(f32::EPSILON) * t.max(1.0)
        };
        for scale in [0.03f32, 1.0, 2.5e-4, 7.0, 0.0123457, 3.3e-6, 0.1, 1.0 / 3.0] {
            let inv = recip(scale);
            for zp in [-5i32, 0, 127, -128] {
                for i in -300_000i32..=300_000 {
                    let x = (i as f32 / 1000.0) * scale;
                    let (a, b) = (quantize_act(x, scale, zp), quantize_act_recip(x, inv, zp));
                    assert!((i32::from(a) - i32::from(b)).abs() <= 1, "{x} {scale}");
                    assert!(a == b || near_tie(x, scale), "{x} {scale}");
                    let x16 = (i as f32 / 8.0) * scale;
                    let (c, d) = (
                        quantize_act16(x16, scale, zp),
                        quantize_act16_recip(x16, inv, zp),
                    );
                    assert!((i32::from(c) - i32::from(d)).abs() <= 1, "{x16} {scale}");
                    assert!(c == d || near_tie(x16, scale), "{x16} {scale}");
                    differ += usize::from(a != b) + usize::from(c != d);
                    total += 2;
                }
            }
        }
        std::println!("quantize by reciprocal: {differ} of {total} values one step off (ties)");
        for x in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0] {
            assert_eq!(
                quantize_act_recip(x, recip(0.03), 3),
                quantize_act(x, 0.03, 3)
            );
        }
        assert_eq!(recip(0.0), 0.0);
        assert_eq!(recip(f32::NAN), 0.0);
        assert_eq!(quantize_act_recip(1.0, recip(0.0), 9), 9);
    }

    fn same_exp_bits(x: f32) -> bool {
        let (got, want) = (exp(x), micromath::F32Ext::exp(x));
        got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan())
    }

    #[test]
    fn exp_matches_micromath_sampled() {
        let specials = [
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            1.0 - f32::EPSILON / 2.0,
            -1.0 + f32::EPSILON / 2.0,
            63.999996,
            -63.999996,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1e-45,
        ];
        for x in specials {
            assert!(same_exp_bits(x), "{x:e}");
        }
        // |x| >= 64 and NaN take micromath's own function (whose debug assertions fire
        // for some of those inputs in test builds, so they are not compared here).
        // Every 4099th bit pattern below 64 in magnitude, both signs.
        let limit = 64.0f32.to_bits();
        let mut bits = 0u32;
        while bits < limit {
            for b in [bits, bits | 0x8000_0000] {
                let x = f32::from_bits(b);
                assert!(same_exp_bits(x), "{x:e} ({b:#x})");
            }
            bits += 4099;
        }
        // Dense near the GRU's range.
        let mut x = -40.0f32;
        while x < 40.0 {
            assert!(same_exp_bits(x), "{x:e}");
            x += 1.0 / 1024.0;
        }
    }

    /// Every f32 with `|x| < 64` (the fast path's domain): `cargo test --release -p runtime
    /// --lib -- --ignored exp_matches_micromath_exhaustive` (about 2.2e9 values).
    #[test]
    #[ignore = "exhaustive: run in release"]
    fn exp_matches_micromath_exhaustive() {
        let limit = 64.0f32.to_bits();
        for b in 0..limit {
            for bits in [b, b | 0x8000_0000] {
                let x = f32::from_bits(bits);
                assert!(same_exp_bits(x), "{x:e} ({bits:#x})");
            }
        }
    }

    #[test]
    fn exp_error_is_bounded() {
        // The number in docs/RUNTIME.md comes from this measurement.
        let mut worst = 0.0f64;
        let mut x = -16.0f64;
        while x <= 16.0 {
            let got = exp(x as f32) as f64;
            let want = x.exp();
            worst = worst.max(((got - want) / want).abs());
            x += 1e-3;
        }
        std::println!("measured exp max rel error on [-16, 16]: {worst:.3e}");
        assert!(worst < 4e-3, "exp max rel error {worst}");
    }

    #[test]
    fn sigmoid_and_tanh_errors_are_bounded() {
        // The numbers in docs/RUNTIME.md come from this measurement: every multiple of 2^-14
        // on [-20, 20] (655,361 points, 64 per table segment, both ends of every segment).
        let (mut ws, mut wt) = (0.0f64, 0.0f64);
        let (mut os, mut ot) = (0.0f64, 0.0f64);
        for i in -(20i32 << 14)..=(20 << 14) {
            let x = i as f64 / 16384.0;
            let (s, t) = (1.0 / (1.0 + (-x).exp()), x.tanh());
            ws = ws.max((sigmoid(x as f32) as f64 - s).abs());
            wt = wt.max((tanh(x as f32) as f64 - t).abs());
            os = os.max((exp_based::sigmoid(x as f32) as f64 - s).abs());
            ot = ot.max((exp_based::tanh(x as f32) as f64 - t).abs());
        }
        std::println!(
            "measured max abs error: sigmoid {ws:.3e}, tanh {wt:.3e} (table); \
             sigmoid {os:.3e}, tanh {ot:.3e} (exp-based)"
        );
        assert!(ws < 5e-5, "sigmoid {ws}");
        assert!(wt < 1e-4, "tanh {wt}");
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(sigmoid(0.0), 0.5);
        assert_eq!(tanh(f32::NAN), 0.0);
        assert_eq!(sigmoid(f32::NAN), 0.5);
        for x in [f32::INFINITY, f32::MAX, 1e30, 16.0, 15.999] {
            assert!(
                (sigmoid(x) - 1.0).abs() < 2e-7 && (sigmoid(-x)).abs() < 2e-7,
                "{x}"
            );
            assert!(
                (tanh(x) - 1.0).abs() < 1e-6 && (tanh(-x) + 1.0).abs() < 1e-6,
                "{x}"
            );
        }
        // Monotone (non-decreasing, up to one f32 rounding of the interpolation near 1) over a
        // sweep of bit patterns, and within [0, 1] / [-1, 1].
        let mut prev = (f32::NEG_INFINITY, 0.0f32, -1.0f32);
        let mut bits = 0u32;
        let mut xs = std::vec::Vec::new();
        for _ in 0..100_000 {
            xs.push(f32::from_bits(bits));
            bits = bits.wrapping_add(0x0000_A5A7);
        }
        xs.retain(|x| x.is_finite());
        xs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        for &x in &xs {
            let (s, t) = (sigmoid(x), tanh(x));
            assert!((0.0..=1.0).contains(&s) && (-1.0..=1.0).contains(&t), "{x}");
            let ulp = f32::EPSILON;
            assert!(
                s >= prev.1 - ulp && t >= prev.2 - 2.0 * ulp,
                "not monotone at {x} after {}",
                prev.0
            );
            prev = (x, s, t);
        }
    }

    #[test]
    fn sigmoid_table_matches_f64() {
        for (i, &[v, s]) in SIGMOID_TABLE.iter().enumerate() {
            let x0 = -16.0 + i as f64 / 16.0;
            let (v0, v1) = (
                1.0 / (1.0 + (-x0).exp()),
                1.0 / (1.0 + (-(x0 + 1.0 / 16.0)).exp()),
            );
            assert!(((v as f64) - v0).abs() <= v0 * 1e-7, "{i}");
            let want = (v1 - v0) / 4096.0;
            assert!(((s as f64) - want).abs() <= want * 1e-6, "{i}");
        }
    }

    #[test]
    fn folded_attention_matches_layers_then_attention() {
        // Deterministic pseudo-random weights, scales, query and messages.
        let mut state = 0x9e37_79b9_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        let mut worst = 0.0f32;
        for &(heads, dh, m, msgs) in &[
            (1usize, 32usize, 8usize, 10usize),
            (4, 32, 32, 10),
            (2, 5, 3, 1),
            (1, 4, 4, 0),
            (3, 8, 8, 15),
        ] {
            let d = heads * dh;
            let wk: std::vec::Vec<i8> = (0..d * m).map(|_| next() as i8).collect();
            let wv: std::vec::Vec<i8> = (0..d * m).map(|_| next() as i8).collect();
            let scale = |n: &mut dyn FnMut() -> u32| (n() % 1000) as f32 * 1e-5 + 1e-3;
            let sk: std::vec::Vec<f32> = (0..d).map(|_| scale(&mut next)).collect();
            let sv: std::vec::Vec<f32> = (0..d).map(|_| scale(&mut next)).collect();
            let q: std::vec::Vec<f32> = (0..d)
                .map(|_| (next() % 2001) as f32 / 500.0 - 2.0)
                .collect();
            let mut att = OnlineAttention::new(heads, dh);
            let mut fatt = FoldedAttention::new(heads, dh, m);
            let (mut u, mut y) = (std::vec![0.0f32; d], std::vec![f32::NAN; d]);
            assert!(FoldedAttention::fits(heads, m, d));
            fatt.fold_query(&wk, &sk[..], &q, &mut u);
            for _ in 0..msgs {
                let msg: std::vec::Vec<f32> = (0..m)
                    .map(|_| (next() % 2001) as f32 / 1000.0 - 1.0)
                    .collect();
                let mut xq = std::vec![0i8; m];
                let s_m = quantize_dynamic(&msg, &mut xq);
                let (mut k, mut v) = (std::vec![0.0f32; d], std::vec![0.0f32; d]);
                dense_hybrid_quantized(&wk, m, &xq, s_m, &sk[..], ZeroBias, &mut k);
                dense_hybrid_quantized(&wv, m, &xq, s_m, &sv[..], ZeroBias, &mut v);
                att.push(&q, &k, &v);
                let xm: std::vec::Vec<f32> = xq.iter().map(|&x| f32::from(x) * s_m).collect();
                fatt.push(&u, &xm, &mut y);
            }
            assert_eq!(fatt.count(), att.count());
            let (mut want, mut got) = (std::vec![1.0f32; d], std::vec![1.0f32; d]);
            att.finish(&mut want);
            fatt.finish(&wv, &sv[..], &y, &mut got);
            for (a, b) in got.iter().zip(&want) {
                let e = (a - b).abs() / (1.0 + b.abs());
                worst = worst.max(e);
                assert!(e < 1e-4, "{heads} {dh} {m}: {got:?} vs {want:?}");
            }
            if msgs == 0 {
                assert!(got.iter().all(|&v| v == 0.0));
            }
        }
        std::println!("folded attention vs layers + attention: max rel difference {worst:.2e}");
    }

    #[test]
    fn folded_attention_unrolled_length_is_bit_identical_to_the_general_loops() {
        // `fold_query` and `finish` take register-resident loops for `m == FOLD_M`; the
        // general loops are written out here, and the results must be the same bits.
        let mut state = 0x1234_5678_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state
        };
        let m = FOLD_M;
        for &(heads, dh) in &[(1usize, 32usize), (4, 32), (2, 8), (3, 9)] {
            for _ in 0..50 {
                let d = heads * dh;
                let wk: std::vec::Vec<i8> = (0..d * m).map(|_| next() as i8).collect();
                let wv: std::vec::Vec<i8> = (0..d * m).map(|_| next() as i8).collect();
                let f = |n: &mut dyn FnMut() -> u32| (n() % 20001) as f32 / 997.0 - 10.0;
                let sk: std::vec::Vec<f32> = (0..d).map(|_| f(&mut next)).collect();
                let sv: std::vec::Vec<f32> = (0..d).map(|_| f(&mut next)).collect();
                let q: std::vec::Vec<f32> = (0..d).map(|_| f(&mut next)).collect();
                let fatt = FoldedAttention::new(heads, dh, m);
                let mut u = std::vec![f32::NAN; d];
                fatt.fold_query(&wk, &sk[..], &q, &mut u);
                let inv_sqrt_dh = 1.0 / sqrt(dh as f32);
                let mut want = std::vec![0.0f32; heads * m];
                for (h, uh) in want.chunks_exact_mut(m).enumerate() {
                    for r in h * dh..(h + 1) * dh {
                        let c = q[r] * sk[r] * inv_sqrt_dh;
                        for (a, &w) in uh.iter_mut().zip(&wk[r * m..(r + 1) * m]) {
                            *a += c * f32::from(w);
                        }
                    }
                }
                assert_eq!(
                    u[..heads * m]
                        .iter()
                        .map(|v| v.to_bits())
                        .collect::<std::vec::Vec<_>>(),
                    want.iter()
                        .map(|v| v.to_bits())
                        .collect::<std::vec::Vec<_>>()
                );
                let mut fatt = FoldedAttention::new(heads, dh, m);
                let mut y = std::vec![0.0f32; heads * m];
                let msg: std::vec::Vec<f32> = (0..m).map(|_| f(&mut next) / 10.0).collect();
                fatt.push(&u, &msg, &mut y);
                let mut got = std::vec![f32::NAN; d];
                fatt.finish(&wv, &sv[..], &y, &mut got);
                for (r, &g) in got.iter().enumerate() {
                    let h = r / dh;
                    let acc = wv[r * m..(r + 1) * m]
                        .iter()
                        .zip(&y[h * m..(h + 1) * m])
                        .map(|(&w, &v)| f32::from(w) * v)
                        .sum::<f32>();
                    let want = sv[r] * acc * (1.0 / fatt.sum[h]);
                    assert_eq!(g.to_bits(), want.to_bits(), "{heads} {dh} row {r}");
                }
            }
        }
    }

    #[test]
    fn quantize_dynamic_with_shared_maxima_is_the_same() {
        let x: std::vec::Vec<f32> = (0..96)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 7.0)
            .collect();
        let (a, b) = x.split_at(32);
        let (mut q0, mut q1) = ([0i8; 96], [0i8; 96]);
        let s0 = quantize_dynamic(&x, &mut q0);
        let s1 = quantize_dynamic_with_max(&x, abs_max_bits(a).max(abs_max_bits(b)), &mut q1);
        assert_eq!(s0.to_bits(), s1.to_bits());
        assert_eq!(q0, q1);
    }

    #[test]
    fn online_attention_matches_two_pass_softmax() {
        let q = [0.5f32, -1.0, 2.0, 0.25];
        let keys = [
            [1.0f32, 0.0, 0.5, -2.0],
            [0.0, 1.0, 3.0, 1.0],
            [-1.0, 2.0, 0.0, 0.5],
        ];
        let vals = [
            [1.0f32, 2.0, 3.0, 4.0],
            [-1.0, 0.0, 1.0, 2.0],
            [0.5, 0.5, -0.5, 9.0],
        ];
        let mut att = OnlineAttention::new(2, 2);
        for (k, v) in keys.iter().zip(&vals) {
            att.push(&q, k, v);
        }
        let mut out = [0.0f32; 4];
        att.finish(&mut out);
        for h in 0..2 {
            let s: std::vec::Vec<f64> = keys
                .iter()
                .map(|k| (q[2 * h] * k[2 * h] + q[2 * h + 1] * k[2 * h + 1]) as f64 / 2f64.sqrt())
                .collect();
            let mx = s.iter().cloned().fold(f64::MIN, f64::max);
            let e: std::vec::Vec<f64> = s.iter().map(|v| (v - mx).exp()).collect();
            let z: f64 = e.iter().sum();
            for d in 0..2 {
                let want: f64 = e
                    .iter()
                    .zip(&vals)
                    .map(|(a, v)| a / z * v[2 * h + d] as f64)
                    .sum();
                assert!(
                    (out[2 * h + d] as f64 - want).abs() < 5e-3,
                    "{h} {d} {out:?} {want}"
                );
            }
        }
        let empty = OnlineAttention::new(1, 4);
        let mut z = [1.0f32; 4];
        empty.finish(&mut z);
        assert_eq!(z, [0.0; 4]);
    }
}
