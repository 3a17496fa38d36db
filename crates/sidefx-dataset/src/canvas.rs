//! A small RGB drawing surface for pictures a person looks at (episode
//! storyboards, score timelines, confusion matrices): filled rectangles,
//! lines, nearest-neighbour blits and 8×8 bitmap text. Hand-written because
//! the pictures need only these few primitives and must be bit-identical run
//! to run; a plotting crate would bring fonts and a rasterizer for nothing.

use crate::image::RgbImage;
use font8x8::{BASIC_FONTS, UnicodeFonts};
use sidefx_core::{SideEffectKind, StepLabel};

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

    /// Per-frame scores in [0, 1] against labels: a `w × h` panel with one
    /// line per series (score, colour), the threshold 0.5 dotted, labeled
    /// frames shaded, and a `band`-high label strip under it.
    #[allow(clippy::too_many_arguments)]
    pub fn score_plot(
        &mut self,
        x: u32,
        y: u32,
        w: u32,
        h: u32,
        band: u32,
        labels: &[StepLabel],
        series: &[(&[f32], [u8; 3])],
    ) {
        let n = labels.len().max(1);
        let frame = |px: u32| (px as usize * n / w.max(1) as usize).min(n - 1);
        self.rect(x, y, w, h, [34, 37, 44]);
        for px in 0..w {
            if labels.get(frame(px)).is_some_and(|l| l.is_positive()) {
                self.rect(x + px, y, 1, h, [60, 44, 48]);
            }
        }
        self.timeline(x, y + h + 2, w, band, labels, &[]);
        let ypos = |s: f32| y as i64 + ((1.0 - s.clamp(0.0, 1.0)) * (h - 1) as f32) as i64;
        for px in (0..w).step_by(4) {
            self.rect(x + px, ypos(0.5) as u32, 2, 1, [150, 152, 160]);
        }
        for (scores, rgb) in series {
            let mut prev: Option<(i64, i64)> = None;
            for px in 0..w {
                let p = (
                    (x + px) as i64,
                    ypos(scores.get(frame(px)).copied().unwrap_or(0.0)),
                );
                if let Some(q) = prev {
                    self.line(q.0, q.1, p.0, p.1, *rgb);
                }
                prev = Some(p);
            }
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
    fn score_plot_draws_each_series_at_its_height_over_the_labels() {
        let labels = [
            StepLabel::CLEAN,
            StepLabel::positive(SideEffectKind::Collision),
        ];
        let (hi, lo) = ([255, 0, 0], [0, 0, 255]);
        let mut c = Canvas::new(20, 20, [0, 0, 0]);
        c.score_plot(
            0,
            0,
            20,
            11,
            4,
            &labels,
            &[(&[1.0, 1.0], hi), (&[0.0, 0.0], lo)],
        );
        assert_eq!(c.img.get(5, 0), hi, "score 1 on the top row");
        assert_eq!(c.img.get(5, 10), lo, "score 0 on the bottom row");
        assert_eq!(c.img.get(2, 14), UNLABELED, "a clean frame's strip");
        assert_eq!(
            c.img.get(15, 14),
            kind_rgb(Some(SideEffectKind::Collision)),
            "a labeled frame's strip has its kind's colour"
        );
        assert_eq!(c.img.get(15, 3), [60, 44, 48], "a labeled frame is shaded");
        assert_eq!(c.img.get(2, 3), [34, 37, 44], "a clean frame is not");
    }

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
