//! Pictures of the swarm: the true state beside every agent's COP, and simple line plots for
//! the radio sweeps, drawn with the crate's rasterizer and bitmap font.

use super::{StepView, Swarm};
use crate::render::{render_panel, Image, Panel, RenderUnit, Rgb};
use crate::world::terrain::MAP_SIZE;
use crate::world::Side;
use runtime::agent::Provenance;

const TITLE_PX: f32 = 18.0;
const TRACKED: Rgb = [235, 150, 20];
const SELF_RING: Rgb = [20, 20, 20];
const WHITE: Rgb = [255, 255, 255];
const INK: Rgb = [30, 30, 30];
const AXIS_GREY: Rgb = [215, 215, 215];

/// Pixel position of a world point in a panel drawn by [`render_panel`] at `px` per cell.
fn to_px(x: f32, y: f32, px: u32) -> (f32, f32) {
    let s = px as f32;
    (x * s, TITLE_PX + (MAP_SIZE as f32 - y) * s)
}

/// One picture of step `view.step`: the true state (panel 1) and each agent's COP: units drawn
/// where the COP places them (relative to the agent's true position) with the COP's health;
/// present when the predicted health exceeds the swarm's threshold. Tracked units get an orange
/// ring, the agent itself a black ring and its sight circle. `px` is pixels per cell.
pub fn render_step(swarm: &Swarm<'_, '_>, view: &StepView<'_, '_, '_>, px: u32) -> Image {
    let env = view.env;
    let terrain = env.terrain();
    let sight = env.config().sight;
    let truth: Vec<RenderUnit> = env.units().map(RenderUnit::from).collect();
    let n = view.agents.len();
    let thr = swarm.cfg.health_threshold;
    let mut images = Vec::with_capacity(n + 1);
    images.push(render_panel(
        &Panel {
            terrain,
            units: truth.clone(),
            sight,
            title: format!("truth t={}", view.step),
        },
        px,
    ));
    for (i, agent) in view.agents.iter().enumerate() {
        if !view.alive[i] {
            images.push(render_panel(
                &Panel {
                    terrain,
                    units: Vec::new(),
                    sight: 0.0,
                    title: format!("agent {i} dead"),
                },
                px,
            ));
            continue;
        }
        let cop = agent.cop();
        let vals = cop.values();
        let (ox, oy) = (truth[i].x, truth[i].y);
        let mut units = Vec::with_capacity(truth.len());
        let mut marks = Vec::new();
        for (u, t) in truth.iter().enumerate() {
            let get = |k: usize| vals.get(k).copied().unwrap_or(0.0);
            let hp = get(swarm.index.health[u]);
            let x = ox + get(swarm.index.dx[u]) * 32.0;
            let y = oy + get(swarm.index.dy[u]) * 32.0;
            let present = hp > thr || u == i;
            let tracked = cop.unit(u) == Some(Provenance::Tracked);
            units.push(RenderUnit {
                x: x.clamp(0.0, MAP_SIZE as f32),
                y: y.clamp(0.0, MAP_SIZE as f32),
                hp_frac: hp.clamp(0.0, 1.0),
                shield_frac: t.shield_frac.map(|_| 0.0),
                alive: present,
                ..*t
            });
            if present {
                marks.push((x, y, t.radius, tracked, u == i));
            }
        }
        let mut img = render_panel(
            &Panel {
                terrain,
                units,
                sight: 0.0,
                title: format!("agent {i} cop t={}", view.step),
            },
            px,
        );
        let (cx, cy) = to_px(ox, oy, px);
        img.fill_ring(
            cx,
            cy,
            sight * px as f32 - 1.0,
            sight * px as f32,
            Side::Ally.color(),
            0.6,
        );
        for (x, y, r, tracked, me) in marks {
            let (mx, my) = to_px(x, y, px);
            let rr = (r * px as f32).max(4.0) + 2.0;
            if me {
                img.fill_ring(mx, my, rr, rr + 2.0, SELF_RING, 1.0);
            } else if tracked {
                img.fill_ring(mx, my, rr, rr + 2.0, TRACKED, 1.0);
            }
        }
        images.push(img);
    }
    let cols = ((n + 1) as f64).sqrt().ceil() as usize;
    let rows = (n + 1).div_ceil(cols);
    let (pw, ph) = (images[0].width, images[0].height);
    let gap = 6u32;
    let legend = 16u32;
    let mut out = Image::new(
        cols as u32 * (pw + gap) + gap,
        rows as u32 * (ph + gap) + gap + legend,
        WHITE,
    );
    out.text(
        gap as i32,
        4,
        "orange ring: tracked (not seen)   black ring: the agent   no ring: seen   grey x: absent in the cop",
        1,
        INK,
    );
    for (k, img) in images.iter().enumerate() {
        let (c, r) = ((k % cols) as u32, (k / cols) as u32);
        out.blit(img, gap + c * (pw + gap), legend + gap + r * (ph + gap));
    }
    out
}

trait SideColor {
    fn color(self) -> Rgb;
}

impl SideColor for Side {
    fn color(self) -> Rgb {
        match self {
            Side::Ally => [38, 92, 214],
            Side::Enemy => [208, 48, 38],
        }
    }
}

/// One line of a plot.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Color.
    pub color: Rgb,
    /// Points `(x, y)` in data units, drawn in order.
    pub points: Vec<(f64, f64)>,
}

/// Draws a straight line with a square pen of `w` pixels.
fn line(img: &mut Image, (x0, y0): (f32, f32), (x1, y1): (f32, f32), w: i32, color: Rgb) {
    let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i32).max(1);
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        let x = (x0 + (x1 - x0) * t).round() as i32;
        let y = (y0 + (y1 - y0) * t).round() as i32;
        img.fill_rect(
            x - w / 2,
            y - w / 2,
            x - w / 2 + w,
            y - w / 2 + w,
            color,
            1.0,
        );
    }
}

/// Tick label: short decimal form.
fn tick_label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else if a >= 0.01 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}

/// A line plot: axes with 5 ticks each, grid lines, labels, a title and a legend. `y_range`
/// `None` fits the data (from 0 when all values are non-negative).
pub fn line_plot(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    y_range: Option<(f64, f64)>,
) -> Image {
    let (w, h) = (520u32, 360u32);
    let (left, right, top, bottom) = (62.0f32, 16.0f32, 30.0f32, 48.0f32);
    let mut img = Image::new(w, h, WHITE);
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1) = (f64::INFINITY, f64::NEG_INFINITY);
    let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if let Some((a, b)) = y_range {
        (y0, y1) = (a, b);
    } else if y0 >= 0.0 {
        y0 = 0.0;
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
    }
    let pw = w as f32 - left - right;
    let ph = h as f32 - top - bottom;
    let map = |x: f64, y: f64| {
        (
            left + ((x - x0) / (x1 - x0)) as f32 * pw,
            top + ph - ((y - y0) / (y1 - y0)) as f32 * ph,
        )
    };
    // Grid, ticks and tick labels.
    for k in 0..=4 {
        let f = k as f64 / 4.0;
        let (gx, _) = map(x0 + f * (x1 - x0), y0);
        let (_, gy) = map(x0, y0 + f * (y1 - y0));
        img.fill_rect(
            gx as i32,
            top as i32,
            gx as i32 + 1,
            (top + ph) as i32,
            AXIS_GREY,
            1.0,
        );
        img.fill_rect(
            left as i32,
            gy as i32,
            (left + pw) as i32,
            gy as i32 + 1,
            AXIS_GREY,
            1.0,
        );
        img.fill_rect(
            gx as i32,
            (top + ph) as i32,
            gx as i32 + 1,
            (top + ph) as i32 + 5,
            INK,
            1.0,
        );
        img.fill_rect(
            left as i32 - 5,
            gy as i32,
            left as i32,
            gy as i32 + 1,
            INK,
            1.0,
        );
        let xl = tick_label(x0 + f * (x1 - x0));
        img.text(
            gx as i32 - 3 * xl.len() as i32,
            (top + ph) as i32 + 9,
            &xl,
            1,
            INK,
        );
        let yl = tick_label(y0 + f * (y1 - y0));
        img.text(
            left as i32 - 8 - 6 * yl.len() as i32,
            gy as i32 - 3,
            &yl,
            1,
            INK,
        );
    }
    // Axes.
    img.fill_rect(
        left as i32,
        top as i32,
        left as i32 + 1,
        (top + ph) as i32 + 1,
        INK,
        1.0,
    );
    img.fill_rect(
        left as i32,
        (top + ph) as i32,
        (left + pw) as i32 + 1,
        (top + ph) as i32 + 1,
        INK,
        1.0,
    );
    // Labels.
    img.text(left as i32, 8, title, 2, INK);
    img.text(
        (left + pw / 2.0) as i32 - 3 * x_label.len() as i32,
        h as i32 - 18,
        x_label,
        1,
        INK,
    );
    img.text(4, (top - 12.0) as i32, y_label, 1, INK);
    // Lines and points.
    for s in series {
        let mapped: Vec<(f32, f32)> = s
            .points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .map(|&(x, y)| map(x, y))
            .collect();
        for pair in mapped.windows(2) {
            line(&mut img, pair[0], pair[1], 2, s.color);
        }
        for &(px, py) in &mapped {
            img.fill_ring(px, py, 0.0, 3.5, s.color, 1.0);
        }
    }
    // Legend (top right, inside the plot).
    let mut ly = top as i32 + 6;
    for s in series {
        let lx = (left + pw) as i32 - 8 - 6 * s.label.len() as i32 - 18;
        img.fill_rect(lx, ly + 2, lx + 12, ly + 5, s.color, 1.0);
        img.text(lx + 16, ly, &s.label, 1, INK);
        ly += 12;
    }
    img
}
