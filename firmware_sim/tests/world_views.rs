//! Dimensions, observation/state layouts, masks, visibility, egocentric state and the COP
//! merge layout of the world.

mod world_common;

use firmware_sim::world::{
    EgoField, EgoUnit, EnemyPolicy, MapId, Scenario, Side, UnitKind, World, WorldConfig, WorldError,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use world_common::*;

#[test]
fn default_dims_match_smac() {
    let want = [
        (MapId::O1B10VsR1, 11, 1, 7, 84, 148, 71),
        (MapId::O1R2VsR4, 3, 4, 10, 49, 68, 38),
        (MapId::S3VsZ5, 3, 5, 11, 48, 68, 35),
    ];
    for (map, na, ne, nact, obs, state, ego) in want {
        let w = World::new(WorldConfig::new(map));
        assert_eq!(
            (
                w.n_agents(),
                w.n_enemies(),
                w.n_actions(),
                w.obs_dim(),
                w.state_dim(),
                w.ego_state_dim()
            ),
            (na, ne, nact, obs, state, ego),
            "{}",
            map.name()
        );
        // Ego state is the state without the last-action block.
        assert_eq!(w.state_dim() - w.ego_state_dim(), na * nact);
    }
}

#[test]
fn hard_preset_dims_match_world_notes() {
    // docs/WORLD.md, "Dimensions": 73 / 43 / 34 (other units' health features off, own
    // health kept).
    for (map, obs) in [
        (MapId::O1B10VsR1, 73),
        (MapId::O1R2VsR4, 43),
        (MapId::S3VsZ5, 34),
    ] {
        let cfg = WorldConfig::hard(map);
        assert_eq!(
            (cfg.sight, cfg.shoot_range, cfg.obs_all_health),
            (2.0, 2.0, false)
        );
        let w = World::new(cfg);
        assert_eq!(w.obs_dim(), obs, "{}", map.name());
        assert_eq!(w.state_dim(), World::new(WorldConfig::new(map)).state_dim());
    }
}

#[test]
fn roster_mismatch_and_out_of_bounds_are_errors() {
    let mut w = World::new(WorldConfig::new(MapId::S3VsZ5));
    let mut sc = fixed_scenario(MapId::S3VsZ5);
    sc.spawns.pop();
    assert!(matches!(w.reset(&sc, 0), Err(WorldError::Roster { .. })));
    let mut sc = fixed_scenario(MapId::S3VsZ5);
    sc.spawns[0].kind = UnitKind::Zealot;
    assert!(matches!(w.reset(&sc, 0), Err(WorldError::Roster { .. })));
    let mut sc = fixed_scenario(MapId::S3VsZ5);
    sc.spawns[2].x = 32.0;
    assert!(matches!(
        w.reset(&sc, 0),
        Err(WorldError::OutOfBounds { index: 2, .. })
    ));
    // Before any successful reset the world is terminated and every obs is zero.
    assert!(w.terminated());
    let mut o = vec![1.0; w.obs_dim()];
    w.obs_into(0, &mut o);
    assert!(o.iter().all(|x| *x == 0.0));
}

#[test]
fn agents_are_sorted_by_type_then_position() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for map in [MapId::O1B10VsR1, MapId::O1R2VsR4] {
        let mut sc = random_scenario(map, &mut rng);
        sc.spawns.reverse();
        let mut w = World::new(WorldConfig::new(map));
        w.reset(&sc, 1).unwrap();
        let kinds: Vec<UnitKind> = w.units().take(w.n_agents()).map(|u| u.kind).collect();
        match map {
            MapId::O1B10VsR1 => {
                assert!(kinds[..10].iter().all(|k| *k == UnitKind::Baneling));
                assert_eq!(kinds[10], UnitKind::Overlord);
                let xs: Vec<f32> = w.units().take(10).map(|u| u.x).collect();
                // Sorted by x before separation; separation moves units by < 0.75.
                for p in xs.windows(2) {
                    assert!(p[0] <= p[1] + 0.75, "{xs:?}");
                }
            }
            _ => assert_eq!(
                kinds,
                [UnitKind::Overlord, UnitKind::Roach, UnitKind::Roach]
            ),
        }
    }
}

/// 1o_10b scenario: roach at (16,16); banelings at the given offsets; overlord at (3, 3);
/// banelings beyond the list parked at the top strip (x >= 24, so listed banelings sorted by
/// x come first in agent order).
fn bane_scene(offsets: &[(f32, f32)]) -> Scenario {
    let mut spawns = vec![sp(UnitKind::Overlord, Side::Ally, 3.0, 3.0)];
    for k in 0..10 {
        let (x, y) = offsets
            .get(k)
            .map(|(dx, dy)| (16.0 + dx, 16.0 + dy))
            .unwrap_or((24.0 + 0.8 * k as f32, 30.0));
        spawns.push(sp(UnitKind::Baneling, Side::Ally, x, y));
    }
    spawns.push(sp(UnitKind::Roach, Side::Enemy, 16.0, 16.0));
    Scenario {
        spawns,
        enemy_policy: EnemyPolicy::Guard,
    }
}

#[test]
fn obs_state_layout_on_1o_10b() {
    let mut w = World::new(WorldConfig::new(MapId::O1B10VsR1));
    // Baneling 0 at (13,16): 3 west of the roach; the rest parked far away.
    w.reset(&bane_scene(&[(-3.0, 0.0)]), 0).unwrap();
    let b0 = w.unit(0);
    assert_eq!((b0.x, b0.y), (13.0, 16.0));
    let mut o = vec![0.0; w.obs_dim()];
    w.obs_into(0, &mut o);
    // move bits: N S E W all free around (13,16).
    assert_eq!(&o[..4], &[1.0, 1.0, 1.0, 1.0]);
    // enemy block: attackable, dist/9, dx/9, dy/9, health, type [1,0].
    let e = &o[4..11];
    assert_eq!(e[0], 1.0);
    assert!((e[1] - 3.0 / 9.0).abs() < 1e-6 && (e[2] - 3.0 / 9.0).abs() < 1e-6 && e[3] == 0.0);
    assert_eq!(&e[4..], &[1.0, 1.0, 0.0]);
    // own feats: health 1, baneling type [0,1].
    assert_eq!(&o[81..], &[1.0, 0.0, 1.0]);
    // Overlord (agent 10) at (3,3) is 13+ away from everything except nothing: enemy block 0.
    w.obs_into(10, &mut o);
    assert!(o[4..11].iter().all(|x| *x == 0.0));
    assert_eq!(&o[81..], &[1.0, 1.0, 0.0]);
    // State row of the roach: health, (x-16)/32, (y-16)/32, type [1,0].
    let mut s = vec![0.0; w.state_dim()];
    w.state_into(&mut s);
    assert_eq!(&s[66..71], &[1.0, 0.0, 0.0, 1.0, 0.0]);
    assert_eq!(&s[..6], &[1.0, 0.0, -3.0 / 32.0, 0.0, 0.0, 1.0]);
    assert!(
        s[71..].iter().all(|x| *x == 0.0),
        "no last actions at reset"
    );
    assert_eq!(w.s0(), &s[..]);
    // After one step the last-action block holds one one-hot per agent.
    let acts = vec![1; 11];
    w.step(&acts);
    w.state_into(&mut s);
    assert_eq!(s[71..].iter().sum::<f32>(), 11.0);
    assert_eq!(s[71 + 1], 1.0);
}

#[test]
fn shields_and_no_type_bits_on_3s_vs_5z() {
    let mut w = World::new(WorldConfig::new(MapId::S3VsZ5));
    w.reset(&fixed_scenario(MapId::S3VsZ5), 0).unwrap();
    let mut o = vec![0.0; w.obs_dim()];
    w.obs_into(0, &mut o);
    // own: health, shield.
    assert_eq!(&o[46..], &[1.0, 1.0]);
    // other ally blocks: visible, dist, dx, dy, health, shield.
    assert_eq!(o[34], 1.0);
    assert_eq!(&o[38..40], &[1.0, 1.0]);
    let mut s = vec![0.0; w.state_dim()];
    w.state_into(&mut s);
    assert_eq!(s[4], 1.0, "ally shield");
    assert_eq!(s[1], 0.0, "cooldown at reset");
}

#[test]
fn avail_masks() {
    let mut w = World::new(WorldConfig::new(MapId::O1B10VsR1));
    // Agent 0 at 6.11 from the roach (attack unavailable); agent 1 at (12.5, 9.5) just west
    // of the pillar cells x 13-16 at y 9; agent 2 at 5.94 from the roach (attack available).
    w.reset(&bane_scene(&[(-4.32, -4.32), (-3.5, -6.5), (4.2, 4.2)]), 0)
        .unwrap();
    let mut m = vec![false; 7];
    assert!((w.unit(0).x - 11.68).abs() < 1e-5 && (w.unit(2).x - 20.2).abs() < 1e-5);
    w.avail_actions_into(0, &mut m);
    assert!(!m[6]);
    w.avail_actions_into(2, &mut m);
    assert!(m[6]);
    w.avail_actions_into(1, &mut m);
    assert_eq!(m, [false, true, true, true, false, true, false]);
    // An unavailable action (east into the pillar) acts as stop and is counted.
    let mut acts = vec![1; 11];
    acts[1] = 4;
    w.step(&acts);
    assert_eq!(w.invalid_actions(), 1);
    assert_eq!(w.last_actions()[1], 1);
    assert_eq!((w.unit(1).x, w.unit(1).y), (12.5, 9.5));
    // Agent 2 attacks: it rolls in, explodes, and is dead: only no-op remains.
    acts[1] = 1;
    acts[2] = 6;
    for _ in 0..4 {
        w.step(&acts);
        acts[2] = if w.unit(2).alive { 6 } else { 0 };
    }
    assert!(!w.unit(2).alive);
    assert_eq!(w.invalid_actions(), 1);
    w.avail_actions_into(2, &mut m);
    assert_eq!(m, [true, false, false, false, false, false, false]);
    let mut o = vec![1.0; w.obs_dim()];
    w.obs_into(2, &mut o);
    assert!(o.iter().all(|x| *x == 0.0), "dead agent's obs is zero");
}

#[test]
fn overlord_moves_over_terrain_in_the_mask() {
    let mut w = World::new(WorldConfig::new(MapId::O1R2VsR4));
    let sc = Scenario {
        spawns: vec![
            sp(UnitKind::Overlord, Side::Ally, 6.5, 16.0),
            sp(UnitKind::Roach, Side::Ally, 6.5, 12.0),
            sp(UnitKind::Roach, Side::Ally, 3.0, 12.0),
            sp(UnitKind::Reaper, Side::Enemy, 28.0, 28.0),
            sp(UnitKind::Reaper, Side::Enemy, 29.0, 28.0),
            sp(UnitKind::Reaper, Side::Enemy, 28.0, 29.0),
            sp(UnitKind::Reaper, Side::Enemy, 29.0, 29.0),
        ],
        enemy_policy: EnemyPolicy::Guard,
    };
    w.reset(&sc, 0).unwrap();
    let mut m = vec![false; 10];
    w.avail_actions_into(0, &mut m);
    assert!(m[4], "overlord may move east over the pit");
    // The roach at x 6.5 (agent 2 after sorting by x) may not.
    assert_eq!(w.unit(2).x, 6.5);
    w.avail_actions_into(2, &mut m);
    assert!(!m[4] && m[5]);
}

#[test]
fn visibility_matrix_follows_sight() {
    let mut w = World::new(WorldConfig::new(MapId::O1B10VsR1));
    w.reset(&bane_scene(&[(-8.9, 0.0), (0.0, 9.1)]), 0).unwrap();
    let n = 12;
    let mut v = vec![false; 11 * n];
    w.visibility_into(&mut v);
    let units: Vec<_> = w.units().collect();
    for i in 0..11 {
        for j in 0..n {
            let d = ((units[i].x - units[j].x).powi(2) + (units[i].y - units[j].y).powi(2)).sqrt();
            assert_eq!(v[i * n + j], d < 9.0, "({i},{j}) d={d}");
        }
        assert!(v[i * n + i]);
    }
    assert!(v[11] && !v[n + 11], "8.9 sees the roach, 9.1 does not");
}

#[test]
fn ego_state_and_cop_layout_agree_with_obs() {
    for cfg in [
        WorldConfig::new(MapId::O1B10VsR1),
        WorldConfig::new(MapId::O1R2VsR4),
        WorldConfig::new(MapId::S3VsZ5),
        WorldConfig::hard(MapId::O1B10VsR1),
        WorldConfig::hard(MapId::S3VsZ5),
    ] {
        let map = cfg.map;
        let mut w = World::new(cfg);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let layout = w.ego_layout();
        assert_eq!(layout.dims.len(), w.ego_state_dim());
        let (na, dobs, dego) = (w.n_agents(), w.obs_dim(), w.ego_state_dim());
        let (mut obs, mut ego, mut part, mut mask) = (
            vec![0.0; dobs],
            vec![0.0; dego],
            vec![0.0; dego],
            vec![false; dego],
        );
        let mut state = vec![0.0; w.state_dim()];
        let mut am = vec![false; w.n_actions()];
        let mut acts = vec![0; na];
        let mut supplied = 0usize;
        for ep in 0..6 {
            w.reset(&random_scenario(map, &mut rng), ep).unwrap();
            for a in 0..na {
                assert_eq!(w.ego_s0(a).len(), dego);
            }
            while !w.terminated() {
                w.state_into(&mut state);
                for i in 0..na {
                    w.ego_state_into(i, &mut ego);
                    w.obs_into(i, &mut obs);
                    w.obs_to_ego_state_into(i, &obs, &mut part, &mut mask);
                    for (d, dim) in layout.dims.iter().enumerate() {
                        // Own position is zero; other positions are state differences.
                        if dim.unit == EgoUnit::Ally(i)
                            && matches!(dim.field, EgoField::Dx | EgoField::Dy)
                        {
                            assert_eq!(ego[d], 0.0);
                        }
                        if mask[d] {
                            supplied += 1;
                            assert!(
                                (part[d] - ego[d]).abs() < 1e-5,
                                "{} agent {i} dim {d} {dim:?}: obs gives {} truth {}",
                                map.name(),
                                part[d],
                                ego[d]
                            );
                        } else {
                            assert_eq!(part[d], 0.0);
                        }
                        if dim.field == EgoField::Cooldown {
                            assert!(!mask[d]);
                        }
                    }
                    // A visible unit's obs-derived entries are all supplied.
                    if w.unit(i).alive {
                        let own_health = layout
                            .dims
                            .iter()
                            .position(|d| d.unit == EgoUnit::Ally(i))
                            .unwrap();
                        assert!(mask[own_health] == w.config().obs_own_health);
                    }
                }
                random_actions(&w, &mut rng, &mut am, &mut acts);
                w.step(&acts);
            }
        }
        assert!(
            supplied > 100,
            "{}: only {supplied} supplied entries",
            map.name()
        );
    }
}
