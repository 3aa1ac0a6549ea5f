//! The sweep file (`SWEEP.toml`) and its expansion into runs with stable names.
//!
//! A sweep file names a base [`TrainConfig`] TOML file, fixed overrides (`[set]`), a grid of
//! values (`[grid]`, the cartesian product), explicit points (`[[points]]`), the seeds every
//! run is repeated for, the budget (`t_max`), the evaluation (`[eval]`), the int8 export
//! (`[export]`), the plot (`[plot]`) and Slurm resources (`[slurm]`); docs/SWEEP.md has the
//! format with an example. Keys of `[set]`, `[grid]` and `[[points]]` are dotted config keys
//! (`cop.message_bytes`, `learner.lr`, `seed`, `world.sight`, ...), checked against the config:
//! an unknown key, a key that names a section, or a value of the wrong type is an error naming
//! the key.

use super::SweepError;
use crate::config::TrainConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use toml::{Table, Value};

/// `[eval]`: how every finished run is evaluated (the trainer's greedy `eval`: fixed seeds).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalSpec {
    /// Laydowns, one row each: built-in names, or laydown files (a path relative to the sweep
    /// file). Default `["train", "test1", "test2", "test3"]` (the toy game has no laydowns: the
    /// names only label rows of the same game).
    pub laydowns: Vec<String>,
    /// Greedy episodes per laydown. Default 1000.
    pub episodes: usize,
    /// Seed of the fixed evaluation seed set (`cop-train eval --seed`). Default 20000.
    pub seed: u64,
    /// Worlds in parallel (does not change the numbers). Default 8.
    pub envs: usize,
    /// COP runs: also evaluate every laydown with every inbox empty (the paper's message
    /// dropping), as rows `LAYDOWN (no messages)` of the same table. Default false.
    pub no_messages: bool,
}

impl Default for EvalSpec {
    fn default() -> Self {
        EvalSpec {
            laydowns: ["train", "test1", "test2", "test3"]
                .map(String::from)
                .to_vec(),
            episodes: 1000,
            seed: 20_000,
            envs: 8,
            no_messages: false,
        }
    }
}

/// `[export]`: int8 export of COP runs (`cop-train export`'s pipeline).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExportSpec {
    /// Export every COP run on a world map to `RUN/model.cop` after its evaluation (other
    /// methods have no model file and are skipped). Default false.
    pub int8: bool,
    /// Greedy calibration episodes. Default 64.
    pub calib_episodes: usize,
    /// Episodes of the float-vs-int8 action-agreement check. Default 50.
    pub parity_episodes: usize,
    /// Seed of the calibration and parity episodes. Default 7.
    pub seed: u64,
    /// Weight rounding: `gptq` (default) or `nearest`.
    pub rounding: RoundingSpec,
}

impl Default for ExportSpec {
    fn default() -> Self {
        ExportSpec {
            int8: false,
            calib_episodes: 64,
            parity_episodes: 50,
            seed: 7,
            rounding: RoundingSpec::Gptq,
        }
    }
}

/// [`ExportSpec::rounding`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoundingSpec {
    /// GPTQ (error-compensating).
    Gptq,
    /// Each weight to its nearest int8 step.
    Nearest,
}

/// `[plot]`: the win-rate plots of the collected table.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlotSpec {
    /// The varied key on the x axis (numeric values). Default: the first varied key (other than
    /// `seed`) whose values are all numbers; the other varied keys make the series.
    pub x: Option<String>,
    /// Plot log2 of the x values (message sizes 4, 8, 16, 32 evenly spaced). Default false.
    pub log2_x: bool,
}

/// `[slurm]`: resources of the Slurm array (`--slurm`); the command-line flags win.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlurmSpec {
    /// `--partition`. Default: the cluster's default partition.
    pub partition: Option<String>,
    /// `--time` (e.g. `"12:00:00"` or `"1-00:00:00"`). Default: the partition's limit.
    pub time: Option<String>,
    /// `--cpus-per-task`. Default 1.
    pub cpus: Option<u32>,
    /// `--mem` (e.g. `"4G"`). Default: the cluster's default.
    pub mem: Option<String>,
    /// Array tasks running at once (`--array=0-(N-1)%jobs`). Default: no limit.
    pub jobs: Option<usize>,
    /// Extra `#SBATCH` options, one per entry (e.g. `"--account=mylab"`, `"--qos=normal"`).
    pub sbatch: Vec<String>,
    /// Shell lines run before each task (e.g. `"module load gcc"`).
    pub setup: Vec<String>,
}

/// The file as written (private: [`Sweep::load`] checks and expands it).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSweep {
    name: Option<String>,
    base: Option<String>,
    out: Option<String>,
    t_max: Option<u64>,
    seeds: Option<Vec<u64>>,
    #[serde(default)]
    set: Table,
    #[serde(default)]
    grid: Table,
    #[serde(default)]
    points: Vec<Table>,
    #[serde(default)]
    eval: EvalSpec,
    #[serde(default)]
    export: ExportSpec,
    #[serde(default)]
    plot: PlotSpec,
    #[serde(default)]
    slurm: SlurmSpec,
}

/// One run of a sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct RunPlan {
    /// Position in the sweep's run list (the Slurm array index).
    pub index: usize,
    /// Stable name (from the varied keys and values) and directory name under the sweep's
    /// `out`.
    pub name: String,
    /// The run directory.
    pub dir: PathBuf,
    /// The value of every varied key (the sweep's [`Sweep::varied`] order).
    pub values: Vec<(String, Value)>,
    /// The run's full config.
    pub config: TrainConfig,
}

impl RunPlan {
    /// The run's group: its varied values without `seed` (the runs of a group differ only in
    /// their seed).
    pub fn group(&self) -> Vec<(String, Value)> {
        self.values
            .iter()
            .filter(|(k, _)| k != "seed")
            .cloned()
            .collect()
    }

    /// `key=value` of every varied key, space-separated (what `--dry-run` shows).
    pub fn overrides(&self) -> String {
        self.values
            .iter()
            .map(|(k, v)| format!("{k}={}", show_value(v)))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// A loaded and expanded sweep file.
#[derive(Clone, Debug)]
pub struct Sweep {
    /// The sweep file (absolute).
    pub file: PathBuf,
    /// Its name (`name`, default the file's stem).
    pub name: String,
    /// The base config file (absolute).
    pub base: PathBuf,
    /// Root of the run directories (absolute).
    pub out: PathBuf,
    /// The varied keys, sorted, `seed` last: the name and group of every run.
    pub varied: Vec<String>,
    /// The runs, seeds outermost (so every group gets its first seed first).
    pub runs: Vec<RunPlan>,
    /// `[eval]` (laydown files made absolute).
    pub eval: EvalSpec,
    /// `[export]`.
    pub export: ExportSpec,
    /// `[plot]`.
    pub plot: PlotSpec,
    /// `[slurm]`.
    pub slurm: SlurmSpec,
}

impl Sweep {
    /// Loads, checks and expands the sweep file at `path`; `out` overrides its `out`.
    pub fn load(path: &Path, out: Option<&Path>) -> Result<Sweep, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|source| SweepError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let file = normalize(&std::path::absolute(path).map_err(|source| SweepError::Io {
            path: path.to_path_buf(),
            source,
        })?);
        Sweep::from_str(&text, &file, out)
    }

    /// [`Sweep::load`] of the text of a sweep file at `file` (relative paths in it are relative
    /// to `file`'s directory).
    pub fn from_str(text: &str, file: &Path, out: Option<&Path>) -> Result<Sweep, SweepError> {
        let bad = |message: String| SweepError::File {
            path: file.display().to_string(),
            message,
        };
        let raw: RawSweep = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        let dir = file.parent().unwrap_or(Path::new("."));
        let name = match raw.name {
            Some(n) => n,
            None => file
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "sweep".into()),
        };
        if name.is_empty() || !name.chars().all(name_char) {
            return Err(bad(format!(
                "name {name:?}: use letters, digits and . _ + - only"
            )));
        }
        let base_rel = raw.base.ok_or_else(|| {
            bad("no `base`: the TrainConfig TOML file the runs start from (a path relative to the sweep file; `cop-train default-config` writes one)".into())
        })?;
        let base = normalize(&dir.join(&base_rel));
        let base_text = std::fs::read_to_string(&base)
            .map_err(|e| bad(format!("base {}: {e}", base.display())))?;
        let mut base_cfg: TrainConfig =
            toml::from_str(&base_text).map_err(|e| bad(format!("base {}: {e}", base.display())))?;
        // The base's laydown files (`laydown`, `schedule.track_laydowns`) are relative to the
        // base file, like every path of a sweep; each run's config gets them absolute.
        let base_dir = base.parent().unwrap_or(Path::new("."));
        let anchor = |l: &mut String| {
            let p = Path::new(l.as_str());
            if (l.contains('/') || l.ends_with(".toml")) && !p.is_absolute() {
                *l = normalize(&base_dir.join(p)).display().to_string();
            }
        };
        anchor(&mut base_cfg.laydown);
        base_cfg.schedule.track_laydowns.iter_mut().for_each(anchor);
        let out = match out {
            Some(o) => normalize(&std::path::absolute(o).map_err(|source| SweepError::Io {
                path: o.to_path_buf(),
                source,
            })?),
            None => normalize(&dir.join(raw.out.unwrap_or_else(|| format!("runs/{name}")))),
        };

        let schema = config_table(&TrainConfig::default());
        // [set]: fixed overrides.
        let mut set = Vec::new();
        for (k, v) in flatten(&raw.set) {
            if SWEEP_KEYS.contains(&k.as_str()) && get_key(&schema, &k).is_none() {
                return Err(bad(format!(
                    "[set]: `{k}` is a key of the sweep file, not of the config: put it above the first [table]"
                )));
            }
            let v = check_key(&schema, &k, v, "[set]").map_err(bad)?;
            set.push((k, v));
        }
        if let Some(t) = raw.t_max {
            if set.iter().any(|(k, _)| k == "t_max") {
                return Err(bad(
                    "t_max is given twice (top level and [set]); keep one".into()
                ));
            }
            set.push(("t_max".into(), Value::Integer(to_i64(t).map_err(bad)?)));
        }
        // [grid]: lists of values.
        let mut grid: Vec<(String, Vec<Value>)> = Vec::new();
        for (k, v) in flatten(&raw.grid) {
            let Value::Array(vals) = v else {
                return Err(bad(format!(
                    "[grid] {k} = {}: a grid key takes a list of values (a fixed value goes in [set])",
                    show_value(&v)
                )));
            };
            if vals.is_empty() {
                return Err(bad(format!(
                    "[grid] {k} = []: no values (give at least one)"
                )));
            }
            let vals = vals
                .into_iter()
                .map(|x| check_key(&schema, &k, x, "[grid]"))
                .collect::<Result<Vec<_>, _>>()
                .map_err(bad)?;
            grid.push((k, vals));
        }
        // [[points]]: explicit runs.
        let mut points: Vec<Vec<(String, Value)>> = Vec::new();
        for (i, p) in raw.points.iter().enumerate() {
            let what = format!("[[points]] #{}", i + 1);
            let mut pt = Vec::new();
            for (k, v) in flatten(p) {
                pt.push((k.clone(), check_key(&schema, &k, v, &what).map_err(bad)?));
            }
            if pt.is_empty() {
                return Err(bad(format!("{what} is empty (name the keys it sets)")));
            }
            points.push(pt);
        }
        let seeds = match raw.seeds {
            Some(s) if s.is_empty() => {
                return Err(bad("seeds = []: no seeds (give at least one)".into()))
            }
            Some(s) => Some(s),
            None => None,
        };
        // Keys given twice.
        let mut varied_keys: Vec<String> = grid.iter().map(|(k, _)| k.clone()).collect();
        for p in &points {
            for (k, _) in p {
                if !varied_keys.contains(k) {
                    varied_keys.push(k.clone());
                }
            }
        }
        for (k, _) in &set {
            if varied_keys.contains(k) {
                return Err(bad(format!(
                    "{k} is both fixed ([set] or t_max) and varied ([grid] or [[points]]); keep one"
                )));
            }
        }
        if seeds.is_some() {
            if set.iter().any(|(k, _)| k == "seed") || varied_keys.iter().any(|k| k == "seed") {
                return Err(bad(
                    "seed is given in `seeds` and as a config key; keep one (`seeds` repeats every run per seed)".into(),
                ));
            }
            varied_keys.push("seed".into());
        }
        varied_keys.sort_by(|a, b| (a == "seed", a).cmp(&(b == "seed", b)));
        varied_keys.dedup();

        // The combinations: the grid's cartesian product (first key slowest), then the points.
        let mut combos: Vec<Vec<(String, Value)>> = Vec::new();
        if !grid.is_empty() {
            let mut acc: Vec<Vec<(String, Value)>> = vec![Vec::new()];
            for (k, vals) in &grid {
                let mut next = Vec::with_capacity(acc.len() * vals.len());
                for a in &acc {
                    for v in vals {
                        let mut c = a.clone();
                        c.push((k.clone(), v.clone()));
                        next.push(c);
                    }
                }
                acc = next;
            }
            combos = acc;
        }
        combos.extend(points);
        if combos.is_empty() {
            combos.push(Vec::new());
        }
        let seed_list: Vec<Option<u64>> = match &seeds {
            Some(s) => s.iter().copied().map(Some).collect(),
            None => vec![None],
        };

        let mut base_table = config_table(&base_cfg);
        for (k, v) in &set {
            set_key(&mut base_table, k, v.clone());
        }
        let shorts = short_names(&varied_keys);
        let mut runs: Vec<RunPlan> = Vec::new();
        for seed in &seed_list {
            for combo in &combos {
                let mut t = base_table.clone();
                for (k, v) in combo {
                    set_key(&mut t, k, v.clone());
                }
                if let Some(s) = seed {
                    set_key(&mut t, "seed", Value::Integer(to_i64(*s).map_err(bad)?));
                }
                // The value of each varied key: as given, else the resolved one.
                let values: Vec<(String, Value)> = varied_keys
                    .iter()
                    .map(|k| {
                        let given = combo.iter().find(|(c, _)| c == k).map(|(_, v)| v.clone());
                        let v = given
                            .or_else(|| get_key(&t, k).cloned())
                            .unwrap_or(Value::String(String::new()));
                        (k.clone(), v)
                    })
                    .collect();
                let name = if values.is_empty() {
                    "base".to_string()
                } else {
                    values
                        .iter()
                        .zip(&shorts)
                        .map(|((_, v), s)| format!("{s}={}", name_value(v)))
                        .collect::<Vec<_>>()
                        .join("+")
                };
                let cfg: TrainConfig = Value::Table(t)
                    .try_into()
                    .map_err(|e: toml::de::Error| bad(format!("run {name}: {}", e.message())))?;
                cfg.validate()
                    .map_err(|e| bad(format!("run {name}: {e}")))?;
                if let Some(prev) = runs.iter().find(|r| r.name == name) {
                    return Err(bad(format!(
                        "two runs have the same name {name} (runs {} and {}): a point repeats a grid run or another point",
                        prev.index,
                        runs.len()
                    )));
                }
                runs.push(RunPlan {
                    index: runs.len(),
                    dir: out.join(&name),
                    name,
                    values,
                    config: cfg,
                });
            }
        }
        // Laydown files relative to the sweep file; every laydown must exist for its map.
        let mut eval = raw.eval;
        if eval.laydowns.is_empty() || eval.episodes == 0 || eval.envs == 0 {
            return Err(bad(
                "[eval] needs at least one laydown, episodes >= 1 and envs >= 1".into(),
            ));
        }
        for l in eval.laydowns.iter_mut() {
            if l.contains('/') || l.ends_with(".toml") {
                *l = normalize(&dir.join(&*l)).display().to_string();
            }
        }
        for r in &runs {
            if let Some(map) = firmware_sim::world::MapId::from_name(&r.config.map) {
                let train = std::iter::once(("laydown", &r.config.laydown));
                let tracked = r.config.schedule.track_laydowns.iter();
                for (what, l) in train.chain(tracked.map(|l| ("schedule.track_laydowns", l))) {
                    firmware_sim::laydown::Laydown::resolve(map, l).map_err(|e| {
                        bad(format!(
                            "run {}: {what} {l} (map {}): {e}",
                            r.name,
                            map.name()
                        ))
                    })?;
                }
                for l in &eval.laydowns {
                    firmware_sim::laydown::Laydown::resolve(map, l).map_err(|e| {
                        bad(format!("[eval] laydown {l} (map {}): {e}", map.name()))
                    })?;
                }
            } else if r.config.map != "toy" {
                return Err(bad(format!(
                    "run {}: unknown map '{}'",
                    r.name, r.config.map
                )));
            }
            if !crate::methods::METHODS.contains(&r.config.method.as_str()) {
                return Err(bad(format!(
                    "run {}: unknown method '{}' (known: {})",
                    r.name,
                    r.config.method,
                    crate::methods::METHODS.join(", ")
                )));
            }
        }
        let e = &raw.export;
        if e.int8 && (e.calib_episodes == 0 || e.parity_episodes == 0) {
            return Err(bad(
                "[export] needs calib_episodes >= 1 and parity_episodes >= 1".into(),
            ));
        }
        if let Some(x) = &raw.plot.x {
            if !varied_keys.iter().any(|k| k == x) || x == "seed" {
                return Err(bad(format!(
                    "[plot] x = {x:?} is not a varied key (varied: {})",
                    varied_keys
                        .iter()
                        .filter(|k| *k != "seed")
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", ")
                )));
            }
        }
        if raw.slurm.jobs == Some(0) || raw.slurm.cpus == Some(0) {
            return Err(bad("[slurm] jobs and cpus must be >= 1".into()));
        }
        Ok(Sweep {
            file: file.to_path_buf(),
            name,
            base,
            out,
            varied: varied_keys,
            runs,
            eval,
            export: raw.export,
            plot: raw.plot,
            slurm: raw.slurm,
        })
    }

    /// The keys of the runs' groups (the varied keys without `seed`).
    pub fn group_keys(&self) -> Vec<String> {
        self.varied
            .iter()
            .filter(|k| *k != "seed")
            .cloned()
            .collect()
    }

    /// A digest of the run names in order (FNV-1a, hex): a Slurm array task checks it so that a
    /// sweep file edited after submission cannot train the wrong run for an index.
    pub fn digest(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for r in &self.runs {
            for b in r.name.bytes().chain([b'\n']) {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        }
        format!("{h:016x}")
    }
}

/// The sweep file's own top-level keys.
const SWEEP_KEYS: &[&str] = &["name", "base", "out", "t_max", "seeds"];

fn name_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || "._+-".contains(c)
}

/// `p` without `.` and `..` components (lexically: `a/b/../c` is `a/c`).
pub fn normalize(p: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    out.push("..");
                }
            }
            other => out.push(other.as_os_str()),
        }
    }
    out
}

fn to_i64(v: u64) -> Result<i64, String> {
    i64::try_from(v).map_err(|_| format!("{v} is too large for TOML"))
}

/// The config as a TOML table (every key, the schema of the dotted keys).
pub fn config_table(cfg: &TrainConfig) -> Table {
    match Value::try_from(cfg).expect("a TrainConfig serialises") {
        Value::Table(t) => t,
        _ => unreachable!("a struct serialises to a table"),
    }
}

/// `a.b.c = v` of nested tables as dotted keys (TOML's `cop.message_bytes = 4` and
/// `"cop.message_bytes" = 4` and `[set.cop] message_bytes = 4` all give `cop.message_bytes`).
fn flatten(t: &Table) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    for (k, v) in t {
        match v {
            Value::Table(inner) if !inner.is_empty() => {
                for (k2, v2) in flatten(inner) {
                    out.push((format!("{k}.{k2}"), v2));
                }
            }
            _ => out.push((k.clone(), v.clone())),
        }
    }
    out
}

/// The value at a dotted key.
pub fn get_key<'a>(t: &'a Table, key: &str) -> Option<&'a Value> {
    let mut parts = key.split('.');
    let mut cur = t.get(parts.next()?)?;
    for p in parts {
        cur = cur.as_table()?.get(p)?;
    }
    Some(cur)
}

/// Sets a dotted key (its tables exist: [`check_key`] checked the key against the schema).
fn set_key(t: &mut Table, key: &str, v: Value) {
    let parts: Vec<&str> = key.split('.').collect();
    let mut cur = t;
    for p in &parts[..parts.len() - 1] {
        cur = cur
            .entry(p.to_string())
            .or_insert_with(|| Value::Table(Table::new()))
            .as_table_mut()
            .expect("a section of the schema");
    }
    cur.insert(parts[parts.len() - 1].to_string(), v);
}

/// Checks `key` names a config value and `v` has its type (an integer for a float key
/// becomes a float); returns the value to set.
fn check_key(schema: &Table, key: &str, v: Value, what: &str) -> Result<Value, String> {
    let parts: Vec<&str> = key.split('.').collect();
    let mut cur = schema;
    for (i, p) in parts.iter().enumerate() {
        let Some(x) = cur.get(*p) else {
            let prefix = parts[..i].join(".");
            let known: Vec<String> = cur
                .keys()
                .map(|k| {
                    if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    }
                })
                .collect();
            return Err(format!(
                "{what}: unknown config key `{key}` (known {}: {})",
                if prefix.is_empty() {
                    "top-level keys".to_string()
                } else {
                    format!("keys of [{prefix}]")
                },
                known.join(", ")
            ));
        };
        if i + 1 < parts.len() {
            match x.as_table() {
                Some(t) => cur = t,
                None => {
                    return Err(format!(
                        "{what}: unknown config key `{key}` (`{}` is a value, not a section)",
                        parts[..=i].join(".")
                    ))
                }
            }
        } else {
            return match (x, v) {
                (Value::Table(t), _) => Err(format!(
                    "{what}: `{key}` is a section, not a key (its keys: {})",
                    t.keys()
                        .map(|k| format!("{key}.{k}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )),
                (Value::Float(_), Value::Integer(n)) => Ok(Value::Float(n as f64)),
                (s, v) if s.same_type(&v) => Ok(v),
                (s, v) => Err(format!(
                    "{what}: `{key}` takes {}, not {} ({})",
                    type_name(s),
                    type_name(&v),
                    show_value(&v)
                )),
            };
        }
    }
    Err(format!("{what}: empty key"))
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a number",
        Value::Boolean(_) => "true or false",
        Value::Datetime(_) => "a date",
        Value::Array(_) => "a list",
        Value::Table(_) => "a table",
    }
}

/// A value as TOML writes it inline (strings quoted).
pub fn show_value(v: &Value) -> String {
    match v {
        Value::Float(f) => float_text(*f),
        Value::Array(a) => format!(
            "[{}]",
            a.iter().map(show_value).collect::<Vec<_>>().join(", ")
        ),
        other => other.to_string(),
    }
}

/// A value as a cell of a table (strings unquoted).
pub fn cell_value(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Array(a) => a.iter().map(cell_value).collect::<Vec<_>>().join("+"),
        other => show_value(other),
    }
}

/// The shortest text of a float; an f32 field's value (stored widened) as the f32 it is.
fn float_text(f: f64) -> String {
    let n = f as f32;
    if f64::from(n) == f && n.is_finite() {
        format!("{n}")
    } else {
        format!("{f}")
    }
}

/// A value in a run name: letters, digits and `.` `_` `-` only; a path becomes its file stem.
fn name_value(v: &Value) -> String {
    let s = match v {
        Value::String(s) if s.contains('/') || s.ends_with(".toml") => Path::new(s)
            .file_stem()
            .map(|x| x.to_string_lossy().into_owned())
            .unwrap_or_default(),
        Value::String(s) => s.clone(),
        other => cell_value(other),
    };
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The name part of each key: its last segment, or the whole key where two keys share it.
fn short_names(keys: &[String]) -> Vec<String> {
    let last = |k: &str| k.rsplit('.').next().unwrap_or(k).to_string();
    keys.iter()
        .map(|k| {
            let l = last(k);
            if keys.iter().filter(|o| last(o) == l).count() > 1 {
                k.clone()
            } else {
                l
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sweep of `body` over the toy game's qmix (the [set] goes last, so `body` may start
    /// with top-level keys).
    fn sweep(body: &str) -> Result<Sweep, SweepError> {
        raw(&format!("base = \"base.toml\"\n{body}\n{SET}"))
    }

    fn raw(text: &str) -> Result<Sweep, SweepError> {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("base.toml"), "n_envs = 2\n").unwrap();
        let f = dir.path().join("s.toml");
        let s = Sweep::from_str(text, &f, None);
        drop(dir);
        s
    }

    fn err(body: &str) -> String {
        match sweep(body) {
            Ok(_) => panic!("accepted:\n{body}"),
            Err(e) => e.to_string(),
        }
    }

    fn err_raw(text: &str) -> String {
        match raw(text) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => e.to_string(),
        }
    }

    const SET: &str = "[set]\nmap = \"toy\"\nmethod = \"qmix\"\n";

    #[test]
    fn grid_times_points_times_seeds_with_stable_names() {
        let s = sweep(
            "seeds = [1, 2]\n[grid]\n\"cop.message_bytes\" = [4, 8]\ncop.message_bits = [8]\n\
             [[points]]\n\"cop.message_bits\" = 4\n\"cop.message_bytes\" = 4\n",
        )
        .unwrap();
        assert_eq!(s.varied, ["cop.message_bits", "cop.message_bytes", "seed"]);
        let names: Vec<&str> = s.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "message_bits=8+message_bytes=4+seed=1",
                "message_bits=8+message_bytes=8+seed=1",
                "message_bits=4+message_bytes=4+seed=1",
                "message_bits=8+message_bytes=4+seed=2",
                "message_bits=8+message_bytes=8+seed=2",
                "message_bits=4+message_bytes=4+seed=2",
            ]
        );
        let r = &s.runs[2];
        assert_eq!(
            (r.config.cop.message_bits, r.config.cop.message_bytes),
            (4, 4)
        );
        assert_eq!(r.config.seed, 1);
        assert_eq!(r.config.n_envs, 2, "the base's value");
        assert_eq!(r.index, 2);
        assert_eq!(
            r.group(),
            vec![
                ("cop.message_bits".to_string(), Value::Integer(4)),
                ("cop.message_bytes".to_string(), Value::Integer(4))
            ]
        );
        // The same file expands the same way (names, order, digest).
        let again = sweep(
            "seeds = [1, 2]\n[grid]\ncop.message_bits = [8]\n\"cop.message_bytes\" = [4, 8]\n\
             [[points]]\n\"cop.message_bytes\" = 4\n\"cop.message_bits\" = 4\n",
        )
        .unwrap();
        assert_eq!(
            again.runs.iter().map(|r| &r.name).collect::<Vec<_>>(),
            s.runs.iter().map(|r| &r.name).collect::<Vec<_>>()
        );
        assert_eq!(again.digest(), s.digest());
    }

    #[test]
    fn a_point_takes_the_base_value_of_keys_it_does_not_set() {
        let s = sweep("[grid]\nlearner.lr = [0.001]\n[[points]]\nseed = 5\n").unwrap();
        let names: Vec<&str> = s.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["lr=0.001+seed=1", "lr=0.0005+seed=5"]);
    }

    #[test]
    fn floats_ints_strings_and_paths_make_clean_names() {
        let s = sweep(
            "[grid]\n\"world.sight\" = [5, 12.5]\nlaydown = [\"train\", \"dir/my laydown.toml\"]\n",
        )
        .unwrap();
        let names: Vec<&str> = s.runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "laydown=train+sight=5",
                "laydown=train+sight=12.5",
                "laydown=my_laydown+sight=5",
                "laydown=my_laydown+sight=12.5"
            ]
        );
        assert_eq!(s.runs[1].config.world.sight, 12.5);
        // Keys sharing a last segment keep their full names.
        let s = sweep("[grid]\nmixer.embed = [8]\nqmix_att.embed = [16]\n").unwrap();
        assert_eq!(s.runs[0].name, "mixer.embed=8+qmix_att.embed=16");
        // Nothing varied: one run.
        let s = sweep("").unwrap();
        assert_eq!(s.runs.len(), 1);
        assert_eq!(s.runs[0].name, "base");
    }

    #[test]
    fn bad_keys_values_and_files_are_clear_errors() {
        let e = err("[grid]\n\"cop.mesage_bytes\" = [4]\n");
        assert!(e.contains("unknown config key `cop.mesage_bytes`"), "{e}");
        assert!(e.contains("cop.message_bytes"), "lists the known keys: {e}");
        let e = err("[grid]\nsede = [1]\n");
        assert!(e.contains("unknown config key `sede`"), "{e}");
        let e = err("[grid]\nlearner = [1]\n");
        assert!(e.contains("`learner` is a section, not a key"), "{e}");
        let e = err("[grid]\n\"cop.message_bytes\" = [\"four\"]\n");
        assert!(
            e.contains("`cop.message_bytes` takes an integer, not a string"),
            "{e}"
        );
        let e = err("[grid]\n\"cop.message_bytes\" = 4\n");
        assert!(e.contains("takes a list of values"), "{e}");
        let e = err("[grid]\n\"cop.message_bytes\" = []\n");
        assert!(
            e.contains("[grid] cop.message_bytes = []: no values"),
            "{e}"
        );
        let e = err("[grid]\n\"cop.message_bytes\" = [4, 64]\n");
        assert!(
            e.contains("run message_bytes=64: invalid config: cop.message_bytes must be in 1..=32"),
            "{e}"
        );
        let e = err("[grid]\n\"learner.backend\" = [\"fusd\"]\n");
        assert!(e.contains("run backend=fusd") && e.contains("fusd"), "{e}");
        let e = err("[grid]\n\"cop.message_bytes\" = [4]\n[[points]]\n\"cop.message_bytes\" = 4\n");
        assert!(
            e.contains("two runs have the same name message_bytes=4"),
            "{e}"
        );
        let e = err_raw("[set]\nmap = \"toy\"\n");
        assert!(e.contains("no `base`"), "{e}");
        let e = err_raw("base = \"missing.toml\"\n");
        assert!(e.contains("base ") && e.contains("missing.toml"), "{e}");
        let e = err_raw(&format!("base = \"base.toml\"\n{SET}seeds = [1]\n"));
        assert!(e.contains("`seeds` is a key of the sweep file"), "{e}");
        let e = err("budget = 5\n");
        assert!(e.contains("unknown field `budget`"), "{e}");
        let e = err("t_max = \"lots\"\n");
        assert!(e.contains("t_max"), "{e}");
        let e = err("seeds = [1]\n[grid]\nseed = [1, 2]\n");
        assert!(
            e.contains("seed is given in `seeds` and as a config key"),
            "{e}"
        );
        let e = err("seeds = []\n");
        assert!(e.contains("no seeds"), "{e}");
        let e = err("[grid]\nmethod = [\"cop\"]\n");
        assert!(e.contains("method is both fixed"), "{e}");
        let e = err("[grid]\nseed = [1]\n[plot]\nx = \"n_envs\"\n");
        assert!(
            e.contains("[plot] x = \"n_envs\" is not a varied key"),
            "{e}"
        );
        let e = err("[[points]]\n");
        assert!(e.contains("[[points]] #1 is empty"), "{e}");
        let e = err("[eval]\nepisodes = 0\n");
        assert!(e.contains("episodes >= 1"), "{e}");
    }

    #[test]
    fn world_laydowns_are_checked_before_anything_runs() {
        let e = err_raw(
            "base = \"base.toml\"\n[set]\nmap = \"1o_10b_vs_1r\"\nmethod = \"qmix\"\n[eval]\nlaydowns = [\"train\", \"tset1\"]\n",
        );
        assert!(e.contains("[eval] laydown tset1"), "{e}");
    }

    /// A base config in another directory names its training and tracked laydown files
    /// relative to itself; the runs get them as absolute paths, and a training laydown that
    /// does not exist is an error before anything runs.
    #[test]
    fn base_laydown_files_are_relative_to_the_base_file() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("configs");
        std::fs::create_dir_all(sub.join("lay")).unwrap();
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let spread = root.join("firmware_sim/laydowns/1o_10b_vs_1r/train_spread.toml");
        std::fs::copy(&spread, sub.join("lay/spread.toml")).unwrap();
        std::fs::write(
            sub.join("base.toml"),
            "laydown = \"lay/spread.toml\"\n[schedule]\ntrack_laydowns = [\"test3\", \"lay/spread.toml\"]\n",
        )
        .unwrap();
        let text =
            "base = \"configs/base.toml\"\n[set]\nmap = \"1o_10b_vs_1r\"\nmethod = \"qmix\"\n";
        let s = Sweep::from_str(text, &dir.path().join("s.toml"), None).unwrap();
        let want = normalize(&sub.join("lay/spread.toml"))
            .display()
            .to_string();
        let cfg = &s.runs[0].config;
        assert_eq!(cfg.laydown, want);
        assert_eq!(cfg.schedule.track_laydowns, vec!["test3".to_string(), want]);
        std::fs::write(sub.join("base.toml"), "laydown = \"lay/nowhere.toml\"\n").unwrap();
        let e = Sweep::from_str(text, &dir.path().join("s.toml"), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("laydown") && e.contains("nowhere.toml"), "{e}");
    }
}
