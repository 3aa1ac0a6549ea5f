//! Scripted ally policies and a parallel evaluator: reference win rates of hand-written
//! behaviours on every map and laydown (the floor a learned policy should beat).
//!
//! Policies see what a SMAC team could know: the initial state `s0` (the COP method assumes
//! every agent knows it) plus what any alive ally currently sees (sight of the world config).
//! The team remembers each enemy's last seen position. When an ally looks at that place and
//! the enemy is gone, it is dead (if it died) or lost; while some enemy is lost and none is
//! remembered anywhere, allies walk to search points in turn (the enemies' initial centroid,
//! the map center, the allies' initial centroid, then again), each visited when an ally comes
//! within 1.5 cells of it.

use crate::env::{episode_seed, splitmix64, Env, EnvError};
use crate::laydown::Laydown;
use crate::outcome::{EpisodeEnd, Outcome};
use crate::world::units::LOOPS_PER_STEP;
use crate::world::{BaneDamage, UnitView, WorldConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

/// Salt mixed into the episode seed for a policy's own RNG (the `random` policy).
pub const POLICY_SALT: u64 = 0x504F_4C49_4359_5F52; // "POLICY_R"

/// A scripted ally policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// Every armed ally attacks the nearest attackable enemy; otherwise it (and unarmed allies)
    /// moves toward the nearest enemy the team knows of, or stops when there is none.
    AttackNearest,
    /// Every ally stops (does nothing) all episode.
    Stand,
    /// Uniform over the available actions (seeded per episode).
    Random,
    /// Like attack-nearest, but an ally whose weapon is cooling down (not ready within this
    /// step) steps away from the nearest known enemy instead: stalker kiting on 3s_vs_5z.
    Kite,
}

impl Policy {
    /// All policies.
    pub const ALL: [Policy; 4] = [
        Policy::AttackNearest,
        Policy::Stand,
        Policy::Random,
        Policy::Kite,
    ];

    /// Command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Policy::AttackNearest => "attack-nearest",
            Policy::Stand => "stand",
            Policy::Random => "random",
            Policy::Kite => "kite",
        }
    }

    /// Parse a command-line name.
    pub fn from_name(s: &str) -> Option<Policy> {
        Policy::ALL.into_iter().find(|p| p.name() == s)
    }
}

/// Result of one episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EpisodeResult {
    /// The episode's seed.
    pub seed: u64,
    /// Won.
    pub won: bool,
    /// Ended at the step limit.
    pub timeout: bool,
    /// Sum of rewards.
    pub ret: f64,
    /// Env steps taken.
    pub steps: u32,
    /// Dead allies at the end.
    pub dead_allies: usize,
    /// Dead enemies at the end.
    pub dead_enemies: usize,
}

/// Aggregate of many episodes: the shared [`Outcome`].
pub type Summary = Outcome;

/// Summarize episodes, summing in their given order (so the result does not depend on how
/// they were computed in parallel).
pub fn summarize(results: &[EpisodeResult]) -> Summary {
    Outcome::of(results.iter().map(|r| EpisodeEnd {
        won: r.won,
        timeout: r.timeout,
        ret: r.ret,
        steps: u64::from(r.steps),
    }))
}

/// A search point counts as visited once an alive ally is this close to it.
pub const SEARCH_REACH: f32 = 1.5;

/// Distance within which a cooling-down kiter steps away from a visible enemy.
pub const KITE_RADIUS: f32 = 5.0;

/// The team's memory of one enemy.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Memory {
    /// Seen at this point (now or earlier).
    Seen(f32, f32),
    /// Alive but not where it was last seen: whereabouts unknown.
    Lost,
    /// Known dead.
    Dead,
}

/// A policy's per-episode state: the team's memory of enemies and its RNG.
pub struct Controller {
    policy: Policy,
    rng: ChaCha8Rng,
    memory: Vec<Memory>,
    visible: Vec<bool>,
    /// Search points for lost enemies (the enemies' initial centroid, the map center, the
    /// allies' initial centroid),
    /// with whether an ally has looked at each since the last reset of the search.
    search: Vec<((f32, f32), bool)>,
    units: Vec<UnitView>,
    mask: Vec<bool>,
}

/// Move action index for direction `d` (0 N, 1 S, 2 E, 3 W) and its unit vector.
const MOVES: [(usize, f32, f32); 4] =
    [(2, 0.0, 1.0), (3, 0.0, -1.0), (4, 1.0, 0.0), (5, -1.0, 0.0)];

fn dist(a: (f32, f32), b: (f32, f32)) -> f32 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

impl Controller {
    /// A controller for the episode just reset in `env` (reads the initial enemy positions,
    /// which the team knows from `s0`).
    pub fn new(policy: Policy, env: &Env, episode_seed: u64) -> Controller {
        let n = env.n_agents();
        let units: Vec<UnitView> = env.units().collect();
        let memory: Vec<Memory> = units[n..]
            .iter()
            .map(|u| {
                if u.alive {
                    Memory::Seen(u.x, u.y)
                } else {
                    Memory::Dead
                }
            })
            .collect();
        let centroid = |us: &[UnitView]| {
            let m = us.len().max(1) as f32;
            (
                us.iter().map(|u| u.x).sum::<f32>() / m,
                us.iter().map(|u| u.y).sum::<f32>() / m,
            )
        };
        Controller {
            policy,
            rng: ChaCha8Rng::seed_from_u64(splitmix64(episode_seed ^ POLICY_SALT)),
            visible: vec![false; memory.len()],
            memory,
            search: vec![
                (centroid(&units[n..]), false),
                ((16.0, 16.0), false),
                (centroid(&units[..n]), false),
            ],
            units,
            mask: vec![false; env.n_actions()],
        }
    }

    /// Choose every agent's action for the current state of `env` into `actions`.
    pub fn act(&mut self, env: &Env, actions: &mut [usize]) {
        let n = env.n_agents();
        let sight = env.config().sight;
        self.units.clear();
        self.units.extend(env.units());
        let allies = &self.units[..n];
        let seen = |p: (f32, f32)| {
            allies
                .iter()
                .any(|a| a.alive && dist((a.x, a.y), p) < sight)
        };
        // Update the team memory from what alive allies see now.
        for (e, mem) in self.memory.iter_mut().enumerate() {
            let t = &self.units[n + e];
            self.visible[e] = t.alive && seen((t.x, t.y));
            *mem = match *mem {
                _ if self.visible[e] => Memory::Seen(t.x, t.y),
                Memory::Seen(x, y) if seen((x, y)) => {
                    if t.alive {
                        Memory::Lost
                    } else {
                        Memory::Dead
                    }
                }
                other => other,
            };
        }
        for (p, looked) in self.search.iter_mut() {
            *looked |= allies
                .iter()
                .any(|a| a.alive && dist((a.x, a.y), *p) < SEARCH_REACH);
        }
        if self.search.iter().all(|s| s.1) {
            self.search.iter_mut().for_each(|s| s.1 = false);
        }
        for (a, act) in actions.iter_mut().enumerate().take(n) {
            env.avail_actions_into(a, &mut self.mask);
            *act = self.choose(a, n);
        }
    }

    fn choose(&mut self, a: usize, n: usize) -> usize {
        let u = self.units[a];
        if !u.alive {
            return 0;
        }
        let me = (u.x, u.y);
        match self.policy {
            Policy::Stand => 1,
            Policy::Random => {
                let k = self.mask.iter().filter(|m| **m).count();
                let pick = self.rng.random_range(0..k);
                self.mask
                    .iter()
                    .enumerate()
                    .filter(|(_, m)| **m)
                    .nth(pick)
                    .map(|(i, _)| i)
                    .unwrap_or(1)
            }
            Policy::AttackNearest | Policy::Kite => {
                let armed = u.kind.stats(BaneDamage::default()).weapon.is_some();
                let target = if armed {
                    (6..self.mask.len())
                        .filter(|&act| self.mask[act])
                        .map(|act| {
                            let t = &self.units[n + act - 6];
                            (act, dist(me, (t.x, t.y)))
                        })
                        .min_by(|x, y| x.1.total_cmp(&y.1))
                } else {
                    None
                };
                let cooling = u.cooldown >= LOOPS_PER_STEP as f32;
                if self.policy == Policy::Kite && armed && cooling {
                    let threat = (0..self.memory.len())
                        .filter(|&e| self.visible[e])
                        .map(|e| {
                            let t = &self.units[n + e];
                            ((t.x, t.y), dist(me, (t.x, t.y)))
                        })
                        .min_by(|x, y| x.1.total_cmp(&y.1));
                    if let Some((p, d)) = threat {
                        if d < KITE_RADIUS {
                            if let Some(act) = self.step_dir(me, p, false) {
                                return act;
                            }
                        }
                    }
                }
                if let Some((act, _)) = target {
                    return act;
                }
                let goal = self
                    .memory
                    .iter()
                    .filter_map(|m| match *m {
                        Memory::Seen(x, y) => Some(((x, y), dist(me, (x, y)))),
                        _ => None,
                    })
                    .min_by(|x, y| x.1.total_cmp(&y.1))
                    .or_else(|| {
                        // Somebody is alive but lost: go to the first search point not looked at.
                        self.memory
                            .contains(&Memory::Lost)
                            .then(|| self.search.iter().find(|s| !s.1))
                            .flatten()
                            .map(|s| (s.0, dist(me, s.0)))
                    });
                match goal {
                    Some((p, d)) if d > 0.5 => self.step_dir(me, p, true).unwrap_or(1),
                    _ => 1,
                }
            }
        }
    }

    /// The available move that best goes toward (`toward`) or away from `p`.
    fn step_dir(&self, me: (f32, f32), p: (f32, f32), toward: bool) -> Option<usize> {
        let (dx, dy) = (p.0 - me.0, p.1 - me.1);
        let sign = if toward { 1.0 } else { -1.0 };
        MOVES
            .iter()
            .filter(|(act, _, _)| self.mask[*act])
            .map(|&(act, ux, uy)| (act, sign * (ux * dx + uy * dy)))
            .filter(|&(_, gain)| gain > 0.0 || !toward)
            .max_by(|x, y| x.1.total_cmp(&y.1).then(y.0.cmp(&x.0)))
            .map(|(act, _)| act)
    }
}

/// Play one episode of `policy` from `seed` in `env`.
pub fn run_episode(env: &mut Env, policy: Policy, seed: u64) -> Result<EpisodeResult, EnvError> {
    env.reset(seed)?;
    let mut ctl = Controller::new(policy, env, seed);
    let mut actions = vec![0usize; env.n_agents()];
    let mut ret = 0.0f64;
    let mut steps = 0u32;
    loop {
        ctl.act(env, &mut actions);
        let out = env.step(&actions);
        ret += out.reward as f64;
        steps += 1;
        if out.terminated {
            return Ok(EpisodeResult {
                seed,
                won: out.info.won,
                timeout: out.info.timeout,
                ret,
                steps,
                dead_allies: out.info.dead_allies,
                dead_enemies: out.info.dead_enemies,
            });
        }
    }
}

/// Play `episodes` episodes of `policy` on `laydown` (episode `k` from
/// `episode_seed(master_seed, laydown.name(), 0, k)`) on `threads` threads (0: all cores).
/// The results, in episode order, do not depend on `threads`.
pub fn evaluate(
    cfg: &WorldConfig,
    laydown: &Laydown,
    policy: Policy,
    master_seed: u64,
    episodes: usize,
    threads: usize,
) -> Result<Vec<EpisodeResult>, EnvError> {
    // Check the map once up front so workers cannot fail on it.
    Env::new(cfg.clone(), laydown.clone())?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("building a rayon pool without a custom spawn handler cannot fail");
    pool.install(|| {
        (0..episodes as u64)
            .into_par_iter()
            .map_init(
                || Env::new(cfg.clone(), laydown.clone()).expect("map checked above"),
                |env, k| run_episode(env, policy, episode_seed(master_seed, laydown.name(), 0, k)),
            )
            .collect()
    })
}
