//! Drawing scenarios from a [`Laydown`]: placements, rejection sampling, packing and start
//! jitter (`docs/WORLD.md`, "Laydowns"; `docs/LAYDOWNS.md`).

use super::{Anchor, Blocked, Laydown, Placement, PACK_GAP};
use crate::world::terrain::MAP_SIZE_F;
use crate::world::{BaneDamage, Scenario, Side, Spawn};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Rejection-sampling budget for one region draw (outside the map, or blocked with
/// `blocked = "resample"`); after it the last draw is clamped into the map and snapped.
const MAX_TRIES: usize = 1000;

impl Laydown {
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
