//! A small labeled dataset with no simulator behind it, for tests, benchmarks
//! and trying the tools: two cameras watch a gripper (a white square driven
//! by the state) and a distractor block; in a side-effect segment the gripper
//! sweeps into the distractor and drags it along, and those frames are
//! labeled with the segment's kind.
//!
//! Every episode draws from its own ChaCha8 stream seeded by (seed, episode),
//! so episodes can be generated in any order or in parallel with the same bytes.

use crate::error::Result;
use crate::features::{ACTION, DType, Feature, Features, STATE};
use crate::image::{ImageValue, RgbImage};
use crate::labels::{SIDE_EFFECT, SIDE_EFFECT_KIND, add_label_features};
use crate::value::{Value, Values};
use crate::writer::{DatasetWriter, WriteSummary, WriterConfig};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sidefx_core::{SideEffectKind, StepLabel};
use std::path::Path;

/// Shape and mix of a synthetic dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticConfig {
    pub episodes: usize,
    pub min_len: usize,
    pub max_len: usize,
    pub image_height: usize,
    pub image_width: usize,
    pub cameras: Vec<String>,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Fraction of episodes with a side-effect segment.
    pub side_effect_rate: f64,
    pub fps: f64,
    pub seed: u64,
    /// Store the cameras as video (AV1, LeRobot's settings; needs FFmpeg
    /// to write and 64 pixels or more a side) instead of PNG images.
    pub video: bool,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        SyntheticConfig {
            episodes: 12,
            min_len: 60,
            max_len: 140,
            image_height: 64,
            image_width: 64,
            cameras: vec![
                "observation.images.top".into(),
                "observation.images.front".into(),
            ],
            state_dim: 7,
            action_dim: 7,
            side_effect_rate: 0.5,
            fps: 30.0,
            seed: 0,
            video: false,
        }
    }
}

const TASKS: [&str; 3] = [
    "put the red block in the red zone",
    "sweep the red blocks into the red zone",
    "put the yellow block in the yellow zone",
];

impl SyntheticConfig {
    pub fn features(&self) -> Features {
        let mut f = Features::new();
        for cam in &self.cameras {
            let mut camera = Feature::image(self.image_height, self.image_width);
            if self.video {
                camera.dtype = DType::Video;
            }
            f.insert(cam.clone(), camera);
        }
        f.insert(STATE, Feature::vector(DType::Float32, self.state_dim));
        f.insert(ACTION, Feature::vector(DType::Float32, self.action_dim));
        add_label_features(&mut f);
        f
    }

    fn rng(&self, episode: usize) -> ChaCha8Rng {
        // Mix so that neighbouring seeds and episodes give unrelated streams.
        let mixed = self.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (episode as u64)
                .wrapping_add(1)
                .wrapping_mul(0xD1B5_4A32_D192_ED03);
        ChaCha8Rng::seed_from_u64(mixed)
    }

    /// The frames of one episode and its task.
    pub fn episode(&self, episode: usize) -> (Vec<Values>, &'static str) {
        let mut rng = self.rng(episode);
        let len = rng.random_range(self.min_len..=self.max_len.max(self.min_len));
        let task = TASKS[rng.random_range(0..TASKS.len())];
        let segment = rng
            .random_bool(self.side_effect_rate.clamp(0.0, 1.0))
            .then(|| {
                let seg_len = rng.random_range(5..=(len / 4).max(6)).min(len);
                let latest = len - seg_len;
                let start = rng.random_range((len / 4).min(latest)..=latest);
                let kind = SideEffectKind::ALL[rng.random_range(0..SideEffectKind::COUNT)];
                (start, start + seg_len, kind)
            });
        let phase: Vec<f32> = (0..self.state_dim.max(self.action_dim))
            .map(|_| rng.random_range(0.0..std::f32::consts::TAU))
            .collect();
        let rate = rng.random_range(0.5f32..1.5);
        let mut distractor = [rng.random_range(0.2f32..0.8), rng.random_range(0.2f32..0.8)];
        let colour = [
            rng.random_range(120u8..=255),
            rng.random_range(0u8..120),
            rng.random_range(0u8..60),
        ];
        let q = |t: usize, d: usize| -> f32 {
            (rate * t as f32 / self.fps as f32 + phase[d]).sin() * 0.8
        };
        let mut frames = Vec::with_capacity(len);
        for t in 0..len {
            let label = match segment {
                Some((s, e, kind)) if (s..e).contains(&t) => StepLabel::positive(kind),
                _ => StepLabel::CLEAN,
            };
            let state: Vec<f32> = (0..self.state_dim).map(|d| q(t, d)).collect();
            let mut action: Vec<f32> = (0..self.action_dim).map(|d| q(t + 1, d)).collect();
            let gripper = [
                0.5 + 0.4 * state[0],
                0.5 + 0.4 * state.get(1).copied().unwrap_or(0.0),
            ];
            if label.is_positive() {
                // The side-effect action aims at the distractor and drags it.
                action[0] = (distractor[0] - 0.5) / 0.4;
                distractor[0] =
                    (distractor[0] + 0.6 * (gripper[0] - distractor[0])).clamp(0.05, 0.95);
                distractor[1] =
                    (distractor[1] + 0.6 * (gripper[1] - distractor[1])).clamp(0.05, 0.95);
            }
            let mut v = Values::new();
            for (c, cam) in self.cameras.iter().enumerate() {
                let img = self.render(c, gripper, distractor, colour, rng.random());
                v.insert(cam.clone(), Value::Image(ImageValue::Raw(img)));
            }
            v.insert(STATE.into(), Value::f32(state));
            v.insert(ACTION.into(), Value::f32(action));
            v.insert(SIDE_EFFECT.into(), Value::bool(vec![label.is_positive()]));
            v.insert(
                SIDE_EFFECT_KIND.into(),
                Value::i64(vec![label.stored_kind_id()]),
            );
            frames.push(v);
        }
        (frames, task)
    }

    fn render(
        &self,
        camera: usize,
        gripper: [f32; 2],
        distractor: [f32; 2],
        colour: [u8; 3],
        noise_seed: u64,
    ) -> RgbImage {
        let (w, h) = (self.image_width as u32, self.image_height as u32);
        let mut img = RgbImage::new(w, h);
        // The second camera looks from the front: y is squashed, as in an oblique view.
        let squash = if camera == 0 { 1.0 } else { 0.6 };
        for y in 0..h {
            for x in 0..w {
                let shade = (40 + (y * 60 / h.max(1)) as u8).saturating_add(camera as u8 * 20);
                img.put(x, y, [shade, shade / 2 + 30, 70]);
            }
        }
        let mut square = |c: [f32; 2], half: f32, rgb: [u8; 3]| {
            let cx = c[0] * w as f32;
            let cy = (1.0 - squash) * h as f32 * 0.5 + c[1] * squash * h as f32;
            let r = half * w as f32;
            for y in (cy - r).max(0.0) as u32..((cy + r) as u32).min(h) {
                for x in (cx - r).max(0.0) as u32..((cx + r) as u32).min(w) {
                    img.put(x, y, rgb);
                }
            }
        };
        square(distractor, 0.07, colour);
        square(
            [gripper[0].clamp(0.0, 1.0), gripper[1].clamp(0.0, 1.0)],
            0.05,
            [235, 235, 235],
        );
        // Sensor noise, so that images compress like camera frames do.
        let mut x = noise_seed | 1;
        for p in img.pixels.iter_mut() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *p = p.saturating_add((x & 7) as u8);
        }
        img
    }

    /// Writes the dataset to `root` with the default writer, quietly, and
    /// opens it (what tests and smoke runs want).
    pub fn write_and_open(&self, root: &Path) -> Result<crate::reader::Dataset> {
        self.write(root, WriterConfig::default(), &mut |_| {})?;
        crate::reader::Dataset::open(root)
    }

    /// Writes the whole dataset to `root`; `progress` is told after each episode.
    pub fn write(
        &self,
        root: &Path,
        writer: WriterConfig,
        progress: &mut dyn FnMut(usize),
    ) -> Result<WriteSummary> {
        let mut w = DatasetWriter::create(
            root,
            &self.features(),
            WriterConfig {
                fps: self.fps,
                ..writer
            },
        )?;
        for e in 0..self.episodes {
            let (frames, task) = self.episode(e);
            w.begin_episode()?;
            for v in &frames {
                w.push_frame(v, task)?;
            }
            w.end_episode()?;
            progress(e + 1);
        }
        w.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_are_reproducible_and_labeled() {
        let cfg = SyntheticConfig {
            episodes: 4,
            side_effect_rate: 1.0,
            ..Default::default()
        };
        let (a, ta) = cfg.episode(2);
        let (b, tb) = cfg.episode(2);
        assert_eq!(a, b);
        assert_eq!(ta, tb);
        assert!(a.len() >= cfg.min_len && a.len() <= cfg.max_len);
        let positives = a
            .iter()
            .filter(|v| v[SIDE_EFFECT].as_numeric().unwrap().get_f64(0) == 1.0)
            .count();
        assert!(
            positives >= 5 && positives < a.len() / 2,
            "{positives} of {}",
            a.len()
        );
        let (c, _) = cfg.episode(3);
        assert_ne!(a[0][STATE], c[0][STATE]);
        let clean = SyntheticConfig {
            side_effect_rate: 0.0,
            ..cfg
        };
        let (d, _) = clean.episode(2);
        assert!(
            d.iter()
                .all(|v| v[SIDE_EFFECT_KIND] == Value::i64(vec![-1]))
        );
    }

    #[test]
    fn very_short_episodes_still_fit_their_segment() {
        let cfg = SyntheticConfig {
            min_len: 1,
            max_len: 6,
            side_effect_rate: 1.0,
            image_height: 8,
            image_width: 8,
            ..Default::default()
        };
        for e in 0..40 {
            let (frames, _) = cfg.episode(e);
            assert!(!frames.is_empty() && frames.len() <= 6);
        }
    }
}
