//! A copy of a dataset with some numeric features written anew. The data
//! files' columns of those features are replaced (or added), row group by
//! row group as the original had them; their statistics follow in the
//! episode table, stats.json and v2.1's episodes_stats.jsonl, and their
//! declarations in info.json; every other file — the camera videos first
//! of all — is the original's bytes, hard-linked where the file system
//! allows and copied where it does not. The copy is written under a
//! temporary name and renamed when complete.
//!
//! [`crate::relabel::apply`] writes labels with it; [`replace_feature`]
//! writes any numeric feature's values, e.g. the scene's state as a camera
//! encoder perceives it.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{Feature, Features};
use crate::reader::Dataset;
use crate::stats::{FeatureStats, StatLayout, numeric_stats};
use crate::value::NumericVec;
use arrow_array::cast::AsArray;
use arrow_array::types::Int64Type;
use arrow_array::{ArrayRef, Int64Array, RecordBatch};
use arrow_schema::{Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use serde_json::Value as Json;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Features to write and their values.
pub(crate) struct NewColumns {
    /// Declarations, in the order their columns are appended.
    pub features: Features,
    /// Per episode (by index), per feature: every frame's values, frame
    /// after frame (`length × numel`).
    pub values: Vec<Vec<NumericVec>>,
}

/// Data files rewritten, and the other files linked or copied.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CopySummary {
    pub data_files: u64,
    pub linked: u64,
    pub copied: u64,
}

/// Writes `out`, a copy of `ds` with `cols` written (see the module
/// documentation); an existing `out` is replaced only with `overwrite`.
pub(crate) fn copy_with(
    ds: &Dataset,
    cols: &NewColumns,
    out: &Path,
    overwrite: bool,
) -> Result<CopySummary> {
    let numel: Vec<usize> = cols.features.iter().map(|(_, f)| f.numel()).collect();
    let stats: Vec<Vec<FeatureStats>> = cols
        .values
        .iter()
        .map(|ep| {
            ep.iter()
                .zip(&numel)
                .map(|(v, &n)| numeric_stats(v, n))
                .collect()
        })
        .collect();
    let mut summary = CopySummary::default();
    let partial = prepare_output(out, overwrite)?;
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
                rewrite_data_file(&src, &dst, cols)?;
                summary.data_files += 1;
            } else if name.starts_with("meta/episodes/") && name.ends_with(".parquet") {
                restat_episode_table(&src, &dst, &cols.features, &stats)?;
            } else if name == "meta/episodes_stats.jsonl" {
                restat_jsonl(&src, &dst, &cols.features, &stats)?;
            } else if name == "meta/stats.json" {
                restat_json(&src, &dst, &cols.features, &stats)?;
            } else if name == crate::info::INFO_PATH {
                // Written last, below.
            } else if link_or_copy(&src, &dst)? {
                summary.linked += 1;
            } else {
                summary.copied += 1;
            }
        }
        declare(
            &ds.root().join(crate::info::INFO_PATH),
            &partial.join(crate::info::INFO_PATH),
            &cols.features,
        )?;
        std::fs::rename(&partial, out).map_err(|e| DatasetError::io(out, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&partial);
    }
    result.map(|()| summary)
}

/// Writes `out`, a copy of `ds` in which numeric feature `name` holds
/// `values`: per episode, every frame's values frame after frame, of the
/// feature's dtype. Its declaration stays; its statistics follow.
pub fn replace_feature(
    ds: &Dataset,
    name: &str,
    values: Vec<NumericVec>,
    out: &Path,
    overwrite: bool,
) -> Result<CopySummary> {
    let at = || Location::file(ds.root().join(crate::info::INFO_PATH)).with_field(name);
    let f = ds.features().get(name).ok_or_else(|| {
        DatasetError::invalid(
            Problem::UnknownFeature,
            at(),
            "the dataset declares no such feature",
        )
    })?;
    if NumericVec::empty(&f.dtype).is_none() {
        return Err(DatasetError::invalid(
            Problem::Unsupported,
            at(),
            format!(
                "a {:?} feature: only numeric features are replaced",
                f.dtype
            ),
        ));
    }
    if values.len() != ds.num_episodes() {
        return Err(DatasetError::invalid(
            Problem::IndexMismatch,
            at(),
            format!(
                "values for {} episodes; the dataset has {}",
                values.len(),
                ds.num_episodes()
            ),
        ));
    }
    for (ep, v) in ds.episodes().iter().zip(&values) {
        let want = ep.length as usize * f.numel();
        if v.dtype() != f.dtype || v.len() != want {
            return Err(DatasetError::invalid(
                Problem::ShapeMismatch,
                at().with_episode(ep.index),
                format!(
                    "{} {:?} values; its {} frames of {} take {want} {:?}",
                    v.len(),
                    v.dtype(),
                    ep.length,
                    f.numel(),
                    f.dtype
                ),
            ));
        }
    }
    let cols = NewColumns {
        features: Features::new().with(name, f.clone()),
        values: values.into_iter().map(|v| vec![v]).collect(),
    };
    copy_with(ds, &cols, out, overwrite)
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

/// A data file with `cols`' columns (re)written, row group by row group as
/// the original had them.
fn rewrite_data_file(src: &Path, dst: &Path, cols: &NewColumns) -> Result<()> {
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
    let feats = &cols.features;
    let mine = |name: &str| feats.get(name).is_some();
    let mut fields: Vec<Field> = old
        .fields()
        .iter()
        .filter(|f| !mine(f.name()))
        .map(|f| f.as_ref().clone())
        .collect();
    let mut new_fields = Vec::new();
    for (name, f) in feats.iter() {
        let field = crate::schema::arrow_field(name, f)?.expect("numeric features have columns");
        new_fields.push(field.clone());
        fields.push(field);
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
                if let Some(hf) = crate::schema::hf_feature(f) {
                    map.insert(name.to_string(), hf);
                }
            }
        }
        meta.insert("huggingface", json.to_string());
    }
    let schema = Arc::new(Schema::new(fields).with_metadata(meta));
    let props = crate::writer::data_props(&Features::new());
    let out = std::fs::File::create(dst).map_err(|e| DatasetError::io(dst, e))?;
    let mut w = ArrowWriter::try_new(out, schema.clone(), Some(props))
        .map_err(|e| DatasetError::parquet(dst, e))?;
    let numel: Vec<usize> = feats.iter().map(|(_, f)| f.numel()).collect();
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
            let mut new: Vec<NumericVec> = feats
                .iter()
                .map(|(_, f)| NumericVec::empty(&f.dtype).expect("numeric features"))
                .collect();
            for r in 0..batch.num_rows() {
                let (e, f) = (eps.value(r), frames.value(r));
                let episode = usize::try_from(e).ok().and_then(|e| cols.values.get(e));
                let frame = usize::try_from(f).ok();
                let missing = || {
                    DatasetError::invalid(
                        Problem::IndexMismatch,
                        Location::file(src).with_frame(f.max(0) as u64),
                        format!(
                            "row {r} names episode {e}, frame {f}, which the episode table does not have"
                        ),
                    )
                };
                let (Some(episode), Some(frame)) = (episode, frame) else {
                    return Err(missing());
                };
                for ((out, v), &n) in new.iter_mut().zip(episode).zip(&numel) {
                    if (frame + 1) * n > v.len() {
                        return Err(missing());
                    }
                    out.extend_from(&v.slice(frame * n..(frame + 1) * n));
                }
            }
            let mut columns: Vec<ArrayRef> = old
                .fields()
                .iter()
                .zip(batch.columns())
                .filter(|(f, _)| !mine(f.name()))
                .map(|(_, c)| c.clone())
                .collect();
            for (v, field) in new.iter().zip(&new_fields) {
                columns.push(crate::writer::numeric_column(v, field));
            }
            let b = RecordBatch::try_new(schema.clone(), columns)
                .map_err(|e| DatasetError::arrow(dst, e))?;
            w.write(&b).map_err(|e| DatasetError::parquet(dst, e))?;
        }
        // One row group out for each row group in.
        w.flush().map_err(|e| DatasetError::parquet(dst, e))?;
    }
    w.close().map_err(|e| DatasetError::parquet(dst, e))?;
    Ok(())
}

/// `stats[e][k]`: episode `e`'s statistics of feature `k`, found by index.
fn episode_stats(
    stats: &[Vec<FeatureStats>],
    e: i64,
    at: impl Fn() -> Location,
) -> Result<&[FeatureStats]> {
    usize::try_from(e)
        .ok()
        .and_then(|e| stats.get(e))
        .map(Vec::as_slice)
        .ok_or_else(|| {
            DatasetError::invalid(
                Problem::IndexMismatch,
                at().with_episode(e.max(0) as u64),
                "not an episode of the dataset",
            )
        })
}

/// The v3.0 episode table with `feats`' statistics replaced.
fn restat_episode_table(
    src: &Path,
    dst: &Path,
    feats: &Features,
    stats: &[Vec<FeatureStats>],
) -> Result<()> {
    let file = std::fs::File::open(src).map_err(|e| DatasetError::io(src, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .map_err(|e| DatasetError::parquet(src, e))?;
    let prefixes: Vec<String> = feats.iter().map(|(n, _)| format!("stats/{n}/")).collect();
    let mine = |n: &str| prefixes.iter().any(|p| n.starts_with(p));
    let mut writer: Option<ArrowWriter<std::fs::File>> = None;
    for batch in reader {
        let batch = batch.map_err(|e| DatasetError::arrow(src, e))?;
        let eps = int64_column(&batch, "episode_index", src)?;
        let rows: Vec<&[FeatureStats]> = (0..batch.num_rows())
            .map(|r| episode_stats(stats, eps.value(r), || Location::file(src)))
            .collect::<Result<_>>()?;
        let mut fields = Vec::new();
        let mut cols = Vec::new();
        for (f, c) in batch.schema().fields().iter().zip(batch.columns()) {
            if !mine(f.name()) {
                fields.push(f.as_ref().clone());
                cols.push(c.clone());
            }
        }
        for (i, (name, _)) in feats.iter().enumerate() {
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

/// stats.json with `feats`' entries the aggregate of `stats`.
fn restat_json(
    src: &Path,
    dst: &Path,
    feats: &Features,
    stats: &[Vec<FeatureStats>],
) -> Result<()> {
    let mut json = read_json(src)?;
    let map = json.as_object_mut().ok_or_else(|| {
        DatasetError::invalid(
            Problem::MalformedMeta,
            Location::file(src),
            "not a JSON object",
        )
    })?;
    for (i, (name, _)) in feats.iter().enumerate() {
        let parts: Vec<FeatureStats> = stats.iter().map(|s| s[i].clone()).collect();
        if let Some(agg) = crate::stats::aggregate(&parts) {
            map.insert(name.to_string(), agg.to_json());
        }
    }
    crate::writer::write_json(dst, &json)
}

/// v2.1's per-episode statistics with `feats`' entries replaced.
fn restat_jsonl(
    src: &Path,
    dst: &Path,
    feats: &Features,
    stats: &[Vec<FeatureStats>],
) -> Result<()> {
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
        let s = episode_stats(stats, e as i64, at)?;
        if let Some(map) = v.get_mut("stats").and_then(Json::as_object_mut) {
            for (i, (name, _)) in feats.iter().enumerate() {
                map.insert(name.to_string(), s[i].to_json());
            }
        }
        out.push_str(&v.to_string());
        out.push('\n');
    }
    std::fs::write(dst, out).map_err(|e| DatasetError::io(dst, e))
}

/// info.json with `feats` declared (replacing any declaration they had),
/// everything else kept as written.
fn declare(src: &Path, dst: &Path, feats: &Features) -> Result<()> {
    let mut json = read_json(src)?;
    let decls = json
        .get_mut("features")
        .and_then(Json::as_object_mut)
        .ok_or_else(|| {
            DatasetError::invalid(
                Problem::MalformedMeta,
                Location::file(src),
                "no features object",
            )
        })?;
    for (name, f) in feats.iter() {
        let decl: &Feature = f;
        decls.insert(
            name.to_string(),
            serde_json::to_value(decl).expect("serializes"),
        );
    }
    crate::writer::write_json(dst, &json)
}
