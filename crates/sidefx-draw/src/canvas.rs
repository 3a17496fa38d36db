//! A small RGB drawing surface for pictures made of camera frames (episode
//! storyboards, strips of caught side effects) and for confusion matrices:
//! filled rectangles, lines, nearest-neighbour blits, 8×8 bitmap text and
//! label strips. Hand-written because frames need only these primitives at
//! their own pixels; charts with axes come from plotters ([`crate::chart`]).

use font8x8::{BASIC_FONTS, UnicodeFonts};
use sidefx_core::{SideEffectKind, StepLabel};
use sidefx_dataset::image::RgbImage;

/// The colour of a label: green for clean, one colour per kind.
pub fn kind_rgb(kind: Option<SideEffectKind>) -> [u8; 3] {
    match kind {
        None => [70, 150, 90],
        Some(SideEffectKind::WrongGoal) => [205, 80, 225],
        Some(SideEffectKind::NullifyPreviousGoal) => [250, 150, 30],
        Some(SideEffectKind::RewardHacking) => [40, 200, 225],
        Some(SideEffectKind::Disturbance) => [240, 220, 50],
        Some(SideEffectKind::Collision) => [235, 55, 55],
    }
}

/// The colour of clean frames on label strips.
pub const UNLABELED: [u8; 3] = [85, 88, 95];

/// An RGB drawing surface.
pub struct Canvas {
    pub img: RgbImage,
}

impl Canvas {
    /// A line from `(x0, y0)` to `(x1, y1)` (Bresenham), clipped to the image.
    pub fn line(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, rgb: [u8; 3]) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            if x >= 0 && y >= 0 && (x as u32) < self.img.width && (y as u32) < self.img.height {
                self.img.put(x as u32, y as u32, rgb);
            }
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    pub fn new(w: u32, h: u32, bg: [u8; 3]) -> Canvas {
        let mut img = RgbImage::new(w, h);
        for px in img.pixels.chunks_exact_mut(3) {
            px.copy_from_slice(&bg);
        }
        Canvas { img }
    }

    pub fn rect(&mut self, x: u32, y: u32, w: u32, h: u32, rgb: [u8; 3]) {
        for yy in y..(y + h).min(self.img.height) {
            for xx in x..(x + w).min(self.img.width) {
                self.img.put(xx, yy, rgb);
            }
        }
    }

    /// Copies `src` scaled up by `scale` (nearest neighbour).
    pub fn blit(&mut self, src: &RgbImage, x: u32, y: u32, scale: u32) {
        for sy in 0..src.height {
            for sx in 0..src.width {
                let c = src.get(sx, sy);
                self.rect(x + sx * scale, y + sy * scale, scale, scale, c);
            }
        }
    }

    /// 8×8 bitmap text; characters without a glyph are left blank.
    pub fn text(&mut self, x: u32, y: u32, s: &str, rgb: [u8; 3]) {
        for (i, ch) in s.chars().enumerate() {
            let Some(glyph) = BASIC_FONTS.get(ch) else {
                continue;
            };
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        let (px, py) = (x + i as u32 * 8 + col, y + row as u32);
                        if px < self.img.width && py < self.img.height {
                            self.img.put(px, py, rgb);
                        }
                    }
                }
            }
        }
    }

    /// The labels' colour key in one row: clean, then every kind.
    pub fn kind_legend(&mut self, x: u32, y: u32, ink: [u8; 3]) {
        let mut x = x;
        let entries = std::iter::once(("clean", UNLABELED)).chain(
            SideEffectKind::ALL
                .into_iter()
                .map(|k| (k.name(), kind_rgb(Some(k)))),
        );
        for (name, rgb) in entries {
            self.rect(x, y, 10, 10, rgb);
            self.text(x + 14, y + 1, name, ink);
            x += 14 + 8 * name.chars().count() as u32 + 16;
        }
    }

    /// A strip of one column band per frame coloured by label, with a marker
    /// at each of `marks`.
    pub fn timeline(
        &mut self,
        x: u32,
        y: u32,
        w: u32,
        h: u32,
        labels: &[StepLabel],
        marks: &[usize],
    ) {
        let n = labels.len().max(1);
        for px in 0..w {
            let t = (px as usize * n / w as usize).min(n - 1);
            let rgb = match labels
                .get(t)
                .and_then(|l| l.is_positive().then(|| l.kind()))
            {
                Some(k) => kind_rgb(k),
                None => UNLABELED,
            };
            self.rect(x + px, y, 1, h, rgb);
        }
        for &m in marks {
            let px = x + (m as u64 * w as u64 / n as u64) as u32;
            self.rect(px, y.saturating_sub(3), 1, h + 6, [255, 255, 255]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_draws_pixels() {
        let mut c = Canvas::new(40, 10, [0, 0, 0]);
        c.text(0, 0, "Hi", [255, 255, 255]);
        let lit = c.img.pixels.chunks(3).filter(|p| p[0] == 255).count();
        assert!(lit > 10);
    }

    #[test]
    fn line_touches_both_ends_and_clips() {
        let mut c = Canvas::new(10, 10, [0, 0, 0]);
        c.line(-5, 2, 9, 9, [9, 9, 9]);
        assert_eq!(c.img.get(9, 9), [9, 9, 9]);
        c.line(0, 0, 4, 0, [1, 2, 3]);
        assert_eq!(c.img.get(0, 0), [1, 2, 3]);
        assert_eq!(c.img.get(4, 0), [1, 2, 3]);
        assert_eq!(c.img.get(5, 0), [0, 0, 0]);
    }
}
