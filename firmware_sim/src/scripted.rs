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
use crate::harness::{self, StepIo, Team};
use crate::laydown::Laydown;
use crate::outcome::{EpisodeEnd, Outcome};
use crate::radio::{Radio, RadioConfig, RadioError};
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

/// A scripted team on the episode harness ([`crate::harness`]). It sends no messages: what
/// the team shares (the memory above) is read from the world, as the module docs say.
pub struct ScriptedTeam {
    policy: Policy,
    seed: u64,
    ctl: Option<Controller>,
}

impl ScriptedTeam {
    /// A team playing `policy`; [`ScriptedTeam::set_seed`] before each episode.
    pub fn new(policy: Policy) -> ScriptedTeam {
        ScriptedTeam {
            policy,
            seed: 0,
            ctl: None,
        }
    }

    /// The seed of the next episode (the policy's own RNG draws from it).
    pub fn set_seed(&mut self, seed: u64) {
        self.seed = seed;
    }
}

/// Why a scripted episode failed: the world (a bad map or laydown) or the radio.
#[derive(Debug, thiserror::Error)]
pub enum ScriptedError {
    /// The world refused the episode.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The radio refused its config or a step.
    #[error(transparent)]
    Radio(#[from] RadioError),
}

impl Team for ScriptedTeam {
    type Error = ScriptedError;

    fn reset(&mut self, env: &Env) -> Result<(), ScriptedError> {
        self.ctl = Some(Controller::new(self.policy, env, self.seed));
        Ok(())
    }

    fn act(
        &mut self,
        io: &StepIo<'_>,
        actions: &mut [usize],
        _payloads: &mut [Vec<u8>],
    ) -> Result<(), ScriptedError> {
        let (policy, seed) = (self.policy, self.seed);
        let ctl = self
            .ctl
            .get_or_insert_with(|| Controller::new(policy, io.env, seed));
        ctl.act(io.env, actions);
        Ok(())
    }
}

/// The silent radio a scripted team runs beside: default config, one-byte payloads, never
/// used (scripted teams send nothing).
pub fn silent_radio(n_agents: usize) -> Result<Radio, RadioError> {
    Radio::new(RadioConfig::default(), 1, n_agents, 0)
}

/// Play one episode of `policy` from `seed` in `env` through the harness (`radio`: see
/// [`silent_radio`]).
pub fn run_episode(
    env: &mut Env,
    radio: &mut Radio,
    policy: Policy,
    seed: u64,
) -> Result<EpisodeResult, ScriptedError> {
    let mut team = ScriptedTeam::new(policy);
    team.set_seed(seed);
    let end = harness::run_episode(env, radio, &mut team, seed, 0)?;
    Ok(EpisodeResult {
        seed,
        won: end.info.won,
        timeout: end.info.timeout,
        ret: end.ret,
        steps: end.steps,
        dead_allies: end.info.dead_allies,
        dead_enemies: end.info.dead_enemies,
    })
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
) -> Result<Vec<EpisodeResult>, ScriptedError> {
    // Check the map and the radio once up front so workers cannot fail on them.
    silent_radio(Env::new(cfg.clone(), laydown.clone())?.n_agents())?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("building a rayon pool without a custom spawn handler cannot fail");
    pool.install(|| {
        (0..episodes as u64)
            .into_par_iter()
            .map_init(
                || {
                    let env = Env::new(cfg.clone(), laydown.clone()).expect("map checked above");
                    let radio = silent_radio(env.n_agents()).expect("radio checked above");
                    (env, radio)
                },
                |(env, radio), k| {
                    let seed = episode_seed(master_seed, laydown.name(), 0, k);
                    run_episode(env, radio, policy, seed)
                },
            )
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::MapId;

    /// The scripted team on the harness plays the same episodes as the policy stepped by hand
    /// (the harness changes nothing in the world), and puts nothing on air.
    #[test]
    fn a_scripted_team_on_the_harness_plays_the_hand_stepped_episode_and_sends_nothing() {
        for (map, policy) in [
            (MapId::O1B10VsR1, Policy::AttackNearest),
            (MapId::S3VsZ5, Policy::Kite),
            (MapId::O1R2VsR4, Policy::Random),
        ] {
            let cfg = WorldConfig::new(map);
            let laydown = Laydown::builtin(map, "train").unwrap();
            let mut env = Env::new(cfg, laydown).unwrap();
            let mut radio = silent_radio(env.n_agents()).unwrap();
            for seed in 0..4u64 {
                let got = run_episode(&mut env, &mut radio, policy, seed).unwrap();
                env.reset(seed).unwrap();
                let mut ctl = Controller::new(policy, &env, seed);
                let mut actions = vec![0usize; env.n_agents()];
                let (mut ret, mut steps) = (0.0f64, 0u32);
                let info = loop {
                    ctl.act(&env, &mut actions);
                    let o = env.step(&actions);
                    ret += f64::from(o.reward);
                    steps += 1;
                    if o.terminated {
                        break o.info;
                    }
                };
                let want = EpisodeResult {
                    seed,
                    won: info.won,
                    timeout: info.timeout,
                    ret,
                    steps,
                    dead_allies: info.dead_allies,
                    dead_enemies: info.dead_enemies,
                };
                assert_eq!(got, want, "{map:?} {policy:?} seed {seed}");
                assert_eq!(radio.stats().frames_on_air, 0);
                assert!(radio.stats().steps >= u64::from(steps));
            }
        }
    }
}
