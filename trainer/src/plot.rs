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

/// Draws test and train win rate against env steps from `metrics` into `png`.
pub fn training_curve(metrics: &Path, png: &Path) -> Result<(), PlotError> {
    let (xs, ys) = read_columns(metrics, "t_env", &["test_win_rate", "train_win_rate"])?;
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
    let series = [("test (greedy)", &BLUE), ("train (epsilon-greedy)", &RED)];
    for (k, (name, color)) in series.iter().enumerate() {
        let pts: Vec<(f64, f64)> = xs
            .iter()
            .zip(&ys[k])
            .filter(|(_, y)| y.is_finite())
            .map(|(&x, &y)| (x, y))
            .collect();
        let s = chart
            .draw_series(LineSeries::new(pts, color.stroke_width(2)))
            .map_err(|e| d(&e))?;
        if text {
            let c = *color;
            s.label(*name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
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
