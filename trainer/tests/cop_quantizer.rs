//! The trainer's message quantizer (forward of the straight-through estimator) gives the very
//! bytes and values the runtime's codec gives, on golden vectors and on random floats; its
//! gradient is the identity inside the clip and the PACT gradient on the clip.
// tch networks and learner: the cargo feature `torch` (docs/TRAINER.md).
#![cfg(feature = "torch")]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use runtime::codec;
use runtime::spec::MsgBits;
use tch::{Kind, Tensor};
use trainer::methods::cop::{dequantize_codes, fake_quantize_ste, message_codes, pack_codes};

fn codes_of(x: &[f32], clip: &[f32], bits: MsgBits) -> Vec<u8> {
    let c = message_codes(&Tensor::from_slice(x), &Tensor::from_slice(clip), bits);
    Vec::<f32>::try_from(c)
        .unwrap()
        .into_iter()
        .map(|v| v as u8)
        .collect()
}

fn fq_of(x: &[f32], clip: &[f32], bits: MsgBits) -> Vec<f32> {
    Vec::<f32>::try_from(fake_quantize_ste(
        &Tensor::from_slice(x),
        &Tensor::from_slice(clip),
        bits,
    ))
    .unwrap()
}

// The runtime codec's golden vectors (runtime/src/codec.rs, docs/FORMAT.md).
const CLIP: [f32; 8] = [1.0, 1.0, 2.0, 2.0, 0.5, 0.5, 4.0, 4.0];
const X: [f32; 8] = [0.0, -1.0, 2.5, -0.3, 0.25, -0.5, 1.0, f32::NAN];

#[test]
fn golden_vectors_8bit_and_4bit() {
    assert_eq!(
        pack_codes(&codes_of(&X, &CLIP, MsgBits::Eight), MsgBits::Eight),
        vec![128, 0, 255, 108, 191, 0, 159, 128]
    );
    assert_eq!(
        pack_codes(&codes_of(&X, &CLIP, MsgBits::Four), MsgBits::Four),
        vec![0x08, 0x6f, 0x0b, 0x89]
    );
}

#[test]
fn random_floats_give_the_runtime_bytes_and_values() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for bits in [MsgBits::Eight, MsgBits::Four] {
        for round in 0..200 {
            let m = 2 * rng.random_range(1..=16usize);
            let clip: Vec<f32> = (0..m).map(|_| rng.random_range(0.05f32..4.0)).collect();
            let x: Vec<f32> = (0..m)
                .map(|k| {
                    // Mix of in-range, out-of-range and exact code-boundary values.
                    let c = clip[k];
                    match rng.random_range(0..4) {
                        0 => rng.random_range(-1.5 * c..1.5 * c),
                        1 => rng.random_range(-c..c),
                        2 => {
                            let step = 2.0 * c / bits.max_code() as f32;
                            (rng.random_range(0..bits.max_code()) as f32 + 0.5) * step - c
                        }
                        _ => rng.random_range(-1e-3f32..1e-3),
                    }
                })
                .collect();
            let mut want = vec![0u8; codec::payload_len(m, bits)];
            codec::encode(&x, &clip, bits, &mut want).unwrap();
            let got = pack_codes(&codes_of(&x, &clip, bits), bits);
            assert_eq!(got, want, "bits {bits:?} round {round}");
            let mut dec = vec![0f32; m];
            codec::decode(&want, &clip, bits, &mut dec).unwrap();
            let fq = fq_of(&x, &clip, bits);
            for k in 0..m {
                assert_eq!(
                    fq[k].to_bits(),
                    dec[k].to_bits(),
                    "element {k}: {} vs {}",
                    fq[k],
                    dec[k]
                );
                assert_eq!(
                    fq[k].to_bits(),
                    codec::fake_quantize(x[k], clip[k], bits).to_bits()
                );
            }
        }
    }
}

#[test]
fn dequantize_matches_the_runtime_for_every_code() {
    let clip = [0.37f32, 1.0, 2.9];
    for bits in [MsgBits::Eight, MsgBits::Four] {
        for code in 0..=bits.max_code() {
            let c = Tensor::from_slice(&[code as f32; 3]);
            let v = Vec::<f32>::try_from(dequantize_codes(&c, &Tensor::from_slice(&clip), bits))
                .unwrap();
            for k in 0..3 {
                assert_eq!(
                    v[k].to_bits(),
                    codec::dequantize_elem(code as u8, clip[k], bits).to_bits()
                );
            }
        }
    }
}

#[test]
fn straight_through_gradient_is_identity_inside_and_pact_on_the_clip() {
    let x = Tensor::from_slice(&[0.3f32, -0.2, 1.7, -2.5]).set_requires_grad(true);
    let c = Tensor::from_slice(&[1.0f32, 1.0, 1.0, 2.0]).set_requires_grad(true);
    let y = fake_quantize_ste(&x, &c, MsgBits::Eight);
    let w = Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]);
    (&y * &w).sum(Kind::Float).backward();
    let gx = Vec::<f32>::try_from(x.grad()).unwrap();
    let gc = Vec::<f32>::try_from(c.grad()).unwrap();
    assert_eq!(gx, vec![1.0, 2.0, 0.0, 0.0]);
    // x = 1.7 > c = 1: +w; x = -2.5 < -c = -2: -w; inside: 0.
    assert_eq!(gc, vec![0.0, 0.0, 3.0, -4.0]);
}
