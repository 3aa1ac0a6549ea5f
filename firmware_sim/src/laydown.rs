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

use crate::world::terrain::{Terrain, MAP_SIZE, MAP_SIZE_F};
use crate::world::{BaneDamage, EnemyPolicy, MapId, Scenario, Side, Spawn, UnitKind};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Names of the built-in laydowns every map has.
pub const BUILTIN_NAMES: [&str; 4] = ["train", "test1", "test2", "test3"];

/// Rejection-sampling budget for one region draw (outside the map, or blocked with
/// `blocked = "resample"`); after it the last draw is clamped into the map and snapped.
const MAX_TRIES: usize = 1000;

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
        (MapId::O1B10VsR1, "train") => include_str!("../laydowns/1o_10b_vs_1r/train.toml"),
        (MapId::O1B10VsR1, "test1") => include_str!("../laydowns/1o_10b_vs_1r/test1.toml"),
        (MapId::O1B10VsR1, "test2") => include_str!("../laydowns/1o_10b_vs_1r/test2.toml"),
        (MapId::O1B10VsR1, "test3") => include_str!("../laydowns/1o_10b_vs_1r/test3.toml"),
        (MapId::O1R2VsR4, "train") => include_str!("../laydowns/1o_2r_vs_4r/train.toml"),
        (MapId::O1R2VsR4, "test1") => include_str!("../laydowns/1o_2r_vs_4r/test1.toml"),
        (MapId::O1R2VsR4, "test2") => include_str!("../laydowns/1o_2r_vs_4r/test2.toml"),
        (MapId::O1R2VsR4, "test3") => include_str!("../laydowns/1o_2r_vs_4r/test3.toml"),
        (MapId::S3VsZ5, "train") => include_str!("../laydowns/3s_vs_5z/train.toml"),
        (MapId::S3VsZ5, "test1") => include_str!("../laydowns/3s_vs_5z/test1.toml"),
        (MapId::S3VsZ5, "test2") => include_str!("../laydowns/3s_vs_5z/test2.toml"),
        (MapId::S3VsZ5, "test3") => include_str!("../laydowns/3s_vs_5z/test3.toml"),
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

    /// Draw one initial state. Only `rng` is consumed, so the same RNG state gives the same
    /// scenario. Allies and enemies come out in file group order, packed slots in slot order.
    /// Point-placed units get the groups' start jitter (see [`Laydown::sample_with_jitter`]).
    pub fn sample(&self, rng: &mut ChaCha8Rng) -> Scenario {
        self.sample_full(rng, None).0
    }

    /// As [`Laydown::sample`], with `start_jitter = Some(r)` replacing every group's
    /// start-jitter radius by `r` (0: no jitter; `None`: the laydown's own radii). The jitter
    /// is drawn after every placement draw, so the same `rng` state gives the same un-jittered
    /// positions whatever the radius, and radius 0 draws exactly what the sampler drew before
    /// start jitter existed.
    pub fn sample_with_jitter(&self, rng: &mut ChaCha8Rng, start_jitter: Option<f32>) -> Scenario {
        self.sample_full(rng, start_jitter).0
    }

    /// As [`Laydown::sample`], also returning each group's top-level choice index: `Some(k)`
    /// when the group's placement is a `choice` and the group drew (or followed, with
    /// `choice_follows`) one index for all its units; `None` for groups without a top-level
    /// choice, `with` groups, and independent (`shared = false`) groups that draw one index
    /// per unit without following another group.
    pub fn sample_choices(&self, rng: &mut ChaCha8Rng) -> (Scenario, Vec<Option<usize>>) {
        self.sample_full(rng, None)
    }

    fn sample_full(
        &self,
        rng: &mut ChaCha8Rng,
        jitter: Option<f32>,
    ) -> (Scenario, Vec<Option<usize>>) {
        let n = self.groups.len();
        let mut points: Vec<(f32, f32)> = vec![(0.0, 0.0); n];
        // Whether the group point came from a `point` leaf (then its units are jittered).
        let mut exact = vec![false; n];
        let mut chosen: Vec<Option<usize>> = vec![None; n];
        let mut singles: Vec<Vec<((f32, f32), bool)>> = vec![Vec::new(); n];
        for &g in &self.order {
            let group = &self.groups[g];
            let (placement, origin) = match &group.anchor {
                Anchor::Own(p) => (p, (0.0, 0.0)),
                Anchor::Around(a, p) => (p, points[*a]),
                Anchor::With(a) => {
                    points[g] = points[*a];
                    exact[g] = exact[*a];
                    continue;
                }
            };
            // Validation: a followed group is single-point with a top-level choice and draws
            // before its followers.
            let follow = group.follows.map(|f| {
                chosen[f].expect("a followed group draws its choice before its followers")
            });
            if group.single_point() {
                let (p, ex, k) = self.draw_top(placement, follow, origin, rng);
                (points[g], exact[g], chosen[g]) = (p, ex, k);
            } else {
                singles[g] = (0..group.count)
                    .map(|_| {
                        let (p, ex, _) = self.draw_top(placement, follow, origin, rng);
                        (p, ex)
                    })
                    .collect();
                chosen[g] = follow;
            }
        }
        let mut spawns = Vec::with_capacity(self.map.n_agents() + self.map.n_enemies());
        for (g, group) in self.groups.iter().enumerate() {
            let stats = group.kind.stats(BaneDamage::default());
            let ground = !stats.air;
            let r = stats.radius;
            let radius = jitter.unwrap_or(group.start_jitter);
            let mut put = |x: f32, y: f32, ex: bool, rng: &mut ChaCha8Rng| {
                let (mut x, mut y) = self.settle(x, y, r, ground);
                if ex && radius > 0.0 {
                    (x, y) = self.jitter(x, y, r, ground, radius, rng);
                }
                spawns.push(Spawn {
                    kind: group.kind,
                    side: group.side,
                    x,
                    y,
                });
            };
            if group.single_point() {
                let offsets = pack_offsets(group.count, r, group.side);
                // Shift the group point so the whole formation lies inside the map.
                let (mut px, mut py) = points[g];
                let lo = r.min(0.5);
                let ext = |f: fn(&(f32, f32)) -> f32| {
                    let v = offsets.iter().map(f);
                    (v.clone().fold(0.0f32, f32::min), v.fold(0.0f32, f32::max))
                };
                let (ax, bx) = ext(|o| o.0);
                let (ay, by) = ext(|o| o.1);
                px = px.clamp(lo - ax, MAP_SIZE_F - lo - bx);
                py = py.clamp(lo - ay, MAP_SIZE_F - lo - by);
                let (px, py) = self.settle(px, py, r, ground);
                for (dx, dy) in offsets {
                    put(px + dx, py + dy, exact[g], rng);
                }
            } else {
                for &((x, y), ex) in &singles[g] {
                    put(x, y, ex, rng);
                }
            }
        }
        let scenario = Scenario {
            spawns,
            enemy_policy: self.enemy_policy,
        };
        (scenario, chosen)
    }

    /// Clamp a unit center into the map (`[r, 32 - r]`) and snap ground units out of blocked
    /// cells.
    fn settle(&self, x: f32, y: f32, r: f32, ground: bool) -> (f32, f32) {
        let lo = r.min(0.5);
        let hi = MAP_SIZE_F - lo;
        let (x, y) = (x.clamp(lo, hi), y.clamp(lo, hi));
        if ground && self.terrain.blocked_at(x, y) {
            // Validation guarantees a free cell exists on every map with ground units.
            self.terrain.nearest_free(x, y).unwrap_or((x, y))
        } else {
            (x, y)
        }
    }

    /// Start jitter of a settled unit center: a uniform point of the disk of `radius` around
    /// it, drawn again while it lies outside `[min(r, 0.5), 32 - min(r, 0.5)]^2` or (ground
    /// units) in a blocked cell, so it is uniform over the allowed part of the disk. After
    /// [`MAX_TRIES`] rejected draws the unit keeps its un-jittered (valid) position.
    fn jitter(
        &self,
        x: f32,
        y: f32,
        r: f32,
        ground: bool,
        radius: f32,
        rng: &mut ChaCha8Rng,
    ) -> (f32, f32) {
        let lo = r.min(0.5);
        let hi = MAP_SIZE_F - lo;
        for _ in 0..MAX_TRIES {
            let (jx, jy) = ring_draw(x, y, 0.0, radius, rng);
            let inside = (lo..=hi).contains(&jx) && (lo..=hi).contains(&jy);
            if inside && !(ground && self.terrain.blocked_at(jx, jy)) {
                return (jx, jy);
            }
        }
        (x, y)
    }

    /// One draw of a group's placement: a top-level choice takes index `follow` when given
    /// (`choice_follows`), else draws its own. Returns the point, whether it came from a
    /// `point` leaf, and the top-level choice index (if the placement is a choice).
    fn draw_top(
        &self,
        p: &Placement,
        follow: Option<usize>,
        origin: (f32, f32),
        rng: &mut ChaCha8Rng,
    ) -> ((f32, f32), bool, Option<usize>) {
        match p {
            Placement::Choice { options, weights } => {
                let k = follow.unwrap_or_else(|| pick(weights, rng));
                let (q, ex) = self.draw(&options[k], origin, rng);
                (q, ex, Some(k))
            }
            _ => {
                let (q, ex) = self.draw(p, origin, rng);
                (q, ex, None)
            }
        }
    }

    /// One draw of a placement (relative to `origin`) and whether it came from a `point` leaf.
    fn draw(&self, p: &Placement, origin: (f32, f32), rng: &mut ChaCha8Rng) -> ((f32, f32), bool) {
        let (ox, oy) = origin;
        let blocked = match p {
            Placement::Point { x, y } => return ((ox + x, oy + y), true),
            Placement::Choice { options, weights } => {
                let k = pick(weights, rng);
                return self.draw(&options[k], origin, rng);
            }
            Placement::Rect { blocked, .. }
            | Placement::Disk { blocked, .. }
            | Placement::Annulus { blocked, .. } => *blocked,
        };
        (self.region(p, origin, blocked, rng), false)
    }

    /// A rejection-sampled draw of a rect, disk or annulus (see `docs/LAYDOWNS.md`).
    fn region(
        &self,
        p: &Placement,
        origin: (f32, f32),
        blocked: Blocked,
        rng: &mut ChaCha8Rng,
    ) -> (f32, f32) {
        let (ox, oy) = origin;
        let region_draw = |rng: &mut ChaCha8Rng| match *p {
            Placement::Rect { x0, y0, x1, y1, .. } => {
                let x = x0 + (x1 - x0) * rng.random::<f32>();
                let y = y0 + (y1 - y0) * rng.random::<f32>();
                (ox + x, oy + y)
            }
            Placement::Disk { cx, cy, r, .. } => ring_draw(ox + cx, oy + cy, 0.0, r, rng),
            Placement::Annulus { cx, cy, r0, r1, .. } => ring_draw(ox + cx, oy + cy, r0, r1, rng),
            _ => (ox, oy),
        };
        let mut last = (ox, oy);
        for _ in 0..MAX_TRIES {
            let (x, y) = region_draw(rng);
            last = (x, y);
            let inside = (0.0..MAP_SIZE_F).contains(&x) && (0.0..MAP_SIZE_F).contains(&y);
            if inside && !(blocked == Blocked::Resample && self.terrain.blocked_at(x, y)) {
                return (x, y);
            }
        }
        let (x, y) = (
            last.0.clamp(0.0, MAP_SIZE_F - 1e-3),
            last.1.clamp(0.0, MAP_SIZE_F - 1e-3),
        );
        if blocked == Blocked::Resample && self.terrain.blocked_at(x, y) {
            self.terrain.nearest_free(x, y).unwrap_or((x, y))
        } else {
            (x, y)
        }
    }
}

/// Uniform point in the ring `r0 <= d <= r1` around `(cx, cy)` (a disk when `r0 = 0`).
fn ring_draw(cx: f32, cy: f32, r0: f32, r1: f32, rng: &mut ChaCha8Rng) -> (f32, f32) {
    let u: f32 = rng.random();
    let t: f32 = rng.random::<f32>() * std::f32::consts::TAU;
    let d = (r0 * r0 + u * (r1 * r1 - r0 * r0)).sqrt();
    (cx + d * t.cos(), cy + d * t.sin())
}

/// Index drawn with probability proportional to `weights` (validated: non-negative, sum > 0).
fn pick(weights: &[f64], rng: &mut ChaCha8Rng) -> usize {
    if weights.windows(2).all(|w| w[0] == w[1]) {
        return rng.random_range(0..weights.len());
    }
    let total: f64 = weights.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, w) in weights.iter().enumerate() {
        if u < *w {
            return i;
        }
        u -= w;
    }
    // Rounding: fall back to the last option with positive weight.
    weights.iter().rposition(|w| *w > 0.0).unwrap_or(0)
}

/// Offsets of `n` packed units of radius `r` around the group point: a square grid with
/// `ceil(sqrt n)` columns and spacing `2 r + 0.05`, centered on the point, filled row by row
/// from the bottom; allies fill each row left to right, enemies right to left (mirrored).
pub fn pack_offsets(n: usize, r: f32, side: Side) -> Vec<(f32, f32)> {
    if n <= 1 {
        return vec![(0.0, 0.0); n];
    }
    let cols = (n as f64).sqrt().ceil() as usize;
    let rows = n.div_ceil(cols);
    let s = 2.0 * r + PACK_GAP;
    let mirror = if side == Side::Enemy { -1.0 } else { 1.0 };
    (0..n)
        .map(|k| {
            let (c, row) = ((k % cols) as f32, (k / cols) as f32);
            let dx = (c - (cols as f32 - 1.0) / 2.0) * s * mirror;
            let dy = (row - (rows as f32 - 1.0) / 2.0) * s;
            (dx, dy)
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Parsing and validation.

struct Parser<'a> {
    source: &'a str,
}

fn describe(v: &toml::Value) -> &'static str {
    match v {
        toml::Value::String(_) => "a string",
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a float",
        toml::Value::Boolean(_) => "a boolean",
        toml::Value::Datetime(_) => "a datetime",
        toml::Value::Array(_) => "an array",
        toml::Value::Table(_) => "a table",
    }
}

fn kind_list() -> String {
    UnitKind::ALL.map(UnitKind::name).join(", ")
}

fn roster_text(map: MapId) -> String {
    let f = |r: &[(UnitKind, usize)]| {
        r.iter()
            .map(|(k, n)| format!("{n} {}", k.name()))
            .collect::<Vec<_>>()
            .join(" + ")
    };
    format!("allies {}; enemies {}", f(map.allies()), f(map.enemies()))
}

fn side_name(s: Side) -> &'static str {
    match s {
        Side::Ally => "ally",
        Side::Enemy => "enemy",
    }
}

/// Whether a placement's reachable points can lie in a free cell (exact cell-region tests).
fn region_has_free(t: &Terrain, p: &Placement) -> bool {
    let free_cells = || {
        (0..MAP_SIZE).flat_map(move |i| {
            (0..MAP_SIZE)
                .filter(move |&j| !t.blocked_cell(i as i32, j as i32))
                .map(move |j| (i as f32, j as f32))
        })
    };
    // Distance from (cx, cy) to the cell [i, i+1) x [j, j+1): nearest and farthest.
    let near = |cx: f32, cy: f32, i: f32, j: f32| {
        let dx = (i - cx).max(0.0).max(cx - (i + 1.0));
        let dy = (j - cy).max(0.0).max(cy - (j + 1.0));
        (dx * dx + dy * dy).sqrt()
    };
    let far = |cx: f32, cy: f32, i: f32, j: f32| {
        let dx = (cx - i).abs().max((cx - i - 1.0).abs());
        let dy = (cy - j).abs().max((cy - j - 1.0).abs());
        (dx * dx + dy * dy).sqrt()
    };
    match p {
        Placement::Point { x, y } => {
            let (x, y) = (x.clamp(0.0, 31.999), y.clamp(0.0, 31.999));
            !t.blocked_at(x, y)
        }
        &Placement::Rect { x0, y0, x1, y1, .. } => {
            free_cells().any(|(i, j)| i < x1 && i + 1.0 > x0 && j < y1 && j + 1.0 > y0)
        }
        &Placement::Disk { cx, cy, r, .. } => free_cells().any(|(i, j)| near(cx, cy, i, j) <= r),
        &Placement::Annulus { cx, cy, r0, r1, .. } => {
            free_cells().any(|(i, j)| near(cx, cy, i, j) <= r1 && far(cx, cy, i, j) >= r0)
        }
        Placement::Choice { .. } => true, // checked leaf by leaf
    }
}

/// The shape key of a placement, for messages.
fn shape_name(p: &Placement) -> &'static str {
    match p {
        Placement::Point { .. } => "point",
        Placement::Rect { .. } => "rect",
        Placement::Disk { .. } => "disk",
        Placement::Annulus { .. } => "annulus",
        Placement::Choice { .. } => "choice",
    }
}

/// Depth-first post-order visit of group `g` and its dependencies (`deps[g]`): pushes every
/// group after the groups it depends on. Returns the cycle `[c0, c1, .., c0]` if one is met.
fn visit(
    g: usize,
    deps: &[[Option<usize>; 2]],
    state: &mut [u8],
    stack: &mut Vec<usize>,
    order: &mut Vec<usize>,
) -> Option<Vec<usize>> {
    match state[g] {
        2 => return None,
        1 => {
            let k = stack.iter().position(|&c| c == g).unwrap_or(0);
            let mut cycle = stack[k..].to_vec();
            cycle.push(g);
            return Some(cycle);
        }
        _ => {}
    }
    state[g] = 1;
    stack.push(g);
    for &d in deps[g].iter().flatten() {
        if let Some(cycle) = visit(d, deps, state, stack, order) {
            return Some(cycle);
        }
    }
    stack.pop();
    state[g] = 2;
    order.push(g);
    None
}

/// Raw group before reference resolution.
struct RawGroup {
    name: String,
    kind: UnitKind,
    side: Side,
    count: usize,
    shared: bool,
    placement: Option<Placement>,
    with: Option<String>,
    around: Option<String>,
    choice_follows: Option<String>,
    start_jitter: Option<f32>,
}

impl<'a> Parser<'a> {
    fn err(&self, field: impl Into<String>, reason: impl Into<String>) -> LaydownError {
        LaydownError::Invalid {
            source_name: self.source.to_string(),
            field: field.into(),
            reason: reason.into(),
        }
    }

    fn check_keys(
        &self,
        t: &toml::Table,
        path: &str,
        allowed: &[&str],
    ) -> Result<(), LaydownError> {
        for k in t.keys() {
            if !allowed.contains(&k.as_str()) {
                let field = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                return Err(self.err(
                    field,
                    format!("unknown key (expected one of: {})", allowed.join(", ")),
                ));
            }
        }
        Ok(())
    }

    fn string<'v>(&self, v: &'v toml::Value, field: &str) -> Result<&'v str, LaydownError> {
        v.as_str()
            .ok_or_else(|| self.err(field, format!("expected a string, found {}", describe(v))))
    }

    fn number(&self, v: &toml::Value, field: &str) -> Result<f64, LaydownError> {
        let x = match v {
            toml::Value::Integer(i) => *i as f64,
            toml::Value::Float(f) => *f,
            other => {
                return Err(self.err(
                    field,
                    format!("expected a number, found {}", describe(other)),
                ))
            }
        };
        if !x.is_finite() {
            return Err(self.err(field, "number must be finite"));
        }
        Ok(x)
    }

    fn numbers<const N: usize>(
        &self,
        v: &toml::Value,
        field: &str,
        what: &str,
    ) -> Result<[f32; N], LaydownError> {
        let arr = v.as_array().ok_or_else(|| {
            self.err(
                field,
                format!("expected an array {what}, found {}", describe(v)),
            )
        })?;
        if arr.len() != N {
            return Err(self.err(
                field,
                format!("expected {N} numbers {what}, found {}", arr.len()),
            ));
        }
        let mut out = [0f32; N];
        for (i, x) in arr.iter().enumerate() {
            out[i] = self.number(x, &format!("{field}[{i}]"))? as f32;
        }
        Ok(out)
    }

    fn in_map(&self, x: f32, y: f32, field: &str, what: &str) -> Result<(), LaydownError> {
        if (0.0..=MAP_SIZE_F).contains(&x) && (0.0..=MAP_SIZE_F).contains(&y) {
            Ok(())
        } else {
            Err(self.err(
                field,
                format!("{what} ({x}, {y}) lies outside the map [0, 32] x [0, 32]"),
            ))
        }
    }

    fn laydown(&self, t: &toml::Table) -> Result<Laydown, LaydownError> {
        self.check_keys(
            t,
            "",
            &[
                "map",
                "name",
                "description",
                "enemy_policy",
                "start_jitter",
                "groups",
            ],
        )?;
        let map_v = t.get("map").ok_or_else(|| self.err("map", "missing"))?;
        let map_s = self.string(map_v, "map")?;
        let map = MapId::from_name(map_s).ok_or_else(|| {
            self.err(
                "map",
                format!(
                    "unknown map {map_s:?} (expected one of: {})",
                    MapId::ALL.map(MapId::name).join(", ")
                ),
            )
        })?;
        let name = match t.get("name") {
            Some(v) => self.string(v, "name")?.to_string(),
            None => Path::new(self.source)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| self.source.to_string()),
        };
        if name.is_empty() {
            return Err(self.err("name", "must not be empty"));
        }
        let description = match t.get("description") {
            Some(v) => self.string(v, "description")?.to_string(),
            None => String::new(),
        };
        let enemy_policy = self.policy(
            t.get("enemy_policy")
                .ok_or_else(|| self.err("enemy_policy", "missing"))?,
        )?;
        let start_jitter = match t.get("start_jitter") {
            Some(v) => self.jitter_radius(v, "start_jitter")?,
            None => DEFAULT_START_JITTER,
        };
        let groups_v = t
            .get("groups")
            .ok_or_else(|| self.err("groups", "missing (add [[groups]] tables)"))?;
        let arr = groups_v.as_array().ok_or_else(|| {
            self.err(
                "groups",
                format!(
                    "expected an array of tables ([[groups]]), found {}",
                    describe(groups_v)
                ),
            )
        })?;
        if arr.is_empty() {
            return Err(self.err("groups", "no groups"));
        }
        let raw: Vec<RawGroup> = arr
            .iter()
            .enumerate()
            .map(|(i, v)| self.group(i, v))
            .collect::<Result<_, _>>()?;
        let terrain = map.terrain();
        let (groups, order) = self.link(raw, start_jitter)?;
        self.check_roster(map, &groups)?;
        self.check_regions(&terrain, &groups)?;
        Ok(Laydown {
            map,
            name,
            source: self.source.to_string(),
            description,
            enemy_policy,
            start_jitter,
            groups,
            order,
            terrain,
        })
    }

    /// A start-jitter radius: a finite number `>= 0`.
    fn jitter_radius(&self, v: &toml::Value, field: &str) -> Result<f32, LaydownError> {
        let r = self.number(v, field)?;
        if r < 0.0 {
            return Err(self.err(
                field,
                format!("negative start jitter radius {r} (0 turns the jitter off)"),
            ));
        }
        Ok(r as f32)
    }

    fn policy(&self, v: &toml::Value) -> Result<EnemyPolicy, LaydownError> {
        let f = "enemy_policy";
        match v {
            toml::Value::String(s) => match s.as_str() {
                "guard" => Ok(EnemyPolicy::Guard),
                "hunt" => Ok(EnemyPolicy::Hunt),
                "attack_move" => Err(self.err(
                    f,
                    "attack_move needs a point: enemy_policy = { attack_move = [x, y] }",
                )),
                other => Err(self.err(
                    f,
                    format!(
                        "unknown enemy policy {other:?} (expected \"guard\", \"hunt\" or {{ attack_move = [x, y] }})"
                    ),
                )),
            },
            toml::Value::Table(t) => {
                self.check_keys(t, f, &["attack_move"])?;
                let p = t
                    .get("attack_move")
                    .ok_or_else(|| self.err(f, "expected { attack_move = [x, y] }"))?;
                let field = format!("{f}.attack_move");
                let [x, y] = self.numbers::<2>(p, &field, "[x, y]")?;
                self.in_map(x, y, &field, "attack-move point")?;
                Ok(EnemyPolicy::AttackMove { x, y })
            }
            other => Err(self.err(
                f,
                format!("expected a string or a table, found {}", describe(other)),
            )),
        }
    }

    fn group(&self, i: usize, v: &toml::Value) -> Result<RawGroup, LaydownError> {
        let path = format!("groups[{i}]");
        let t = v
            .as_table()
            .ok_or_else(|| self.err(&path, format!("expected a table, found {}", describe(v))))?;
        self.check_keys(
            t,
            &path,
            &[
                "name",
                "kind",
                "side",
                "count",
                "shared",
                "placement",
                "with",
                "around",
                "choice_follows",
                "start_jitter",
            ],
        )?;
        let field = |k: &str| format!("{path}.{k}");
        let name = match t.get("name") {
            Some(v) => self.string(v, &field("name"))?.to_string(),
            None => format!("group{i}"),
        };
        if name.is_empty() {
            return Err(self.err(field("name"), "must not be empty"));
        }
        let kind_v = t
            .get("kind")
            .ok_or_else(|| self.err(field("kind"), "missing"))?;
        let kind_s = self.string(kind_v, &field("kind"))?;
        let kind = UnitKind::from_name(kind_s).ok_or_else(|| {
            self.err(
                field("kind"),
                format!(
                    "unknown unit kind {kind_s:?} (expected one of: {})",
                    kind_list()
                ),
            )
        })?;
        let side_v = t
            .get("side")
            .ok_or_else(|| self.err(field("side"), "missing"))?;
        let side = match self.string(side_v, &field("side"))? {
            "ally" => Side::Ally,
            "enemy" => Side::Enemy,
            other => {
                return Err(self.err(
                    field("side"),
                    format!("unknown side {other:?} (expected \"ally\" or \"enemy\")"),
                ))
            }
        };
        let count = match t.get("count") {
            None => 1,
            Some(toml::Value::Integer(n)) if *n >= 1 => *n as usize,
            Some(toml::Value::Integer(n)) => {
                return Err(self.err(field("count"), format!("must be at least 1, found {n}")))
            }
            Some(other) => {
                return Err(self.err(
                    field("count"),
                    format!("expected an integer, found {}", describe(other)),
                ))
            }
        };
        let shared = match t.get("shared") {
            None => false,
            Some(toml::Value::Boolean(b)) => *b,
            Some(other) => {
                return Err(self.err(
                    field("shared"),
                    format!("expected true or false, found {}", describe(other)),
                ))
            }
        };
        let refname = |k: &str| -> Result<Option<String>, LaydownError> {
            t.get(k)
                .map(|v| self.string(v, &field(k)).map(str::to_string))
                .transpose()
        };
        let with = refname("with")?;
        let around = refname("around")?;
        let choice_follows = refname("choice_follows")?;
        let start_jitter = t
            .get("start_jitter")
            .map(|v| self.jitter_radius(v, &field("start_jitter")))
            .transpose()?;
        let placement = t
            .get("placement")
            .map(|v| self.placement(v, &field("placement")))
            .transpose()?;
        match (&placement, &with, &around) {
            (Some(_), Some(_), _) => {
                return Err(self.err(
                    field("with"),
                    "a group with `with` takes the other group's point: remove `placement`",
                ))
            }
            (None, Some(_), Some(_)) => {
                return Err(self.err(field("around"), "give either `with` or `around`, not both"))
            }
            (None, None, Some(_)) => {
                return Err(self.err(
                    field("placement"),
                    "missing (`around` needs a placement relative to the other group's point)",
                ))
            }
            (None, None, None) => {
                return Err(self.err(
                    field("placement"),
                    "missing (give `placement`, or `with = \"group\"`)",
                ))
            }
            _ => {}
        }
        let has_weights = t
            .get("placement")
            .and_then(toml::Value::as_table)
            .is_some_and(|p| p.contains_key("weights"));
        if let (Some(target), true) = (&choice_follows, has_weights) {
            return Err(self.err(
                format!("{}.weights", field("placement")),
                format!(
                    "a choice that follows group {target:?} takes that group's index: its weights would do nothing (remove them)"
                ),
            ));
        }
        Ok(RawGroup {
            name,
            kind,
            side,
            count,
            shared,
            placement,
            with,
            around,
            choice_follows,
            start_jitter,
        })
    }

    fn placement(&self, v: &toml::Value, path: &str) -> Result<Placement, LaydownError> {
        let t = v.as_table().ok_or_else(|| {
            self.err(
                path,
                format!(
                    "expected a table such as {{ rect = [x0, y0, x1, y1] }}, found {}",
                    describe(v)
                ),
            )
        })?;
        const SHAPES: [&str; 5] = ["point", "rect", "disk", "annulus", "choice"];
        self.check_keys(
            t,
            path,
            &[
                "point", "rect", "disk", "annulus", "choice", "weights", "blocked",
            ],
        )?;
        let shapes: Vec<&str> = SHAPES.into_iter().filter(|s| t.contains_key(*s)).collect();
        let shape = match shapes.as_slice() {
            [one] => *one,
            [] => {
                return Err(self.err(path, format!("needs exactly one of: {}", SHAPES.join(", "))))
            }
            many => {
                return Err(self.err(
                    path,
                    format!("has several shapes ({}); give exactly one", many.join(", ")),
                ))
            }
        };
        let field = format!("{path}.{shape}");
        let value = &t[shape];
        if t.contains_key("weights") && shape != "choice" {
            return Err(self.err(format!("{path}.weights"), "only a choice takes weights"));
        }
        let blocked =
            match t.get("blocked") {
                None => Blocked::Snap,
                Some(_) if matches!(shape, "point" | "choice") => return Err(self.err(
                    format!("{path}.blocked"),
                    "only rect, disk and annulus take `blocked` (set it on the choice's options)",
                )),
                Some(v) => match self.string(v, &format!("{path}.blocked"))? {
                    "snap" => Blocked::Snap,
                    "resample" => Blocked::Resample,
                    other => {
                        return Err(self.err(
                            format!("{path}.blocked"),
                            format!("unknown rule {other:?} (expected \"snap\" or \"resample\")"),
                        ))
                    }
                },
            };
        Ok(match shape {
            "point" => {
                let [x, y] = self.numbers::<2>(value, &field, "[x, y]")?;
                Placement::Point { x, y }
            }
            "rect" => {
                let [x0, y0, x1, y1] = self.numbers::<4>(value, &field, "[x0, y0, x1, y1]")?;
                if x0 >= x1 || y0 >= y1 {
                    return Err(self.err(
                        field,
                        format!(
                            "inverted or empty rect [{x0}, {y0}, {x1}, {y1}]: need x0 < x1 and y0 < y1"
                        ),
                    ));
                }
                Placement::Rect {
                    x0,
                    y0,
                    x1,
                    y1,
                    blocked,
                }
            }
            "disk" => {
                let [cx, cy, r] = self.numbers::<3>(value, &field, "[cx, cy, r]")?;
                if r < 0.0 {
                    return Err(self.err(field, format!("negative radius {r}")));
                }
                Placement::Disk { cx, cy, r, blocked }
            }
            "annulus" => {
                let [cx, cy, r0, r1] = self.numbers::<4>(value, &field, "[cx, cy, r0, r1]")?;
                if r0 < 0.0 || r1 < 0.0 {
                    return Err(self.err(field, format!("negative radius (r0 = {r0}, r1 = {r1})")));
                }
                if r0 > r1 {
                    return Err(self.err(
                        field,
                        format!("inner radius r0 = {r0} is larger than outer radius r1 = {r1}"),
                    ));
                }
                Placement::Annulus {
                    cx,
                    cy,
                    r0,
                    r1,
                    blocked,
                }
            }
            _ => {
                let arr = value.as_array().ok_or_else(|| {
                    self.err(
                        &field,
                        format!("expected an array of placements, found {}", describe(value)),
                    )
                })?;
                if arr.is_empty() {
                    return Err(self.err(field, "empty choice"));
                }
                let options = arr
                    .iter()
                    .enumerate()
                    .map(|(k, o)| self.placement(o, &format!("{field}[{k}]")))
                    .collect::<Result<Vec<_>, _>>()?;
                let weights = match t.get("weights") {
                    None => vec![1.0; options.len()],
                    Some(w) => {
                        let wf = format!("{path}.weights");
                        let wa = w.as_array().ok_or_else(|| {
                            self.err(
                                &wf,
                                format!("expected an array of numbers, found {}", describe(w)),
                            )
                        })?;
                        if wa.len() != options.len() {
                            return Err(self.err(
                                wf,
                                format!("{} weights for {} options", wa.len(), options.len()),
                            ));
                        }
                        let ws = wa
                            .iter()
                            .enumerate()
                            .map(|(k, x)| self.number(x, &format!("{wf}[{k}]")))
                            .collect::<Result<Vec<_>, _>>()?;
                        if let Some(k) = ws.iter().position(|x| *x < 0.0) {
                            return Err(self.err(format!("{wf}[{k}]"), "negative weight"));
                        }
                        if ws.iter().sum::<f64>() <= 0.0 {
                            return Err(self.err(wf, "weights sum to zero"));
                        }
                        ws
                    }
                };
                Placement::Choice { options, weights }
            }
        })
    }

    /// Resolve `with` / `around` / `choice_follows` names, check what `choice_follows` needs,
    /// reject cycles, and compute the sampling order.
    fn link(
        &self,
        raw: Vec<RawGroup>,
        start_jitter: f32,
    ) -> Result<(Vec<Group>, Vec<usize>), LaydownError> {
        let n = raw.len();
        for (i, g) in raw.iter().enumerate() {
            if let Some(j) = raw[..i].iter().position(|h| h.name == g.name) {
                return Err(self.err(
                    format!("groups[{i}].name"),
                    format!("duplicate group name {:?} (also groups[{j}])", g.name),
                ));
            }
        }
        let find = |field: &str, target: &str| {
            raw.iter()
                .position(|h| h.name == target)
                .ok_or_else(|| self.err(field, format!("no group named {target:?}")))
        };
        let single = |t: &RawGroup| t.count == 1 || t.shared || t.with.is_some();
        let mut anchor_of: Vec<Option<usize>> = vec![None; n];
        for (i, g) in raw.iter().enumerate() {
            let (key, target) = match (&g.with, &g.around) {
                (Some(w), _) => ("with", w),
                (None, Some(a)) => ("around", a),
                _ => continue,
            };
            let field = format!("groups[{i}].{key}");
            let j = find(&field, target)?;
            let t = &raw[j];
            if !single(t) {
                return Err(self.err(
                    field,
                    format!(
                        "group {target:?} places its {} units independently (shared = false), so it has no single point to refer to",
                        t.count
                    ),
                ));
            }
            anchor_of[i] = Some(j);
        }
        let mut follows: Vec<Option<usize>> = vec![None; n];
        for (i, g) in raw.iter().enumerate() {
            let Some(target) = &g.choice_follows else {
                continue;
            };
            let field = format!("groups[{i}].choice_follows");
            let own = match &g.placement {
                Some(Placement::Choice { options, .. }) => options.len(),
                Some(other) => {
                    return Err(self.err(
                        field,
                        format!(
                            "this group's placement is a {}, but choice_follows needs a top-level choice",
                            shape_name(other)
                        ),
                    ))
                }
                None => {
                    return Err(self.err(
                        field,
                        "this group takes its point `with` another group and has no choice of its own",
                    ))
                }
            };
            let j = find(&field, target)?;
            let t = &raw[j];
            let theirs = match (&t.with, &t.placement) {
                (Some(w), _) => {
                    return Err(self.err(
                        field,
                        format!(
                            "group {target:?} takes its point `with` group {w:?} and draws no choice to follow"
                        ),
                    ))
                }
                (None, Some(Placement::Choice { options, .. })) => options.len(),
                (None, Some(other)) => {
                    return Err(self.err(
                        field,
                        format!(
                            "group {target:?} has no choice to follow (its placement is a {})",
                            shape_name(other)
                        ),
                    ))
                }
                (None, None) => unreachable!("checked in group()"),
            };
            if !single(t) {
                return Err(self.err(
                    field,
                    format!(
                        "group {target:?} places its {} units independently (shared = false), so it draws no single choice to follow",
                        t.count
                    ),
                ));
            }
            if own != theirs {
                return Err(self.err(
                    field,
                    format!(
                        "option counts differ: group {target:?}'s choice has {theirs} options, this group's has {own}"
                    ),
                ));
            }
            follows[i] = Some(j);
        }
        // Cycle check and topological order: depth first from each group in file order, a
        // group's anchor (`with` / `around`) then the group it follows drawing before it.
        let deps: Vec<[Option<usize>; 2]> = (0..n).map(|i| [anchor_of[i], follows[i]]).collect();
        let mut order = Vec::with_capacity(n);
        let mut state = vec![0u8; n]; // 0 new, 1 on the stack, 2 done
        let mut stack = Vec::new();
        for start in 0..n {
            if let Some(cycle) = visit(start, &deps, &mut state, &mut stack, &mut order) {
                let (g, next) = (cycle[0], cycle[1]);
                let key = if anchor_of[g] != Some(next) {
                    "choice_follows"
                } else if raw[g].with.is_some() {
                    "with"
                } else {
                    "around"
                };
                let names: Vec<&str> = cycle.iter().map(|&c| raw[c].name.as_str()).collect();
                return Err(self.err(
                    format!("groups[{g}].{key}"),
                    format!("reference cycle: {}", names.join(" -> ")),
                ));
            }
        }
        let groups = raw
            .into_iter()
            .enumerate()
            .map(|(i, g)| {
                let anchor = match (g.with.is_some(), anchor_of[i], g.placement) {
                    (true, Some(a), _) => Anchor::With(a),
                    (false, Some(a), Some(p)) => Anchor::Around(a, p),
                    (_, _, Some(p)) => Anchor::Own(p),
                    _ => unreachable!("checked in group()"),
                };
                Group {
                    name: g.name,
                    kind: g.kind,
                    side: g.side,
                    count: g.count,
                    shared: g.shared,
                    anchor,
                    follows: follows[i],
                    start_jitter: g.start_jitter.unwrap_or(start_jitter),
                }
            })
            .collect();
        Ok((groups, order))
    }

    fn check_roster(&self, map: MapId, groups: &[Group]) -> Result<(), LaydownError> {
        let roster = |s: Side| match s {
            Side::Ally => map.allies(),
            Side::Enemy => map.enemies(),
        };
        for (i, g) in groups.iter().enumerate() {
            if !roster(g.side).iter().any(|(k, _)| *k == g.kind) {
                return Err(self.err(
                    format!("groups[{i}].kind"),
                    format!(
                        "map {} has no {} {} (its roster: {})",
                        map.name(),
                        side_name(g.side),
                        g.kind.name(),
                        roster_text(map)
                    ),
                ));
            }
        }
        for side in [Side::Ally, Side::Enemy] {
            for &(kind, need) in roster(side) {
                let idx: Vec<usize> = (0..groups.len())
                    .filter(|&i| groups[i].kind == kind && groups[i].side == side)
                    .collect();
                let have: usize = idx.iter().map(|&i| groups[i].count).sum();
                if have != need {
                    let field = if idx.is_empty() {
                        "groups".to_string()
                    } else {
                        idx.iter()
                            .map(|i| format!("groups[{i}].count"))
                            .collect::<Vec<_>>()
                            .join(" + ")
                    };
                    return Err(self.err(
                        field,
                        format!(
                            "map {} needs {need} {} {} in total, the laydown places {have} (roster: {})",
                            map.name(),
                            side_name(side),
                            kind.name(),
                            roster_text(map)
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    fn check_regions(&self, terrain: &Terrain, groups: &[Group]) -> Result<(), LaydownError> {
        // A group's point must reach a free cell if it, or a `with` group on it, is ground.
        let n = groups.len();
        let ground = |g: &Group| !g.kind.stats(BaneDamage::default()).air;
        let mut needs_free: Vec<bool> = groups.iter().map(ground).collect();
        for i in 0..n {
            if ground(&groups[i]) {
                let mut g = i;
                while let Anchor::With(a) = groups[g].anchor {
                    needs_free[a] = true;
                    g = a;
                }
            }
        }
        for (i, g) in groups.iter().enumerate() {
            let (p, absolute) = match &g.anchor {
                Anchor::Own(p) => (p, true),
                Anchor::Around(_, p) => (p, false),
                Anchor::With(_) => continue,
            };
            let user = if ground(g) {
                format!("ground unit(s) of group {:?}", g.name)
            } else {
                format!("group {:?}", g.name)
            };
            self.check_leaves(
                terrain,
                p,
                &format!("groups[{i}].placement"),
                absolute,
                needs_free[i],
                &user,
            )?;
        }
        Ok(())
    }

    fn check_leaves(
        &self,
        terrain: &Terrain,
        p: &Placement,
        path: &str,
        absolute: bool,
        needs_free: bool,
        user: &str,
    ) -> Result<(), LaydownError> {
        let (field, blocked) = match p {
            Placement::Choice { options, .. } => {
                for (k, o) in options.iter().enumerate() {
                    self.check_leaves(
                        terrain,
                        o,
                        &format!("{path}.choice[{k}]"),
                        absolute,
                        needs_free,
                        user,
                    )?;
                }
                return Ok(());
            }
            &Placement::Point { x, y } => {
                let f = format!("{path}.point");
                if absolute {
                    self.in_map(x, y, &f, "point")?;
                }
                (f, Blocked::Snap)
            }
            &Placement::Rect {
                x0,
                y0,
                x1,
                y1,
                blocked,
            } => {
                let f = format!("{path}.rect");
                if absolute {
                    self.in_map(x0, y0, &f, "corner (x0, y0)")?;
                    self.in_map(x1, y1, &f, "corner (x1, y1)")?;
                }
                (f, blocked)
            }
            &Placement::Disk {
                cx, cy, blocked, ..
            } => {
                let f = format!("{path}.disk");
                if absolute {
                    self.in_map(cx, cy, &f, "center")?;
                }
                (f, blocked)
            }
            &Placement::Annulus {
                cx,
                cy,
                r0,
                blocked,
                ..
            } => {
                let f = format!("{path}.annulus");
                if absolute {
                    self.in_map(cx, cy, &f, "center")?;
                    let far = [(0.0, 0.0), (32.0, 0.0), (0.0, 32.0), (32.0, 32.0)]
                        .iter()
                        .map(|(x, y)| ((x - cx) * (x - cx) + (y - cy) * (y - cy)).sqrt())
                        .fold(0.0f32, f32::max);
                    if r0 >= far {
                        return Err(self.err(
                            f,
                            format!("the ring (r0 = {r0}) lies entirely outside the map"),
                        ));
                    }
                }
                (f, blocked)
            }
        };
        if absolute && (needs_free || blocked == Blocked::Resample) && !region_has_free(terrain, p)
        {
            return Err(self.err(
                field,
                format!("region has no free (unblocked) cell for the {user}"),
            ));
        }
        Ok(())
    }
}
