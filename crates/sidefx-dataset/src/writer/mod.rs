//! Streaming LeRobot v3.0 writer.
//!
//! ```text
//! let mut w = DatasetWriter::create(dir, features, WriterConfig::default())?;
//! w.begin_episode()?;
//! w.push_frame(&values, "put the red block in the red zone")?;  // per frame
//! w.end_episode()?;                                             // per episode
//! w.finish()?;
//! ```
//!
//! Everything is written under a hidden sibling directory `.NAME.partial` and
//! renamed to `NAME` only by [`DatasetWriter::finish`], after `meta/info.json`
//! is complete. A writer that crashes or is dropped leaves the partial
//! directory, never a dataset that reads as complete.

mod buffer;
pub(crate) use buffer::numeric_column;
mod meta;
pub(crate) use meta::{stat_column, stat_field, stat_keys, write_json};
mod rolling;
mod video;

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{self, DType, Features};
use crate::info::{Info, V30_EPISODES_PATH};
use crate::schema::data_schema;
use crate::stats::{FeatureStats, RunningNumeric, StatLayout, image_stats};
use crate::value::{NumericVec, Values};
use arrow_array::{ArrayRef, RecordBatch};
use buffer::{ColumnBuffer, EpisodeBuffer};
use meta::{EpisodeRow, StatFeatures};
use parquet::basic::Compression;
use parquet::file::properties::{EnabledStatistics, WriterProperties, WriterPropertiesBuilder};
use parquet::schema::types::ColumnPath;
use rolling::RollingParquet;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Settings of a new dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct WriterConfig {
    /// Frames per second of the recording.
    pub fps: f64,
    pub robot_type: Option<String>,
    /// A data file is closed before it would grow past this size.
    pub data_files_size_in_mb: u64,
    /// Files per `chunk-XXX` folder.
    pub chunks_size: u64,
    /// Replace an existing dataset (and a leftover partial one) at the path.
    pub overwrite: bool,
    /// How video features are encoded (LeRobot's SVT-AV1 settings by default).
    pub video: crate::video::encode::EncodeOptions,
    /// A camera's video file is closed once it passes this size.
    pub video_files_size_in_mb: u64,
}

impl Default for WriterConfig {
    fn default() -> Self {
        WriterConfig {
            fps: 30.0,
            robot_type: None,
            data_files_size_in_mb: crate::info::DEFAULT_DATA_FILE_SIZE_MB,
            chunks_size: crate::info::DEFAULT_CHUNKS_SIZE,
            overwrite: false,
            video: crate::video::encode::EncodeOptions::default(),
            video_files_size_in_mb: crate::info::DEFAULT_VIDEO_FILE_SIZE_MB,
        }
    }
}

/// What one finished episode became.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeSummary {
    pub episode_index: u64,
    pub length: u64,
    pub data_chunk: u64,
    pub data_file: u64,
}

/// What a finished dataset holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteSummary {
    pub root: PathBuf,
    pub episodes: u64,
    pub frames: u64,
    pub tasks: u64,
    pub data_files: u64,
}

/// Running dataset-wide statistics of one feature.
enum RunningStats {
    Numeric(RunningNumeric),
    Image(crate::image::ChannelHistogram),
}

const EPISODE_ROWS_PER_BATCH: usize = 10;

pub(crate) fn snappy_props() -> WriterPropertiesBuilder {
    WriterProperties::builder().set_compression(Compression::SNAPPY)
}

/// Data-file settings: small pages so that one frame is read without
/// decompressing much, and no dictionaries or statistics on image bytes.
pub(crate) fn data_props(features: &Features) -> WriterProperties {
    let mut b = snappy_props()
        .set_write_batch_size(64)
        .set_data_page_size_limit(128 * 1024);
    for key in features.image_keys() {
        let col = ColumnPath::new(vec![key.to_string(), "bytes".to_string()]);
        b = b
            .set_column_dictionary_enabled(col.clone(), false)
            .set_column_statistics_enabled(col, EnabledStatistics::None);
    }
    b.build()
}

/// Streams episodes into a new LeRobot v3.0 dataset.
pub struct DatasetWriter {
    root: PathBuf,
    partial: PathBuf,
    config: WriterConfig,
    /// Every declared feature, default columns included.
    features: Features,
    schema: arrow_schema::SchemaRef,
    data: RollingParquet,
    episodes_meta: RollingParquet,
    episodes_schema: arrow_schema::SchemaRef,
    /// One per video feature, in feature order.
    videos: Vec<video::VideoOut>,
    stat_features: StatFeatures,
    running: Vec<RunningStats>,
    pending_rows: Vec<EpisodeRow>,
    tasks: Vec<String>,
    task_ids: HashMap<String, i64>,
    /// Tasks first seen in the episode being written.
    new_tasks: Vec<String>,
    episode: Option<EpisodeBuffer>,
    total_episodes: u64,
    total_frames: u64,
    /// Why the writer stopped, after an error that left an episode half written.
    failed: Option<String>,
}

fn remove_dir(path: &Path) -> Result<()> {
    match std::fs::remove_dir_all(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(DatasetError::io(path, e)),
    }
}

impl std::fmt::Debug for DatasetWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DatasetWriter")
            .field("root", &self.root)
            .field("episodes", &self.total_episodes)
            .field("frames", &self.total_frames)
            .finish()
    }
}

impl DatasetWriter {
    /// Starts a dataset at `root` with these features (the default columns
    /// are added). `root` must not exist unless `config.overwrite`.
    pub fn create(
        root: impl AsRef<Path>,
        features: &Features,
        config: WriterConfig,
    ) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let name = root
            .file_name()
            .ok_or_else(|| {
                DatasetError::invalid(
                    Problem::Usage,
                    Location::file(&root),
                    "dataset path has no final component",
                )
            })?
            .to_string_lossy()
            .to_string();
        let partial = root.with_file_name(format!(".{name}.partial"));
        for p in [&root, &partial] {
            if p.exists() {
                if config.overwrite {
                    remove_dir(p)?;
                } else {
                    return Err(DatasetError::invalid(
                        Problem::AlreadyExists,
                        Location::file(p),
                        "exists already; remove it or ask for overwrite",
                    ));
                }
            }
        }
        if !(config.fps.is_finite() && config.fps > 0.0) {
            return Err(DatasetError::invalid(
                Problem::Usage,
                Location::default(),
                format!("fps must be positive, got {}", config.fps),
            ));
        }
        if config.chunks_size == 0 || config.data_files_size_in_mb == 0 {
            return Err(DatasetError::invalid(
                Problem::Usage,
                Location::default(),
                "chunks_size and data_files_size_in_mb must be at least 1",
            ));
        }
        let features = features.with_defaults();
        features.check(&Location::default())?;
        features.check_defaults(&Location::default(), true)?;
        if !features.video_keys().is_empty() && config.video_files_size_in_mb == 0 {
            return Err(DatasetError::invalid(
                Problem::Usage,
                Location::default(),
                "video_files_size_in_mb must be at least 1",
            ));
        }
        crate::labels::label_columns(&features, &Location::default())?;
        let schema = Arc::new(data_schema(&features)?);
        std::fs::create_dir_all(partial.join("meta")).map_err(|e| DatasetError::io(&partial, e))?;
        let cap = config.data_files_size_in_mb * 1024 * 1024;
        let data = RollingParquet::new(
            &partial,
            crate::info::V30_DATA_PATH,
            schema.clone(),
            data_props(&features),
            cap,
            config.chunks_size,
        );
        let stat_features: StatFeatures = features
            .iter()
            .filter_map(|(n, f)| match f.dtype {
                DType::Image | DType::Video => Some((n.to_string(), StatLayout::Image)),
                ref d if d.is_numeric() => Some((n.to_string(), StatLayout::Vector)),
                _ => None,
            })
            .collect();
        let running = stat_features
            .iter()
            .map(|(n, layout)| match layout {
                StatLayout::Image => RunningStats::Image(Default::default()),
                StatLayout::Vector => RunningStats::Numeric(RunningNumeric::new(
                    features.get(n).expect("declared").numel(),
                )),
            })
            .collect();
        let video_keys: Vec<String> = features
            .video_keys()
            .iter()
            .map(|k| k.to_string())
            .collect();
        let episodes_schema = meta::episodes_schema(&video_keys, &stat_features);
        let videos = video_keys
            .iter()
            .map(|k| {
                video::VideoOut::new(
                    k,
                    &partial,
                    config.video.clone(),
                    config.fps,
                    config.video_files_size_in_mb * 1024 * 1024,
                    config.chunks_size,
                )
            })
            .collect();
        let episodes_meta = RollingParquet::new(
            &partial,
            V30_EPISODES_PATH,
            episodes_schema.clone(),
            snappy_props().build(),
            cap,
            config.chunks_size,
        );
        Ok(DatasetWriter {
            root,
            partial,
            config,
            features,
            schema,
            data,
            episodes_meta,
            episodes_schema,
            videos,
            stat_features,
            running,
            pending_rows: Vec::new(),
            tasks: Vec::new(),
            task_ids: HashMap::new(),
            new_tasks: Vec::new(),
            episode: None,
            total_episodes: 0,
            total_frames: 0,
            failed: None,
        })
    }

    /// The declared features, default columns included.
    pub fn features(&self) -> &Features {
        &self.features
    }

    /// Where the dataset is being written until `finish` renames it.
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }

    fn usage(&self, detail: &str) -> DatasetError {
        DatasetError::invalid(
            Problem::Usage,
            Location::episode(self.total_episodes),
            detail,
        )
    }

    pub fn begin_episode(&mut self) -> Result<()> {
        self.check_usable()?;
        if self.episode.is_some() {
            return Err(
                self.usage("begin_episode called while an episode is open; end or abort it first")
            );
        }
        self.episode = Some(EpisodeBuffer::new(&self.features));
        Ok(())
    }

    /// Appends one frame: a value for every feature the caller declared, and
    /// the frame's task text. A rejected frame changes nothing.
    pub fn push_frame(&mut self, values: &Values, task: &str) -> Result<()> {
        self.check_usable()?;
        let episode_index = self.total_episodes;
        let Some(ep) = self.episode.as_mut() else {
            return Err(
                self.usage("push_frame called outside an episode; call begin_episode first")
            );
        };
        let at = Location::episode(episode_index).with_frame(ep.frames as u64);
        let task_index = match self.task_ids.get(task) {
            Some(&i) => i,
            None => match self.new_tasks.iter().position(|t| t == task) {
                Some(p) => (self.tasks.len() + p) as i64,
                None => (self.tasks.len() + self.new_tasks.len()) as i64,
            },
        };
        ep.push(&self.features, values, task_index, &at)?;
        if task_index as usize == self.tasks.len() + self.new_tasks.len() {
            self.new_tasks.push(task.to_string());
        }
        Ok(())
    }

    /// Gives the open episode's video of camera `key` as an encoded file
    /// of `frames` frames (moved into the dataset at `end_episode`) instead
    /// of encoding the frames pushed: how a merge copies video without
    /// re-encoding it. The frames must still be pushed, for the statistics.
    pub fn set_episode_video(&mut self, key: &str, part: &Path, frames: u64) -> Result<()> {
        self.check_usable()?;
        if self.features.get(key).map(|f| &f.dtype) != Some(&DType::Video) {
            return Err(DatasetError::invalid(
                Problem::Usage,
                Location::episode(self.total_episodes).with_field(key),
                "not a video feature of this dataset",
            ));
        }
        let Some(ep) = self.episode.as_mut() else {
            return Err(self.usage("set_episode_video called outside an episode"));
        };
        ep.encoded.retain(|(k, _, _)| k != key);
        ep.encoded
            .push((key.to_string(), part.to_path_buf(), frames));
        Ok(())
    }

    /// Drops the open episode's frames (and tasks only it used).
    pub fn abort_episode(&mut self) {
        self.episode = None;
        self.new_tasks.clear();
    }

    /// Writes the open episode as one row group of the current data file.
    pub fn end_episode(&mut self) -> Result<EpisodeSummary> {
        self.check_usable()?;
        let Some(ep) = self.episode.take() else {
            return Err(self.usage("end_episode called with no open episode"));
        };
        if ep.frames == 0 {
            self.new_tasks.clear();
            return Err(self.usage("an episode needs at least one frame"));
        }
        if let Some((key, part, n)) = ep.encoded.iter().find(|(_, _, n)| *n != ep.frames as u64) {
            self.new_tasks.clear();
            return Err(DatasetError::invalid(
                Problem::Usage,
                Location::file(part)
                    .with_episode(self.total_episodes)
                    .with_field(key),
                format!(
                    "the encoded video has {n} frames, the episode {}",
                    ep.frames
                ),
            ));
        }
        let written = self.write_episode(ep);
        if let Err(e) = &written {
            // Some of the episode may be on disk and some not: refuse to go on.
            self.failed = Some(e.to_string());
        }
        written
    }

    /// An error the writer cannot recover from makes every later call fail,
    /// so that a dataset with a half-written episode is never finished.
    fn check_usable(&self) -> Result<()> {
        match &self.failed {
            None => Ok(()),
            Some(why) => Err(self.usage(&format!(
                "the writer failed earlier ({why}); {} is incomplete and will not be finished",
                self.partial.display()
            ))),
        }
    }

    fn write_episode(&mut self, ep: EpisodeBuffer) -> Result<EpisodeSummary> {
        let episode_index = self.total_episodes as i64;
        let from = self.total_frames as i64;
        let n = ep.frames;
        let generated = self.default_columns(&ep, episode_index, from);
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(self.schema.fields().len());
        let mut ep_stats: Vec<FeatureStats> = Vec::with_capacity(self.stat_features.len());
        let mut numeric_of: HashMap<&str, &NumericVec> = HashMap::new();
        for (name, col) in &ep.columns {
            if let ColumnBuffer::Numeric(v) = col {
                numeric_of.insert(name, v);
            }
        }
        for (name, v) in &generated {
            numeric_of.insert(name, v);
        }
        for field in self.schema.fields() {
            let name = field.name().as_str();
            let col = match ep.columns.iter().find(|(n, _)| n == name) {
                Some((_, c)) => c.to_array(field),
                None => {
                    let (_, v) = generated
                        .iter()
                        .find(|(n, _)| *n == name)
                        .expect("default column");
                    ColumnBuffer::Numeric(v.clone()).to_array(field)
                }
            };
            columns.push(col);
        }
        for (name, _) in &self.stat_features {
            let f = self.features.get(name).expect("declared");
            let s = match ep.columns.iter().find(|(n, _)| n == name) {
                Some((_, col)) => col
                    .stats(f)
                    .expect("features with stats have a numeric or image buffer"),
                None => crate::stats::numeric_stats(numeric_of[name.as_str()], f.numel()),
            };
            ep_stats.push(s);
        }
        let batch = RecordBatch::try_new(self.schema.clone(), columns)
            .map_err(|e| DatasetError::arrow(&self.partial, e))?;
        let (chunk, file) = self.data.write(&batch)?;
        // Every camera's encoder runs before the first is waited for.
        let mut pending = Vec::with_capacity(self.videos.len());
        for out in &self.videos {
            if ep.encoded.iter().any(|(k, _, _)| k == out.key()) {
                pending.push(None);
                continue;
            }
            let frames = ep.columns.iter().find_map(|(n, c)| match c {
                ColumnBuffer::Frames { frames, .. } if n == out.key() => Some(frames),
                _ => None,
            });
            let frames = frames.expect("one frame buffer per video feature");
            pending.push(Some(out.start_episode(episode_index as u64, frames)?));
        }
        let mut videos = Vec::with_capacity(self.videos.len());
        for (out, p) in self.videos.iter_mut().zip(pending) {
            let place = match p {
                Some(p) => out.finish_episode(p)?,
                None => {
                    let (_, part, frames) = ep
                        .encoded
                        .iter()
                        .find(|(k, _, _)| k == out.key())
                        .expect("checked above");
                    out.add_encoded(episode_index as u64, part, *frames)?
                }
            };
            videos.push(place);
        }
        for (i, (name, _)) in self.stat_features.iter().enumerate() {
            match &mut self.running[i] {
                RunningStats::Numeric(r) => r.add_episode(numeric_of[name.as_str()], &ep_stats[i]),
                RunningStats::Image(h) => {
                    if let Some((
                        _,
                        ColumnBuffer::Images { hist, .. } | ColumnBuffer::Frames { hist, .. },
                    )) = ep.columns.iter().find(|(n, _)| n == name)
                    {
                        h.merge(hist);
                    }
                }
            }
        }
        let mut ep_tasks: Vec<String> = Vec::new();
        self.tasks.append(&mut self.new_tasks);
        for &t in &ep.task_indices {
            let task = &self.tasks[t as usize];
            if !ep_tasks.contains(task) {
                ep_tasks.push(task.clone());
            }
        }
        for t in &self.tasks[self.task_ids.len()..] {
            self.task_ids.insert(t.clone(), self.task_ids.len() as i64);
        }
        self.pending_rows.push(EpisodeRow {
            index: episode_index,
            tasks: ep_tasks,
            length: n as i64,
            data_chunk: chunk as i64,
            data_file: file as i64,
            from,
            to: from + n as i64,
            videos,
            stats: ep_stats,
            meta_chunk: 0,
            meta_file: 0,
        });
        self.total_episodes += 1;
        self.total_frames += n as u64;
        self.take_video_starts();
        // With video, a row's timestamps are final once its camera files
        // are joined, so the rows wait for `finish`.
        if self.pending_rows.len() >= EPISODE_ROWS_PER_BATCH && self.videos.is_empty() {
            self.flush_episode_rows()?;
        }
        Ok(EpisodeSummary {
            episode_index: episode_index as u64,
            length: n as u64,
            data_chunk: chunk,
            data_file: file,
        })
    }

    /// timestamp, frame_index, episode_index, index, task_index of the episode.
    fn default_columns(
        &self,
        ep: &EpisodeBuffer,
        episode_index: i64,
        from: i64,
    ) -> Vec<(&'static str, NumericVec)> {
        let n = ep.frames as i64;
        let fps = self.config.fps;
        vec![
            (
                features::TIMESTAMP,
                NumericVec::Float32((0..n).map(|i| (i as f64 / fps) as f32).collect()),
            ),
            (features::FRAME_INDEX, NumericVec::Int64((0..n).collect())),
            (
                features::EPISODE_INDEX,
                NumericVec::Int64(vec![episode_index; n as usize]),
            ),
            (
                features::INDEX,
                NumericVec::Int64((from..from + n).collect()),
            ),
            (
                features::TASK_INDEX,
                NumericVec::Int64(ep.task_indices.clone()),
            ),
        ]
    }

    /// Puts the starts the joined camera files have into the waiting rows.
    fn take_video_starts(&mut self) {
        let fps = self.config.fps;
        for (c, out) in self.videos.iter_mut().enumerate() {
            for (episode, start) in out.starts.drain(..) {
                if let Some(row) = self
                    .pending_rows
                    .iter_mut()
                    .find(|r| r.index == episode as i64)
                {
                    let place = &mut row.videos[c];
                    place.from_timestamp = start;
                    place.to_timestamp = start + row.length as f64 / fps;
                }
            }
        }
    }

    fn flush_episode_rows(&mut self) -> Result<()> {
        if self.pending_rows.is_empty() {
            return Ok(());
        }
        let arrow_err = |e| DatasetError::arrow(&self.partial, e);
        // A row records which meta file holds it, known once the file is chosen.
        let sized = meta::episodes_batch(
            &self.episodes_schema,
            &self.stat_features,
            &self.pending_rows,
        )
        .map_err(arrow_err)?;
        let (chunk, file) = self
            .episodes_meta
            .place(sized.get_array_memory_size() as u64)?;
        for row in &mut self.pending_rows {
            row.meta_chunk = chunk as i64;
            row.meta_file = file as i64;
        }
        let batch = meta::episodes_batch(
            &self.episodes_schema,
            &self.stat_features,
            &self.pending_rows,
        )
        .map_err(arrow_err)?;
        self.episodes_meta.write_placed(&batch)?;
        self.pending_rows.clear();
        Ok(())
    }

    /// Writes the meta files and renames the dataset into place.
    pub fn finish(mut self) -> Result<WriteSummary> {
        self.check_usable()?;
        if self.episode.is_some() {
            return Err(self.usage("finish called with an open episode; end or abort it first"));
        }
        for out in &mut self.videos {
            out.close(self.total_episodes)?;
        }
        self.take_video_starts();
        self.flush_episode_rows()?;
        let data_files = self.data.finish()?;
        self.episodes_meta.finish()?;
        let meta_dir = self.partial.join("meta");
        meta::write_tasks(&meta_dir.join("tasks.parquet"), &self.tasks)?;
        let stats: Vec<(String, FeatureStats)> = self
            .stat_features
            .iter()
            .zip(&self.running)
            .map(|((name, _), r)| {
                let s = match r {
                    RunningStats::Numeric(n) => n.finish(),
                    RunningStats::Image(h) => image_stats(h),
                };
                (name.clone(), s)
            })
            .collect();
        meta::write_json(&meta_dir.join("stats.json"), &meta::stats_json(&stats))?;
        let mut info = Info::new_v30(
            self.config.fps,
            self.config.robot_type.clone(),
            self.features.clone(),
        );
        info.total_episodes = self.total_episodes;
        info.total_frames = self.total_frames;
        info.total_tasks = self.tasks.len() as u64;
        info.chunks_size = self.config.chunks_size;
        info.data_files_size_in_mb = Some(self.config.data_files_size_in_mb);
        if !self.videos.is_empty() {
            info.video_path = Some(crate::info::V30_VIDEO_PATH.to_string());
            info.video_files_size_in_mb = Some(self.config.video_files_size_in_mb);
            for key in info
                .features
                .video_keys()
                .iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
            {
                let f = info.features.get_mut(&key).expect("declared");
                if f.info.is_none() {
                    f.info = Some(video_info(f, self.config.fps, &self.config.video));
                }
            }
        }
        info.splits
            .insert("train".into(), format!("0:{}", self.total_episodes).into());
        // info.json last: a dataset without it never reads as complete.
        meta::write_json(
            &meta_dir.join("info.json"),
            &serde_json::to_value(&info).expect("info serializes"),
        )?;
        std::fs::rename(&self.partial, &self.root).map_err(|e| DatasetError::io(&self.root, e))?;
        Ok(WriteSummary {
            root: self.root.clone(),
            episodes: self.total_episodes,
            frames: self.total_frames,
            tasks: self.tasks.len() as u64,
            data_files,
        })
    }
}

/// The `info` LeRobot records for a video feature.
fn video_info(
    f: &crate::Feature,
    fps: f64,
    opts: &crate::video::encode::EncodeOptions,
) -> serde_json::Value {
    let (h, w, c) = f.image_hwc().expect("checked video feature");
    let codec = match opts.codec.as_str() {
        "libsvtav1" | "libaom-av1" | "librav1e" => "av1",
        "libx264" => "h264",
        "libx265" => "hevc",
        other => other,
    };
    serde_json::json!({
        "video.height": h,
        "video.width": w,
        "video.codec": codec,
        "video.pix_fmt": opts.pix_fmt,
        "video.is_depth_map": false,
        "video.fps": fps,
        "video.channels": c,
        "has_audio": false,
    })
}

#[cfg(test)]
mod tests;
