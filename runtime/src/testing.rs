//! Test-only helpers (feature `test-util`, needs `std`): random weights, inputs and models for
//! parity and property tests in this and other crates (firmware, swarm, codegen), calibration
//! on random inputs, and the fuzz targets' bodies ([`fuzz`], run deterministically by
//! `tests/fuzz_paths.rs`). The float reference and the export that production uses live in
//! [`crate::host`].
//!
//! `build_random_model(spec, seed)` gives the model file bytes and the float weights they were
//! quantized from.

use std::vec;
use std::vec::Vec;

pub mod fuzz;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::host::{export_model, Calibration, FloatAgent, FloatLayer, FloatWeights};
use crate::spec::{LayerPath, Spec};

impl FloatWeights {
    /// Random weights for `spec`, PyTorch-default-like `U(-1/sqrt(in), 1/sqrt(in))`.
    pub fn random(spec: &Spec, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let layers = spec
            .layers()
            .iter()
            .map(|&(layer, rows, cols)| {
                let k = 1.0 / (cols as f32).sqrt();
                let w = (0..rows * cols).map(|_| rng.random_range(-k..k)).collect();
                let b = if matches!(layer.path(), LayerPath::HybridNoBias) {
                    vec![0.0; rows]
                } else {
                    (0..rows).map(|_| rng.random_range(-k..k)).collect()
                };
                FloatLayer { rows, cols, w, b }
            })
            .collect();
        FloatWeights { layers }
    }
}

/// A random observation in the spec's layout: each other unit visible with probability 0.6
/// (its block filled with values in [-1, 1]), the rest zero; the own block always filled.
pub fn random_obs(spec: &Spec, rng: &mut impl Rng) -> Vec<f32> {
    let mut o: Vec<f32> = (0..spec.obs_dim)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let lay = &spec.obs_layout;
    let blank = |start: u16, w: u16, o: &mut Vec<f32>| {
        for v in &mut o[start as usize..(start + w) as usize] {
            *v = 0.0;
        }
    };
    for e in 0..spec.n_enemies as u16 {
        if rng.random_bool(0.4) {
            blank(
                lay.enemy_start + e * lay.enemy_block,
                lay.enemy_block,
                &mut o,
            );
        }
    }
    for a in 0..spec.n_agents as u16 - 1 {
        if rng.random_bool(0.4) {
            blank(lay.ally_start + a * lay.ally_block, lay.ally_block, &mut o);
        }
    }
    o
}

/// A random egocentric state in [-1, 1].
pub fn random_ego(spec: &Spec, rng: &mut impl Rng) -> Vec<f32> {
    (0..spec.ego_dim)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect()
}

/// A random available-action mask with at least one action available.
pub fn random_avail(spec: &Spec, rng: &mut impl Rng) -> Vec<bool> {
    let mut a: Vec<bool> = (0..spec.n_actions).map(|_| rng.random_bool(0.7)).collect();
    let i = rng.random_range(0..a.len());
    a[i] = true;
    a
}

/// Calibrates the integer-path points by running the float reference for `episodes` short
/// episodes of random inputs (every agent index, full random inboxes).
pub fn calibrate(spec: &Spec, w: &FloatWeights, seed: u64, episodes: usize) -> Calibration {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cal = Calibration::default();
    for ep in 0..episodes {
        let idx = ep % spec.n_agents as usize;
        let mut agent = FloatAgent::new(spec, w, idx, &random_ego(spec, &mut rng));
        for _ in 0..8 {
            let inbox = random_inbox(spec, idx, &mut rng);
            let st = agent.step(
                &random_obs(spec, &mut rng),
                &random_avail(spec, &mut rng),
                &inbox,
            );
            cal.observe(&st.acts);
        }
    }
    cal
}

/// A random inbox for agent `me`: each teammate present with probability 0.7, random payload.
pub fn random_inbox(spec: &Spec, me: usize, rng: &mut impl Rng) -> Vec<(usize, Vec<u8>)> {
    let mut inbox = Vec::new();
    for j in 0..spec.n_agents as usize {
        if j != me && rng.random_bool(0.7) {
            inbox.push((j, (0..spec.msg_bytes).map(|_| rng.random()).collect()));
        }
    }
    inbox
}

/// A random model for `spec`: random float weights, calibrated on random inputs, exported.
/// Returns the model file bytes and the float weights.
pub fn build_random_model(spec: &Spec, seed: u64) -> (Vec<u8>, FloatWeights) {
    let w = FloatWeights::random(spec, seed);
    let cal = calibrate(spec, &w, seed ^ 0x5eed, 24);
    let bytes = export_model(spec, &w, &cal).unwrap_or_default();
    (bytes, w)
}
