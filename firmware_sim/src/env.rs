//! Episode wrapper: a [`World`] plus the [`Laydown`] its episodes start from, reset by an
//! episode seed (`docs/WORLD.md`, "Seeded randomness" and "Evaluation protocol").
//!
//! ```
//! use firmware_sim::env::{episode_seed, Env};
//! use firmware_sim::laydown::Laydown;
//! use firmware_sim::world::{MapId, WorldConfig};
//!
//! let map = MapId::S3VsZ5;
//! let mut env = Env::new(WorldConfig::new(map), Laydown::builtin(map, "test1").unwrap()).unwrap();
//! env.reset(episode_seed(112358, "test1", 0, 0)).unwrap();
//! let out = env.step(&vec![1; env.n_agents()]);
//! assert!(!out.terminated);
//! ```
//!
//! # Episode seeds
//! [`episode_seed`] hashes `(master, laydown name, worker, episode)` with a SplitMix64 chain:
//! ```text
//! mix(z)   = SplitMix64 finalizer of z + 0x9E3779B97F4A7C15
//! name_h   = h := mix(len); for each 8-byte little-endian chunk c (last one zero-padded): h := mix(h ^ c)
//! seed     = mix(mix(mix(mix(master) ^ name_h) ^ worker) ^ episode)
//! ```
//! [`Env::reset`] seeds a `ChaCha8Rng` with the episode seed to sample the scenario (the
//! laydown's placements, then its start jitter, with the radius of
//! [`WorldConfig::start_jitter`] when that is set), and hands the world
//! `mix(seed ^ WORLD_SALT)` for its own RNG (attack jitter), so the two streams are unrelated.

use crate::laydown::Laydown;
use crate::world::{
    MapId, Scenario, StepOutcome, Terrain, UnitView, World, WorldConfig, WorldError,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Salt mixed into the episode seed to derive the world's own RNG seed.
pub const WORLD_SALT: u64 = 0x5745_524C_445F_524E; // "WERLD_RN"

/// The SplitMix64 step: add the golden gamma, then the finalizer (Steele, Lea, Flood 2014).
#[inline]
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hash of a laydown name (see the module docs): length first, then 8-byte chunks.
pub fn name_hash(name: &str) -> u64 {
    let bytes = name.as_bytes();
    let mut h = splitmix64(bytes.len() as u64);
    for chunk in bytes.chunks(8) {
        let mut b = [0u8; 8];
        b[..chunk.len()].copy_from_slice(chunk);
        h = splitmix64(h ^ u64::from_le_bytes(b));
    }
    h
}

/// Seed of episode `episode` of worker `worker` on laydown `laydown` under `master`.
pub fn episode_seed(master: u64, laydown: &str, worker: u64, episode: u64) -> u64 {
    let h = splitmix64(master);
    let h = splitmix64(h ^ name_hash(laydown));
    let h = splitmix64(h ^ worker);
    splitmix64(h ^ episode)
}

/// Errors of [`Env`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    /// The laydown is for another map than the world config.
    #[error("laydown {laydown:?} is for map {laydown_map}, the world config for {world_map}")]
    MapMismatch {
        /// Laydown name.
        laydown: String,
        /// The laydown's map.
        laydown_map: &'static str,
        /// The config's map.
        world_map: &'static str,
    },
    /// The world rejected the sampled scenario (a laydown bug: validation should prevent it).
    #[error("world reset failed")]
    World(#[from] WorldError),
    /// `WorldConfig::start_jitter` is negative or not finite.
    #[error("start_jitter {0} must be a finite radius >= 0 (0 turns the start jitter off)")]
    StartJitter(f32),
}

/// A world and the laydown its episodes start from.
#[derive(Clone, Debug)]
pub struct Env {
    world: World,
    laydown: Laydown,
    scenario: Option<Scenario>,
    seed: u64,
}

impl Env {
    /// A world for `cfg` whose episodes start from `laydown` (same map). Call
    /// [`Env::reset`] before stepping.
    pub fn new(cfg: WorldConfig, laydown: Laydown) -> Result<Env, EnvError> {
        if let Some(r) = cfg.start_jitter {
            if !(r.is_finite() && r >= 0.0) {
                return Err(EnvError::StartJitter(r));
            }
        }
        if cfg.map != laydown.map() {
            return Err(EnvError::MapMismatch {
                laydown: laydown.name().to_string(),
                laydown_map: laydown.map().name(),
                world_map: cfg.map.name(),
            });
        }
        Ok(Env {
            world: World::new(cfg),
            laydown,
            scenario: None,
            seed: 0,
        })
    }

    /// Start an episode: sample the scenario from a `ChaCha8Rng` seeded with `episode_seed`
    /// (start jitter radius: [`WorldConfig::start_jitter`], else the laydown's), then reset
    /// the world to it. Same seed, same episode start.
    pub fn reset(&mut self, episode_seed: u64) -> Result<(), EnvError> {
        let mut rng = ChaCha8Rng::seed_from_u64(episode_seed);
        let jitter = self.world.config().start_jitter;
        let scenario = self.laydown.sample_with_jitter(&mut rng, jitter);
        self.world
            .reset(&scenario, splitmix64(episode_seed ^ WORLD_SALT))?;
        self.scenario = Some(scenario);
        self.seed = episode_seed;
        Ok(())
    }

    /// Advance one env step (see [`World::step`]).
    pub fn step(&mut self, actions: &[usize]) -> StepOutcome {
        self.world.step(actions)
    }

    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The world, mutably (e.g. to reset it to a hand-made scenario).
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// The laydown.
    pub fn laydown(&self) -> &Laydown {
        &self.laydown
    }

    /// The scenario of the current episode (`None` before the first reset).
    pub fn scenario(&self) -> Option<&Scenario> {
        self.scenario.as_ref()
    }

    /// The seed of the current episode (0 before the first reset).
    pub fn episode_seed(&self) -> u64 {
        self.seed
    }

    /// The map.
    pub fn map(&self) -> MapId {
        self.laydown.map()
    }

    /// The world config.
    pub fn config(&self) -> &WorldConfig {
        self.world.config()
    }

    /// The terrain.
    pub fn terrain(&self) -> &Terrain {
        self.world.terrain()
    }

    /// Number of agents.
    pub fn n_agents(&self) -> usize {
        self.world.n_agents()
    }

    /// Number of actions per agent.
    pub fn n_actions(&self) -> usize {
        self.world.n_actions()
    }

    /// Observation length per agent.
    pub fn obs_dim(&self) -> usize {
        self.world.obs_dim()
    }

    /// State length.
    pub fn state_dim(&self) -> usize {
        self.world.state_dim()
    }

    /// Write agent `agent`'s observation into `out` (see [`World::obs_into`]).
    pub fn obs_into(&self, agent: usize, out: &mut [f32]) {
        self.world.obs_into(agent, out)
    }

    /// Write the global state into `out` (see [`World::state_into`]).
    pub fn state_into(&self, out: &mut [f32]) {
        self.world.state_into(out)
    }

    /// Write agent `agent`'s available-action mask into `out`.
    pub fn avail_actions_into(&self, agent: usize, out: &mut [bool]) {
        self.world.avail_actions_into(agent, out)
    }

    /// Write the visibility (COP) mask into `out` (see [`World::visibility_into`]).
    pub fn visibility_into(&self, out: &mut [bool]) {
        self.world.visibility_into(out)
    }

    /// Write agent `agent`'s egocentric state into `out` (see [`World::ego_state_into`]).
    pub fn ego_state_into(&self, agent: usize, out: &mut [f32]) {
        self.world.ego_state_into(agent, out)
    }

    /// All units (allies, then enemies).
    pub fn units(&self) -> impl ExactSizeIterator<Item = UnitView> + '_ {
        self.world.units()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_matches_the_reference_sequence() {
        // SplitMix64 seeded with 0: first outputs of the reference generator (state += gamma).
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(splitmix64(0x9E37_79B9_7F4A_7C15), 0x6E78_9E6A_A1B9_65F4);
    }
}
