//! Episode seeds: every episode's scenario and world randomness derives from the master seed,
//! a stream name (`train`, `test`, an eval laydown), a worker index and an episode index, so
//! runs are reproducible and test/eval seed sets are fixed.

/// The seed of episode `episode` of worker `worker` in stream `stream` under `master`: the
/// world's own `firmware_sim::env::episode_seed` (streams are laydown names, `train`, `test`).
pub fn episode_seed(master: u64, stream: &str, worker: u64, episode: u64) -> u64 {
    firmware_sim::env::episode_seed(master, stream, worker, episode)
}

/// Seed of a named RNG stream of the trainer itself (exploration, replay sampling).
pub fn stream_seed(master: u64, name: &str) -> u64 {
    episode_seed(master, &format!("trainer:{name}"), u64::MAX, u64::MAX)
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
