//! Per-episode counters of the swarm and their summary over many episodes.

use super::{EpisodeRun, EpisodeStats};
use crate::outcome::{EpisodeEnd, Outcome};
use crate::radio::{DropCounts, RadioStats};
use serde::Serialize;

/// Sums of squared COP errors, per element, split by the provenance of the element's unit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct CopError {
    /// Sum of squared errors of entries of seen units.
    pub sum_sq_seen: f64,
    /// Entries of seen units.
    pub n_seen: u64,
    /// Sum of squared errors of entries of tracked units.
    pub sum_sq_tracked: f64,
    /// Entries of tracked units.
    pub n_tracked: u64,
}

impl CopError {
    fn add(&mut self, o: &CopError) {
        self.sum_sq_seen += o.sum_sq_seen;
        self.n_seen += o.n_seen;
        self.sum_sq_tracked += o.sum_sq_tracked;
        self.n_tracked += o.n_tracked;
    }
    /// MSE over all entries.
    pub fn mse(&self) -> f64 {
        ratio(
            self.sum_sq_seen + self.sum_sq_tracked,
            self.n_seen + self.n_tracked,
        )
    }
    /// MSE over entries of seen units.
    pub fn mse_seen(&self) -> f64 {
        ratio(self.sum_sq_seen, self.n_seen)
    }
    /// MSE over entries of tracked units.
    pub fn mse_tracked(&self) -> f64 {
        ratio(self.sum_sq_tracked, self.n_tracked)
    }
}

fn ratio(a: f64, b: u64) -> f64 {
    if b == 0 {
        0.0
    } else {
        a / b as f64
    }
}

/// Hallucination counts (see the module docs of [`crate::swarm`]), over alive agent steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Hallucinations {
    /// Dead or absent units present in a COP at a place within the agent's sight.
    pub within_sight: u64,
    /// Dead or absent units present in a COP beyond the agent's sight.
    pub beyond_sight: u64,
    /// Alive units absent from a COP.
    pub missed: u64,
}

/// What agents did with their inboxes, summed over agent steps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct InboxCounts {
    /// Messages handed to `Agent::step`.
    pub received: u64,
    /// Agent steps with an empty inbox.
    pub empty: u64,
    /// Messages that took part in attention.
    pub accepted: u64,
    /// Rejected by the agent: wrong payload length.
    pub wrong_len: u64,
    /// Rejected by the agent: bad sender id.
    pub bad_sender: u64,
    /// Rejected by the agent: a second message of a sender.
    pub duplicate: u64,
    /// Frames the harness did not hand over: a duplicate copy, or an older frame of a sender
    /// whose newer frame arrived in the same inbox.
    pub harness_dropped: u64,
}

/// Radio and inbox counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct MessageStats {
    /// Payloads computed but withheld by `no_messages`.
    pub suppressed: u64,
    /// Broadcast frames transmitted (one per alive sender and step).
    pub frames_on_air: u64,
    /// Payload bytes transmitted.
    pub payload_bytes_on_air: u64,
    /// Payload plus frame overhead transmitted.
    pub bytes_on_air: u64,
    /// Frames offered to links (one per frame and teammate).
    pub offered: u64,
    /// Frames delivered (first copies).
    pub delivered: u64,
    /// Frames not delivered, by cause.
    pub drops: DropCounts,
    /// Delivered frames with flipped bits (frame check off).
    pub corrupted: u64,
    /// Bits flipped in delivered frames.
    pub bits_flipped: u64,
    /// Extra copies delivered.
    pub duplicates: u64,
    /// Delivered frames held back a step.
    pub reordered: u64,
    /// Inbox handling.
    pub inbox: InboxCounts,
}

impl MessageStats {
    pub(super) fn add_radio(&mut self, r: &RadioStats) {
        self.frames_on_air += r.frames_on_air;
        self.payload_bytes_on_air += r.payload_bytes_on_air;
        self.bytes_on_air += r.bytes_on_air;
        let t = &r.total;
        self.offered += t.offered;
        self.delivered += t.delivered;
        self.corrupted += t.corrupted;
        self.bits_flipped += t.bits_flipped;
        self.duplicates += t.duplicates;
        self.reordered += t.reordered;
        let d = &mut self.drops;
        d.dead_sender += t.drops.dead_sender;
        d.dead_receiver += t.drops.dead_receiver;
        d.out_of_range += t.drops.out_of_range;
        d.loss += t.drops.loss;
        d.burst += t.drops.burst;
        d.crc += t.drops.crc;
    }

    fn add(&mut self, o: &MessageStats) {
        self.suppressed += o.suppressed;
        self.frames_on_air += o.frames_on_air;
        self.payload_bytes_on_air += o.payload_bytes_on_air;
        self.bytes_on_air += o.bytes_on_air;
        self.offered += o.offered;
        self.delivered += o.delivered;
        self.corrupted += o.corrupted;
        self.bits_flipped += o.bits_flipped;
        self.duplicates += o.duplicates;
        self.reordered += o.reordered;
        let (d, e) = (&mut self.drops, &o.drops);
        d.dead_sender += e.dead_sender;
        d.dead_receiver += e.dead_receiver;
        d.out_of_range += e.out_of_range;
        d.loss += e.loss;
        d.burst += e.burst;
        d.crc += e.crc;
        let (a, b) = (&mut self.inbox, &o.inbox);
        a.received += b.received;
        a.empty += b.empty;
        a.accepted += b.accepted;
        a.wrong_len += b.wrong_len;
        a.bad_sender += b.bad_sender;
        a.duplicate += b.duplicate;
        a.harness_dropped += b.harness_dropped;
    }
}

const SUB: u32 = 16;
const BUCKETS: usize = (16 + 60 * SUB + SUB) as usize;

/// A log-linear histogram of nanosecond durations: exact below 16 ns, then 16 buckets per
/// octave (about 4 % wide), plus exact count, sum, min and max.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Histogram {
    counts: Vec<u64>,
    /// Samples.
    pub count: u64,
    /// Sum of samples.
    pub sum: u64,
    /// Smallest sample (`u64::MAX` when empty).
    pub min: u64,
    /// Largest sample.
    pub max: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            counts: vec![0; BUCKETS],
            count: 0,
            sum: 0,
            min: u64::MAX,
            max: 0,
        }
    }
}

fn bucket(v: u64) -> usize {
    if v < 16 {
        return v as usize;
    }
    let e = 63 - v.leading_zeros();
    let m = (v >> (e - 4)) & 15;
    (16 + (e - 4) * SUB) as usize + m as usize
}

fn bucket_mid(b: usize) -> f64 {
    if b < 16 {
        return b as f64;
    }
    let e = (b - 16) / SUB as usize + 4;
    let m = ((b - 16) % SUB as usize) as u64;
    let lo = (16 + m) << (e - 4);
    let width = 1u64 << (e - 4);
    lo as f64 + width as f64 / 2.0
}

impl Histogram {
    /// Adds one sample.
    pub fn record(&mut self, v: u64) {
        self.counts[bucket(v).min(BUCKETS - 1)] += 1;
        self.count += 1;
        self.sum += v;
        self.min = self.min.min(v);
        self.max = self.max.max(v);
    }

    /// Adds another histogram.
    pub fn merge(&mut self, o: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(&o.counts) {
            *a += b;
        }
        self.count += o.count;
        self.sum += o.sum;
        self.min = self.min.min(o.min);
        self.max = self.max.max(o.max);
    }

    /// Mean (0 when empty).
    pub fn mean(&self) -> f64 {
        ratio(self.sum as f64, self.count)
    }

    /// The `q` quantile (0..=1), to the bucket's middle, clamped to [min, max]; the smallest
    /// and largest ranks give the exact min and max.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        // The extremes are known exactly.
        if rank == self.count {
            return self.max as f64;
        }
        if rank == 1 {
            return self.min as f64;
        }
        let mut seen = 0;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return bucket_mid(b).clamp(self.min as f64, self.max as f64);
            }
        }
        self.max as f64
    }
}

/// How the episodes that were not won ended: what the enemies had left and how many allies
/// were lost. On `1o_10b_vs_1r` a non-win with the roach at 1 HP is one baneling short of a win
/// (10 x 16 damage against 145 HP), while an untouched roach means the banelings never reached
/// it.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct NonWins {
    /// Episodes not won.
    pub episodes: usize,
    /// Mean enemy hit points plus shields left at the end (summed over enemies).
    pub mean_enemy_hp_left: f64,
    /// Mean of the same as a fraction of the enemies' maximum.
    pub mean_enemy_hp_left_fraction: f64,
    /// Episode counts by the enemies' fraction of hit points plus shields left: at most 10%,
    /// (10%, 25%], (25%, 50%], (50%, 100%) and untouched (100%).
    pub enemy_hp_left_buckets: [usize; 5],
    /// Mean number of dead allies at the end.
    pub mean_dead_allies: f64,
}

impl NonWins {
    /// Upper edges of [`NonWins::enemy_hp_left_buckets`] (the last bucket is exactly 1).
    pub const BUCKET_EDGES: [f64; 4] = [0.10, 0.25, 0.50, 1.0];

    /// Summarizes the non-won episodes among `stats`.
    pub fn of<'s>(stats: impl IntoIterator<Item = &'s EpisodeStats>) -> NonWins {
        let mut nw = NonWins::default();
        let (mut hp, mut frac, mut dead) = (0.0f64, 0.0f64, 0usize);
        for s in stats.into_iter().filter(|s| !s.won) {
            nw.episodes += 1;
            let f = if s.enemy_hp_max > 0.0 {
                (f64::from(s.enemy_hp_left) / f64::from(s.enemy_hp_max)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let b = if f >= 1.0 {
                4
            } else {
                Self::BUCKET_EDGES.iter().position(|&e| f <= e).unwrap_or(3)
            };
            nw.enemy_hp_left_buckets[b] += 1;
            hp += f64::from(s.enemy_hp_left);
            frac += f;
            dead += s.dead_allies;
        }
        let n = nw.episodes.max(1) as f64;
        nw.mean_enemy_hp_left = hp / n;
        nw.mean_enemy_hp_left_fraction = frac / n;
        nw.mean_dead_allies = dead as f64 / n;
        nw
    }
}

/// COP error summary.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CopSummary {
    /// MSE over all entries of all alive agents' COPs.
    pub mse: f64,
    /// MSE over entries of seen units.
    pub mse_seen: f64,
    /// MSE over entries of tracked units.
    pub mse_tracked: f64,
    /// Fraction of entries that belong to seen units.
    pub seen_fraction: f64,
    /// The sums.
    pub sums: CopError,
}

/// Hallucination rates.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HallucinationSummary {
    /// Health threshold above which a COP unit counts as present.
    pub health_threshold: f32,
    /// Hallucinated units within sight, per alive agent step.
    pub within_sight_per_agent_step: f64,
    /// Hallucinated units beyond sight, per alive agent step.
    pub beyond_sight_per_agent_step: f64,
    /// Alive units missing from the COP, per alive agent step.
    pub missed_per_agent_step: f64,
    /// Hallucinated units (within + beyond) summed over the team, per env step.
    pub per_env_step: f64,
    /// The counts.
    pub counts: Hallucinations,
}

/// Summary of the per-step inference times (`Agent::step`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct InferenceSummary {
    /// `Agent::step` calls timed.
    pub samples: u64,
    /// Mean, microseconds.
    pub mean_us: f64,
    /// Median, microseconds (histogram bucket middle, ~4 % resolution).
    pub p50_us: f64,
    /// 90th percentile, microseconds.
    pub p90_us: f64,
    /// 99th percentile, microseconds.
    pub p99_us: f64,
    /// Smallest, microseconds.
    pub min_us: f64,
    /// Largest, microseconds.
    pub max_us: f64,
}

/// Where the wall-clock time went (summed over episodes and threads).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TimingSummary {
    /// Seconds in `Agent::step`.
    pub agent_step_s: f64,
    /// Seconds in the world (obs, masks, true ego state, step, reset).
    pub world_s: f64,
    /// Seconds in the radio (inbox reading and `Radio::step`).
    pub radio_s: f64,
    /// Seconds in the rest of the harness (COP scoring, bookkeeping).
    pub other_s: f64,
    /// Seconds of all episodes (sum over episodes, so over threads).
    pub total_s: f64,
    /// `agent_step_s / total_s`.
    pub agent_share: f64,
    /// `(radio_s + other_s) / total_s`: the radio and harness overhead.
    pub radio_harness_share: f64,
    /// `world_s / total_s`.
    pub world_share: f64,
    /// Episodes per second of one core (`episodes / total_s`).
    pub episodes_per_core_s: f64,
    /// Per-call inference time.
    pub inference: InferenceSummary,
}

/// Everything deterministic about a set of episodes, plus the timing.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SwarmSummary {
    /// Win, return, timeouts.
    pub outcome: Outcome,
    /// How the episodes that were not won ended.
    pub non_wins: NonWins,
    /// COP error.
    pub cop: CopSummary,
    /// Hallucinations.
    pub hallucinations: HallucinationSummary,
    /// Messages (sums).
    pub messages: MessageStats,
    /// Alive agent steps.
    pub agent_steps: u64,
    /// Env steps.
    pub env_steps: u64,
    /// Wall clock (not deterministic).
    pub timing: TimingSummary,
}

/// Summarizes episodes, summing in their order (so the deterministic fields do not depend on
/// the thread count). The hallucination threshold is taken from the caller's config and left
/// 0 here; [`crate::swarm::Swarm`] users set it.
pub fn summarize(runs: &[EpisodeRun]) -> SwarmSummary {
    let stats: Vec<&EpisodeStats> = runs.iter().map(|r| &r.stats).collect();
    let n = stats.len();
    let outcome = Outcome::of(stats.iter().map(|s| EpisodeEnd {
        won: s.won,
        timeout: s.timeout,
        ret: s.ret,
        steps: u64::from(s.steps),
    }));
    let mut cop = CopError::default();
    let mut h = Hallucinations::default();
    let mut messages = MessageStats::default();
    let (mut agent_steps, mut env_steps) = (0u64, 0u64);
    for s in &stats {
        cop.add(&s.cop);
        h.within_sight += s.hallucinations.within_sight;
        h.beyond_sight += s.hallucinations.beyond_sight;
        h.missed += s.hallucinations.missed;
        messages.add(&s.messages);
        agent_steps += s.agent_steps;
        env_steps += u64::from(s.steps);
    }
    let mut hist = Histogram::default();
    let (mut agent_ns, mut world_ns, mut radio_ns, mut total_ns) = (0u64, 0u64, 0u64, 0u64);
    for r in runs {
        hist.merge(&r.timing.agent_step);
        agent_ns += r.timing.agent_step.sum;
        world_ns += r.timing.world_ns;
        radio_ns += r.timing.radio_ns;
        total_ns += r.timing.total_ns;
    }
    let s = |ns: u64| ns as f64 * 1e-9;
    let us = |ns: f64| ns * 1e-3;
    let other_ns = total_ns.saturating_sub(agent_ns + world_ns + radio_ns);
    let share = |x: u64| ratio(x as f64, total_ns);
    SwarmSummary {
        outcome,
        non_wins: NonWins::of(stats.iter().copied()),
        cop: CopSummary {
            mse: cop.mse(),
            mse_seen: cop.mse_seen(),
            mse_tracked: cop.mse_tracked(),
            seen_fraction: ratio(cop.n_seen as f64, cop.n_seen + cop.n_tracked),
            sums: cop,
        },
        hallucinations: HallucinationSummary {
            health_threshold: 0.0,
            within_sight_per_agent_step: ratio(h.within_sight as f64, agent_steps),
            beyond_sight_per_agent_step: ratio(h.beyond_sight as f64, agent_steps),
            missed_per_agent_step: ratio(h.missed as f64, agent_steps),
            per_env_step: ratio((h.within_sight + h.beyond_sight) as f64, env_steps),
            counts: h,
        },
        messages,
        agent_steps,
        env_steps,
        timing: TimingSummary {
            agent_step_s: s(agent_ns),
            world_s: s(world_ns),
            radio_s: s(radio_ns),
            other_s: s(other_ns),
            total_s: s(total_ns),
            agent_share: share(agent_ns),
            radio_harness_share: share(radio_ns + other_ns),
            world_share: share(world_ns),
            episodes_per_core_s: if total_ns > 0 {
                n as f64 / s(total_ns)
            } else {
                0.0
            },
            inference: InferenceSummary {
                samples: hist.count,
                mean_us: us(hist.mean()),
                p50_us: us(hist.quantile(0.5)),
                p90_us: us(hist.quantile(0.9)),
                p99_us: us(hist.quantile(0.99)),
                min_us: if hist.count > 0 {
                    us(hist.min as f64)
                } else {
                    0.0
                },
                max_us: us(hist.max as f64),
            },
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ended(won: bool, hp_left: f32, dead_allies: usize) -> EpisodeStats {
        EpisodeStats {
            won,
            timeout: !won,
            enemy_hp_left: hp_left,
            enemy_hp_max: 145.0,
            dead_allies,
            ..EpisodeStats::default()
        }
    }

    #[test]
    fn non_wins_bucket_what_the_enemy_had_left() {
        let eps = [
            ended(true, 0.0, 10),
            ended(false, 1.0, 10),  // one baneling short: <= 10%
            ended(false, 14.5, 9),  // exactly 10%: still the first bucket
            ended(false, 30.0, 8),  // (10%, 25%]
            ended(false, 72.5, 5),  // 50%: (25%, 50%]
            ended(false, 100.0, 3), // (50%, 100%)
            ended(false, 145.0, 0), // untouched
            ended(false, 145.0, 0), // untouched
        ];
        let nw = NonWins::of(&eps);
        assert_eq!(nw.episodes, 7);
        assert_eq!(nw.enemy_hp_left_buckets, [2, 1, 1, 1, 2]);
        let hp = (1.0 + 14.5 + 30.0 + 72.5 + 100.0 + 145.0 + 145.0) / 7.0;
        assert!((nw.mean_enemy_hp_left - hp).abs() < 1e-9);
        assert!((nw.mean_enemy_hp_left_fraction - hp / 145.0).abs() < 1e-9);
        assert!((nw.mean_dead_allies - 35.0 / 7.0).abs() < 1e-9);
        assert_eq!(NonWins::of(&eps[..1]), NonWins::default());
    }

    #[test]
    fn histogram_quantiles_are_within_a_bucket() {
        let mut h = Histogram::default();
        for v in 1..=10_000u64 {
            h.record(v * 100);
        }
        let p50 = h.quantile(0.5);
        assert!((p50 - 500_000.0).abs() / 500_000.0 < 0.04, "{p50}");
        let p99 = h.quantile(0.99);
        assert!((p99 - 990_000.0).abs() / 990_000.0 < 0.04, "{p99}");
        assert_eq!(h.quantile(1.0), 1_000_000.0);
        assert_eq!(h.count, 10_000);
        for v in [0u64, 1, 15, 16, 17, 1 << 20, u64::MAX / 2] {
            let b = bucket(v);
            assert!(b < BUCKETS, "{v}");
        }
    }
}
