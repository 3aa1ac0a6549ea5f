//! Sampling properties of the built-in laydowns: each draw follows the laydown's definition.
//! The placement definitions are checked on exact draws (start jitter 0); the start jitter on
//! top of them is checked against those exact draws (it is drawn after every placement draw,
//! so the same seed gives the same un-jittered positions).

use firmware_sim::laydown::{pack_offsets, Laydown, BUILTIN_NAMES, DEFAULT_START_JITTER, PACK_GAP};
use firmware_sim::world::{BaneDamage, MapId, Scenario, Side, Spawn, UnitKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const CORNERS: [(f32, f32); 4] = [(3.5, 2.0), (3.5, 28.8598), (28.5, 28.0), (28.5, 2.0)];

/// `n` draws of a built-in laydown as it is (start jitter included).
fn draws(map: MapId, name: &str, n: usize, seed: u64) -> Vec<Scenario> {
    let lay = Laydown::builtin(map, name).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| lay.sample(&mut rng)).collect()
}

/// `n` draws of a built-in laydown without start jitter: the placements alone.
fn exact_draws(map: MapId, name: &str, n: usize, seed: u64) -> Vec<Scenario> {
    let lay = Laydown::builtin(map, name).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| lay.sample_with_jitter(&mut rng, Some(0.0)))
        .collect()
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
        for s in exact_draws(map, "train", 8000, 11) {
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
    for s in exact_draws(MapId::O1B10VsR1, "train", 500, 3) {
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
    let s = &exact_draws(MapId::S3VsZ5, "train", 1, 0)[0];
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
    for s in exact_draws(MapId::O1R2VsR4, "train", 300, 9) {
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
        for s in exact_draws(map, "test1", 1000, 21) {
            let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
            let (cx, cy) = mean(&of(&s, enemy, Side::Enemy));
            corner_index(cx, cy);
            assert!(((o.x - cx).powi(2) + (o.y - cy).powi(2)).sqrt() <= 4.0 + 1e-4);
        }
        let mut cells = std::collections::HashSet::new();
        for s in exact_draws(map, "test2", 1000, 22) {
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
        for s in exact_draws(map, "test3", 1000, 23) {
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

/// Whether the units of `kind` in a built-in laydown are placed by a `point` (directly, in a
/// choice, or `with` a point-placed group), which is what gets the start jitter.
fn point_placed(map: MapId, name: &str, kind: UnitKind) -> bool {
    match (map, kind) {
        (MapId::O1B10VsR1, UnitKind::Baneling) | (MapId::O1R2VsR4, UnitKind::Roach) => false,
        (MapId::O1B10VsR1, UnitKind::Roach) | (MapId::O1R2VsR4, UnitKind::Reaper) => {
            name != "test2"
        }
        (MapId::O1B10VsR1 | MapId::O1R2VsR4, UnitKind::Overlord) => name == "train",
        (MapId::S3VsZ5, UnitKind::Stalker) => name != "test1",
        (MapId::S3VsZ5, UnitKind::Zealot) => true,
        other => unreachable!("{other:?}"),
    }
}

/// Whether the whole square `[x - r, x + r]^2` lies in `[lo, 32 - lo]^2` and, for ground
/// units, in free cells (then a jitter of radius `r` is never redrawn).
fn square_clear(
    t: &firmware_sim::world::Terrain,
    x: f32,
    y: f32,
    r: f32,
    lo: f32,
    air: bool,
) -> bool {
    let inside = x - r >= lo && y - r >= lo && x + r <= 32.0 - lo && y + r <= 32.0 - lo;
    inside
        && (air
            || ((x - r) as i32..=(x + r) as i32)
                .all(|i| ((y - r) as i32..=(y + r) as i32).all(|j| !t.blocked_cell(i, j))))
}

#[test]
fn start_jitter_moves_point_placed_units_uniformly_within_half_a_cell() {
    for map in MapId::ALL {
        let terrain = map.terrain();
        for name in BUILTIN_NAMES {
            let lay = Laydown::builtin(map, name).unwrap();
            assert_eq!(lay.start_jitter(), DEFAULT_START_JITTER);
            assert_eq!(DEFAULT_START_JITTER, 0.5);
            let (mut n, mut d2, mut sx, mut sy) = (0usize, 0.0f64, 0.0f64, 0.0f64);
            for seed in 0..300 {
                // Same seed: the jitter comes after every placement draw.
                let jit = lay.sample(&mut ChaCha8Rng::seed_from_u64(seed));
                let ex = lay.sample_with_jitter(&mut ChaCha8Rng::seed_from_u64(seed), Some(0.0));
                assert_eq!(jit.spawns.len(), ex.spawns.len());
                for (j, e) in jit.spawns.iter().zip(&ex.spawns) {
                    assert_eq!((j.kind, j.side), (e.kind, e.side));
                    if !point_placed(map, name, j.kind) {
                        assert_eq!(
                            (j.x, j.y),
                            (e.x, e.y),
                            "{map:?}/{name}: region-placed {:?} moved",
                            j.kind
                        );
                        continue;
                    }
                    let (dx, dy) = (j.x - e.x, j.y - e.y);
                    let d = (dx * dx + dy * dy).sqrt();
                    assert!(
                        d > 0.0 && d <= 0.5 + 1e-5,
                        "{map:?}/{name} seed {seed}: {:?} jittered by {d}",
                        j.kind
                    );
                    let stats = j.kind.stats(BaneDamage::V16);
                    let lo = stats.radius.min(0.5);
                    assert!((lo..=32.0 - lo).contains(&j.x) && (lo..=32.0 - lo).contains(&j.y));
                    assert!(stats.air || !terrain.blocked_at(j.x, j.y));
                    if square_clear(&terrain, e.x, e.y, 0.5, lo, stats.air) {
                        n += 1;
                        d2 += (d * d) as f64;
                        sx += dx as f64;
                        sy += dy as f64;
                    }
                }
            }
            // The 1o maps' test2 place every unit in a region (the Overlord `with` a random
            // free point); every other built-in laydown has point-placed units, most of them
            // in the open.
            if matches!(map, MapId::O1B10VsR1 | MapId::O1R2VsR4) && name == "test2" {
                assert_eq!(n, 0);
                continue;
            }
            assert!(n >= 300, "{map:?}/{name}: only {n} unconstrained jitters");
            // Uniform in the disk of radius R = 0.5: E[d^2] = R^2 / 2 (sd R^2 / sqrt 12),
            // E[dx] = E[dy] = 0 (sd R / 2). Six standard errors.
            let nf = n as f64;
            let (m2, sd2) = (d2 / nf, 0.25 / 12f64.sqrt());
            assert!(
                (m2 - 0.125).abs() < 6.0 * sd2 / nf.sqrt(),
                "{map:?}/{name}: mean d^2 {m2} over {n}"
            );
            for m in [sx / nf, sy / nf] {
                assert!(
                    m.abs() < 6.0 * 0.25 / nf.sqrt(),
                    "{map:?}/{name}: mean offset {m}"
                );
            }
        }
    }
}

/// 1o_10b_vs_1r with the roach at `roach`, the overlord at (16, 30) and ten independent
/// banelings all at the point `bane`, plus `extra` top-level lines.
fn points_laydown(roach: &str, bane: &str, extra: &str) -> Laydown {
    let text = format!(
        r#"
map = "1o_10b_vs_1r"
enemy_policy = "guard"
{extra}
[[groups]]
name = "roach"
kind = "roach"
side = "enemy"
placement = {{ point = {roach} }}
[[groups]]
name = "overlord"
kind = "overlord"
side = "ally"
placement = {{ point = [16, 30] }}
[[groups]]
name = "banelings"
kind = "baneling"
side = "ally"
count = 10
placement = {{ point = {bane} }}
"#
    );
    Laydown::from_toml_str(&text, "points.toml").unwrap()
}

#[test]
fn start_jitter_is_redrawn_off_the_map_edge_and_out_of_blocked_cells() {
    // The roach at the map corner; the banelings just below the pillar x 13-16, y 9-10, with
    // a radius of 1.5 so that many draws would leave the map or land in the pillar (every
    // point of the disk with y >= 9 is blocked).
    let lay = points_laydown("[0, 0]", "[15, 8.5]", "start_jitter = 1.5");
    let terrain = MapId::O1B10VsR1.terrain();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut upper, mut banes, mut roach_pts) = (0, 0, Vec::new());
    for _ in 0..500 {
        let s = lay.sample(&mut rng);
        let r = of(&s, UnitKind::Roach, Side::Enemy)[0];
        // Settled at (0.5, 0.5) (clamped by min(radius, 0.5)), then jittered inside the map.
        assert!(r.x >= 0.5 && r.y >= 0.5, "roach at ({}, {})", r.x, r.y);
        assert!(((r.x - 0.5).powi(2) + (r.y - 0.5).powi(2)).sqrt() <= 1.5 + 1e-5);
        roach_pts.push((r.x, r.y));
        for b in of(&s, UnitKind::Baneling, Side::Ally) {
            assert!(
                !terrain.blocked_at(b.x, b.y),
                "baneling at ({}, {})",
                b.x,
                b.y
            );
            assert!(b.y < 9.0, "baneling at ({}, {})", b.x, b.y);
            assert!(((b.x - 15.0).powi(2) + (b.y - 8.5).powi(2)).sqrt() <= 1.5 + 1e-5);
            banes += 1;
            upper += usize::from(b.y >= 8.5);
        }
    }
    assert_eq!(banes, 5000);
    // Uniform over the allowed part of the disk: the band 8.5 <= y < 9 (area 1.4717) against
    // the lower half disk (area 3.5343): P = 0.294 (sd 0.0064 at 5000 draws).
    let p = upper as f64 / banes as f64;
    assert!((0.26..0.33).contains(&p), "upper band fraction {p}");
    // The corner quarter-disk is covered: draws spread over both axes.
    assert!(roach_pts.iter().any(|p| p.0 > 1.5) && roach_pts.iter().any(|p| p.1 > 1.5));
}

#[test]
fn start_jitter_key_sets_or_turns_off_the_radius() {
    let seed = |k| ChaCha8Rng::seed_from_u64(k);
    // Top-level 0: no jitter, exactly the exact draws.
    let off = points_laydown("[20, 20]", "[5, 20]", "start_jitter = 0");
    assert_eq!(off.start_jitter(), 0.0);
    let def = points_laydown("[20, 20]", "[5, 20]", "");
    assert_eq!(def.start_jitter(), DEFAULT_START_JITTER);
    for k in 0..20 {
        let s = off.sample(&mut seed(k));
        assert_eq!(s, def.sample_with_jitter(&mut seed(k), Some(0.0)));
        assert!(s
            .spawns
            .iter()
            .all(|u| u.x.fract() == 0.0 && u.y.fract() == 0.0));
        // The override replaces the file's radius in both directions.
        assert_eq!(
            off.sample_with_jitter(&mut seed(k), Some(0.5)),
            def.sample(&mut seed(k))
        );
    }
    // A group's own radius overrides the laydown's.
    let text = r#"
map = "3s_vs_5z"
enemy_policy = { attack_move = [9, 16] }
start_jitter = 0
[[groups]]
name = "stalkers"
kind = "stalker"
side = "ally"
count = 3
shared = true
placement = { point = [9, 16] }
[[groups]]
name = "zealots"
kind = "zealot"
side = "enemy"
count = 5
shared = true
start_jitter = 1.5
placement = { point = [23, 16] }
"#;
    let lay = Laydown::from_toml_str(text, "own.toml").unwrap();
    assert_eq!(
        lay.groups()
            .iter()
            .map(|g| g.start_jitter)
            .collect::<Vec<_>>(),
        vec![0.0, 1.5]
    );
    let mut far = 0;
    for k in 0..200 {
        let j = lay.sample(&mut seed(k));
        let e = lay.sample_with_jitter(&mut seed(k), Some(0.0));
        for (a, b) in j.spawns.iter().zip(&e.spawns) {
            let d = ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt();
            if a.kind == UnitKind::Stalker {
                assert_eq!(d, 0.0);
            } else {
                assert!(d > 0.0 && d <= 1.5 + 1e-5, "{d}");
                far += usize::from(d > 0.5);
            }
        }
    }
    // P(d > 0.5) = 1 - (0.5 / 1.5)^2 = 8/9 of 1000 zealots.
    assert!((850..=930).contains(&far), "{far}");
}

/// 1o_10b_vs_1r where the banelings (independent, listed first) follow the overlord's choice,
/// which follows the roach's weighted corner choice: option k of each is near corner k.
const FOLLOWS: &str = r#"
map = "1o_10b_vs_1r"
enemy_policy = "guard"
start_jitter = 0

[[groups]]
name = "banelings"
kind = "baneling"
side = "ally"
count = 10
choice_follows = "overlord"
[groups.placement]
choice = [
    { rect = [0, 0, 8, 6] },
    { rect = [0, 26, 8, 32] },
    { rect = [24, 26, 32, 32] },
    { choice = [{ rect = [24, 0, 28, 6] }, { rect = [28, 0, 32, 6] }] },
]

[[groups]]
name = "overlord"
kind = "overlord"
side = "ally"
around = "roach"
choice_follows = "roach"
[groups.placement]
choice = [
    { disk = [0, 0, 2] },
    { point = [0, -2] },
    { disk = [0, 0, 1] },
    { annulus = [0, 0, 1, 2] },
]

[[groups]]
name = "roach"
kind = "roach"
side = "enemy"
[groups.placement]
choice = [
    { point = [3.5, 2.0] },
    { point = [3.5, 28.8598] },
    { point = [28.5, 28.0] },
    { point = [28.5, 2.0] },
]
weights = [1, 2, 3, 4]
"#;

#[test]
fn choice_follows_takes_the_followed_groups_index() {
    let lay = Laydown::from_toml_str(FOLLOWS, "follows.toml").unwrap();
    let names: Vec<&str> = lay.groups().iter().map(|g| g.name.as_str()).collect();
    assert_eq!(names, ["banelings", "overlord", "roach"]);
    assert_eq!(
        lay.groups().iter().map(|g| g.follows).collect::<Vec<_>>(),
        vec![Some(1), Some(2), None]
    );
    let rects = [
        [0.0, 0.0, 8.0, 6.0],
        [0.0, 26.0, 8.0, 32.0],
        [24.0, 26.0, 32.0, 32.0],
        [24.0, 0.0, 32.0, 6.0],
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut counts = [0usize; 4];
    let mut nested = [0usize; 2];
    for _ in 0..3000 {
        let (s, chosen) = lay.sample_choices(&mut rng);
        let k = chosen[2].expect("the roach draws a choice");
        assert_eq!(chosen, vec![Some(k); 3]);
        counts[k] += 1;
        let r = of(&s, UnitKind::Roach, Side::Enemy)[0];
        assert_eq!(corner_index(r.x, r.y), k);
        let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
        let d = ((o.x - r.x).powi(2) + (o.y - r.y).powi(2)).sqrt();
        let ok = match k {
            0 => d <= 2.0 + 1e-4,
            1 => (o.x - r.x).abs() < 1e-4 && (o.y - (r.y - 2.0)).abs() < 1e-4,
            2 => d <= 1.0 + 1e-4,
            _ => (1.0 - 1e-4..=2.0 + 1e-4).contains(&d),
        };
        assert!(ok, "option {k}: overlord at distance {d}");
        for b in of(&s, UnitKind::Baneling, Side::Ally) {
            assert!(
                in_rect(b.x, b.y, rects[k]),
                "option {k}: ({}, {})",
                b.x,
                b.y
            );
            if k == 3 {
                // The option's own nested choice still draws per unit.
                nested[usize::from(b.x >= 28.0)] += 1;
            }
        }
    }
    // Weights 1 : 2 : 3 : 4 of the followed choice: df = 3, P(chi2 > 16.27) = 0.001.
    let chi: f64 = counts
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let e = 3000.0 * (i + 1) as f64 / 10.0;
            (c as f64 - e).powi(2) / e
        })
        .sum();
    assert!(chi < 16.27, "counts {counts:?}, chi2 {chi}");
    assert!(
        nested.iter().all(|&c| c * 3 > nested[0] + nested[1]),
        "{nested:?}"
    );
}

#[test]
fn choice_follows_agrees_across_seeds_through_the_env() {
    // With the default start jitter and attack jitter on, through the episode seeds.
    use firmware_sim::env::{episode_seed, Env};
    use firmware_sim::world::WorldConfig;
    let text = FOLLOWS.replace("start_jitter = 0\n", "");
    let lay = Laydown::from_toml_str(&text, "follows.toml").unwrap();
    let mut env = Env::new(WorldConfig::new(MapId::O1B10VsR1), lay.clone()).unwrap();
    let mut seen = [false; 4];
    for ep in 0..400 {
        let seed = episode_seed(1, "follows", 0, ep);
        env.reset(seed).unwrap();
        let (s, chosen) = lay.sample_choices(&mut ChaCha8Rng::seed_from_u64(seed));
        assert_eq!(env.scenario(), Some(&s));
        let k = chosen[2].unwrap();
        assert_eq!(chosen, vec![Some(k); 3]);
        seen[k] = true;
        let r = of(&s, UnitKind::Roach, Side::Enemy)[0];
        let (cx, cy) = CORNERS[k];
        assert!(((r.x - cx).powi(2) + (r.y - cy).powi(2)).sqrt() <= 0.5 + 1e-5);
    }
    assert_eq!(seen, [true; 4]);
}

#[test]
fn the_joint_choice_example_of_the_docs_works_as_described() {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/LAYDOWNS.md"))
        .unwrap();
    let section = &doc[doc.find("## Joint choices").expect("the section")..];
    let start = section.find("```toml\n").expect("its example") + "```toml\n".len();
    let text = &section[start..start + section[start..].find("```").unwrap()];
    let lay = Laydown::from_toml_str(text, "doc-example.toml").unwrap();
    // Corner k of the roach: the banelings' strip k, the overlord at the opposite corner.
    let strips = [
        [0.0, 0.0, 32.0, 5.0],
        [1.0, 6.0, 6.0, 26.0],
        [0.0, 27.0, 32.0, 32.0],
        [26.0, 6.0, 31.0, 26.0],
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut seen = [0usize; 4];
    for _ in 0..400 {
        let (s, chosen) = lay.sample_choices(&mut rng);
        let k = chosen[0].unwrap();
        assert_eq!(chosen, vec![Some(k); 3]);
        seen[k] += 1;
        let r = of(&s, UnitKind::Roach, Side::Enemy)[0];
        let (cx, cy) = CORNERS[k];
        assert!(((r.x - cx).powi(2) + (r.y - cy).powi(2)).sqrt() <= 0.5 + 1e-5);
        let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
        let (ox, oy) = CORNERS[(k + 2) % 4];
        assert!(((o.x - ox).powi(2) + (o.y - oy).powi(2)).sqrt() <= 0.5 + 1e-5);
        for b in of(&s, UnitKind::Baneling, Side::Ally) {
            assert!(
                in_rect(b.x, b.y, strips[k]),
                "corner {k}: ({}, {})",
                b.x,
                b.y
            );
        }
    }
    assert!(seen.iter().all(|&c| c > 50), "{seen:?}");
}

/// Every laydown file kept in the repository (`firmware_sim/laydowns/<map>/*.toml`) loads, is
/// for the map of its directory, and draws valid, varying scenarios.
#[test]
fn the_repositorys_laydown_files_load_and_vary() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("laydowns");
    let mut files = 0;
    for dir in std::fs::read_dir(&root).unwrap() {
        let dir = dir.unwrap().path();
        let map = MapId::from_name(dir.file_name().unwrap().to_str().unwrap()).unwrap();
        for f in std::fs::read_dir(&dir).unwrap() {
            let f = f.unwrap().path();
            if f.extension().and_then(|x| x.to_str()) != Some("toml") {
                continue;
            }
            let lay = Laydown::load(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            assert_eq!(lay.map(), map, "{}", f.display());
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let starts: std::collections::HashSet<Vec<u32>> = (0..50)
                .map(|_| {
                    let s = lay.sample(&mut rng);
                    s.spawns
                        .iter()
                        .flat_map(|u| [u.x.to_bits(), u.y.to_bits()])
                        .collect()
                })
                .collect();
            assert!(starts.len() > 1, "{}: 50 identical starts", f.display());
            files += 1;
        }
    }
    assert!(files >= 12, "{files} laydown files");
}

/// `train_spread` (issue 18's optional wider training laydown): the Roach at a training corner
/// and the Overlord at a corner drawn independently of it.
#[test]
fn train_spread_draws_the_overlords_corner_independently() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/laydowns/1o_10b_vs_1r/train_spread.toml"
    );
    let lay = Laydown::load(path).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut joint = [[0usize; 4]; 4];
    for _ in 0..8000 {
        let s = lay.sample_with_jitter(&mut rng, Some(0.0));
        let r = of(&s, UnitKind::Roach, Side::Enemy)[0];
        let o = of(&s, UnitKind::Overlord, Side::Ally)[0];
        joint[corner_index(r.x, r.y)][corner_index(o.x, o.y)] += 1;
    }
    // All 16 pairs about equally often (df = 15: P(chi2 > 37.7) = 0.001): independent and
    // uniform, so the same corner a quarter of the time.
    let flat: Vec<usize> = joint.iter().flatten().copied().collect();
    let chi = chi_square(&flat);
    assert!(chi < 37.7, "{joint:?}, chi2 {chi}");
}
