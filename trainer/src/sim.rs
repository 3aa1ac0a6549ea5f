//! [`MarlEnv`] over `firmware_sim`'s world: a map, a laydown (built-in name or file) and
//! seeded resets (the laydown samples the scenario from the episode seed).

use crate::env::{EnvDims, EnvError, MarlEnv, StepResult};
use crate::train::EnvFactory;
use firmware_sim::env::Env;
use firmware_sim::laydown::Laydown;
use firmware_sim::world::{MapId, World, WorldConfig};
use std::sync::Arc;

/// One world with its laydown (`firmware_sim::env::Env`), plus cached visibility.
pub struct SimEnv {
    env: Env,
    dims: EnvDims,
    vis: Vec<bool>,
    done: bool,
}

impl SimEnv {
    /// A world of `map` whose episodes start from `laydown`.
    ///
    /// # Panics
    /// If the laydown is for another map ([`factory`] resolves laydowns for their map, so
    /// this cannot happen there).
    pub fn new(map: MapId, laydown: Arc<Laydown>) -> Self {
        Self::with_world(WorldConfig::new(map), laydown)
    }

    /// A world of `cfg` (its map and knobs) whose episodes start from `laydown`.
    ///
    /// # Panics
    /// If the laydown is for another map or `cfg` is invalid ([`factory_for`] checks both).
    pub fn with_world(cfg: WorldConfig, laydown: Arc<Laydown>) -> Self {
        let map = cfg.map;
        let env =
            Env::new(cfg, Laydown::clone(&laydown)).unwrap_or_else(|e| panic!("SimEnv::new: {e}"));
        let world = env.world();
        let n_units = world.n_agents() + world.n_enemies();
        let dims = EnvDims {
            n_agents: world.n_agents(),
            n_actions: world.n_actions(),
            obs_dim: world.obs_dim(),
            state_dim: world.state_dim(),
            ego_dim: world.ego_state_dim(),
            n_units,
            episode_limit: map.limit() as usize,
        };
        let vis = vec![false; dims.n_agents * n_units];
        SimEnv {
            env,
            dims,
            vis,
            done: true,
        }
    }

    /// The wrapped world.
    pub fn world(&self) -> &World {
        self.env.world()
    }
}

impl MarlEnv for SimEnv {
    fn dims(&self) -> EnvDims {
        self.dims
    }

    fn reset(&mut self, seed: u64) -> Result<(), EnvError> {
        self.env.reset(seed).map_err(|e| {
            // The world's reason is the source of `e`: keep it in the message.
            let cause = std::error::Error::source(&e)
                .map(|s| format!(": {s}"))
                .unwrap_or_default();
            EnvError::Reset(format!("{e}{cause}"))
        })?;
        self.env.world().visibility_into(&mut self.vis);
        self.done = false;
        Ok(())
    }

    fn step(&mut self, actions: &[usize]) -> Result<StepResult, EnvError> {
        if self.done {
            return Err(EnvError::Step("episode is over".into()));
        }
        let o = self.env.step(actions);
        self.env.world().visibility_into(&mut self.vis);
        self.done = o.terminated;
        Ok(StepResult {
            reward: o.reward,
            done: o.terminated,
            timeout: o.info.timeout,
            won: o.info.won,
        })
    }

    fn obs_into(&self, agent: usize, out: &mut [f32]) {
        self.world().obs_into(agent, out);
    }

    fn state_into(&self, out: &mut [f32]) {
        self.world().state_into(out);
    }

    fn avail_into(&self, agent: usize, out: &mut [bool]) {
        self.world().avail_actions_into(agent, out);
    }

    fn ego_state_into(&self, agent: usize, out: &mut [f32]) {
        self.world().ego_state_into(agent, out);
    }

    fn ego_s0_into(&self, agent: usize, out: &mut [f32]) {
        out.copy_from_slice(self.world().ego_s0(agent));
    }

    fn visibility_into(&self, agent: usize, out: &mut [bool]) {
        let u = self.dims.n_units;
        out.copy_from_slice(&self.vis[agent * u..(agent + 1) * u]);
    }

    fn positions_into(&self, out: &mut [f32]) {
        for (i, u) in self.world().units().take(self.dims.n_agents).enumerate() {
            out[2 * i] = u.x;
            out[2 * i + 1] = u.y;
        }
    }

    fn alive(&self, agent: usize) -> bool {
        self.world().unit(agent).alive
    }
}

/// A factory of [`SimEnv`]s for a map name and a laydown name or file (the world's default
/// knobs).
pub fn factory(map: &str, laydown: &str) -> Result<Box<EnvFactory<'static>>, EnvError> {
    factory_with(map, laydown, &crate::config::WorldSettings::default())
}

/// The environment factory of a run of `cfg` on `laydown`: the toy game for the map `toy`,
/// else [`SimEnv`]s of `cfg.map` with the run's `[world]` settings.
pub fn factory_for(
    cfg: &crate::config::TrainConfig,
    laydown: &str,
) -> Result<Box<EnvFactory<'static>>, EnvError> {
    if cfg.map == "toy" {
        return Ok(Box::new(|_w| {
            Ok(Box::new(crate::env::ToyEnv::new(3, 4, 8)) as Box<dyn MarlEnv>)
        }));
    }
    factory_with(&cfg.map, laydown, &cfg.world)
}

/// [`factory`] with the world knobs of `world`.
pub fn factory_with(
    map: &str,
    laydown: &str,
    world: &crate::config::WorldSettings,
) -> Result<Box<EnvFactory<'static>>, EnvError> {
    let map_id = MapId::from_name(map).ok_or_else(|| {
        let known: Vec<&str> = MapId::ALL.iter().map(|m| m.name()).collect();
        EnvError::Setup(format!(
            "unknown map '{map}' (known: {}, toy)",
            known.join(", ")
        ))
    })?;
    let lay =
        Arc::new(Laydown::resolve(map_id, laydown).map_err(|e| EnvError::Setup(e.to_string()))?);
    let wc = world.world_config(map_id);
    // Refuse a bad world config here rather than panic in a worker.
    Env::new(wc.clone(), Laydown::clone(&lay)).map_err(|e| EnvError::Setup(e.to_string()))?;
    Ok(Box::new(move |_w| {
        Ok(Box::new(SimEnv::with_world(wc.clone(), lay.clone())) as Box<dyn MarlEnv>)
    }))
}
