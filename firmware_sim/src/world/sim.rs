//! The simulator: [`World`], its configuration, reset, and the per-loop dynamics.
//!
//! # Step semantics
//! [`World::step`] applies every agent's action once, then runs 8 game loops. Each loop:
//! 1. enemy policy (acquire, keep or drop a target; see [`super::enemy`]);
//! 2. desired velocity per alive unit: `MoveTo(p)` heads for `p` without overshooting and ends
//!    on arrival; `AttackUnit(t)` stands and fires when the centres are within
//!    `range + r_a + r_t` (baneling: contact range 0.25), else heads for `t`, stopping at reach;
//!    ground units (except cliff-jumping reapers) on a map with blocked cells look 0.8 cells
//!    ahead, and when that point or the step's end lies in a blocked cell they steer to the
//!    centre of the next cell of the cheapest 8-connected path ([`super::path`]) instead;
//! 3. integrate with per-axis sliding (full step, else x only, else y only, else stay), clamped
//!    to `[0, 32 - 1e-3]`; a `MoveTo` that arrives, or whose unit could not move at all, ends;
//! 4. two passes of pairwise separation of alive ground units, pairs `i < j` in id order, each
//!    pushed by half the overlap (a push that would land in a blocked cell slides per axis or
//!    is dropped for that unit);
//! 5. weapons: a firing unit with `cooldown <= 0` emits `hits` hit events and sets `cooldown =
//!    period` (+ `U{0,1,2}` loops from the world's RNG with `attack_jitter`, on by default);
//!    a baneling in contact emits one splash event per enemy ground unit within `2.2 + r_t`
//!    and sets its own HP to 0 (exploded);
//! 6. hit events are applied in emission order (fixed unit order, every unit having fired from
//!    the same pre-damage state), recording the attacker and the loop for shield regen;
//! 7. every baneling whose HP fell to 0 this loop without exploding explodes where it stands
//!    (applied at once; banelings never hurt their own side, so there are no chains);
//! 8. cooldowns count down by one loop, Zerg HP regenerates 0.2734/s, Protoss shields 2/s once
//!    160 loops have passed since the last damage;
//! 9. units at HP <= 0 die (dropped from collisions, targeting and observation).
//!
//! # Choices of ours (tagged `[ours]` in `docs/WORLD.md`)
//! - Actions that are out of range or not available (see [`World::avail_actions_into`]) are
//!   replaced by `stop` for a live agent and `no-op` for a dead one, and counted in
//!   [`World::invalid_actions`]; the replaced action is what the state's last-action block shows.
//! - `attack e` by the Overlord (offered by the mask as in SMAC) is rejected by the unit: with
//!   [`OverlordAttack::KeepOrder`] it keeps its previous order, with `Stop` it stops.
//! - `move` targets `p0 + 2·d` clamped into the map; for air units the mask checks bounds only.
//! - Before the first [`World::reset`] every unit is dead and the world is terminated; stepping
//!   a terminated world changes nothing and returns reward 0, `terminated = true`.
//! - Ground spawns inside blocked cells (or cliff-free reapers) are snapped to the nearest free
//!   cell centre at reset, then the separation passes run once so that s0 has no overlaps.
//! - With `smac_abs_reward = false` the reward is the signed SMAC sum (regeneration counts as
//!   negative reward), so an episode return can never exceed 20; with the SMAC `abs()` quirk
//!   (default) enemy regeneration between hits counts as positive reward and can push the
//!   return slightly above 20.
//! - Ego states of a dead agent are taken relative to where it died.
//! - `attack_jitter` is on by default (issue 18; the original specification had it as an
//!   optional knob, off: `docs/WORLD.md`, "Differences from the original specification"),
//!   so that episodes from a fixed start still differ from seed to seed, as SC2's do. The
//!   first shot of an episode is not delayed: the jitter is added after each shot.
//!   [`WorldConfig::exact`] turns it (and the laydowns' start jitter) off.

use super::enemy;
use super::maps::MapId;
use super::obs::{Dims, EgoLayout};
use super::path::{cell_index, fields_for, DistanceFields};
use super::scenario::{EnemyPolicy, Scenario};
use super::terrain::{Terrain, MAP_SIZE_F};
use super::units::{
    hit_damage, BaneDamage, Side, UnitKind, UnitStats, Weapon, LOOPS_PER_SEC, LOOPS_PER_STEP,
    SHIELD_REGEN_DELAY_LOOPS, SHIELD_REGEN_PER_SEC,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Stats version string logged with every result.
pub const STATS_VERSION: &str = "sc2_4_10";
/// Largest coordinate a unit centre may take (`32 - 1e-3`).
pub const MAX_COORD: f32 = MAP_SIZE_F - 1e-3;
/// SMAC's move distance of one move order, in cells.
pub const MOVE_AMOUNT: f32 = 2.0;
/// Look-ahead distance used to decide whether a ground unit must route around terrain.
const LOOKAHEAD: f32 = 0.8;

/// What the Overlord does with an `attack` action it cannot execute.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OverlordAttack {
    /// The command is rejected and the previous order is kept (SC2 command error). Default.
    #[default]
    KeepOrder,
    /// The command acts as `stop`.
    Stop,
}

/// World configuration: the map and every knob (`docs/WORLD.md`, "Knobs").
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct WorldConfig {
    /// Which map.
    pub map: MapId,
    /// Baneling damage version (16 or 20).
    pub bane_damage: BaneDamage,
    /// Observation sight range (SMAC 9; hard preset 2). Strict `<`.
    pub sight: f32,
    /// Shoot range of the attack mask (SMAC 6; hard preset 2). Centre distance `<=`.
    pub shoot_range: f32,
    /// Health (and shield) features of other units in observations.
    pub obs_all_health: bool,
    /// Own health (and shield) features in observations.
    pub obs_own_health: bool,
    /// Reapers ignore blocked cells (they jump cliffs in SC2).
    pub reaper_cliff_jump: bool,
    /// Add `U{0,1,2}` loops to each weapon cooldown after every shot, drawn from the world's
    /// seeded RNG: a stand-in for SC2's random attack delay ("virtually all units in
    /// StarCraft II have a random delay", Blizzard). On by default since issue 18 (the original
    /// specification had it as an optional knob, off); `false` gives exact weapon periods.
    pub attack_jitter: bool,
    /// How the Overlord handles attack actions.
    pub overlord_attack: OverlordAttack,
    /// Guard policy: extra edge distance added to the acquisition range.
    pub acquire_slack: f32,
    /// Guard policy: edge distance beyond which a target is dropped.
    pub leash: f32,
    /// Attack-move / hunt policy: acquisition scan range (centre distance `< scan + r_t`).
    pub attack_move_scan: f32,
    /// Apply SMAC's `abs()` to the per-step reward (default true, as SMAC).
    pub smac_abs_reward: bool,
    /// Stats version tag, logged with results.
    pub stats_version: String,
    /// Start-jitter radius override for episodes reset through [`crate::env::Env`]: `None`
    /// (default) uses each laydown group's own `start_jitter` (default 0.5 cells, see
    /// `docs/LAYDOWNS.md`); `Some(r)` uses `r` for every group (`Some(0.0)`: none).
    /// [`World::reset`] to a hand-made scenario never jitters. Configs serialized before this
    /// field existed load with `None`.
    #[serde(default)]
    pub start_jitter: Option<f32>,
}

impl WorldConfig {
    /// The defaults (SMAC's `sc2` preset; `docs/WORLD.md`, "Presets"): sight 9, shoot 6, all
    /// health features.
    pub fn new(map: MapId) -> Self {
        WorldConfig {
            map,
            bane_damage: BaneDamage::V16,
            sight: 9.0,
            shoot_range: 6.0,
            obs_all_health: true,
            obs_own_health: true,
            reaper_cliff_jump: true,
            attack_jitter: true,
            overlord_attack: OverlordAttack::KeepOrder,
            acquire_slack: 1.0,
            leash: 6.0,
            attack_move_scan: 5.0,
            smac_abs_reward: true,
            stats_version: STATS_VERSION.to_string(),
            start_jitter: None,
        }
    }

    /// [`WorldConfig::new`] without any seeded variation: no attack jitter and no start
    /// jitter, so every episode of a laydown without random placements starts and (for fixed
    /// actions) plays identically. For exact physics checks and for reproducing results
    /// measured before issue 18.
    pub fn exact(map: MapId) -> Self {
        WorldConfig {
            attack_jitter: false,
            start_jitter: Some(0.0),
            ..WorldConfig::new(map)
        }
    }

    /// The `sc2_hard` preset: sight 2, shoot 2, no health features of other units. Own health
    /// stays on (smac_plus keeps `obs_own_health`), which gives the 73 / 43 / 34 obs dims of
    /// `docs/WORLD.md`, "Dimensions".
    pub fn hard(map: MapId) -> Self {
        WorldConfig {
            sight: 2.0,
            shoot_range: 2.0,
            obs_all_health: false,
            ..WorldConfig::new(map)
        }
    }
}

/// Errors of [`World::reset`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// The scenario's units do not match the map's roster.
    #[error("scenario roster does not match map {map}: expected {expected}, found {found}")]
    Roster {
        /// Map name.
        map: &'static str,
        /// The map's roster, e.g. `ally baneling x10, ...`.
        expected: String,
        /// The scenario's roster.
        found: String,
    },
    /// A spawn lies outside `[0, 32)^2` or is not finite.
    #[error("spawn {index} at ({x}, {y}) lies outside the map")]
    OutOfBounds {
        /// Index in `Scenario::spawns`.
        index: usize,
        /// Spawn x.
        x: f32,
        /// Spawn y.
        y: f32,
    },
}

/// End-of-step information (SMAC `info`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Info {
    /// All enemies dead with an ally alive.
    pub won: bool,
    /// The episode hit the step limit (without a win or loss on that step).
    pub timeout: bool,
    /// Number of dead allies.
    pub dead_allies: usize,
    /// Number of dead enemies.
    pub dead_enemies: usize,
}

/// Result of one [`World::step`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepOutcome {
    /// Scaled SMAC reward of this step.
    pub reward: f32,
    /// Whether the episode ended (win, loss, draw or timeout).
    pub terminated: bool,
    /// End-of-step information.
    pub info: Info,
}

/// A read-only view of one unit, for renderers and tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnitView {
    /// Unit type.
    pub kind: UnitKind,
    /// Team.
    pub side: Side,
    /// Centre x.
    pub x: f32,
    /// Centre y.
    pub y: f32,
    /// Hit points (0 when dead).
    pub hp: f32,
    /// Maximum hit points.
    pub hp_max: f32,
    /// Shields.
    pub shield: f32,
    /// Maximum shields.
    pub shield_max: f32,
    /// Alive.
    pub alive: bool,
    /// Collision radius.
    pub radius: f32,
    /// Remaining weapon cooldown in loops.
    pub cooldown: f32,
    /// Flying unit.
    pub air: bool,
    /// Unit index (allies `0..n_agents`, enemies `n_agents..`) of its attack target, if any.
    pub target: Option<usize>,
    /// Point of its current move order, if any.
    pub move_to: Option<(f32, f32)>,
}

/// A unit's current order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Order {
    /// No order.
    Idle,
    /// Move to a point.
    Move(f32, f32),
    /// Attack a unit (global index).
    Attack(usize),
}

/// Internal unit state.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Unit {
    pub kind: UnitKind,
    pub side: Side,
    pub stats: UnitStats,
    pub x: f32,
    pub y: f32,
    pub hp: f32,
    pub shield: f32,
    pub alive: bool,
    pub cooldown: f32,
    pub order: Order,
    /// Velocity of this loop (cells per loop).
    pub vx: f32,
    pub vy: f32,
    /// In weapon reach of its attack target this loop.
    pub firing: bool,
    pub last_damaged: i64,
    pub last_attacker: Option<usize>,
    pub exploded: bool,
    /// Ignores blocked cells (air units, cliff-jumping reapers).
    pub ignores_terrain: bool,
    /// Index of the set bit of its type one-hot.
    pub type_bit: Option<usize>,
}

impl Unit {
    fn dead(kind: UnitKind, side: Side, stats: UnitStats) -> Unit {
        Unit {
            kind,
            side,
            stats,
            x: 0.0,
            y: 0.0,
            hp: 0.0,
            shield: 0.0,
            alive: false,
            cooldown: 0.0,
            order: Order::Idle,
            vx: 0.0,
            vy: 0.0,
            firing: false,
            last_damaged: i64::MIN / 2,
            last_attacker: None,
            exploded: true,
            ignores_terrain: stats.air,
            type_bit: None,
        }
    }

    #[inline]
    pub fn ground(&self) -> bool {
        !self.stats.air
    }
}

/// One pending hit: `attacker`'s weapon hits `target` once.
#[derive(Clone, Copy, Debug)]
struct Hit {
    attacker: usize,
    target: usize,
}

/// Centre distance.
#[inline]
pub(crate) fn dist(a: &Unit, b: &Unit) -> f32 {
    ((a.x - b.x) * (a.x - b.x) + (a.y - b.y) * (a.y - b.y)).sqrt()
}

/// The simulator of one map.
#[derive(Clone, Debug)]
pub struct World {
    pub(crate) cfg: WorldConfig,
    pub(crate) terrain: Terrain,
    fields: Option<&'static DistanceFields>,
    pub(crate) n_agents: usize,
    pub(crate) n_enemies: usize,
    pub(crate) n_actions: usize,
    pub(crate) dims: Dims,
    pub(crate) layout: EgoLayout,
    pub(crate) units: Vec<Unit>,
    pub(crate) last_actions: Vec<usize>,
    /// Whether a step has run since reset (the state's last-action block is zero before).
    pub(crate) actions_taken: bool,
    pub(crate) policy: EnemyPolicy,
    rng: ChaCha8Rng,
    episode_step: u32,
    game_loop: i64,
    terminated: bool,
    info: Info,
    s0: Vec<f32>,
    ego_s0: Vec<f32>,
    hits: Vec<Hit>,
    prev_enemy: Vec<(bool, f32)>,
    /// Coincident-push directions per unit (cos, sin of `i * 0.618 * 2 pi`).
    push_dirs: Vec<(f32, f32)>,
    reward_scale: f32,
    invalid_actions: u64,
}

impl World {
    /// A world for `cfg.map`. Every unit is dead and the world terminated until [`World::reset`].
    pub fn new(cfg: WorldConfig) -> World {
        let map = cfg.map;
        let n_agents = map.n_agents();
        let n_enemies = map.n_enemies();
        let dims = Dims::new(&cfg);
        let layout = EgoLayout::build(&cfg, &dims);
        let mut units = Vec::with_capacity(n_agents + n_enemies);
        for (side, roster) in [(Side::Ally, map.allies()), (Side::Enemy, map.enemies())] {
            for &(kind, count) in roster {
                for _ in 0..count {
                    units.push(Unit::dead(kind, side, kind.stats(cfg.bane_damage)));
                }
            }
        }
        let push_dirs = (0..units.len())
            .map(|i| {
                let a = i as f32 * 0.618 * std::f32::consts::TAU;
                (a.cos(), a.sin())
            })
            .collect();
        let mut w = World {
            terrain: map.terrain(),
            fields: fields_for(map),
            n_agents,
            n_enemies,
            n_actions: map.n_actions(),
            s0: vec![0.0; dims.state],
            ego_s0: vec![0.0; dims.ego * n_agents],
            dims,
            layout,
            units,
            last_actions: vec![0; n_agents],
            actions_taken: false,
            policy: EnemyPolicy::Guard,
            rng: ChaCha8Rng::seed_from_u64(0),
            episode_step: 0,
            game_loop: 0,
            terminated: true,
            info: Info::default(),
            hits: Vec::with_capacity(64),
            prev_enemy: vec![(false, 0.0); n_enemies],
            push_dirs,
            reward_scale: 20.0 / map.max_reward(),
            invalid_actions: 0,
            cfg,
        };
        w.info = w.current_info(false, false);
        w
    }

    /// Reset to `scenario` (allies in any order, sorted here into agent order by
    /// `(MapId::ally_sort_rank, x, y)`; enemies keep their order). `seed` seeds the world's RNG
    /// (used only by `attack_jitter`). On error the world is left unchanged.
    pub fn reset(&mut self, scenario: &Scenario, seed: u64) -> Result<(), WorldError> {
        let map = self.cfg.map;
        // Validate bounds and roster first.
        for (index, s) in scenario.spawns.iter().enumerate() {
            let inside = (0.0..MAP_SIZE_F).contains(&s.x) && (0.0..MAP_SIZE_F).contains(&s.y);
            if !inside {
                return Err(WorldError::OutOfBounds {
                    index,
                    x: s.x,
                    y: s.y,
                });
            }
        }
        let describe = |ally: &[(UnitKind, usize)], enemy: &[(UnitKind, usize)]| {
            let mut parts = Vec::new();
            for (side, r) in [("ally", ally), ("enemy", enemy)] {
                for (k, n) in r {
                    if *n > 0 {
                        parts.push(format!("{side} {} x{n}", k.name()));
                    }
                }
            }
            parts.join(", ")
        };
        let count = |side: Side| -> Vec<(UnitKind, usize)> {
            UnitKind::ALL
                .iter()
                .map(|&k| {
                    let n = scenario
                        .spawns
                        .iter()
                        .filter(|s| s.side == side && s.kind == k)
                        .count();
                    (k, n)
                })
                .collect()
        };
        let expect = |roster: &[(UnitKind, usize)]| -> Vec<(UnitKind, usize)> {
            UnitKind::ALL
                .iter()
                .map(|&k| {
                    let n = roster
                        .iter()
                        .filter(|(rk, _)| *rk == k)
                        .map(|(_, n)| n)
                        .sum();
                    (k, n)
                })
                .collect()
        };
        let (fa, fe) = (count(Side::Ally), count(Side::Enemy));
        let (ea, ee) = (expect(map.allies()), expect(map.enemies()));
        if fa != ea || fe != ee {
            return Err(WorldError::Roster {
                map: map.name(),
                expected: describe(&ea, &ee),
                found: describe(&fa, &fe),
            });
        }

        let mut allies: Vec<_> = scenario
            .spawns
            .iter()
            .filter(|s| s.side == Side::Ally)
            .collect();
        allies.sort_by(|a, b| {
            map.ally_sort_rank(a.kind)
                .cmp(&map.ally_sort_rank(b.kind))
                .then(a.x.total_cmp(&b.x))
                .then(a.y.total_cmp(&b.y))
        });
        let enemies = scenario.spawns.iter().filter(|s| s.side == Side::Enemy);
        self.units.clear();
        for s in allies.into_iter().chain(enemies) {
            let stats = s.kind.stats(self.cfg.bane_damage);
            let ignores_terrain =
                stats.air || (s.kind == UnitKind::Reaper && self.cfg.reaper_cliff_jump);
            let (mut x, mut y) = (s.x, s.y);
            if !ignores_terrain && self.terrain.blocked_at(x, y) {
                if let Some(p) = self.terrain.nearest_free(x, y) {
                    (x, y) = p;
                }
            }
            let type_bit = match s.side {
                Side::Ally => map.ally_type_bit(s.kind),
                Side::Enemy => map.enemy_type_bit(s.kind),
            };
            self.units.push(Unit {
                x: x.min(MAX_COORD),
                y: y.min(MAX_COORD),
                hp: stats.hp,
                shield: stats.shield,
                alive: true,
                exploded: false,
                ignores_terrain,
                type_bit,
                ..Unit::dead(s.kind, s.side, stats)
            });
        }
        self.policy = scenario.enemy_policy;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.episode_step = 0;
        self.game_loop = 0;
        self.terminated = false;
        self.last_actions.fill(0);
        self.actions_taken = false;
        self.hits.clear();
        self.separate();
        self.info = self.current_info(false, false);
        let mut s0 = std::mem::take(&mut self.s0);
        self.state_into(&mut s0);
        self.s0 = s0;
        let mut ego = std::mem::take(&mut self.ego_s0);
        let d = self.dims.ego;
        for a in 0..self.n_agents {
            self.ego_state_into(a, &mut ego[a * d..(a + 1) * d]);
        }
        self.ego_s0 = ego;
        Ok(())
    }

    /// Advance one env step (8 loops) with one action per agent (`actions.len()` must equal
    /// [`World::n_agents`], else this panics). Unavailable actions act as stop / no-op (see the
    /// module docs).
    pub fn step(&mut self, actions: &[usize]) -> StepOutcome {
        assert_eq!(
            actions.len(),
            self.n_agents,
            "one action per agent expected"
        );
        if self.terminated {
            return StepOutcome {
                reward: 0.0,
                terminated: true,
                info: self.info,
            };
        }
        for e in 0..self.n_enemies {
            let u = &self.units[self.n_agents + e];
            self.prev_enemy[e] = (u.alive, u.hp + u.shield);
        }
        for (a, &act) in actions.iter().enumerate() {
            let act = if self.action_available(a, act) {
                act
            } else {
                self.invalid_actions += 1;
                usize::from(self.units[a].alive)
            };
            self.last_actions[a] = act;
            self.apply_action(a, act);
        }
        self.actions_taken = true;
        for _ in 0..LOOPS_PER_STEP {
            self.game_loop_once();
        }
        self.episode_step += 1;

        // Reward (SMAC reward_battle).
        let mut delta = 0.0f32;
        for e in 0..self.n_enemies {
            let (was_alive, prev) = self.prev_enemy[e];
            if !was_alive {
                continue;
            }
            let u = &self.units[self.n_agents + e];
            if u.alive {
                delta += prev - u.hp - u.shield;
            } else {
                delta += prev + 10.0;
            }
        }
        let mut reward = if self.cfg.smac_abs_reward {
            delta.abs()
        } else {
            delta
        };
        let allies_alive = self.units[..self.n_agents].iter().any(|u| u.alive);
        let enemies_alive = self.units[self.n_agents..].iter().any(|u| u.alive);
        let won = !enemies_alive && allies_alive;
        if won {
            reward += 200.0;
        }
        let ended = !enemies_alive || !allies_alive;
        let timeout = !ended && self.episode_step >= self.cfg.map.limit();
        self.terminated = ended || timeout;
        self.info = self.current_info(won, timeout);
        StepOutcome {
            reward: reward * self.reward_scale,
            terminated: self.terminated,
            info: self.info,
        }
    }

    fn current_info(&self, won: bool, timeout: bool) -> Info {
        Info {
            won,
            timeout,
            dead_allies: self.units[..self.n_agents]
                .iter()
                .filter(|u| !u.alive)
                .count(),
            dead_enemies: self.units[self.n_agents..]
                .iter()
                .filter(|u| !u.alive)
                .count(),
        }
    }

    /// Whether action `act` is available to agent `a` (the mask of [`World::avail_actions_into`]).
    pub fn action_available(&self, a: usize, act: usize) -> bool {
        let u = &self.units[a];
        if !u.alive {
            return act == 0;
        }
        match act {
            0 => false,
            1 => true,
            2..=5 => self.can_move(u, act - 2),
            _ if act < self.n_actions => {
                let e = &self.units[self.n_agents + act - 6];
                e.alive && dist(u, e) <= self.cfg.shoot_range
            }
            _ => false,
        }
    }

    /// SMAC `can_move`: the cell one unit ahead in direction `d` (0 N, 1 S, 2 E, 3 W) is in
    /// bounds and, for ground units, not blocked.
    #[inline]
    pub(crate) fn can_move(&self, u: &Unit, d: usize) -> bool {
        let (dx, dy) = DIRS[d];
        let (x, y) = (u.x + dx, u.y + dy);
        if !(0.0..MAP_SIZE_F).contains(&x) || !(0.0..MAP_SIZE_F).contains(&y) {
            return false;
        }
        u.stats.air || !self.terrain.blocked_cell(x as i32, y as i32)
    }

    fn apply_action(&mut self, a: usize, act: usize) {
        let n_agents = self.n_agents;
        let overlord_attack = self.cfg.overlord_attack;
        let u = &mut self.units[a];
        if !u.alive {
            return;
        }
        match act {
            1 => u.order = Order::Idle,
            2..=5 => {
                let (dx, dy) = DIRS[act - 2];
                u.order = Order::Move(
                    (u.x + dx * MOVE_AMOUNT).clamp(0.0, MAX_COORD),
                    (u.y + dy * MOVE_AMOUNT).clamp(0.0, MAX_COORD),
                );
            }
            _ if act >= 6 => {
                if u.stats.weapon.is_some() {
                    u.order = Order::Attack(n_agents + act - 6);
                } else if overlord_attack == OverlordAttack::Stop {
                    u.order = Order::Idle;
                }
            }
            _ => {}
        }
    }

    /// One game loop (steps 1-9 of the module docs).
    fn game_loop_once(&mut self) {
        let n = self.units.len();
        // 1. Enemy policy.
        enemy::update(self);
        // 2. Desired velocity.
        for i in 0..n {
            self.plan(i);
        }
        // 3. Integrate.
        for i in 0..n {
            self.integrate(i);
        }
        // 4. Separation.
        self.separate();
        // 5. Weapons.
        self.hits.clear();
        for i in 0..n {
            let u = self.units[i];
            if !u.alive || !u.firing {
                continue;
            }
            let (Some(w), Order::Attack(t)) = (u.stats.weapon, u.order) else {
                continue;
            };
            if w.suicide {
                self.splash_targets(i);
                let b = &mut self.units[i];
                b.hp = 0.0;
                b.exploded = true;
            } else if u.cooldown <= 0.0 {
                for _ in 0..w.hits {
                    self.hits.push(Hit {
                        attacker: i,
                        target: t,
                    });
                }
                let jitter = if self.cfg.attack_jitter {
                    self.rng.random_range(0..=2u32) as f32
                } else {
                    0.0
                };
                self.units[i].cooldown = w.period_loops + jitter;
            }
        }
        // 6. Apply damage.
        for k in 0..self.hits.len() {
            let h = self.hits[k];
            self.apply_hit(h);
        }
        // 7. Death explosions.
        for i in 0..n {
            let u = &self.units[i];
            if u.alive && u.hp <= 0.0 && !u.exploded && u.kind == UnitKind::Baneling {
                self.units[i].exploded = true;
                self.hits.clear();
                self.splash_targets(i);
                for k in 0..self.hits.len() {
                    let h = self.hits[k];
                    self.apply_hit(h);
                }
            }
        }
        // 8. Timers and regeneration.
        let lp = self.game_loop;
        for u in &mut self.units {
            u.cooldown = (u.cooldown - 1.0).max(0.0);
            if !u.alive || u.hp <= 0.0 {
                continue;
            }
            if u.stats.hp_regen > 0.0 {
                u.hp = (u.hp + u.stats.hp_regen / LOOPS_PER_SEC).min(u.stats.hp);
            }
            if u.stats.shield > 0.0 && lp - u.last_damaged >= SHIELD_REGEN_DELAY_LOOPS as i64 {
                u.shield = (u.shield + SHIELD_REGEN_PER_SEC / LOOPS_PER_SEC).min(u.stats.shield);
            }
        }
        // 9. Deaths.
        for u in &mut self.units {
            if u.alive && u.hp <= 0.0 {
                u.alive = false;
                u.hp = 0.0;
                u.shield = 0.0;
                u.firing = false;
                u.order = Order::Idle;
                u.vx = 0.0;
                u.vy = 0.0;
            }
        }
        self.game_loop += 1;
    }

    /// Push splash hits of baneling `i` on every alive enemy-side ground unit within
    /// `splash + r_t` onto the hit queue.
    fn splash_targets(&mut self, i: usize) {
        let b = self.units[i];
        let Some(w) = b.stats.weapon else { return };
        for (k, t) in self.units.iter().enumerate() {
            if t.side != b.side && t.alive && t.ground() && dist(&b, t) <= w.splash + t.stats.radius
            {
                self.hits.push(Hit {
                    attacker: i,
                    target: k,
                });
            }
        }
    }

    fn apply_hit(&mut self, h: Hit) {
        let w: Weapon = match self.units[h.attacker].stats.weapon {
            Some(w) => w,
            None => return,
        };
        let lp = self.game_loop;
        let t = &mut self.units[h.target];
        let (s, d) = hit_damage(&w, &t.stats, t.shield);
        t.shield -= s;
        t.hp -= d;
        t.last_damaged = lp;
        t.last_attacker = Some(h.attacker);
    }

    /// Step 2 for unit `i`: set `vx, vy, firing`.
    fn plan(&mut self, i: usize) {
        let u = &self.units[i];
        let mut out = (0.0f32, 0.0f32, false);
        let mut clear = false;
        if u.alive {
            let speed = u.stats.speed / LOOPS_PER_SEC;
            match u.order {
                Order::Idle => {}
                Order::Move(px, py) => {
                    let (v0, v1) = self.steer(u, px, py, speed, 0.0);
                    out = (v0, v1, false);
                }
                Order::Attack(t) => {
                    let tu = &self.units[t];
                    if !tu.alive {
                        clear = true;
                    } else if let Some(w) = u.stats.weapon {
                        let reach = w.range + u.stats.radius + tu.stats.radius;
                        if dist(u, tu) <= reach {
                            out.2 = !tu.stats.air || w.hits_air;
                        } else {
                            let (v0, v1) = self.steer(u, tu.x, tu.y, speed, reach * 0.999);
                            out = (v0, v1, false);
                        }
                    }
                }
            }
        }
        let u = &mut self.units[i];
        if clear {
            u.order = Order::Idle;
        }
        (u.vx, u.vy, u.firing) = out;
    }

    /// Velocity (per loop) of `u` heading for `(gx, gy)` at `speed`, stopping `stop_at` short.
    fn steer(&self, u: &Unit, gx: f32, gy: f32, speed: f32, stop_at: f32) -> (f32, f32) {
        let (dx, dy) = (gx - u.x, gy - u.y);
        let d = (dx * dx + dy * dy).sqrt();
        if d <= 1e-6 {
            return (0.0, 0.0);
        }
        let step = speed.min((d - stop_at).max(0.0));
        let (ux, uy) = (dx / d, dy / d);
        if let (Some(f), false) = (self.fields, u.ignores_terrain) {
            let la = LOOKAHEAD.min(d);
            if self.terrain.blocked_at(u.x + ux * la, u.y + uy * la)
                || self.terrain.blocked_at(u.x + ux * step, u.y + uy * step)
            {
                let target = cell_index(
                    gx.clamp(0.0, MAX_COORD) as i32,
                    gy.clamp(0.0, MAX_COORD) as i32,
                );
                if let Some((cx, cy)) = f.next_cell(u.x as i32, u.y as i32, target) {
                    let (wx, wy) = (cx as f32 + 0.5 - u.x, cy as f32 + 0.5 - u.y);
                    let wd = (wx * wx + wy * wy).sqrt();
                    if wd > 1e-6 {
                        return (wx / wd * step, wy / wd * step);
                    }
                }
            }
        }
        (ux * step, uy * step)
    }

    /// Step 3 for unit `i`.
    fn integrate(&mut self, i: usize) {
        let u = self.units[i];
        if !u.alive || (u.vx == 0.0 && u.vy == 0.0) {
            // A move order with nothing left to do (at its point) ends.
            if u.alive && matches!(u.order, Order::Move(..)) {
                self.units[i].order = Order::Idle;
            }
            return;
        }
        let (nx, ny) = self.slide(&u, u.x + u.vx, u.y + u.vy);
        let moved = nx != u.x || ny != u.y;
        let w = &mut self.units[i];
        w.x = nx;
        w.y = ny;
        if let Order::Move(px, py) = w.order {
            let arrived = (px - nx).abs() < 1e-4 && (py - ny).abs() < 1e-4;
            if arrived || !moved {
                w.order = Order::Idle;
            }
        }
    }

    /// Position after moving `u` to `(nx, ny)` with bounds clamping and per-axis sliding.
    #[inline]
    fn slide(&self, u: &Unit, nx: f32, ny: f32) -> (f32, f32) {
        let nx = nx.clamp(0.0, MAX_COORD);
        let ny = ny.clamp(0.0, MAX_COORD);
        if u.ignores_terrain || !self.terrain.blocked_at(nx, ny) {
            (nx, ny)
        } else if !self.terrain.blocked_at(nx, u.y) {
            (nx, u.y)
        } else if !self.terrain.blocked_at(u.x, ny) {
            (u.x, ny)
        } else {
            (u.x, u.y)
        }
    }

    /// Step 4: two passes of pairwise ground separation.
    fn separate(&mut self) {
        let n = self.units.len();
        for _ in 0..2 {
            for i in 0..n {
                if !self.units[i].alive || !self.units[i].ground() {
                    continue;
                }
                for j in i + 1..n {
                    let (a, b) = (&self.units[i], &self.units[j]);
                    if !b.alive || !b.ground() {
                        continue;
                    }
                    let min = a.stats.radius + b.stats.radius;
                    let (dx, dy) = (b.x - a.x, b.y - a.y);
                    let d2 = dx * dx + dy * dy;
                    if d2 >= min * min {
                        continue;
                    }
                    let d = d2.sqrt();
                    let (ux, uy) = if d > 1e-6 {
                        (dx / d, dy / d)
                    } else {
                        self.push_dirs[i]
                    };
                    let half = 0.5 * (min - d);
                    let pa = self.slide(a, a.x - ux * half, a.y - uy * half);
                    let pb = self.slide(b, b.x + ux * half, b.y + uy * half);
                    (self.units[i].x, self.units[i].y) = pa;
                    (self.units[j].x, self.units[j].y) = pb;
                }
            }
        }
    }

    /// Number of agents.
    pub fn n_agents(&self) -> usize {
        self.n_agents
    }
    /// Number of enemies.
    pub fn n_enemies(&self) -> usize {
        self.n_enemies
    }
    /// Number of actions per agent (`6 + n_enemies`).
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }
    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.dims.obs
    }
    /// State length (with the last-action block).
    pub fn state_dim(&self) -> usize {
        self.dims.state
    }
    /// Egocentric state length (state without the last-action block).
    pub fn ego_state_dim(&self) -> usize {
        self.dims.ego
    }
    /// Env steps since reset.
    pub fn episode_step(&self) -> u32 {
        self.episode_step
    }
    /// Game loops since reset.
    pub fn game_loop(&self) -> u64 {
        self.game_loop as u64
    }
    /// Whether the episode has ended (or the world was never reset).
    pub fn terminated(&self) -> bool {
        self.terminated
    }
    /// Info of the last step (or of the reset).
    pub fn info(&self) -> Info {
        self.info
    }
    /// The configuration.
    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }
    /// The ground terrain.
    pub fn terrain(&self) -> &Terrain {
        &self.terrain
    }
    /// The enemy policy of the current episode.
    pub fn enemy_policy(&self) -> EnemyPolicy {
        self.policy
    }
    /// Actions replaced by stop / no-op because they were unavailable, since construction.
    pub fn invalid_actions(&self) -> u64 {
        self.invalid_actions
    }
    /// The last applied action of every agent (after replacement of unavailable ones).
    pub fn last_actions(&self) -> &[usize] {
        &self.last_actions
    }
    /// The state at reset.
    pub fn s0(&self) -> &[f32] {
        &self.s0
    }
    /// Agent `agent`'s egocentric state at reset.
    pub fn ego_s0(&self, agent: usize) -> &[f32] {
        let d = self.dims.ego;
        &self.ego_s0[agent * d..(agent + 1) * d]
    }

    /// All units: allies in agent order, then enemies in scenario order.
    pub fn units(&self) -> impl ExactSizeIterator<Item = UnitView> + '_ {
        self.units.iter().map(|u| UnitView {
            kind: u.kind,
            side: u.side,
            x: u.x,
            y: u.y,
            hp: u.hp,
            hp_max: u.stats.hp,
            shield: u.shield,
            shield_max: u.stats.shield,
            alive: u.alive,
            radius: u.stats.radius,
            cooldown: u.cooldown,
            air: u.stats.air,
            target: match u.order {
                Order::Attack(t) => Some(t),
                _ => None,
            },
            move_to: match u.order {
                Order::Move(x, y) => Some((x, y)),
                _ => None,
            },
        })
    }

    /// Unit `i` (allies `0..n_agents`, then enemies).
    pub fn unit(&self, i: usize) -> UnitView {
        self.units().nth(i).expect("unit index out of range")
    }
}

/// Unit direction of move actions 2..5: N (+y), S (-y), E (+x), W (-x).
pub(crate) const DIRS: [(f32, f32); 4] = [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)];
