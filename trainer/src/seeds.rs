//! Episode seeds: every episode's scenario and world randomness derives from the master seed,
//! a stream name (`train`, `test`, an eval laydown), a worker index and an episode index, so
//! runs are reproducible and test/eval seed sets are fixed.

/// SplitMix64 finaliser.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of episode `episode` of worker `worker` in stream `stream` under `master`.
pub fn episode_seed(master: u64, stream: &str, worker: u64, episode: u64) -> u64 {
    let mut h = mix(master);
    for b in stream.bytes() {
        h = mix(h ^ u64::from(b));
    }
    h = mix(h ^ worker);
    mix(h ^ episode.wrapping_mul(0xD6E8_FEB8_6659_FD93))
}

/// Seed of a named RNG stream of the trainer itself (exploration, replay sampling).
pub fn stream_seed(master: u64, name: &str) -> u64 {
    episode_seed(master, name, u64::MAX, u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_differ_by_every_component() {
        let base = episode_seed(1, "train", 0, 0);
        assert_eq!(base, episode_seed(1, "train", 0, 0));
        assert_ne!(base, episode_seed(2, "train", 0, 0));
        assert_ne!(base, episode_seed(1, "test", 0, 0));
        assert_ne!(base, episode_seed(1, "train", 1, 0));
        assert_ne!(base, episode_seed(1, "train", 0, 1));
    }
}
