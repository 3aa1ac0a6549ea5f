//! Ground routing: precomputed distance fields over the 32 x 32 cell grid.
//!
//! For every target cell the field holds the cost of the cheapest 8-connected path from every
//! cell to it (straight step 5, diagonal step 7, roughly 1 : sqrt 2). A diagonal step is allowed
//! only when both orthogonal cells beside it are free, so paths never cut a blocked corner.
//! The target cell itself is seeded with cost 0 even when it is blocked (a cliff-jumping reaper
//! may stand in the pit), and paths only ever pass through free cells.
//!
//! The fields depend on the map only, so they are computed once per process per map (1024
//! Dijkstra runs over 1024 cells, a few tens of milliseconds) and shared read-only by every
//! world, thread and episode: routing on the hot path is a table look-up with no allocation.

use super::maps::MapId;
use super::terrain::{Terrain, MAP_SIZE};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::sync::OnceLock;

/// Number of cells in the grid.
pub const CELLS: usize = MAP_SIZE * MAP_SIZE;
/// Field value of a cell that cannot reach the target.
pub const UNREACHABLE: u16 = u16::MAX;
/// Cost of an orthogonal step.
pub const STRAIGHT_COST: u16 = 5;
/// Cost of a diagonal step.
pub const DIAGONAL_COST: u16 = 7;

/// The 8 neighbour offsets in the fixed order used for tie-breaking: E, W, N, S, NE, NW, SE, SW.
const NEIGHBOURS: [(i32, i32); 8] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (-1, 1),
    (1, -1),
    (-1, -1),
];

/// Cell index of cell `(x, y)`.
#[inline]
pub fn cell_index(x: i32, y: i32) -> usize {
    x as usize * MAP_SIZE + y as usize
}

/// Distance fields to every target cell of one terrain.
#[derive(Debug)]
pub struct DistanceFields {
    /// `dist[target * CELLS + cell]`: path cost from `cell` to `target`.
    dist: Vec<u16>,
    /// Free/blocked copy of the terrain, indexed like the fields.
    blocked: Vec<bool>,
}

/// Whether a step from cell `(x, y)` by `(dx, dy)` is allowed on `t` (destination free, and for
/// a diagonal both orthogonal neighbours free).
#[inline]
fn step_allowed(t: &Terrain, x: i32, y: i32, dx: i32, dy: i32) -> bool {
    if t.blocked_cell(x + dx, y + dy) {
        return false;
    }
    if dx != 0 && dy != 0 && (t.blocked_cell(x + dx, y) || t.blocked_cell(x, y + dy)) {
        return false;
    }
    true
}

impl DistanceFields {
    /// Compute the fields of every target cell of `terrain`.
    pub fn compute(terrain: &Terrain) -> DistanceFields {
        let mut dist = vec![UNREACHABLE; CELLS * CELLS];
        let mut blocked = vec![false; CELLS];
        for x in 0..MAP_SIZE as i32 {
            for y in 0..MAP_SIZE as i32 {
                blocked[cell_index(x, y)] = terrain.blocked_cell(x, y);
            }
        }
        let mut heap = BinaryHeap::new();
        for target in 0..CELLS {
            let field = &mut dist[target * CELLS..(target + 1) * CELLS];
            field[target] = 0;
            heap.clear();
            heap.push(Reverse((0u16, target as u16)));
            while let Some(Reverse((d, c))) = heap.pop() {
                let c = c as usize;
                if d > field[c] {
                    continue;
                }
                let (x, y) = ((c / MAP_SIZE) as i32, (c % MAP_SIZE) as i32);
                for (dx, dy) in NEIGHBOURS {
                    // Paths are symmetric between free cells, so expanding "backwards" from the
                    // target with the same step rule gives the cost of reaching the target.
                    if !step_allowed(terrain, x, y, dx, dy) {
                        continue;
                    }
                    let cost = if dx != 0 && dy != 0 {
                        DIAGONAL_COST
                    } else {
                        STRAIGHT_COST
                    };
                    let n = cell_index(x + dx, y + dy);
                    let nd = d + cost;
                    if nd < field[n] {
                        field[n] = nd;
                        heap.push(Reverse((nd, n as u16)));
                    }
                }
            }
        }
        DistanceFields { dist, blocked }
    }

    /// Path cost from `cell` to `target` ([`UNREACHABLE`] if none).
    #[inline]
    pub fn cost(&self, target: usize, cell: usize) -> u16 {
        self.dist[target * CELLS + cell]
    }

    /// The neighbour cell to head for on the cheapest path from `(x, y)` to `target`, or `None`
    /// when already there or when the target cannot be reached. Ties go to the first neighbour
    /// in the fixed order E, W, N, S, NE, NW, SE, SW.
    #[inline]
    pub fn next_cell(&self, x: i32, y: i32, target: usize) -> Option<(i32, i32)> {
        let here = cell_index(x, y);
        if here == target {
            return None;
        }
        let field = &self.dist[target * CELLS..(target + 1) * CELLS];
        let mut best: Option<(u32, (i32, i32))> = None;
        for (dx, dy) in NEIGHBOURS {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= MAP_SIZE as i32 || ny >= MAP_SIZE as i32 {
                continue;
            }
            let n = cell_index(nx, ny);
            // The target cell may be blocked (seeded anyway); every other waypoint must be free.
            if n != target && self.blocked[n] {
                continue;
            }
            if dx != 0
                && dy != 0
                && (self.blocked[cell_index(nx, y)] || self.blocked[cell_index(x, ny)])
            {
                continue;
            }
            let d = field[n];
            if d == UNREACHABLE {
                continue;
            }
            let step = if dx != 0 && dy != 0 {
                DIAGONAL_COST
            } else {
                STRAIGHT_COST
            };
            let total = d as u32 + step as u32;
            if best.is_none_or(|(b, _)| total < b) {
                best = Some((total, (nx, ny)));
            }
        }
        best.map(|(_, c)| c)
    }
}

/// The shared distance fields of `map`, or `None` for a map without blocked cells (where a
/// straight line is always a shortest path).
pub fn fields_for(map: MapId) -> Option<&'static DistanceFields> {
    static FIELDS_10B: OnceLock<DistanceFields> = OnceLock::new();
    static FIELDS_2R: OnceLock<DistanceFields> = OnceLock::new();
    let cell = match map {
        MapId::O1B10VsR1 => &FIELDS_10B,
        MapId::O1R2VsR4 => &FIELDS_2R,
        MapId::S3VsZ5 => return None,
    };
    Some(cell.get_or_init(|| DistanceFields::compute(&map.terrain())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_costs_are_octile() {
        let f = DistanceFields::compute(&Terrain::flat());
        let t = cell_index(10, 10);
        assert_eq!(f.cost(t, cell_index(13, 10)), 15);
        assert_eq!(f.cost(t, cell_index(13, 13)), 21);
        assert_eq!(f.cost(t, cell_index(14, 12)), 14 + 10);
        assert_eq!(f.next_cell(13, 13, t), Some((12, 12)));
        assert_eq!(f.next_cell(10, 10, t), None);
    }

    #[test]
    fn pit_paths_go_around() {
        let f = fields_for(MapId::O1R2VsR4).unwrap();
        // From the left strip to the right strip at mid height: must go around the pit
        // (pit spans x 7..=24, y 5..=26), so far longer than the straight 20 cells.
        let t = cell_index(27, 16);
        let d = f.cost(t, cell_index(3, 16));
        assert!(d != UNREACHABLE && d > 5 * 30, "cost {d}");
        // Walking the waypoints never enters a blocked cell and reaches the target.
        let terrain = MapId::O1R2VsR4.terrain();
        let (mut x, mut y) = (3, 16);
        let mut steps = 0;
        while let Some((nx, ny)) = f.next_cell(x, y, t) {
            assert!(!terrain.blocked_cell(nx, ny));
            (x, y) = (nx, ny);
            steps += 1;
            assert!(steps < 200);
        }
        assert_eq!(cell_index(x, y), t);
    }
}
