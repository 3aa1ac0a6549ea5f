//! Ground-blocking terrain grids (32 x 32 cells), parsed from the shipped `maps/*.grid` files.

/// Map side length in cells.
pub const MAP_SIZE: usize = 32;
/// Map side length as a float.
pub const MAP_SIZE_F: f32 = MAP_SIZE as f32;

/// A 32 x 32 grid of ground-blocked cells. Air units ignore it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Terrain {
    blocked: [[bool; MAP_SIZE]; MAP_SIZE], // [x][y]
}

/// Error parsing a `.grid` file.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum GridError {
    /// The file does not have 32 grid rows.
    #[error("expected {MAP_SIZE} grid rows, found {0}")]
    Rows(usize),
    /// A row does not have 32 cells, or has a character other than `#` and `.`.
    #[error("grid row {row} (from the top) is malformed: {reason}")]
    Row {
        /// Row index counted from the top of the file (y = 31 - row).
        row: usize,
        /// What is wrong.
        reason: String,
    },
}

impl Terrain {
    /// A flat map: nothing blocked.
    pub fn flat() -> Terrain {
        Terrain {
            blocked: [[false; MAP_SIZE]; MAP_SIZE],
        }
    }

    /// Parse the `.grid` text format: `#` comment lines, then 32 rows of `#`/`.`, the first
    /// row is y = 31 and the first column x = 0.
    pub fn parse(text: &str) -> Result<Terrain, GridError> {
        let rows: Vec<&str> = text
            .lines()
            .map(str::trim_end)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .collect();
        if rows.len() != MAP_SIZE {
            return Err(GridError::Rows(rows.len()));
        }
        let mut t = Terrain::flat();
        for (r, line) in rows.iter().enumerate() {
            if line.len() != MAP_SIZE {
                return Err(GridError::Row {
                    row: r,
                    reason: format!("{} cells instead of {MAP_SIZE}", line.len()),
                });
            }
            let y = MAP_SIZE - 1 - r;
            for (x, c) in line.bytes().enumerate() {
                t.blocked[x][y] = match c {
                    b'#' => true,
                    b'.' => false,
                    other => {
                        return Err(GridError::Row {
                            row: r,
                            reason: format!("unexpected character {:?}", other as char),
                        })
                    }
                };
            }
        }
        Ok(t)
    }

    /// Whether cell `(x, y)` blocks ground units. Out-of-range cells count as blocked.
    #[inline]
    pub fn blocked_cell(&self, x: i32, y: i32) -> bool {
        if x < 0 || y < 0 || x >= MAP_SIZE as i32 || y >= MAP_SIZE as i32 {
            return true;
        }
        self.blocked[x as usize][y as usize]
    }

    /// Whether the point `(x, y)` lies in a blocked cell or outside `[0, 32)^2`.
    #[inline]
    pub fn blocked_at(&self, x: f32, y: f32) -> bool {
        if !(0.0..MAP_SIZE_F).contains(&x) || !(0.0..MAP_SIZE_F).contains(&y) {
            return true;
        }
        self.blocked[x as usize][y as usize]
    }

    /// Number of blocked cells.
    pub fn blocked_count(&self) -> usize {
        self.blocked.iter().flatten().filter(|b| **b).count()
    }

    /// Center of the free cell nearest to `(x, y)` (Euclidean distance to the cell center,
    /// ties broken by lowest x then y), or `None` if every cell is blocked.
    pub fn nearest_free(&self, x: f32, y: f32) -> Option<(f32, f32)> {
        let mut best: Option<(f32, (f32, f32))> = None;
        for cx in 0..MAP_SIZE {
            for cy in 0..MAP_SIZE {
                if self.blocked[cx][cy] {
                    continue;
                }
                let (px, py) = (cx as f32 + 0.5, cy as f32 + 0.5);
                let d = (px - x) * (px - x) + (py - y) * (py - y);
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, (px, py)));
                }
            }
        }
        best.map(|(_, p)| p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_grids_have_the_spec_counts() {
        let a = Terrain::parse(include_str!("../../maps/1o_10b_vs_1r.grid")).unwrap();
        assert_eq!(a.blocked_count(), 90);
        let b = Terrain::parse(include_str!("../../maps/1o_2r_vs_4r.grid")).unwrap();
        assert_eq!(b.blocked_count(), 392);
        // Spot checks against docs/WORLD.md, "Terrain": y=9 has x 13-16 blocked on 1o_10b;
        // the pit covers x 7-24 at y 6.
        assert!(a.blocked_cell(13, 9) && a.blocked_cell(16, 9) && !a.blocked_cell(17, 9));
        assert!(b.blocked_cell(7, 6) && b.blocked_cell(24, 6) && !b.blocked_cell(25, 6));
        assert!(b.blocked_cell(8, 5) && !b.blocked_cell(7, 5));
    }

    #[test]
    fn malformed_grids_are_errors() {
        assert_eq!(Terrain::parse("# c\n...."), Err(GridError::Rows(1)));
        let mut text = String::new();
        for _ in 0..31 {
            text.push_str(&".".repeat(32));
            text.push('\n');
        }
        text.push_str(&"x".repeat(32));
        assert!(matches!(
            Terrain::parse(&text),
            Err(GridError::Row { row: 31, .. })
        ));
    }

    #[test]
    fn nearest_free_snaps_out_of_blocks() {
        let b = Terrain::parse(include_str!("../../maps/1o_2r_vs_4r.grid")).unwrap();
        let (x, y) = b.nearest_free(16.0, 16.0).unwrap();
        assert!(!b.blocked_at(x, y));
        assert_eq!(Terrain::flat().nearest_free(3.2, 4.9), Some((3.5, 4.5)));
    }
}
