//! Whole episodes: determinism, terrain invariants over long random rollouts, reward bounds,
//! termination and info.

mod world_common;

use firmware_sim::world::{EnemyPolicy, MapId, Scenario, Side, UnitKind, World, WorldConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use world_common::*;

/// Run `steps` env steps of random valid play (resetting to `sc` with seeds 0, 1, ... on
/// termination) and hash every obs, state, avail mask and reward.
fn rollout_hash(cfg: WorldConfig, sc: &Scenario, action_seed: u64, steps: usize) -> u64 {
    let mut w = World::new(cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(action_seed);
    let (na, nact) = (w.n_agents(), w.n_actions());
    let (mut obs, mut state) = (vec![0.0; w.obs_dim()], vec![0.0; w.state_dim()]);
    let mut mask = vec![false; nact];
    let mut acts = vec![0; na];
    let mut h = 0xcbf29ce484222325u64;
    let mut ep = 0;
    w.reset(sc, ep).unwrap();
    for _ in 0..steps {
        if w.terminated() {
            ep += 1;
            w.reset(sc, ep).unwrap();
        }
        for a in 0..na {
            w.obs_into(a, &mut obs);
            fnv(&mut h, &obs);
        }
        w.state_into(&mut state);
        fnv(&mut h, &state);
        random_actions(&w, &mut rng, &mut mask, &mut acts);
        let out = w.step(&acts);
        fnv(&mut h, &[out.reward, f32::from(u8::from(out.terminated))]);
    }
    h
}

#[test]
fn same_inputs_give_identical_hashes() {
    for map in MapId::ALL {
        let mut cfg = WorldConfig::new(map);
        cfg.attack_jitter = true; // exercise the seeded RNG too
        let sc = fixed_scenario(map);
        let a = rollout_hash(cfg.clone(), &sc, 5, 1000);
        let b = rollout_hash(cfg.clone(), &sc, 5, 1000);
        assert_eq!(a, b, "{}", map.name());
        let c = rollout_hash(cfg, &sc, 6, 1000);
        assert_ne!(a, c, "{}: other actions, other trajectory", map.name());
    }
}

#[test]
fn no_ground_unit_ever_stands_in_a_blocked_cell() {
    for map in [MapId::O1B10VsR1, MapId::O1R2VsR4] {
        for jump in [true, false] {
            for policy in [EnemyPolicy::Guard, EnemyPolicy::Hunt] {
                let mut cfg = WorldConfig::new(map);
                cfg.reaper_cliff_jump = jump;
                let mut w = World::new(cfg);
                let mut rng = ChaCha8Rng::seed_from_u64(99);
                let mut mask = vec![false; w.n_actions()];
                let mut acts = vec![0; w.n_agents()];
                let mut steps = 0;
                for ep in 0..60 {
                    let mut sc = random_scenario(map, &mut rng);
                    sc.enemy_policy = policy;
                    w.reset(&sc, ep).unwrap();
                    assert_ground_free(&w, jump);
                    while !w.terminated() {
                        random_actions(&w, &mut rng, &mut mask, &mut acts);
                        w.step(&acts);
                        assert_ground_free(&w, jump);
                        steps += 1;
                    }
                }
                assert!(steps > 1000);
            }
        }
    }
}

/// Returns of `episodes` random-play episodes.
fn random_returns(cfg: WorldConfig, episodes: u64, seed: u64) -> Vec<f32> {
    let map = cfg.map;
    let mut w = World::new(cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut mask = vec![false; w.n_actions()];
    let mut acts = vec![0; w.n_agents()];
    (0..episodes)
        .map(|ep| {
            w.reset(&random_scenario(map, &mut rng), ep).unwrap();
            let mut ret = 0.0;
            while !w.terminated() {
                random_actions(&w, &mut rng, &mut mask, &mut acts);
                let out = w.step(&acts);
                assert!(out.reward >= 0.0 || !w.config().smac_abs_reward);
                ret += out.reward;
            }
            ret
        })
        .collect()
}

#[test]
fn signed_reward_returns_never_exceed_20() {
    for map in MapId::ALL {
        let mut cfg = WorldConfig::new(map);
        cfg.smac_abs_reward = false;
        let rets = random_returns(cfg, 200, 1);
        let max = rets.iter().cloned().fold(f32::MIN, f32::max);
        assert!(max <= 20.0 + 1e-3, "{}: {max}", map.name());
    }
}

#[test]
fn abs_reward_returns_stay_near_20() {
    // With SMAC's abs() quirk, enemy regeneration between hits counts as positive reward, so a
    // return can exceed 20 by the regenerated amount (bounded here generously).
    for map in MapId::ALL {
        let rets = random_returns(WorldConfig::new(map), 200, 2);
        let max = rets.iter().cloned().fold(f32::MIN, f32::max);
        eprintln!("{}: max random-play return with abs() {max}", map.name());
        assert!(max <= 21.0, "{}: {max}", map.name());
        assert!(rets.iter().all(|r| *r >= 0.0));
    }
}

/// 1o_10b: all ten banelings around the roach at (16,16), overlord far away.
fn instant_kill() -> Scenario {
    let mut spawns = vec![sp(UnitKind::Overlord, Side::Ally, 3.0, 3.0)];
    for k in 0..10 {
        let a = k as f32 / 10.0 * std::f32::consts::TAU;
        spawns.push(sp(
            UnitKind::Baneling,
            Side::Ally,
            16.0 + 1.1 * a.cos(),
            16.0 + 1.1 * a.sin(),
        ));
    }
    spawns.push(sp(UnitKind::Roach, Side::Enemy, 16.0, 16.0));
    Scenario {
        spawns,
        enemy_policy: EnemyPolicy::Guard,
    }
}

#[test]
fn scripted_win_returns_exactly_20_with_win_info() {
    let mut w = World::new(WorldConfig::new(MapId::O1B10VsR1));
    w.reset(&instant_kill(), 0).unwrap();
    let mut acts = vec![6; 11];
    acts[10] = 1; // overlord stops
    let out = w.step(&acts);
    assert!((out.reward - 20.0).abs() < 1e-4, "reward {}", out.reward);
    assert!(out.terminated && out.info.won && !out.info.timeout);
    assert_eq!((out.info.dead_allies, out.info.dead_enemies), (10, 1));
    // Stepping a finished episode changes nothing.
    let again = w.step(&[0; 11]);
    assert_eq!((again.reward, again.terminated), (0.0, true));
    assert_eq!(w.episode_step(), 1);
}

#[test]
fn standing_still_on_1o_times_out_at_the_limit() {
    for map in [MapId::O1B10VsR1, MapId::O1R2VsR4] {
        let mut w = World::new(WorldConfig::new(map));
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        // Keep every ground ally out of the guard's reach: allies far from the enemies.
        let sc = loop {
            let sc = random_scenario(map, &mut rng);
            let e: Vec<_> = sc.spawns.iter().filter(|s| s.side == Side::Enemy).collect();
            let far = sc.spawns.iter().filter(|s| s.side == Side::Ally).all(|a| {
                e.iter()
                    .all(|e| ((a.x - e.x).powi(2) + (a.y - e.y).powi(2)).sqrt() > 8.0)
            });
            if far {
                break sc;
            }
        };
        w.reset(&sc, 0).unwrap();
        let acts = vec![1; w.n_agents()];
        let mut last = None;
        for k in 0..map.limit() {
            let out = w.step(&acts);
            assert_eq!(out.terminated, k + 1 == map.limit());
            assert_eq!(out.reward, 0.0);
            last = Some(out);
        }
        let info = last.unwrap().info;
        assert!(info.timeout && !info.won);
        assert_eq!((info.dead_allies, info.dead_enemies), (0, 0));
    }
}

#[test]
fn idle_stalkers_lose_to_attack_moving_zealots() {
    let mut w = World::new(WorldConfig::new(MapId::S3VsZ5));
    w.reset(&fixed_scenario(MapId::S3VsZ5), 0).unwrap();
    let mut ret = 0.0;
    let out = loop {
        let out = w.step(&[1, 1, 1]);
        ret += out.reward;
        if out.terminated {
            break out;
        }
    };
    assert!(!out.info.won && !out.info.timeout);
    assert_eq!(out.info.dead_allies, 3);
    assert!(w.episode_step() < 250);
    // Zealot shields regenerate while nobody hits them: no damage, so no reward at all.
    assert_eq!(ret, 0.0);
}

#[test]
fn focus_fire_stalker_returns_are_at_most_20() {
    // Scripted: every stalker attacks the lowest-index attackable zealot, else moves west
    // (kiting away), else stops. Signed reward so that the bound is exact.
    let mut cfg = WorldConfig::new(MapId::S3VsZ5);
    cfg.smac_abs_reward = false;
    let mut w = World::new(cfg);
    let mut mask = vec![false; w.n_actions()];
    let mut wins = 0;
    for ep in 0..5 {
        w.reset(&fixed_scenario(MapId::S3VsZ5), ep).unwrap();
        let mut ret = 0.0;
        loop {
            let mut acts = [0usize; 3];
            for (a, act) in acts.iter_mut().enumerate() {
                w.avail_actions_into(a, &mut mask);
                *act = (6..11)
                    .find(|&k| mask[k])
                    .unwrap_or(if mask[1] { 1 } else { 0 });
            }
            let out = w.step(&acts);
            ret += out.reward;
            if out.terminated {
                wins += usize::from(out.info.won);
                break;
            }
        }
        assert!(ret <= 20.0 + 1e-3, "return {ret}");
        assert!(ret > 0.0);
    }
    eprintln!("focus fire wins {wins}/5");
}
