//! The world-to-agent adapter: what a deployed runtime agent needs to know about a world. It
//! builds the runtime [`Spec`] of the COP architecture for a world config ([`spec_for_map`]:
//! dims, the observation block layout and the COP merge table, read from the world's
//! [`EgoLayout`] and checked against the runtime's block rule) and checks a model against a world
//! ([`check_model`]). One definition, used by the swarm (`crate::swarm`), the trainer's COP
//! method and its export, so the layout a model is trained on is the one it is deployed with.

use crate::world::{EgoField, EgoLayout, EgoUnit, World, WorldConfig};
use runtime::spec::{
    heads_for, MergeEntry, MsgBits, ObsLayout, QuantScheme, Spec, DEFAULT_WIDTHS, NO_OBS,
};

/// The world and the runtime spec disagree, or the world's layout does not fit the runtime.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AdapterError {
    /// The model's spec does not fit the world (map name or a dimension differs).
    #[error(
        "model does not match the world: {field} is {model} in the model, {world} in the world \
         ({map}{preset}); use a model trained for this map and observation preset"
    )]
    ModelMismatch {
        /// The differing field.
        field: &'static str,
        /// The model's value.
        model: String,
        /// The world's value.
        world: String,
        /// The world's map.
        map: &'static str,
        /// `""` or `" hard preset"`.
        preset: &'static str,
    },
    /// [`spec_for_map`]: the world's layout does not fit the runtime's capacities or its
    /// observation block rule.
    #[error("cannot build a runtime spec for {map}: {reason}")]
    Spec {
        /// Map.
        map: &'static str,
        /// Why.
        reason: String,
    },
}

/// Which ego dims describe which unit slot, and where each slot's health and position are.
#[derive(Clone, Debug)]
pub(crate) struct UnitIndex {
    /// Unit slot of every ego dim.
    pub(crate) dim_unit: Vec<usize>,
    /// Per unit slot: ego dims of health, dx, dy.
    pub(crate) health: Vec<usize>,
    pub(crate) dx: Vec<usize>,
    pub(crate) dy: Vec<usize>,
}

impl UnitIndex {
    pub(crate) fn new(lay: &EgoLayout, n_agents: usize, n_units: usize) -> UnitIndex {
        let slot = |u: EgoUnit| match u {
            EgoUnit::Ally(j) => j,
            EgoUnit::Enemy(e) => n_agents + e,
        };
        let mut idx = UnitIndex {
            dim_unit: lay.dims.iter().map(|d| slot(d.unit)).collect(),
            health: vec![usize::MAX; n_units],
            dx: vec![usize::MAX; n_units],
            dy: vec![usize::MAX; n_units],
        };
        for (k, d) in lay.dims.iter().enumerate() {
            let u = slot(d.unit);
            match d.field {
                EgoField::Health => idx.health[u] = k,
                EgoField::Dx => idx.dx[u] = k,
                EgoField::Dy => idx.dy[u] = k,
                _ => {}
            }
        }
        idx
    }
}

/// The runtime model spec of the COP architecture for a world config (`docs/SWARM.md`): dims
/// from the world, the observation layout and the COP merge table from its
/// [`EgoLayout`], the architecture's default layer widths ([`DEFAULT_WIDTHS`], with
/// [`heads_for`] heads), message clips all `clip`. The trainer overrides the widths with its
/// config's.
pub fn spec_for_map(
    world: &WorldConfig,
    msg_bytes: u8,
    bits: MsgBits,
    clip: f32,
) -> Result<Spec, AdapterError> {
    let w = World::new(world.clone());
    let lay = w.ego_layout();
    let (na, ne) = (w.n_agents(), w.n_enemies());
    let map = world.map.name();
    let err = |reason: String| AdapterError::Spec { map, reason };
    let slot = |u: EgoUnit| match u {
        EgoUnit::Ally(j) => j,
        EgoUnit::Enemy(e) => na + e,
    };
    // The observation block (start, width) of unit slot `u` in agent `i`'s observation, read
    // from the layout's validity gates.
    let gate = |i: usize, u: usize| -> Option<(usize, usize)> {
        (0..lay.ego_dim)
            .filter(|&d| slot(lay.dims[d].unit) == u)
            .find_map(|d| lay.source(i, d).map(|s| (s.gate_start, s.gate_len)))
    };
    if na < 2 {
        return Err(err("needs at least 2 agents".into()));
    }
    let (es, ew) = if ne > 0 {
        gate(0, na).ok_or_else(|| err("no enemy block".into()))?
    } else {
        (0, 0)
    };
    let (as_, aw) = gate(0, 1).ok_or_else(|| err("no ally block".into()))?;
    let (os, ow) = gate(0, 0).ok_or_else(|| err("no own block".into()))?;
    let to16 = |v: usize| u16::try_from(v).map_err(|_| err(format!("{v} does not fit u16")));
    let obs_layout = ObsLayout {
        enemy_start: to16(es)?,
        enemy_block: to16(ew)?,
        ally_start: to16(as_)?,
        ally_block: to16(aw)?,
        own_start: to16(os)?,
        own_block: to16(ow)?,
    };
    // The runtime's block rule.
    let block = move |i: usize, u: usize| {
        let (start, width, _) = obs_layout.block(i, u, na);
        (start, width)
    };
    let to8 = |v: usize| u8::try_from(v).map_err(|_| err(format!("{v} does not fit u8")));
    let mut spec = Spec {
        map: Default::default(),
        n_agents: to8(na)?,
        n_enemies: to8(ne)?,
        obs_dim: to16(lay.obs_dim)?,
        ego_dim: to16(lay.ego_dim)?,
        n_actions: to8(w.n_actions())?,
        lop_hidden: DEFAULT_WIDTHS.lop_hidden,
        z_lop: DEFAULT_WIDTHS.z_lop,
        hidden: DEFAULT_WIDTHS.hidden,
        heads: heads_for(msg_bytes),
        head_dim: DEFAULT_WIDTHS.head_dim,
        q_hidden: DEFAULT_WIDTHS.q_hidden,
        msg_bytes,
        msg_bits: bits,
        quant: QuantScheme::Int8V1,
        msg_clip: Default::default(),
        obs_layout,
        merge: Default::default(),
    };
    for d in 0..lay.ego_dim {
        let u = slot(lay.dims[d].unit);
        // (offset inside the block, scale) that agent i's observation gives for dim d.
        let entry = |i: usize| -> Result<Option<(u16, f32)>, AdapterError> {
            let Some(s) = lay.source(i, d) else {
                return Ok(None);
            };
            let (bs, bw) = block(i, u);
            if (s.gate_start, s.gate_len) != (bs, bw) {
                return Err(err(format!(
                    "ego dim {d}, agent {i}: the observation block differs from the runtime's rule"
                )));
            }
            s.obs_index
                .map(|k| to16(k - bs).map(|o| (o, s.scale)))
                .transpose()
        };
        let own = if u < na { entry(u)? } else { None };
        let mut other: Option<Option<(u16, f32)>> = None;
        for i in (0..na).filter(|&i| i != u) {
            let e = entry(i)?;
            match other {
                None => other = Some(e),
                Some(prev) if prev == e => {}
                Some(_) => {
                    return Err(err(format!(
                        "ego dim {d}: observation offsets differ between agents"
                    )))
                }
            }
        }
        let (other_offset, s_other) = other.flatten().unwrap_or((NO_OBS, 1.0));
        let (own_offset, s_own) = own.unwrap_or((NO_OBS, s_other));
        if other_offset != NO_OBS && own_offset != NO_OBS && s_other != s_own {
            return Err(err(format!("ego dim {d}: own and other scales differ")));
        }
        let scale = if other_offset != NO_OBS {
            s_other
        } else {
            s_own
        };
        spec.merge
            .push(MergeEntry {
                unit: u as u8,
                other_offset,
                own_offset,
                scale,
            })
            .map_err(|_| err("ego state larger than the runtime's MAX_EGO".into()))?;
    }
    spec.map
        .push_str(map)
        .map_err(|_| err("map name too long".into()))?;
    for _ in 0..spec.msg_elems() {
        spec.msg_clip
            .push(clip)
            .map_err(|_| err("too many message elements".into()))?;
    }
    spec.validate()
        .map_err(|e| err(format!("spec invalid: {e}")))?;
    Ok(spec)
}

/// Checks that `spec` fits `world`: map name, agents, enemies, actions, observation and
/// ego-state dims, and the observation layout. Returns warnings for differences that do not
/// stop a run (a merge table that differs from [`spec_for_map`]'s).
pub fn check_model(spec: &Spec, world: &WorldConfig) -> Result<Vec<String>, AdapterError> {
    let w = World::new(world.clone());
    let map = world.map.name();
    let preset = if world.sight < 9.0 || !world.obs_all_health {
        " hard preset"
    } else {
        ""
    };
    let mismatch = |field, model: String, world: String| AdapterError::ModelMismatch {
        field,
        model,
        world,
        map,
        preset,
    };
    if spec.map.as_str() != map {
        return Err(mismatch("map", spec.map.as_str().into(), map.into()));
    }
    let dims: [(&'static str, usize, usize); 5] = [
        ("n_agents", spec.n_agents as usize, w.n_agents()),
        ("n_enemies", spec.n_enemies as usize, w.n_enemies()),
        ("n_actions", spec.n_actions as usize, w.n_actions()),
        ("obs_dim", spec.obs_dim as usize, w.obs_dim()),
        ("ego_dim", spec.ego_dim as usize, w.ego_state_dim()),
    ];
    for (field, m, wv) in dims {
        if m != wv {
            return Err(mismatch(field, m.to_string(), wv.to_string()));
        }
    }
    let mut warnings = Vec::new();
    match spec_for_map(world, spec.msg_bytes, spec.msg_bits, 1.0) {
        Ok(reference) => {
            if reference.obs_layout != spec.obs_layout {
                return Err(mismatch(
                    "obs_layout",
                    format!("{:?}", spec.obs_layout),
                    format!("{:?}", reference.obs_layout),
                ));
            }
            if reference.merge != spec.merge {
                let first = reference
                    .merge
                    .iter()
                    .zip(spec.merge.iter())
                    .position(|(a, b)| a != b)
                    .unwrap_or(0);
                warnings.push(format!(
                    "the model's COP merge table differs from the world's layout (first at ego \
                     dim {first}); the runtime uses the model's"
                ));
            }
        }
        Err(e) => warnings.push(format!("could not build the reference spec: {e}")),
    }
    Ok(warnings)
}
