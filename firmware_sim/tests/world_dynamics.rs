//! Physics sanity facts of `docs/WORLD.md` ("Units", "Step dynamics"), measured in the simulator.

mod world_common;

use firmware_sim::world::{
    BaneDamage, EnemyPolicy, MapId, Scenario, Side, UnitKind, World, WorldConfig,
};
use world_common::*;

/// 1o_10b: `n` banelings on a ring of radius 1.1 around the roach at (16,16); the rest parked
/// far away (x >= 24, after the ring banelings in agent order); overlord at (3,3).
fn ring(n: usize) -> Scenario {
    let mut spawns = vec![sp(UnitKind::Overlord, Side::Ally, 3.0, 3.0)];
    for k in 0..10 {
        let (x, y) = if k < n {
            let a = k as f32 / n as f32 * std::f32::consts::TAU;
            (16.0 + 1.1 * a.cos(), 16.0 + 1.1 * a.sin())
        } else {
            (24.0 + 0.8 * k as f32, 30.0)
        };
        spawns.push(sp(UnitKind::Baneling, Side::Ally, x, y));
    }
    spawns.push(sp(UnitKind::Roach, Side::Enemy, 16.0, 16.0));
    Scenario {
        spawns,
        enemy_policy: EnemyPolicy::Guard,
    }
}

/// Ring banelings attack, the others stop; returns the roach after one step.
fn blow(n: usize, dmg: BaneDamage) -> (f32, bool, World) {
    let mut cfg = WorldConfig::new(MapId::O1B10VsR1);
    cfg.bane_damage = dmg;
    let mut w = World::new(cfg);
    w.reset(&ring(n), 0).unwrap();
    let mut acts = vec![1; 11];
    for (a, u) in w.units().take(10).enumerate() {
        if u.y < 25.0 {
            acts[a] = 6;
        }
    }
    assert_eq!(acts.iter().filter(|a| **a == 6).count(), n);
    let out = w.step(&acts);
    let r = w.unit(11);
    (r.hp, out.info.won, w)
}

#[test]
fn ten_banelings_kill_the_roach_nine_do_not() {
    let (hp, won, w) = blow(10, BaneDamage::V16);
    assert_eq!(hp, 0.0);
    assert!(won && w.terminated());
    let (hp, won, _) = blow(9, BaneDamage::V16);
    assert!(!won);
    // 145 - 9 * 15 = 10, plus under a step of regeneration.
    assert!((10.0..10.3).contains(&hp), "hp {hp}");
}

#[test]
fn eight_banelings_suffice_at_damage_20() {
    let (_, won, _) = blow(8, BaneDamage::V20);
    assert!(won);
    let (hp, won, _) = blow(7, BaneDamage::V20);
    assert!(!won && hp > 0.0);
}

/// 3s_vs_5z with the zealots made passive (no acquisition, no retaliation), so that a stalker
/// ordered to attack stands and fires.
fn passive_zealots(attack_jitter: bool) -> WorldConfig {
    let mut cfg = WorldConfig::new(MapId::S3VsZ5);
    cfg.acquire_slack = -100.0;
    cfg.leash = -100.0;
    cfg.attack_jitter = attack_jitter;
    cfg
}

/// Stalker agent 1 at (5, 16) and zealot 0 at 5.9 from it (within shoot range 6); the other
/// units far apart.
fn duel() -> Scenario {
    Scenario {
        spawns: vec![
            sp(UnitKind::Stalker, Side::Ally, 5.0, 16.0),
            sp(UnitKind::Stalker, Side::Ally, 5.0, 3.0),
            sp(UnitKind::Stalker, Side::Ally, 5.0, 29.0),
            sp(UnitKind::Zealot, Side::Enemy, 10.9, 16.0),
            sp(UnitKind::Zealot, Side::Enemy, 28.0, 3.0),
            sp(UnitKind::Zealot, Side::Enemy, 28.0, 10.0),
            sp(UnitKind::Zealot, Side::Enemy, 28.0, 22.0),
            sp(UnitKind::Zealot, Side::Enemy, 28.0, 29.0),
        ],
        enemy_policy: EnemyPolicy::Guard,
    }
}

#[test]
fn stalker_kills_zealot_in_13_shots() {
    // Exact weapon periods (attack jitter off): this checks the period itself.
    let mut w = World::new(passive_zealots(false));
    w.reset(&duel(), 0).unwrap();
    // Agents sort by (x, y): the stalker at (5, 16) is agent 1.
    assert_eq!(w.unit(1).y, 16.0);
    let acts = [1, 6, 1];
    let (mut shots, mut prev) = (0, 150.0);
    let mut shot_loops = Vec::new();
    while w.unit(3).alive {
        w.step(&acts);
        let z = w.unit(3);
        let now = z.hp + z.shield;
        if now < prev {
            shots += 1;
            shot_loops.push(w.game_loop());
        }
        prev = now;
        assert_eq!(
            (w.unit(1).x, w.unit(1).y),
            (5.0, 16.0),
            "stalker stands and fires"
        );
        assert!(w.episode_step() < 100);
    }
    assert_eq!(shots, 13);
    // One shot per 30 loops (period 1.87 s = 29.92 loops): 12 gaps of 30 after loop 0.
    assert_eq!(w.game_loop().div_ceil(8), (12 * 30 + 1u64).div_ceil(8));
}

#[test]
fn roach_moves_1_125_and_baneling_1_25_cells_per_step() {
    let mut w = World::new(WorldConfig::new(MapId::O1R2VsR4));
    let sc = Scenario {
        spawns: vec![
            sp(UnitKind::Overlord, Side::Ally, 28.0, 28.0),
            sp(UnitKind::Roach, Side::Ally, 3.0, 10.0),
            sp(UnitKind::Roach, Side::Ally, 3.0, 20.0),
            sp(UnitKind::Reaper, Side::Enemy, 28.0, 3.0),
            sp(UnitKind::Reaper, Side::Enemy, 29.0, 3.0),
            sp(UnitKind::Reaper, Side::Enemy, 28.0, 4.0),
            sp(UnitKind::Reaper, Side::Enemy, 29.0, 4.0),
        ],
        enemy_policy: EnemyPolicy::Guard,
    };
    w.reset(&sc, 0).unwrap();
    w.step(&[1, 2, 1]);
    let r = w.unit(1);
    assert_eq!(r.x, 3.0);
    assert!((r.y - 11.125).abs() < 1e-5, "y {}", r.y);
    // Overlord: 0.4687 / 2 per step.
    w.step(&[5, 1, 1]);
    assert!((w.unit(0).x - (28.0 - 0.23435)).abs() < 1e-5);

    let mut w = World::new(WorldConfig::new(MapId::O1B10VsR1));
    w.reset(&ring(0), 0).unwrap();
    let x0 = w.unit(0).x;
    let mut acts = vec![1; 11];
    acts[0] = 5; // west
    w.step(&acts);
    assert!((x0 - w.unit(0).x - 1.25).abs() < 1e-5);
}

#[test]
fn roach_kills_a_baneling_in_two_shots_16_loops_apart() {
    // Exact weapon periods (attack jitter off): this checks the period itself.
    let mut w = World::new(WorldConfig::exact(MapId::O1B10VsR1));
    // Baneling 0 at 2.5 from the roach (inside its guard acquisition and weapon reach, and
    // inside the death-explosion radius 2.2 + 0.625).
    let mut sc = ring(0);
    sc.spawns[1] = sp(UnitKind::Baneling, Side::Ally, 13.5, 16.0);
    w.reset(&sc, 0).unwrap();
    let acts = vec![1; 11];
    w.step(&acts); // loops 0..8: first shot at loop 0
    let b = w.unit(0);
    // 30 - 16, plus 8 loops of regeneration (0.2734 / 16 per loop).
    assert!(b.alive && (14.0..14.2).contains(&b.hp), "hp {}", b.hp);
    assert_eq!(w.unit(11).target, Some(0));
    w.step(&acts); // loops 8..16: cooling down
    assert!(w.unit(0).alive);
    w.step(&acts); // loop 16: second shot
    assert!(!w.unit(0).alive);
    // Its death explosion hit the roach for 15 (then a few loops of regeneration).
    let r = w.unit(11);
    assert!((130.0..130.2).contains(&r.hp), "roach hp {}", r.hp);
}

#[test]
fn overlord_flies_across_the_pit() {
    let mut w = World::new(WorldConfig::new(MapId::O1R2VsR4));
    let sc = Scenario {
        spawns: vec![
            sp(UnitKind::Overlord, Side::Ally, 14.0, 16.0),
            sp(UnitKind::Roach, Side::Ally, 3.0, 10.0),
            sp(UnitKind::Roach, Side::Ally, 3.0, 20.0),
            sp(UnitKind::Reaper, Side::Enemy, 28.0, 3.0),
            sp(UnitKind::Reaper, Side::Enemy, 29.0, 3.0),
            sp(UnitKind::Reaper, Side::Enemy, 28.0, 4.0),
            sp(UnitKind::Reaper, Side::Enemy, 29.0, 4.0),
        ],
        enemy_policy: EnemyPolicy::Guard,
    };
    w.reset(&sc, 0).unwrap();
    assert!(w.terrain().blocked_at(14.0, 16.0), "starts over the pit");
    let mut xs = vec![w.unit(0).x];
    while !w.terminated() {
        w.step(&[4, 1, 1]);
        xs.push(w.unit(0).x);
    }
    let last = *xs.last().unwrap();
    assert!(
        last > 25.0 && !w.terrain().blocked_at(last, 16.0),
        "x {last}"
    );
    assert!(xs.windows(2).all(|p| p[1] > p[0]));
}

#[test]
fn ground_units_route_around_pillars_to_their_target() {
    // A baneling south of a pillar (x 13-16, y 9-10) attacks the roach standing north of it:
    // it must go around and explode. The roach is made passive (no acquisition) so that it
    // does not shoot the baneling first.
    let mut cfg = WorldConfig::new(MapId::O1B10VsR1);
    cfg.acquire_slack = -100.0;
    let mut w = World::new(cfg);
    let mut sc = ring(0);
    sc.spawns[1] = sp(UnitKind::Baneling, Side::Ally, 14.5, 7.0);
    let last = sc.spawns.len() - 1;
    sc.spawns[last] = sp(UnitKind::Roach, Side::Enemy, 14.5, 12.5);
    w.reset(&sc, 0).unwrap();
    let mut acts = vec![1; 11];
    acts[0] = 6;
    for _ in 0..10 {
        if !w.unit(0).alive {
            break;
        }
        w.step(&acts);
        assert_ground_free(&w, true);
    }
    assert!(!w.unit(0).alive, "baneling reached the roach");
    assert!((130.0..130.5).contains(&w.unit(11).hp));
}

/// Game loops at which stalker agent 1 fires at zealot 0 in the duel until the zealot dies,
/// read off the weapon cooldown at the end of every env step: a cooldown `c > 0` at the end
/// of the step ending at loop `8m` means the next shot comes at loop `8m + ceil(c)`.
fn duel_shot_loops(attack_jitter: bool, world_seed: u64) -> Vec<u64> {
    let mut w = World::new(passive_zealots(attack_jitter));
    w.reset(&duel(), world_seed).unwrap();
    let mut shots = vec![0u64]; // the cooldown starts at 0: the first shot is at loop 0
    while w.unit(3).alive {
        w.step(&[1, 6, 1]);
        let c = w.unit(1).cooldown;
        if c > 0.0 && w.unit(3).alive {
            let next = w.game_loop() + c.ceil() as u64;
            if *shots.last().unwrap() != next {
                shots.push(next);
            }
        }
        assert!(w.episode_step() < 100);
    }
    shots
}

#[test]
fn attack_jitter_delays_every_shot_by_0_1_or_2_loops() {
    // Without jitter: 13 shots, one every 30 loops (period 29.92 loops).
    let exact = duel_shot_loops(false, 0);
    assert_eq!(exact.len(), 13, "{exact:?}");
    assert!(exact.windows(2).all(|p| p[1] - p[0] == 30), "{exact:?}");
    // With jitter (the default): each gap is 30 + U{0, 1, 2}, from the world's seed.
    assert!(WorldConfig::new(MapId::S3VsZ5).attack_jitter);
    let mut counts = [0usize; 3];
    let mut kill_loops = std::collections::HashSet::new();
    for seed in 0..40 {
        let shots = duel_shot_loops(true, seed);
        assert_eq!(shots.len(), 13, "seed {seed}: {shots:?}");
        for p in shots.windows(2) {
            let extra = p[1] - p[0] - 30;
            assert!(extra <= 2, "seed {seed}: gap {} in {shots:?}", p[1] - p[0]);
            counts[extra as usize] += 1;
        }
        kill_loops.insert(*shots.last().unwrap());
        // Same world seed, same delays.
        assert_eq!(shots, duel_shot_loops(true, seed));
    }
    // 480 gaps, 160 expected per value: chi-square with df = 2, P(> 13.8) = 0.001.
    let chi: f64 = counts
        .iter()
        .map(|&c| (c as f64 - 160.0).powi(2) / 160.0)
        .sum();
    assert!(chi < 13.8, "extra-loop counts {counts:?}, chi2 {chi}");
    assert!(kill_loops.len() >= 5, "kill loops {kill_loops:?}");
}
