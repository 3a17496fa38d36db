//! The episode table: which frames and files each episode occupies, loaded
//! from `meta/episodes/*.parquet` (v3.0) or `meta/episodes.jsonl` (v2.1), and
//! the task list from `meta/tasks.parquet` or `meta/tasks.jsonl`.

use crate::columns::{flatten, strings};
use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::DType;
use crate::info::{Info, format_path};
use arrow_array::cast::AsArray;
use arrow_array::{Array, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Where one camera's frames of an episode sit inside a video file.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoSpan {
    pub key: String,
    /// Relative to the dataset root.
    pub path: PathBuf,
    pub from_timestamp: f64,
    pub to_timestamp: f64,
}

/// One episode of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeInfo {
    pub index: u64,
    pub length: u64,
    pub tasks: Vec<String>,
    /// Global frame range `[from, to)` (the `index` column).
    pub from: u64,
    pub to: u64,
    /// The data file, relative to the dataset root.
    pub data_path: PathBuf,
    /// The row of frame 0 inside its data file.
    pub first_row: u64,
    pub videos: Vec<VideoSpan>,
}

fn malformed(path: &Path, detail: impl Into<String>) -> DatasetError {
    DatasetError::invalid(Problem::MalformedMeta, Location::file(path), detail)
}

fn read_parquet(path: &Path, wanted: &dyn Fn(&str) -> bool) -> Result<Vec<RecordBatch>> {
    let file = std::fs::File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let b = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| DatasetError::parquet(path, e))?;
    let idx: Vec<usize> = b
        .schema()
        .fields()
        .iter()
        .enumerate()
        .filter(|(_, f)| wanted(f.name()))
        .map(|(i, _)| i)
        .collect();
    let mask = ProjectionMask::roots(b.parquet_schema(), idx);
    let r = b
        .with_projection(mask)
        .build()
        .map_err(|e| DatasetError::parquet(path, e))?;
    r.collect::<Result<Vec<_>, _>>()
        .map_err(|e| DatasetError::arrow(path, e))
}

/// A column of one number per row, without nulls, as f64; `integers`
/// refuses floats and booleans. `first_row` is the table row of the batch's
/// first row, for messages.
fn scalars(
    batch: &RecordBatch,
    name: &str,
    path: &Path,
    first_row: usize,
    integers: bool,
) -> Result<Vec<f64>> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| malformed(path, format!("missing column {name:?}")))?;
    let kind_ok =
        |d: DType| !integers || !matches!(d, DType::Float32 | DType::Float64 | DType::Bool);
    let flat = flatten(col.as_ref())
        .filter(|f| f.rows.iter().all(|r| r.len() == 1) && kind_ok(f.values.dtype()));
    let what = if integers { "integers" } else { "numbers" };
    let flat = flat.ok_or_else(|| {
        malformed(
            path,
            format!("column {name:?} must be {what}, is {}", col.data_type()),
        )
    })?;
    let null_row = (0..col.len())
        .find(|&r| col.is_null(r))
        .or(flat.first_null.map(|e| flat.row_of(e)));
    if let Some(r) = null_row {
        return Err(malformed(
            path,
            format!("column {name:?}, row {}: null", first_row + r),
        ));
    }
    Ok(flat.values.to_f64_vec())
}

/// A column of non-negative integers (any integer width).
fn counts(batch: &RecordBatch, name: &str, path: &Path, first_row: usize) -> Result<Vec<u64>> {
    scalars(batch, name, path, first_row, true)?
        .into_iter()
        .enumerate()
        .map(|(r, x)| {
            if x < 0.0 {
                return Err(malformed(
                    path,
                    format!("column {name:?}, row {}: {x} is negative", first_row + r),
                ));
            }
            Ok(x as u64)
        })
        .collect()
}

fn string_lists(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Vec<String>>> {
    let col = batch
        .column_by_name(name)
        .ok_or_else(|| malformed(path, format!("missing column {name:?}")))?;
    let out = match col.data_type() {
        DataType::List(_) => col
            .as_list::<i32>()
            .iter()
            .map(|v| v.and_then(|a| strings(a.as_ref())))
            .collect::<Option<Vec<_>>>(),
        DataType::LargeList(_) => col
            .as_list::<i64>()
            .iter()
            .map(|v| v.and_then(|a| strings(a.as_ref())))
            .collect(),
        _ => None,
    };
    out.ok_or_else(|| {
        malformed(
            path,
            format!(
                "column {name:?} must be a list of strings, is {}",
                col.data_type()
            ),
        )
    })
}

/// Files under `dir` named `chunk-XXX/file-XXX.parquet`, in numeric order.
fn chunked_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut found: Vec<((u64, u64), PathBuf)> = Vec::new();
    let chunks = match std::fs::read_dir(dir) {
        Ok(c) => c,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(DatasetError::io(dir, e)),
    };
    for chunk in chunks {
        let chunk = chunk.map_err(|e| DatasetError::io(dir, e))?.path();
        let Some(ci) = chunk
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("chunk-"))
            .and_then(|n| n.parse::<u64>().ok())
        else {
            continue;
        };
        for f in std::fs::read_dir(&chunk).map_err(|e| DatasetError::io(&chunk, e))? {
            let f = f.map_err(|e| DatasetError::io(&chunk, e))?.path();
            let fi = f
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_prefix("file-"))
                .and_then(|n| n.strip_suffix(".parquet"))
                .and_then(|n| n.parse::<u64>().ok());
            if let Some(fi) = fi {
                found.push(((ci, fi), f));
            }
        }
    }
    found.sort();
    Ok(found.into_iter().map(|(_, p)| p).collect())
}

/// The v3.0 task list, indexed by task_index.
pub(crate) fn tasks_v30(root: &Path) -> Result<Vec<String>> {
    let path = root.join("meta/tasks.parquet");
    if !path.exists() {
        return Err(DatasetError::invalid(
            Problem::MissingFile,
            Location::file(&path),
            "task table is missing",
        ));
    }
    let batches = read_parquet(&path, &|_| true)?;
    let mut pairs = Vec::new();
    for b in &batches {
        let idx = counts(b, "task_index", &path, pairs.len())?;
        // The task text is the pandas index: "task" at LeRobot HEAD,
        // "__index_level_0__" in 0.4.0; take the string column.
        let text_col = b
            .schema()
            .fields()
            .iter()
            .find(|f| matches!(f.data_type(), DataType::Utf8 | DataType::LargeUtf8))
            .map(|f| f.name().clone())
            .ok_or_else(|| malformed(&path, "no string column holds the task text"))?;
        let col = b.column_by_name(&text_col).expect("found above");
        let texts = strings(col.as_ref()).expect("a string column");
        pairs.extend(idx.into_iter().zip(texts));
    }
    order_tasks(pairs, &path)
}

fn order_tasks(mut pairs: Vec<(u64, String)>, path: &Path) -> Result<Vec<String>> {
    pairs.sort_by_key(|(i, _)| *i);
    for (pos, (i, t)) in pairs.iter().enumerate() {
        if *i != pos as u64 {
            return Err(malformed(
                path,
                format!(
                    "task indices must be 0..{} without gaps; task {t:?} has index {i}",
                    pairs.len()
                ),
            ));
        }
    }
    Ok(pairs.into_iter().map(|(_, t)| t).collect())
}

/// The v3.0 episode table.
pub(crate) fn episodes_v30(root: &Path, info: &Info) -> Result<Vec<EpisodeInfo>> {
    let dir = root.join("meta/episodes");
    let files = chunked_files(&dir)?;
    if files.is_empty() && info.total_episodes > 0 {
        return Err(DatasetError::invalid(
            Problem::MissingFile,
            Location::file(&dir),
            format!(
                "no episode files, but info.json counts {} episodes",
                info.total_episodes
            ),
        ));
    }
    let video_keys = info.features.video_keys();
    let mut out = Vec::new();
    for path in &files {
        let wanted = |n: &str| {
            matches!(
                n,
                "episode_index"
                    | "tasks"
                    | "length"
                    | "data/chunk_index"
                    | "data/file_index"
                    | "dataset_from_index"
                    | "dataset_to_index"
            ) || n.starts_with("videos/")
        };
        for b in read_parquet(path, &wanted)? {
            let row0 = out.len();
            let index = counts(&b, "episode_index", path, row0)?;
            let length = counts(&b, "length", path, row0)?;
            let tasks = string_lists(&b, "tasks", path)?;
            let chunk = counts(&b, "data/chunk_index", path, row0)?;
            let file = counts(&b, "data/file_index", path, row0)?;
            let from = counts(&b, "dataset_from_index", path, row0)?;
            let to = counts(&b, "dataset_to_index", path, row0)?;
            let mut videos: Vec<Vec<VideoSpan>> = vec![Vec::new(); b.num_rows()];
            for key in &video_keys {
                let vc = counts(&b, &format!("videos/{key}/chunk_index"), path, row0)?;
                let vf = counts(&b, &format!("videos/{key}/file_index"), path, row0)?;
                let t0 = scalars(
                    &b,
                    &format!("videos/{key}/from_timestamp"),
                    path,
                    row0,
                    false,
                )?;
                let t1 = scalars(&b, &format!("videos/{key}/to_timestamp"), path, row0, false)?;
                let template = info.video_path.as_deref().ok_or_else(|| {
                    malformed(
                        &root.join(crate::info::INFO_PATH),
                        "video features but no video_path",
                    )
                })?;
                for r in 0..b.num_rows() {
                    let rel = format_path(
                        template,
                        &[
                            ("video_key", key),
                            ("chunk_index", &vc[r]),
                            ("file_index", &vf[r]),
                        ],
                    )
                    .map_err(|e| malformed(path, e))?;
                    videos[r].push(VideoSpan {
                        key: key.to_string(),
                        path: rel.into(),
                        from_timestamp: t0[r],
                        to_timestamp: t1[r],
                    });
                }
            }
            for r in 0..b.num_rows() {
                let rel = format_path(
                    &info.data_path,
                    &[("chunk_index", &chunk[r]), ("file_index", &file[r])],
                )
                .map_err(|e| malformed(&root.join(crate::info::INFO_PATH), e))?;
                out.push(EpisodeInfo {
                    index: index[r],
                    length: length[r],
                    tasks: tasks[r].clone(),
                    from: from[r],
                    to: to[r],
                    data_path: rel.into(),
                    first_row: 0,
                    videos: std::mem::take(&mut videos[r]),
                });
            }
        }
    }
    // Row of frame 0 in its file: a file holds its episodes back to back, so
    // the rows before an episode are those of the earlier episodes there.
    let mut rows_in: std::collections::HashMap<PathBuf, u64> = Default::default();
    let mut previous: Option<PathBuf> = None;
    for e in &mut out {
        let seen = rows_in.get(&e.data_path).copied();
        if seen.is_some() && previous.as_ref() != Some(&e.data_path) {
            return Err(malformed(
                &dir,
                format!(
                    "episode {} returns to {} after other files: a data file's episodes must be consecutive",
                    e.index,
                    e.data_path.display()
                ),
            ));
        }
        e.first_row = seen.unwrap_or(0);
        rows_in.insert(e.data_path.clone(), e.first_row + e.length);
        previous = Some(e.data_path.clone());
    }
    Ok(out)
}

#[derive(Deserialize)]
struct TaskLine {
    task_index: u64,
    task: String,
}

#[derive(Deserialize)]
struct EpisodeLine {
    episode_index: u64,
    #[serde(default)]
    tasks: Vec<String>,
    length: u64,
}

fn jsonl<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Vec<T>> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            DatasetError::invalid(
                Problem::MissingFile,
                Location::file(path),
                "required v2.1 meta file is missing",
            )
        } else {
            DatasetError::io(path, e)
        }
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| malformed(path, format!("line {}: {e}", i + 1)))
        })
        .collect()
}

pub(crate) fn tasks_v21(root: &Path) -> Result<Vec<String>> {
    let path = root.join("meta/tasks.jsonl");
    let lines: Vec<TaskLine> = jsonl(&path)?;
    order_tasks(
        lines.into_iter().map(|l| (l.task_index, l.task)).collect(),
        &path,
    )
}

pub(crate) fn episodes_v21(root: &Path, info: &Info) -> Result<Vec<EpisodeInfo>> {
    let path = root.join("meta/episodes.jsonl");
    let lines: Vec<EpisodeLine> = jsonl(&path)?;
    let info_path = root.join(crate::info::INFO_PATH);
    let mut from = 0u64;
    let mut out = Vec::with_capacity(lines.len());
    for l in lines {
        let to = from.checked_add(l.length).ok_or_else(|| {
            malformed(
                &path,
                format!(
                    "episode {}: length {} overflows the frame count",
                    l.episode_index, l.length
                ),
            )
        })?;
        let chunk = l.episode_index / info.chunks_size;
        let rel = format_path(
            &info.data_path,
            &[
                ("episode_chunk", &chunk),
                ("episode_index", &l.episode_index),
            ],
        )
        .map_err(|e| malformed(&info_path, e))?;
        let mut videos = Vec::new();
        for key in info.features.video_keys() {
            let template = info
                .video_path
                .as_deref()
                .ok_or_else(|| malformed(&info_path, "video features but no video_path"))?;
            let v = format_path(
                template,
                &[
                    ("episode_chunk", &chunk),
                    ("video_key", &key),
                    ("episode_index", &l.episode_index),
                ],
            )
            .map_err(|e| malformed(&info_path, e))?;
            videos.push(VideoSpan {
                key: key.to_string(),
                path: v.into(),
                from_timestamp: 0.0,
                to_timestamp: l.length as f64 / info.fps,
            });
        }
        out.push(EpisodeInfo {
            index: l.episode_index,
            length: l.length,
            tasks: l.tasks,
            from,
            to,
            data_path: rel.into(),
            first_row: 0,
            videos,
        });
        from = to;
    }
    Ok(out)
}

/// Checks the table against info.json: episodes 0..N in order, contiguous
/// global ranges, totals that agree.
pub(crate) fn check_table(root: &Path, info: &Info, episodes: &[EpisodeInfo]) -> Result<()> {
    let table = match info.codebase_version.as_str() {
        crate::info::V21 => root.join("meta/episodes.jsonl"),
        _ => root.join("meta/episodes"),
    };
    let at = Location::file(&table);
    let mut expected_from = 0;
    for (pos, e) in episodes.iter().enumerate() {
        let here = at.clone().with_episode(e.index);
        if e.index != pos as u64 {
            return Err(DatasetError::invalid(
                Problem::IndexMismatch,
                here,
                format!(
                    "episode indices out of order: position {pos} holds episode {}",
                    e.index
                ),
            ));
        }
        if e.to < e.from || e.to - e.from != e.length {
            return Err(DatasetError::invalid(
                Problem::IndexMismatch,
                here,
                format!(
                    "frame range {}..{} does not match length {}",
                    e.from, e.to, e.length
                ),
            ));
        }
        if e.from != expected_from {
            return Err(DatasetError::invalid(
                Problem::IndexMismatch,
                here,
                format!(
                    "starts at global frame {}, expected {expected_from}",
                    e.from
                ),
            ));
        }
        expected_from = e.to;
    }
    let info_at = Location::file(root.join(crate::info::INFO_PATH));
    if episodes.len() as u64 != info.total_episodes {
        return Err(DatasetError::invalid(
            Problem::MalformedMeta,
            info_at.with_field("total_episodes"),
            format!(
                "says {}, the episode table has {}",
                info.total_episodes,
                episodes.len()
            ),
        ));
    }
    if expected_from != info.total_frames {
        return Err(DatasetError::invalid(
            Problem::MalformedMeta,
            info_at.with_field("total_frames"),
            format!(
                "says {}, the episodes add up to {expected_from}",
                info.total_frames
            ),
        ));
    }
    Ok(())
}
