//! World throughput: env steps per second on one core with random valid actions, computing
//! obs, state and avail masks for every agent every step (the RL training hot path).
//!
//! Run: `cargo bench -p firmware_sim --bench world` (prints one JSON line per map).

use firmware_sim::world::{
    EnemyPolicy, MapId, Scenario, Side, Spawn, UnitKind, World, WorldConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

fn sp(kind: UnitKind, side: Side, x: f32, y: f32) -> Spawn {
    Spawn { kind, side, x, y }
}

/// Training-like scenarios written by hand (laydowns live elsewhere).
fn scenario(map: MapId, rng: &mut ChaCha8Rng) -> Scenario {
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
        MapId::O1B10VsR1 => {
            let corners = [(3.5, 2.0), (3.5, 28.86), (28.5, 28.0), (28.5, 2.0)];
            let rects = [
                (0.0, 0.0, 32.0, 5.0),
                (0.0, 27.0, 32.0, 32.0),
                (26.0, 6.0, 31.0, 26.0),
                (1.0, 6.0, 6.0, 26.0),
                (12.0, 14.0, 20.0, 18.0),
            ];
            let (cx, cy) = corners[rng.random_range(0..4)];
            let mut spawns = vec![
                sp(UnitKind::Overlord, Side::Ally, cx, cy),
                sp(UnitKind::Roach, Side::Enemy, cx, cy),
            ];
            for _ in 0..10 {
                let (x0, y0, x1, y1) = rects[rng.random_range(0..5)];
                let (x, y) = (rng.random_range(x0..x1), rng.random_range(y0..y1));
                spawns.push(sp(UnitKind::Baneling, Side::Ally, x, y));
            }
            Scenario {
                spawns,
                enemy_policy: EnemyPolicy::Guard,
            }
        }
        MapId::O1R2VsR4 => {
            let corners = [(3.5, 2.0), (3.5, 28.86), (28.5, 28.0), (28.5, 2.0)];
            let (cx, cy) = corners[rng.random_range(0..4)];
            let mut spawns = vec![sp(UnitKind::Overlord, Side::Ally, cx, cy)];
            for k in 0..4 {
                let (dx, dy) = ((k % 2) as f32 * 0.8 - 0.4, (k / 2) as f32 * 0.8 - 0.4);
                spawns.push(sp(UnitKind::Reaper, Side::Enemy, cx + dx, cy + dy));
            }
            let (x, y) = (rng.random_range(2.0..30.0), rng.random_range(1.0..4.0));
            spawns.push(sp(UnitKind::Roach, Side::Ally, x - 0.65, y));
            spawns.push(sp(UnitKind::Roach, Side::Ally, x + 0.65, y));
            Scenario {
                spawns,
                enemy_policy: EnemyPolicy::Guard,
            }
        }
    }
}

fn run(map: MapId, steps: u64) -> (f64, u64, f64) {
    let mut w = World::new(WorldConfig::new(map));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (na, nact) = (w.n_agents(), w.n_actions());
    let mut obs = vec![0.0f32; na * w.obs_dim()];
    let mut state = vec![0.0f32; w.state_dim()];
    let mut avail = vec![false; na * nact];
    let mut acts = vec![0usize; na];
    let mut episodes = 0u64;
    let mut ret = 0.0f64;
    let od = w.obs_dim();
    let t0 = Instant::now();
    w.reset(&scenario(map, &mut rng), 0).unwrap();
    for _ in 0..steps {
        if w.terminated() {
            episodes += 1;
            w.reset(&scenario(map, &mut rng), episodes).unwrap();
        }
        for a in 0..na {
            w.obs_into(a, &mut obs[a * od..(a + 1) * od]);
            let m = &mut avail[a * nact..(a + 1) * nact];
            w.avail_actions_into(a, m);
            let n = m.iter().filter(|x| **x).count();
            let k = rng.random_range(0..n);
            acts[a] = m.iter().enumerate().filter(|(_, x)| **x).nth(k).unwrap().0;
        }
        w.state_into(&mut state);
        ret += f64::from(w.step(&acts).reward);
    }
    let secs = t0.elapsed().as_secs_f64();
    std::hint::black_box((&obs, &state, ret));
    (steps as f64 / secs, episodes, ret / episodes.max(1) as f64)
}

fn main() {
    // Warm the shared routing fields outside the timed region.
    for map in MapId::ALL {
        run(map, 1000);
    }
    for map in MapId::ALL {
        let steps = 400_000;
        let (sps, episodes, mean_ret) = run(map, steps);
        println!(
            "{{\"bench\":\"world\",\"map\":\"{}\",\"steps\":{steps},\"steps_per_sec\":{sps:.0},\"episodes\":{episodes},\"mean_return\":{mean_ret:.3}}}",
            map.name()
        );
    }
}
