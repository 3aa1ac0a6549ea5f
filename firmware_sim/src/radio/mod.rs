//! Radio-range emulator: delivers each agent's payload to teammates within range for a later
//! step, with seeded, deterministic faults.
//!
//! The shape follows smoltcp's `phy::FaultInjector::new(inner, seed)`: one value owns the fault
//! state and its random streams, and time is an argument (`now_step`), never read from a clock.
//!
//! # Model (per step `t`, for every ordered pair `i -> j`, `i != j`)
//! A sender with a payload (`outgoing[i]` is `Some`) offers one frame to each teammate. The
//! frame carries the sender id, a per-sender sequence number and a frame check; these are frame
//! fields, not payload bytes. The first cause that applies decides its fate:
//! 1. sender dead (`alive[i]` false): nothing goes on air, counted `dead_sender`;
//! 2. receiver dead at send time: `dead_receiver`;
//! 3. `d(i, j) >= range` (the paper's `d(i, j) < rho` hears): `out_of_range`;
//! 4. Bernoulli loss with probability `loss`: `loss`;
//! 5. Gilbert-Elliott burst loss with the link's current state's loss probability: `burst`;
//! 6. bit errors at rate `ber` on every payload bit: with `frame_check` a frame with any flip is
//!    dropped (`crc`); without it the garbled payload is delivered (`corrupted`, `bits_flipped`).
//!
//! A delivered frame is readable in `j`'s inbox for step `t + latency_steps`; with probability
//! `reorder_prob` one step later than that, listed after the frames that arrive on time in that
//! step; with probability `duplicate_prob` a second, identical copy follows it.
//!
//! # Use
//! ```
//! use firmware_sim::radio::{Profile, Radio, RadioConfig};
//!
//! let cfg = RadioConfig { range: Some(5.0), ..RadioConfig::for_profile(Profile::Nrf24) };
//! let mut radio = Radio::new(cfg, 8, 3, 42).unwrap();
//! let pos = [(0.0, 0.0), (3.0, 0.0), (9.0, 0.0)];
//! let alive = [true; 3];
//! let msg = [7u8; 8];
//! // Step 0: agent 0 talks. Agent 1 (3 cells away) hears it at step 1, agent 2 (9 cells) not.
//! radio.step(0, &pos, &alive, &[Some(&msg[..]), None, None]).unwrap();
//! let got: Vec<_> = radio.inbox(1).collect();
//! assert_eq!(got.len(), 1);
//! assert_eq!((got[0].sender, got[0].age_steps, got[0].payload), (0, 1, &msg[..]));
//! assert_eq!(radio.inbox(2).count(), 0);
//! assert!(radio.stats().is_consistent());
//! // Over-limit payloads are refused when the radio is configured.
//! assert!(Radio::new(RadioConfig::for_profile(Profile::LoraUs915Sf10), 12, 3, 0).is_err());
//! ```
//!
//! # Determinism
//! Same config, payload size, team size, seed and inputs give identical deliveries and stats.
//! Every directed link `i -> j` owns two ChaCha8 streams derived from the seed and the pair
//! (stream ids `(i << 33) | (j << 1) | k`, independent of the team size): the fault stream draws
//! exactly five 32-bit words per step, whatever happens on the link (GE transition, loss,
//! burst, duplicate, reorder), plus one at construction (initial GE state), or none at all when
//! no loss, burst, duplicate or reorder probability is non-zero; the bit-error
//! stream is drawn only for frames that reach the bit-error stage. So a link's outcomes depend
//! only on the seed, the pair, the number of steps run and that link's own inputs: not on the
//! order links are processed in, not on other links, and not on the team size.
//!
//! # Allocation
//! [`Radio::new`] reserves every buffer for the worst case; [`Radio::step`] and
//! [`Radio::inbox`] never allocate.

mod config;
mod stats;

pub use config::{GilbertElliott, Profile, RadioConfig, UnknownProfile};
pub use stats::{DropCounts, LinkRecord, LinkStats, RadioStats};

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use stats::link_index;

/// Largest team the frame's sender field (and the stream layout) supports.
pub const MAX_AGENTS: usize = 256;

/// What can go wrong configuring or driving the radio.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum RadioError {
    /// Configuring: the payload size is larger than the profile's frame can carry.
    #[error("payload of {payload_bytes} bytes exceeds the {profile} limit of {limit} bytes")]
    PayloadOverProfileLimit {
        /// The profile.
        profile: Profile,
        /// The requested payload size.
        payload_bytes: usize,
        /// The profile's limit.
        limit: usize,
    },
    /// Configuring: a field is out of its domain.
    #[error("invalid radio config: `{field}` {reason}")]
    InvalidConfig {
        /// The field's name.
        field: &'static str,
        /// What it must be.
        reason: &'static str,
    },
    /// Configuring: the team size is 0 or above [`MAX_AGENTS`].
    #[error("team size {n_agents} not in 1..={MAX_AGENTS}")]
    TeamSize {
        /// The requested team size.
        n_agents: usize,
    },
    /// Stepping: an input slice does not have one entry per agent.
    #[error("`{input}` has {got} entries, expected {expected} (one per agent)")]
    InputLength {
        /// Which input.
        input: &'static str,
        /// Its length.
        got: usize,
        /// The team size.
        expected: usize,
    },
    /// Stepping: steps must be consecutive (`now_step` = previous + 1; any value after
    /// construction or [`Radio::reset`]).
    #[error("step {got} out of order, expected {expected}")]
    StepOutOfOrder {
        /// The step the radio expected.
        expected: u64,
        /// The step given.
        got: u32,
    },
    /// Stepping: a payload is longer than the configured payload size. Never truncated.
    #[error("agent {sender} sent {len} bytes, the radio is configured for at most {max}")]
    PayloadTooLarge {
        /// The sending agent.
        sender: usize,
        /// The payload's length.
        len: usize,
        /// The configured payload size.
        max: usize,
    },
    /// Stepping: an alive agent's position is NaN or infinite.
    #[error("agent {agent} has a non-finite position")]
    NonFinitePosition {
        /// The agent.
        agent: usize,
    },
}

/// One frame in a receiver's inbox.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Delivered<'a> {
    /// Sending agent (frame field).
    pub sender: usize,
    /// The sender's sequence number for this frame, counting its transmissions from 0 (frame
    /// field). A duplicate has its original's number.
    pub seq: u32,
    /// Step the frame was sent in.
    pub sent_step: u32,
    /// Steps between sending and this inbox (`latency_steps`, or one more if reordered).
    pub age_steps: u32,
    /// The payload as received (garbled if bit errors hit it with the frame check off).
    pub payload: &'a [u8],
}

/// Probability `p` in [0, 1] as a threshold on a uniform 32-bit word: event iff `word < t`.
fn threshold(p: f64) -> u64 {
    (p * 4_294_967_296.0).round() as u64
}

#[derive(Clone, Copy, Debug)]
struct Thresholds {
    loss: u64,
    duplicate: u64,
    reorder: u64,
    /// `(p_gb, p_bg, loss_good, loss_bad, stationary_bad)`, `None` without burst loss.
    ge: Option<[u64; 5]>,
}

#[derive(Clone, Debug)]
struct Link {
    faults: ChaCha8Rng,
    bits: ChaCha8Rng,
    bad: bool,
}

#[derive(Clone, Copy, Debug)]
struct Entry {
    sender: u16,
    late: bool,
    seq: u32,
    sent_step: u32,
    start: u32,
    len: u32,
}

#[derive(Debug, Default)]
struct RxQueue {
    entries: Vec<Entry>,
    bytes: Vec<u8>,
    /// How many entries are late (reordered); 0 lets the inbox skip its second pass.
    late: usize,
}

impl Clone for RxQueue {
    /// Keeps the reserved capacity (a derived clone would not), so a cloned radio does not
    /// allocate in its steady state either.
    fn clone(&self) -> Self {
        let mut entries = Vec::with_capacity(self.entries.capacity());
        entries.extend_from_slice(&self.entries);
        let mut bytes = Vec::with_capacity(self.bytes.capacity());
        bytes.extend_from_slice(&self.bytes);
        RxQueue {
            entries,
            bytes,
            late: self.late,
        }
    }
}

impl RxQueue {
    fn clear(&mut self) {
        self.entries.clear();
        self.bytes.clear();
        self.late = 0;
    }
}

/// The radio emulator for one team. See the [module docs](self) for the model.
#[derive(Clone, Debug)]
pub struct Radio {
    config: RadioConfig,
    payload_bytes: usize,
    n: usize,
    range_sq: f64,
    thr: Thresholds,
    /// Some fault decision depends on the fault stream (else its draws are skipped).
    random_faults: bool,
    /// `ln(1 - ber)`, for geometric gaps between flipped bits.
    ln_keep: f64,
    links: Vec<Link>,
    seq: Vec<u32>,
    /// `buckets[a % len][receiver]`: frames arriving at step `a`.
    buckets: Vec<Vec<RxQueue>>,
    next_step: Option<u64>,
    readable: Option<u64>,
    scratch: Vec<u8>,
    stats: RadioStats,
}

impl Radio {
    /// A radio for `n_agents` agents sending payloads of at most `payload_bytes` bytes, all
    /// fault draws seeded by `seed`.
    ///
    /// Errors: [`RadioError::PayloadOverProfileLimit`] if `payload_bytes` exceeds the profile's
    /// limit, [`RadioError::InvalidConfig`] for an out-of-domain field (or `payload_bytes` 0),
    /// [`RadioError::TeamSize`] for 0 or more than [`MAX_AGENTS`] agents.
    pub fn new(
        config: RadioConfig,
        payload_bytes: usize,
        n_agents: usize,
        seed: u64,
    ) -> Result<Self, RadioError> {
        config.validate(payload_bytes)?;
        if n_agents == 0 || n_agents > MAX_AGENTS {
            return Err(RadioError::TeamSize { n_agents });
        }
        let mut config = config;
        let range = config.resolved_range();
        config.range = Some(range);
        let thr = Thresholds {
            loss: threshold(config.loss),
            duplicate: threshold(config.duplicate_prob),
            reorder: threshold(config.reorder_prob),
            ge: config.burst.map(|g| {
                [
                    threshold(g.p_gb),
                    threshold(g.p_bg),
                    threshold(g.loss_good),
                    threshold(g.loss_bad),
                    threshold(g.stationary_bad()),
                ]
            }),
        };
        let n = n_agents;
        let n_links = n * (n - 1);
        let lat = config.latency_steps as usize;
        // Per receiver and arrival step: on-time frames of one step plus late frames of the
        // step before, each possibly duplicated.
        let per_rx = 4 * (n - 1);
        // (Built one by one: cloning a `Vec` does not keep its spare capacity.)
        let queue = || RxQueue {
            entries: Vec::with_capacity(per_rx),
            bytes: Vec::with_capacity(per_rx * payload_bytes),
            late: 0,
        };
        let random_faults = thr.loss > 0
            || thr.duplicate > 0
            || thr.reorder > 0
            || thr.ge.is_some_and(|g| g.iter().any(|&t| t > 0));
        let mut radio = Radio {
            random_faults,
            ln_keep: (-config.ber).ln_1p(),
            config,
            payload_bytes,
            n,
            range_sq: f64::from(range) * f64::from(range),
            thr,
            links: Vec::with_capacity(n_links),
            seq: vec![0; n],
            buckets: (0..=lat)
                .map(|_| (0..n).map(|_| queue()).collect())
                .collect(),
            next_step: None,
            readable: None,
            scratch: vec![0; payload_bytes],
            stats: RadioStats::new(n),
        };
        radio.seed_links(seed);
        Ok(radio)
    }

    fn seed_links(&mut self, seed: u64) {
        let n = self.n;
        self.links.clear();
        let base = ChaCha8Rng::seed_from_u64(seed);
        for i in 0..n {
            for j in 0..n {
                if i == j {
                    continue;
                }
                let id = ((i as u64) << 33) | ((j as u64) << 1);
                let mut faults = base.clone();
                faults.set_stream(id);
                let mut bits = base.clone();
                bits.set_stream(id | 1);
                let u = u64::from(faults.next_u32());
                let bad = self.thr.ge.is_some_and(|g| u < g[4]);
                self.links.push(Link { faults, bits, bad });
            }
        }
    }

    /// Back to the state [`Radio::new`] would give with this config and `seed`: nothing in
    /// flight, sequence numbers and statistics zeroed, streams reseeded. Does not allocate.
    pub fn reset(&mut self, seed: u64) {
        self.seed_links(seed);
        self.seq.iter_mut().for_each(|s| *s = 0);
        for b in &mut self.buckets {
            b.iter_mut().for_each(RxQueue::clear);
        }
        self.next_step = None;
        self.readable = None;
        self.reset_stats();
    }

    /// Zeroes the statistics (the links table keeps its allocation).
    pub fn reset_stats(&mut self) {
        let s = &mut self.stats;
        s.steps = 0;
        s.frames_on_air = 0;
        s.payload_bytes_on_air = 0;
        s.bytes_on_air = 0;
        s.total = LinkStats::default();
        s.links
            .iter_mut()
            .for_each(|r| r.stats = LinkStats::default());
    }

    /// The resolved config (with `range` filled in from the profile if it was unset).
    pub fn config(&self) -> &RadioConfig {
        &self.config
    }

    /// The range in map cells.
    pub fn range(&self) -> f32 {
        self.config.resolved_range()
    }

    /// Team size.
    pub fn n_agents(&self) -> usize {
        self.n
    }

    /// Largest payload accepted by [`Radio::step`].
    pub fn payload_bytes(&self) -> usize {
        self.payload_bytes
    }

    /// Statistics since construction or the last reset.
    pub fn stats(&self) -> &RadioStats {
        &self.stats
    }

    /// Puts step `now_step`'s frames on air and makes the inbox show what arrives for step
    /// `now_step + 1`.
    ///
    /// `positions[i]` is agent `i`'s position in map cells, `alive[i]` whether it is alive,
    /// `outgoing[i]` its payload (`None`: silent), each slice one entry per agent. Steps must be
    /// consecutive. On error nothing changes (inputs are checked before any state is touched).
    pub fn step(
        &mut self,
        now_step: u32,
        positions: &[(f32, f32)],
        alive: &[bool],
        outgoing: &[Option<&[u8]>],
    ) -> Result<(), RadioError> {
        self.check_inputs(now_step, positions, alive, outgoing)?;
        let now = u64::from(now_step);
        let lat = u64::from(self.config.latency_steps);
        let n_buckets = self.buckets.len() as u64;
        // The bucket read for step `now` is done with; it now collects arrivals at
        // `now + lat + 1` (same index modulo `lat + 1`).
        let stale = (now % n_buckets) as usize;
        self.buckets[stale].iter_mut().for_each(RxQueue::clear);

        let n = self.n;
        let overhead = self.config.profile.frame_overhead_bytes() as u64;
        for (i, out) in outgoing.iter().enumerate() {
            let sender_alive = alive[i];
            let seq = self.seq[i];
            if let (Some(p), true) = (out, sender_alive) {
                self.stats.frames_on_air += 1;
                self.stats.payload_bytes_on_air += p.len() as u64;
                self.stats.bytes_on_air += p.len() as u64 + overhead;
                self.seq[i] = self.seq[i].wrapping_add(1);
            }
            for j in 0..n {
                if j == i {
                    continue;
                }
                let li = link_index(n, i, j);
                let link = &mut self.links[li];
                // Exactly five words per link and step, whatever happens below.
                // (Skipped when no fault is random: no decision would read them.)
                let [u_ge, u_loss, u_burst, u_dup, u_reorder] = if self.random_faults {
                    let f = &mut link.faults;
                    let (a, b) = (f.next_u32(), f.next_u32());
                    let (c, d, e) = (f.next_u32(), f.next_u32(), f.next_u32());
                    [a, b, c, d, e].map(u64::from)
                } else {
                    [u64::MAX; 5]
                };
                let bad = link.bad;
                if let Some(g) = &self.thr.ge {
                    link.bad = if bad { u_ge >= g[1] } else { u_ge < g[0] };
                }
                let Some(payload) = *out else { continue };
                let ls = &mut self.stats.links[li].stats;
                let tot = &mut self.stats.total;
                ls.offered += 1;
                tot.offered += 1;
                macro_rules! drop_as {
                    ($cause:ident) => {{
                        ls.drops.$cause += 1;
                        tot.drops.$cause += 1;
                        continue;
                    }};
                }
                if !sender_alive {
                    drop_as!(dead_sender);
                }
                if !alive[j] {
                    drop_as!(dead_receiver);
                }
                let (xi, yi) = positions[i];
                let (xj, yj) = positions[j];
                let dx = f64::from(xi) - f64::from(xj);
                let dy = f64::from(yi) - f64::from(yj);
                if dx * dx + dy * dy >= self.range_sq {
                    drop_as!(out_of_range);
                }
                if u_loss < self.thr.loss {
                    drop_as!(loss);
                }
                if let Some(g) = &self.thr.ge {
                    if u_burst < if bad { g[3] } else { g[2] } {
                        drop_as!(burst);
                    }
                }
                let flips = if self.config.ber > 0.0 {
                    let buf = &mut self.scratch[..payload.len()];
                    buf.copy_from_slice(payload);
                    flip_bits(&mut link.bits, self.ln_keep, buf, self.config.frame_check)
                } else {
                    0
                };
                if flips > 0 && self.config.frame_check {
                    drop_as!(crc);
                }
                let body: &[u8] = if flips > 0 {
                    &self.scratch[..payload.len()]
                } else {
                    payload
                };
                let late = u_reorder < self.thr.reorder;
                let dup = u_dup < self.thr.duplicate;
                for s in [&mut *ls, &mut *tot] {
                    s.delivered += 1;
                    s.delivered_bytes += body.len() as u64;
                    s.bits_flipped += u64::from(flips);
                    s.corrupted += u64::from(flips > 0);
                    s.reordered += u64::from(late);
                    s.duplicates += u64::from(dup);
                }
                let arrival = now + lat + u64::from(late);
                let q = &mut self.buckets[(arrival % n_buckets) as usize][j];
                for _ in 0..1 + usize::from(dup) {
                    q.entries.push(Entry {
                        sender: i as u16,
                        late,
                        seq,
                        sent_step: now_step,
                        start: q.bytes.len() as u32,
                        len: body.len() as u32,
                    });
                    q.bytes.extend_from_slice(body);
                    q.late += usize::from(late);
                }
            }
        }
        self.stats.steps += 1;
        self.next_step = Some(now + 1);
        self.readable = Some(now + 1);
        Ok(())
    }

    fn check_inputs(
        &self,
        now_step: u32,
        positions: &[(f32, f32)],
        alive: &[bool],
        outgoing: &[Option<&[u8]>],
    ) -> Result<(), RadioError> {
        let n = self.n;
        for (input, got) in [
            ("positions", positions.len()),
            ("alive", alive.len()),
            ("outgoing", outgoing.len()),
        ] {
            if got != n {
                return Err(RadioError::InputLength {
                    input,
                    got,
                    expected: n,
                });
            }
        }
        if let Some(expected) = self.next_step {
            if u64::from(now_step) != expected {
                return Err(RadioError::StepOutOfOrder {
                    expected,
                    got: now_step,
                });
            }
        }
        for (sender, out) in outgoing.iter().enumerate() {
            if let Some(p) = out {
                if p.len() > self.payload_bytes {
                    return Err(RadioError::PayloadTooLarge {
                        sender,
                        len: p.len(),
                        max: self.payload_bytes,
                    });
                }
            }
        }
        for (agent, (&(x, y), &a)) in positions.iter().zip(alive).enumerate() {
            if a && !(x.is_finite() && y.is_finite()) {
                return Err(RadioError::NonFinitePosition { agent });
            }
        }
        Ok(())
    }

    /// The frames `receiver` gets for the step after the last [`Radio::step`]: frames that
    /// arrived on time in sender order (a duplicate right after its original), then frames held
    /// back by reordering, in sender order. Empty before the first step.
    ///
    /// # Panics
    /// If `receiver >= n_agents`.
    pub fn inbox(&self, receiver: usize) -> Inbox<'_> {
        assert!(
            receiver < self.n,
            "receiver {receiver} >= {} agents",
            self.n
        );
        let (queue, arrival) = match self.readable {
            Some(a) => (
                Some(&self.buckets[(a % self.buckets.len() as u64) as usize][receiver]),
                a,
            ),
            None => (None, 0),
        };
        Inbox {
            queue,
            arrival,
            late_pass: false,
            pos: 0,
        }
    }
}

/// Flips each bit of `buf` with probability `1 - exp(ln_keep)`, drawing geometric gaps between
/// flips from `rng` (two words per flip, plus two for the gap past the end). With `stop_at_first`
/// it stops at the first flip (the frame check only needs to know there was one). Returns the
/// number of bits flipped.
fn flip_bits(rng: &mut ChaCha8Rng, ln_keep: f64, buf: &mut [u8], stop_at_first: bool) -> u32 {
    let n_bits = buf.len() as u64 * 8;
    let mut pos: u64 = 0;
    let mut flips = 0u32;
    loop {
        // U in [0, 1) with 53 random bits; 1 - U in (0, 1].
        let u = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        let gap = (-u).ln_1p() / ln_keep;
        // Never NaN: the numerator is in (-inf, 0] and `ln_keep` in [-inf, 0) when ber > 0
        // (ber = 1 gives -inf and a gap of 0); a tiny ber may give +inf, which ends the loop.
        if gap >= (n_bits - pos) as f64 {
            return flips;
        }
        pos += gap as u64;
        buf[(pos / 8) as usize] ^= 1 << (pos % 8);
        flips += 1;
        if stop_at_first {
            return flips;
        }
        pos += 1;
        if pos >= n_bits {
            return flips;
        }
    }
}

/// Iterator over one receiver's inbox (see [`Radio::inbox`]).
#[derive(Clone, Debug)]
pub struct Inbox<'a> {
    queue: Option<&'a RxQueue>,
    arrival: u64,
    late_pass: bool,
    pos: usize,
}

impl<'a> Iterator for Inbox<'a> {
    type Item = Delivered<'a>;

    fn next(&mut self) -> Option<Delivered<'a>> {
        let q = self.queue?;
        loop {
            match q.entries.get(self.pos) {
                Some(e) => {
                    self.pos += 1;
                    if e.late == self.late_pass {
                        let start = e.start as usize;
                        return Some(Delivered {
                            sender: usize::from(e.sender),
                            seq: e.seq,
                            sent_step: e.sent_step,
                            age_steps: (self.arrival - u64::from(e.sent_step)) as u32,
                            payload: &q.bytes[start..start + e.len as usize],
                        });
                    }
                }
                None if !self.late_pass && q.late > 0 => {
                    self.late_pass = true;
                    self.pos = 0;
                }
                None => return None,
            }
        }
    }
}
