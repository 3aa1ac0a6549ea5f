//! Issue 18: by default the world varies from seed to seed on every built-in laydown of every
//! map (start jitter of point-placed units, attack jitter of weapon cooldowns), every draw
//! coming from the episode seed; and the knobs that turn the variation off do.

use firmware_sim::env::{episode_seed, Env, EnvError};
use firmware_sim::laydown::{Laydown, BUILTIN_NAMES};
use firmware_sim::scripted::{Controller, Policy};
use firmware_sim::world::{MapId, WorldConfig};
use std::collections::HashSet;

const EPISODES: u64 = 100;
const MASTER: u64 = 18;

/// One played episode: the bits of every unit's start position, a hash of the whole
/// trajectory (state every step, rewards), and the bits of the final state.
struct Episode {
    start: Vec<u32>,
    trajectory: u64,
    end: Vec<u32>,
}

fn fnv(h: &mut u64, xs: &[f32]) {
    for x in xs {
        for b in x.to_bits().to_le_bytes() {
            *h ^= b as u64;
            *h = h.wrapping_mul(0x100000001b3);
        }
    }
}

/// `EPISODES` episodes of `attack-nearest` (a deterministic policy: any difference between
/// episodes comes from the world) on a built-in laydown, episode `k` from
/// `episode_seed(MASTER, name, 0, k)`.
fn play(cfg: &WorldConfig, map: MapId, name: &str) -> Vec<Episode> {
    let mut env = Env::new(cfg.clone(), Laydown::builtin(map, name).unwrap()).unwrap();
    let mut state = vec![0.0; env.state_dim()];
    let mut acts = vec![0; env.n_agents()];
    (0..EPISODES)
        .map(|k| {
            let seed = episode_seed(MASTER, name, 0, k);
            env.reset(seed).unwrap();
            let start = env
                .units()
                .flat_map(|u| [u.x.to_bits(), u.y.to_bits()])
                .collect();
            let mut ctl = Controller::new(Policy::AttackNearest, &env, seed);
            let mut h = 0xcbf2_9ce4_8422_2325u64;
            loop {
                env.state_into(&mut state);
                fnv(&mut h, &state);
                ctl.act(&env, &mut acts);
                let out = env.step(&acts);
                fnv(&mut h, &[out.reward]);
                if out.terminated {
                    break;
                }
            }
            env.state_into(&mut state);
            let end = state.iter().map(|x| x.to_bits()).collect();
            Episode {
                start,
                trajectory: h,
                end,
            }
        })
        .collect()
}

fn distinct<T: std::hash::Hash + Eq>(xs: impl Iterator<Item = T>) -> usize {
    xs.collect::<HashSet<_>>().len()
}

#[test]
fn every_builtin_laydown_varies_from_seed_to_seed_by_default() {
    for map in MapId::ALL {
        let cfg = WorldConfig::new(map);
        assert!(cfg.attack_jitter && cfg.start_jitter.is_none());
        for name in BUILTIN_NAMES {
            let eps = play(&cfg, map, name);
            // Every laydown has point-placed units, whose start jitter is continuous: all
            // 100 starts differ, and so do the trajectories and (nearly all) final states.
            let starts = distinct(eps.iter().map(|e| &e.start));
            let trajectories = distinct(eps.iter().map(|e| e.trajectory));
            let ends = distinct(eps.iter().map(|e| &e.end));
            eprintln!(
                "{}/{name}: distinct of {EPISODES}: {starts} starts, {trajectories} trajectories, {ends} final states",
                map.name()
            );
            assert_eq!(starts, EPISODES as usize, "{}/{name}", map.name());
            assert_eq!(trajectories, EPISODES as usize, "{}/{name}", map.name());
            assert!(
                ends > EPISODES as usize / 2,
                "{}/{name}: {ends} final states",
                map.name()
            );
        }
    }
}

/// The built-in laydowns without any random placement: one start without start jitter.
const FIXED: [&str; 3] = ["train", "test2", "test3"];

#[test]
fn each_jitter_alone_varies_the_fixed_starts_of_3s_vs_5z() {
    let map = MapId::S3VsZ5;
    for name in FIXED {
        // Attack jitter alone: one start, many different fights.
        let mut cfg = WorldConfig::new(map);
        cfg.start_jitter = Some(0.0);
        let eps = play(&cfg, map, name);
        assert_eq!(distinct(eps.iter().map(|e| &e.start)), 1, "{name}");
        let t = distinct(eps.iter().map(|e| e.trajectory));
        eprintln!("3s_vs_5z/{name}: attack jitter alone gives {t} distinct trajectories");
        assert!(t > EPISODES as usize / 2, "{name}: {t} trajectories");
        // Start jitter alone: every start differs.
        let mut cfg = WorldConfig::new(map);
        cfg.attack_jitter = false;
        let eps = play(&cfg, map, name);
        assert_eq!(distinct(eps.iter().map(|e| &e.start)), EPISODES as usize);
    }
}

#[test]
fn the_exact_config_replays_one_episode_from_a_fixed_start() {
    // WorldConfig::exact is the world before issue 18: a fixed start is one episode.
    let map = MapId::S3VsZ5;
    for name in FIXED {
        let eps = play(&WorldConfig::exact(map), map, name);
        assert_eq!(distinct(eps.iter().map(|e| &e.start)), 1, "{name}");
        assert_eq!(distinct(eps.iter().map(|e| e.trajectory)), 1, "{name}");
    }
    // Random laydowns still vary without the jitters (their placements are random).
    for (m, name) in [(MapId::O1B10VsR1, "train"), (MapId::S3VsZ5, "test1")] {
        let eps = play(&WorldConfig::exact(m), m, name);
        assert_eq!(distinct(eps.iter().map(|e| &e.start)), EPISODES as usize);
    }
}

#[test]
fn same_seed_same_jittered_episode() {
    for map in MapId::ALL {
        let cfg = WorldConfig::new(map);
        let a = play(&cfg, map, "train");
        let b = play(&cfg, map, "train");
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(
                (&x.start, x.trajectory, &x.end),
                (&y.start, y.trajectory, &y.end)
            );
        }
    }
}

#[test]
fn env_rejects_a_bad_start_jitter_override() {
    for r in [-0.1, f32::NAN, f32::INFINITY] {
        let mut cfg = WorldConfig::new(MapId::S3VsZ5);
        cfg.start_jitter = Some(r);
        let e = Env::new(cfg, Laydown::builtin(MapId::S3VsZ5, "train").unwrap()).unwrap_err();
        assert!(matches!(e, EnvError::StartJitter(_)), "{e}");
    }
}

#[test]
fn world_configs_serialized_before_issue_18_still_load() {
    // The `world` of an earlier shipped models/1o_10b_vs_1r/run.json (commit b246499, written
    // before start_jitter existed, with the attack jitter off as it then was by default).
    let old = r#"{
        "map": "1o_10b_vs_1r", "bane_damage": "16", "sight": 9.0, "shoot_range": 6.0,
        "obs_all_health": true, "obs_own_health": true, "reaper_cliff_jump": true,
        "attack_jitter": false, "overlord_attack": "keep_order", "acquire_slack": 1.0,
        "leash": 6.0, "attack_move_scan": 5.0, "smac_abs_reward": true,
        "stats_version": "sc2_4_10"
    }"#;
    let cfg: WorldConfig = serde_json::from_str(old).unwrap();
    assert!(!cfg.attack_jitter);
    assert_eq!(cfg.start_jitter, None);
    let mut want = WorldConfig::new(MapId::O1B10VsR1);
    want.attack_jitter = false;
    assert_eq!(cfg, want);
    // And today's configs round-trip, the override included.
    let mut now = WorldConfig::hard(MapId::S3VsZ5);
    now.start_jitter = Some(0.25);
    let back: WorldConfig = serde_json::from_str(&serde_json::to_string(&now).unwrap()).unwrap();
    assert_eq!(back, now);
    assert!(WorldConfig::hard(MapId::S3VsZ5).attack_jitter);
}
