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
use crate::processor::{Processor, push_chw, push_chw_shifted};
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use sidefx_core::{ChunkLabel, ChunkWindow, StepLabel, WindowConfig};
use sidefx_dataset::features::{ACTION, DType, ENVIRONMENT_STATE, STATE, TOOL_TIP};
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
    /// first `cameras` image features in the order `info.json` lists them —
    /// all of them where there are fewer, so a one-camera robot trains a
    /// one-camera critic ([`DataSpec::size`] sizes the model for it).
    pub fn standard(ds: &Dataset, cameras: usize) -> Result<DataSpec, DataError> {
        let keys: Vec<String> = ds
            .features()
            .camera_keys()
            .into_iter()
            .map(String::from)
            .collect();
        if cameras > 0 && keys.is_empty() {
            return Err(DataError::Unusable {
                root: ds.root().to_path_buf(),
                detail: format!(
                    "the critic reads up to {cameras} cameras; the dataset has no image or video feature"
                ),
            });
        }
        let cameras = cameras.min(keys.len());
        Ok(DataSpec {
            cameras: keys[..cameras].to_vec(),
            state: STATE.to_string(),
            action: ACTION.to_string(),
            environment: None,
            action_extra: None,
            environment_target: None,
        })
    }

    /// The scene's true state (`observation.environment_state`) as the
    /// auxiliary training target of an image critic.
    pub fn with_environment_target(mut self) -> DataSpec {
        self.environment_target = Some(ENVIRONMENT_STATE.to_string());
        self
    }

    /// What scoring reads: this spec without its training-only target.
    pub fn for_scoring(&self) -> DataSpec {
        DataSpec {
            environment_target: None,
            ..self.clone()
        }
    }

    /// The environment-state feature loaded with the frames and its size
    /// under `cfg`: the one the critic reads, else its training target.
    fn environment_feature(&self, cfg: &CriticConfig) -> Option<(&String, usize)> {
        let n = match self.environment {
            Some(_) => cfg.environment,
            None => cfg.aux_environment,
        };
        self.environment_key().map(|key| (key, n))
    }

    fn environment_key(&self) -> Option<&String> {
        self.environment
            .as_ref()
            .or(self.environment_target.as_ref())
    }

    /// The privileged critic's inputs: no cameras, the scene's true state
    /// (`observation.environment_state`).
    pub fn privileged(mut self) -> DataSpec {
        self.cameras.clear();
        self.environment = Some(ENVIRONMENT_STATE.to_string());
        self
    }

    /// Each action's tool tip (`action.tool_tip`) beside the action.
    pub fn with_tool_tip(mut self) -> DataSpec {
        self.action_extra = Some(TOOL_TIP.to_string());
        self
    }

    /// `cfg` sized for this spec's features on `ds`: state and action
    /// (with its extra) sizes, cameras, and the environment state's size
    /// and slot width (see [`slot_width`]).
    pub fn size(&self, ds: &Dataset, mut cfg: CriticConfig) -> Result<CriticConfig, DataError> {
        let numel = |key: &str| {
            ds.features()
                .get(key)
                .map(|f| f.numel())
                .ok_or_else(|| DataError::Feature {
                    root: ds.root().to_path_buf(),
                    field: key.to_string(),
                    detail: "missing".into(),
                })
        };
        cfg.state_dim = numel(&self.state)?;
        cfg.action_dim = numel(&self.action)?;
        if let Some(extra) = &self.action_extra {
            cfg.action_dim += numel(extra)?;
        }
        let (n, token) = match &self.environment {
            Some(env) => {
                let n = numel(env)?;
                let names = ds.features().get(env).map(|f| f.names.clone());
                (n, names.map_or(n, |names| slot_width(&names, n)))
            }
            None => (0, 1),
        };
        if let Some(target) = &self.environment_target {
            cfg.aux_environment = numel(target)?;
        }
        Ok(cfg.with_inputs(self.cameras.len(), n, token))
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
        let extra = match &self.action_extra {
            Some(key) => ds.features().get(key).map_or(0, |f| f.numel()),
            None => 0,
        };
        let mut numeric = vec![
            (&self.state, cfg.state_dim),
            (&self.action, cfg.action_dim.saturating_sub(extra)),
        ];
        if let Some(key) = &self.action_extra {
            numeric.push((key, extra.max(1)));
        }
        if let Some(key) = &self.environment_target {
            numeric.push((key, cfg.aux_environment));
        }
        if let Some(key) = &self.environment {
            numeric.push((key, cfg.environment));
        } else if cfg.environment > 0 {
            return Err(DataError::Unusable {
                root: root.clone(),
                detail: format!(
                    "the critic reads {} numbers of environment state; no feature is named for it",
                    cfg.environment
                ),
            });
        }
        for (name, want) in numeric {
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
                DType::Image | DType::Video => {}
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

/// Numbers per environment token: the length of the runs of `names`
/// sharing the part before their first `.` (`object0.x`, `object0.y`, … →
/// one token per object) when every run has the same length; otherwise
/// the whole vector is one token.
pub fn slot_width(names: &serde_json::Value, n: usize) -> usize {
    let Some(names) = names.as_array().filter(|a| a.len() == n && n > 0) else {
        return n.max(1);
    };
    let slot = |v: &serde_json::Value| {
        v.as_str()
            .and_then(|s| s.split_once('.'))
            .map(|(a, _)| a.to_string())
    };
    let mut width = None;
    let mut run = 0;
    for (i, v) in names.iter().enumerate() {
        let Some(here) = slot(v) else { return n };
        run += 1;
        let ends = names
            .get(i + 1)
            .and_then(slot)
            .is_none_or(|next| next != here);
        if ends {
            match width {
                None => width = Some(run),
                Some(w) if w == run => {}
                Some(_) => return n,
            }
            run = 0;
        }
    }
    width.unwrap_or(n)
}

/// One episode in memory: everything but the images at every frame.
#[derive(Debug, Clone)]
pub struct EpisodeData {
    pub index: u64,
    pub len: usize,
    /// `len × state_dim`, as recorded.
    pub state: Vec<f32>,
    /// `len × action_dim`, as recorded (with the spec's extra per-action
    /// features appended to each row).
    pub actions: Vec<f32>,
    /// `len × environment`, as recorded (empty without environment state).
    pub environment: Vec<f32>,
    /// Task index of every frame.
    pub tasks: Vec<u64>,
    pub labels: Vec<StepLabel>,
    /// Camera bytes at window starts: `cameras × size × size × 3`.
    images: BTreeMap<usize, Vec<u8>>,
    /// The camera stem's stage features at window starts, when cached
    /// ([`ChunkSet::cache_camera_features`]).
    features: BTreeMap<usize, Vec<f32>>,
}

impl EpisodeData {
    /// The camera bytes at window start `frame` (`cameras × size × size ×
    /// 3`, HWC one camera after another), when a window starts there.
    pub fn image_bytes(&self, frame: usize) -> Option<&[u8]> {
        self.images.get(&frame).map(Vec::as_slice)
    }
}

/// One chunk window of one episode with its labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Position in [`ChunkSet::episodes`].
    pub episode: usize,
    pub window: ChunkWindow,
    pub label: ChunkLabel,
}

/// A candidate chunk proposed at a recorded frame of one of the set's
/// episodes (see [`sidefx_dataset::candidates`]): the frame's observation
/// with other actions and their own labels.
#[derive(Debug, Clone)]
pub struct CandidateChunk {
    /// Position in [`ChunkSet::episodes`].
    pub episode: usize,
    pub frame: usize,
    pub candidate: u32,
    pub proposer: String,
    /// `H × action_dim`, as stored (tool tips appended when the spec asks).
    pub actions: Vec<f32>,
    pub label: ChunkLabel,
}

/// What one batch element is: a recorded window or a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Item {
    /// Index into [`ChunkSet::samples`].
    Window(usize),
    /// Index into [`ChunkSet::candidates`].
    Candidate(usize),
}

/// The chunk windows of a set of episodes.
#[derive(Debug, Clone)]
pub struct ChunkSet {
    pub episodes: Vec<EpisodeData>,
    pub samples: Vec<Sample>,
    /// Candidate chunks of these episodes, when loaded
    /// ([`ChunkSet::load_candidates`]), in (episode, frame, candidate) order.
    pub candidates: Vec<CandidateChunk>,
    pub tasks: Vec<String>,
    pub window: WindowConfig,
    pub image_size: usize,
    pub cameras: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    pub environment_dim: usize,
    /// `[channels, rows, columns]` of each camera's cached stage features
    /// (`None`: batches carry images only).
    pub feature_shape: Option<[usize; 3]>,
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

/// The spec's cameras of one frame, resized to the critic's size, HWC one
/// after another.
fn camera_bytes(
    f: &sidefx_dataset::Frame,
    spec: &DataSpec,
    cfg: &CriticConfig,
    episode: u64,
) -> Result<Vec<u8>, DataError> {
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
    Ok(bytes)
}

fn load_episode(
    ds: &Dataset,
    spec: &DataSpec,
    cfg: &CriticConfig,
    window: &WindowConfig,
    episode: u64,
) -> Result<(EpisodeData, Vec<(ChunkWindow, ChunkLabel)>), DataError> {
    let env = spec.environment_feature(cfg);
    let mut cols = vec![spec.state.clone(), spec.action.clone()];
    cols.extend(spec.cameras.iter().cloned());
    cols.extend(env.map(|(k, _)| k.clone()));
    cols.extend(spec.action_extra.iter().cloned());
    let extra = spec
        .action_extra
        .as_ref()
        .and_then(|k| ds.features().get(k))
        .map_or(0, |f| f.numel());
    cols.push(sidefx_dataset::labels::SIDE_EFFECT.to_string());
    if ds.has_label_kinds() {
        cols.push(sidefx_dataset::labels::SIDE_EFFECT_KIND.to_string());
    }
    let frames = ds.episode_frames(episode, &Columns::Only(cols))?;
    let len = frames.len();
    let mut state = Vec::with_capacity(len * cfg.state_dim);
    let mut actions = Vec::with_capacity(len * cfg.action_dim);
    let mut labels = Vec::with_capacity(len);
    let mut environment = Vec::with_capacity(len * env.map_or(0, |(_, n)| n));
    for f in &frames {
        numbers(f, &spec.state, cfg.state_dim, &mut state)?;
        numbers(f, &spec.action, cfg.action_dim - extra, &mut actions)?;
        if let Some(key) = &spec.action_extra {
            numbers(f, key, extra, &mut actions)?;
        }
        if let Some((key, n)) = env {
            numbers(f, key, n, &mut environment)?;
        }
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
        images.insert(w.start, camera_bytes(&frames[w.start], spec, cfg, episode)?);
    }
    let data = EpisodeData {
        index: episode,
        len,
        state,
        actions,
        environment,
        tasks: frames.iter().map(|f| f.task_index).collect(),
        labels,
        images,
        features: BTreeMap::new(),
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
            candidates: Vec::new(),
            tasks: ds.tasks().to_vec(),
            window,
            image_size: cfg.image_size,
            cameras: cfg.cameras,
            state_dim: cfg.state_dim,
            action_dim: cfg.action_dim,
            environment_dim: spec.environment_feature(cfg).map_or(0, |(_, n)| n),
            feature_shape: None,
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

    /// Runs `stages` (images `[n, 3, s, s]` in [0, 1] to features `[n, c,
    /// rows, columns]`) once over every camera image of the set, `batch`
    /// frames at a time, and keeps what they give: batches then carry the
    /// features, and a stem whose stages do not train reads them instead of
    /// running the stages again. Random shifts no longer reach the stem.
    pub fn cache_camera_features(
        &mut self,
        stages: &dyn Fn(Tensor<4>) -> Tensor<4>,
        batch: usize,
        device: &Device,
    ) {
        let (s, cams) = (self.image_size, self.cameras);
        let keys: Vec<(usize, usize)> = self
            .episodes
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| ep.images.keys().map(move |&f| (e, f)))
            .collect();
        for part in keys.chunks(batch.max(1)) {
            let mut pixels = Vec::with_capacity(part.len() * cams * 3 * s * s);
            for &(e, f) in part {
                for cam in self.episodes[e].images[&f].chunks_exact(s * s * 3) {
                    push_chw(cam, &mut pixels);
                }
            }
            let n = part.len() * cams;
            let images = Tensor::from_data(TensorData::new(pixels, [n, 3, s, s]), device);
            let out = stages(images);
            let [_, c, gh, gw] = out.dims();
            self.feature_shape = Some([c, gh, gw]);
            let values = out.into_data().try_to_vec::<f32>().expect("float features");
            let per = cams * c * gh * gw;
            for (&(e, f), v) in part.iter().zip(values.chunks_exact(per)) {
                self.episodes[e].features.insert(f, v.to_vec());
            }
        }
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
        let environment = match spec.environment_key() {
            Some(key) => Some(rows(key, &|e| &e.environment, self.environment_dim)?),
            None => None,
        };
        Ok(Normalizer {
            state: rows(&spec.state, &|e| &e.state, self.state_dim)?,
            action: rows(&spec.action, &|e| &e.actions, self.action_dim)?,
            environment,
        })
    }

    /// Instruction of a sample (the task text at its first frame).
    pub fn instruction(&self, sample: &Sample) -> &str {
        self.instruction_at(sample.episode, sample.window.start)
    }

    /// The task text at `frame` of the set's `episode`-th episode.
    pub fn instruction_at(&self, episode: usize, frame: usize) -> &str {
        let t = self.episodes[episode].tasks[frame] as usize;
        self.tasks.get(t).map_or("", String::as_str)
    }

    /// Reads the dataset's candidate chunks of this set's episodes (none
    /// when it has no candidate table), decoding the cameras at their
    /// frames where no window starts there. Returns how many were read.
    pub fn load_candidates(
        &mut self,
        ds: &Dataset,
        spec: &DataSpec,
        cfg: &CriticConfig,
    ) -> Result<usize, DataError> {
        let Some(table) = sidefx_dataset::candidates::CandidateTable::read(ds.root())? else {
            return Ok(0);
        };
        let root = ds.root().to_path_buf();
        let unusable = |detail: String| DataError::Unusable {
            root: root.clone(),
            detail: format!("{}: {detail}", sidefx_dataset::candidates::CANDIDATES_FILE),
        };
        if table.horizon != cfg.horizon {
            return Err(unusable(format!(
                "chunks of {} actions, the critic takes {}",
                table.horizon, cfg.horizon
            )));
        }
        let tips = match spec.action_extra.as_deref() {
            None => false,
            Some(TOOL_TIP) if table.tool_tip => true,
            Some(other) => {
                return Err(unusable(format!(
                    "the critic's actions carry `{other}`, which the candidates do not"
                )));
            }
        };
        if table.action_dim + 3 * tips as usize != cfg.action_dim {
            return Err(unusable(format!(
                "actions of {} numbers, the critic takes {}",
                table.action_dim, cfg.action_dim
            )));
        }
        let h = table.horizon;
        let mut out = Vec::new();
        for (e, ep) in self.episodes.iter().enumerate() {
            for r in &table.rows[table.episode(ep.index)] {
                let frame = r.frame as usize;
                if frame >= ep.len {
                    return Err(unusable(format!(
                        "episode {} has {} frames, a candidate starts at {frame}",
                        ep.index, ep.len
                    )));
                }
                let actions = if tips {
                    r.actions
                        .chunks_exact(table.action_dim)
                        .zip(r.tool_tip.chunks_exact(3))
                        .flat_map(|(a, t)| a.iter().chain(t).copied())
                        .collect()
                } else {
                    r.actions.clone()
                };
                let window = ChunkWindow {
                    start: frame,
                    valid: h,
                    horizon: h,
                };
                out.push(CandidateChunk {
                    episode: e,
                    frame,
                    candidate: r.candidate,
                    proposer: r.proposer.clone(),
                    actions,
                    label: ChunkLabel::of(&ChunkWindow { start: 0, ..window }, &r.labels),
                });
            }
        }
        // Cameras at candidate frames no window starts at.
        // `out` is in episode order: one group of candidates per episode.
        for group in out.chunk_by(|a, b| a.episode == b.episode) {
            let e = group[0].episode;
            let mut missing: Vec<usize> = group
                .iter()
                .filter(|c| !self.episodes[e].images.contains_key(&c.frame))
                .map(|c| c.frame)
                .collect();
            missing.dedup();
            if missing.is_empty() {
                continue;
            }
            if spec.cameras.is_empty() {
                for f in missing {
                    self.episodes[e].images.insert(f, Vec::new());
                }
                continue;
            }
            let index = self.episodes[e].index;
            let frames = ds.episode_frames(index, &Columns::Only(spec.cameras.clone()))?;
            for f in missing {
                let bytes = camera_bytes(&frames[f], spec, cfg, index)?;
                self.episodes[e].images.insert(f, bytes);
            }
        }
        let n = out.len();
        self.candidates = out;
        Ok(n)
    }

    /// Positive candidates and all candidates.
    pub fn positive_candidates(&self) -> (usize, usize) {
        let p = self.candidates.iter().filter(|c| c.label.positive).count();
        (p, self.candidates.len())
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
        let items: Vec<Item> = indices.iter().map(|&i| Item::Window(i)).collect();
        self.batch_items(&items, p, device)
    }

    /// [`ChunkSet::batch`] of recorded windows and candidates.
    pub fn batch_items(
        &self,
        items: &[Item],
        p: &Processor,
        device: &Device,
    ) -> (ModelInput, Tensor<2>, Tensor<2>) {
        self.batch_shifted(items, &[], p, device)
    }

    /// [`ChunkSet::batch_items`] with each camera image of item `i` moved by
    /// `shifts[i · cameras + camera]` pixels (training's augmentation; empty
    /// = none).
    pub fn batch_shifted(
        &self,
        items: &[Item],
        shifts: &[(i32, i32)],
        p: &Processor,
        device: &Device,
    ) -> (ModelInput, Tensor<2>, Tensor<2>) {
        let (b, h, s) = (items.len(), p.horizon, p.image_size);
        let (sd, ad) = (p.state_dim, p.action_dim);
        let cameras = p.cameras.len();
        let mut images = Vec::with_capacity(b * cameras * 3 * s * s);
        let mut text = Vec::with_capacity(b * p.text_len);
        let mut state = Vec::with_capacity(b * sd);
        let mut actions = Vec::with_capacity(b * h * ad);
        // The set's: what the critic reads, or its training target.
        let ed = self.environment_dim;
        let mut environment = Vec::with_capacity(b * ed);
        let mut labels = Vec::with_capacity(b * h);
        let mut mask = Vec::with_capacity(b * h);
        let mut features = Vec::new();
        for (n, item) in items.iter().enumerate() {
            let (episode, start, label) = match *item {
                Item::Window(i) => {
                    let smp = &self.samples[i];
                    (smp.episode, smp.window.start, &smp.label)
                }
                Item::Candidate(i) => {
                    let c = &self.candidates[i];
                    (c.episode, c.frame, &c.label)
                }
            };
            let e = &self.episodes[episode];
            // Stored HWC per camera at the model's size.
            for (c, cam) in e.images[&start].chunks_exact(s * s * 3).enumerate() {
                match shifts.get(n * cameras + c) {
                    Some(&d) => push_chw_shifted(cam, s, d, &mut images),
                    None => push_chw(cam, &mut images),
                }
            }
            if self.feature_shape.is_some() {
                features.extend_from_slice(&e.features[&start]);
            }
            p.push_text(
                self.instruction_at(episode, start),
                &e.state[start * sd..(start + 1) * sd],
                &mut text,
            );
            p.push_state(&e.state[start * sd..(start + 1) * sd], &mut state);
            if ed > 0 {
                p.push_environment(
                    &e.environment[start * ed..(start + 1) * ed],
                    &mut environment,
                );
            }
            match *item {
                Item::Window(i) => {
                    // Past the episode's end the last action is held, as a live chunk is padded.
                    let w = self.samples[i].window;
                    let last = w.start + w.valid.max(1) - 1;
                    for j in 0..h {
                        let f = (w.start + j).min(last);
                        p.push_action(&e.actions[f * ad..(f + 1) * ad], &mut actions);
                    }
                }
                Item::Candidate(i) => {
                    for row in self.candidates[i].actions.chunks_exact(ad) {
                        p.push_action(row, &mut actions);
                    }
                }
            }
            labels.extend(label.y.iter().map(|&y| y as u8 as f32));
            mask.extend(label.mask.iter().map(|&m| m as u8 as f32));
        }
        let input = ModelInput {
            camera_features: self.feature_shape.map(|[c, gh, gw]| {
                Tensor::from_data(TensorData::new(features, [b, cameras, c, gh, gw]), device)
            }),
            images: Tensor::from_data(TensorData::new(images, [b, cameras, 3, s, s]), device),
            text: Tensor::<2, Int>::from_data(TensorData::new(text, [b, p.text_len]), device),
            state: Tensor::from_data(TensorData::new(state, [b, sd]), device),
            actions: Tensor::from_data(TensorData::new(actions, [b, h, ad]), device),
            environment: (ed > 0)
                .then(|| Tensor::from_data(TensorData::new(environment, [b, ed]), device)),
        };
        let labels = Tensor::from_data(TensorData::new(labels, [b, h]), device);
        let mask = Tensor::from_data(TensorData::new(mask, [b, h]), device);
        (input, labels, mask)
    }
}
