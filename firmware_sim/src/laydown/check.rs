//! Validation of a parsed laydown against itself and its map: `with` / `around` /
//! `choice_follows` references (names, cycles, sampling order), the map's roster, and that
//! every region lies in the map and reaches a free cell where it must.

use super::parse::{Parser, RawGroup};
use super::{Anchor, Blocked, Group, LaydownError, Placement};
use crate::world::terrain::{Terrain, MAP_SIZE};
use crate::world::{BaneDamage, MapId, Side, UnitKind};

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

impl Parser<'_> {
    /// Resolve `with` / `around` / `choice_follows` names, check what `choice_follows` needs,
    /// reject cycles, and compute the sampling order.
    pub(super) fn link(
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

    pub(super) fn check_roster(&self, map: MapId, groups: &[Group]) -> Result<(), LaydownError> {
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

    pub(super) fn check_regions(
        &self,
        terrain: &Terrain,
        groups: &[Group],
    ) -> Result<(), LaydownError> {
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
