//! The v3.0 meta files: the episodes table, tasks.parquet, stats.json.

use crate::error::{DatasetError, Result};
use crate::stats::{FeatureStats, QUANTILES, StatLayout};
use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use serde_json::{Map, Value as Json, json};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// Which features have statistics, and how they are shaped.
pub(crate) type StatFeatures = Vec<(String, StatLayout)>;

/// One row of `meta/episodes/...parquet`.
pub(crate) struct EpisodeRow {
    pub index: i64,
    pub tasks: Vec<String>,
    pub length: i64,
    pub data_chunk: i64,
    pub data_file: i64,
    pub from: i64,
    pub to: i64,
    /// One per video feature, in feature order.
    pub videos: Vec<super::video::VideoPlace>,
    pub stats: Vec<FeatureStats>,
    pub meta_chunk: i64,
    pub meta_file: i64,
}

fn list_of(dt: DataType) -> DataType {
    DataType::List(Arc::new(Field::new("item", dt, true)))
}

fn stat_type(layout: StatLayout) -> DataType {
    match layout {
        StatLayout::Vector => list_of(DataType::Float64),
        StatLayout::Image => list_of(list_of(list_of(DataType::Float64))),
    }
}

pub(crate) fn stat_keys() -> Vec<&'static str> {
    let mut keys = vec!["min", "max", "mean", "std", "count"];
    keys.extend(QUANTILES.iter().map(|(_, k)| *k));
    keys
}

/// The episodes table's schema: LeRobot's column names and order.
pub(crate) fn episodes_schema(video_keys: &[String], stat_features: &StatFeatures) -> SchemaRef {
    let mut fields = vec![
        Field::new("episode_index", DataType::Int64, false),
        Field::new("tasks", list_of(DataType::Utf8), false),
        Field::new("length", DataType::Int64, false),
        Field::new("data/chunk_index", DataType::Int64, false),
        Field::new("data/file_index", DataType::Int64, false),
        Field::new("dataset_from_index", DataType::Int64, false),
        Field::new("dataset_to_index", DataType::Int64, false),
    ];
    for key in video_keys {
        for (col, dt) in [
            ("chunk_index", DataType::Int64),
            ("file_index", DataType::Int64),
            ("from_timestamp", DataType::Float64),
            ("to_timestamp", DataType::Float64),
        ] {
            fields.push(Field::new(format!("videos/{key}/{col}"), dt, false));
        }
    }
    for (name, layout) in stat_features {
        for key in stat_keys() {
            fields.push(stat_field(name, *layout, key));
        }
    }
    fields.push(Field::new(
        "meta/episodes/chunk_index",
        DataType::Int64,
        false,
    ));
    fields.push(Field::new(
        "meta/episodes/file_index",
        DataType::Int64,
        false,
    ));
    Arc::new(Schema::new(fields))
}

fn stat_values<'a>(s: &'a FeatureStats, key: &str) -> &'a [f64] {
    match key {
        "min" => &s.min,
        "max" => &s.max,
        "mean" => &s.mean,
        "std" => &s.std,
        q => s.quantile(q).unwrap_or(&[]),
    }
}

/// The `stats/NAME/KEY` column of these episodes' statistics.
pub(crate) fn stat_column(stats: &[&FeatureStats], layout: StatLayout, key: &str) -> ArrayRef {
    if key == "count" {
        let mut b = ListBuilder::new(Int64Builder::new());
        for s in stats {
            b.values().append_value(s.count as i64);
            b.append(true);
        }
        return Arc::new(b.finish());
    }
    match layout {
        StatLayout::Vector => {
            let mut b = ListBuilder::new(Float64Builder::new());
            for s in stats {
                b.values().append_slice(stat_values(s, key));
                b.append(true);
            }
            Arc::new(b.finish())
        }
        StatLayout::Image => {
            let mut b = ListBuilder::new(ListBuilder::new(ListBuilder::new(Float64Builder::new())));
            for s in stats {
                for &v in stat_values(s, key) {
                    let ch = b.values();
                    ch.values().values().append_value(v);
                    ch.values().append(true);
                    ch.append(true);
                }
                b.append(true);
            }
            Arc::new(b.finish())
        }
    }
}

/// The field of a `stats/NAME/KEY` column.
pub(crate) fn stat_field(name: &str, layout: StatLayout, key: &str) -> Field {
    let dt = if key == "count" {
        list_of(DataType::Int64)
    } else {
        stat_type(layout)
    };
    Field::new(format!("stats/{name}/{key}"), dt, true)
}

/// A batch of episode rows.
pub(crate) fn episodes_batch(
    schema: &SchemaRef,
    stat_features: &StatFeatures,
    rows: &[EpisodeRow],
) -> std::result::Result<RecordBatch, arrow_schema::ArrowError> {
    let int = |f: &dyn Fn(&EpisodeRow) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(rows.iter().map(f)))
    };
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for r in rows {
        r.tasks.iter().for_each(|t| tasks.values().append_value(t));
        tasks.append(true);
    }
    let mut cols: Vec<ArrayRef> = vec![
        int(&|r| r.index),
        Arc::new(tasks.finish()),
        int(&|r| r.length),
        int(&|r| r.data_chunk),
        int(&|r| r.data_file),
        int(&|r| r.from),
        int(&|r| r.to),
    ];
    let cameras = rows.first().map_or(0, |r| r.videos.len());
    for v in 0..cameras {
        cols.push(int(&|r| r.videos[v].chunk as i64));
        cols.push(int(&|r| r.videos[v].file as i64));
        for f in [
            (|p: &super::video::VideoPlace| p.from_timestamp) as fn(&_) -> f64,
            |p| p.to_timestamp,
        ] {
            cols.push(Arc::new(arrow_array::Float64Array::from_iter_values(
                rows.iter().map(|r| f(&r.videos[v])),
            )));
        }
    }
    for (fi, (_, layout)) in stat_features.iter().enumerate() {
        let stats: Vec<&FeatureStats> = rows.iter().map(|r| &r.stats[fi]).collect();
        for key in stat_keys() {
            cols.push(stat_column(&stats, *layout, key));
        }
    }
    cols.push(int(&|r| r.meta_chunk));
    cols.push(int(&|r| r.meta_file));
    RecordBatch::try_new(schema.clone(), cols)
}

/// `meta/tasks.parquet`: `task_index` with the task text as pandas index,
/// carrying the `pandas` metadata without which LeRobot cannot look tasks up.
pub(crate) fn write_tasks(path: &Path, tasks: &[String]) -> Result<()> {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "sidefx", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    let schema = Arc::new(
        Schema::new(vec![
            Field::new("task_index", DataType::Int64, true),
            Field::new("task", DataType::Utf8, true),
        ])
        .with_metadata(HashMap::from([("pandas".to_string(), pandas.to_string())])),
    );
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
            Arc::new(StringArray::from_iter_values(tasks.iter())),
        ],
    )
    .map_err(|e| DatasetError::arrow(path, e))?;
    let f = std::fs::File::create(path).map_err(|e| DatasetError::io(path, e))?;
    let mut w =
        parquet::arrow::ArrowWriter::try_new(f, schema, Some(super::snappy_props().build()))
            .map_err(|e| DatasetError::parquet(path, e))?;
    w.write(&batch)
        .map_err(|e| DatasetError::parquet(path, e))?;
    w.close().map_err(|e| DatasetError::parquet(path, e))?;
    Ok(())
}

/// `meta/stats.json`.
pub(crate) fn stats_json(stats: &[(String, FeatureStats)]) -> Json {
    let mut m = Map::new();
    for (name, s) in stats {
        m.insert(name.clone(), s.to_json());
    }
    Json::Object(m)
}

pub(crate) fn write_json(path: &Path, value: &Json) -> Result<()> {
    let text = serde_json::to_string_pretty(value).expect("JSON serializes");
    std::fs::write(path, text + "\n").map_err(|e| DatasetError::io(path, e))
}
