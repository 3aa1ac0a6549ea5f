//! The fuzz targets' paths (`fuzz/fuzz_targets/model_repaired.rs`, `message_codec.rs`) run
//! deterministically over seeded random bytes, since fuzzing does not run in CI: header and CRC
//! repair, then `Model::new_checked`, then `Agent::new` and steps with NaN/Inf observations and
//! 0..=32-byte messages from any sender; and the message codec with any clip. Each asserts only
//! that nothing panics (the shared bodies in `runtime::testing::fuzz` assert the contracts).

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use runtime::model::{Model, ModelError, HEADER_LEN};
use runtime::spec::{spec_1o_10b, MsgBits, QuantScheme, Spec};
use runtime::testing::build_random_model;
use runtime::testing::fuzz::{check_codec, repair_and_run, repair_model, STEPS};

/// Random models of every quantization scheme (`Int8V1`; `Int8V2` with its 16-bit points and
/// f32 last Q layer; `Int8V3` with the whole LOP autoencoder 16-bit too).
fn models() -> Vec<Vec<u8>> {
    [
        (8, MsgBits::Eight, 1.0, QuantScheme::Int8V1),
        (4, MsgBits::Four, 2.5, QuantScheme::Int8V1),
        (8, MsgBits::Eight, 1.0, QuantScheme::Int8V2),
        (8, MsgBits::Eight, 1.0, QuantScheme::Int8V3),
    ]
    .into_iter()
    .enumerate()
    .map(|(i, (bytes, bits, clip, quant))| {
        let spec = Spec {
            quant,
            ..spec_1o_10b(bytes, bits, clip)
        };
        let (m, _) = build_random_model(&spec, 11 + i as u64);
        Model::new_checked(&m).expect("the random model validates");
        m
    })
    .collect()
}

fn random_bytes(rng: &mut ChaCha8Rng, n: usize) -> Vec<u8> {
    let mut v = vec![0u8; n];
    rng.fill_bytes(&mut v);
    v
}

#[test]
fn repair_keeps_valid_models_and_runs_them() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for model in models() {
        let mut accepted = 0;
        for len in [0usize, 1, 7, 64, 400] {
            let driver = random_bytes(&mut rng, len);
            let mut data = model.clone();
            data.extend_from_slice(&driver);
            let (bytes, rest) = repair_model(&data);
            assert_eq!(bytes, model, "a valid model comes out unchanged");
            assert_eq!(rest, &driver[..]);
            let stats = repair_and_run(&data).expect("valid model");
            assert_eq!(stats.steps + stats.no_action, STEPS);
            accepted += stats.accepted;
        }
        assert!(accepted > 0, "some driven messages were accepted");
    }
}

#[test]
fn random_bytes_through_repair_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut crc_errors = 0;
    for i in 0..3000 {
        let n = if i % 3 == 0 {
            rng.random_range(0..64)
        } else {
            rng.random_range(0..3000)
        };
        let data = random_bytes(&mut rng, n);
        // Raw bytes straight into the parser (the old `model_parser` target) ...
        let _ = Model::new_checked(&data);
        // ... and repaired: never a header or CRC error, so the later phases are reached.
        match repair_and_run(&data) {
            Err(ModelError::Crc { .. })
            | Err(ModelError::HeaderMagic)
            | Err(ModelError::HeaderVersion(_))
            | Err(ModelError::HeaderLength { .. }) => crc_errors += 1,
            _ => {}
        }
    }
    assert_eq!(crc_errors, 0, "repair leaves no header/CRC errors");
}

#[test]
fn mutated_models_through_repair_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let models = models();
    let (mut ran, mut rejected, mut steps) = (0, 0, 0);
    for i in 0..400 {
        let mut data = models[i % models.len()].clone();
        let n = data.len();
        match i % 4 {
            // A few bytes anywhere (header fields are repaired, the spec may break).
            0 => {
                for _ in 0..rng.random_range(1..8) {
                    let at = rng.random_range(0..n);
                    data[at] = rng.random();
                }
            }
            // A run of bytes past the spec: weights, scales, biases, shifts.
            1 => {
                let at = rng.random_range(HEADER_LEN + 200..n - 8);
                let len = rng.random_range(1..64).min(n - 4 - at);
                rng.fill_bytes(&mut data[at..at + len]);
            }
            // Special f32 patterns (NaN, inf, huge) at 4-aligned offsets.
            2 => {
                let special = [f32::NAN, f32::INFINITY, f32::MAX, 1e30, -1.0, 0.0];
                for _ in 0..rng.random_range(1..4) {
                    let at = rng.random_range(HEADER_LEN / 4..n / 4 - 1) * 4;
                    let v = special[rng.random_range(0..special.len())];
                    data[at..at + 4].copy_from_slice(&v.to_le_bytes());
                }
            }
            // Truncated.
            _ => data.truncate(rng.random_range(0..n)),
        }
        let driver_len = rng.random_range(0..600);
        data.extend(random_bytes(&mut rng, driver_len));
        match repair_and_run(&data) {
            Ok(s) => {
                ran += 1;
                steps += s.steps;
            }
            Err(_) => rejected += 1,
        }
    }
    // Both outcomes occur, so the agent path really ran on altered models.
    eprintln!("ran {ran}, rejected {rejected}, steps {steps}");
    assert!(ran > 50 && rejected > 50, "ran {ran}, rejected {rejected}");
    assert!(steps > 0);
}

#[test]
fn codec_with_any_clip_never_panics() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut decoded = 0;
    for i in 0..20_000 {
        let n = rng.random_range(0..48);
        let mut data = random_bytes(&mut rng, n);
        // Every other input: bias the element count towards payloads that match, so decoding
        // succeeds often; the others use any count (up to 64 elements, 64 payload bytes).
        if let Some(sel) = data.first_mut().filter(|_| i % 2 == 0) {
            *sel %= 16;
        }
        decoded += check_codec(&data) as usize;
    }
    // The clip 1.9e38 (rejected by specs) and the largest accepted one.
    for clip in [1.9e38f32, runtime::spec::MAX_MSG_CLIP, f32::NAN, -1.0] {
        let mut data = vec![2u8]; // 8-bit, 1 element
        data.push(64); // driver: raw f32 bits follow
        data.extend_from_slice(&clip.to_le_bytes());
        for code in 0..=255u8 {
            let mut d = data.clone();
            d.push(code);
            assert!(check_codec(&d));
        }
    }
    assert!(decoded > 100, "{decoded}");
    // Found by the fuzzer: 60 elements at 8 bits (sel 0x78) is a 60-byte payload, more than a
    // model's 32, which the checker's own buffers must hold.
    check_codec(&[0x78]);
    let mut big = vec![0x80u8]; // 64 elements, 8 bits
    big.extend(std::iter::repeat_n(0u8, 64)); // 64 special clips (NaN)
    big.extend(0..64u8);
    assert!(check_codec(&big));
}
