//! The three maps: their rosters, limits, reward normalizers and terrain.

use super::terrain::Terrain;
use super::units::UnitKind;
use serde::{Deserialize, Serialize};

/// One of the paper's three maps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum MapId {
    /// 1 Overlord + 10 Banelings vs 1 Roach.
    #[serde(rename = "1o_10b_vs_1r")]
    O1B10VsR1,
    /// 1 Overlord + 2 Roaches vs 4 Reapers.
    #[serde(rename = "1o_2r_vs_4r")]
    O1R2VsR4,
    /// 3 Stalkers vs 5 Zealots.
    #[serde(rename = "3s_vs_5z")]
    S3VsZ5,
}

impl MapId {
    /// All maps.
    pub const ALL: [MapId; 3] = [MapId::O1B10VsR1, MapId::O1R2VsR4, MapId::S3VsZ5];

    /// The map's SMAC name.
    pub fn name(self) -> &'static str {
        match self {
            MapId::O1B10VsR1 => "1o_10b_vs_1r",
            MapId::O1R2VsR4 => "1o_2r_vs_4r",
            MapId::S3VsZ5 => "3s_vs_5z",
        }
    }

    /// Parse a SMAC map name.
    pub fn from_name(s: &str) -> Option<MapId> {
        MapId::ALL.into_iter().find(|m| m.name() == s)
    }

    /// Number of learning agents.
    pub fn n_agents(self) -> usize {
        match self {
            MapId::O1B10VsR1 => 11,
            MapId::O1R2VsR4 | MapId::S3VsZ5 => 3,
        }
    }

    /// Number of enemies.
    pub fn n_enemies(self) -> usize {
        match self {
            MapId::O1B10VsR1 => 1,
            MapId::O1R2VsR4 => 4,
            MapId::S3VsZ5 => 5,
        }
    }

    /// Number of actions (`6 + n_enemies`).
    pub fn n_actions(self) -> usize {
        6 + self.n_enemies()
    }

    /// Episode limit in env steps.
    pub fn limit(self) -> u32 {
        match self {
            MapId::O1B10VsR1 | MapId::O1R2VsR4 => 50,
            MapId::S3VsZ5 => 250,
        }
    }

    /// SMAC's `max_reward` (reward is scaled by `20 / max_reward`).
    pub fn max_reward(self) -> f32 {
        match self {
            MapId::O1B10VsR1 => 355.0,
            MapId::O1R2VsR4 => 480.0,
            MapId::S3VsZ5 => 1000.0,
        }
    }

    /// Ally roster as (kind, count), in agent index order after sorting (type order).
    pub fn allies(self) -> &'static [(UnitKind, usize)] {
        match self {
            MapId::O1B10VsR1 => &[(UnitKind::Baneling, 10), (UnitKind::Overlord, 1)],
            MapId::O1R2VsR4 => &[(UnitKind::Overlord, 1), (UnitKind::Roach, 2)],
            MapId::S3VsZ5 => &[(UnitKind::Stalker, 3)],
        }
    }

    /// Enemy roster as (kind, count).
    pub fn enemies(self) -> &'static [(UnitKind, usize)] {
        match self {
            MapId::O1B10VsR1 => &[(UnitKind::Roach, 1)],
            MapId::O1R2VsR4 => &[(UnitKind::Reaper, 4)],
            MapId::S3VsZ5 => &[(UnitKind::Zealot, 5)],
        }
    }

    /// Ally type order used for agent indexing and the ally type one-hot (empty: no type bits).
    /// On 1o_10b the one-hot is Overlord `[1,0]`, Baneling `[0,1]` while agents sort banelings
    /// first; see [`MapId::ally_type_bit`].
    pub fn ally_sort_rank(self, kind: UnitKind) -> u8 {
        match (self, kind) {
            (MapId::O1B10VsR1, UnitKind::Baneling) => 0,
            (MapId::O1B10VsR1, UnitKind::Overlord) => 1,
            (MapId::O1R2VsR4, UnitKind::Overlord) => 0,
            (MapId::O1R2VsR4, UnitKind::Roach) => 1,
            _ => 0,
        }
    }

    /// Number of unit type bits in obs/state one-hots (2 on the `1o` maps, 0 on 3s_vs_5z).
    pub fn unit_type_bits(self) -> usize {
        match self {
            MapId::S3VsZ5 => 0,
            _ => 2,
        }
    }

    /// Index of the set bit in an ally's type one-hot (`docs/WORLD.md`, "Type one-hots and
    /// agent order": 1o_10b Overlord `[1,0]`, Baneling `[0,1]`; 1o_2r Roach `[1,0]`, Overlord
    /// `[0,1]`), `None` without type bits.
    pub fn ally_type_bit(self, kind: UnitKind) -> Option<usize> {
        match (self, kind) {
            (MapId::O1B10VsR1, UnitKind::Overlord) => Some(0),
            (MapId::O1B10VsR1, _) => Some(1),
            (MapId::O1R2VsR4, UnitKind::Roach) => Some(0),
            (MapId::O1R2VsR4, _) => Some(1),
            (MapId::S3VsZ5, _) => None,
        }
    }

    /// Index of the set bit in an enemy's type one-hot (always `[1,0]` on the `1o` maps).
    pub fn enemy_type_bit(self, _kind: UnitKind) -> Option<usize> {
        match self {
            MapId::S3VsZ5 => None,
            _ => Some(0),
        }
    }

    /// Whether units carry shields (the Protoss map): adds shield features to obs and state.
    pub fn has_shields(self) -> bool {
        matches!(self, MapId::S3VsZ5)
    }

    /// The map's terrain (shipped grid files; 3s_vs_5z is flat).
    pub fn terrain(self) -> Terrain {
        let text = match self {
            MapId::O1B10VsR1 => include_str!("../../maps/1o_10b_vs_1r.grid"),
            MapId::O1R2VsR4 => include_str!("../../maps/1o_2r_vs_4r.grid"),
            MapId::S3VsZ5 => return Terrain::flat(),
        };
        // The shipped grids are parsed in a unit test, so this cannot fail at run time.
        Terrain::parse(text).unwrap_or_else(|e| panic!("shipped grid for {}: {e}", self.name()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rosters_match_counts() {
        for m in MapId::ALL {
            let a: usize = m.allies().iter().map(|(_, n)| n).sum();
            let e: usize = m.enemies().iter().map(|(_, n)| n).sum();
            assert_eq!((a, e), (m.n_agents(), m.n_enemies()));
            assert_eq!(MapId::from_name(m.name()), Some(m));
            let _ = m.terrain();
        }
    }
}
