//! Shared test helpers: the small fixture spec, a deterministic swarm run.
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use runtime::agent::{Agent, Payload, Received};
use runtime::model::Model;
use runtime::spec::{MergeEntry, MsgBits, ObsLayout, QuantScheme, Spec, NO_OBS};
use runtime::testing::{random_avail, random_ego, random_obs};

/// Seed of the checked-in small fixture (`tests/data/small.cop`).
pub const SMALL_SEED: u64 = 0x5A11;
/// Seed of the checked-in `Int8V2` fixture (`tests/data/small_v2.cop`).
pub const SMALL_V2_SEED: u64 = 0x5A12;
/// Module name of the `Int8V2` fixture's generated source (`tests/data/small_model_v2.rs`).
pub const SMALL_V2_MODULE: &str = "cop_model_v2";

/// Seed of the checked-in `Int8V3` fixture (`tests/data/small_v3.cop`).
pub const SMALL_V3_SEED: u64 = 0x5A13;
/// Module name of the `Int8V3` fixture's generated source (`tests/data/small_model_v3.rs`).
pub const SMALL_V3_MODULE: &str = "cop_model_v3";

/// [`small_spec`] under [`QuantScheme::Int8V3`] (every integer-path point 16-bit, f32 Q head
/// layer 2): the fixture whose agents keep the whole LOP autoencoder in the i16 arena.
pub fn small_spec_v3() -> Spec {
    Spec {
        quant: QuantScheme::Int8V3,
        ..small_spec()
    }
}

/// [`small_spec`] under [`QuantScheme::Int8V2`] (16-bit `z_lop` and Q head input, f32 Q head
/// layer 2): the fixture that covers the generated `weight_f32` views and `SCRATCH_I16`.
pub fn small_spec_v2() -> Spec {
    Spec {
        quant: QuantScheme::Int8V2,
        ..small_spec()
    }
}

/// The small fixture's spec: 3 agents, 1 enemy, obs 13, ego 12, 4 actions, 4-byte 8-bit
/// messages, 2 attention heads.
pub fn small_spec() -> Spec {
    let mut merge = runtime::spec::MergeTable::new();
    for unit in 0..4u8 {
        for k in 0..3u16 {
            let own = if unit == 0 && k < 2 { k } else { NO_OBS };
            let other = if k < 3 { k } else { NO_OBS };
            merge
                .push(MergeEntry {
                    unit,
                    other_offset: other,
                    own_offset: own,
                    scale: if k == 2 { 0.5 } else { 1.0 },
                })
                .unwrap();
        }
    }
    Spec {
        map: heapless::String::try_from("small_fixture").unwrap(),
        n_agents: 3,
        n_enemies: 1,
        obs_dim: 13,
        ego_dim: 12,
        n_actions: 4,
        lop_hidden: 8,
        z_lop: 4,
        hidden: 8,
        heads: 2,
        head_dim: 3,
        q_hidden: 8,
        msg_bytes: 4,
        msg_bits: MsgBits::Eight,
        quant: QuantScheme::Int8V1,
        msg_clip: heapless::Vec::from_slice(&[1.0, 0.5, 2.0, 1.5]).unwrap(),
        obs_layout: ObsLayout {
            enemy_start: 2,
            enemy_block: 3,
            ally_start: 5,
            ally_block: 3,
            own_start: 11,
            own_block: 2,
        },
        merge,
    }
}

/// One agent step's outputs, with floats as bits.
#[derive(Debug, PartialEq, Eq)]
pub struct StepRecord {
    pub agent: usize,
    pub action: u8,
    pub payload: Vec<u8>,
    pub q_bits: Vec<u32>,
    pub cop_bits: Vec<u32>,
}

/// Runs all agents of `model` for `steps` steps on random inputs from `seed`, every payload
/// delivered to every teammate the next step, and records everything.
pub fn swarm(model: &Model<'_>, seed: u64, steps: usize) -> Vec<StepRecord> {
    swarm_sized::<
        { runtime::agent::MAX_F32_SCRATCH },
        { runtime::agent::MAX_I8_SCRATCH },
        { runtime::agent::MAX_I16_SCRATCH },
    >(model, seed, steps)
}

/// [`swarm`] with agents of arenas `F` (f32), `B` (i8) and `W` (i16), e.g. codegen's
/// `CopAgent`.
pub fn swarm_sized<const F: usize, const B: usize, const W: usize>(
    model: &Model<'_>,
    seed: u64,
    steps: usize,
) -> Vec<StepRecord> {
    let spec = model.spec().clone();
    let n = spec.n_agents as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut agents: Vec<Agent<'_, '_, F, B, W>> = (0..n)
        .map(|i| Agent::new_sized(model, i, &random_ego(&spec, &mut rng)).unwrap())
        .collect();
    let mut last: Vec<Option<Payload>> = vec![None; n];
    let mut out = Vec::new();
    for _ in 0..steps {
        let mut next = vec![None; n];
        for (i, agent) in agents.iter_mut().enumerate() {
            let obs = random_obs(&spec, &mut rng);
            let avail = random_avail(&spec, &mut rng);
            let inbox: Vec<Received> = (0..n)
                .filter(|&j| j != i && rng.random_bool(0.8))
                .filter_map(|j| {
                    last[j].clone().map(|payload| Received {
                        sender: j as u8,
                        age: 1,
                        payload,
                    })
                })
                .collect();
            let st = agent.step(&obs, &avail, &inbox).unwrap();
            out.push(StepRecord {
                agent: i,
                action: st.action,
                payload: st.payload.to_vec(),
                q_bits: agent.q_values().iter().map(|q| q.to_bits()).collect(),
                cop_bits: agent.cop().values().iter().map(|v| v.to_bits()).collect(),
            });
            next[i] = Some(st.payload);
        }
        last = next;
    }
    out
}
