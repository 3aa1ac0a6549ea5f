//! A small raster renderer of world states to PNG: terrain, units by side (color) and type
//! (letter; air units as rings), health and shield bars, ally sight circles, and a title.
//! No font or plotting stack: a hand rasterizer and a built-in 5 x 7 bitmap font.

use crate::world::terrain::{Terrain, MAP_SIZE};
use crate::world::{Side, UnitKind, UnitView};
use std::path::Path;

/// Errors writing an image.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The file could not be created or written.
    #[error("cannot write {path}: {error}")]
    Io {
        /// Output path.
        path: String,
        /// The I/O error.
        #[source]
        error: std::io::Error,
    },
    /// The PNG encoder failed.
    #[error("cannot encode {path} as PNG: {error}")]
    Png {
        /// Output path.
        path: String,
        /// The encoder's error.
        #[source]
        error: png::EncodingError,
    },
}

/// An RGB image, rows top to bottom.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub rgb: Vec<u8>,
}

/// An RGB color.
pub type Rgb = [u8; 3];

const BACKGROUND: Rgb = [238, 236, 226];
const GRID: Rgb = [224, 221, 208];
const GRID_MAJOR: Rgb = [205, 201, 186];
const BLOCKED: Rgb = [96, 92, 88];
const ALLY: Rgb = [38, 92, 214];
const ENEMY: Rgb = [208, 48, 38];
const DEAD: Rgb = [150, 150, 150];
const WHITE: Rgb = [255, 255, 255];
const INK: Rgb = [30, 30, 30];
const HP_BACK: Rgb = [90, 20, 20];
const HP: Rgb = [40, 190, 60];
const SHIELD: Rgb = [60, 200, 230];

impl Image {
    /// A blank image filled with `color`.
    pub fn new(width: u32, height: u32, color: Rgb) -> Image {
        let mut rgb = Vec::with_capacity((width * height * 3) as usize);
        for _ in 0..width * height {
            rgb.extend_from_slice(&color);
        }
        Image { width, height, rgb }
    }

    /// The color at `(x, y)` (top-left origin).
    pub fn pixel(&self, x: u32, y: u32) -> Rgb {
        let i = ((y * self.width + x) * 3) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Blend `color` into pixel `(x, y)` with opacity `alpha` (1 = opaque); off-image is a no-op.
    pub fn blend(&mut self, x: i32, y: i32, color: Rgb, alpha: f32) {
        if x < 0 || y < 0 || x >= self.width as i32 || y >= self.height as i32 {
            return;
        }
        let i = ((y as u32 * self.width + x as u32) * 3) as usize;
        for (dst, &src) in self.rgb[i..i + 3].iter_mut().zip(&color) {
            let old = *dst as f32;
            *dst = (old + (src as f32 - old) * alpha).round() as u8;
        }
    }

    /// Fill the rectangle `[x0, x1) x [y0, y1)` in pixels.
    pub fn fill_rect(&mut self, x0: i32, y0: i32, x1: i32, y1: i32, color: Rgb, alpha: f32) {
        for y in y0.max(0)..y1.min(self.height as i32) {
            for x in x0.max(0)..x1.min(self.width as i32) {
                self.blend(x, y, color, alpha);
            }
        }
    }

    /// Fill the ring `r0 <= d <= r1` around `(cx, cy)` (pixels; `r0 = 0` fills a disk), with
    /// 4 x 4 supersampled edges.
    pub fn fill_ring(&mut self, cx: f32, cy: f32, r0: f32, r1: f32, color: Rgb, alpha: f32) {
        let (x0, x1) = (
            (cx - r1 - 1.0).floor() as i32,
            (cx + r1 + 1.0).ceil() as i32,
        );
        let (y0, y1) = (
            (cy - r1 - 1.0).floor() as i32,
            (cy + r1 + 1.0).ceil() as i32,
        );
        for y in y0.max(0)..y1.min(self.height as i32) {
            for x in x0.max(0)..x1.min(self.width as i32) {
                let mut hits = 0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let px = x as f32 + (sx as f32 + 0.5) / 4.0 - cx;
                        let py = y as f32 + (sy as f32 + 0.5) / 4.0 - cy;
                        let d2 = px * px + py * py;
                        if d2 <= r1 * r1 && d2 >= r0 * r0 {
                            hits += 1;
                        }
                    }
                }
                if hits > 0 {
                    self.blend(x, y, color, alpha * hits as f32 / 16.0);
                }
            }
        }
    }

    /// Draw `text` with the built-in font (upper-cased; unknown characters as boxes), top-left
    /// at `(x, y)`, each font pixel `scale` pixels wide. Returns the width drawn.
    pub fn text(&mut self, x: i32, y: i32, text: &str, scale: i32, color: Rgb) -> i32 {
        let mut cx = x;
        for ch in text.chars() {
            let rows = glyph(ch.to_ascii_uppercase());
            for (r, bits) in rows.iter().enumerate() {
                for c in 0..5 {
                    if bits & (0x10 >> c) != 0 {
                        let px = cx + c * scale;
                        let py = y + r as i32 * scale;
                        self.fill_rect(px, py, px + scale, py + scale, color, 1.0);
                    }
                }
            }
            cx += 6 * scale;
        }
        cx - x
    }

    /// Copy `src` with its top-left corner at `(x, y)`.
    pub fn blit(&mut self, src: &Image, x: u32, y: u32) {
        for sy in 0..src.height {
            let ty = y + sy;
            if ty >= self.height {
                break;
            }
            let w = src.width.min(self.width.saturating_sub(x));
            let s = (sy * src.width * 3) as usize;
            let t = ((ty * self.width + x) * 3) as usize;
            self.rgb[t..t + (w * 3) as usize].copy_from_slice(&src.rgb[s..s + (w * 3) as usize]);
        }
    }

    /// Encode as an 8-bit RGB PNG.
    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<(), RenderError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let file = std::fs::File::create(path).map_err(|error| RenderError::Io {
            path: name.clone(),
            error,
        })?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let png_err = |error| RenderError::Png {
            path: name.clone(),
            error,
        };
        let mut w = enc.write_header().map_err(png_err)?;
        w.write_image_data(&self.rgb).map_err(png_err)?;
        w.finish().map_err(png_err)
    }
}

/// What the renderer needs of a unit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderUnit {
    /// Unit type (its letter).
    pub kind: UnitKind,
    /// Team (its color).
    pub side: Side,
    /// Center x in cells.
    pub x: f32,
    /// Center y in cells.
    pub y: f32,
    /// Collision radius in cells.
    pub radius: f32,
    /// Health fraction in `[0, 1]`.
    pub hp_frac: f32,
    /// Shield fraction in `[0, 1]`, `None` for units without shields.
    pub shield_frac: Option<f32>,
    /// Alive.
    pub alive: bool,
    /// Flying (drawn as a ring).
    pub air: bool,
}

impl From<UnitView> for RenderUnit {
    fn from(u: UnitView) -> RenderUnit {
        RenderUnit {
            kind: u.kind,
            side: u.side,
            x: u.x,
            y: u.y,
            radius: u.radius,
            hp_frac: if u.hp_max > 0.0 {
                (u.hp / u.hp_max).clamp(0.0, 1.0)
            } else {
                0.0
            },
            shield_frac: (u.shield_max > 0.0).then(|| (u.shield / u.shield_max).clamp(0.0, 1.0)),
            alive: u.alive,
            air: u.air,
        }
    }
}

/// The letter drawn on a unit.
pub fn kind_letter(kind: UnitKind) -> char {
    match kind {
        UnitKind::Baneling => 'B',
        UnitKind::Overlord => 'O',
        UnitKind::Roach => 'R',
        UnitKind::Reaper => 'P',
        UnitKind::Stalker => 'S',
        UnitKind::Zealot => 'Z',
    }
}

/// One map picture: terrain, units, sight radius of the allies' circles, title.
#[derive(Clone, Debug)]
pub struct Panel<'a> {
    /// Terrain to draw.
    pub terrain: &'a Terrain,
    /// Units to draw.
    pub units: Vec<RenderUnit>,
    /// Sight circle radius in cells drawn around alive allies (0: none).
    pub sight: f32,
    /// Title above the map.
    pub title: String,
}

/// Pixel height of a panel's title band at `scale` pixels per cell.
fn title_height() -> u32 {
    18
}

/// Draw one panel at `px_per_cell` pixels per cell.
pub fn render_panel(panel: &Panel<'_>, px_per_cell: u32) -> Image {
    let s = px_per_cell as f32;
    let side = MAP_SIZE as u32 * px_per_cell;
    let top = title_height();
    let mut img = Image::new(side, side + top, BACKGROUND);
    img.fill_rect(0, 0, side as i32, top as i32, WHITE, 1.0);
    let mut title = panel.title.clone();
    let max_chars = (side as usize / 6).saturating_sub(1);
    if title.chars().count() > max_chars {
        title = title.chars().take(max_chars).collect();
    }
    img.text(3, 5, &title, 1, INK);
    // Map pixel of a world point (y up in the world, down in the image).
    let to_px = |x: f32, y: f32| (x * s, top as f32 + (MAP_SIZE as f32 - y) * s);
    // Grid and terrain.
    for i in 0..MAP_SIZE as i32 {
        let p = i * px_per_cell as i32;
        let color = if i % 4 == 0 { GRID_MAJOR } else { GRID };
        img.fill_rect(p, top as i32, p + 1, (top + side) as i32, color, 1.0);
        img.fill_rect(
            0,
            top as i32 + p,
            side as i32,
            top as i32 + p + 1,
            color,
            1.0,
        );
    }
    for cx in 0..MAP_SIZE as i32 {
        for cy in 0..MAP_SIZE as i32 {
            if panel.terrain.blocked_cell(cx, cy) {
                let (x0, y0) = to_px(cx as f32, cy as f32 + 1.0);
                img.fill_rect(
                    x0 as i32,
                    y0 as i32,
                    (x0 + s) as i32,
                    (y0 + s) as i32,
                    BLOCKED,
                    1.0,
                );
            }
        }
    }
    // Sight circles under the units.
    if panel.sight > 0.0 {
        for u in panel
            .units
            .iter()
            .filter(|u| u.alive && u.side == Side::Ally)
        {
            let (px, py) = to_px(u.x, u.y);
            let r = panel.sight * s;
            img.fill_ring(px, py, 0.0, r, ALLY, 0.035);
            img.fill_ring(px, py, r - 1.0, r, ALLY, 0.35);
        }
    }
    // Units: ground first, air on top; dead ones as grey crosses.
    let mut order: Vec<&RenderUnit> = panel.units.iter().collect();
    order.sort_by_key(|u| (u.alive, u.air));
    let mut bars = Vec::with_capacity(order.len());
    for u in order {
        let (px, py) = to_px(u.x, u.y);
        let r = (u.radius * s).max(4.0);
        if !u.alive {
            for d in -3..=3 {
                img.blend(px as i32 + d, py as i32 + d, DEAD, 1.0);
                img.blend(px as i32 + d, py as i32 - d, DEAD, 1.0);
            }
            continue;
        }
        let color = if u.side == Side::Ally { ALLY } else { ENEMY };
        let letter_color = if u.air {
            img.fill_ring(px, py, r * 0.62, r, color, 0.9);
            color
        } else {
            img.fill_ring(px, py, 0.0, r, color, 1.0);
            img.fill_ring(px, py, r - 1.0, r, INK, 0.5);
            WHITE
        };
        let mut buf = [0u8; 4];
        let letter = kind_letter(u.kind).encode_utf8(&mut buf);
        img.text(px as i32 - 2, py as i32 - 3, letter, 1, letter_color);
        bars.push((px, py, r, u.hp_frac, u.shield_frac));
    }
    // Health (and shield) bars above the units, on top of every unit.
    for (px, py, r, hp_frac, shield_frac) in bars {
        let w = (2.0 * r).max(12.0);
        let x0 = (px - w / 2.0) as i32;
        let mut y0 = (py - r) as i32 - 5;
        let bar = |img: &mut Image, y: i32, frac: f32, fg: Rgb| {
            img.fill_rect(x0, y, x0 + w as i32, y + 3, HP_BACK, 1.0);
            img.fill_rect(x0, y, x0 + (w * frac).round() as i32, y + 3, fg, 1.0);
        };
        bar(&mut img, y0, hp_frac, HP);
        if let Some(sf) = shield_frac {
            y0 -= 4;
            bar(&mut img, y0, sf, SHIELD);
        }
    }
    // Frame.
    let (w, h) = (img.width as i32, img.height as i32);
    img.fill_rect(0, top as i32 - 1, w, top as i32, INK, 1.0);
    img.fill_rect(0, h - 1, w, h, INK, 1.0);
    img.fill_rect(0, 0, 1, h, INK, 1.0);
    img.fill_rect(w - 1, 0, w, h, INK, 1.0);
    img
}

/// Draw panels on a grid of `cols` columns with a small gap.
pub fn render_grid(panels: &[Panel<'_>], cols: usize, px_per_cell: u32) -> Image {
    let cols = cols.max(1).min(panels.len().max(1));
    let rows = panels.len().div_ceil(cols).max(1);
    let gap = 6u32;
    let pw = MAP_SIZE as u32 * px_per_cell;
    let ph = pw + title_height();
    let mut img = Image::new(
        cols as u32 * (pw + gap) + gap,
        rows as u32 * (ph + gap) + gap,
        WHITE,
    );
    for (k, p) in panels.iter().enumerate() {
        let (c, r) = ((k % cols) as u32, (k / cols) as u32);
        img.blit(
            &render_panel(p, px_per_cell),
            gap + c * (pw + gap),
            gap + r * (ph + gap),
        );
    }
    img
}

/// 5 x 7 glyph rows (bit 4 = leftmost column).
fn glyph(c: char) -> [u8; 7] {
    match c {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        ' ' => [0; 7],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '#' => [0x0A, 0x0A, 0x1F, 0x0A, 0x1F, 0x0A, 0x0A],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '[' => [0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E],
        ']' => [0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E],
        '<' => [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02],
        '>' => [0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08],
        '\'' => [0x0C, 0x04, 0x08, 0, 0, 0, 0],
        '"' => [0x0A, 0x0A, 0x0A, 0, 0, 0, 0],
        '!' => [0x04, 0x04, 0x04, 0x04, 0x04, 0, 0x04],
        '?' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0, 0x04],
        '*' => [0, 0x04, 0x15, 0x0E, 0x15, 0x04, 0],
        '&' => [0x0C, 0x12, 0x14, 0x08, 0x15, 0x12, 0x0D],
        '|' => [0x04, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        ';' => [0, 0x0C, 0x0C, 0, 0x0C, 0x04, 0x08],
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocked_cells_and_units_are_drawn() {
        let t = crate::world::MapId::O1R2VsR4.terrain();
        let p = Panel {
            terrain: &t,
            units: vec![RenderUnit {
                kind: UnitKind::Roach,
                side: Side::Enemy,
                x: 2.5,
                y: 2.5,
                radius: 0.625,
                hp_frac: 1.0,
                shield_frac: None,
                alive: true,
                air: false,
            }],
            sight: 9.0,
            title: "test".into(),
        };
        let img = render_panel(&p, 10);
        assert_eq!((img.width, img.height), (320, 320 + title_height()));
        // (16, 16) is in the pit: blocked color at its pixel center.
        let y = title_height() + (32 - 16) * 10 - 5;
        assert_eq!(img.pixel(16 * 10 + 5, y), BLOCKED);
        // The roach's center pixel is red or white (its letter).
        let c = img.pixel(25, title_height() + 295);
        assert!(c == ENEMY || c == WHITE, "{c:?}");
    }
}
