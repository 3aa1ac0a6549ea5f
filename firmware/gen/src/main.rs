//! `fw-gen`: writes the data files the firmware images embed and check (see
//! `fw_common::data` for the byte layouts):
//!
//! - `dot.bin`: random int8 vector pairs (every length 0..=40, then random lengths up to 130,
//!   full range including -128, some all-extreme cases) with `dot_i8_portable` results;
//! - `bench.bin`: 64x64 int8 weights and a 64-element input for the kernel benchmark;
//! - `model.cop`: a random quantized model of the 1o_10b_vs_1r size (8-byte 8-bit messages)
//!   in the scheme `cop-train export` writes by default (`QuantScheme::Int8V3`: the i16
//!   kernels of the whole integer path and the f32 last Q layer run on every target),
//!   from `runtime::testing::build_random_model`;
//! - `episode.bin`: a swarm of all 11 agents run on the host runtime for [`STEPS`] steps on
//!   random observations and action masks, each payload delivered to each teammate at the next
//!   step with probability [`DELIVERY`]; the inputs and outputs of [`RECORDED`] of the agents
//!   are recorded as the golden values the images must reproduce bit for bit.
//!
//! Usage: `fw-gen OUT_DIR [SEED [MODEL.cop]]`. With `MODEL.cop` (e.g. the shipped
//! `models/1o_10b_vs_1r.cop`; `scripts/firmware.sh` passes `$FW_MODEL`) that file is the
//! images' model instead of the random one, and the episode is recorded with it (observations,
//! masks and deliveries still random). Every random draw comes from `ChaCha8Rng` seeded with
//! `SEED` (default [`DEFAULT_SEED`]).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use fw_common::data::EpisodeHeader;
use fw_common::data::DOT_MAGIC;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use runtime::agent::{Agent, Inbox, Payload, Received};
use runtime::arch::dot_i8_portable;
use runtime::model::Model;
use runtime::spec::{spec_1o_10b, MsgBits, QuantScheme, Spec};
use runtime::testing::{build_random_model, random_avail, random_ego, random_obs};

/// Seed used when none is given on the command line.
const DEFAULT_SEED: u64 = 0xC0_FFEE;

/// Steps of the recorded episode.
const STEPS: u16 = 16;

/// Agents whose inputs and outputs are recorded (the first `RECORDED` of the swarm).
const RECORDED: u16 = 3;

/// Probability that a payload reaches a given teammate at the next step.
const DELIVERY: f64 = 0.8;

/// Number of random-length dot cases after the exhaustive short lengths.
const RANDOM_DOT_CASES: usize = 160;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let Some(out) = args.next() else {
        bail!("usage: fw-gen OUT_DIR [SEED]");
    };
    let seed = match args.next() {
        Some(s) => s.parse().context("SEED must be an integer")?,
        None => DEFAULT_SEED,
    };
    let model_file = match args.next() {
        Some(p) => Some(std::fs::read(&p).with_context(|| format!("reading model {p}"))?),
        None => None,
    };
    if args.next().is_some() {
        bail!("usage: fw-gen OUT_DIR [SEED [MODEL.cop]]");
    }
    let out = PathBuf::from(out);
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    write(&out.join("dot.bin"), &dot_file(&mut rng))?;
    write(
        &out.join("bench.bin"),
        &random_i8_bytes(&mut rng, 64 * 64 + 64),
    )?;
    let (model, episode) = agent_files(seed, model_file)?;
    write(&out.join("model.cop"), &model)?;
    write(&out.join("episode.bin"), &episode)?;
    println!("fw-gen: wrote {} (seed {seed})", out.display());
    Ok(())
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn random_i8_bytes(rng: &mut ChaCha8Rng, n: usize) -> Vec<u8> {
    (0..n).map(|_| rng.random::<u8>()).collect()
}

/// The `dot.bin` file: lengths 0..=40 in order, then [`RANDOM_DOT_CASES`] random lengths in
/// 0..=130; every 16th random case uses only the extreme values -128 and 127.
fn dot_file(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let lengths: Vec<usize> = (0..=40)
        .chain((0..RANDOM_DOT_CASES).map(|_| rng.random_range(0..=130)))
        .collect();
    let mut f = Vec::new();
    f.extend_from_slice(&DOT_MAGIC);
    f.extend_from_slice(&(lengths.len() as u32).to_le_bytes());
    for (k, &len) in lengths.iter().enumerate() {
        let extreme = k % 16 == 15;
        let draw = |rng: &mut ChaCha8Rng| -> Vec<i8> {
            (0..len)
                .map(|_| {
                    if extreme {
                        if rng.random::<bool>() {
                            -128
                        } else {
                            127
                        }
                    } else {
                        rng.random::<i8>()
                    }
                })
                .collect()
        };
        let a = draw(rng);
        let b = draw(rng);
        f.extend_from_slice(&(len as u16).to_le_bytes());
        f.extend(a.iter().map(|&v| v as u8));
        f.extend(b.iter().map(|&v| v as u8));
        f.extend_from_slice(&dot_i8_portable(&a, &b).to_le_bytes());
    }
    f
}

/// The model file (`model_file`, or a random one) and the recorded episode (see the module
/// docs).
fn agent_files(seed: u64, model_file: Option<Vec<u8>>) -> Result<(Vec<u8>, Vec<u8>)> {
    let bytes = match model_file {
        Some(b) => b,
        None => {
            let spec = Spec {
                quant: QuantScheme::Int8V3,
                ..spec_1o_10b(8, MsgBits::Eight, 1.0)
            };
            build_random_model(&spec, seed).0
        }
    };
    if bytes.is_empty() {
        bail!("no model bytes (an empty model file, or build_random_model failed)");
    }
    let model = Model::new_checked(&bytes).map_err(|e| anyhow::anyhow!("model: {e}"))?;
    let spec = model.spec().clone();
    let n = spec.n_agents as usize;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xE915_0DE5);
    let s0: Vec<Vec<f32>> = (0..n).map(|_| random_ego(&spec, &mut rng)).collect();
    let mut agents = (0..n)
        .map(|i| Agent::new(&model, i, &s0[i]))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("agent: {e}"))?;
    // Per recorded agent: the bytes of its steps.
    let mut steps: Vec<Vec<u8>> = vec![Vec::new(); RECORDED as usize];
    let mut sent: Vec<Option<Payload>> = vec![None; n];
    for _ in 0..STEPS {
        let mut next: Vec<Option<Payload>> = vec![None; n];
        for (i, agent) in agents.iter_mut().enumerate() {
            let obs = random_obs(&spec, &mut rng);
            let avail = random_avail(&spec, &mut rng);
            let mut inbox = Inbox::new();
            for (j, p) in sent.iter().enumerate() {
                if let Some(p) = p.as_ref().filter(|_| j != i && rng.random_bool(DELIVERY)) {
                    inbox
                        .push(Received {
                            sender: j as u8,
                            age: 1,
                            payload: p.clone(),
                        })
                        .map_err(|_| anyhow::anyhow!("inbox full"))?;
                }
            }
            let out = agent
                .step(&obs, &avail, &inbox)
                .map_err(|e| anyhow::anyhow!("step: {e}"))?;
            // Every recorded message is one the agent accepts (teammate, once, msg_bytes), so
            // the images' MACs over accepted messages equal those over the recorded inboxes.
            if out.inbox.accepted as usize != inbox.len() {
                bail!("agent {i} accepted {:?} of {}", out.inbox, inbox.len());
            }
            if let Some(rec) = steps.get_mut(i) {
                rec.extend(obs.iter().flat_map(|v| v.to_le_bytes()));
                rec.extend(avail.iter().map(|&v| u8::from(v)));
                rec.push(inbox.len() as u8);
                for m in &inbox {
                    rec.extend([m.sender, m.age]);
                    rec.extend_from_slice(&m.payload);
                }
                rec.push(out.action);
                rec.extend_from_slice(&out.payload);
            }
            next[i] = Some(out.payload);
        }
        sent = next;
    }
    let mut f = Vec::new();
    EpisodeHeader {
        records: RECORDED,
        steps: STEPS,
        obs_dim: spec.obs_dim as u16,
        n_actions: spec.n_actions as u16,
        ego_dim: spec.ego_dim as u16,
        msg_bytes: spec.msg_bytes as u16,
    }
    .write(&mut f);
    for (i, rec) in steps.iter().enumerate() {
        f.push(i as u8);
        f.extend(s0[i].iter().flat_map(|v| v.to_le_bytes()));
        f.extend_from_slice(rec);
    }
    Ok((bytes, f))
}
