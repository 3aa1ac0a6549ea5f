//! Reading the laydown file format (`docs/LAYDOWNS.md`): TOML syntax, keys, types and value
//! ranges of every field, into raw groups that `check` links and validates.

use super::{Blocked, Laydown, LaydownError, Placement, DEFAULT_START_JITTER};
use crate::world::terrain::MAP_SIZE_F;
use crate::world::{EnemyPolicy, MapId, Side, UnitKind};
use std::path::Path;

/// Reads one laydown's TOML table; every error names `source` (a path or built-in label).
pub(super) struct Parser<'a> {
    pub(super) source: &'a str,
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

/// Raw group before reference resolution.
pub(super) struct RawGroup {
    pub(super) name: String,
    pub(super) kind: UnitKind,
    pub(super) side: Side,
    pub(super) count: usize,
    pub(super) shared: bool,
    pub(super) placement: Option<Placement>,
    pub(super) with: Option<String>,
    pub(super) around: Option<String>,
    pub(super) choice_follows: Option<String>,
    pub(super) start_jitter: Option<f32>,
}

impl<'a> Parser<'a> {
    pub(super) fn err(&self, field: impl Into<String>, reason: impl Into<String>) -> LaydownError {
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

    pub(super) fn in_map(
        &self,
        x: f32,
        y: f32,
        field: &str,
        what: &str,
    ) -> Result<(), LaydownError> {
        if (0.0..=MAP_SIZE_F).contains(&x) && (0.0..=MAP_SIZE_F).contains(&y) {
            Ok(())
        } else {
            Err(self.err(
                field,
                format!("{what} ({x}, {y}) lies outside the map [0, 32] x [0, 32]"),
            ))
        }
    }

    pub(super) fn laydown(&self, t: &toml::Table) -> Result<Laydown, LaydownError> {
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
}
