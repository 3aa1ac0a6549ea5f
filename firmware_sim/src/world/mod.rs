//! The world: a deterministic SMAC-like combat simulator (specified in `docs/WORLD.md`).
//!
//! [`World`] runs one map: [`World::reset`] to a [`Scenario`] (sampled by a laydown),
//! [`World::step`] with one action per agent, and the SMAC views written into caller buffers
//! ([`World::obs_into`], [`World::state_into`], [`World::avail_actions_into`],
//! [`World::visibility_into`], [`World::ego_state_into`]) so that the hot path allocates
//! nothing. See [`sim`] for the step semantics and the choices that are ours,
//! [`enemy`] for the scripted enemies, [`obs`] for the feature layouts and the COP merge
//! layout, and [`path`] for ground routing.

pub mod enemy;
pub mod maps;
pub mod obs;
pub mod path;
pub mod scenario;
pub mod sim;
pub mod terrain;
pub mod units;

pub use maps::MapId;
pub use obs::{EgoDim, EgoField, EgoLayout, EgoUnit, ObsSource};
pub use scenario::{EnemyPolicy, Scenario, Spawn};
pub use sim::{Info, OverlordAttack, StepOutcome, UnitView, World, WorldConfig, WorldError};
pub use terrain::Terrain;
pub use units::{BaneDamage, Side, UnitKind};
