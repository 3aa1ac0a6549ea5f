//! Shared helpers of the `world_*` integration tests: hand-built scenarios (laydowns are
//! another module's job), random valid actions from a named seed, and a bit-exact hash.
#![allow(dead_code)]

use firmware_sim::world::{EnemyPolicy, MapId, Scenario, Side, Spawn, UnitKind, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A spawn.
pub fn sp(kind: UnitKind, side: Side, x: f32, y: f32) -> Spawn {
    Spawn { kind, side, x, y }
}

/// A random free point for a ground unit of `map` (any point for air units).
pub fn free_point(map: MapId, rng: &mut ChaCha8Rng, air: bool) -> (f32, f32) {
    let t = map.terrain();
    loop {
        let (x, y) = (
            rng.random_range(0.5..31.5f32),
            rng.random_range(0.5..31.5f32),
        );
        if air || !t.blocked_at(x, y) {
            return (x, y);
        }
    }
}

/// A random scenario with the map's roster at random free points.
pub fn random_scenario(map: MapId, rng: &mut ChaCha8Rng) -> Scenario {
    let mut spawns = Vec::new();
    for (side, roster) in [(Side::Ally, map.allies()), (Side::Enemy, map.enemies())] {
        for &(kind, n) in roster {
            for _ in 0..n {
                let (x, y) = free_point(map, rng, kind == UnitKind::Overlord);
                spawns.push(sp(kind, side, x, y));
            }
        }
    }
    let enemy_policy = match map {
        MapId::S3VsZ5 => EnemyPolicy::AttackMove { x: 9.0, y: 16.0 },
        _ => EnemyPolicy::Guard,
    };
    Scenario {
        spawns,
        enemy_policy,
    }
}

/// The map's training-like fixed scenario used by benches and determinism tests.
pub fn fixed_scenario(map: MapId) -> Scenario {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    match map {
        MapId::S3VsZ5 => Scenario {
            spawns: vec![
                sp(UnitKind::Stalker, Side::Ally, 8.4, 15.4),
                sp(UnitKind::Stalker, Side::Ally, 9.7, 15.4),
                sp(UnitKind::Stalker, Side::Ally, 8.4, 16.7),
                sp(UnitKind::Zealot, Side::Enemy, 22.4, 15.4),
                sp(UnitKind::Zealot, Side::Enemy, 23.5, 15.4),
                sp(UnitKind::Zealot, Side::Enemy, 24.6, 15.4),
                sp(UnitKind::Zealot, Side::Enemy, 22.4, 16.5),
                sp(UnitKind::Zealot, Side::Enemy, 23.5, 16.5),
            ],
            enemy_policy: EnemyPolicy::AttackMove { x: 9.0, y: 16.0 },
        },
        _ => random_scenario(map, &mut rng),
    }
}

/// Pick a uniformly random available action for every agent into `actions`.
pub fn random_actions(w: &World, rng: &mut ChaCha8Rng, mask: &mut [bool], actions: &mut [usize]) {
    for (a, act) in actions.iter_mut().enumerate() {
        w.avail_actions_into(a, mask);
        let n = mask.iter().filter(|m| **m).count();
        let mut k = rng.random_range(0..n);
        for (i, m) in mask.iter().enumerate() {
            if *m {
                if k == 0 {
                    *act = i;
                    break;
                }
                k -= 1;
            }
        }
    }
}

/// FNV-1a over the bits of a float slice, chained.
pub fn fnv(h: &mut u64, xs: &[f32]) {
    for x in xs {
        for b in x.to_bits().to_le_bytes() {
            *h ^= b as u64;
            *h = h.wrapping_mul(0x100000001b3);
        }
    }
}

/// Positions of all alive ground units that ignore no terrain lie in free cells.
pub fn assert_ground_free(w: &World, reapers_jump: bool) {
    for (i, u) in w.units().enumerate() {
        if !u.alive || u.air || (u.kind == UnitKind::Reaper && reapers_jump) {
            continue;
        }
        assert!(
            !w.terrain().blocked_at(u.x, u.y),
            "unit {i} ({:?}) at ({}, {}) in a blocked cell at step {}",
            u.kind,
            u.x,
            u.y,
            w.episode_step()
        );
    }
}
