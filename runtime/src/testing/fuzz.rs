//! The bodies of the fuzz targets (`fuzz/fuzz_targets/`), shared with the deterministic tests
//! (`runtime/tests/fuzz_paths.rs`) so CI runs the same paths without a fuzzer.
//!
//! - [`repair_model`]: rewrites the fixed header fields (magic, version, offsets, tensor count
//!   as the spec's scheme fixes it, `file_len`) and the CRC-32 trailer so arbitrary bytes get past the header and integrity
//!   phases into the spec, table and value checks (see `docs/FORMAT.md`). Valid models come out
//!   unchanged, so a corpus seeded with model files starts deep.
//! - [`run_agent`]: a model that validated must run: `Agent::new` and a few steps with NaN/Inf
//!   observations and 0..=32-byte messages from any sender id, all from driver bytes.
//! - [`repair_and_run`]: the two together (the `model_repaired` target).
//! - [`check_codec`]: message decode and encode with any clip (the `message_codec` target).
//!
//! Each function panics only where the runtime broke a documented promise; malformed input is
//! an `Err`, never a panic.

use std::vec::Vec;

use crate::agent::{Agent, AgentError, Received};
use crate::codec;
use crate::model::{
    crc32, tensor_count, Model, ModelError, ALIGN, FORMAT_VERSION, HEADER_LEN, MAGIC, MAX_SPEC_LEN,
    TENSOR_COUNT,
};
use crate::model_static::decode_spec;
use crate::spec::{MsgBits, MAX_AGENTS, MAX_MSG_BYTES, MAX_MSG_CLIP, MAX_MSG_ELEMS};

/// Env steps [`run_agent`] takes.
pub const STEPS: usize = 4;

/// Reads driver bytes; past the end it continues with a xorshift stream seeded from the
/// driver's length, so empty drivers still vary the steps.
#[derive(Clone, Debug)]
pub struct Driver<'d> {
    bytes: &'d [u8],
    pos: usize,
    state: u64,
}

impl<'d> Driver<'d> {
    /// A driver over `bytes`.
    pub fn new(bytes: &'d [u8]) -> Self {
        Driver {
            bytes,
            pos: 0,
            state: 0x9E37_79B9_7F4A_7C15 ^ bytes.len() as u64,
        }
    }

    /// The next byte.
    pub fn u8(&mut self) -> u8 {
        if let Some(&b) = self.bytes.get(self.pos) {
            self.pos += 1;
            return b;
        }
        self.state ^= self.state << 13;
        self.state ^= self.state >> 7;
        self.state ^= self.state << 17;
        (self.state >> 24) as u8
    }

    /// A float that is often special: NaN, infinities, zeros, extremes, subnormals, small
    /// values, or any bit pattern.
    pub fn f32(&mut self) -> f32 {
        const SPECIAL: [f32; 10] = [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            1e-40,
            -1e30,
        ];
        let sel = self.u8();
        match sel {
            0..=63 => SPECIAL[sel as usize % SPECIAL.len()],
            64..=127 => f32::from_bits(u32::from_le_bytes([
                self.u8(),
                self.u8(),
                self.u8(),
                self.u8(),
            ])),
            _ => (self.u8() as i8) as f32 / 16.0,
        }
    }
}

fn wr_u16(b: &mut [u8], at: usize, v: u16) {
    b[at..at + 2].copy_from_slice(&v.to_le_bytes());
}

fn wr_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

fn rd_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Splits `data` into model bytes with a consistent header and CRC, and the driver bytes after
/// the model.
///
/// `file_len` is kept when the stored one is a multiple of 4 that fits in `data` (the rest of
/// `data` is the driver), else it becomes `data`'s length rounded down to 4 (zero-padded up to
/// the 36-byte minimum); `spec_len` is kept when in `1..=4096`, else folded into that range;
/// magic, version, header length, spec and table offsets, tensor count and the reserved word
/// are set to what `docs/FORMAT.md` requires, and the CRC-32 trailer is recomputed.
pub fn repair_model(data: &[u8]) -> (Vec<u8>, &[u8]) {
    let min = HEADER_LEN + 4;
    let mut b = data.to_vec();
    if b.len() < min {
        b.resize(min, 0);
    }
    let stored = rd_u32(&b, 8) as usize;
    let file_len = if stored >= min && stored.is_multiple_of(4) && stored <= data.len() {
        stored
    } else {
        (data.len() / 4 * 4).max(min)
    };
    let driver = data.get(file_len..).unwrap_or(&[]);
    b.truncate(file_len);
    b[0..4].copy_from_slice(&MAGIC);
    wr_u16(&mut b, 4, FORMAT_VERSION);
    wr_u16(&mut b, 6, HEADER_LEN as u16);
    wr_u32(&mut b, 8, file_len as u32);
    wr_u32(&mut b, 12, HEADER_LEN as u32);
    let raw = rd_u32(&b, 16) as usize;
    let spec_len = if (1..=MAX_SPEC_LEN).contains(&raw) {
        raw
    } else {
        1 + raw % MAX_SPEC_LEN
    };
    wr_u32(&mut b, 16, spec_len as u32);
    wr_u32(
        &mut b,
        20,
        (HEADER_LEN + spec_len).next_multiple_of(ALIGN) as u32,
    );
    // The tensor count follows the spec's quantization scheme when the spec decodes (so
    // `Int8V2` and `Int8V3` files get past the table phase too), else the `Int8V1` count.
    let count = b
        .get(HEADER_LEN..HEADER_LEN + spec_len)
        .and_then(|s| decode_spec(s).ok())
        .map_or(TENSOR_COUNT, |spec| tensor_count(&spec));
    wr_u32(&mut b, 24, count as u32);
    wr_u32(&mut b, 28, 0);
    let body_end = file_len - 4;
    let crc = crc32(&b[..body_end]);
    wr_u32(&mut b, body_end, crc);
    (b, driver)
}

/// What [`run_agent`] saw, for tests that check the deep paths were reached.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunStats {
    /// Steps that returned `Ok`.
    pub steps: usize,
    /// Steps refused because no action was available (the mask is driven too).
    pub no_action: usize,
    /// Inbox messages the agent accepted.
    pub accepted: usize,
    /// Inbox messages it rejected (wrong length, bad or duplicate sender).
    pub rejected: usize,
}

/// `Agent::new` and [`STEPS`] steps on a validated `model`, every input from `driver`.
///
/// Panics if the runtime breaks its contract: `new` or `step` failing for inputs of the right
/// lengths (other than `NoAvailableAction` with an all-false mask), an action that is not
/// available, a payload that is not `msg_bytes` long or does not decode, or inbox counts that
/// do not add up to the inbox.
pub fn run_agent(model: &Model<'_>, driver: &[u8]) -> RunStats {
    let spec = model.spec();
    let mut d = Driver::new(driver);
    let mut stats = RunStats::default();
    let index = d.u8() as usize % spec.n_agents as usize;
    let s0: Vec<f32> = (0..spec.ego_dim).map(|_| d.f32()).collect();
    let mut agent = Agent::new(model, index, &s0).expect("Agent::new on a validated model");
    for _ in 0..STEPS {
        let obs: Vec<f32> = (0..spec.obs_dim).map(|_| d.f32()).collect();
        let avail: Vec<bool> = (0..spec.n_actions)
            .map(|_| !d.u8().is_multiple_of(4))
            .collect();
        let n_msgs = d.u8() as usize % (MAX_AGENTS + 1);
        let inbox: Vec<Received> = (0..n_msgs)
            .map(|_| {
                // Half the senders are in range and half the lengths right, so messages are
                // accepted as well as rejected; the rest are any id and any 0..=32 bytes.
                let raw = d.u8();
                let sender = if raw & 0x80 == 0 {
                    raw % spec.n_agents
                } else {
                    d.u8()
                };
                let age = d.u8();
                let l = d.u8() as usize;
                let len = if l & 1 == 0 {
                    spec.msg_bytes as usize
                } else {
                    (l >> 1) % (MAX_MSG_BYTES + 1)
                };
                let mut payload = heapless::Vec::new();
                for _ in 0..len {
                    let _ = payload.push(d.u8());
                }
                Received {
                    sender,
                    age,
                    payload,
                }
            })
            .collect();
        match agent.step(&obs, &avail, &inbox) {
            Ok(out) => {
                stats.steps += 1;
                assert!(
                    avail[out.action as usize],
                    "action {} not available",
                    out.action
                );
                assert_eq!(out.payload.len(), spec.msg_bytes as usize);
                let mut m = [0f32; MAX_MSG_ELEMS];
                codec::decode(
                    &out.payload,
                    &spec.msg_clip,
                    spec.msg_bits,
                    &mut m[..spec.msg_elems()],
                )
                .expect("own payload decodes");
                let s = out.inbox;
                let counted = s.accepted as usize
                    + s.wrong_len as usize
                    + s.bad_sender as usize
                    + s.duplicate as usize;
                assert_eq!(counted, inbox.len(), "{s:?}");
                stats.accepted += s.accepted as usize;
                stats.rejected += counted - s.accepted as usize;
            }
            Err(AgentError::NoAvailableAction) if !avail.contains(&true) => {
                stats.no_action += 1;
            }
            Err(e) => panic!("step failed on well-sized inputs: {e}"),
        }
        let mut frame = [0u8; 2048];
        let _ = agent.cop().to_frame(index as u8, &mut frame);
    }
    stats
}

/// [`repair_model`], `Model::new_checked`, and [`run_agent`] if it validated.
pub fn repair_and_run(data: &[u8]) -> Result<RunStats, ModelError> {
    let (bytes, driver) = repair_model(data);
    let model = Model::new_checked(&bytes)?;
    let _ = model.tensors().count();
    Ok(run_agent(&model, driver))
}

/// Decodes and encodes with any clip table from `data`: byte 0 picks the bits and element
/// count, then 4 bytes per clip (any bit pattern), then the payload. Never panics; for clips a
/// spec accepts (`0 < c <= MAX_MSG_CLIP`) decoded values are finite and within `[-c, c]`
/// (up to rounding; below `255 * f32::MIN_POSITIVE` the step is subnormal and only finiteness
/// is checked), and re-encoding a decoded value gives it back within a step. Returns whether
/// the decode succeeded.
pub fn check_codec(data: &[u8]) -> bool {
    let Some((&sel, rest)) = data.split_first() else {
        return false;
    };
    let bits = if sel & 1 == 0 {
        MsgBits::Eight
    } else {
        MsgBits::Four
    };
    let elems = (sel as usize >> 1) % (MAX_MSG_ELEMS + 1);
    let mut clip = [0f32; MAX_MSG_ELEMS];
    let mut d = Driver::new(rest);
    for c in &mut clip[..elems] {
        *c = d.f32();
    }
    let payload = rest.get(d.pos..).unwrap_or(&[]);
    let clip = &clip[..elems];
    let accepted = |c: f32| c > 0.0 && c <= MAX_MSG_CLIP;
    // Below this the step `2 c / L` is subnormal and rounding can land a hair outside [-c, c]
    // (still finite).
    let tiny = |c: f32| c < f32::MIN_POSITIVE * 255.0;
    let in_range = |v: f32, c: f32| v.is_finite() && (v.abs() <= c * (1.0 + 1e-6) || tiny(c));
    let mut out = [0f32; MAX_MSG_ELEMS];
    let ok = codec::decode(payload, clip, bits, &mut out[..elems]).is_ok();
    if ok {
        for (&v, &c) in out.iter().zip(clip) {
            if accepted(c) {
                assert!(in_range(v, c), "clip {c}: decoded {v}");
            }
        }
        // Re-encode what was decoded (any clip) and check the codes survive for good clips.
        let mut again = [0u8; MAX_MSG_ELEMS];
        let n = codec::payload_len(elems, bits);
        codec::encode(&out[..elems], clip, bits, &mut again[..n]).expect("lengths match");
        let mut back = [0f32; MAX_MSG_ELEMS];
        codec::decode(&again[..n], clip, bits, &mut back[..elems]).expect("lengths match");
        for ((&x, &y), &c) in out.iter().zip(&back).zip(clip) {
            if accepted(c) {
                let step = 2.0 * c / bits.max_code() as f32;
                assert!((x - y).abs() <= step || tiny(c), "clip {c}: {x} -> {y}");
            }
        }
    }
    // Encoding arbitrary values never panics and always fills the payload.
    let values: Vec<f32> = (0..elems).map(|_| d.f32()).collect();
    let mut p = [0u8; MAX_MSG_ELEMS];
    let n = codec::payload_len(elems, bits);
    codec::encode(&values, clip, bits, &mut p[..n]).expect("lengths match");
    for (&x, &c) in values.iter().zip(clip) {
        let y = codec::fake_quantize(x, c, bits);
        if accepted(c) {
            assert!(in_range(y, c), "clip {c}: {x} -> {y}");
        }
    }
    ok
}
