//! The message codec: `M` f32 elements <-> exactly `B` payload bytes.
//!
//! Element `k` is clipped to `[-c_k, c_k]` and quantized uniformly to one of `L = 2^bits`
//! codes (`L - 1 = 255` or `15` steps), every code meaning a value:
//!
//! ```text
//! encode: t = (clamp(x, -c, c) + c) / (2 c) * (L - 1);  code = floor(t + 0.5)   (NaN -> x = 0)
//! decode: x = code * (2 c / (L - 1)) - c
//! ```
//!
//! Each operation is one IEEE f32 operation in exactly that order, so a PyTorch quantizer
//! written the same way (`torch.floor((x.clamp(-c, c) + c) / (2 * c) * (L - 1) + 0.5)`) gives the
//! same codes. 8-bit: element `k` is byte `k`. 4-bit: element `2i` is the low nibble of byte
//! `i`, element `2i + 1` the high nibble. For every clip a spec accepts (finite, `0 < c <=`
//! [`MAX_MSG_CLIP`](crate::spec::MAX_MSG_CLIP)) decoding any bytes gives finite values in
//! `[-c, c]` (for clips below `255 * f32::MIN_POSITIVE` the step is subnormal and rounding may
//! land a few subnormal ulps outside); above `f32::MAX / 2` the `2 c` would overflow to NaN.
//! These are plain functions on slices, callable from `std` code (the trainer) unchanged.

use crate::spec::MsgBits;

/// Why a message could not be encoded or decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CodecError {
    /// The payload is not exactly the model's `B` bytes.
    #[error("payload is {got} bytes, the model's messages are {want}")]
    PayloadLen {
        /// Bytes given.
        got: usize,
        /// Bytes expected.
        want: usize,
    },
    /// The element slice does not hold exactly `B * 8 / bits` elements (the clip table's length).
    #[error("{got} message elements given, the payload holds {want}")]
    ElemCount {
        /// Elements given.
        got: usize,
        /// Elements expected.
        want: usize,
    },
}

/// Payload bytes for `elems` elements at `bits` (`ceil` for odd 4-bit counts).
pub const fn payload_len(elems: usize, bits: MsgBits) -> usize {
    match bits {
        MsgBits::Eight => elems,
        MsgBits::Four => elems.div_ceil(2),
    }
}

/// Quantizes one value to its code (see the module docs). `clip` must be finite and `> 0`
/// (the model loader checks it); otherwise the code is the middle one.
#[inline]
pub fn quantize_elem(x: f32, clip: f32, bits: MsgBits) -> u8 {
    let steps = bits.max_code() as f32;
    if !(clip.is_finite() && clip > 0.0) {
        return (bits.max_code() / 2) as u8;
    }
    let x = if x.is_nan() {
        0.0
    } else {
        x.clamp(-clip, clip)
    };
    let t = (x + clip) / (2.0 * clip) * steps;
    let code = (t + 0.5) as u32; // t >= 0, so truncation is floor
    code.min(bits.max_code()) as u8
}

/// The value of a code (see the module docs). Codes above `2^bits - 1` saturate.
#[inline]
pub fn dequantize_elem(code: u8, clip: f32, bits: MsgBits) -> f32 {
    let code = (code as u32).min(bits.max_code());
    let step = 2.0 * clip / bits.max_code() as f32;
    code as f32 * step - clip
}

/// What the receiver will see for `x`: `dequantize(quantize(x))` (the trainer's forward pass).
#[inline]
pub fn fake_quantize(x: f32, clip: f32, bits: MsgBits) -> f32 {
    dequantize_elem(quantize_elem(x, clip, bits), clip, bits)
}

/// Encodes `values` (length M = `clip.len()`) into `out` (exactly `payload_len(M, bits)` bytes).
pub fn encode(
    values: &[f32],
    clip: &[f32],
    bits: MsgBits,
    out: &mut [u8],
) -> Result<(), CodecError> {
    let m = clip.len();
    if values.len() != m {
        return Err(CodecError::ElemCount {
            got: values.len(),
            want: m,
        });
    }
    let want = payload_len(m, bits);
    if out.len() != want {
        return Err(CodecError::PayloadLen {
            got: out.len(),
            want,
        });
    }
    match bits {
        MsgBits::Eight => {
            for ((o, &x), &c) in out.iter_mut().zip(values).zip(clip) {
                *o = quantize_elem(x, c, bits);
            }
        }
        MsgBits::Four => {
            out.iter_mut().for_each(|b| *b = 0);
            for (k, (&x, &c)) in values.iter().zip(clip).enumerate() {
                let code = quantize_elem(x, c, bits) & 0x0f;
                if let Some(b) = out.get_mut(k / 2) {
                    *b |= if k % 2 == 0 { code } else { code << 4 };
                }
            }
        }
    }
    Ok(())
}

/// Decodes `payload` (exactly `payload_len(M, bits)` bytes) into `out` (length M =
/// `clip.len()`). Every byte pattern decodes to finite values in `[-c_k, c_k]` for clips in
/// `(0, MAX_MSG_CLIP]` (what [`Spec::validate`](crate::spec::Spec::validate) accepts).
pub fn decode(
    payload: &[u8],
    clip: &[f32],
    bits: MsgBits,
    out: &mut [f32],
) -> Result<(), CodecError> {
    let m = clip.len();
    if out.len() != m {
        return Err(CodecError::ElemCount {
            got: out.len(),
            want: m,
        });
    }
    let want = payload_len(m, bits);
    if payload.len() != want {
        return Err(CodecError::PayloadLen {
            got: payload.len(),
            want,
        });
    }
    if bits == MsgBits::Eight {
        // One byte per element (`payload.len() == m`, checked above): zipped, no index
        // check per element. The same codes as the general loop below.
        for ((o, &c), &code) in out.iter_mut().zip(clip).zip(payload) {
            *o = dequantize_elem(code, c, bits);
        }
        return Ok(());
    }
    for (k, (o, &c)) in out.iter_mut().zip(clip).enumerate() {
        let code = match bits {
            MsgBits::Eight => payload.get(k).copied().unwrap_or(0),
            MsgBits::Four => {
                let b = payload.get(k / 2).copied().unwrap_or(0);
                if k % 2 == 0 {
                    b & 0x0f
                } else {
                    b >> 4
                }
            }
        };
        *o = dequantize_elem(code, c, bits);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    // Golden vectors: also pinned in docs/FORMAT.md; the trainer's quantizer must match them.
    const CLIP: [f32; 8] = [1.0, 1.0, 2.0, 2.0, 0.5, 0.5, 4.0, 4.0];
    const X: [f32; 8] = [0.0, -1.0, 2.5, -0.3, 0.25, -0.5, 1.0, f32::NAN];

    #[test]
    fn golden_8bit() {
        let mut p = [0u8; 8];
        encode(&X, &CLIP, MsgBits::Eight, &mut p).unwrap();
        // 0 -> 127.5 + 0.5 -> 128; -1 -> 0; 2.5 clips to 2 -> 255; -0.3/2 -> 0.425 * 255 = 108.375 -> 108;
        // 0.25/0.5 -> 0.75 * 255 = 191.25 -> 191; -0.5 -> 0; 1/4 -> 0.625 * 255 = 159.375 -> 159; NaN -> 128.
        assert_eq!(p, [128, 0, 255, 108, 191, 0, 159, 128]);
        let mut y = [0f32; 8];
        decode(&p, &CLIP, MsgBits::Eight, &mut y).unwrap();
        assert_eq!(y[1], -1.0);
        assert_eq!(y[2], 2.0);
        assert!((y[0] - 1.0 / 255.0).abs() < 1e-6);
    }

    #[test]
    fn golden_4bit_low_nibble_first() {
        let mut p = [0u8; 4];
        encode(&X, &CLIP, MsgBits::Four, &mut p).unwrap();
        // codes: 0 -> 8; -1 -> 0; 2.5 -> 15; -0.3 -> 0.425*15 = 6.375 -> 6; 0.25 -> 11.25 -> 11;
        // -0.5 -> 0; 1.0/4 -> 9.375 -> 9; NaN -> 8.
        assert_eq!(p, [0x08, 0x6f, 0x0b, 0x89]);
        let mut y = [0f32; 8];
        decode(&p, &CLIP, MsgBits::Four, &mut y).unwrap();
        assert_eq!(y[2], 2.0);
        assert_eq!(y[1], -1.0);
    }

    #[test]
    fn wrong_lengths_are_errors() {
        let mut y = [0f32; 8];
        assert_eq!(
            decode(&[0u8; 7], &CLIP, MsgBits::Eight, &mut y),
            Err(CodecError::PayloadLen { got: 7, want: 8 })
        );
        assert_eq!(
            encode(&X[..7], &CLIP, MsgBits::Eight, &mut [0u8; 8]),
            Err(CodecError::ElemCount { got: 7, want: 8 })
        );
    }

    #[test]
    fn every_byte_decodes_finite_and_in_range() {
        for bits in [MsgBits::Eight, MsgBits::Four] {
            for b in 0..=255u8 {
                let clip = [0.7f32, 3.0];
                let mut y = [0f32; 2];
                let p = [b, b];
                let n = payload_len(2, bits);
                decode(&p[..n], &clip, bits, &mut y).unwrap();
                for (v, c) in y.iter().zip(clip) {
                    assert!(v.is_finite() && v.abs() <= c * (1.0 + 1e-6));
                }
            }
        }
    }

    #[test]
    fn roundtrip_error_is_half_a_step() {
        for bits in [MsgBits::Eight, MsgBits::Four] {
            let step = 2.0 / bits.max_code() as f32;
            let mut x = -1.0f32;
            while x <= 1.0 {
                let y = fake_quantize(x, 1.0, bits);
                assert!((y - x).abs() <= step / 2.0 + 1e-6, "{x} {y}");
                x += 0.001;
            }
        }
    }
}
