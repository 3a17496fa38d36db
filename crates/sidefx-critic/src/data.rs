//! Critic samples from a LeRobot dataset: every chunk window of the chosen
//! episodes, with the camera images at the window's first frame, the robot
//! state there, the instruction of that frame, the next `H` actions and
//! their per-step labels.
//!
//! Only the images at window starts are decoded and kept (as bytes at the
//! critic's resolution), so 300 simulated episodes fit in a few hundred
//! megabytes at a start stride of 5. Positions of a window past the
//! episode's end repeat the last action (what a robot holding still would
//! do), are masked out of the loss and are never labeled positive.

use crate::model::{CriticConfig, ModelInput};
use crate::normalize::{NormError, QuantileNorm};
pub use crate::processor::{Normalizer, resize};
use crate::processor::{Processor, push_chw};
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use sidefx_core::{ChunkLabel, ChunkWindow, StepLabel, WindowConfig};
use sidefx_dataset::features::{ACTION, DType, STATE};
use sidefx_dataset::reader::{Columns, Dataset};
use sidefx_dataset::{DatasetError, Location};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

pub use crate::processor::DataSpec;

/// A dataset the critic cannot use, or a frame it cannot read.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{root}: {detail}")]
    Unusable { root: PathBuf, detail: String },
    #[error("{root}: feature `{field}`: {detail}")]
    Feature {
        root: PathBuf,
        field: String,
        detail: String,
    },
    #[error("{at}: {detail}")]
    Frame { at: Location, detail: String },
    #[error("fitting the normalisation of `{field}` on the training episodes: {source}")]
    Norm {
        field: String,
        #[source]
        source: NormError,
    },
}

impl DataSpec {
    /// The standard LeRobot names: `observation.state`, `action`, and the
    /// first `cameras` image features in the order `info.json` lists them.
    pub fn standard(ds: &Dataset, cameras: usize) -> Result<DataSpec, DataError> {
        let keys: Vec<String> = ds
            .features()
            .image_keys()
            .into_iter()
            .map(String::from)
            .collect();
        if keys.len() < cameras {
            return Err(DataError::Unusable {
                root: ds.root().to_path_buf(),
                detail: format!(
                    "the critic takes {cameras} cameras; the dataset has {} ({})",
                    keys.len(),
                    keys.join(", ")
                ),
            });
        }
        Ok(DataSpec {
            cameras: keys[..cameras].to_vec(),
            state: STATE.to_string(),
            action: ACTION.to_string(),
        })
    }

    /// `cfg` with the state and action sizes of the dataset's standard
    /// features (`observation.state`, `action`), so a preset fits any robot.
    pub fn sized_for(ds: &Dataset, mut cfg: CriticConfig) -> CriticConfig {
        if let Some(f) = ds.features().get(STATE) {
            cfg.state_dim = f.numel();
        }
        if let Some(f) = ds.features().get(ACTION) {
            cfg.action_dim = f.numel();
        }
        cfg
    }

    /// Checks that the dataset has these features with the sizes of `cfg`
    /// and per-step labels.
    pub fn check(&self, ds: &Dataset, cfg: &CriticConfig) -> Result<(), DataError> {
        let root = ds.root().to_path_buf();
        let feature = |field: &str, detail: String| DataError::Feature {
            root: root.clone(),
            field: field.to_string(),
            detail,
        };
        if !ds.has_labels() {
            return Err(DataError::Unusable {
                root: root.clone(),
                detail:
                    "no `side_effect` labels; the critic trains and is judged on per-step labels"
                        .into(),
            });
        }
        if self.cameras.len() != cfg.cameras {
            return Err(DataError::Unusable {
                root: root.clone(),
                detail: format!(
                    "{} cameras named, the critic takes {}",
                    self.cameras.len(),
                    cfg.cameras
                ),
            });
        }
        for (name, want) in [(&self.state, cfg.state_dim), (&self.action, cfg.action_dim)] {
            let f = ds
                .features()
                .get(name)
                .ok_or_else(|| feature(name, "missing".into()))?;
            if !f.dtype.is_numeric() || f.numel() != want {
                return Err(feature(
                    name,
                    format!(
                        "{} of shape {:?}; the critic takes {want} numbers",
                        f.dtype.as_str(),
                        f.shape
                    ),
                ));
            }
        }
        for cam in &self.cameras {
            let f = ds
                .features()
                .get(cam)
                .ok_or_else(|| feature(cam, "missing".into()))?;
            match f.dtype {
                DType::Image => {}
                DType::Video => {
                    return Err(feature(
                        cam,
                        "a video feature; sidefx decodes image features only (export the frames as images)"
                            .into(),
                    ));
                }
                _ => {
                    return Err(feature(
                        cam,
                        format!("{} is not an image", f.dtype.as_str()),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// One episode in memory: everything but the images at every frame.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    pub index: u64,
    pub len: usize,
    /// `len × state_dim`, as recorded.
    pub state: Vec<f32>,
    /// `len × action_dim`, as recorded.
    pub actions: Vec<f32>,
    /// Task index of every frame.
    pub tasks: Vec<u64>,
    pub labels: Vec<StepLabel>,
    /// Camera bytes at window starts: `cameras × size × size × 3`.
    images: BTreeMap<usize, Vec<u8>>,
}

/// One chunk window of one episode with its labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Position in [`ChunkSet::episodes`].
    pub episode: usize,
    pub window: ChunkWindow,
    pub label: ChunkLabel,
}

/// The chunk windows of a set of episodes.
#[derive(Debug, Clone)]
pub struct ChunkSet {
    pub episodes: Vec<EpisodeData>,
    pub samples: Vec<Sample>,
    pub tasks: Vec<String>,
    pub window: WindowConfig,
    pub image_size: usize,
    pub cameras: usize,
    pub state_dim: usize,
    pub action_dim: usize,
}

fn numbers(
    frame: &sidefx_dataset::Frame,
    name: &str,
    want: usize,
    out: &mut Vec<f32>,
) -> Result<(), DataError> {
    let at = || {
        Location::episode(frame.episode_index)
            .with_frame(frame.frame_index)
            .with_field(name)
    };
    let v = frame
        .get(name)
        .and_then(|v| v.as_numeric())
        .ok_or_else(|| DataError::Frame {
            at: at(),
            detail: "missing or not numeric".into(),
        })?;
    let v = v.to_f32_vec();
    if v.len() != want {
        return Err(DataError::Frame {
            at: at(),
            detail: format!("{} values, expected {want}", v.len()),
        });
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(DataError::Frame {
            at: at(),
            detail: format!("value {} at index {i} is not finite", v[i]),
        });
    }
    out.extend_from_slice(&v);
    Ok(())
}

fn load_episode(
    ds: &Dataset,
    spec: &DataSpec,
    cfg: &CriticConfig,
    window: &WindowConfig,
    episode: u64,
) -> Result<(EpisodeData, Vec<(ChunkWindow, ChunkLabel)>), DataError> {
    let mut cols = vec![spec.state.clone(), spec.action.clone()];
    cols.extend(spec.cameras.iter().cloned());
    cols.push(sidefx_dataset::labels::SIDE_EFFECT.to_string());
    if ds.has_label_kinds() {
        cols.push(sidefx_dataset::labels::SIDE_EFFECT_KIND.to_string());
    }
    let frames = ds.episode_frames(episode, &Columns::Only(cols))?;
    let len = frames.len();
    let mut state = Vec::with_capacity(len * cfg.state_dim);
    let mut actions = Vec::with_capacity(len * cfg.action_dim);
    let mut labels = Vec::with_capacity(len);
    for f in &frames {
        numbers(f, &spec.state, cfg.state_dim, &mut state)?;
        numbers(f, &spec.action, cfg.action_dim, &mut actions)?;
        labels.push(f.label()?.ok_or_else(|| DataError::Frame {
            at: Location::episode(episode).with_frame(f.frame_index),
            detail: "no side_effect label".into(),
        })?);
    }
    let chunks =
        sidefx_core::episode_chunk_labels(window, &labels).map_err(|e| DataError::Unusable {
            root: ds.root().to_path_buf(),
            detail: e.to_string(),
        })?;
    let mut images = BTreeMap::new();
    for (w, _) in &chunks {
        let f = &frames[w.start];
        let mut bytes = Vec::with_capacity(cfg.cameras * cfg.image_size.pow(2) * 3);
        for cam in &spec.cameras {
            let at = || {
                Location::episode(episode)
                    .with_frame(f.frame_index)
                    .with_field(cam.as_str())
            };
            let img = match f.get(cam) {
                Some(sidefx_dataset::Value::Image(img)) => img,
                _ => {
                    return Err(DataError::Frame {
                        at: at(),
                        detail: "no image".into(),
                    });
                }
            };
            let rgb = img
                .to_rgb()
                .map_err(|detail| DataError::Frame { at: at(), detail })?;
            bytes.extend(resize(rgb, cfg.image_size));
        }
        images.insert(w.start, bytes);
    }
    let data = EpisodeData {
        index: episode,
        len,
        state,
        actions,
        tasks: frames.iter().map(|f| f.task_index).collect(),
        labels,
        images,
    };
    Ok((data, chunks))
}

impl ChunkSet {
    /// Loads `episodes` of `ds` on `threads` threads (0 = all cores), calling
    /// `progress` once per episode read. The result does not depend on the
    /// thread count.
    pub fn load(
        ds: &Dataset,
        spec: &DataSpec,
        cfg: &CriticConfig,
        window: WindowConfig,
        episodes: &[u64],
        threads: usize,
        progress: &(dyn Fn() + Sync),
    ) -> Result<ChunkSet, DataError> {
        spec.check(ds, cfg)?;
        if window.horizon != cfg.horizon {
            return Err(DataError::Unusable {
                root: ds.root().to_path_buf(),
                detail: format!(
                    "windows of {} actions, the critic takes {}",
                    window.horizon, cfg.horizon
                ),
            });
        }
        let threads = if threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            threads
        };
        let next = AtomicUsize::new(0);
        type Loaded = Result<(EpisodeData, Vec<(ChunkWindow, ChunkLabel)>), DataError>;
        let slots: Mutex<Vec<Option<Loaded>>> =
            Mutex::new((0..episodes.len()).map(|_| None).collect());
        std::thread::scope(|s| {
            for _ in 0..threads.min(episodes.len()).max(1) {
                s.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&ep) = episodes.get(i) else { break };
                        let r = load_episode(ds, spec, cfg, &window, ep);
                        let failed = r.is_err();
                        slots.lock().expect("no panics while holding")[i] = Some(r);
                        progress();
                        if failed {
                            // Stop the others early; the first error in episode order is reported.
                            next.store(episodes.len(), Ordering::Relaxed);
                        }
                    }
                });
            }
        });
        let mut set = ChunkSet {
            episodes: Vec::with_capacity(episodes.len()),
            samples: Vec::new(),
            tasks: ds.tasks().to_vec(),
            window,
            image_size: cfg.image_size,
            cameras: cfg.cameras,
            state_dim: cfg.state_dim,
            action_dim: cfg.action_dim,
        };
        for slot in slots.into_inner().expect("threads joined") {
            let Some(r) = slot else { break };
            let (data, chunks) = r?;
            let e = set.episodes.len();
            set.samples
                .extend(chunks.into_iter().map(|(window, label)| Sample {
                    episode: e,
                    window,
                    label,
                }));
            set.episodes.push(data);
        }
        Ok(set)
    }

    /// Positive chunks and all chunks.
    pub fn positives(&self) -> (usize, usize) {
        let p = self.samples.iter().filter(|s| s.label.positive).count();
        (p, self.samples.len())
    }

    /// Quantile normalisation of state and action over every frame of the
    /// set's episodes.
    pub fn fit_normalizer(&self, spec: &DataSpec) -> Result<Normalizer, DataError> {
        let rows = |field: &str, pick: &dyn Fn(&EpisodeData) -> &[f32], dim: usize| {
            let rows: Vec<&[f32]> = self
                .episodes
                .iter()
                .flat_map(|e| pick(e).chunks_exact(dim))
                .collect();
            QuantileNorm::fit(&rows).map_err(|source| DataError::Norm {
                field: field.to_string(),
                source,
            })
        };
        Ok(Normalizer {
            state: rows(&spec.state, &|e| &e.state, self.state_dim)?,
            action: rows(&spec.action, &|e| &e.actions, self.action_dim)?,
        })
    }

    /// Instruction of a sample (the task text at its first frame).
    pub fn instruction(&self, sample: &Sample) -> &str {
        let e = &self.episodes[sample.episode];
        let t = e.tasks[sample.window.start] as usize;
        self.tasks.get(t).map_or("", String::as_str)
    }

    /// Model inputs for `indices` of [`ChunkSet::samples`] through the
    /// processor `p`, with labels `[b, H]` and the mask of real actions
    /// `[b, H]` (1.0 / 0.0).
    pub fn batch(
        &self,
        indices: &[usize],
        p: &Processor,
        device: &Device,
    ) -> (ModelInput, Tensor<2>, Tensor<2>) {
        let (b, h, s) = (indices.len(), p.horizon, p.image_size);
        let (sd, ad) = (p.state_dim, p.action_dim);
        let cameras = p.cameras.len();
        let mut images = Vec::with_capacity(b * cameras * 3 * s * s);
        let mut text = Vec::with_capacity(b * p.text_len);
        let mut state = Vec::with_capacity(b * sd);
        let mut actions = Vec::with_capacity(b * h * ad);
        let mut labels = Vec::with_capacity(b * h);
        let mut mask = Vec::with_capacity(b * h);
        for &i in indices {
            let smp = &self.samples[i];
            let e = &self.episodes[smp.episode];
            let w = smp.window;
            // Stored HWC per camera at the model's size.
            for cam in e.images[&w.start].chunks_exact(s * s * 3) {
                push_chw(cam, &mut images);
            }
            p.push_text(self.instruction(smp), &mut text);
            p.push_state(&e.state[w.start * sd..(w.start + 1) * sd], &mut state);
            // Past the episode's end the last action is held, as a live chunk is padded.
            let last = w.start + w.valid.max(1) - 1;
            for j in 0..h {
                let f = (w.start + j).min(last);
                p.push_action(&e.actions[f * ad..(f + 1) * ad], &mut actions);
            }
            labels.extend(smp.label.y.iter().map(|&y| y as u8 as f32));
            mask.extend(smp.label.mask.iter().map(|&m| m as u8 as f32));
        }
        let input = ModelInput {
            images: Tensor::from_data(TensorData::new(images, [b, cameras, 3, s, s]), device),
            text: Tensor::<2, Int>::from_data(TensorData::new(text, [b, p.text_len]), device),
            state: Tensor::from_data(TensorData::new(state, [b, sd]), device),
            actions: Tensor::from_data(TensorData::new(actions, [b, h, ad]), device),
        };
        let labels = Tensor::from_data(TensorData::new(labels, [b, h]), device);
        let mask = Tensor::from_data(TensorData::new(mask, [b, h]), device);
        (input, labels, mask)
    }
}
