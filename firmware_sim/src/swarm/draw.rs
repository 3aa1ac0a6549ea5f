//! Pictures of the swarm: the true state beside every agent's COP, drawn with the crate's
//! rasterizer and bitmap font (the sweeps' line plots are [`crate::plot`]).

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
