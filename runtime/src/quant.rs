//! Integer requantization with CMSIS-NN `arm_nn_requantize` semantics (bit-exact), plus the
//! small float helpers of the quantized paths.

/// `round((a * b) / 2^31)` with the rounding offset `2^30` added before an arithmetic shift,
/// as CMSIS-NN's `arm_nn_doubling_high_mult_no_sat` (one SMLAL on Cortex-M).
#[inline]
pub fn doubling_high_mul(a: i32, b: i32) -> i32 {
    let wide = (1i64 << 30) + a as i64 * b as i64;
    (wide >> 31) as i32
}

/// Division by `2^exponent` rounding the midpoint away from zero, as CMSIS-NN's
/// `arm_nn_divide_by_power_of_two`. `exponent` is taken modulo 32 range-safely (0..=31).
#[inline]
pub fn rounding_divide_pow2(dividend: i32, exponent: u32) -> i32 {
    let exponent = exponent.min(31);
    let mask = ((1i64 << exponent) - 1) as i32;
    let remainder = dividend & mask;
    let mut result = dividend >> exponent;
    let mut threshold = mask >> 1;
    if result < 0 {
        threshold += 1;
    }
    if remainder > threshold {
        result += 1;
    }
    result
}

/// `arm_nn_requantize(val, multiplier, shift)`: left shift by `max(shift, 0)` (wrapping, like
/// the C code on two's-complement hardware), doubling high multiply by the Q31 `multiplier`,
/// rounding right shift by `max(-shift, 0)`.
#[inline]
pub fn requantize(val: i32, multiplier: i32, shift: i32) -> i32 {
    let left = shift.clamp(0, 31) as u32;
    let right = (-(shift.clamp(-31, 0))) as u32;
    rounding_divide_pow2(doubling_high_mul(val.wrapping_shl(left), multiplier), right)
}

/// Splits a positive real multiplier into a Q31 mantissa in `[2^30, 2^31)` and a shift, so
/// that `requantize(x, m, s) ~= x * real` (TFLite's `QuantizeMultiplier`). Non-positive or
/// non-finite input gives `(0, 0)`; shifts are clamped to `-31..=30`.
pub fn quantize_multiplier(real: f64) -> (i32, i32) {
    if !(real.is_finite() && real > 0.0) {
        return (0, 0);
    }
    // real = frac * 2^exp with frac in [0.5, 1).
    let mut exp = 0i32;
    let mut frac = real;
    while frac >= 1.0 {
        frac /= 2.0;
        exp += 1;
    }
    while frac < 0.5 {
        frac *= 2.0;
        exp -= 1;
    }
    let mut q = round_f64(frac * (1u64 << 31) as f64) as i64;
    if q == 1i64 << 31 {
        q /= 2;
        exp += 1;
    }
    if exp < -31 {
        return (0, 0);
    }
    if exp > 30 {
        return (i32::MAX, 30);
    }
    (q as i32, exp)
}

fn round_f64(x: f64) -> f64 {
    // Half away from zero, without std.
    if x >= 0.0 {
        ((x + 0.5) as i64) as f64
    } else {
        ((x - 0.5) as i64) as f64
    }
}

/// Round half away from zero to i32 (saturating; NaN gives 0).
#[inline]
pub fn round_i32(x: f32) -> i32 {
    if x >= 0.0 {
        (x + 0.5) as i32
    } else {
        (x - 0.5) as i32
    }
}

/// Quantizes `x` with `scale` and `zero_point` to int8: `clamp(round(x / scale) + zp)`.
#[inline]
pub fn quantize_i8(x: f32, scale: f32, zero_point: i32) -> i8 {
    (round_i32(x / scale).saturating_add(zero_point)).clamp(-128, 127) as i8
}

/// Dequantizes an int8 value: `(q - zp) * scale`.
#[inline]
pub fn dequantize_i8(q: i8, scale: f32, zero_point: i32) -> f32 {
    (q as i32 - zero_point) as f32 * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubling_high_mul_rounds_like_cmsis() {
        // 2^30 * 2^30 / 2^31 = 2^29 exactly.
        assert_eq!(doubling_high_mul(1 << 30, 1 << 30), 1 << 29);
        // (3 * 2^30 + 2^30) >> 31 = 2: rounding offset pushes 1.5 up.
        assert_eq!(doubling_high_mul(3, 1 << 30), 2);
        // -1.5 -> (-3 * 2^30 + 2^30) >> 31 = -1 (no_sat variant rounds half up).
        assert_eq!(doubling_high_mul(-3, 1 << 30), -1);
        assert_eq!(doubling_high_mul(i32::MIN, i32::MIN), i32::MIN); // wraps, as no_sat does
    }

    #[test]
    fn rounding_divide_midpoints_away_from_zero() {
        assert_eq!(rounding_divide_pow2(5, 1), 3);
        assert_eq!(rounding_divide_pow2(-5, 1), -3);
        assert_eq!(rounding_divide_pow2(4, 1), 2);
        assert_eq!(rounding_divide_pow2(-4, 1), -2);
        assert_eq!(rounding_divide_pow2(6, 2), 2); // 1.5 -> 2
        assert_eq!(rounding_divide_pow2(-6, 2), -2);
        assert_eq!(rounding_divide_pow2(-7, 2), -2); // -1.75 -> -2
        assert_eq!(rounding_divide_pow2(7, 0), 7);
        assert_eq!(rounding_divide_pow2(i32::MIN, 31), -1);
    }

    #[test]
    fn requantize_golden() {
        // Values computed by hand from the CMSIS-NN definitions.
        let (m, s) = quantize_multiplier(0.5);
        assert_eq!((m, s), (1 << 30, 0));
        assert_eq!(requantize(100, m, s), 50);
        assert_eq!(requantize(-101, m, s), -50); // -50.5: (-101*2^30 + 2^30) >> 31 = -50
        let (m, s) = quantize_multiplier(0.25);
        assert_eq!((m, s), (1 << 30, -1));
        assert_eq!(requantize(6, m, s), 2); // 6*0.5 = 3 (exact), 3 / 2 = 1.5 -> 2
        assert_eq!(requantize(-6, m, s), -2);
        let (m, s) = quantize_multiplier(3.0);
        assert_eq!((m, s), (3 << 29, 2));
        assert_eq!(requantize(7, m, s), 21);
    }

    #[test]
    fn requantize_tracks_the_real_multiplier() {
        for &real in &[1e-4f64, 3.7e-3, 0.0123, 0.49, 0.9999, 1.7] {
            let (m, s) = quantize_multiplier(real);
            for x in [-100_000i32, -777, -1, 0, 1, 555, 99_999] {
                let want = x as f64 * real;
                let got = requantize(x, m, s) as f64;
                // Two roundings (high multiply, then shift) can each lose half a unit.
                assert!((got - want).abs() <= 1.0 + 1e-6 * want.abs(), "{real} {x}");
            }
        }
    }
}
