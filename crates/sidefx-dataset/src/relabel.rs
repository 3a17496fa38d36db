//! Labels in and out of a dataset. [`apply`] writes a labeled copy: the
//! data files gain (or have replaced) the `side_effect` and
//! `side_effect.kind` columns, info.json, stats.json and the episode
//! table's statistics follow, and every other file — the camera videos
//! first of all — is the original's bytes, hard-linked where the file
//! system allows and copied where it does not. [`export`] reads the labels
//! back out as a label file.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{Feature, Features};
use crate::label_file::{DatasetShape, EpisodeLabels, LabelFile};
use crate::labels::{SIDE_EFFECT, SIDE_EFFECT_KIND, add_label_features};
use crate::reader::Dataset;
use crate::stats::{FeatureStats, StatLayout, numeric_stats};
use crate::value::NumericVec;
use arrow_array::cast::AsArray;
use arrow_array::types::Int64Type;
use arrow_array::{ArrayRef, BooleanArray, Int64Array, RecordBatch};
use arrow_schema::{Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::Value as Json;
use sidefx_core::StepLabel;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ApplyOptions {
    /// Write episodes no one has reviewed as free of side effects, instead
    /// of refusing.
    pub allow_unreviewed: bool,
    /// Replace an existing output.
    pub overwrite: bool,
}

#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ApplySummary {
    pub episodes: u64,
    pub positive_frames: u64,
    /// Episodes written without review (only with `allow_unreviewed`).
    pub unreviewed: Vec<u64>,
    pub data_files: u64,
    /// Files carried over unchanged: hard links and copies.
    pub linked: u64,
    pub copied: u64,
}

/// The dataset's labels as a label file: every episode reviewed when the
/// dataset carries labels, none when it does not.
pub fn export(ds: &Dataset) -> Result<LabelFile> {
    let mut file = LabelFile::new(shape(ds));
    for ep in &mut file.episodes {
        if let Some(labels) = ds.labels(ep.episode_index)? {
            ep.reviewed = true;
            ep.intervals = LabelFile::intervals_from(ep.episode_index, &labels);
        }
    }
    Ok(file)
}

fn shape(ds: &Dataset) -> DatasetShape {
    DatasetShape {
        fps: ds.fps(),
        episodes: ds.num_episodes() as u64,
        frames: ds.num_frames(),
    }
}

fn bad(path: &Path, detail: impl Into<String>) -> DatasetError {
    DatasetError::invalid(Problem::BadLabel, Location::file(path), detail)
}

/// Writes `out`, a copy of `ds` labeled by `labels` (read from `labels_path`,
/// which errors name).
pub fn apply(
    ds: &Dataset,
    labels: &LabelFile,
    labels_path: &Path,
    out: &Path,
    opts: ApplyOptions,
) -> Result<ApplySummary> {
    let want = shape(ds);
    if labels.dataset.episodes != want.episodes
        || labels.dataset.frames != want.frames
        || (labels.dataset.fps - want.fps).abs() > 1e-9
    {
        return Err(bad(
            labels_path,
            format!(
                "made for a dataset of {} episodes, {} frames at {} fps; {} has {}, {} at {}",
                labels.dataset.episodes,
                labels.dataset.frames,
                labels.dataset.fps,
                ds.root().display(),
                want.episodes,
                want.frames,
                want.fps
            ),
        ));
    }
    labels.check(labels_path)?;
    let mut summary = ApplySummary {
        episodes: want.episodes,
        ..Default::default()
    };
    let mut per_episode = Vec::with_capacity(ds.num_episodes());
    for ep in ds.episodes() {
        let reviewed = labels
            .episodes
            .get(ep.index as usize)
            .is_some_and(|e: &EpisodeLabels| e.reviewed);
        if !reviewed {
            summary.unreviewed.push(ep.index);
        }
        let l = labels.frame_labels(ep.index, ep.length, labels_path)?;
        summary.positive_frames += l.iter().filter(|l| l.is_positive()).count() as u64;
        per_episode.push(l);
    }
    if !summary.unreviewed.is_empty() && !opts.allow_unreviewed {
        let list: Vec<String> = summary
            .unreviewed
            .iter()
            .take(10)
            .map(u64::to_string)
            .collect();
        return Err(bad(
            labels_path,
            format!(
                "{} episodes are not reviewed (episodes {}{}); review them or allow unreviewed episodes to be written as free of side effects",
                summary.unreviewed.len(),
                list.join(", "),
                if summary.unreviewed.len() > 10 {
                    ", …"
                } else {
                    ""
                }
            ),
        ));
    }
    let stats: Vec<[FeatureStats; 2]> = per_episode.iter().map(|l| label_stats(l)).collect();

    let partial = prepare_output(out, opts.overwrite)?;
    let result = (|| {
        let mut files = Vec::new();
        list_files(ds.root(), Path::new(""), &mut files)?;
        for rel in &files {
            let (src, dst) = (ds.root().join(rel), partial.join(rel));
            if let Some(dir) = dst.parent() {
                std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
            }
            let name = rel.to_string_lossy();
            if name.starts_with("data/") && name.ends_with(".parquet") {
                relabel_data_file(&src, &dst, &per_episode)?;
                summary.data_files += 1;
            } else if name.starts_with("meta/episodes/") && name.ends_with(".parquet") {
                restat_episode_table(&src, &dst, &stats)?;
            } else if name == "meta/episodes_stats.jsonl" {
                restat_jsonl(&src, &dst, &stats)?;
            } else if name == "meta/stats.json" {
                restat_json(&src, &dst, &stats)?;
            } else if name == crate::info::INFO_PATH {
                // Written last, below.
            } else if link_or_copy(&src, &dst)? {
                summary.linked += 1;
            } else {
                summary.copied += 1;
            }
        }
        relabel_info(
            &ds.root().join(crate::info::INFO_PATH),
            &partial.join(crate::info::INFO_PATH),
        )?;
        std::fs::rename(&partial, out).map_err(|e| DatasetError::io(out, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&partial);
    }
    result.map(|()| summary)
}

/// The hidden `.NAME.partial` sibling the copy is written in.
fn prepare_output(out: &Path, overwrite: bool) -> Result<PathBuf> {
    let partial = sidefx_core::atomic::partial_path(out);
    for p in [out, partial.as_path()] {
        if p.exists() {
            if overwrite || p == partial {
                std::fs::remove_dir_all(p).map_err(|e| DatasetError::io(p, e))?;
            } else {
                return Err(DatasetError::invalid(
                    Problem::AlreadyExists,
                    Location::file(p),
                    "exists already; remove it or ask for overwrite",
                ));
            }
        }
    }
    std::fs::create_dir_all(&partial).map_err(|e| DatasetError::io(&partial, e))?;
    Ok(partial)
}

/// Every file under `dir`, relative to the dataset root, in name order.
fn list_files(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let dir = root.join(rel);
    let mut entries: Vec<_> = std::fs::read_dir(&dir)
        .map_err(|e| DatasetError::io(&dir, e))?
        .collect::<std::io::Result<_>>()
        .map_err(|e| DatasetError::io(&dir, e))?;
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let path = rel.join(e.file_name());
        let ty = e
            .file_type()
            .map_err(|err| DatasetError::io(e.path(), err))?;
        if ty.is_dir() {
            list_files(root, &path, out)?;
        } else {
            out.push(path);
        }
    }
    Ok(())
}

/// A hard link when the file system allows one (true), else a copy.
pub(crate) fn link_or_copy(src: &Path, dst: &Path) -> Result<bool> {
    if std::fs::hard_link(src, dst).is_ok() {
        return Ok(true);
    }
    std::fs::copy(src, dst).map_err(|e| DatasetError::io(src, e))?;
    Ok(false)
}

/// Per-episode statistics of the two label columns.
fn label_stats(labels: &[StepLabel]) -> [FeatureStats; 2] {
    let (flag, kind) = columns(labels);
    [numeric_stats(&flag, 1), numeric_stats(&kind, 1)]
}

fn columns(labels: &[StepLabel]) -> (NumericVec, NumericVec) {
    (
        NumericVec::Bool(labels.iter().map(|l| l.is_positive()).collect()),
        NumericVec::Int64(labels.iter().map(|l| l.stored_kind_id()).collect()),
    )
}

fn label_features() -> Features {
    let mut f = Features::new();
    add_label_features(&mut f);
    f
}

fn is_label_column(name: &str) -> bool {
    name == SIDE_EFFECT || name == SIDE_EFFECT_KIND
}

fn int64_column<'a>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a Int64Array> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_primitive_opt::<Int64Type>())
        .ok_or_else(|| {
            DatasetError::invalid(
                Problem::SchemaMismatch,
                Location::file(path).with_field(name),
                "no int64 column of this name",
            )
        })
}

/// A data file with the label columns (re)written from `labels`, row group
/// by row group as the original had them.
fn relabel_data_file(src: &Path, dst: &Path, labels: &[Vec<StepLabel>]) -> Result<()> {
    let file = std::fs::File::open(src).map_err(|e| DatasetError::io(src, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| DatasetError::parquet(src, e))?;
    let groups: Vec<usize> = builder
        .metadata()
        .row_groups()
        .iter()
        .map(|g| g.num_rows() as usize)
        .collect();
    let old = builder.schema().clone();
    let feats = label_features();
    let mut fields: Vec<Field> = old
        .fields()
        .iter()
        .filter(|f| !is_label_column(f.name()))
        .map(|f| f.as_ref().clone())
        .collect();
    for (name, f) in feats.iter() {
        fields.push(crate::schema::arrow_field(name, f)?.expect("label features have columns"));
    }
    let mut meta = old.metadata().clone();
    if let Some(hf) = meta.get("huggingface") {
        let mut json: Json = serde_json::from_str(hf).map_err(|e| {
            DatasetError::invalid(
                Problem::MalformedMeta,
                Location::file(src),
                format!("the huggingface schema metadata is not JSON: {e}"),
            )
        })?;
        if let Some(map) = json
            .pointer_mut("/info/features")
            .and_then(Json::as_object_mut)
        {
            for (name, f) in feats.iter() {
                map.insert(
                    name.to_string(),
                    crate::schema::hf_feature(f).expect("scalar"),
                );
            }
        }
        meta.insert("huggingface", json.to_string());
    }
    let schema = Arc::new(Schema::new(fields).with_metadata(meta));
    let props = crate::writer::data_props(&Features::new());
    let out = std::fs::File::create(dst).map_err(|e| DatasetError::io(dst, e))?;
    let mut w = ArrowWriter::try_new(out, schema.clone(), Some(props))
        .map_err(|e| DatasetError::parquet(dst, e))?;
    for (g, rows) in groups.iter().enumerate() {
        let file = std::fs::File::open(src).map_err(|e| DatasetError::io(src, e))?;
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .and_then(|b| {
                b.with_row_groups(vec![g])
                    .with_batch_size(rows.max(&1).to_owned())
                    .build()
            })
            .map_err(|e| DatasetError::parquet(src, e))?;
        for batch in reader {
            let batch = batch.map_err(|e| DatasetError::arrow(src, e))?;
            let eps = int64_column(&batch, crate::features::EPISODE_INDEX, src)?;
            let frames = int64_column(&batch, crate::features::FRAME_INDEX, src)?;
            let mut row_labels = Vec::with_capacity(batch.num_rows());
            for r in 0..batch.num_rows() {
                let (e, f) = (eps.value(r), frames.value(r));
                let label = usize::try_from(e)
                    .ok()
                    .and_then(|e| labels.get(e))
                    .and_then(|l| usize::try_from(f).ok().and_then(|f| l.get(f)))
                    .ok_or_else(|| {
                        DatasetError::invalid(
                            Problem::IndexMismatch,
                            Location::file(src).with_frame(f.max(0) as u64),
                            format!("row {r} names episode {e}, frame {f}, which the episode table does not have"),
                        )
                    })?;
                row_labels.push(*label);
            }
            let mut cols: Vec<ArrayRef> = old
                .fields()
                .iter()
                .zip(batch.columns())
                .filter(|(f, _)| !is_label_column(f.name()))
                .map(|(_, c)| c.clone())
                .collect();
            cols.push(Arc::new(BooleanArray::from(
                row_labels
                    .iter()
                    .map(|l| l.is_positive())
                    .collect::<Vec<_>>(),
            )));
            cols.push(Arc::new(Int64Array::from(
                row_labels
                    .iter()
                    .map(|l| l.stored_kind_id())
                    .collect::<Vec<_>>(),
            )));
            let b = RecordBatch::try_new(schema.clone(), cols)
                .map_err(|e| DatasetError::arrow(dst, e))?;
            w.write(&b).map_err(|e| DatasetError::parquet(dst, e))?;
        }
        // One row group out for each row group in.
        w.flush().map_err(|e| DatasetError::parquet(dst, e))?;
    }
    w.close().map_err(|e| DatasetError::parquet(dst, e))?;
    Ok(())
}

/// The v3.0 episode table with the label features' statistics replaced.
fn restat_episode_table(src: &Path, dst: &Path, stats: &[[FeatureStats; 2]]) -> Result<()> {
    let file = std::fs::File::open(src).map_err(|e| DatasetError::io(src, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| DatasetError::parquet(src, e))?;
    let mine = |n: &str| {
        n.starts_with(&format!("stats/{SIDE_EFFECT}/"))
            || n.starts_with(&format!("stats/{SIDE_EFFECT_KIND}/"))
    };
    let mut writer: Option<ArrowWriter<std::fs::File>> = None;
    for batch in reader {
        let batch = batch.map_err(|e| DatasetError::arrow(src, e))?;
        let eps = int64_column(&batch, "episode_index", src)?;
        let rows: Vec<&[FeatureStats; 2]> = (0..batch.num_rows())
            .map(|r| {
                usize::try_from(eps.value(r))
                    .ok()
                    .and_then(|e| stats.get(e))
                    .ok_or_else(|| {
                        DatasetError::invalid(
                            Problem::IndexMismatch,
                            Location::file(src).with_episode(eps.value(r).max(0) as u64),
                            "not an episode of the dataset",
                        )
                    })
            })
            .collect::<Result<_>>()?;
        let mut fields = Vec::new();
        let mut cols = Vec::new();
        for (f, c) in batch.schema().fields().iter().zip(batch.columns()) {
            if !mine(f.name()) {
                fields.push(f.as_ref().clone());
                cols.push(c.clone());
            }
        }
        for (i, name) in [SIDE_EFFECT, SIDE_EFFECT_KIND].into_iter().enumerate() {
            let per: Vec<&FeatureStats> = rows.iter().map(|s| &s[i]).collect();
            for key in crate::writer::stat_keys() {
                fields.push(crate::writer::stat_field(name, StatLayout::Vector, key));
                cols.push(crate::writer::stat_column(&per, StatLayout::Vector, key));
            }
        }
        let schema = Arc::new(Schema::new(fields).with_metadata(batch.schema().metadata().clone()));
        let b =
            RecordBatch::try_new(schema.clone(), cols).map_err(|e| DatasetError::arrow(dst, e))?;
        if writer.is_none() {
            let out = std::fs::File::create(dst).map_err(|e| DatasetError::io(dst, e))?;
            writer = Some(
                ArrowWriter::try_new(out, schema, Some(crate::writer::snappy_props().build()))
                    .map_err(|e| DatasetError::parquet(dst, e))?,
            );
        }
        let w = writer.as_mut().expect("opened above");
        w.write(&b).map_err(|e| DatasetError::parquet(dst, e))?;
    }
    match writer {
        Some(w) => w
            .close()
            .map(|_| ())
            .map_err(|e| DatasetError::parquet(dst, e)),
        // An empty table is carried over as it is.
        None => link_or_copy(src, dst).map(|_| ()),
    }
}

fn read_json(path: &Path) -> Result<Json> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    let text = crate::stats::python_json_to_standard(&text);
    serde_json::from_str(&text).map_err(|e| {
        DatasetError::invalid(
            Problem::MalformedMeta,
            Location::file(path),
            format!("not valid JSON: {e}"),
        )
    })
}

/// stats.json with the label features' entries the aggregate of `stats`.
fn restat_json(src: &Path, dst: &Path, stats: &[[FeatureStats; 2]]) -> Result<()> {
    let mut json = read_json(src)?;
    let map = json.as_object_mut().ok_or_else(|| {
        DatasetError::invalid(
            Problem::MalformedMeta,
            Location::file(src),
            "not a JSON object",
        )
    })?;
    for (i, name) in [SIDE_EFFECT, SIDE_EFFECT_KIND].into_iter().enumerate() {
        let parts: Vec<FeatureStats> = stats.iter().map(|s| s[i].clone()).collect();
        if let Some(agg) = crate::stats::aggregate(&parts) {
            map.insert(name.to_string(), agg.to_json());
        }
    }
    crate::writer::write_json(dst, &json)
}

/// v2.1's per-episode statistics with the label features' entries replaced.
fn restat_jsonl(src: &Path, dst: &Path, stats: &[[FeatureStats; 2]]) -> Result<()> {
    let text = std::fs::read_to_string(src).map_err(|e| DatasetError::io(src, e))?;
    let mut out = String::with_capacity(text.len());
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let at = || Location::file(src).with_field(format!("line {}", n + 1));
        let mut v: Json = serde_json::from_str(&crate::stats::python_json_to_standard(line))
            .map_err(|e| DatasetError::invalid(Problem::MalformedMeta, at(), e.to_string()))?;
        let e = v["episode_index"].as_u64().ok_or_else(|| {
            DatasetError::invalid(Problem::MalformedMeta, at(), "no episode_index")
        })?;
        let s = stats.get(e as usize).ok_or_else(|| {
            DatasetError::invalid(
                Problem::IndexMismatch,
                at().with_episode(e),
                "not an episode of the dataset",
            )
        })?;
        if let Some(map) = v.get_mut("stats").and_then(Json::as_object_mut) {
            map.insert(SIDE_EFFECT.into(), s[0].to_json());
            map.insert(SIDE_EFFECT_KIND.into(), s[1].to_json());
        }
        out.push_str(&v.to_string());
        out.push('\n');
    }
    std::fs::write(dst, out).map_err(|e| DatasetError::io(dst, e))
}

/// info.json with the label features declared (replacing any declaration
/// they had), everything else kept as written.
fn relabel_info(src: &Path, dst: &Path) -> Result<()> {
    let mut json = read_json(src)?;
    let feats = json
        .get_mut("features")
        .and_then(Json::as_object_mut)
        .ok_or_else(|| {
            DatasetError::invalid(
                Problem::MalformedMeta,
                Location::file(src),
                "no features object",
            )
        })?;
    for (name, f) in label_features().iter() {
        let decl: &Feature = f;
        feats.insert(
            name.to_string(),
            serde_json::to_value(decl).expect("serializes"),
        );
    }
    crate::writer::write_json(dst, &json)
}
