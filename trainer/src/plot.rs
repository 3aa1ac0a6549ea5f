//! Training-curve PNGs (plotters, bitmap backend). Text needs a TrueType font: the first of
//! `COP_FONT` and a few common system paths (DejaVu Sans, Liberation Sans) that exists is used;
//! without one the curve is drawn without labels.

use plotters::prelude::*;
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

const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
];

/// Registers a font with plotters once; true if text can be drawn.
fn font_ready() -> bool {
    static READY: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *READY.get_or_init(|| {
        let env = std::env::var("COP_FONT").ok();
        let candidates = env
            .iter()
            .map(String::as_str)
            .chain(FONT_PATHS.iter().copied());
        for p in candidates {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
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

/// A named line: label, colour, points.
type Curve = (String, RGBColor, Vec<(f64, f64)>);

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

/// Draws test and train win rate against env steps from `metrics` into `png`, with the greedy
/// win rate of every laydown tracked in the `track.csv` next to `metrics`, if there is one.
pub fn training_curve(metrics: &Path, png: &Path) -> Result<(), PlotError> {
    let (xs, ys) = read_columns(metrics, "t_env", &["test_win_rate", "train_win_rate"])?;
    let tracked = read_tracked(&metrics.with_file_name(crate::train::TRACK_FILE));
    let text = font_ready();
    let root = BitMapBackend::new(png, (800, 500)).into_drawing_area();
    let d = |e: &dyn std::fmt::Display| PlotError::Draw(e.to_string());
    root.fill(&WHITE).map_err(|e| d(&e))?;
    let x_max = xs.iter().copied().fold(1.0, f64::max);
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(20)
        .x_label_area_size(if text { 40 } else { 5 })
        .y_label_area_size(if text { 50 } else { 5 });
    if text {
        builder.caption("win rate vs env steps", ("sans-serif", 22));
    }
    let mut chart = builder
        .build_cartesian_2d(0.0..x_max, 0.0..1.0)
        .map_err(|e| d(&e))?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("env steps").y_desc("win rate");
    } else {
        mesh.disable_x_mesh()
            .disable_y_mesh()
            .x_labels(0)
            .y_labels(0);
    }
    mesh.draw().map_err(|e| d(&e))?;
    let mut series: Vec<Curve> = Vec::new();
    for (k, (name, color)) in [("test (greedy)", BLUE), ("train (epsilon-greedy)", RED)]
        .into_iter()
        .enumerate()
    {
        let pts = xs
            .iter()
            .zip(&ys[k])
            .filter(|(_, y)| y.is_finite())
            .map(|(&x, &y)| (x, y))
            .collect();
        series.push((name.to_string(), color, pts));
    }
    let palette = [
        RGBColor(0, 150, 0),
        RGBColor(200, 0, 200),
        RGBColor(0, 170, 170),
        RGBColor(230, 140, 0),
        RGBColor(110, 110, 110),
    ];
    for (k, (name, pts)) in tracked.into_iter().enumerate() {
        series.push((format!("{name} (greedy)"), palette[k % palette.len()], pts));
    }
    for (name, color, pts) in &series {
        let color = *color;
        let s = chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))
            .map_err(|e| d(&e))?;
        if text {
            s.label(name.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        }
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| d(&e))?;
    }
    root.present().map_err(|e| d(&e))?;
    Ok(())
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
    const COLORS: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    let curves: Vec<Vec<(f64, f64, f64, f64)>> = groups
        .iter()
        .map(|g| group_mean(g, column))
        .collect::<Result<_, _>>()?;
    let all = curves.iter().flatten();
    let data_x = all.clone().map(|r| r.0).fold(1.0, f64::max);
    let x_max = x_max.unwrap_or(data_x);
    let y_max = all.map(|r| r.3).fold(0.0, f64::max);
    let y_max = if column.contains("win") || column.contains("rate") {
        1.0
    } else {
        (y_max * 1.1).max(1e-6)
    };
    let text = font_ready();
    let root = BitMapBackend::new(png, (900, 540)).into_drawing_area();
    let d = |e: &dyn std::fmt::Display| PlotError::Draw(e.to_string());
    root.fill(&WHITE).map_err(|e| d(&e))?;
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(20)
        .x_label_area_size(if text { 40 } else { 5 })
        .y_label_area_size(if text { 60 } else { 5 });
    if text {
        builder.caption(
            format!("{column} vs env steps (mean over seeds, band: min..max)"),
            ("sans-serif", 20),
        );
    }
    let mut chart = builder
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)
        .map_err(|e| d(&e))?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("env steps").y_desc(column);
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw().map_err(|e| d(&e))?;
    for (k, (g, rows)) in groups.iter().zip(&curves).enumerate() {
        let color = COLORS[k % COLORS.len()];
        let rows: Vec<_> = rows.iter().filter(|r| r.0 <= x_max).collect();
        let band: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| (r.0, r.3))
            .chain(rows.iter().rev().map(|r| (r.0, r.2)))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                color.mix(0.15).filled(),
            )))
            .map_err(|e| d(&e))?;
        let s = chart
            .draw_series(LineSeries::new(
                rows.iter().map(|r| (r.0, r.1)),
                color.stroke_width(2),
            ))
            .map_err(|e| d(&e))?;
        if text {
            let label = format!("{} ({} seeds)", g.label, g.metrics.len());
            s.label(label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        }
    }
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| d(&e))?;
    }
    root.present().map_err(|e| d(&e))?;
    Ok(())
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
        assert!(std::fs::metadata(&png).unwrap().len() > 100);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
