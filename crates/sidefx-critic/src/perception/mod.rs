//! A camera encoder pretrained on the scene's true state, for the critic
//! to take frozen (`train --camera-init`).
//!
//! At the critic's 16-pixel cameras a 4 cm block is about one pixel, and a
//! stem trained from side-effect labels alone learns little about where the
//! blocks are: the privileged critic, which reads the scene's state, scores
//! far above the image critic on the same labels (`docs/critic.md`). Here
//! the convolutional stem ([`crate::stem`]) first learns, at the cameras'
//! full size, to read that state from the images — a dense target on every
//! frame, where side effects label a few — and the critic then keeps its
//! stages fixed and learns only the map from their channels to its tokens.
//!
//! # Target
//! Read from sidefx's `observation.environment_state` by its `names`
//! (`object3.x`, `zone1.red`, …): per object, whether there is one, its
//! centre, its heading as `sin 4ψ, cos 4ψ` (a block looks the same a
//! quarter turn on), its tilt, whether the suction holds it and its half
//! extents; per zone, whether there is one, its centre and half size. The
//! roles (goal, distractor) are left out: they depend on the instruction,
//! which a camera does not see. The state lists objects in the scene's
//! order, which no camera sees either, so the target gives each colour its
//! own rows — as many as the most objects (and zones) of one colour in the
//! training frames — filled in order of `x`: a row always means "the n-th
//! red block from the left", something an image shows. Each number is
//! centred on its training mean and counted in a fixed unit per field
//! (5 cm for centres); the loss is their mean squared error, an empty
//! row's numbers but its presence flag left out.
//!
//! The encoder trains on the training and validation episodes of the
//! critic's own split (same held-out count, fraction and seed), so the
//! episodes a critic is judged on are never seen by either; the critic
//! refuses an encoder that read one of its held-out episodes.

use crate::checkpoint::{self, CheckpointError, DatasetFingerprint, Kind, Sections};
use crate::data::{ChunkSet, DataError, DataSpec};
use crate::fit::{self, Checkpoints, Goal, Objective, RunState, Schedule, fit};
use crate::head::HeadKind;
use crate::model::CriticConfig;
use crate::optim::{OptimConfig, Trainer};
use crate::processor::push_chw;
use crate::split::{Split, SplitConfig, SplitError};
use crate::stem::{self, ConvStem};
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sidefx_core::{EndPolicy, Progress, WindowConfig};
use sidefx_dataset::features::ENVIRONMENT_STATE;
use sidefx_dataset::reader::Dataset;
use std::ops::Range;
use std::path::{Path, PathBuf};

mod perceived;
mod target;

pub use perceived::{Perceived, PerceivedCopy, perceive, write_perceived};
pub use target::{MATCH_EXACT, POSITION_UNIT, SIZE_UNIT, TargetLayout};

/// The encoder's file, in its run folder.
pub const FILE: &str = "encoder.sfxe";

pub const ENCODER: Kind = Kind {
    magic: b"SFXENC\0\0",
    version: 1,
    name: "camera encoder",
};

#[derive(Debug, thiserror::Error)]
pub enum PerceptionError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Split(#[from] SplitError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{root}: {detail}")]
    Target { root: PathBuf, detail: String },
    #[error("{0}")]
    Config(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Dataset(#[from] sidefx_dataset::DatasetError),
}

/// The encoder's shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderConfig {
    pub cameras: usize,
    /// Square image side the encoder reads, pixels.
    pub image_size: usize,
    /// Pixels per grid cell: the stem halves the image `log2(patch)` times.
    pub patch: usize,
    /// Width of the read-out's hidden layer.
    pub hidden: usize,
    /// What the read-out sees of the stem's grid.
    #[serde(default)]
    pub readout: Readout,
    /// Coordinate channels beside the colours ([`crate::stem::CameraStem::ConvCoords`]).
    #[serde(default)]
    pub coords: bool,
}

/// How the encoder reads its target from the stem's grid.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Readout {
    /// Every cell's token, flattened: position-specific weights per cell.
    #[default]
    Flatten,
    /// Per channel of the stages' output, where on the grid it fires (the
    /// expected cell coordinates under a softmax over the cells) and how
    /// much (its mean): a spatial soft-argmax, with few weights to learn
    /// scenes by heart.
    Keypoints,
}

impl Default for EncoderConfig {
    fn default() -> Self {
        EncoderConfig {
            cameras: 2,
            image_size: 64,
            patch: 16,
            hidden: 256,
            readout: Readout::Flatten,
            coords: false,
        }
    }
}

/// How the encoder trains.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PretrainConfig {
    /// The critic's split: the held-out episodes are never read.
    pub split: SplitConfig,
    /// Frames between the frames trained on.
    pub stride: usize,
    pub batch_size: usize,
    pub max_steps: usize,
    pub eval_every: usize,
    pub patience: usize,
    pub min_steps: usize,
    pub optim: OptimConfig,
    pub seed: u64,
    pub threads: usize,
    /// Match each colour's predicted object rows to its objects before the
    /// loss ([`TargetLayout::matched`]), as DETR matches its queries: a row
    /// then means "one of the red blocks", not "the n-th from the left",
    /// which swaps between frames when look-alikes line up.
    #[serde(default)]
    pub matching: bool,
}

impl Default for PretrainConfig {
    fn default() -> Self {
        PretrainConfig {
            split: SplitConfig::default(),
            stride: 10,
            batch_size: 32,
            max_steps: 3000,
            eval_every: 250,
            patience: 4,
            min_steps: 1000,
            optim: OptimConfig::new()
                .with_lr(1e-3)
                .with_total_steps(3000)
                .with_weight_decay(0.0),
            seed: 0,
            threads: 0,
            matching: false,
        }
    }
}

/// The stem and its read-out of the target.
#[derive(Module, Debug)]
pub struct Encoder {
    pub stem: ConvStem,
    hidden: Linear,
    out: Linear,
    /// [`Readout::Keypoints`] (a plain flag: a module's fields are modules
    /// or primitives).
    keypoints: bool,
}

/// Width of the stem's tokens inside the encoder (the critic maps the
/// stages' channels to its own width).
const TOKEN: usize = 32;

impl EncoderConfig {
    fn cells(&self) -> usize {
        (self.image_size / self.patch).pow(2)
    }

    pub fn check(&self) -> Result<(), String> {
        if !self.patch.is_power_of_two()
            || self.patch < 2
            || !self.image_size.is_multiple_of(self.patch)
            || self.cameras == 0
        {
            return Err(format!(
                "a camera encoder of {} cameras at {} px in {}-px cells: the cell must be a power of two dividing the image, and there must be a camera",
                self.cameras, self.image_size, self.patch
            ));
        }
        Ok(())
    }

    fn readout_width(&self) -> usize {
        match self.readout {
            Readout::Flatten => self.cameras * self.cells() * TOKEN,
            Readout::Keypoints => self.cameras * stem::out_channels(self.patch) * 3,
        }
    }

    pub fn init(&self, targets: usize, device: &Device) -> Encoder {
        let _hold = crate::seeding::hold();
        crate::seeding::eager(Encoder {
            keypoints: self.readout == Readout::Keypoints,
            stem: stem::init(self.patch, TOKEN, self.coords, device),
            hidden: LinearConfig::new(self.readout_width(), self.hidden).init(device),
            out: LinearConfig::new(self.hidden, targets).init(device),
        })
    }
}

impl Encoder {
    /// Standardised targets `[b, targets]` of images `[b, cams, 3, s, s]`
    /// in [0, 1].
    pub fn forward(&self, images: Tensor<5>) -> Tensor<2> {
        let [b, cams, c, h, w] = images.dims();
        let images = images.reshape([b * cams, c, h, w]);
        let seen = match self.keypoints {
            false => {
                let tokens = self.stem.forward(images);
                let [_, cells, d] = tokens.dims();
                tokens.reshape([b, cams * cells * d])
            }
            true => {
                let f = self.stem.stage_features(images);
                let [n, ch, gh, gw] = f.dims();
                let flat = f.reshape([n, ch, gh * gw]);
                let weights = softmax(flat.clone(), 2);
                let device = flat.device();
                // Cell centres in [-1, 1], row-major as the grid.
                let grid = |i: usize, across: usize| (2 * i + 1) as f32 / across as f32 - 1.0;
                let u: Vec<f32> = (0..gh * gw).map(|k| grid(k % gw, gw)).collect();
                let v: Vec<f32> = (0..gh * gw).map(|k| grid(k / gw, gh)).collect();
                let at = |c: Vec<f32>| {
                    Tensor::<3>::from_data(TensorData::new(c, [1, 1, gh * gw]), &device)
                };
                let eu = (weights.clone() * at(u)).sum_dim(2);
                let ev = (weights * at(v)).sum_dim(2);
                let mean = flat.mean_dim(2);
                Tensor::cat(vec![eu, ev, mean], 2).reshape([b, cams * ch * 3])
            }
        };
        self.out.forward(relu(self.hidden.forward(seen)))
    }
}

/// Everything a trained encoder's file holds besides its weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EncoderMeta {
    pub config: EncoderConfig,
    pub layout: TargetLayout,
    /// Per target number: its mean over the training frames and its unit.
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    pub cameras: Vec<String>,
    pub dataset: DatasetFingerprint,
    pub split: Split,
    pub train: PretrainConfig,
    pub progress: RunState,
    /// On the validation episodes, with the best weights.
    pub figures: EncoderFigures,
}

/// How well the encoder reads the scene, on the validation frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EncoderFigures {
    pub frames: usize,
    /// Mean squared error of the standardised target, each number weighted
    /// as training weighs it ([`TargetLayout::mask`]).
    pub loss: f64,
    /// Mean distance in the table's plane between each present object's
    /// centre and its prediction, cm.
    pub position_error_cm: f64,
    /// The same for an encoder that always says the training mean: what
    /// the images add.
    pub position_error_mean_cm: f64,
    /// The position error of each object row that holds an object on some
    /// frame: where the error is.
    #[serde(default)]
    pub rows: Vec<RowError>,
}

/// The position error of one row of the target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowError {
    /// Its colour (`none`: objects without one).
    pub colour: String,
    /// Its place among that colour's objects, from the left.
    pub rank: usize,
    /// Frames on which it holds an object.
    pub frames: usize,
    pub error_cm: f64,
    /// Always answering the training mean.
    pub mean_cm: f64,
}

/// A trained encoder and what it was trained on.
pub struct Loaded {
    pub meta: EncoderMeta,
    pub encoder: Encoder,
}

/// The encoder file of `path`: the file itself, or [`FILE`] in a folder.
pub fn encoder_file(path: &Path) -> PathBuf {
    match path.is_dir() {
        true => path.join(FILE),
        false => path.to_path_buf(),
    }
}

fn read(path: &Path) -> Result<(PathBuf, Vec<u8>), PerceptionError> {
    let file = encoder_file(path);
    let bytes = std::fs::read(&file).map_err(|source| PerceptionError::Io {
        path: file.clone(),
        source,
    })?;
    Ok((file, bytes))
}

fn meta_of(file: &Path, json: &[u8]) -> Result<EncoderMeta, PerceptionError> {
    Ok(
        serde_json::from_slice(json).map_err(|e| CheckpointError::Corrupt {
            path: file.to_path_buf(),
            detail: format!("meta section: {e}"),
        })?,
    )
}

/// What the encoder of `path` is, without its weights.
pub fn read_meta(path: &Path) -> Result<EncoderMeta, PerceptionError> {
    let (file, bytes) = read(path)?;
    let Sections { json, .. } = checkpoint::read_container(&file, ENCODER, &bytes)?;
    meta_of(&file, json)
}

/// The encoder of `path` (a file, or a run folder holding [`FILE`]).
pub fn load(path: &Path, device: &Device) -> Result<Loaded, PerceptionError> {
    let (file, bytes) = read(path)?;
    let Sections { json, weights, .. } = checkpoint::read_container(&file, ENCODER, &bytes)?;
    let meta = meta_of(&file, json)?;
    let init = meta.config.init(meta.layout.len(), device);
    let encoder = checkpoint::load_weights(&file, init, weights)?;
    Ok(Loaded { meta, encoder })
}

/// `cfg` on the encoder's cameras: its image size and grid, a
/// convolutional stem.
pub fn critic_config(cfg: CriticConfig, meta: &EncoderMeta) -> CriticConfig {
    let mut cfg = cfg.with_camera_grid(meta.config.image_size, meta.config.patch);
    cfg.camera_stem = match meta.config.coords {
        true => crate::stem::CameraStem::ConvCoords,
        false => crate::stem::CameraStem::Conv,
    };
    cfg
}

/// Frames the encoder reads: the images and targets at window starts.
struct Frames {
    set: ChunkSet,
    /// Standardised targets, one row per sample of `set`.
    targets: Vec<f32>,
    /// Raw targets, for the position error.
    raw: Vec<f32>,
    /// Each target number's weight in the loss ([`TargetLayout::mask`]).
    mask: Vec<f32>,
    /// What the targets were made with, for matching them to predictions.
    layout: Option<TargetLayout>,
    mean: Vec<f32>,
    std: Vec<f32>,
}

impl Frames {
    /// The frames of `episodes`, every `stride`, cameras at `image_size`.
    fn load(
        ds: &Dataset,
        spec: &DataSpec,
        image_size: usize,
        (episodes, stride, threads): (&[u64], usize, usize),
        progress: &dyn Progress,
        part: &str,
    ) -> Result<Frames, PerceptionError> {
        // The loader is the critic's: a config of the dataset's sizes.
        let mut cfg = spec.size(ds, CriticConfig::tiny(HeadKind::Flow))?;
        cfg.image_size = image_size;
        let cfg = &cfg;
        let window = WindowConfig::new(cfg.horizon, stride, EndPolicy::Pad)
            .map_err(|e| PerceptionError::Config(e.to_string()))?;
        progress.loading(part, episodes.len());
        let set = ChunkSet::load(ds, spec, cfg, window, episodes, threads, &|| {
            progress.loaded_episode()
        })?;
        Ok(Frames {
            set,
            targets: Vec::new(),
            raw: Vec::new(),
            mask: Vec::new(),
            layout: None,
            mean: Vec::new(),
            std: Vec::new(),
        })
    }

    /// The environment state at each sample's frame.
    fn states(&self) -> impl Iterator<Item = &[f32]> {
        let n = self.set.environment_dim;
        self.set.samples.iter().map(move |s| {
            let e = &self.set.episodes[s.episode];
            &e.environment[s.window.start * n..(s.window.start + 1) * n]
        })
    }

    fn with_targets(mut self, layout: &TargetLayout) -> Frames {
        let mut raw = Vec::with_capacity(self.set.samples.len() * layout.len());
        for env in self.states() {
            layout.target(env, &mut raw);
        }
        let mut mask = Vec::with_capacity(raw.len());
        for row in raw.chunks_exact(layout.len().max(1)) {
            layout.mask(row, &mut mask);
        }
        self.raw = raw;
        self.mask = mask;
        self.layout = Some(layout.clone());
        self
    }

    fn standardise(&mut self, mean: &[f32], std: &[f32]) {
        self.targets = self
            .raw
            .chunks_exact(mean.len())
            .flat_map(|row| row.iter().zip(mean).zip(std).map(|((v, m), s)| (v - m) / s))
            .collect();
        (self.mean, self.std) = (mean.to_vec(), std.to_vec());
    }

    /// Raw targets, standardised targets and their loss weights of samples
    /// `idx`: as made, or with each colour's object rows matched to `pred`
    /// (those samples' standardised predictions).
    fn targets_for(&self, idx: &[usize], pred: Option<&[f32]>) -> [Vec<f32>; 3] {
        let n = self.mean.len();
        let mut out = [
            Vec::with_capacity(idx.len() * n),
            Vec::with_capacity(idx.len() * n),
            Vec::with_capacity(idx.len() * n),
        ];
        let layout = self.layout.as_ref().expect("targets made");
        for (j, &i) in idx.iter().enumerate() {
            let raw = &self.raw[i * n..(i + 1) * n];
            let Some(pred) = pred else {
                out[0].extend_from_slice(raw);
                out[1].extend_from_slice(&self.targets[i * n..(i + 1) * n]);
                out[2].extend_from_slice(&self.mask[i * n..(i + 1) * n]);
                continue;
            };
            let p = raw_units(&pred[j * n..(j + 1) * n], &self.mean, &self.std);
            let at = out[0].len();
            layout.matched(&p, raw, &mut out[0]);
            let row = out[0][at..].to_vec();
            layout.mask(&row, &mut out[2]);
            out[1].extend(
                row.iter()
                    .zip(&self.mean)
                    .zip(&self.std)
                    .map(|((v, m), s)| (v - m) / s),
            );
        }
        out
    }

    /// Images `[b, cams, 3, s, s]` of samples `idx`.
    fn images(&self, idx: &[usize], device: &Device) -> Tensor<5> {
        let (s, cams) = (self.set.image_size, self.set.cameras);
        let mut images = Vec::with_capacity(idx.len() * cams * 3 * s * s);
        for &i in idx {
            let smp = &self.set.samples[i];
            let bytes = self.set.episodes[smp.episode]
                .image_bytes(smp.window.start)
                .expect("images are kept at every window start");
            for cam in bytes.chunks_exact(s * s * 3) {
                push_chw(cam, &mut images);
            }
        }
        Tensor::from_data(TensorData::new(images, [idx.len(), cams, 3, s, s]), device)
    }
}

/// A standardised row back in raw units (`mean`, `std` per number).
fn raw_units(row: &[f32], mean: &[f32], std: &[f32]) -> Vec<f32> {
    row.iter()
        .zip(mean)
        .zip(std)
        .map(|((v, m), s)| v * s + m)
        .collect()
}

/// Mean of each column of `rows`.
fn means(rows: &[f32], n: usize) -> Vec<f32> {
    let count = (rows.len() / n).max(1) as f64;
    let mut mean = vec![0.0f64; n];
    for row in rows.chunks_exact(n) {
        for (m, v) in mean.iter_mut().zip(row) {
            *m += *v as f64;
        }
    }
    mean.into_iter().map(|m| (m / count) as f32).collect()
}

struct EncoderObjective<'a> {
    train: &'a Frames,
    val: &'a Frames,
    targets: usize,
    tc: &'a PretrainConfig,
    autodiff: Device,
    plain: Device,
}

impl Objective for EncoderObjective<'_> {
    type Model = Encoder;
    type Draw = Vec<usize>;

    fn batch_size(&self) -> usize {
        self.tc.batch_size
    }

    fn draw(&self, step: usize) -> Vec<usize> {
        let mut rng = ChaCha8Rng::seed_from_u64(fit::step_seed(self.tc.seed, step));
        let n = self.train.set.samples.len();
        (0..self.tc.batch_size)
            .map(|_| rng.random_range(0..n))
            .collect()
    }

    fn loss(&self, model: &Encoder, draw: &Vec<usize>, part: Range<usize>) -> Tensor<1> {
        let (idx, n, device) = (&draw[part], self.targets, &self.autodiff);
        let pred = model.forward(self.train.images(idx, device));
        let host = self.tc.matching.then(|| {
            let p = pred.clone().into_data();
            p.try_to_vec::<f32>().expect("f32 predictions")
        });
        let [_, targets, mask] = self.train.targets_for(idx, host.as_deref());
        let shape = [idx.len(), n];
        let targets = Tensor::from_data(TensorData::new(targets, shape), device);
        let mask = Tensor::from_data(TensorData::new(mask, shape), device);
        ((pred - targets).powf_scalar(2.0) * mask).mean()
    }

    fn measures(&self) -> Option<(&'static str, Goal)> {
        Some(("loss", Goal::Minimise))
    }

    fn validate(&self, model: &Encoder) -> f64 {
        predict(model, self.val, self.tc.matching, &self.plain).0
    }
}

/// Validation loss, standardised predictions of every sample of `frames`,
/// and the raw targets they were judged against (matched to them where
/// `matching`).
fn predict(
    model: &Encoder,
    frames: &Frames,
    matching: bool,
    device: &Device,
) -> (f64, Vec<f32>, Vec<f32>) {
    let all: Vec<usize> = (0..frames.set.samples.len()).collect();
    let n = frames.mean.len();
    let mut out = Vec::with_capacity(all.len() * n);
    let mut raw = Vec::with_capacity(all.len() * n);
    let mut sum = 0.0;
    for idx in all.chunks(64) {
        let pred = model.forward(frames.images(idx, device));
        let pred = pred
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 predictions");
        let [r, targets, mask] = frames.targets_for(idx, matching.then_some(pred.as_slice()));
        sum += pred
            .iter()
            .zip(&targets)
            .zip(&mask)
            .map(|((p, t), m)| ((p - t) * (p - t) * m) as f64)
            .sum::<f64>();
        out.extend(pred);
        raw.extend(r);
    }
    (sum / (all.len() * n).max(1) as f64, out, raw)
}

/// Planar distance, cm, between present objects and `pred` (raw units):
/// summed and counted per object row.
fn position_errors(layout: &TargetLayout, raw: &[f32], pred: &[f32]) -> Vec<(f64, usize)> {
    let n = layout.len();
    let rows: Vec<_> = layout.object_rows().collect();
    let mut out = vec![(0.0, 0usize); rows.len()];
    for (t, p) in raw.chunks_exact(n).zip(pred.chunks_exact(n)) {
        for (o, (_, (present, x, y))) in out.iter_mut().zip(&rows) {
            if t[*present] > 0.5 {
                o.0 += ((t[*x] - p[*x]) as f64).hypot((t[*y] - p[*y]) as f64);
                o.1 += 1;
            }
        }
    }
    out
}

/// The figures of standardised predictions `pred` against raw targets.
fn figures(
    layout: &TargetLayout,
    (mean, std): (&[f32], &[f32]),
    raw: &[f32],
    pred: &[f32],
    loss: f64,
) -> EncoderFigures {
    let n = layout.len();
    let frames = raw.len() / n.max(1);
    let pred: Vec<f32> = pred
        .chunks_exact(n)
        .flat_map(|r| raw_units(r, mean, std))
        .collect();
    let errors = position_errors(layout, raw, &pred);
    let baseline = position_errors(layout, raw, &mean.repeat(frames));
    let cm = |sum: f64, count: usize| 100.0 * sum / count.max(1) as f64;
    let total = |e: &[(f64, usize)]| {
        let (s, c) = e.iter().fold((0.0, 0), |(s, c), x| (s + x.0, c + x.1));
        cm(s, c)
    };
    let rows = layout
        .object_rows()
        .zip(errors.iter().zip(&baseline))
        .filter(|(_, (e, _))| e.1 > 0)
        .map(|(((g, r), _), (e, b))| RowError {
            colour: layout.group_name(g),
            rank: r,
            frames: e.1,
            error_cm: cm(e.0, e.1),
            mean_cm: cm(b.0, b.1),
        })
        .collect();
    EncoderFigures {
        frames,
        loss,
        position_error_cm: total(&errors),
        position_error_mean_cm: total(&baseline),
        rows,
    }
}

/// The figures of the encoder of `path` on `ds`: on its validation
/// episodes when `ds` is the dataset it trained on, else on every episode,
/// frames `stride` apart; its rows matched to the objects where it trained
/// so or `matching` asks (a sorted encoder judged as a matched one is).
pub fn evaluate(
    ds: &Dataset,
    path: &Path,
    (stride, matching): (usize, bool),
    device: &Device,
    progress: &dyn Progress,
) -> Result<EncoderFigures, PerceptionError> {
    let enc = load(path, device)?;
    let meta = &enc.meta;
    let spec = cameras_of(ds, path, meta)?.with_environment_target();
    let episodes: Vec<u64> = match meta.dataset.check(ds) {
        Ok(()) => meta.split.val.clone(),
        Err(_) => (0..ds.num_episodes() as u64).collect(),
    };
    let mut frames = Frames::load(
        ds,
        &spec,
        meta.config.image_size,
        (&episodes, stride, 0),
        progress,
        "frames",
    )?
    .with_targets(&meta.layout);
    frames.standardise(&meta.mean, &meta.std);
    let matching = matching || meta.train.matching;
    let (loss, pred, raw) = predict(&enc.encoder, &frames, matching, device);
    Ok(figures(
        &meta.layout,
        (&meta.mean, &meta.std),
        &raw,
        &pred,
        loss,
    ))
}

/// The loading spec of `ds`'s cameras, which must be those the encoder of
/// `path` reads.
fn cameras_of(ds: &Dataset, path: &Path, meta: &EncoderMeta) -> Result<DataSpec, PerceptionError> {
    let spec = DataSpec::standard(ds, meta.config.cameras)?;
    if spec.cameras != meta.cameras {
        return Err(PerceptionError::Config(format!(
            "{}: the encoder reads cameras {:?}, {} has {:?}",
            encoder_file(path).display(),
            meta.cameras,
            ds.root().display(),
            spec.cameras
        )));
    }
    Ok(spec)
}

/// The best encoder so far, kept in memory: the file is written once, with
/// its figures, when training ends.
struct KeepBest(Option<Encoder>);

impl Checkpoints<Encoder> for KeepBest {
    type Error = std::convert::Infallible;
    fn best(&mut self, model: &Encoder, _: &RunState) -> Result<(), Self::Error> {
        self.0 = Some(model.clone());
        Ok(())
    }
    fn last(
        &mut self,
        _: &Encoder,
        _: Option<&Encoder>,
        _: &Trainer,
        _: &RunState,
    ) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// What a pretraining run did.
#[derive(Debug, Clone, Serialize)]
pub struct PretrainSummary {
    pub file: PathBuf,
    pub steps: usize,
    pub best_step: usize,
    pub train_frames: usize,
    pub targets: usize,
    pub figures: EncoderFigures,
    pub seconds: f64,
}

/// Trains an encoder of `cfg` on `ds`'s cameras against its environment
/// state and writes it to `out/encoder.sfxe`.
pub fn pretrain(
    ds: &Dataset,
    mut cfg: EncoderConfig,
    tc: PretrainConfig,
    out: &Path,
    device: &Device,
    progress: &dyn Progress,
) -> Result<PretrainSummary, PerceptionError> {
    let started = std::time::Instant::now();
    let root = ds.root().to_path_buf();
    let feature = ds
        .features()
        .get(ENVIRONMENT_STATE)
        .ok_or_else(|| PerceptionError::Target {
            root: root.clone(),
            detail: format!(
                "no `{ENVIRONMENT_STATE}` feature: the camera encoder learns to read the scene's true state (`sidefx sim generate --environment-state`); without it a critic trains its own stem"
            ),
        })?;
    let layout =
        TargetLayout::from_names(&feature.names).map_err(|detail| PerceptionError::Target {
            root: root.clone(),
            detail: format!("feature `{ENVIRONMENT_STATE}`: {detail}"),
        })?;
    if layout.slot * (layout.objects.len() + layout.zones.len()) != feature.numel() {
        return Err(PerceptionError::Target {
            root,
            detail: format!(
                "feature `{ENVIRONMENT_STATE}`: {} numbers, its names cover {}",
                feature.numel(),
                layout.slot * (layout.objects.len() + layout.zones.len())
            ),
        });
    }
    let spec = DataSpec::standard(ds, cfg.cameras)?.with_environment_target();
    cfg.cameras = spec.cameras.len();
    cfg.check().map_err(PerceptionError::Config)?;
    let split = tc.split.split(ds.num_episodes())?;
    let train = Frames::load(
        ds,
        &spec,
        cfg.image_size,
        (&split.train, tc.stride, tc.threads),
        progress,
        "training",
    )?;
    let val = Frames::load(
        ds,
        &spec,
        cfg.image_size,
        (&split.val, tc.stride, tc.threads),
        progress,
        "validation",
    )?;
    let layout = layout.fitted_to(train.states());
    let (mut train, mut val) = (train.with_targets(&layout), val.with_targets(&layout));
    let n = layout.len();
    let (mean, std) = (means(&train.raw, n), layout.scales());
    train.standardise(&mean, &std);
    val.standardise(&mean, &std);
    let ad = device.clone().autodiff();
    let model =
        crate::seeding::seeded(&ad, tc.seed, || checkpoint::number_params(cfg.init(n, &ad)));
    let objective = EncoderObjective {
        train: &train,
        val: &val,
        targets: n,
        tc: &tc,
        autodiff: ad.clone(),
        plain: device.clone(),
    };
    let schedule = Schedule {
        max_steps: tc.max_steps,
        eval_every: tc.eval_every,
        patience: tc.patience,
        min_steps: tc.min_steps,
        threads: tc.threads,
        ema: 0.0,
    };
    let mut trainer = Trainer::new(tc.optim.clone());
    let mut best = KeepBest(None);
    let fitted = match fit(
        &objective,
        model,
        None,
        &mut trainer,
        RunState::new(Goal::Minimise),
        &schedule,
        &mut best,
        &ad,
        progress,
    ) {
        Ok(f) => f,
        Err(never) => match never {},
    };
    let encoder = best.0.unwrap_or_else(|| fitted.model.valid());
    let encoder = checkpoint::number_params(encoder);
    let (loss, pred, raw) = predict(&encoder, &val, tc.matching, device);
    let figures = figures(&layout, (&mean, &std), &raw, &pred, loss);
    let meta = EncoderMeta {
        config: cfg,
        layout,
        mean,
        std,
        cameras: spec.cameras.clone(),
        dataset: DatasetFingerprint::of(ds),
        split,
        train: tc,
        progress: fitted.state,
        figures: figures.clone(),
    };
    std::fs::create_dir_all(out).map_err(|source| PerceptionError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let file = out.join(FILE);
    let json =
        serde_json::to_vec_pretty(&meta).map_err(|e| PerceptionError::Config(e.to_string()))?;
    let weights = checkpoint::weights_of(&file, &encoder)?;
    checkpoint::write_container(&file, ENCODER, &json, &weights, &[])?;
    Ok(PretrainSummary {
        file,
        steps: meta.progress.step,
        best_step: meta.progress.best_step,
        train_frames: train.set.samples.len(),
        targets: n,
        figures,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Why the critic of `cfg`, split `split`, on `ds` cannot take `enc`'s
/// stem: another size or cameras, or an encoder pretrained on `ds` that
/// saw one of the critic's held-out episodes. (An encoder pretrained on
/// another dataset saw none of `ds`'s episodes.)
pub fn check_for_critic(
    enc: &EncoderMeta,
    file: &Path,
    (cfg, cameras): (&CriticConfig, &[String]),
    ds: &Dataset,
    split: &Split,
) -> Result<(), String> {
    let f = file.display();
    if !cfg.camera_stem.is_conv() {
        return Err(format!(
            "{f}: a camera encoder is a convolutional stem; pass --camera-stem conv"
        ));
    }
    if (cfg.image_size, cfg.patch) != (enc.config.image_size, enc.config.patch) {
        return Err(format!(
            "{f}: the encoder reads {} px in {}-px cells, the critic {} px in {}-px patches (--image-size {} --patch {})",
            enc.config.image_size,
            enc.config.patch,
            cfg.image_size,
            cfg.patch,
            enc.config.image_size,
            enc.config.patch
        ));
    }
    if cameras != enc.cameras.as_slice() {
        return Err(format!(
            "{f}: the encoder read cameras {:?}, the critic reads {:?}",
            enc.cameras, cameras
        ));
    }
    if enc.dataset.check(ds).is_err() {
        return Ok(());
    }
    let seen = enc.split.train.iter().chain(&enc.split.val);
    if let Some(e) = seen.into_iter().find(|e| split.test.contains(e)) {
        return Err(format!(
            "{f}: the encoder trained on episode {e}, which the critic holds out; pretrain it with the critic's split (--held-out, --val-fraction, --split-seed)"
        ));
    }
    Ok(())
}
