//! Unit kinds and their normal-speed stats (`docs/WORLD.md`, "Units").

use serde::{Deserialize, Serialize};

/// Game loops per second of normal-speed game time.
pub const LOOPS_PER_SEC: f32 = 16.0;
/// Game loops per environment step (SMAC `step_mul`).
pub const LOOPS_PER_STEP: u32 = 8;

/// Which team a unit fights for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// Learning agents.
    Ally,
    /// Scripted opponents.
    Enemy,
}

/// Every unit type that appears on the three maps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UnitKind {
    /// Zerg suicide unit (`Baneling_RL`).
    Baneling,
    /// Flying scout with no weapon (`Overload_RL`, the paper's "overseer").
    Overlord,
    /// Zerg ranged ground unit (ally `Roach_RL` or the standard enemy Roach).
    Roach,
    /// Terran raider, may cross cliffs.
    Reaper,
    /// Protoss ranged unit with shields.
    Stalker,
    /// Protoss melee unit with shields.
    Zealot,
}

/// Attribute bit: Light.
pub const ATTR_LIGHT: u8 = 1;
/// Attribute bit: Armored.
pub const ATTR_ARMORED: u8 = 2;
/// Attribute bit: Biological.
pub const ATTR_BIOLOGICAL: u8 = 4;
/// Attribute bit: Mechanical.
pub const ATTR_MECHANICAL: u8 = 8;

/// A unit's weapon (per hit values; `hits` hits per shot).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weapon {
    /// Base damage of one hit.
    pub damage: f32,
    /// Bonus damage of one hit against targets with attribute `bonus_attr`.
    pub bonus: f32,
    /// Attribute bits that receive the bonus (0: none).
    pub bonus_attr: u8,
    /// Hits per shot (each hit pays armor separately).
    pub hits: u8,
    /// Range in cells, edge to edge (added to both radii).
    pub range: f32,
    /// Cooldown between shots in game loops (normal speed).
    pub period_loops: f32,
    /// Whether it can hit air units.
    pub hits_air: bool,
    /// Baneling-style suicide splash (range is contact range, `splash` the radius).
    pub suicide: bool,
    /// Splash radius (0 for single target).
    pub splash: f32,
}

/// Static stats of one unit type (normal-speed values).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnitStats {
    /// Maximum hit points.
    pub hp: f32,
    /// Maximum shields (0 for non-Protoss).
    pub shield: f32,
    /// Armor applied per hit to HP damage.
    pub armor: f32,
    /// HP regeneration per second (Zerg).
    pub hp_regen: f32,
    /// Movement speed, cells per second.
    pub speed: f32,
    /// Collision radius.
    pub radius: f32,
    /// Flying (ignores terrain and ground collisions).
    pub air: bool,
    /// Attribute bits.
    pub attrs: u8,
    /// Weapon, if any.
    pub weapon: Option<Weapon>,
}

/// Shield regeneration rate (per second) of Protoss units once undamaged long enough.
pub const SHIELD_REGEN_PER_SEC: f32 = 2.0;
/// Loops without damage before Protoss shields regenerate (10 s).
pub const SHIELD_REGEN_DELAY_LOOPS: u32 = 160;
/// Zerg HP regeneration per second.
pub const ZERG_REGEN: f32 = 0.2734;

impl UnitKind {
    /// All kinds, in declaration order.
    pub const ALL: [UnitKind; 6] = [
        UnitKind::Baneling,
        UnitKind::Overlord,
        UnitKind::Roach,
        UnitKind::Reaper,
        UnitKind::Stalker,
        UnitKind::Zealot,
    ];

    /// Lower-case name as used in laydown files and logs.
    pub fn name(self) -> &'static str {
        match self {
            UnitKind::Baneling => "baneling",
            UnitKind::Overlord => "overlord",
            UnitKind::Roach => "roach",
            UnitKind::Reaper => "reaper",
            UnitKind::Stalker => "stalker",
            UnitKind::Zealot => "zealot",
        }
    }

    /// Parse a lower-case name (see [`UnitKind::name`]).
    pub fn from_name(s: &str) -> Option<UnitKind> {
        UnitKind::ALL.into_iter().find(|k| k.name() == s)
    }

    /// Stats with baneling damage `bane_damage` (16: SC2 4.10, the default; 20: current).
    pub fn stats(self, bane_damage: BaneDamage) -> UnitStats {
        match self {
            UnitKind::Baneling => {
                let (damage, bonus) = match bane_damage {
                    BaneDamage::V16 => (16.0, 19.0),
                    BaneDamage::V20 => (20.0, 15.0),
                };
                UnitStats {
                    hp: 30.0,
                    shield: 0.0,
                    armor: 0.0,
                    hp_regen: ZERG_REGEN,
                    speed: 2.5,
                    radius: 0.375,
                    air: false,
                    attrs: ATTR_BIOLOGICAL,
                    weapon: Some(Weapon {
                        damage,
                        bonus,
                        bonus_attr: ATTR_LIGHT,
                        hits: 1,
                        range: 0.25,
                        period_loops: 0.0,
                        hits_air: false,
                        suicide: true,
                        splash: 2.2,
                    }),
                }
            }
            UnitKind::Overlord => UnitStats {
                hp: 200.0,
                shield: 0.0,
                armor: 0.0,
                hp_regen: ZERG_REGEN,
                speed: 0.4687,
                radius: 1.0,
                air: true,
                attrs: ATTR_ARMORED | ATTR_BIOLOGICAL,
                weapon: None,
            },
            UnitKind::Roach => UnitStats {
                hp: 145.0,
                shield: 0.0,
                armor: 1.0,
                hp_regen: ZERG_REGEN,
                speed: 2.25,
                radius: 0.625,
                air: false,
                attrs: ATTR_ARMORED | ATTR_BIOLOGICAL,
                weapon: Some(Weapon {
                    damage: 16.0,
                    bonus: 0.0,
                    bonus_attr: 0,
                    hits: 1,
                    range: 4.0,
                    period_loops: 16.0,
                    hits_air: false,
                    suicide: false,
                    splash: 0.0,
                }),
            },
            UnitKind::Reaper => UnitStats {
                hp: 60.0,
                shield: 0.0,
                armor: 0.0,
                hp_regen: 0.0,
                speed: 3.75,
                radius: 0.375,
                air: false,
                attrs: ATTR_LIGHT | ATTR_BIOLOGICAL,
                weapon: Some(Weapon {
                    damage: 4.0,
                    bonus: 0.0,
                    bonus_attr: 0,
                    hits: 2,
                    range: 3.0,
                    period_loops: 1.1 * LOOPS_PER_SEC,
                    hits_air: false,
                    suicide: false,
                    splash: 0.0,
                }),
            },
            UnitKind::Stalker => UnitStats {
                hp: 80.0,
                shield: 80.0,
                armor: 1.0,
                hp_regen: 0.0,
                speed: 2.9531,
                radius: 0.625,
                air: false,
                attrs: ATTR_ARMORED | ATTR_MECHANICAL,
                weapon: Some(Weapon {
                    damage: 13.0,
                    bonus: 5.0,
                    bonus_attr: ATTR_ARMORED,
                    hits: 1,
                    range: 6.0,
                    period_loops: 1.87 * LOOPS_PER_SEC,
                    hits_air: true,
                    suicide: false,
                    splash: 0.0,
                }),
            },
            UnitKind::Zealot => UnitStats {
                hp: 100.0,
                shield: 50.0,
                armor: 1.0,
                hp_regen: 0.0,
                speed: 2.25,
                radius: 0.5,
                air: false,
                attrs: ATTR_LIGHT | ATTR_BIOLOGICAL,
                weapon: Some(Weapon {
                    damage: 8.0,
                    bonus: 0.0,
                    bonus_attr: 0,
                    hits: 2,
                    range: 0.1,
                    period_loops: 1.2 * LOOPS_PER_SEC,
                    hits_air: false,
                    suicide: false,
                    splash: 0.0,
                }),
            },
        }
    }

    /// SMAC's `max_cd` normalizer for the state's cooldown feature (35 stalker, 15 otherwise).
    pub fn max_cooldown(self) -> f32 {
        match self {
            UnitKind::Stalker => 35.0,
            _ => 15.0,
        }
    }
}

/// The baneling damage stats version (knob `bane_damage`, `docs/WORLD.md`, "Units").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum BaneDamage {
    /// SC2 4.10 (the version SMAC used): 16 (+19 vs Light). The default.
    #[default]
    #[serde(rename = "16")]
    V16,
    /// Current Liquipedia value: 20 (+15 vs Light).
    #[serde(rename = "20")]
    V20,
}

/// Damage one hit of `w` deals to HP and shields of a target: `(shield_loss, hp_loss)`.
///
/// Shields absorb first (no armor on shields); the remainder reaches HP as
/// `max(r - armor, 0.5)`.
pub fn hit_damage(w: &Weapon, target: &UnitStats, target_shield: f32) -> (f32, f32) {
    let mut d = w.damage;
    if w.bonus_attr & target.attrs != 0 {
        d += w.bonus;
    }
    let s = d.min(target_shield.max(0.0));
    let r = d - s;
    let hp = if r > 0.0 {
        (r - target.armor).max(0.5)
    } else {
        0.0
    };
    (s, hp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stalker_needs_13_shots_for_a_zealot() {
        let st = UnitKind::Stalker.stats(BaneDamage::V16);
        let z = UnitKind::Zealot.stats(BaneDamage::V16);
        let w = st.weapon.unwrap();
        let (mut hp, mut sh, mut shots) = (z.hp, z.shield, 0);
        while hp > 0.0 {
            let (ds, dh) = hit_damage(&w, &z, sh);
            sh -= ds;
            hp -= dh;
            shots += 1;
        }
        assert_eq!(shots, 13);
    }

    #[test]
    fn baneling_hit_on_roach_is_15() {
        let b = UnitKind::Baneling.stats(BaneDamage::V16).weapon.unwrap();
        let r = UnitKind::Roach.stats(BaneDamage::V16);
        assert_eq!(hit_damage(&b, &r, 0.0), (0.0, 15.0));
        let b20 = UnitKind::Baneling.stats(BaneDamage::V20).weapon.unwrap();
        assert_eq!(hit_damage(&b20, &r, 0.0), (0.0, 19.0));
    }

    #[test]
    fn names_round_trip() {
        for k in UnitKind::ALL {
            assert_eq!(UnitKind::from_name(k.name()), Some(k));
        }
        assert_eq!(UnitKind::from_name("marine"), None);
    }
}
