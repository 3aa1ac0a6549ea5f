//! The world: a deterministic SMAC-like combat simulator (spec `world.md`).

pub mod maps;
pub mod scenario;
pub mod terrain;
pub mod units;

pub use maps::MapId;
pub use scenario::{EnemyPolicy, Scenario, Spawn};
pub use terrain::Terrain;
pub use units::{BaneDamage, Side, UnitKind};
