//! Sampling properties of the built-in laydowns: each draw follows the laydown's definition.

use firmware_sim::laydown::{pack_offsets, Laydown, BUILTIN_NAMES, PACK_GAP};
use firmware_sim::world::{BaneDamage, MapId, Scenario, Side, Spawn, UnitKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const CORNERS: [(f32, f32); 4] = [(3.5, 2.0), (3.5, 28.8598), (28.5, 28.0), (28.5, 2.0)];

fn draws(map: MapId, name: &str, n: usize, seed: u64) -> Vec<Scenario> {
    let lay = Laydown::builtin(map, name).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| lay.sample(&mut rng)).collect()
}

fn of(s: &Scenario, kind: UnitKind, side: Side) -> Vec<Spawn> {
    s.spawns
        .iter()
        .copied()
        .filter(|u| u.kind == kind && u.side == side)
        .collect()
}

fn corner_index(x: f32, y: f32) -> usize {
    CORNERS
        .iter()
        .position(|&(cx, cy)| (cx - x).abs() < 1e-4 && (cy - y).abs() < 1e-4)
        .unwrap_or_else(|| panic!("({x}, {y}) is not a corner"))
}

/// Pearson chi-square of counts against equal expected frequencies.
fn chi_square(counts: &[usize]) -> f64 {
    let n: usize = counts.iter().sum();
    let e = n as f64 / counts.len() as f64;
    counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum()
}

#[test]
fn training_corners_are_chosen_equally_often() {
    // df = 3: P(chi2 > 16.27) = 0.001.
    for (map, kind) in [
        (MapId::O1B10VsR1, UnitKind::Roach),
        (MapId::O1R2VsR4, UnitKind::Overlord),
    ] {
        let mut counts = [0usize; 4];
        for s in draws(map, "train", 8000, 11) {
            let side = if kind == UnitKind::Roach {
                Side::Enemy
            } else {
                Side::Ally
            };
            let u = of(&s, kind, side)[0];
            counts[corner_index(u.x, u.y)] += 1;
        }
        let chi = chi_square(&counts);
        assert!(chi < 16.27, "{map:?} corner counts {counts:?}, chi2 {chi}");
        assert!(counts.iter().all(|&c| c > 1800), "{counts:?}");
    }
}

#[test]
fn roach_and_overlord_share_the_corner_in_training() {
    for s in draws(MapId::O1B10VsR1, "train", 500, 3) {
        let r = of(&s, UnitKind::Roach, Side::Enemy)[0];
        let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
        assert_eq!((r.x, r.y), (o.x, o.y));
        corner_index(r.x, r.y);
    }
}

const BANE_RECTS: [[f32; 4]; 5] = [
    [0.0, 0.0, 32.0, 5.0],
    [0.0, 27.0, 32.0, 32.0],
    [26.0, 6.0, 31.0, 26.0],
    [1.0, 6.0, 6.0, 26.0],
    [12.0, 14.0, 20.0, 18.0],
];

fn in_rect(x: f32, y: f32, r: [f32; 4]) -> bool {
    x >= r[0] && x <= r[2] && y >= r[1] && y <= r[3]
}

#[test]
fn banelings_lie_in_their_strips_and_pick_them_independently() {
    let mut counts = [0usize; 5];
    let mut same_strip_pairs = 0usize;
    let scen = draws(MapId::O1B10VsR1, "test3", 2000, 5);
    for s in &scen {
        let banes = of(s, UnitKind::Baneling, Side::Ally);
        assert_eq!(banes.len(), 10);
        let strips: Vec<usize> = banes
            .iter()
            .map(|b| {
                BANE_RECTS
                    .iter()
                    .position(|&r| in_rect(b.x, b.y, r))
                    .unwrap_or_else(|| panic!("baneling at ({}, {}) in no strip", b.x, b.y))
            })
            .collect();
        for &k in &strips {
            counts[k] += 1;
        }
        same_strip_pairs += usize::from(strips[0] == strips[1]);
    }
    // The strips do not overlap, so the strip index is the choice index: equal weights.
    let chi = chi_square(&counts); // df = 4: P(chi2 > 18.47) = 0.001
    assert!(chi < 18.47, "strip counts {counts:?}, chi2 {chi}");
    // Independence: two banelings share a strip with probability 1/5 (+- 3 sigma).
    let n = scen.len() as f64;
    let sigma = (n * 0.2 * 0.8).sqrt();
    assert!(((same_strip_pairs as f64) - n * 0.2).abs() < 3.0 * sigma);
}

#[test]
fn ground_units_never_start_in_blocked_cells() {
    for map in MapId::ALL {
        let terrain = map.terrain();
        for name in BUILTIN_NAMES {
            for s in draws(map, name, 300, 17) {
                for u in &s.spawns {
                    assert!((0.0..32.0).contains(&u.x) && (0.0..32.0).contains(&u.y));
                    if !u.kind.stats(BaneDamage::V16).air {
                        assert!(
                            !terrain.blocked_at(u.x, u.y),
                            "{map:?}/{name}: {:?} at ({}, {}) is blocked",
                            u.kind,
                            u.x,
                            u.y
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn shared_groups_are_packed_around_their_point() {
    // 3s_vs_5z train: stalkers around (9, 16), zealots around (23, 16), exact offsets.
    let s = &draws(MapId::S3VsZ5, "train", 1, 0)[0];
    for (kind, side, (px, py), n) in [
        (UnitKind::Stalker, Side::Ally, (9.0, 16.0), 3),
        (UnitKind::Zealot, Side::Enemy, (23.0, 16.0), 5),
    ] {
        let units = of(s, kind, side);
        let r = kind.stats(BaneDamage::V16).radius;
        let offs = pack_offsets(n, r, side);
        assert_eq!(units.len(), n);
        for (u, (dx, dy)) in units.iter().zip(&offs) {
            assert!((u.x - px - dx).abs() < 1e-5 && (u.y - py - dy).abs() < 1e-5);
        }
        for (i, a) in units.iter().enumerate() {
            for b in &units[i + 1..] {
                let d = ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt();
                assert!(d >= 2.0 * r + PACK_GAP - 1e-4, "packed too close: {d}");
            }
        }
    }
    // 1o_2r train: the 4 reapers packed around the overlord's corner; the 2 roaches packed
    // side by side (one row) at one point.
    for s in draws(MapId::O1R2VsR4, "train", 300, 9) {
        let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
        let reapers = of(&s, UnitKind::Reaper, Side::Enemy);
        let (mx, my) = mean(&reapers);
        assert!((mx - o.x).abs() < 1e-4 && (my - o.y).abs() < 1e-4);
        let roaches = of(&s, UnitKind::Roach, Side::Ally);
        let d =
            ((roaches[0].x - roaches[1].x).powi(2) + (roaches[0].y - roaches[1].y).powi(2)).sqrt();
        // Two 0.625-radius roaches: spacing 1.3 unless one was snapped out of the pit.
        let snapped = [roaches[0], roaches[1]]
            .iter()
            .any(|r| ((r.x - 0.5).fract().abs() < 1e-6) && ((r.y - 0.5).fract().abs() < 1e-6));
        assert!((d - 1.3).abs() < 1e-4 || snapped, "roach spacing {d}");
    }
}

fn mean(units: &[Spawn]) -> (f32, f32) {
    let n = units.len() as f32;
    (
        units.iter().map(|u| u.x).sum::<f32>() / n,
        units.iter().map(|u| u.y).sum::<f32>() / n,
    )
}

#[test]
fn pack_offsets_fill_a_square_grid_and_mirror_for_enemies() {
    let a = pack_offsets(5, 0.5, Side::Ally);
    // ceil(sqrt 5) = 3 columns, 2 rows, spacing 1.05, centered.
    assert_eq!(a.len(), 5);
    assert!((a[0].0 + 1.05).abs() < 1e-6 && (a[2].0 - 1.05).abs() < 1e-6);
    assert!((a[0].1 + 0.525).abs() < 1e-6 && (a[3].1 - 0.525).abs() < 1e-6);
    let e = pack_offsets(5, 0.5, Side::Enemy);
    for (p, q) in a.iter().zip(&e) {
        assert_eq!((p.0, p.1), (-q.0, q.1));
    }
    assert_eq!(pack_offsets(1, 0.5, Side::Ally), vec![(0.0, 0.0)]);
}

#[test]
fn test_laydowns_place_the_overlord_as_defined() {
    // 1o_10b test1: overlord in the disk of radius 4 around the roach's corner.
    // test2: roach and overlord at the same free point, spread over the map.
    // test3: overlord in the disk (16, 16) radius 4, roach at a corner.
    for (map, enemy) in [
        (MapId::O1B10VsR1, UnitKind::Roach),
        (MapId::O1R2VsR4, UnitKind::Reaper),
    ] {
        let terrain = map.terrain();
        for s in draws(map, "test1", 1000, 21) {
            let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
            let (cx, cy) = mean(&of(&s, enemy, Side::Enemy));
            corner_index(cx, cy);
            assert!(((o.x - cx).powi(2) + (o.y - cy).powi(2)).sqrt() <= 4.0 + 1e-4);
        }
        let mut cells = std::collections::HashSet::new();
        for s in draws(map, "test2", 1000, 22) {
            let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
            let (cx, cy) = mean(&of(&s, enemy, Side::Enemy));
            // Exact for the single roach; the packed reapers may be shifted off an edge or
            // have slots snapped out of the pit.
            let tol = if enemy == UnitKind::Roach { 1e-4 } else { 1.5 };
            assert!(
                (o.x - cx).abs() < tol && (o.y - cy).abs() < tol,
                "{map:?} test2: overlord ({}, {}) vs enemies ({cx}, {cy})",
                o.x,
                o.y
            );
            assert!(
                !terrain.blocked_at(o.x, o.y),
                "test2 point in a blocked cell"
            );
            cells.insert((o.x as i32 / 4, o.y as i32 / 4));
        }
        // Uniform over free cells: every 4x4 block with at least 4 free cells (>= 4/634 of
        // the free area per draw) is hit in 1000 draws, bar a 2e-3 chance per block.
        let want: Vec<(i32, i32)> = (0..8)
            .flat_map(|bx| (0..8).map(move |by| (bx, by)))
            .filter(|&(bx, by)| {
                let free = (0..16)
                    .filter(|k| !terrain.blocked_cell(bx * 4 + k % 4, by * 4 + k / 4))
                    .count();
                free >= 4
            })
            .collect();
        for b in &want {
            assert!(cells.contains(b), "{map:?} test2 never drew block {b:?}");
        }
        for s in draws(map, "test3", 1000, 23) {
            let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
            let (cx, cy) = mean(&of(&s, enemy, Side::Enemy));
            corner_index(cx, cy);
            assert!(((o.x - 16.0).powi(2) + (o.y - 16.0).powi(2)).sqrt() <= 4.0 + 1e-4);
        }
    }
}

#[test]
fn stalkers_of_3s_test1_lie_in_their_disk() {
    let mut distinct = 0;
    for s in draws(MapId::S3VsZ5, "test1", 500, 4) {
        let st = of(&s, UnitKind::Stalker, Side::Ally);
        for u in &st {
            assert!(((u.x - 9.0).powi(2) + (u.y - 16.0).powi(2)).sqrt() <= 3.0 + 1e-4);
        }
        distinct += usize::from(st[0].x != st[1].x && st[1].x != st[2].x);
    }
    assert_eq!(distinct, 500);
}

#[test]
fn same_rng_state_same_scenario() {
    for map in MapId::ALL {
        for name in BUILTIN_NAMES {
            let a = draws(map, name, 20, 99);
            let b = draws(map, name, 20, 99);
            assert_eq!(a, b);
        }
    }
}
