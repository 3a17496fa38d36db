//! The scene's state as an encoder reads it from a dataset's cameras, and a
//! copy of the dataset that holds it.

use super::{Frames, Loaded, PerceptionError, cameras_of, load, raw_units, read_meta};
use crate::processor::{check_rgb, push_chw, resize};
use burn::tensor::Device;
use serde::Serialize;
use sidefx_core::Progress;
use sidefx_dataset::RgbImage;
use sidefx_dataset::features::ENVIRONMENT_STATE;
use sidefx_dataset::reader::Dataset;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The scene's state as an encoder reads it from a dataset's cameras, in
/// the slot layout of the dataset the encoder was trained on.
#[derive(Debug, Clone, PartialEq)]
pub struct Perceived {
    /// Numbers per state.
    pub width: usize,
    /// The frames read, in episode and frame order.
    pub frames: Vec<(u64, usize)>,
    /// `frames.len() × width`.
    pub states: Vec<f32>,
}

impl Perceived {
    /// The state read at `frame` of `episode`, or at the last frame read
    /// before it; `None` before the episode's first.
    pub fn at(&self, episode: u64, frame: usize) -> Option<&[f32]> {
        let i = self.frames.partition_point(|&k| k <= (episode, frame));
        let &(e, _) = self.frames.get(i.checked_sub(1)?)?;
        (e == episode).then(|| &self.states[(i - 1) * self.width..i * self.width])
    }
}

/// What the encoder of `path` reads of every episode of `ds`, frames
/// `stride` apart from each episode's first. Needs the cameras and the
/// labels the critic's loader reads, not the environment state.
pub fn perceive(
    ds: &Dataset,
    path: &Path,
    (stride, threads): (usize, usize),
    device: &Device,
    progress: &dyn Progress,
) -> Result<Perceived, PerceptionError> {
    let enc = load(path, device)?;
    let meta = &enc.meta;
    let spec = cameras_of(ds, path, meta)?;
    let episodes: Vec<u64> = (0..ds.num_episodes() as u64).collect();
    let frames = Frames::load(
        ds,
        &spec,
        meta.config.image_size,
        (&episodes, stride, threads),
        progress,
        "frames",
    )?;
    let width = meta.layout.state_len();
    let samples = &frames.set.samples;
    let mut out = Perceived {
        width,
        frames: Vec::with_capacity(samples.len()),
        states: Vec::with_capacity(samples.len() * width),
    };
    let all: Vec<usize> = (0..samples.len()).collect();
    for idx in all.chunks(64) {
        enc.states_of(frames.images(idx, device), &mut out.states);
        out.frames.extend(idx.iter().map(|&i| {
            let s = &samples[i];
            (frames.set.episodes[s.episode].index, s.window.start)
        }));
    }
    Ok(out)
}

impl Loaded {
    /// Appends the state read from each of `images` `[b, cams, 3, s, s]`.
    fn states_of(&self, images: burn::tensor::Tensor<5>, out: &mut Vec<f32>) {
        let meta = &self.meta;
        let pred = self
            .encoder
            .forward(images)
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32 predictions");
        for row in pred.chunks_exact(meta.layout.len()) {
            let raw = raw_units(row, &meta.mean, &meta.std);
            meta.layout.state_of(&raw, out);
        }
    }

    /// The scene's state read from one moment's cameras, as [`perceive`]
    /// reads a recorded frame: `images` by the dataset keys the encoder
    /// was trained on, of any size (resized as the datasets' frames are).
    /// What a privileged critic trained on a [`write_perceived`] copy reads
    /// where a robot has no true state.
    pub fn read(
        &self,
        images: &BTreeMap<String, RgbImage>,
        device: &Device,
    ) -> Result<Vec<f32>, PerceptionError> {
        let s = self.meta.config.image_size;
        let mut values = Vec::with_capacity(self.meta.cameras.len() * 3 * s * s);
        for cam in &self.meta.cameras {
            let img = images.get(cam).ok_or_else(|| {
                PerceptionError::Config(format!(
                    "the camera encoder reads camera `{cam}`; the observation has {}",
                    match images.is_empty() {
                        true => "no cameras".to_string(),
                        false => images.keys().cloned().collect::<Vec<_>>().join(", "),
                    }
                ))
            })?;
            check_rgb(img).map_err(|e| PerceptionError::Config(format!("camera `{cam}`: {e}")))?;
            push_chw(&resize(img.clone(), s), &mut values);
        }
        let cams = self.meta.cameras.len();
        let images = burn::tensor::Tensor::from_data(
            burn::tensor::TensorData::new(values, [1, cams, 3, s, s]),
            device,
        );
        let mut out = Vec::with_capacity(self.meta.layout.state_len());
        self.states_of(images, &mut out);
        Ok(out)
    }
}

/// What [`write_perceived`] wrote.
#[derive(Debug, Clone, Serialize)]
pub struct PerceivedCopy {
    pub out: PathBuf,
    pub episodes: usize,
    /// Frames the encoder read (the others hold the last read state).
    pub frames_read: usize,
    pub data_files: u64,
    pub seconds: f64,
}

/// Writes `out`, a copy of `ds` whose `observation.environment_state` is
/// what the encoder of `path` reads from its cameras ([`perceive`]): every
/// `stride` frames, each frame between holding the last state read. A
/// privileged critic trained on the copy (`train --privileged`) reads the
/// scene as the cameras show it, through a perception trained on dense
/// state rather than on side-effect labels. `ds` must declare the feature
/// in the encoder's layout; everything else is carried over.
pub fn write_perceived(
    ds: &Dataset,
    path: &Path,
    (stride, threads): (usize, usize),
    (out, overwrite): (&Path, bool),
    device: &Device,
    progress: &dyn Progress,
) -> Result<PerceivedCopy, PerceptionError> {
    let started = std::time::Instant::now();
    let width = read_meta(path)?.layout.state_len();
    let declared = ds.features().get(ENVIRONMENT_STATE).map(|f| f.numel());
    if declared != Some(width) {
        return Err(PerceptionError::Target {
            root: ds.root().to_path_buf(),
            detail: format!(
                "the perceived state takes a `{ENVIRONMENT_STATE}` feature of {width} numbers (the layout of the encoder's dataset); this one has {}",
                declared.map_or("none".to_string(), |n| n.to_string())
            ),
        });
    }
    let seen = perceive(ds, path, (stride, threads), device, progress)?;
    let mut values = Vec::with_capacity(ds.num_episodes());
    for ep in ds.episodes() {
        let mut v = Vec::with_capacity(ep.length as usize * width);
        for f in 0..ep.length as usize {
            let state = seen
                .at(ep.index, f)
                .ok_or_else(|| PerceptionError::Target {
                    root: ds.root().to_path_buf(),
                    detail: format!("episode {}: no frame read before frame {f}", ep.index),
                })?;
            v.extend_from_slice(state);
        }
        values.push(sidefx_dataset::NumericVec::Float32(v));
    }
    let copied =
        sidefx_dataset::rewrite::replace_feature(ds, ENVIRONMENT_STATE, values, out, overwrite)?;
    Ok(PerceivedCopy {
        out: out.to_path_buf(),
        episodes: ds.num_episodes(),
        frames_read: seen.frames.len(),
        data_files: copied.data_files,
        seconds: started.elapsed().as_secs_f64(),
    })
}
