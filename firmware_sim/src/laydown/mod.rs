//! Laydowns: initial-state distributions as data files (`docs/WORLD.md`, "Laydowns").
//!
//! A laydown is a TOML file naming its map, the enemy policy and groups of units, each with a
//! placement (`point`, `rect`, `disk`, `annulus`, or a weighted `choice` of those, nestable).
//! Groups may share a point (`with`), be placed relative to another group's point (`around`),
//! or take another group's choice index (`choice_follows`). Every point-placed unit is offset
//! by a seeded start jitter, uniform in a disk of radius `start_jitter` (default
//! [`DEFAULT_START_JITTER`] = 0.5 cells; 0 turns it off).
//! The format is documented in `docs/LAYDOWNS.md`; the built-in laydowns (`train`, `test1`,
//! `test2`, `test3` for each map) are shipped in `firmware_sim/laydowns/<map>/<name>.toml`.
//!
//! ```
//! use firmware_sim::laydown::Laydown;
//! use firmware_sim::world::MapId;
//! use rand::SeedableRng;
//!
//! let lay = Laydown::builtin(MapId::S3VsZ5, "train").unwrap();
//! let scenario = lay.sample(&mut rand_chacha::ChaCha8Rng::seed_from_u64(7));
//! assert_eq!(scenario.spawns.len(), 8);
//! ```

//!
//! The module is split along its seams: this file holds the model (types, errors, loading and
//! accessors), `sample` draws scenarios from it, `parse` reads the TOML file format into it and
//! `check` resolves group references and validates the result against the map.

mod check;
mod parse;
mod sample;

pub use sample::pack_offsets;

use crate::world::terrain::Terrain;
use crate::world::{EnemyPolicy, MapId, Side, UnitKind};
use parse::Parser;
use std::path::Path;

/// Names of the built-in laydowns every map has.
pub const BUILTIN_NAMES: [&str; 4] = ["train", "test1", "test2", "test3"];

/// Extra gap between packed units: spacing is `2 * radius + PACK_GAP`.
pub const PACK_GAP: f32 = 0.05;

/// Default start-jitter radius in cells (`start_jitter` when a laydown file gives none): every
/// unit placed by a `point` is offset uniformly in a disk of this radius (see
/// `docs/LAYDOWNS.md`, "Seeded variation: start jitter and attack jitter"; `docs/WORLD.md`,
/// "Seeded randomness").
pub const DEFAULT_START_JITTER: f32 = 0.5;

/// Error loading or validating a laydown. Every variant names the source (file path or
/// `builtin:<map>/<name>`).
#[derive(Debug, thiserror::Error)]
pub enum LaydownError {
    /// The file could not be read.
    #[error("{source_name}: cannot read the laydown file: {error}")]
    Io {
        /// The path that was read.
        source_name: String,
        /// The I/O error.
        #[source]
        error: std::io::Error,
    },
    /// The text is not valid TOML.
    #[error("{source_name}: TOML syntax error: {message}")]
    Syntax {
        /// File or built-in name.
        source_name: String,
        /// The parser's message (with line and column).
        message: String,
    },
    /// The TOML is well formed but a field is wrong.
    #[error("{source_name}: {field}: {reason}")]
    Invalid {
        /// File or built-in name.
        source_name: String,
        /// Path of the offending field, e.g. `groups[2].placement.rect`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The laydown is valid but for another map than the one asked for.
    #[error("{source_name}: this laydown is for map {found}, but map {expected} was asked for")]
    WrongMap {
        /// File or built-in name.
        source_name: String,
        /// The map the caller wants.
        expected: &'static str,
        /// The map the file names.
        found: &'static str,
    },
    /// `name_or_path` is neither a built-in laydown name nor an existing file.
    #[error(
        "{name:?} is not a built-in laydown (train, test1, test2, test3) and no file has that path"
    )]
    NotFound {
        /// What was asked for.
        name: String,
    },
}

impl LaydownError {
    /// The field path for [`LaydownError::Invalid`], `None` for the other variants.
    pub fn field(&self) -> Option<&str> {
        match self {
            LaydownError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// What to do when a region draw lands in a blocked cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Blocked {
    /// Keep the draw; ground units are snapped to the nearest free cell center (the default).
    Snap,
    /// Draw again until the point is in a free cell: uniform over the region's free part.
    Resample,
}

/// Where a group's point (or each of its units) is drawn.
#[derive(Clone, Debug, PartialEq)]
pub enum Placement {
    /// A fixed point.
    Point {
        /// x in cells.
        x: f32,
        /// y in cells.
        y: f32,
    },
    /// Uniform in the axis-aligned rectangle `[x0, x1) x [y0, y1)`.
    Rect {
        /// Left edge.
        x0: f32,
        /// Bottom edge.
        y0: f32,
        /// Right edge.
        x1: f32,
        /// Top edge.
        y1: f32,
        /// Blocked-cell rule.
        blocked: Blocked,
    },
    /// Uniform in the disk of radius `r` around `(cx, cy)` (its part inside the map).
    Disk {
        /// Center x.
        cx: f32,
        /// Center y.
        cy: f32,
        /// Radius.
        r: f32,
        /// Blocked-cell rule.
        blocked: Blocked,
    },
    /// Uniform in the ring `r0 <= d <= r1` around `(cx, cy)` (its part inside the map).
    Annulus {
        /// Center x.
        cx: f32,
        /// Center y.
        cy: f32,
        /// Inner radius.
        r0: f32,
        /// Outer radius.
        r1: f32,
        /// Blocked-cell rule.
        blocked: Blocked,
    },
    /// One of several placements, chosen with probability proportional to its weight.
    Choice {
        /// The alternatives.
        options: Vec<Placement>,
        /// Non-negative weights, one per option (all 1 when the file gives none).
        weights: Vec<f64>,
    },
}

/// Where a group gets its point from.
#[derive(Clone, Debug, PartialEq)]
pub enum Anchor {
    /// Its own placement, in map coordinates.
    Own(Placement),
    /// The same sampled point as group `.0` (index into [`Laydown::groups`]).
    With(usize),
    /// Its own placement, in coordinates relative to the sampled point of group `.0`.
    Around(usize, Placement),
}

/// A group of identical units.
#[derive(Clone, Debug, PartialEq)]
pub struct Group {
    /// Unique name (for `with` / `around` references and messages).
    pub name: String,
    /// Unit type.
    pub kind: UnitKind,
    /// Team.
    pub side: Side,
    /// Number of units (at least 1).
    pub count: usize,
    /// One sampled point for the whole group, units packed around it. Always true for
    /// `with` groups and irrelevant when `count` is 1.
    pub shared: bool,
    /// Where the point comes from.
    pub anchor: Anchor,
    /// `choice_follows`: the group (index into [`Laydown::groups`]) whose top-level choice
    /// index this group's top-level choice takes instead of drawing its own.
    pub follows: Option<usize>,
    /// Start-jitter radius of this group's point-placed units (the group's `start_jitter`,
    /// else the laydown's, else [`DEFAULT_START_JITTER`]); 0 turns it off.
    pub start_jitter: f32,
}

impl Group {
    /// Whether the whole group sits at one sampled point.
    pub fn single_point(&self) -> bool {
        self.count == 1 || self.shared || matches!(self.anchor, Anchor::With(_))
    }
}

/// A validated laydown: an initial-state distribution for one map.
#[derive(Clone, Debug)]
pub struct Laydown {
    map: MapId,
    name: String,
    source: String,
    description: String,
    enemy_policy: EnemyPolicy,
    start_jitter: f32,
    groups: Vec<Group>,
    /// Groups in sampling order (anchors before the groups that refer to them).
    order: Vec<usize>,
    terrain: Terrain,
}

fn builtin_text(map: MapId, name: &str) -> Option<&'static str> {
    Some(match (map, name) {
        (MapId::O1B10VsR1, "train") => include_str!("../../laydowns/1o_10b_vs_1r/train.toml"),
        (MapId::O1B10VsR1, "test1") => include_str!("../../laydowns/1o_10b_vs_1r/test1.toml"),
        (MapId::O1B10VsR1, "test2") => include_str!("../../laydowns/1o_10b_vs_1r/test2.toml"),
        (MapId::O1B10VsR1, "test3") => include_str!("../../laydowns/1o_10b_vs_1r/test3.toml"),
        (MapId::O1R2VsR4, "train") => include_str!("../../laydowns/1o_2r_vs_4r/train.toml"),
        (MapId::O1R2VsR4, "test1") => include_str!("../../laydowns/1o_2r_vs_4r/test1.toml"),
        (MapId::O1R2VsR4, "test2") => include_str!("../../laydowns/1o_2r_vs_4r/test2.toml"),
        (MapId::O1R2VsR4, "test3") => include_str!("../../laydowns/1o_2r_vs_4r/test3.toml"),
        (MapId::S3VsZ5, "train") => include_str!("../../laydowns/3s_vs_5z/train.toml"),
        (MapId::S3VsZ5, "test1") => include_str!("../../laydowns/3s_vs_5z/test1.toml"),
        (MapId::S3VsZ5, "test2") => include_str!("../../laydowns/3s_vs_5z/test2.toml"),
        (MapId::S3VsZ5, "test3") => include_str!("../../laydowns/3s_vs_5z/test3.toml"),
        _ => return None,
    })
}

impl Laydown {
    /// Parse and validate laydown TOML. `source_name` (a path or label) appears in errors and
    /// is the default laydown name (its file stem) when the file has no `name`.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Laydown, LaydownError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| LaydownError::Syntax {
            source_name: source_name.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        Parser {
            source: source_name,
        }
        .laydown(&table)
    }

    /// Read and validate a laydown file.
    pub fn load(path: impl AsRef<Path>) -> Result<Laydown, LaydownError> {
        let path = path.as_ref();
        let source_name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| LaydownError::Io {
            source_name: source_name.clone(),
            error,
        })?;
        Laydown::from_toml_str(&text, &source_name)
    }

    /// A built-in laydown: `name` is one of [`BUILTIN_NAMES`].
    pub fn builtin(map: MapId, name: &str) -> Result<Laydown, LaydownError> {
        let text = builtin_text(map, name).ok_or_else(|| LaydownError::NotFound {
            name: name.to_string(),
        })?;
        let lay = Laydown::from_toml_str(text, &format!("builtin:{}/{name}", map.name()))?;
        debug_assert_eq!(lay.map, map);
        Ok(lay)
    }

    /// A built-in name (`train`, `test1`..`test3`) or the path of a user's file, which must
    /// be for `map`.
    pub fn resolve(map: MapId, name_or_path: &str) -> Result<Laydown, LaydownError> {
        if BUILTIN_NAMES.contains(&name_or_path) {
            return Laydown::builtin(map, name_or_path);
        }
        let path = Path::new(name_or_path);
        if !path.exists() {
            return Err(LaydownError::NotFound {
                name: name_or_path.to_string(),
            });
        }
        let lay = Laydown::load(path)?;
        if lay.map != map {
            return Err(LaydownError::WrongMap {
                source_name: lay.source.clone(),
                expected: map.name(),
                found: lay.map.name(),
            });
        }
        Ok(lay)
    }

    /// The map this laydown is for.
    pub fn map(&self) -> MapId {
        self.map
    }

    /// The laydown's name (the file's `name`, else the file stem). Used in episode seeds.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Where it was loaded from (a path or `builtin:<map>/<name>`).
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The file's free-text description (may be empty).
    pub fn description(&self) -> &str {
        &self.description
    }

    /// The enemy policy every sampled scenario carries.
    pub fn enemy_policy(&self) -> EnemyPolicy {
        self.enemy_policy
    }

    /// The groups, in file order.
    pub fn groups(&self) -> &[Group] {
        &self.groups
    }

    /// The laydown-wide start-jitter radius (the file's top-level `start_jitter`, default
    /// [`DEFAULT_START_JITTER`]); groups may override it ([`Group::start_jitter`]).
    pub fn start_jitter(&self) -> f32 {
        self.start_jitter
    }
}
