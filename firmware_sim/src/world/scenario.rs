//! A sampled initial state: the contract between laydowns (which sample it) and the world
//! (which resets to it).

use super::units::{Side, UnitKind};
use serde::{Deserialize, Serialize};

/// One unit to create at reset.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spawn {
    /// Unit type.
    pub kind: UnitKind,
    /// Team.
    pub side: Side,
    /// Center x in cells, in `[0, 32)`.
    pub x: f32,
    /// Center y in cells, in `[0, 32)`.
    pub y: f32,
}

/// The scripted enemy behaviour (`docs/WORLD.md`, "Enemy policies").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EnemyPolicy {
    /// Walk to the point, acquiring the closest ally within scan range or any attacker.
    AttackMove {
        /// Target point x.
        x: f32,
        /// Target point y.
        y: f32,
    },
    /// Stand; acquire the closest ground ally within reach, retaliate, drop beyond the leash.
    Guard,
    /// Attack-move toward the nearest alive ground ally.
    Hunt,
}

/// A sampled initial state: every unit of both sides and the enemy policy.
///
/// Allies may come in any order: the world sorts them into agent order at reset. Enemies keep
/// their order here (their index in observations).
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    /// Units to create.
    pub spawns: Vec<Spawn>,
    /// Enemy behaviour for the episode.
    pub enemy_policy: EnemyPolicy,
}
