//! Line charts drawn with the crate's rasterizer and built-in 5 x 7 bitmap font
//! ([`crate::render::Image`]): no plotting crate and no font files, so text is always drawn.
//!
//! A [`Chart`] holds lines ([`Series`]), translucent shaded bands between two curves ([`Band`]:
//! a min..max or confidence band around a line), optional fixed axis ranges, a legend of any
//! number of series (placed in the plot corner the data leave most empty unless told where) and
//! an image size. [`line_plot`] is the short form used by `cop-sim` for its sweeps.
//!
//! ```
//! use firmware_sim::plot::{Band, Chart, Series, PALETTE};
//! let mut chart = Chart::new("win rate", "env steps", "win rate");
//! chart.y_min = Some(0.0);
//! chart.y_max = Some(1.0);
//! chart.series.push(Series {
//!     label: "test".into(),
//!     color: PALETTE[0],
//!     points: vec![(0.0, 0.1), (1e5, 0.4), (2e5, 0.7)],
//! });
//! chart.bands.push(Band::new(PALETTE[0], vec![(0.0, 0.0, 0.2), (1e5, 0.3, 0.5), (2e5, 0.6, 0.8)]));
//! let img = chart.draw();
//! assert_eq!((img.width, img.height), (chart.width, chart.height));
//! ```

use crate::render::{Image, Rgb};

const WHITE: Rgb = [255, 255, 255];
const INK: Rgb = [30, 30, 30];
const GRID: Rgb = [225, 225, 225];
const LEGEND_BORDER: Rgb = [150, 150, 150];
/// Pixel width of one character of the built-in font at scale 1 (5 pixels and a gap).
const CHAR_W: i32 = 6;
/// Pixel height of the built-in font at scale 1.
const CHAR_H: i32 = 7;
/// Width of the lines, in pixels.
const LINE_W: f32 = 2.0;
/// Radius of the point markers, in pixels.
const MARKER_R: f32 = 3.0;
/// Height of one legend row, in pixels.
const LEGEND_ROW: i32 = 12;

/// Ten distinguishable line colors (the common "tab10" set), for callers with many series.
pub const PALETTE: [Rgb; 10] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
    [127, 127, 127],
    [188, 189, 34],
];

/// One line of a chart, with an entry in the legend.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Color.
    pub color: Rgb,
    /// Points `(x, y)` in data units, joined in order; points with a non-finite coordinate are
    /// skipped.
    pub points: Vec<(f64, f64)>,
}

/// A shaded region between a lower and an upper curve (e.g. the min..max over seeds, or a
/// confidence interval), drawn translucent under the lines. It has no legend entry of its own:
/// give it the color of the line it belongs to.
#[derive(Clone, Debug)]
pub struct Band {
    /// Color.
    pub color: Rgb,
    /// Opacity of the fill in `(0, 1]`.
    pub alpha: f32,
    /// Points `(x, lo, hi)` in data units, in order of `x`; points with a non-finite
    /// coordinate are skipped.
    pub points: Vec<(f64, f64, f64)>,
}

impl Band {
    /// A band of `color` at the default opacity (0.18).
    pub fn new(color: Rgb, points: Vec<(f64, f64, f64)>) -> Band {
        Band {
            color,
            alpha: 0.18,
            points,
        }
    }
}

/// Where the legend goes: inside the plot area, in a corner.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Legend {
    /// The corner whose legend box covers the least of the lines and bands (ties: top right,
    /// top left, bottom right, bottom left).
    #[default]
    Auto,
    /// Top left corner.
    TopLeft,
    /// Top right corner.
    TopRight,
    /// Bottom left corner.
    BottomLeft,
    /// Bottom right corner.
    BottomRight,
    /// No legend.
    Hidden,
}

/// A line chart: title, axis labels, grid and ticks, bands, lines and a legend. Ranges left
/// `None` fit the data (y from 0 when all values are non-negative, with 5% headroom).
#[derive(Clone, Debug)]
pub struct Chart {
    /// Title, above the plot.
    pub title: String,
    /// Label of the x axis, below the plot.
    pub x_label: String,
    /// Label of the y axis, above the y axis.
    pub y_label: String,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Fixed left end of the x axis.
    pub x_min: Option<f64>,
    /// Fixed right end of the x axis (data beyond it are clipped).
    pub x_max: Option<f64>,
    /// Fixed bottom of the y axis.
    pub y_min: Option<f64>,
    /// Fixed top of the y axis.
    pub y_max: Option<f64>,
    /// Lines, drawn in order (later on top).
    pub series: Vec<Series>,
    /// Bands, drawn under every line.
    pub bands: Vec<Band>,
    /// Legend placement.
    pub legend: Legend,
    /// Draw a dot at every point of every line.
    pub markers: bool,
}

/// A pixel rectangle `[x0, x1) x [y0, y1)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Rect {
    x0: i32,
    y0: i32,
    x1: i32,
    y1: i32,
}

/// Where a drawn chart put its parts (read by the tests).
#[derive(Clone, Copy, Debug)]
#[cfg_attr(not(test), allow(dead_code))]
struct Frame {
    /// The plot area (inside the axes).
    plot: Rect,
    /// The legend box, if one was drawn.
    legend: Option<Rect>,
}

/// Coverage in `[0, 1]` of each pixel of a clip rectangle.
struct Mask {
    rect: Rect,
    cov: Vec<f32>,
}

impl Mask {
    fn new(rect: Rect) -> Mask {
        let n = ((rect.x1 - rect.x0).max(0) * (rect.y1 - rect.y0).max(0)) as usize;
        Mask {
            rect,
            cov: vec![0.0; n],
        }
    }

    fn index(&self, x: i32, y: i32) -> Option<usize> {
        let r = self.rect;
        (x >= r.x0 && x < r.x1 && y >= r.y0 && y < r.y1)
            .then(|| ((y - r.y0) * (r.x1 - r.x0) + (x - r.x0)) as usize)
    }

    /// Raises pixel `(x, y)` to coverage `c` (no-op outside the rectangle).
    fn max(&mut self, x: i32, y: i32, c: f32) {
        if let Some(i) = self.index(x, y) {
            self.cov[i] = self.cov[i].max(c.min(1.0));
        }
    }

    /// Adds `c` to the coverage of pixel `(x, y)`, up to 1.
    fn add(&mut self, x: i32, y: i32, c: f32) {
        if let Some(i) = self.index(x, y) {
            self.cov[i] = (self.cov[i] + c).min(1.0);
        }
    }

    /// A thick segment from `a` to `b` (pixel coordinates), `w` pixels wide, antialiased.
    fn segment(&mut self, a: (f32, f32), b: (f32, f32), w: f32) {
        let hw = w / 2.0;
        let pad = hw + 1.0;
        let r = self.rect;
        let xa = ((a.0.min(b.0) - pad).floor() as i32).max(r.x0);
        let xb = ((a.0.max(b.0) + pad).ceil() as i32).min(r.x1);
        let ya = ((a.1.min(b.1) - pad).floor() as i32).max(r.y0);
        let yb = ((a.1.max(b.1) + pad).ceil() as i32).min(r.y1);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        for y in ya..yb {
            for x in xa..xb {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let t = if len2 > 0.0 {
                    (((px - a.0) * dx + (py - a.1) * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (qx, qy) = (a.0 + t * dx - px, a.1 + t * dy - py);
                let d = (qx * qx + qy * qy).sqrt();
                let c = (hw + 0.5 - d).clamp(0.0, 1.0);
                if c > 0.0 {
                    self.max(x, y, c);
                }
            }
        }
    }

    /// A filled disk of radius `r` around `c` (pixel coordinates), antialiased.
    fn disk(&mut self, c: (f32, f32), r: f32) {
        self.segment(c, c, 2.0 * r);
    }

    /// A filled polygon (even-odd rule), antialiased with 4 sub-scanlines per pixel row and
    /// exact horizontal coverage.
    fn polygon(&mut self, pts: &[(f32, f32)]) {
        if pts.len() < 3 {
            return;
        }
        let r = self.rect;
        let ymin = pts.iter().map(|p| p.1).fold(f32::INFINITY, f32::min);
        let ymax = pts.iter().map(|p| p.1).fold(f32::NEG_INFINITY, f32::max);
        let ya = (ymin.floor() as i32).max(r.y0);
        let yb = (ymax.ceil() as i32).min(r.y1);
        let mut xs = Vec::new();
        for y in ya..yb {
            for s in 0..4 {
                let sy = y as f32 + (s as f32 + 0.5) / 4.0;
                xs.clear();
                for k in 0..pts.len() {
                    let (p, q) = (pts[k], pts[(k + 1) % pts.len()]);
                    if (p.1 <= sy) != (q.1 <= sy) {
                        xs.push(p.0 + (sy - p.1) / (q.1 - p.1) * (q.0 - p.0));
                    }
                }
                xs.sort_by(f32::total_cmp);
                for span in xs.chunks_exact(2) {
                    let (xa, xb) = (span[0].max(r.x0 as f32), span[1].min(r.x1 as f32));
                    if xb <= xa {
                        continue;
                    }
                    for x in xa.floor() as i32..xb.ceil() as i32 {
                        let cover = xb.min(x as f32 + 1.0) - xa.max(x as f32);
                        if cover > 0.0 {
                            self.add(x, y, 0.25 * cover);
                        }
                    }
                }
            }
        }
    }

    /// Blends `color` into `img` at each pixel with opacity `alpha` times its coverage.
    fn paint(&self, img: &mut Image, color: Rgb, alpha: f32) {
        let r = self.rect;
        let w = r.x1 - r.x0;
        for (i, &c) in self.cov.iter().enumerate() {
            if c > 0.0 {
                let (x, y) = (r.x0 + i as i32 % w, r.y0 + i as i32 / w);
                img.blend(x, y, color, alpha * c);
            }
        }
    }

    /// Sum of coverage over `rect`.
    fn sum(&self, rect: Rect) -> f32 {
        let mut s = 0.0;
        for y in rect.y0..rect.y1 {
            for x in rect.x0..rect.x1 {
                if let Some(i) = self.index(x, y) {
                    s += self.cov[i];
                }
            }
        }
        s
    }
}

/// A "nice" tick step (1, 2 or 5 times a power of ten) for about `target` steps over `span`.
fn nice_step(span: f64, target: f64) -> f64 {
    let raw = span / target.max(1.0);
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let f = if norm < 1.5 {
        1.0
    } else if norm < 3.0 {
        2.0
    } else if norm < 7.0 {
        5.0
    } else {
        10.0
    };
    f * mag
}

/// The next larger nice step after `step`.
fn next_step(step: f64) -> f64 {
    let mag = 10f64.powf(step.log10().floor());
    let norm = (step / mag).round();
    if norm < 2.0 {
        2.0 * mag
    } else if norm < 5.0 {
        5.0 * mag
    } else {
        10.0 * mag
    }
}

/// Tick values: the multiples of `step` in `[lo, hi]`.
fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let mut out = Vec::new();
    let mut k = (lo / step - 1e-9).ceil();
    while k * step <= hi + step * 1e-9 && out.len() < 200 {
        let v = k * step;
        out.push(if v == 0.0 { 0.0 } else { v });
        k += 1.0;
    }
    out
}

/// Decimals that show multiples of `step` exactly.
fn decimals(step: f64) -> usize {
    if step >= 1.0 {
        0
    } else {
        (-step.log10() - 1e-9).ceil().max(0.0) as usize
    }
}

/// Tick label of `v` on an axis ticked every `step`: thousands as `k`, millions as `M`.
fn tick_label(v: f64, step: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if a >= 1e6 && step >= 1e5 {
        format!("{:.*}M", decimals(step / 1e6), v / 1e6)
    } else if a >= 1e4 && step >= 1e3 {
        format!("{:.*}k", decimals(step / 1e3), v / 1e3)
    } else {
        format!("{:.*}", decimals(step), v)
    }
}

/// Pixel width of `text` at scale 1.
fn text_w(text: &str) -> i32 {
    CHAR_W * text.chars().count() as i32
}

impl Chart {
    /// A 520 x 360 chart with fitted ranges, an automatic legend and no markers.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Chart {
        Chart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            width: 520,
            height: 360,
            x_min: None,
            x_max: None,
            y_min: None,
            y_max: None,
            series: Vec::new(),
            bands: Vec::new(),
            legend: Legend::Auto,
            markers: false,
        }
    }

    /// The axis ranges `(x0, x1, y0, y1)`: the fixed ends, the others fitted to the finite data
    /// (for y, to the data inside the x range).
    fn ranges(&self) -> (f64, f64, f64, f64) {
        let xs = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0))
            .chain(self.bands.iter().flat_map(|b| b.points.iter().map(|p| p.0)))
            .filter(|x| x.is_finite());
        let (dx0, dx1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let (mut x0, mut x1) = if dx0.is_finite() {
            (dx0, dx1)
        } else {
            (0.0, 1.0)
        };
        if let Some(v) = self.x_min {
            x0 = v;
        }
        if let Some(v) = self.x_max {
            x1 = v;
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        let inside = |x: f64| x.is_finite() && x >= x0 && x <= x1;
        let ys = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().filter(|p| inside(p.0)).map(|p| p.1))
            .chain(self.bands.iter().flat_map(|b| {
                b.points
                    .iter()
                    .filter(|p| inside(p.0))
                    .flat_map(|p| [p.1, p.2])
            }))
            .filter(|y| y.is_finite());
        let (dy0, dy1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
        let (dy0, dy1) = if dy0.is_finite() {
            (dy0, dy1)
        } else {
            (0.0, 1.0)
        };
        let y0 = self.y_min.unwrap_or(if dy0 >= 0.0 { 0.0 } else { dy0 });
        let y1 = self.y_max.unwrap_or_else(|| {
            let span = dy1 - y0;
            if span > 0.0 {
                dy1 + 0.05 * span
            } else {
                dy1
            }
        });
        let y1 = if y1 <= y0 {
            y0 + if y0 == 0.0 { 1.0 } else { y0.abs() }
        } else {
            y1
        };
        (x0, x1, y0, y1)
    }

    /// Draws the chart.
    pub fn draw(&self) -> Image {
        self.render().0
    }

    /// Draws the chart; also says where the plot area and the legend went.
    fn render(&self) -> (Image, Frame) {
        let (w, h) = (self.width.max(64) as i32, self.height.max(48) as i32);
        let mut img = Image::new(w as u32, h as u32, WHITE);
        let (x0, x1, y0, y1) = self.ranges();

        // Layout: the y ticks' labels decide the left margin.
        let top = if self.title.is_empty() { 22 } else { 40 };
        let bottom = 40;
        let ph = (h - top - bottom).max(8);
        let mut ystep = nice_step(y1 - y0, (ph as f64 / 45.0).clamp(2.0, 10.0));
        while (ph as f64) * ystep / (y1 - y0) < (CHAR_H + 6) as f64 {
            ystep = next_step(ystep);
        }
        let yticks = ticks(y0, y1, ystep);
        let ylabels: Vec<String> = yticks.iter().map(|&v| tick_label(v, ystep)).collect();
        let left = ylabels.iter().map(|l| text_w(l)).max().unwrap_or(0) + 14;
        let left = left.max(30);
        let pw0 = (w - left - 16).max(8);
        let mut xstep = nice_step(x1 - x0, (pw0 as f64 / 110.0).clamp(2.0, 10.0));
        let xlabels = |step: f64| -> Vec<(f64, String)> {
            ticks(x0, x1, step)
                .into_iter()
                .map(|v| (v, tick_label(v, step)))
                .collect()
        };
        let mut xt = xlabels(xstep);
        // Widen the step until the labels fit between the ticks.
        while {
            let widest = xt.iter().map(|(_, l)| text_w(l)).max().unwrap_or(0);
            (pw0 as f64) * xstep / (x1 - x0) < (widest + 10) as f64
        } {
            xstep = next_step(xstep);
            xt = xlabels(xstep);
        }
        // Room on the right for half of the last x label.
        let right = xt
            .last()
            .map(|(_, l)| text_w(l) / 2 + 4)
            .unwrap_or(0)
            .max(16);
        let pw = (w - left - right).max(8);
        let plot = Rect {
            x0: left,
            y0: top,
            x1: left + pw,
            y1: top + ph,
        };
        let map = |x: f64, y: f64| -> (f32, f32) {
            (
                left as f32 + ((x - x0) / (x1 - x0)) as f32 * pw as f32,
                (top + ph) as f32 - ((y - y0) / (y1 - y0)) as f32 * ph as f32,
            )
        };
        let px_x = |x: f64| map(x, y0).0.round() as i32;
        let px_y = |y: f64| map(x0, y).1.round() as i32;

        // Grid.
        for &(v, _) in &xt {
            let gx = px_x(v).min(plot.x1 - 1);
            img.fill_rect(gx, plot.y0, gx + 1, plot.y1, GRID, 1.0);
        }
        for &v in &yticks {
            let gy = px_y(v).min(plot.y1 - 1);
            img.fill_rect(plot.x0, gy, plot.x1, gy + 1, GRID, 1.0);
        }

        // Bands, then lines; `ink` collects what they cover, for placing the legend.
        let mut ink = Mask::new(plot);
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        for b in &self.bands {
            let pts: Vec<&(f64, f64, f64)> = b
                .points
                .iter()
                .filter(|p| finite(&[p.0, p.1, p.2]))
                .collect();
            let poly: Vec<(f32, f32)> = pts
                .iter()
                .map(|p| map(p.0, p.2))
                .chain(pts.iter().rev().map(|p| map(p.0, p.1)))
                .collect();
            let mut m = Mask::new(plot);
            m.polygon(&poly);
            m.paint(&mut img, b.color, b.alpha);
            for (k, &c) in m.cov.iter().enumerate() {
                ink.cov[k] += 0.3 * c;
            }
        }
        for s in &self.series {
            let pts: Vec<(f32, f32)> = s
                .points
                .iter()
                .filter(|p| finite(&[p.0, p.1]))
                .map(|&(x, y)| map(x, y))
                .collect();
            let mut m = Mask::new(plot);
            for pair in pts.windows(2) {
                m.segment(pair[0], pair[1], LINE_W);
            }
            if self.markers || pts.len() == 1 {
                for &p in &pts {
                    m.disk(p, MARKER_R);
                }
            }
            m.paint(&mut img, s.color, 1.0);
            for (k, &c) in m.cov.iter().enumerate() {
                ink.cov[k] += c;
            }
        }

        // Axes, ticks and tick labels.
        img.fill_rect(plot.x0 - 1, plot.y0, plot.x0, plot.y1 + 1, INK, 1.0);
        img.fill_rect(plot.x0 - 1, plot.y1, plot.x1, plot.y1 + 1, INK, 1.0);
        for (v, l) in &xt {
            let gx = px_x(*v).min(plot.x1 - 1);
            img.fill_rect(gx, plot.y1 + 1, gx + 1, plot.y1 + 5, INK, 1.0);
            img.text(gx - text_w(l) / 2 + 1, plot.y1 + 8, l, 1, INK);
        }
        for (v, l) in yticks.iter().zip(&ylabels) {
            let gy = px_y(*v).min(plot.y1 - 1);
            img.fill_rect(plot.x0 - 5, gy, plot.x0 - 1, gy + 1, INK, 1.0);
            img.text(plot.x0 - 8 - text_w(l), gy - CHAR_H / 2, l, 1, INK);
        }

        // Title and axis labels.
        if !self.title.is_empty() {
            // Double size where it fits, else single.
            let scale = if 2 * text_w(&self.title) <= w - 8 {
                2
            } else {
                1
            };
            let tw = scale * text_w(&self.title);
            let tx = (plot.x0 + (pw - tw) / 2).min(w - 4 - tw).max(4);
            img.text(tx, 8 + (2 - scale) * CHAR_H / 2, &self.title, scale, INK);
        }
        img.text(4, top - CHAR_H - 6, &self.y_label, 1, INK);
        img.text(
            plot.x0 + (pw - text_w(&self.x_label)) / 2,
            h - CHAR_H - 6,
            &self.x_label,
            1,
            INK,
        );

        let legend = self.legend_box(plot, &ink).map(|(rect, cols, col_w)| {
            img.fill_rect(rect.x0, rect.y0, rect.x1, rect.y1, WHITE, 0.88);
            img.fill_rect(rect.x0, rect.y0, rect.x1, rect.y0 + 1, LEGEND_BORDER, 1.0);
            img.fill_rect(rect.x0, rect.y1 - 1, rect.x1, rect.y1, LEGEND_BORDER, 1.0);
            img.fill_rect(rect.x0, rect.y0, rect.x0 + 1, rect.y1, LEGEND_BORDER, 1.0);
            img.fill_rect(rect.x1 - 1, rect.y0, rect.x1, rect.y1, LEGEND_BORDER, 1.0);
            let rows = self.series.len().div_ceil(cols);
            for (k, s) in self.series.iter().enumerate() {
                let (c, r) = ((k / rows) as i32, (k % rows) as i32);
                let lx = rect.x0 + 6 + c * col_w;
                let ly = rect.y0 + 5 + r * LEGEND_ROW;
                img.fill_rect(lx, ly + 2, lx + 16, ly + 5, s.color, 1.0);
                img.text(lx + 21, ly, &s.label, 1, INK);
            }
            rect
        });
        (img, Frame { plot, legend })
    }

    /// The legend's rectangle, its number of columns and column width, or `None` for no
    /// legend. Rows wrap into more columns when they do not fit the plot's height.
    fn legend_box(&self, plot: Rect, ink: &Mask) -> Option<(Rect, usize, i32)> {
        let n = self.series.len();
        if n == 0 || self.legend == Legend::Hidden {
            return None;
        }
        let fit_rows = (((plot.y1 - plot.y0) - 10 - 16) / LEGEND_ROW).max(1) as usize;
        let cols = n.div_ceil(fit_rows);
        let rows = n.div_ceil(cols);
        let col_w = self
            .series
            .iter()
            .map(|s| text_w(&s.label))
            .max()
            .unwrap_or(0)
            + 21
            + 12;
        let bw = cols as i32 * col_w;
        let bh = rows as i32 * LEGEND_ROW + 8;
        let inset = 8;
        let at = |pos: Legend| {
            let x0 = match pos {
                Legend::TopLeft | Legend::BottomLeft => plot.x0 + inset,
                _ => plot.x1 - inset - bw,
            };
            let y0 = match pos {
                Legend::BottomLeft | Legend::BottomRight => plot.y1 - inset - bh,
                _ => plot.y0 + inset,
            };
            Rect {
                x0,
                y0,
                x1: x0 + bw,
                y1: y0 + bh,
            }
        };
        let pos = match self.legend {
            Legend::Auto => {
                let order = [
                    Legend::TopRight,
                    Legend::TopLeft,
                    Legend::BottomRight,
                    Legend::BottomLeft,
                ];
                let mut best = (order[0], f32::INFINITY);
                for p in order {
                    let s = ink.sum(at(p));
                    if s < best.1 - 1e-3 {
                        best = (p, s);
                    }
                }
                best.0
            }
            p => p,
        };
        Some((at(pos), cols, col_w))
    }
}

/// A 520 x 360 line plot with a dot at every point: ticks, grid, labels, a title and a
/// legend. `y_range` `None` fits the data (from 0 when all values are non-negative).
pub fn line_plot(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    y_range: Option<(f64, f64)>,
) -> Image {
    let mut chart = Chart::new(title, x_label, y_label);
    chart.series = series.to_vec();
    chart.y_min = y_range.map(|r| r.0);
    chart.y_max = y_range.map(|r| r.1);
    chart.markers = true;
    chart.draw()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blank(chart: &Chart) -> Chart {
        Chart {
            bands: Vec::new(),
            ..chart.clone()
        }
    }

    #[test]
    fn band_is_shaded_between_its_curves_only() {
        let color = [200, 40, 40];
        let mut chart = Chart::new("band", "x", "y");
        (chart.x_min, chart.x_max) = (Some(0.0), Some(10.0));
        (chart.y_min, chart.y_max) = (Some(0.0), Some(1.0));
        chart.legend = Legend::Hidden;
        chart.bands.push(Band::new(
            color,
            vec![(0.0, 0.2, 0.6), (5.0, 0.2, 0.6), (10.0, 0.2, 0.6)],
        ));
        let (with, frame) = chart.render();
        let (without, _) = blank(&chart).render();
        let p = frame.plot;
        let (pw, ph) = ((p.x1 - p.x0) as f64, (p.y1 - p.y0) as f64);
        let at = |x: f64, y: f64| {
            (
                (p.x0 as f64 + x / 10.0 * pw) as u32,
                (p.y1 as f64 - y * ph) as u32,
            )
        };
        let alpha = chart.bands[0].alpha;
        for &(x, y) in &[(1.3, 0.3), (5.0, 0.4), (8.7, 0.55), (3.0, 0.5)] {
            let (px, py) = at(x, y);
            let under = without.pixel(px, py);
            let mut expect = Image::new(1, 1, under);
            expect.blend(0, 0, color, alpha);
            assert_eq!(
                with.pixel(px, py),
                expect.pixel(0, 0),
                "inside at ({x}, {y})"
            );
            assert_ne!(with.pixel(px, py), under);
        }
        for &(x, y) in &[(5.0, 0.1), (5.0, 0.8), (2.0, 0.95), (9.0, 0.05)] {
            let (px, py) = at(x, y);
            assert_eq!(
                with.pixel(px, py),
                without.pixel(px, py),
                "outside at ({x}, {y})"
            );
        }
        // Nothing outside the band changed at all.
        let changed = (0..with.height)
            .flat_map(|y| (0..with.width).map(move |x| (x, y)))
            .filter(|&(x, y)| with.pixel(x, y) != without.pixel(x, y))
            .all(|(x, y)| {
                let (x0, y0) = at(0.0, 0.6);
                let (x1, y1) = at(10.0, 0.2);
                x + 1 >= x0 && x <= x1 + 1 && y + 1 >= y0 && y <= y1 + 1
            });
        assert!(changed);
    }

    #[test]
    fn legend_title_and_ticks_are_drawn() {
        let mut chart = Chart::new("twelve series", "env steps", "win rate");
        (chart.width, chart.height) = (700, 420);
        for k in 0..12 {
            chart.series.push(Series {
                label: format!("series {k}"),
                color: PALETTE[k % PALETTE.len()],
                points: vec![(0.0, 0.05 * k as f64), (250_000.0, 0.02 * k as f64)],
            });
        }
        let (img, frame) = chart.render();
        assert_eq!((img.width, img.height), (700, 420));
        let legend = frame.legend.expect("a legend");
        let count = |r: Rect, want: &dyn Fn(Rgb) -> bool| {
            (r.y0..r.y1)
                .flat_map(|y| (r.x0..r.x1).map(move |x| (x as u32, y as u32)))
                .filter(|&(x, y)| want(img.pixel(x, y)))
                .count()
        };
        // Every series has its swatch in the legend, and the labels are ink.
        for s in &chart.series[..10] {
            assert!(count(legend, &|c| c == s.color) >= 16, "{}", s.label);
        }
        assert!(count(legend, &|c| c == INK) > 12 * 30);
        // The data rise to the left: the legend goes top right.
        assert!(legend.x1 > (frame.plot.x0 + frame.plot.x1) / 2);
        assert!(legend.y0 < (frame.plot.y0 + frame.plot.y1) / 2);
        // Title above the plot, tick labels left of and below it.
        let title = Rect {
            x0: 0,
            y0: 0,
            x1: img.width as i32,
            y1: 24,
        };
        assert!(count(title, &|c| c == INK) > 100);
        let below = Rect {
            x0: frame.plot.x0,
            y0: frame.plot.y1 + 6,
            x1: frame.plot.x1,
            y1: frame.plot.y1 + 18,
        };
        assert!(count(below, &|c| c == INK) > 50);
        let left = Rect {
            x0: 0,
            y0: frame.plot.y0,
            x1: frame.plot.x0 - 6,
            y1: frame.plot.y1,
        };
        assert!(count(left, &|c| c == INK) > 50);
    }

    #[test]
    fn many_series_wrap_into_columns() {
        let mut chart = Chart::new("", "x", "y");
        (chart.width, chart.height) = (400, 200);
        for k in 0..30 {
            chart.series.push(Series {
                label: format!("s{k}"),
                color: PALETTE[k % PALETTE.len()],
                points: vec![(0.0, 0.0), (1.0, 1.0)],
            });
        }
        let (_, frame) = chart.render();
        let l = frame.legend.unwrap();
        assert!(l.y1 <= frame.plot.y1 && l.y0 >= frame.plot.y0);
        assert!(l.x1 - l.x0 > 2 * text_w("s29"));
    }

    #[test]
    fn ticks_are_nice() {
        let s = nice_step(250_000.0, 6.0);
        assert_eq!(s, 50_000.0);
        let t = ticks(0.0, 250_000.0, s);
        let labels: Vec<String> = t.iter().map(|&v| tick_label(v, s)).collect();
        assert_eq!(labels, ["0", "50k", "100k", "150k", "200k", "250k"]);
        let s = nice_step(1.0, 10.0);
        assert_eq!(tick_label(0.3, s), "0.3");
        assert_eq!(ticks(0.0, 1.0, s).len(), 11);
        assert_eq!(tick_label(1.5e6, 5e5), "1.5M");
        assert_eq!(tick_label(0.005, 0.005), "0.005");
        assert_eq!(next_step(2.0), 5.0);
        assert_eq!(next_step(5.0), 10.0);
    }

    #[test]
    fn x_max_clips_the_data() {
        let mut chart = Chart::new("", "x", "y");
        chart.x_max = Some(5.0);
        chart.series.push(Series {
            label: "a".into(),
            color: PALETTE[0],
            points: vec![(0.0, 1.0), (5.0, 2.0), (10.0, 100.0)],
        });
        let (x0, x1, y0, y1) = chart.ranges();
        assert_eq!((x0, x1, y0), (0.0, 5.0, 0.0));
        assert!(y1 > 2.0 && y1 < 3.0, "{y1}");
        let (img, frame) = chart.render();
        // No line pixels right of the plot area.
        for y in 0..img.height {
            for x in frame.plot.x1 as u32 + 1..img.width {
                assert_ne!(img.pixel(x, y), PALETTE[0]);
            }
        }
    }
}
