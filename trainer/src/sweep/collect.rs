//! The sweep's table: per run group (the varied keys other than `seed`) and laydown, the
//! greedy win rate's mean and standard deviation over seeds, the per-seed values and the pooled
//! 95% Wilson interval (all episodes of the group's seeds together,
//! [`firmware_sim::outcome::wilson`]); as markdown, CSV and JSON, and win-rate plots with the
//! pooled interval as a band ([`firmware_sim::plot`]).
//!
//! Only evaluations made with the sweep's `[eval]` settings of a checkpoint at the run's budget
//! count; the other runs are listed as missing.

use super::run::{read_eval, EvalFile};
use super::spec::{cell_value, RunPlan, Sweep};
use super::{io_err, SweepError};
use firmware_sim::outcome::wilson;
use firmware_sim::plot::{Band, Chart, Series, PALETTE};
use serde::Serialize;
use std::path::{Path, PathBuf};
use toml::Value;

/// One seed's value in a [`Cell`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedValue {
    /// The run's seed.
    pub seed: u64,
    /// The run's name.
    pub run: String,
    /// Episodes.
    pub episodes: usize,
    /// Wins.
    pub wins: usize,
    /// Greedy win rate.
    pub win_rate: f64,
}

/// One group on one laydown.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Cell {
    /// The group: the varied keys other than `seed` and their values.
    #[serde(serialize_with = "group_json")]
    pub group: Vec<(String, Value)>,
    /// Laydown name or file.
    pub laydown: String,
    /// Messages delivered (false: the `no_messages` evaluation).
    pub messages: bool,
    /// The seeds' values, in run order.
    pub seeds: Vec<SeedValue>,
    /// Mean of the seeds' win rates.
    pub mean: f64,
    /// Their sample standard deviation (`n - 1`); `None` for one seed.
    pub std: Option<f64>,
    /// Episodes of all seeds.
    pub pooled_episodes: usize,
    /// Wins of all seeds.
    pub pooled_wins: usize,
    /// `pooled_wins / pooled_episodes`.
    pub pooled_win_rate: f64,
    /// 95% Wilson interval of the pooled win rate, lower end.
    pub ci_lo: f64,
    /// Upper end.
    pub ci_hi: f64,
}

fn group_json<S: serde::Serializer>(g: &[(String, Value)], s: S) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut m = s.serialize_map(Some(g.len()))?;
    for (k, v) in g {
        m.serialize_entry(k, v)?;
    }
    m.end()
}

/// The collected table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Table {
    /// The sweep's name.
    pub sweep: String,
    /// The group keys (varied keys without `seed`).
    pub group_keys: Vec<String>,
    /// The evaluation's laydowns with their message setting, in column order.
    pub laydowns: Vec<(String, bool)>,
    /// Greedy episodes per run and laydown.
    pub episodes: usize,
    /// The evaluation seed.
    pub eval_seed: u64,
    /// Runs in the sweep.
    pub runs_total: usize,
    /// Runs with a current evaluation.
    pub runs_evaluated: usize,
    /// Runs without one (names).
    pub missing: Vec<String>,
    /// The evaluated runs in run order: name and seed.
    pub runs: Vec<(String, u64)>,
    /// One cell per group and laydown, groups in run order.
    pub cells: Vec<Cell>,
}

/// The run's evaluation if it was made with the sweep's settings at the run's budget.
pub fn current_eval(sweep: &Sweep, run: &RunPlan) -> Option<EvalFile> {
    let e = read_eval(&run.dir)?;
    let s = &e.settings;
    let ok = s.laydowns == sweep.eval.laydowns
        && s.episodes == sweep.eval.episodes
        && s.seed == sweep.eval.seed
        && s.no_messages == sweep.eval.no_messages
        && s.t_env >= run.config.t_max;
    ok.then_some(e)
}

/// Sample standard deviation (`n - 1`), `None` below two values.
fn sample_std(xs: &[f64]) -> Option<f64> {
    if xs.len() < 2 {
        return None;
    }
    let n = xs.len() as f64;
    let m = xs.iter().sum::<f64>() / n;
    Some((xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

/// Builds the table from the runs' evaluation files.
pub fn build(sweep: &Sweep) -> Table {
    let evals: Vec<(&RunPlan, Option<EvalFile>)> = sweep
        .runs
        .iter()
        .map(|r| (r, current_eval(sweep, r)))
        .collect();
    let mut laydowns: Vec<(String, bool)> = Vec::new();
    for messages in [true, false] {
        for l in &sweep.eval.laydowns {
            let any = evals.iter().any(|(_, e)| {
                e.as_ref().is_some_and(|e| {
                    e.rows
                        .iter()
                        .any(|r| &r.laydown == l && r.messages == messages)
                })
            });
            if messages || any {
                laydowns.push((l.clone(), messages));
            }
        }
    }
    let mut groups: Vec<Vec<(String, Value)>> = Vec::new();
    for r in &sweep.runs {
        let g = r.group();
        if !groups.contains(&g) {
            groups.push(g);
        }
    }
    let mut cells = Vec::new();
    for g in &groups {
        for (l, messages) in &laydowns {
            let seeds: Vec<SeedValue> = evals
                .iter()
                .filter(|(r, _)| &r.group() == g)
                .filter_map(|(r, e)| {
                    let row = e
                        .as_ref()?
                        .rows
                        .iter()
                        .find(|x| &x.laydown == l && x.messages == *messages)?;
                    Some(SeedValue {
                        seed: r.config.seed,
                        run: r.name.clone(),
                        episodes: row.outcome.episodes,
                        wins: row.outcome.wins,
                        win_rate: row.outcome.win_rate,
                    })
                })
                .collect();
            if seeds.is_empty() {
                continue;
            }
            let rates: Vec<f64> = seeds.iter().map(|s| s.win_rate).collect();
            let pe: usize = seeds.iter().map(|s| s.episodes).sum();
            let pw: usize = seeds.iter().map(|s| s.wins).sum();
            let (lo, hi) = wilson(pw, pe);
            cells.push(Cell {
                group: g.clone(),
                laydown: l.clone(),
                messages: *messages,
                mean: rates.iter().sum::<f64>() / rates.len() as f64,
                std: sample_std(&rates),
                seeds,
                pooled_episodes: pe,
                pooled_wins: pw,
                pooled_win_rate: if pe == 0 { 0.0 } else { pw as f64 / pe as f64 },
                ci_lo: lo,
                ci_hi: hi,
            });
        }
    }
    let missing: Vec<String> = evals
        .iter()
        .filter(|(_, e)| e.is_none())
        .map(|(r, _)| r.name.clone())
        .collect();
    Table {
        sweep: sweep.name.clone(),
        group_keys: sweep.group_keys(),
        laydowns,
        episodes: sweep.eval.episodes,
        eval_seed: sweep.eval.seed,
        runs_total: sweep.runs.len(),
        runs_evaluated: sweep.runs.len() - missing.len(),
        missing,
        runs: evals
            .iter()
            .filter(|(_, e)| e.is_some())
            .map(|(r, _)| (r.name.clone(), r.config.seed))
            .collect(),
        cells,
    }
}

/// A laydown column's title (`train`, `train (no messages)`; a file as its stem).
pub fn laydown_title(l: &str, messages: bool) -> String {
    let name = if l.contains('/') || l.ends_with(".toml") {
        Path::new(l)
            .file_stem()
            .map_or(l.to_string(), |s| s.to_string_lossy().into_owned())
    } else {
        l.to_string()
    };
    if messages {
        name
    } else {
        format!("{name} (no messages)")
    }
}

fn pct(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

impl Table {
    fn groups(&self) -> Vec<&Vec<(String, Value)>> {
        let mut g: Vec<&Vec<(String, Value)>> = Vec::new();
        for c in &self.cells {
            if !g.contains(&&c.group) {
                g.push(&c.group);
            }
        }
        g
    }

    fn cell(&self, g: &[(String, Value)], l: &str, messages: bool) -> Option<&Cell> {
        self.cells
            .iter()
            .find(|c| c.group == g && c.laydown == l && c.messages == messages)
    }

    /// The markdown table: one row per group, one column per laydown with `mean ± std
    /// [pooled 95% CI]` in percent; then one row per evaluated run.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "## Sweep {}: greedy win rate (%), mean ± std over seeds [pooled 95% Wilson CI]\n\n\
             {} of {} runs evaluated; {} greedy episodes per run and laydown, eval seed {}.\n\n",
            self.sweep, self.runs_evaluated, self.runs_total, self.episodes, self.eval_seed
        );
        let short: Vec<String> = self
            .group_keys
            .iter()
            .map(|k| k.rsplit('.').next().unwrap_or(k).to_string())
            .collect();
        let mut head = String::from("|");
        let mut rule = String::from("|");
        for k in &short {
            head += &format!(" {k} |");
            rule += "---|";
        }
        head += " seeds |";
        rule += "---:|";
        for (l, m) in &self.laydowns {
            head += &format!(" {} |", laydown_title(l, *m));
            rule += "---|";
        }
        s += &format!("{head}\n{rule}\n");
        for g in self.groups() {
            let mut row = String::from("|");
            for (_, v) in g.iter() {
                row += &format!(" {} |", cell_value(v));
            }
            let n = self
                .laydowns
                .iter()
                .filter_map(|(l, m)| self.cell(g, l, *m))
                .map(|c| c.seeds.len())
                .max()
                .unwrap_or(0);
            row += &format!(" {n} |");
            for (l, m) in &self.laydowns {
                row += &match self.cell(g, l, *m) {
                    Some(c) => match c.std {
                        Some(sd) => format!(
                            " {} ± {} [{}, {}] |",
                            pct(c.mean),
                            pct(sd),
                            pct(c.ci_lo),
                            pct(c.ci_hi)
                        ),
                        None => format!(" {} [{}, {}] |", pct(c.mean), pct(c.ci_lo), pct(c.ci_hi)),
                    },
                    None => " - |".into(),
                };
            }
            s += &format!("{row}\n");
        }
        // Per run.
        s += "\n### Per run (win rate %)\n\n| run | seed |";
        let mut rule = String::from("|---|---:|");
        for (l, m) in &self.laydowns {
            s += &format!(" {} |", laydown_title(l, *m));
            rule += "---:|";
        }
        s += &format!("\n{rule}\n");
        for (run, seed) in &self.runs {
            s += &format!("| {run} | {seed} |");
            for (l, m) in &self.laydowns {
                let v = self
                    .cells
                    .iter()
                    .filter(|c| &c.laydown == l && c.messages == *m)
                    .flat_map(|c| c.seeds.iter())
                    .find(|v| &v.run == run);
                s += &match v {
                    Some(v) => format!(" {} |", pct(v.win_rate)),
                    None => " - |".into(),
                };
            }
            s.push('\n');
        }
        if !self.missing.is_empty() {
            s += &format!(
                "\nNot evaluated yet ({} of {}): {}\n",
                self.missing.len(),
                self.runs_total,
                self.missing.join(", ")
            );
        }
        s
    }

    /// The CSV: one row per group and laydown, win rates as fractions in [0, 1]; `per_seed` is
    /// `seed:win_rate` pairs joined by `;`.
    pub fn csv(&self) -> String {
        let mut s = String::new();
        let mut head: Vec<String> = self.group_keys.clone();
        head.extend(
            [
                "laydown",
                "messages",
                "n_seeds",
                "mean",
                "std",
                "pooled_episodes",
                "pooled_wins",
                "pooled_win_rate",
                "ci_lo",
                "ci_hi",
                "per_seed",
            ]
            .map(String::from),
        );
        s += &head
            .iter()
            .map(|h| csv_field(h))
            .collect::<Vec<_>>()
            .join(",");
        s.push('\n');
        for c in &self.cells {
            let mut f: Vec<String> = c.group.iter().map(|(_, v)| cell_value(v)).collect();
            f.push(c.laydown.clone());
            f.push(c.messages.to_string());
            f.push(c.seeds.len().to_string());
            f.push(c.mean.to_string());
            f.push(c.std.map_or(String::new(), |x| x.to_string()));
            f.push(c.pooled_episodes.to_string());
            f.push(c.pooled_wins.to_string());
            f.push(c.pooled_win_rate.to_string());
            f.push(c.ci_lo.to_string());
            f.push(c.ci_hi.to_string());
            f.push(
                c.seeds
                    .iter()
                    .map(|v| format!("{}:{}", v.seed, v.win_rate))
                    .collect::<Vec<_>>()
                    .join(";"),
            );
            s += &f.iter().map(|x| csv_field(x)).collect::<Vec<_>>().join(",");
            s.push('\n');
        }
        s
    }
}

/// A CSV field, quoted where it holds a comma, a quote or a line break.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn as_number(v: &Value) -> Option<f64> {
    match v {
        Value::Integer(i) => Some(*i as f64),
        Value::Float(f) => Some(*f),
        _ => None,
    }
}

/// The plot's x key: `[plot] x`, else the first group key whose values are all numbers.
pub fn x_key(sweep: &Sweep) -> Option<String> {
    if let Some(x) = &sweep.plot.x {
        return Some(x.clone());
    }
    sweep.group_keys().into_iter().find(|k| {
        sweep.runs.iter().all(|r| {
            r.values
                .iter()
                .find(|(rk, _)| rk == k)
                .is_some_and(|(_, v)| as_number(v).is_some())
        })
    })
}

/// A file-name-safe form of a laydown title.
fn file_part(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect::<String>()
        .trim_matches('_')
        .to_string()
}

/// Win rate against the x key, one PNG per laydown (each other-key combination a series with
/// its pooled 95% CI as a band; no-message rows as their own series), plus `win_rate.png` with
/// every laydown when nothing else varies. Returns the files written (none without a numeric
/// x key).
pub fn plots(sweep: &Sweep, table: &Table, dir: &Path) -> Result<Vec<PathBuf>, SweepError> {
    let Some(x) = x_key(sweep) else {
        return Ok(Vec::new());
    };
    let short = |k: &str| k.rsplit('.').next().unwrap_or(k).to_string();
    let log2 = sweep.plot.log2_x;
    let xv = |c: &Cell| -> Option<f64> {
        let v = as_number(&c.group.iter().find(|(k, _)| *k == x)?.1)?;
        Some(if log2 { v.log2() } else { v })
    };
    // Series key: the group without the x key.
    let rest = |c: &Cell| -> Vec<(String, Value)> {
        c.group.iter().filter(|(k, _)| *k != x).cloned().collect()
    };
    let label_of = |r: &[(String, Value)]| -> String {
        r.iter()
            .map(|(k, v)| format!("{}={}", short(k), cell_value(v)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut combos: Vec<Vec<(String, Value)>> = Vec::new();
    for c in &table.cells {
        let r = rest(c);
        if !combos.contains(&r) {
            combos.push(r);
        }
    }
    let x_label = if log2 {
        format!("log2 {}", short(&x))
    } else {
        short(&x)
    };
    let series_of = |cells: Vec<&Cell>, label: String, color| -> (Series, Band) {
        let mut pts: Vec<(f64, &Cell)> = cells
            .into_iter()
            .filter_map(|c| Some((xv(c)?, c)))
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        (
            Series {
                label,
                color,
                points: pts.iter().map(|(x, c)| (*x, c.mean)).collect(),
            },
            Band::new(
                color,
                pts.iter().map(|(x, c)| (*x, c.ci_lo, c.ci_hi)).collect(),
            ),
        )
    };
    let new_chart = |title: String| {
        let mut ch = Chart::new(&title, &x_label, "greedy win rate");
        (ch.width, ch.height) = (720, 480);
        (ch.y_min, ch.y_max) = (Some(0.0), Some(1.0));
        ch.markers = true;
        ch
    };
    let mut files = Vec::new();
    let mut titles: Vec<String> = Vec::new();
    let mut distinct = |t: String| {
        let mut name = file_part(&t);
        while titles.contains(&name) {
            name.push('_');
        }
        titles.push(name.clone());
        name
    };
    let mut laydowns: Vec<&String> = Vec::new();
    for (l, _) in &table.laydowns {
        if !laydowns.contains(&l) {
            laydowns.push(l);
        }
    }
    for l in laydowns {
        let title = laydown_title(l, true);
        let mut ch = new_chart(format!(
            "{}: win rate vs {} ({title})",
            sweep.name,
            short(&x)
        ));
        let mut k = 0;
        for combo in &combos {
            for messages in [true, false] {
                let cells: Vec<&Cell> = table
                    .cells
                    .iter()
                    .filter(|c| &c.laydown == l && c.messages == messages && &rest(c) == combo)
                    .collect();
                if cells.is_empty() {
                    continue;
                }
                let mut label = label_of(combo);
                if !messages {
                    label = if label.is_empty() {
                        "no messages".into()
                    } else {
                        format!("{label} (no messages)")
                    };
                } else if label.is_empty() {
                    label = title.clone();
                }
                let (s, b) = series_of(cells, label, PALETTE[k % PALETTE.len()]);
                ch.series.push(s);
                ch.bands.push(b);
                k += 1;
            }
        }
        let p = dir.join(format!("win_rate_{}.png", distinct(title)));
        ch.draw()
            .write_png(&p)
            .map_err(|e| SweepError::Plot(e.to_string()))?;
        files.push(p);
    }
    if combos.len() == 1 && table.laydowns.len() > 1 {
        let mut ch = new_chart(format!("{}: win rate vs {}", sweep.name, short(&x)));
        for (k, (l, m)) in table.laydowns.iter().enumerate() {
            let cells: Vec<&Cell> = table
                .cells
                .iter()
                .filter(|c| &c.laydown == l && c.messages == *m)
                .collect();
            let (s, b) = series_of(cells, laydown_title(l, *m), PALETTE[k % PALETTE.len()]);
            ch.series.push(s);
            ch.bands.push(b);
        }
        let p = dir.join("win_rate.png");
        ch.draw()
            .write_png(&p)
            .map_err(|e| SweepError::Plot(e.to_string()))?;
        files.push(p);
    }
    Ok(files)
}

/// What [`collect`] wrote.
#[derive(Clone, Debug)]
pub struct Collected {
    /// The table.
    pub table: Table,
    /// The directory of the files.
    pub dir: PathBuf,
    /// The files written (table.md, table.csv, table.json, PNGs).
    pub files: Vec<PathBuf>,
}

/// The directory [`collect`] writes into: `OUT/results`.
pub fn results_dir(sweep: &Sweep) -> PathBuf {
    sweep.out.join("results")
}

/// Builds the table and writes `table.md`, `table.csv`, `table.json` and the plots into
/// [`results_dir`] (each file atomically).
pub fn collect(sweep: &Sweep) -> Result<Collected, SweepError> {
    let table = build(sweep);
    let dir = results_dir(sweep);
    std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
    let mut files = Vec::new();
    let json = serde_json::to_string_pretty(&table).expect("the table serialises");
    for (name, text) in [
        ("table.md", table.markdown()),
        ("table.csv", table.csv()),
        ("table.json", json),
    ] {
        let p = dir.join(name);
        runtime::host::write_atomic(&p, text.as_bytes()).map_err(io_err(&p))?;
        files.push(p);
    }
    files.extend(plots(sweep, &table, &dir)?);
    Ok(Collected { table, dir, files })
}
