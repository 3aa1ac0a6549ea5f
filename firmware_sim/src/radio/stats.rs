//! Radio statistics: per directed link and in total, serde-serializable.

use serde::{Deserialize, Serialize};

/// Frames offered to a link that did not reach the receiver, by cause. Each offered frame is
/// counted under the first cause that applies, in the order of the fields.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DropCounts {
    /// The sender was dead (it had a payload but is not alive): nothing went on air.
    pub dead_sender: u64,
    /// The receiver was dead at send time.
    pub dead_receiver: u64,
    /// `d(i, j) >= range`.
    pub out_of_range: u64,
    /// Independent (Bernoulli) loss.
    pub loss: u64,
    /// Gilbert-Elliott burst loss.
    pub burst: u64,
    /// Bit errors caught by the frame check.
    pub crc: u64,
}

impl DropCounts {
    /// All drops, every cause.
    pub fn total(&self) -> u64 {
        self.dead_sender
            + self.dead_receiver
            + self.out_of_range
            + self.loss
            + self.burst
            + self.crc
    }

    fn add(&mut self, o: &DropCounts) {
        self.dead_sender += o.dead_sender;
        self.dead_receiver += o.dead_receiver;
        self.out_of_range += o.out_of_range;
        self.loss += o.loss;
        self.burst += o.burst;
        self.crc += o.crc;
    }
}

/// Counters of one directed link `from -> to` (or of all links together).
///
/// Invariant: `offered == delivered + drops.total()`. Duplicates are extra copies of delivered
/// frames and are not part of `delivered`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStats {
    /// Frames offered to the link: one per step in which the sender had a payload.
    pub offered: u64,
    /// Frames delivered (first copy), possibly garbled when the frame check is off.
    pub delivered: u64,
    /// Payload bytes of the delivered frames (first copies).
    pub delivered_bytes: u64,
    /// Extra copies delivered.
    pub duplicates: u64,
    /// Delivered frames held back one extra step.
    pub reordered: u64,
    /// Delivered frames with at least one flipped bit (only with the frame check off).
    pub corrupted: u64,
    /// Bits flipped in delivered frames (only with the frame check off).
    pub bits_flipped: u64,
    /// Frames that did not arrive, by cause.
    pub drops: DropCounts,
}

impl LinkStats {
    /// Adds another link's counters into this one.
    pub fn add(&mut self, o: &LinkStats) {
        self.offered += o.offered;
        self.delivered += o.delivered;
        self.delivered_bytes += o.delivered_bytes;
        self.duplicates += o.duplicates;
        self.reordered += o.reordered;
        self.corrupted += o.corrupted;
        self.bits_flipped += o.bits_flipped;
        self.drops.add(&o.drops);
    }
}

/// One directed link's counters with its endpoints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkRecord {
    /// Sending agent.
    pub from: usize,
    /// Receiving agent.
    pub to: usize,
    /// The counters.
    pub stats: LinkStats,
}

/// All radio statistics since construction or the last reset.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RadioStats {
    /// Team size (links are all ordered pairs of distinct agents).
    pub n_agents: usize,
    /// Steps run.
    pub steps: u64,
    /// Transmissions (one broadcast frame per alive sender with a payload per step).
    pub frames_on_air: u64,
    /// Payload bytes of those transmissions.
    pub payload_bytes_on_air: u64,
    /// Payload plus the profile's frame overhead, summed over transmissions.
    pub bytes_on_air: u64,
    /// Sum over all links.
    pub total: LinkStats,
    /// Every directed link `i -> j`, `i != j`, ordered by `(from, to)`.
    pub links: Vec<LinkRecord>,
}

impl RadioStats {
    pub(crate) fn new(n: usize) -> Self {
        let mut links = Vec::with_capacity(n * n.saturating_sub(1));
        for from in 0..n {
            for to in 0..n {
                if from != to {
                    links.push(LinkRecord {
                        from,
                        to,
                        stats: LinkStats::default(),
                    });
                }
            }
        }
        RadioStats {
            n_agents: n,
            links,
            ..RadioStats::default()
        }
    }

    /// The counters of link `from -> to`, or `None` if either is out of range or `from == to`.
    pub fn link(&self, from: usize, to: usize) -> Option<&LinkStats> {
        let n = self.n_agents;
        if from >= n || to >= n || from == to {
            return None;
        }
        self.links.get(link_index(n, from, to)).map(|r| &r.stats)
    }

    /// Checks the bookkeeping: every link and the total satisfy
    /// `offered == delivered + drops`, and `total` is the sum of the links.
    pub fn is_consistent(&self) -> bool {
        let mut sum = LinkStats::default();
        for r in &self.links {
            if r.stats.offered != r.stats.delivered + r.stats.drops.total() {
                return false;
            }
            sum.add(&r.stats);
        }
        sum == self.total && self.total.offered == self.total.delivered + self.total.drops.total()
    }
}

/// Index of link `from -> to` (`from != to`) in an `n * (n - 1)` table ordered by `(from, to)`.
pub(crate) fn link_index(n: usize, from: usize, to: usize) -> usize {
    from * (n - 1) + if to < from { to } else { to - 1 }
}
