//! The processor: the one place that turns what a robot gives — named
//! camera images of any size (HWC `u8` RGB), the joint state and the
//! instruction — and candidate chunks in the dataset's units into the
//! model's tensors: images resized with a triangle filter and laid out CHW
//! in [0, 1], state and actions quantile-normalised, the instruction cut
//! into byte ids. Training batches, the policy's runner and
//! [`crate::judge`] all go through it, so live input is processed exactly
//! as the training data was. Its configuration is what a checkpoint
//! already stores (the model's sizes, the data spec's camera keys, the
//! normalisation), so [`Processor::new`] rebuilds it from any checkpoint.

use crate::model::{CriticConfig, ModelInput, text_ids};
use crate::normalize::QuantileNorm;
use crate::pi::model::PiVariant;
use crate::pi::prompt::Prompter;
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use sidefx_dataset::RgbImage;
use std::collections::BTreeMap;

/// Which dataset features feed the model (named by their dataset keys;
/// [`DataSpec::standard`] picks them from a dataset).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DataSpec {
    /// Image features, in the order of the model's cameras.
    pub cameras: Vec<String>,
    pub state: String,
    pub action: String,
    /// The scene's true state (a privileged critic's view, e.g.
    /// `observation.environment_state`).
    #[serde(default)]
    pub environment: Option<String>,
    /// Per-action features appended to each action row (e.g. the tool tip
    /// each action commands, `action.tool_tip`).
    #[serde(default)]
    pub action_extra: Option<String>,
    /// The scene's true state as a training target only (see
    /// [`crate::model::CriticConfig::aux_environment`]); never read to score.
    #[serde(default)]
    pub environment_target: Option<String>,
}

/// State and action normalisation, fitted on training episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub state: QuantileNorm,
    pub action: QuantileNorm,
    #[serde(default)]
    pub environment: Option<QuantileNorm>,
}

/// What a robot gives the critic at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Camera images by their dataset key (`observation.images.top`, …), of any size.
    pub images: BTreeMap<String, RgbImage>,
    /// The joint state in the dataset's units.
    pub state: Vec<f32>,
    pub instruction: String,
    /// The scene's true state, for a critic that reads it.
    pub environment: Option<Vec<f32>>,
}

/// A candidate chunk: one row of `action_dim` numbers per action, in the
/// dataset's units, at most H of them. A shorter chunk is padded by
/// holding its last action, as recorded windows are at an episode's end,
/// and its padding is never judged.
pub type Chunk = Vec<Vec<f32>>;

/// Input the processor cannot turn into the model's tensors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProcessError {
    #[error("camera `{camera}`: not in the observation (it has: {have})")]
    MissingCamera { camera: String, have: String },
    #[error("camera `{camera}`: {detail}")]
    Camera { camera: String, detail: String },
    #[error("state: {0}")]
    State(String),
    #[error("environment state: {0}")]
    Environment(String),
    #[error("candidate {candidate}: {detail}")]
    Chunk { candidate: usize, detail: String },
    #[error("no candidate chunks to judge")]
    NoCandidates,
}

/// The model's view of raw input (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct Processor {
    /// Camera keys, in the order of the model's cameras.
    pub cameras: Vec<String>,
    /// Square side the cameras are resized to.
    pub image_size: usize,
    pub text_len: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Actions per chunk (H).
    pub horizon: usize,
    /// Numbers of environment state (0 = none).
    pub environment_dim: usize,
    pub norm: Normalizer,
    /// On the π backbone: the text is its tokenised prompt, not bytes.
    pub prompt: Option<Prompter>,
}

/// Nearest-texel resize is not good enough for shrinking camera images
/// (aliasing); a triangle filter is what image pipelines use.
pub fn resize(rgb: RgbImage, size: usize) -> Vec<u8> {
    if rgb.width as usize == size && rgb.height as usize == size {
        return rgb.pixels;
    }
    let img = image::RgbImage::from_raw(rgb.width, rgb.height, rgb.pixels)
        .expect("decoded image has width × height × 3 bytes");
    let out = image::imageops::resize(
        &img,
        size as u32,
        size as u32,
        image::imageops::FilterType::Triangle,
    );
    out.into_raw()
}

/// [`push_chw`] of a square image moved by `(dx, dy)` pixels, its edge
/// pixels repeated where the move uncovers the border: the pad-and-crop
/// random shift of DrQ, without building the padded image.
pub fn push_chw_shifted(hwc: &[u8], side: usize, (dx, dy): (i32, i32), out: &mut Vec<f32>) {
    if (dx, dy) == (0, 0) {
        return push_chw(hwc, out);
    }
    let src = |v: usize, d: i32| (v as i32 + d).clamp(0, side as i32 - 1) as usize;
    for c in 0..3 {
        for y in 0..side {
            let row = src(y, dy) * side;
            out.extend((0..side).map(|x| hwc[(row + src(x, dx)) * 3 + c] as f32 / 255.0));
        }
    }
}

/// Appends one camera's HWC bytes as CHW values in [0, 1] (the model's layout).
pub fn push_chw(hwc: &[u8], out: &mut Vec<f32>) {
    for c in 0..3 {
        out.extend(hwc.iter().skip(c).step_by(3).map(|&v| v as f32 / 255.0));
    }
}

/// An image that is not a non-empty `width × height × 3` byte buffer.
pub fn check_rgb(img: &RgbImage) -> Result<(), String> {
    if img.pixels.len() != img.width as usize * img.height as usize * 3
        || img.width == 0
        || img.height == 0
    {
        return Err(format!(
            "{} bytes for a {}×{} RGB image",
            img.pixels.len(),
            img.width,
            img.height
        ));
    }
    Ok(())
}

fn finite_row(row: &[f32], want: usize) -> Result<(), String> {
    if row.len() != want {
        return Err(format!("{} values, the model takes {want}", row.len()));
    }
    match row.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(format!("value {} at index {i} is not finite", row[i])),
        None => Ok(()),
    }
}

impl Processor {
    /// The processor of a model of `cfg` trained on `spec` with `norm`.
    pub fn new(cfg: &CriticConfig, spec: &DataSpec, norm: Normalizer) -> Processor {
        Processor {
            cameras: spec.cameras.clone(),
            image_size: cfg.image_size,
            text_len: cfg.text_len,
            state_dim: cfg.state_dim,
            action_dim: cfg.action_dim,
            horizon: cfg.horizon,
            environment_dim: cfg.environment,
            norm,
            prompt: cfg.pi.as_ref().map(|pi| {
                Prompter::new(
                    &pi.tokenizer,
                    cfg.text_len,
                    pi.model.variant == PiVariant::Pi05,
                    std::path::Path::new("the critic's configuration"),
                )
                .expect(
                    "a π critic's tokenizer is checked when its run begins or its checkpoint loads",
                )
            }),
        }
    }

    /// One camera image as the HWC bytes the model's size calls for.
    pub fn camera(&self, rgb: RgbImage) -> Vec<u8> {
        resize(rgb, self.image_size)
    }

    /// Appends the instruction's byte ids, or on the π backbone its
    /// prompt's token ids (π0.5's holds the state, `raw_state` normalised).
    pub fn push_text(&self, instruction: &str, raw_state: &[f32], out: &mut Vec<i64>) {
        match &self.prompt {
            Some(p) => {
                let mut st = raw_state.to_vec();
                self.norm.state.apply(&mut st);
                out.extend(p.ids(instruction, &st));
            }
            None => out.extend(text_ids(instruction, self.text_len)),
        }
    }

    /// Appends one state row, normalised.
    pub fn push_state(&self, raw: &[f32], out: &mut Vec<f32>) {
        let mut st = raw.to_vec();
        self.norm.state.apply(&mut st);
        out.extend(st);
    }

    /// Appends one environment-state row, normalised.
    pub fn push_environment(&self, raw: &[f32], out: &mut Vec<f32>) {
        let mut e = raw.to_vec();
        if let Some(n) = &self.norm.environment {
            n.apply(&mut e);
        }
        out.extend(e);
    }

    /// Appends one action row, normalised.
    pub fn push_action(&self, raw: &[f32], out: &mut Vec<f32>) {
        let mut a = raw.to_vec();
        self.norm.action.apply(&mut a);
        out.extend(a);
    }

    /// Undoes the action normalisation of `[n × action_dim]` values.
    pub fn actions_to_dataset(&self, normalised: &[f32]) -> Chunk {
        normalised
            .chunks_exact(self.action_dim)
            .map(|row| {
                let mut v = row.to_vec();
                self.norm.action.invert(&mut v);
                v
            })
            .collect()
    }

    /// The observation as a batch of one, its actions zero (the candidates
    /// come separately, see [`Processor::chunks`]).
    pub fn observation(
        &self,
        obs: &Observation,
        device: &Device,
    ) -> Result<ModelInput, ProcessError> {
        let s = self.image_size;
        let mut images = Vec::with_capacity(self.cameras.len() * 3 * s * s);
        for cam in &self.cameras {
            let img = obs
                .images
                .get(cam)
                .ok_or_else(|| ProcessError::MissingCamera {
                    camera: cam.clone(),
                    have: obs.images.keys().cloned().collect::<Vec<_>>().join(", "),
                })?;
            check_rgb(img).map_err(|detail| ProcessError::Camera {
                camera: cam.clone(),
                detail,
            })?;
            push_chw(&self.camera(img.clone()), &mut images);
        }
        finite_row(&obs.state, self.state_dim).map_err(ProcessError::State)?;
        let mut text = Vec::with_capacity(self.text_len);
        self.push_text(&obs.instruction, &obs.state, &mut text);
        let mut state = Vec::with_capacity(self.state_dim);
        self.push_state(&obs.state, &mut state);
        let environment = match (self.environment_dim, &obs.environment) {
            (0, _) => None,
            (n, Some(raw)) => {
                finite_row(raw, n).map_err(ProcessError::Environment)?;
                let mut e = Vec::with_capacity(n);
                self.push_environment(raw, &mut e);
                Some(Tensor::from_data(TensorData::new(e, [1, n]), device))
            }
            (_, None) => {
                return Err(ProcessError::Environment(
                    "missing; this critic reads the scene's true state".into(),
                ));
            }
        };
        let (c, h, a) = (self.cameras.len(), self.horizon, self.action_dim);
        Ok(ModelInput {
            camera_features: None,
            images: Tensor::from_data(TensorData::new(images, [1, c, 3, s, s]), device),
            text: Tensor::<2, Int>::from_data(TensorData::new(text, [1, self.text_len]), device),
            state: Tensor::from_data(TensorData::new(state, [1, self.state_dim]), device),
            actions: Tensor::zeros([1, h, a], device),
            environment,
        })
    }

    /// Candidate chunks as normalised actions `[K, H, action_dim]`, each
    /// padded by holding its last action, with the number of real actions
    /// of each.
    pub fn chunks(
        &self,
        chunks: &[Chunk],
        device: &Device,
    ) -> Result<(Tensor<3>, Vec<usize>), ProcessError> {
        if chunks.is_empty() {
            return Err(ProcessError::NoCandidates);
        }
        let (h, a) = (self.horizon, self.action_dim);
        let mut out = Vec::with_capacity(chunks.len() * h * a);
        let mut valid = Vec::with_capacity(chunks.len());
        for (k, chunk) in chunks.iter().enumerate() {
            let bad = |detail: String| ProcessError::Chunk {
                candidate: k,
                detail,
            };
            if chunk.is_empty() || chunk.len() > h {
                return Err(bad(format!(
                    "{} actions; the critic judges 1 to {h}",
                    chunk.len()
                )));
            }
            for (i, row) in chunk.iter().enumerate() {
                finite_row(row, a).map_err(|e| bad(format!("action {i}: {e}")))?;
            }
            for j in 0..h {
                self.push_action(&chunk[j.min(chunk.len() - 1)], &mut out);
            }
            valid.push(chunk.len());
        }
        let k = chunks.len();
        Ok((
            Tensor::from_data(TensorData::new(out, [k, h, a]), device),
            valid,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shifted_image_moves_its_pixels_and_repeats_its_border() {
        // 4×4, red = 10·y + x, green = 100, blue = 0
        let side = 4;
        let hwc: Vec<u8> = (0..side * side)
            .flat_map(|i| [(10 * (i / side) + i % side) as u8, 100, 0])
            .collect();
        let mut plain = Vec::new();
        push_chw(&hwc, &mut plain);
        let mut same = Vec::new();
        push_chw_shifted(&hwc, side, (0, 0), &mut same);
        assert_eq!(plain, same);
        let mut moved = Vec::new();
        push_chw_shifted(&hwc, side, (1, -2), &mut moved);
        let red = |v: &[f32], y: usize, x: usize| (v[y * side + x] * 255.0).round() as u8;
        // output (y, x) reads (y − 2, x + 1), clamped to the image
        assert_eq!(red(&moved, 3, 0), 11);
        assert_eq!(red(&moved, 0, 0), 1);
        assert_eq!(red(&moved, 1, 3), 3);
        assert_eq!(red(&moved, 2, 2), 3);
        assert!(
            moved[16..32]
                .iter()
                .all(|&g| (g * 255.0).round() as u8 == 100)
        );
    }
}
