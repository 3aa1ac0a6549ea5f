//! Target-specific inner loops. Every function here has a portable definition; DSP-capable
//! targets may provide faster versions with identical results.

/// Dot product of two int8 vectors with int32 accumulation. Extra elements of the longer
/// slice are ignored.
#[inline]
pub fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
    a.iter()
        .zip(b)
        .fold(0i32, |acc, (&x, &y)| acc.wrapping_add(x as i32 * y as i32))
}
