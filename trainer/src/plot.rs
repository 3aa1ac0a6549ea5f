//! Training-curve PNGs, drawn with `firmware_sim::plot` (the workspace's one plotting path:
//! a hand rasterizer and a built-in bitmap font, so labels are always drawn and no font file
//! or plotting crate is needed).

use firmware_sim::plot::{Band, Chart, Series, PALETTE};
use firmware_sim::render::Rgb;
use std::path::Path;

/// Errors of plotting.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The metrics file could not be read or parsed.
    #[error("metrics: {0}")]
    Metrics(String),
    /// Drawing failed.
    #[error("drawing: {0}")]
    Draw(String),
}

/// Reads `metrics.csv` columns `x` and `ys`.
fn read_columns(path: &Path, x: &str, ys: &[&str]) -> Result<(Vec<f64>, Vec<Vec<f64>>), PlotError> {
    let text = std::fs::read_to_string(path).map_err(|e| PlotError::Metrics(e.to_string()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| PlotError::Metrics("empty".into()))?
        .split(',')
        .collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .ok_or_else(|| PlotError::Metrics(format!("no column {n}")))
    };
    let xi = col(x)?;
    let yi: Vec<usize> = ys.iter().map(|y| col(y)).collect::<Result<_, _>>()?;
    let (mut xs, mut yv) = (Vec::new(), vec![Vec::new(); ys.len()]);
    for line in lines.filter(|l| !l.is_empty()) {
        let f: Vec<f64> = line
            .split(',')
            .map(|s| s.parse().unwrap_or(f64::NAN))
            .collect();
        xs.push(f[xi]);
        for (k, &i) in yi.iter().enumerate() {
            yv[k].push(f[i]);
        }
    }
    Ok((xs, yv))
}

/// The tracked laydowns' greedy win rates from a run's `track.csv` (`crate::train::TRACK_FILE`):
/// per laydown, in order of first appearance, its `(t_env, win_rate)` points. Empty where the
/// file is absent; malformed rows are skipped.
fn read_tracked(path: &Path) -> Vec<(String, Vec<(f64, f64)>)> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let mut out: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (Some(t), Some(name), Some(w)) = (f.first(), f.get(1), f.get(3)) else {
            continue;
        };
        let (Ok(t), Ok(w)) = (t.parse::<f64>(), w.parse::<f64>()) else {
            continue;
        };
        match out.iter_mut().find(|(n, _)| n == name) {
            Some((_, pts)) => pts.push((t, w)),
            None => out.push((name.to_string(), vec![(t, w)])),
        }
    }
    out
}

/// Writes `chart` to `png`.
fn write(chart: &Chart, png: &Path) -> Result<(), PlotError> {
    chart
        .draw()
        .write_png(png)
        .map_err(|e| PlotError::Draw(e.to_string()))
}

/// Width and height of [`training_curve`]'s PNG.
const TRAINING_CURVE_SIZE: (u32, u32) = (800, 500);

/// Width and height of [`compare_curves`]' PNG.
const COMPARE_CURVES_SIZE: (u32, u32) = (900, 540);

/// Draws test and train win rate against env steps from `metrics` into `png`, with the greedy
/// win rate of every laydown tracked in the `track.csv` next to `metrics`, if there is one.
pub fn training_curve(metrics: &Path, png: &Path) -> Result<(), PlotError> {
    let (xs, ys) = read_columns(metrics, "t_env", &["test_win_rate", "train_win_rate"])?;
    let tracked = read_tracked(&metrics.with_file_name(crate::train::TRACK_FILE));
    let mut chart = Chart::new("win rate vs env steps", "env steps", "win rate");
    (chart.width, chart.height) = TRAINING_CURVE_SIZE;
    (chart.x_min, chart.y_min, chart.y_max) = (Some(0.0), Some(0.0), Some(1.0));
    const TEST: Rgb = [31, 119, 180];
    const TRAIN: Rgb = [214, 39, 40];
    for (k, (label, color)) in [("test (greedy)", TEST), ("train (epsilon-greedy)", TRAIN)]
        .into_iter()
        .enumerate()
    {
        chart.series.push(Series {
            label: label.into(),
            color,
            points: xs.iter().copied().zip(ys[k].iter().copied()).collect(),
        });
    }
    // The tracked laydowns in the palette's other colors (not test's blue or train's red).
    let others = &PALETTE[2..];
    for (k, (name, points)) in tracked.into_iter().enumerate() {
        chart.series.push(Series {
            label: format!("{name} (greedy)"),
            color: others[k % others.len()],
            points,
        });
    }
    write(&chart, png)
}

/// One curve of [`compare_curves`]: a label and the `metrics.csv` files of its seeds.
#[derive(Clone, Debug)]
pub struct CurveGroup {
    /// Legend label (e.g. the method name).
    pub label: String,
    /// One `metrics.csv` per training seed.
    pub metrics: Vec<std::path::PathBuf>,
}

/// Mean over seeds of `column` at the env-step marks all seeds of a group share, with the
/// min and max over seeds: `(t_env, mean, min, max)` rows.
pub fn group_mean(
    group: &CurveGroup,
    column: &str,
) -> Result<Vec<(f64, f64, f64, f64)>, PlotError> {
    let mut per_seed = Vec::new();
    for m in &group.metrics {
        let (xs, ys) = read_columns(m, "t_env", &[column])?;
        // Test rows land on multiples of the test interval (to within one batch of steps):
        // key them by the rounded step count in thousands.
        let rows: std::collections::BTreeMap<i64, f64> = xs
            .iter()
            .zip(&ys[0])
            .filter(|(_, y)| y.is_finite())
            .map(|(&x, &y)| (((x / 10_000.0).round() * 10.0) as i64, y))
            .collect();
        per_seed.push(rows);
    }
    let Some(first) = per_seed.first() else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for (&k, _) in first.iter() {
        let vals: Vec<f64> = per_seed.iter().filter_map(|r| r.get(&k).copied()).collect();
        if vals.len() != per_seed.len() {
            continue;
        }
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        out.push((k as f64 * 1000.0, mean, lo, hi));
    }
    Ok(out)
}

/// Draws `column` (e.g. `test_win_rate` or `test_return`) against env steps for several
/// groups of runs: the mean over each group's seeds as a line, the min..max band shaded.
pub fn compare_curves(
    groups: &[CurveGroup],
    column: &str,
    x_max: Option<f64>,
    png: &Path,
) -> Result<(), PlotError> {
    let curves: Vec<Vec<(f64, f64, f64, f64)>> = groups
        .iter()
        .map(|g| group_mean(g, column))
        .collect::<Result<_, _>>()?;
    let data_x = curves.iter().flatten().map(|r| r.0).fold(1.0, f64::max);
    let x_max = x_max.unwrap_or(data_x);
    let mut chart = Chart::new(
        &format!("{column} vs env steps (mean over seeds, band: min..max)"),
        "env steps",
        column,
    );
    (chart.width, chart.height) = COMPARE_CURVES_SIZE;
    (chart.x_min, chart.x_max, chart.y_min) = (Some(0.0), Some(x_max), Some(0.0));
    let y_max = curves.iter().flatten().map(|r| r.3).fold(0.0, f64::max);
    chart.y_max = Some(if column.contains("win") || column.contains("rate") {
        1.0
    } else {
        (y_max * 1.1).max(1e-6)
    });
    for (k, (g, rows)) in groups.iter().zip(&curves).enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let rows: Vec<_> = rows.iter().filter(|r| r.0 <= x_max).collect();
        chart.bands.push(Band::new(
            color,
            rows.iter().map(|r| (r.0, r.2, r.3)).collect(),
        ));
        chart.series.push(Series {
            label: format!("{} ({} seeds)", g.label, g.metrics.len()),
            color,
            points: rows.iter().map(|r| (r.0, r.1)).collect(),
        });
    }
    write(&chart, png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn group_mean_averages_shared_marks_only() {
        let dir = std::env::temp_dir().join(format!("cop-plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = dir.join("a.csv");
        let b = dir.join("b.csv");
        std::fs::write(&a, "t_env,test_return\n0,1\n10040,3\n20000,5\n").unwrap();
        std::fs::write(&b, "t_env,test_return\n0,3\n9990,5\n").unwrap();
        let g = CurveGroup {
            label: "m".into(),
            metrics: vec![a, b],
        };
        let rows = group_mean(&g, "test_return").unwrap();
        assert_eq!(rows, vec![(0.0, 2.0, 1.0, 3.0), (10_000.0, 4.0, 3.0, 5.0)]);
        let png = dir.join("c.png");
        compare_curves(&[g], "test_return", None, &png).unwrap();
        assert_eq!(png_size(&png), COMPARE_CURVES_SIZE);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Width and height from a PNG's signature and IHDR chunk.
    fn png_size(png: &Path) -> (u32, u32) {
        let b = std::fs::read(png).unwrap();
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        assert_eq!(&b[12..16], b"IHDR");
        let be = |i: usize| u32::from_be_bytes(b[i..i + 4].try_into().unwrap());
        (be(16), be(20))
    }

    #[test]
    fn training_curve_draws_metrics_and_tracked_laydowns() {
        let dir = tempfile::tempdir().unwrap();
        let metrics = dir.path().join("metrics.csv");
        let mut csv = String::from("t_env,episodes,test_win_rate,train_win_rate\n");
        for k in 0..=20u32 {
            let t = k * 10_000;
            let test = if k % 2 == 0 {
                format!("{}", f64::from(k) / 25.0)
            } else {
                "nan".into()
            };
            let train = f64::from(k) / 30.0 + 0.05 * f64::from(k % 3);
            csv += &format!("{t},{},{test},{train}\n", k * 7);
        }
        std::fs::write(&metrics, csv).unwrap();
        let mut track = crate::train::TRACK_COLUMNS.join(",") + "\n";
        for k in 0..=10u32 {
            for (name, w) in [("spread", 0.5), ("edge_left", 0.2)] {
                let r = w * f64::from(k) / 10.0;
                track += &format!("{},{name},32,{r},0,1,0.5,0\n", k * 20_000);
            }
        }
        track += "garbage row\n";
        std::fs::write(dir.path().join(crate::train::TRACK_FILE), track).unwrap();
        let tracked = read_tracked(&dir.path().join(crate::train::TRACK_FILE));
        assert_eq!(tracked.len(), 2);
        assert_eq!(tracked[1].0, "edge_left");
        assert_eq!(tracked[1].1.len(), 11);
        let png = dir.path().join("train_curve.png");
        training_curve(&metrics, &png).unwrap();
        assert_eq!(png_size(&png), TRAINING_CURVE_SIZE);
        // Without a track.csv the curve is still drawn.
        std::fs::remove_file(dir.path().join(crate::train::TRACK_FILE)).unwrap();
        training_curve(&metrics, &png).unwrap();
        assert_eq!(png_size(&png), TRAINING_CURVE_SIZE);
        // A missing column is an error, not a picture.
        std::fs::write(&metrics, "t_env,test_win_rate\n0,0\n").unwrap();
        assert!(matches!(
            training_curve(&metrics, &png),
            Err(PlotError::Metrics(_))
        ));
    }
}
