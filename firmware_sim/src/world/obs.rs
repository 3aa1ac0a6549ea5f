//! Observations, state, masks, visibility, egocentric state and the COP merge layout.
//!
//! # Layouts (SMAC; `docs/WORLD.md`, "Observation, state and COP views")
//! Observation of agent `i` (all zero when `i` is dead):
//! `[move(4) | enemy e: attackable, dist/sight, dx/sight, dy/sight, (health, (shield))?, type |
//!  other ally j (j != i, in agent order): 1, dist/sight, dx/sight, dy/sight, (health,
//!  (shield))?, type | own: (health, (shield))?, type]`, with `dx = x_unit - x_i`. Health
//! features of others exist when `obs_all_health`, own health when `obs_own_health`; shield
//! features only on 3s_vs_5z; type one-hots only on the `1o` maps. A unit that is dead or at
//! distance `>= sight` has an all-zero block.
//!
//! State: `[ally a: health, cooldown/max_cd, (x-16)/32, (y-16)/32, (shield), type |
//! enemy e: health, (x-16)/32, (y-16)/32, (shield), type | last action one-hot per agent]`.
//! Dead units' rows are zero; the last-action block is zero until the first step.
//!
//! Egocentric state of agent `i`: the state's unit rows with positions `(x_j - x_i)/32,
//! (y_j - y_i)/32` (so agent i's own position is 0) and no last-action block.
//!
//! # COP merge layout ([`EgoLayout`])
//! For every ego-state dimension `d`, [`EgoLayout::dims`]`[d]` names the unit slot and field,
//! and [`EgoLayout::source`]`(i, d)` says how agent `i`'s observation supplies it:
//! `None` when the observation never carries it (cooldowns; health in presets without health
//! features), else an [`ObsSource`]: the value is `obs[obs_index] * scale` (or the constant 0 for
//! agent i's own position, `obs_index == None`), valid exactly when the unit's obs block
//! `obs[gate_start .. gate_start + gate_len]` is not all zero (the unit is alive and within
//! sight; for agent i's own row: agent i is alive). Scales: health, shield and type 1; `dx, dy`
//! `sight / 32` (obs positions are divided by sight, ego positions by 32). This is the merge
//! layout of `docs/WORLD.md`, "COP views"; [`EgoLayout::apply`] evaluates it, returning the
//! partial ego state and its mask (`true`: supplied by the observation).

use super::sim::WorldConfig;
use super::sim::{World, DIRS};
use super::terrain::MAP_SIZE_F;
use serde::{Deserialize, Serialize};

/// Precomputed feature sizes and offsets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Dims {
    pub shield: bool,
    pub type_bits: usize,
    /// Health features of other units in obs (0, 1 or 2).
    pub health: usize,
    /// Own health features in obs (0, 1 or 2).
    pub own_health: usize,
    pub nf_en: usize,
    pub nf_al: usize,
    pub own: usize,
    pub al_off: usize,
    pub own_off: usize,
    pub obs: usize,
    pub ally_row: usize,
    pub enemy_row: usize,
    pub enemy_off: usize,
    pub ego: usize,
    pub state: usize,
}

impl Dims {
    pub fn new(cfg: &WorldConfig) -> Dims {
        let map = cfg.map;
        let (na, ne) = (map.n_agents(), map.n_enemies());
        let shield = map.has_shields();
        let type_bits = map.unit_type_bits();
        let hp = 1 + usize::from(shield);
        let health = if cfg.obs_all_health { hp } else { 0 };
        let own_health = if cfg.obs_own_health { hp } else { 0 };
        let nf_en = 4 + health + type_bits;
        let nf_al = 4 + health + type_bits;
        let own = own_health + type_bits;
        let al_off = 4 + ne * nf_en;
        let own_off = al_off + (na - 1) * nf_al;
        let ally_row = 4 + usize::from(shield) + type_bits;
        let enemy_row = 3 + usize::from(shield) + type_bits;
        let enemy_off = na * ally_row;
        let ego = enemy_off + ne * enemy_row;
        Dims {
            shield,
            type_bits,
            health,
            own_health,
            nf_en,
            nf_al,
            own,
            al_off,
            own_off,
            obs: own_off + own,
            ally_row,
            enemy_row,
            enemy_off,
            ego,
            state: ego + na * map.n_actions(),
        }
    }

    /// Obs block offset of ally `j` in agent `i`'s observation (`j != i`).
    #[inline]
    pub fn ally_block(&self, i: usize, j: usize) -> usize {
        let k = if j < i { j } else { j - 1 };
        self.al_off + k * self.nf_al
    }
}

/// Which unit an ego-state dimension describes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum EgoUnit {
    /// Ally (agent) `j`.
    Ally(usize),
    /// Enemy `e`.
    Enemy(usize),
}

/// Which feature of a unit an ego-state dimension holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum EgoField {
    /// Health / max health.
    Health,
    /// Weapon cooldown / max_cd (allies only; never observed).
    Cooldown,
    /// `(x_unit - x_agent) / 32`.
    Dx,
    /// `(y_unit - y_agent) / 32`.
    Dy,
    /// Shield / max shield (3s_vs_5z only).
    Shield,
    /// Bit `k` of the type one-hot.
    Type(usize),
}

/// One ego-state dimension: the unit slot and the field.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EgoDim {
    /// Unit slot.
    pub unit: EgoUnit,
    /// Field.
    pub field: EgoField,
}

/// How one agent's observation supplies one ego-state dimension (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsSource {
    /// Start of the unit's obs block: the value is valid when the block is not all zero.
    pub gate_start: usize,
    /// Length of that block.
    pub gate_len: usize,
    /// Obs index holding the value (`None`: the constant 0, the agent's own position).
    pub obs_index: Option<usize>,
    /// Multiplier from obs value to ego-state value.
    pub scale: f32,
}

/// The COP merge layout of a world configuration (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EgoLayout {
    /// Number of agents.
    pub n_agents: usize,
    /// Observation length.
    pub obs_dim: usize,
    /// Ego-state length.
    pub ego_dim: usize,
    /// Unit slot and field of every ego-state dimension (`ego_dim` entries).
    pub dims: Vec<EgoDim>,
    /// `sources[agent * ego_dim + d]`: how `agent`'s observation supplies dimension `d`.
    pub sources: Vec<Option<ObsSource>>,
}

impl EgoLayout {
    pub(crate) fn build(cfg: &WorldConfig, dims: &Dims) -> EgoLayout {
        let map = cfg.map;
        let (na, ne) = (map.n_agents(), map.n_enemies());
        let pos_scale = cfg.sight / MAP_SIZE_F;
        let mut layout_dims = Vec::with_capacity(dims.ego);
        for j in 0..na {
            layout_dims.push(EgoDim {
                unit: EgoUnit::Ally(j),
                field: EgoField::Health,
            });
            layout_dims.push(EgoDim {
                unit: EgoUnit::Ally(j),
                field: EgoField::Cooldown,
            });
            layout_dims.push(EgoDim {
                unit: EgoUnit::Ally(j),
                field: EgoField::Dx,
            });
            layout_dims.push(EgoDim {
                unit: EgoUnit::Ally(j),
                field: EgoField::Dy,
            });
            if dims.shield {
                layout_dims.push(EgoDim {
                    unit: EgoUnit::Ally(j),
                    field: EgoField::Shield,
                });
            }
            for k in 0..dims.type_bits {
                layout_dims.push(EgoDim {
                    unit: EgoUnit::Ally(j),
                    field: EgoField::Type(k),
                });
            }
        }
        for e in 0..ne {
            layout_dims.push(EgoDim {
                unit: EgoUnit::Enemy(e),
                field: EgoField::Health,
            });
            layout_dims.push(EgoDim {
                unit: EgoUnit::Enemy(e),
                field: EgoField::Dx,
            });
            layout_dims.push(EgoDim {
                unit: EgoUnit::Enemy(e),
                field: EgoField::Dy,
            });
            if dims.shield {
                layout_dims.push(EgoDim {
                    unit: EgoUnit::Enemy(e),
                    field: EgoField::Shield,
                });
            }
            for k in 0..dims.type_bits {
                layout_dims.push(EgoDim {
                    unit: EgoUnit::Enemy(e),
                    field: EgoField::Type(k),
                });
            }
        }
        debug_assert_eq!(layout_dims.len(), dims.ego);

        let mut sources = Vec::with_capacity(na * dims.ego);
        for i in 0..na {
            for d in &layout_dims {
                let src = match d.unit {
                    EgoUnit::Ally(j) if j == i => {
                        // Own row: own feats block; gate on it (or on the move bits when empty).
                        let (gs, gl) = if dims.own > 0 {
                            (dims.own_off, dims.own)
                        } else {
                            (0, 4)
                        };
                        let own = |index: Option<usize>| ObsSource {
                            gate_start: gs,
                            gate_len: gl,
                            obs_index: index,
                            scale: 1.0,
                        };
                        match d.field {
                            EgoField::Health if dims.own_health > 0 => {
                                Some(own(Some(dims.own_off)))
                            }
                            EgoField::Shield if dims.own_health > 1 => {
                                Some(own(Some(dims.own_off + 1)))
                            }
                            EgoField::Dx | EgoField::Dy => Some(own(None)),
                            EgoField::Type(k) => {
                                Some(own(Some(dims.own_off + dims.own_health + k)))
                            }
                            _ => None,
                        }
                    }
                    EgoUnit::Ally(_) | EgoUnit::Enemy(_) => {
                        let b = match d.unit {
                            EgoUnit::Ally(j) => dims.ally_block(i, j),
                            EgoUnit::Enemy(e) => 4 + e * dims.nf_en,
                        };
                        let src = |index: usize, scale: f32| ObsSource {
                            gate_start: b,
                            gate_len: dims.nf_al,
                            obs_index: Some(index),
                            scale,
                        };
                        match d.field {
                            EgoField::Health if dims.health > 0 => Some(src(b + 4, 1.0)),
                            EgoField::Shield if dims.health > 1 => Some(src(b + 5, 1.0)),
                            EgoField::Dx => Some(src(b + 2, pos_scale)),
                            EgoField::Dy => Some(src(b + 3, pos_scale)),
                            EgoField::Type(k) => Some(src(b + 4 + dims.health + k, 1.0)),
                            _ => None,
                        }
                    }
                };
                sources.push(src);
            }
        }
        EgoLayout {
            n_agents: na,
            obs_dim: dims.obs,
            ego_dim: dims.ego,
            dims: layout_dims,
            sources,
        }
    }

    /// How `agent`'s observation supplies ego-state dimension `d` (`None`: never).
    pub fn source(&self, agent: usize, d: usize) -> Option<&ObsSource> {
        self.sources[agent * self.ego_dim + d].as_ref()
    }

    /// The partial ego state that `obs` (agent `agent`'s observation) implies: `out[d]` is the
    /// value and `mask[d]` true where the observation supplies dimension `d`; elsewhere
    /// `out[d] = 0` and `mask[d] = false`. Slices must have `obs_dim` / `ego_dim` entries.
    pub fn apply(&self, agent: usize, obs: &[f32], out: &mut [f32], mask: &mut [bool]) {
        assert_eq!(obs.len(), self.obs_dim, "obs length");
        assert_eq!(out.len(), self.ego_dim, "ego-state length");
        assert_eq!(mask.len(), self.ego_dim, "mask length");
        let srcs = &self.sources[agent * self.ego_dim..(agent + 1) * self.ego_dim];
        for (d, src) in srcs.iter().enumerate() {
            let (v, m) = match src {
                Some(s)
                    if obs[s.gate_start..s.gate_start + s.gate_len]
                        .iter()
                        .any(|&x| x != 0.0) =>
                {
                    (s.obs_index.map_or(0.0, |k| obs[k] * s.scale), true)
                }
                _ => (0.0, false),
            };
            out[d] = v;
            mask[d] = m;
        }
    }
}

impl World {
    /// Write agent `agent`'s observation into `out` (`obs_dim` entries).
    pub fn obs_into(&self, agent: usize, out: &mut [f32]) {
        let d = &self.dims;
        assert_eq!(out.len(), d.obs, "obs length");
        out.fill(0.0);
        let u = &self.units[agent];
        if !u.alive {
            return;
        }
        let (sight, shoot) = (self.cfg.sight, self.cfg.shoot_range);
        for (k, o) in out[..4].iter_mut().enumerate() {
            *o = f32::from(u8::from(self.can_move(u, k)));
        }
        let na = self.n_agents;
        for (j, t) in self.units.iter().enumerate() {
            if j == agent || !t.alive {
                continue;
            }
            let (dx, dy) = (t.x - u.x, t.y - u.y);
            let dist = (dx * dx + dy * dy).sqrt();
            if dist >= sight {
                continue;
            }
            let b = if j < na {
                d.ally_block(agent, j)
            } else {
                4 + (j - na) * d.nf_en
            };
            let blk = &mut out[b..b + if j < na { d.nf_al } else { d.nf_en }];
            blk[0] = if j < na {
                1.0
            } else {
                f32::from(u8::from(dist <= shoot))
            };
            blk[1] = dist / sight;
            blk[2] = dx / sight;
            blk[3] = dy / sight;
            let mut k = 4;
            if d.health > 0 {
                blk[k] = t.hp / t.stats.hp;
                k += 1;
                if d.shield {
                    blk[k] = t.shield / t.stats.shield;
                    k += 1;
                }
            }
            if let Some(bit) = t.type_bit {
                blk[k + bit] = 1.0;
            }
        }
        let own = &mut out[d.own_off..];
        let mut k = 0;
        if d.own_health > 0 {
            own[0] = u.hp / u.stats.hp;
            k = 1;
            if d.shield {
                own[1] = u.shield / u.stats.shield;
                k = 2;
            }
        }
        if let Some(bit) = u.type_bit {
            own[k + bit] = 1.0;
        }
    }

    /// Write the unit rows of the state with positions relative to `origin` (`None`: the map
    /// centre, scaled as SMAC) into `out[..ego_dim]`.
    fn unit_rows(&self, origin: Option<(f32, f32)>, out: &mut [f32]) {
        let d = &self.dims;
        let (ox, oy) = origin.unwrap_or((16.0, 16.0));
        out[..d.ego].fill(0.0);
        let na = self.n_agents;
        for (j, u) in self.units.iter().enumerate() {
            if !u.alive {
                continue;
            }
            let (b, row) = if j < na {
                (j * d.ally_row, d.ally_row)
            } else {
                (d.enemy_off + (j - na) * d.enemy_row, d.enemy_row)
            };
            let r = &mut out[b..b + row];
            r[0] = u.hp / u.stats.hp;
            let mut k = 1;
            if j < na {
                r[1] = u.cooldown / u.kind.max_cooldown();
                k = 2;
            }
            r[k] = (u.x - ox) / MAP_SIZE_F;
            r[k + 1] = (u.y - oy) / MAP_SIZE_F;
            k += 2;
            if d.shield {
                r[k] = u.shield / u.stats.shield;
                k += 1;
            }
            if let Some(bit) = u.type_bit {
                r[k + bit] = 1.0;
            }
        }
    }

    /// Write the global state into `out` (`state_dim` entries).
    pub fn state_into(&self, out: &mut [f32]) {
        let d = &self.dims;
        assert_eq!(out.len(), d.state, "state length");
        self.unit_rows(None, out);
        let acts = &mut out[d.ego..];
        acts.fill(0.0);
        if self.actions_taken {
            for (a, &act) in self.last_actions.iter().enumerate() {
                acts[a * self.n_actions + act] = 1.0;
            }
        }
    }

    /// Write agent `agent`'s egocentric state into `out` (`ego_state_dim` entries).
    pub fn ego_state_into(&self, agent: usize, out: &mut [f32]) {
        assert_eq!(out.len(), self.dims.ego, "ego-state length");
        let u = &self.units[agent];
        self.unit_rows(Some((u.x, u.y)), out);
    }

    /// Write agent `agent`'s available-action mask into `out` (`n_actions` entries).
    pub fn avail_actions_into(&self, agent: usize, out: &mut [bool]) {
        assert_eq!(out.len(), self.n_actions, "mask length");
        let u = &self.units[agent];
        if !u.alive {
            out.fill(false);
            out[0] = true;
            return;
        }
        out[0] = false;
        out[1] = true;
        for k in 0..4 {
            out[2 + k] = self.can_move(u, k);
        }
        let shoot = self.cfg.shoot_range;
        for (e, o) in out[6..].iter_mut().enumerate() {
            let t = &self.units[self.n_agents + e];
            *o = t.alive && super::sim::dist(u, t) <= shoot;
        }
    }

    /// Write the visibility matrix, row-major `[n_agents][n_agents + n_enemies]`:
    /// `alive_i && alive_j && dist < sight` (an alive agent sees itself).
    pub fn visibility_into(&self, out: &mut [bool]) {
        let n = self.units.len();
        assert_eq!(out.len(), self.n_agents * n, "visibility length");
        let sight = self.cfg.sight;
        for i in 0..self.n_agents {
            let u = &self.units[i];
            for (j, t) in self.units.iter().enumerate() {
                out[i * n + j] = u.alive && t.alive && super::sim::dist(u, t) < sight;
            }
        }
    }

    /// The COP merge layout (see the module docs of [`super::obs`]).
    pub fn ego_layout(&self) -> EgoLayout {
        self.layout.clone()
    }

    /// Apply [`World::ego_layout`] to `obs` (agent `agent`'s observation): partial ego state
    /// into `out`, and `mask[d]` true where the observation supplies dimension `d`.
    pub fn obs_to_ego_state_into(
        &self,
        agent: usize,
        obs: &[f32],
        out: &mut [f32],
        mask: &mut [bool],
    ) {
        self.layout.apply(agent, obs, out, mask);
    }
}

// Keep the direction table in sync with the move bits of the observation (N, S, E, W).
const _: () = assert!(DIRS.len() == 4);
