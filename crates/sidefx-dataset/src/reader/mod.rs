//! Lazy reading of LeRobot v2.1 and v3.0 datasets.
//!
//! Opening reads only the meta files. A frame, a window of frames or a whole
//! episode is read on demand, touching only the requested columns and the
//! Parquet pages that hold the requested rows (via the page index), so a
//! dataset of thousands of episodes opens without loading any image.

mod datafile;
mod episodes;

use crate::columns::column_values;
use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{self, Features};
use crate::info::{Info, Version};
use crate::labels::{SIDE_EFFECT, SIDE_EFFECT_KIND};
use crate::stats::{FeatureStats, StatLayout};
use crate::value::{Value, Values};
use datafile::{DataFile, FileCache};
pub use episodes::{EpisodeInfo, VideoSpan};
use sidefx_core::StepLabel;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Which feature columns to read (the default columns always come along).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Columns {
    All,
    Only(Vec<String>),
}

impl Columns {
    pub fn only<I: IntoIterator<Item = S>, S: Into<String>>(names: I) -> Self {
        Columns::Only(names.into_iter().map(Into::into).collect())
    }
}

/// One frame as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub episode_index: u64,
    pub frame_index: u64,
    /// Global frame index.
    pub index: u64,
    pub timestamp: f64,
    pub task_index: u64,
    /// The requested features other than the default columns.
    pub values: Values,
}

impl Frame {
    pub fn get(&self, name: &str) -> Option<&Value> {
        self.values.get(name)
    }

    /// The side-effect label, when the frame carries the label columns.
    pub fn label(&self) -> Result<Option<StepLabel>> {
        let Some(flag) = self.values.get(SIDE_EFFECT) else {
            return Ok(None);
        };
        let at = || Location::episode(self.episode_index).with_frame(self.frame_index);
        let flag = flag
            .as_numeric()
            .filter(|n| n.len() == 1)
            .map(|n| n.get_f64(0) != 0.0);
        let flag = flag.ok_or_else(|| {
            DatasetError::invalid(
                Problem::BadLabel,
                at().with_field(SIDE_EFFECT),
                "not a boolean",
            )
        })?;
        let kind = match self.values.get(SIDE_EFFECT_KIND) {
            Some(v) => v
                .as_numeric()
                .filter(|n| n.len() == 1)
                .map(|n| n.get_f64(0) as i64)
                .ok_or_else(|| {
                    DatasetError::invalid(
                        Problem::BadLabel,
                        at().with_field(SIDE_EFFECT_KIND),
                        "not an integer",
                    )
                })?,
            None => -1,
        };
        StepLabel::from_stored(flag, kind).map(Some).map_err(|e| {
            DatasetError::invalid(
                Problem::BadLabel,
                at().with_field(SIDE_EFFECT_KIND),
                e.to_string(),
            )
        })
    }
}

/// Where a video frame is: the mp4 file and the time inside it.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoFrameRef {
    pub path: PathBuf,
    pub timestamp: f64,
}

/// An open dataset.
pub struct Dataset {
    root: PathBuf,
    info: Info,
    version: Version,
    tasks: Vec<String>,
    episodes: Vec<EpisodeInfo>,
    stats: BTreeMap<String, FeatureStats>,
    has_labels: Option<bool>,
    files: FileCache,
    videos: crate::video::VideoCache,
}

impl std::fmt::Debug for Dataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dataset")
            .field("root", &self.root)
            .field("version", &self.version)
            .field("episodes", &self.episodes.len())
            .finish()
    }
}

fn stats_error(path: &Path, field: Option<&str>, detail: String) -> DatasetError {
    let at = Location::file(path);
    DatasetError::invalid(
        Problem::MalformedMeta,
        field.map_or(at.clone(), |f| at.with_field(f)),
        detail,
    )
}

fn layout_of(features: &Features, name: &str) -> StatLayout {
    match features.get(name).map(|f| &f.dtype) {
        Some(crate::DType::Image | crate::DType::Video) => StatLayout::Image,
        _ => StatLayout::Vector,
    }
}

fn parse_feature_stats(
    obj: &serde_json::Map<String, serde_json::Value>,
    features: &Features,
    path: &Path,
) -> Result<BTreeMap<String, FeatureStats>> {
    obj.iter()
        .map(|(k, v)| {
            let s = FeatureStats::from_json(v, layout_of(features, k))
                .map_err(|e| stats_error(path, Some(k), e))?;
            Ok((k.clone(), s))
        })
        .collect()
}

/// `meta/stats.json`, or for v2.1 (which keeps none) the aggregate of
/// `meta/episodes_stats.jsonl`; empty when neither exists.
fn load_stats(root: &Path, features: &Features) -> Result<BTreeMap<String, FeatureStats>> {
    let path = root.join("meta/stats.json");
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let text = crate::stats::python_json_to_standard(&text);
            let json: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&text)
                .map_err(|e| stats_error(&path, None, format!("not valid JSON: {e}")))?;
            return parse_feature_stats(&json, features, &path);
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(DatasetError::io(&path, e)),
    }
    let path = root.join("meta/episodes_stats.jsonl");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
        Err(e) => return Err(DatasetError::io(&path, e)),
    };
    let mut parts: BTreeMap<String, Vec<FeatureStats>> = BTreeMap::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let line = crate::stats::python_json_to_standard(line);
        let v: serde_json::Value = serde_json::from_str(&line)
            .map_err(|e| stats_error(&path, None, format!("line {}: {e}", i + 1)))?;
        let stats = v.get("stats").and_then(|s| s.as_object()).ok_or_else(|| {
            stats_error(&path, None, format!("line {}: no \"stats\" object", i + 1))
        })?;
        for (k, s) in parse_feature_stats(stats, features, &path)? {
            parts.entry(k).or_default().push(s);
        }
    }
    parts
        .into_iter()
        .map(|(k, p)| {
            let agg = crate::stats::aggregate(&p).ok_or_else(|| {
                stats_error(
                    &path,
                    Some(&k),
                    "episodes disagree on the stats' shape".into(),
                )
            })?;
            Ok((k, agg))
        })
        .collect()
}

impl Dataset {
    /// Opens a dataset, reading and checking its meta files only.
    pub fn open(root: impl AsRef<Path>) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let (info, version) = Info::load(&root)?;
        let (tasks, episodes) = match version {
            Version::V30 => (
                episodes::tasks_v30(&root)?,
                episodes::episodes_v30(&root, &info)?,
            ),
            Version::V21 => (
                episodes::tasks_v21(&root)?,
                episodes::episodes_v21(&root, &info)?,
            ),
        };
        info.features
            .check_defaults(&Location::file(root.join(crate::info::INFO_PATH)), false)?;
        episodes::check_table(&root, &info, &episodes)?;
        // v2.1 keeps per-episode stats only; they are aggregated here.
        let stats = load_stats(&root, &info.features)?;
        let has_labels = crate::labels::label_columns(
            &info.features,
            &Location::file(root.join(crate::info::INFO_PATH)),
        )?;
        Ok(Dataset {
            root,
            info,
            version,
            tasks,
            episodes,
            stats,
            has_labels,
            files: FileCache::new(64),
            videos: crate::video::VideoCache::new(16),
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn info(&self) -> &Info {
        &self.info
    }

    pub fn version(&self) -> Version {
        self.version
    }

    pub fn features(&self) -> &Features {
        &self.info.features
    }

    pub fn fps(&self) -> f64 {
        self.info.fps
    }

    pub fn tasks(&self) -> &[String] {
        &self.tasks
    }

    pub fn task(&self, task_index: u64) -> Option<&str> {
        self.tasks.get(task_index as usize).map(String::as_str)
    }

    pub fn episodes(&self) -> &[EpisodeInfo] {
        &self.episodes
    }

    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    pub fn num_frames(&self) -> u64 {
        self.info.total_frames
    }

    /// Dataset-wide statistics from stats.json (empty when the file is absent).
    pub fn stats(&self) -> &BTreeMap<String, FeatureStats> {
        &self.stats
    }

    /// Whether frames carry `side_effect` (and `side_effect.kind`) labels.
    pub fn has_labels(&self) -> bool {
        self.has_labels.is_some()
    }

    /// Whether the labels record the kind, not only yes/no.
    pub fn has_label_kinds(&self) -> bool {
        self.has_labels == Some(true)
    }

    pub fn episode(&self, episode: u64) -> Result<&EpisodeInfo> {
        self.episodes.get(episode as usize).ok_or_else(|| {
            DatasetError::invalid(
                Problem::OutOfRange,
                Location::episode(episode),
                format!("no such episode; the dataset has {}", self.episodes.len()),
            )
        })
    }

    pub(crate) fn data_file(&self, ep: &EpisodeInfo) -> Result<Arc<DataFile>> {
        self.files.get(&self.root.join(&ep.data_path))
    }

    /// Frame `frame` of `episode`, all columns.
    pub fn frame(&self, episode: u64, frame: u64) -> Result<Frame> {
        let end = frame.checked_add(1).ok_or_else(|| {
            DatasetError::invalid(
                Problem::OutOfRange,
                Location::episode(episode).with_frame(frame),
                "no such frame",
            )
        })?;
        let mut v = self.frames(episode, frame..end, &Columns::All)?;
        Ok(v.pop().expect("one frame read"))
    }

    /// Frames `range` of `episode` (a window), with the chosen columns.
    pub fn frames(
        &self,
        episode: u64,
        range: std::ops::Range<u64>,
        columns: &Columns,
    ) -> Result<Vec<Frame>> {
        let ep = self.episode(episode)?;
        if range.start > range.end || range.end > ep.length {
            return Err(DatasetError::invalid(
                Problem::OutOfRange,
                Location::episode(episode).with_frame(range.end.saturating_sub(1)),
                format!(
                    "frames {}..{} requested; the episode has {} frames",
                    range.start, range.end, ep.length
                ),
            ));
        }
        let file = self.data_file(ep)?;
        let names = self.column_names(columns)?;
        let name_refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let at = Location::file(&file.path).with_episode(episode);
        for n in &name_refs {
            if file.schema().index_of(n).is_err() {
                return Err(DatasetError::invalid(
                    Problem::SchemaMismatch,
                    at.clone().with_field(*n),
                    "column declared in info.json is missing from the data file",
                ));
            }
        }
        let idx = file.column_indices(&name_refs);
        let batches = file
            .read_rows(ep.first_row + range.start, range.end - range.start, &idx)
            .map_err(|e| e.within(&at))?;
        let mut out = Vec::with_capacity((range.end - range.start) as usize);
        for b in &batches {
            self.batch_frames(b, episode, range.start + out.len() as u64, &at, &mut out)?;
        }
        for key in self.video_columns(columns) {
            self.decode_video(ep, &key, &mut out)?;
        }
        Ok(out)
    }

    /// The video features `columns` asks for.
    fn video_columns(&self, columns: &Columns) -> Vec<String> {
        let keys = self.features().video_keys();
        match columns {
            Columns::All => keys.iter().map(|k| k.to_string()).collect(),
            Columns::Only(want) => want
                .iter()
                .filter(|w| keys.contains(&w.as_str()))
                .cloned()
                .collect(),
        }
    }

    /// Decodes camera `key` at each frame's timestamp (offset by where the
    /// episode starts in its file) into the frames' values.
    fn decode_video(&self, ep: &EpisodeInfo, key: &str, frames: &mut [Frame]) -> Result<()> {
        let span = ep.videos.iter().find(|v| v.key == key).ok_or_else(|| {
            DatasetError::invalid(
                Problem::MalformedMeta,
                Location::episode(ep.index).with_field(key),
                "the episode table gives no video file for this camera",
            )
        })?;
        let path = self.root.join(&span.path);
        let times: Vec<f64> = frames
            .iter()
            .map(|f| span.from_timestamp + f.timestamp)
            .collect();
        let mut failed = None;
        let images = self
            .videos
            .with_reader(&path, |r| {
                let mut out = Vec::with_capacity(times.len());
                for (f, &t) in frames.iter().zip(&times) {
                    match r.frame_at(t) {
                        Ok(img) => out.push(img),
                        Err(e) => {
                            failed = Some(f.frame_index);
                            return Err(e);
                        }
                    }
                }
                Ok(out)
            })
            .map_err(|e| {
                let problem = if e.unsupported {
                    Problem::Unsupported
                } else if !path.exists() {
                    Problem::MissingFile
                } else {
                    Problem::BadImage
                };
                let mut at = Location::file(&path).with_episode(ep.index).with_field(key);
                at.frame = failed;
                DatasetError::invalid(problem, at, e.detail)
            })?;
        for (f, img) in frames.iter_mut().zip(images) {
            f.values.insert(
                key.to_string(),
                Value::Image(crate::image::ImageValue::Raw(img)),
            );
        }
        Ok(())
    }

    /// Every frame of an episode, with the chosen columns.
    pub fn episode_frames(&self, episode: u64, columns: &Columns) -> Result<Vec<Frame>> {
        let len = self.episode(episode)?.length;
        self.frames(episode, 0..len, columns)
    }

    /// The per-step labels of an episode, reading only the label columns;
    /// `None` when the dataset has no labels.
    pub fn labels(&self, episode: u64) -> Result<Option<Vec<StepLabel>>> {
        if !self.has_labels() {
            return Ok(None);
        }
        let mut cols = vec![SIDE_EFFECT.to_string()];
        if self.has_label_kinds() {
            cols.push(SIDE_EFFECT_KIND.to_string());
        }
        let frames = self.episode_frames(episode, &Columns::Only(cols))?;
        let file = Location::file(self.root.join(&self.episode(episode)?.data_path));
        frames
            .iter()
            .map(|f| {
                Ok(f.label()
                    .map_err(|e| e.within(&file))?
                    .expect("label columns read"))
            })
            .collect::<Result<Vec<_>>>()
            .map(Some)
    }

    /// Where frame `frame` of `episode` sits in the video of `key`.
    pub fn video_frame(&self, episode: u64, frame: u64, key: &str) -> Result<VideoFrameRef> {
        let ep = self.episode(episode)?;
        let span = ep.videos.iter().find(|v| v.key == key).ok_or_else(|| {
            DatasetError::invalid(
                Problem::OutOfRange,
                Location::episode(episode).with_field(key),
                "not a video feature of this dataset",
            )
        })?;
        Ok(VideoFrameRef {
            path: self.root.join(&span.path),
            timestamp: span.from_timestamp + frame as f64 / self.info.fps,
        })
    }

    /// Column names to read for `columns`: the default columns, then the
    /// requested features that have a column.
    fn column_names(&self, columns: &Columns) -> Result<Vec<String>> {
        let mut names: Vec<String> = features::DEFAULT_FEATURES
            .iter()
            .map(|s| s.to_string())
            .collect();
        let stored =
            |f: &crate::Feature| !matches!(f.dtype, crate::DType::Video | crate::DType::Other(_));
        match columns {
            Columns::All => names.extend(
                self.features()
                    .user_features()
                    .filter(|(_, f)| stored(f))
                    .map(|(n, _)| n.to_string()),
            ),
            Columns::Only(want) => {
                for n in want {
                    let f = self.features().get(n).ok_or_else(|| {
                        DatasetError::invalid(
                            Problem::UnknownFeature,
                            Location::default().with_field(n),
                            "not a feature of this dataset",
                        )
                    })?;
                    if stored(f) && !names.contains(n) {
                        names.push(n.clone());
                    }
                }
            }
        }
        Ok(names)
    }

    /// Turns a batch into frames, checking that its rows are the expected
    /// frames of the episode and that state and action are finite.
    fn batch_frames(
        &self,
        batch: &arrow_array::RecordBatch,
        episode: u64,
        first_frame: u64,
        at: &Location,
        out: &mut Vec<Frame>,
    ) -> Result<()> {
        let n = batch.num_rows();
        let frame_of = |r: usize| Location::default().with_frame(first_frame + r as u64);
        let mut per_col: Vec<(String, Vec<Value>)> = Vec::with_capacity(batch.num_columns());
        for (field, col) in batch.schema().fields().iter().zip(batch.columns()) {
            let name = field.name();
            let f = self
                .features()
                .get(name)
                .expect("only declared columns are read");
            let here = at.clone().with_field(name);
            let vals = column_values(col.as_ref(), f, &here, &frame_of)?;
            if features::is_state_or_action(name) {
                for (r, v) in vals.iter().enumerate() {
                    if let Some((i, x)) = v.as_numeric().and_then(|n| n.first_non_finite()) {
                        return Err(DatasetError::invalid(
                            Problem::NonFinite,
                            frame_of(r).within(&here),
                            format!("element {i} is {x}"),
                        ));
                    }
                }
            }
            per_col.push((name.clone(), vals));
        }
        let scalar = |cols: &[(String, Vec<Value>)], name: &str, r: usize| -> f64 {
            cols.iter()
                .find(|(n, _)| n == name)
                .and_then(|(_, v)| v[r].as_numeric())
                .map_or(f64::NAN, |x| x.get_f64(0))
        };
        for r in 0..n {
            let frame_index = first_frame + r as u64;
            let got_ep = scalar(&per_col, features::EPISODE_INDEX, r);
            let got_frame = scalar(&per_col, features::FRAME_INDEX, r);
            if got_ep != episode as f64 || got_frame != frame_index as f64 {
                return Err(DatasetError::invalid(
                    Problem::IndexMismatch,
                    frame_of(r).within(at),
                    format!(
                        "row holds episode_index {got_ep}, frame_index {got_frame}; the episode table places episode {episode}, frame {frame_index} here"
                    ),
                ));
            }
            let mut values = Values::new();
            for (name, vals) in &mut per_col {
                if !features::DEFAULT_FEATURES.contains(&name.as_str()) {
                    values.insert(
                        name.clone(),
                        std::mem::replace(&mut vals[r], Value::String(String::new())),
                    );
                }
            }
            out.push(Frame {
                episode_index: episode,
                frame_index,
                index: scalar(&per_col, features::INDEX, r) as u64,
                timestamp: scalar(&per_col, features::TIMESTAMP, r),
                task_index: scalar(&per_col, features::TASK_INDEX, r) as u64,
                values,
            });
        }
        Ok(())
    }
}
