//! Arbitrary payloads into the message decoder: finite values or a length error, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use runtime::spec::MsgBits;

fuzz_target!(|data: &[u8]| {
    let Some((&sel, payload)) = data.split_first() else { return };
    let bits = if sel & 1 == 0 { MsgBits::Eight } else { MsgBits::Four };
    let elems = (sel as usize >> 1) % 65;
    let clip = [1.5f32; 64];
    let mut out = [0f32; 64];
    if runtime::codec::decode(payload, &clip[..elems], bits, &mut out[..elems]).is_ok() {
        assert!(out[..elems].iter().all(|v| v.is_finite() && v.abs() <= 1.5));
    }
});
