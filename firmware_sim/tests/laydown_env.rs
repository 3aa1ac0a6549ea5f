//! The episode wrapper: seeds are deterministic, and a seed fixes the whole episode start.

use firmware_sim::env::{episode_seed, Env, EnvError};
use firmware_sim::laydown::{Laydown, BUILTIN_NAMES};
use firmware_sim::world::{MapId, WorldConfig};
use std::collections::HashSet;

#[test]
fn episode_seed_is_a_pure_function_and_spreads() {
    let a = episode_seed(112358, "train", 0, 0);
    assert_eq!(a, episode_seed(112358, "train", 0, 0));
    let mut seen = HashSet::new();
    for master in [0u64, 1, 112358] {
        for lay in BUILTIN_NAMES {
            for worker in 0..4 {
                for ep in 0..50 {
                    assert!(seen.insert(episode_seed(master, lay, worker, ep)));
                }
            }
        }
    }
    // Swapping worker and episode gives another seed.
    assert_ne!(
        episode_seed(7, "test1", 1, 2),
        episode_seed(7, "test1", 2, 1)
    );
    // Name hashing sees every byte, also past the first 8.
    assert_ne!(
        episode_seed(7, "my_laydown_a", 0, 0),
        episode_seed(7, "my_laydown_b", 0, 0)
    );
}

#[test]
fn episode_seed_golden() {
    assert_eq!(episode_seed(0, "", 0, 0), GOLDEN_EMPTY);
    assert_eq!(episode_seed(112358, "train", 3, 17), GOLDEN_TRAIN);
}
// Computed by an independent Python transcription of the chain in the `env` module docs.
const GOLDEN_EMPTY: u64 = 0x2382_75BC_38FC_BE91;
const GOLDEN_TRAIN: u64 = 0x878A_288E_567D_1828;

fn start(env: &Env) -> (Vec<f32>, Vec<f32>) {
    let mut obs = vec![0.0; env.obs_dim() * env.n_agents()];
    for (i, chunk) in obs.chunks_mut(env.obs_dim()).enumerate() {
        env.obs_into(i, chunk);
    }
    let mut state = vec![0.0; env.state_dim()];
    env.state_into(&mut state);
    (obs, state)
}

#[test]
fn same_seed_same_episode_different_seeds_differ() {
    for map in MapId::ALL {
        let lay = Laydown::builtin(map, "test1").unwrap();
        let mut a = Env::new(WorldConfig::new(map), lay.clone()).unwrap();
        let mut b = Env::new(WorldConfig::new(map), lay).unwrap();
        let s1 = episode_seed(5, "test1", 0, 1);
        let s2 = episode_seed(5, "test1", 0, 2);
        a.reset(s1).unwrap();
        b.reset(s1).unwrap();
        assert_eq!(a.scenario(), b.scenario());
        assert_eq!(start(&a), start(&b));
        let actions = vec![1; a.n_agents()];
        for _ in 0..5 {
            assert_eq!(a.step(&actions), b.step(&actions));
        }
        assert_eq!(start(&a), start(&b));
        b.reset(s2).unwrap();
        a.reset(s1).unwrap();
        assert_ne!(a.scenario(), b.scenario(), "{map:?}");
        assert_ne!(start(&a).1, start(&b).1, "{map:?}");
        assert_eq!(a.episode_seed(), s1);
    }
}

#[test]
fn env_rejects_a_laydown_for_another_map() {
    let lay = Laydown::builtin(MapId::S3VsZ5, "train").unwrap();
    let e = Env::new(WorldConfig::new(MapId::O1B10VsR1), lay).unwrap_err();
    assert!(matches!(e, EnvError::MapMismatch { .. }), "{e}");
}

#[test]
fn every_builtin_resets_the_world() {
    for map in MapId::ALL {
        for name in BUILTIN_NAMES {
            let mut env =
                Env::new(WorldConfig::new(map), Laydown::builtin(map, name).unwrap()).unwrap();
            for ep in 0..200 {
                env.reset(episode_seed(1, name, 0, ep))
                    .unwrap_or_else(|e| panic!("{map:?}/{name} ep {ep}: {e}"));
                assert_eq!(
                    env.units().filter(|u| u.alive).count(),
                    map.n_agents() + map.n_enemies()
                );
            }
        }
    }
}
