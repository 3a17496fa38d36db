//! Every kind of bad input gives an error that names what is wrong and where.

mod common;

use arrow_array::{Array, ArrayRef, FixedSizeListArray, Float32Array, RecordBatch};
use common::*;
use sidefx_dataset::validate::{ValidateOptions, validate};
use sidefx_dataset::{Dataset, DatasetError, Problem};
use std::sync::Arc;

fn open_err(root: &std::path::Path) -> DatasetError {
    Dataset::open(root).unwrap_err()
}

#[test]
fn missing_or_malformed_info_json() {
    let dir = tempfile::tempdir().unwrap();
    let e = open_err(&dir.path().join("nowhere"));
    assert_eq!(e.problem(), Some(Problem::MissingFile));
    assert!(e.to_string().contains("does not exist"), "{e}");

    let root = dir.path().join("ds");
    write_small(&root);
    std::fs::write(root.join("meta/info.json"), "{ not json").unwrap();
    let e = open_err(&root);
    assert_eq!(e.problem(), Some(Problem::MalformedMeta));
    assert!(
        e.to_string().contains("meta/info.json") && e.to_string().contains("not valid JSON"),
        "{e}"
    );
}

#[test]
fn info_json_missing_a_key_or_with_bad_values() {
    let (_dir, root) = small_dataset();
    edit_info(&root, &|v| {
        v.as_object_mut().unwrap().remove("fps");
    });
    let e = open_err(&root);
    assert_eq!(e.problem(), Some(Problem::MalformedMeta));
    assert!(e.to_string().contains("fps"), "{e}");
    edit_info(&root, &|v| v["fps"] = 0.into());
    assert!(open_err(&root).to_string().contains("fps must be positive"));
    edit_info(&root, &|v| {
        v["fps"] = 30.into();
        v["total_frames"] = 1.into();
    });
    let e = open_err(&root);
    assert!(e.to_string().contains("total_frames"), "{e}");
}

#[test]
fn unsupported_codebase_version() {
    let (_dir, root) = small_dataset();
    for v in ["v1.6", "v2.0"] {
        edit_info(&root, &|i| i["codebase_version"] = v.into());
        let e = open_err(&root);
        assert_eq!(e.problem(), Some(Problem::UnsupportedVersion));
        assert!(
            e.to_string().contains(v) && e.to_string().contains("v2.1 and v3.0"),
            "{e}"
        );
    }
}

#[test]
fn missing_meta_files() {
    let (dir, root) = small_dataset();
    std::fs::remove_file(root.join("meta/tasks.parquet")).unwrap();
    let e = open_err(&root);
    assert_eq!(e.problem(), Some(Problem::MissingFile));
    assert!(e.to_string().contains("tasks.parquet"), "{e}");

    let root = dir.path().join("ds2");
    write_small(&root);
    std::fs::remove_dir_all(root.join("meta/episodes")).unwrap();
    let e = open_err(&root);
    assert_eq!(e.problem(), Some(Problem::MissingFile));
    assert!(e.to_string().contains("meta/episodes"), "{e}");

    let root = dir.path().join("ds3");
    write_small(&root);
    std::fs::write(
        root.join("meta/episodes/chunk-000/file-000.parquet"),
        b"PAR1 truncated",
    )
    .unwrap();
    let e = open_err(&root);
    assert!(matches!(e, DatasetError::Parquet { .. }), "{e:?}");
    assert!(e.to_string().contains("file-000.parquet"), "{e}");
}

#[test]
fn truncated_data_file_is_named() {
    let (_dir, root) = small_dataset();
    let p = root.join("data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let e = ds.frame(0, 0).unwrap_err();
    assert!(
        e.to_string().contains("data/chunk-000/file-000.parquet"),
        "{e}"
    );
}

#[test]
fn declared_dtype_or_shape_that_disagrees_with_the_data() {
    let (_dir, root) = small_dataset();
    edit_info(&root, &|v| {
        v["features"]["action"]["dtype"] = "float64".into()
    });
    let ds = Dataset::open(&root).unwrap();
    let e = ds.frame(1, 3).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::DtypeMismatch));
    let msg = e.to_string();
    assert!(
        msg.contains("file-000.parquet")
            && msg.contains("field \"action\"")
            && msg.contains("float64"),
        "{msg}"
    );

    edit_info(&root, &|v| {
        v["features"]["action"]["dtype"] = "float32".into();
        v["features"]["action"]["shape"] = serde_json::json!([6]);
    });
    let ds = Dataset::open(&root).unwrap();
    let e = ds.frame(1, 3).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::ShapeMismatch));
    assert!(
        e.to_string()
            .contains("episode 1, frame 3, field \"action\""),
        "{e}"
    );
    let report = validate(&ds, ValidateOptions::default(), &mut |_| {});
    assert_eq!(
        report.errors.len(),
        3,
        "one per episode: {:?}",
        report.errors
    );

    edit_info(&root, &|v| {
        v["features"]["action"]["shape"] = serde_json::json!([7]);
        v["features"]["observation.images.top"]["shape"] = serde_json::json!([32, 16, 3]);
    });
    let ds = Dataset::open(&root).unwrap();
    let report = validate(
        &ds,
        ValidateOptions {
            decode_images: false,
            max_errors: 10,
        },
        &mut |_| {},
    );
    let first = report.errors[0].to_string();
    assert_eq!(report.errors[0].problem(), Some(Problem::ShapeMismatch));
    assert!(
        first.contains("observation.images.top") && first.contains("16x16"),
        "{first}"
    );
}

#[test]
fn a_declared_column_missing_from_the_data() {
    let (_dir, root) = small_dataset();
    edit_info(
        &root,
        &|v| {
            v["features"]["observation.velocity"] =
                serde_json::json!({"dtype": "float32", "shape": [3], "names": null})
        },
    );
    let ds = Dataset::open(&root).unwrap();
    let e = ds.frame(0, 0).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::SchemaMismatch));
    assert!(e.to_string().contains("observation.velocity"), "{e}");
}

fn with_nan_action(e: usize, b: RecordBatch) -> RecordBatch {
    if e != 1 {
        return b;
    }
    let idx = b.schema().index_of("action").unwrap();
    let old = b
        .column(idx)
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap()
        .clone();
    let mut vals: Vec<f32> = old
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .unwrap()
        .values()
        .to_vec();
    vals[4 * 7 + 2] = f32::NAN;
    let (field, size) = match old.data_type() {
        arrow_schema::DataType::FixedSizeList(f, n) => (f.clone(), *n),
        _ => unreachable!(),
    };
    let new: ArrayRef = Arc::new(FixedSizeListArray::new(
        field,
        size,
        Arc::new(Float32Array::from(vals)),
        None,
    ));
    let mut cols = b.columns().to_vec();
    cols[idx] = new;
    RecordBatch::try_new(b.schema(), cols).unwrap()
}

#[test]
fn nan_in_action_names_episode_frame_and_field() {
    let (_dir, _, v21) = v3_and_v21(&with_nan_action);
    let ds = Dataset::open(&v21).unwrap();
    let e = ds.frame(1, 4).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::NonFinite));
    let msg = e.to_string();
    assert!(
        msg.contains("episode_000001.parquet, episode 1, frame 4, field \"action\"")
            && msg.contains("element 2 is NaN"),
        "{msg}"
    );
    ds.frame(1, 3).unwrap();
    let report = validate(&ds, ValidateOptions::default(), &mut |_| {});
    assert_eq!(report.errors.len(), 1);
    assert_eq!(report.errors[0].problem(), Some(Problem::NonFinite));
}

#[test]
fn rows_that_are_not_the_frames_the_table_says() {
    let dir = tempfile::tempdir().unwrap();
    let v3 = dir.path().join("v3");
    let v21 = dir.path().join("v21");
    write_small(&v3);
    // Episode 2's file holds episode 0's rows.
    let batches = episode_batches(&v3);
    to_v21(&v3, &v21, &|e, b| {
        if e == 2 {
            batches[0].slice(0, b.num_rows().min(batches[0].num_rows()))
        } else {
            b
        }
    });
    let ds = Dataset::open(&v21).unwrap();
    let e = ds.frame(2, 0).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::IndexMismatch));
    assert!(e.to_string().contains("episode_index 0"), "{e}");
}

#[test]
fn labels_that_contradict_the_taxonomy() {
    let (_dir, root) = small_dataset();
    edit_info(&root, &|v| {
        v["features"]["side_effect.kind"]["names"]["3"] = "collision".into()
    });
    let e = open_err(&root);
    assert_eq!(e.problem(), Some(Problem::BadLabel));
    assert!(e.to_string().contains("side_effect.kind"), "{e}");
}

#[test]
fn out_of_range_requests() {
    let (_dir, root) = small_dataset();
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(
        ds.frame(9, 0).unwrap_err().problem(),
        Some(Problem::OutOfRange)
    );
    let len = ds.episode(0).unwrap().length;
    let e = ds.frame(0, len).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::OutOfRange));
    assert!(e.to_string().contains("episode 0"), "{e}");
    let e = ds
        .frames(0, 0..2, &sidefx_dataset::Columns::only(["nonexistent"]))
        .unwrap_err();
    assert_eq!(e.problem(), Some(Problem::UnknownFeature));
}

#[test]
fn a_default_feature_missing_from_info_json() {
    let (_dir, root) = small_dataset();
    edit_info(&root, &|v| {
        v["features"].as_object_mut().unwrap().remove("index");
    });
    let e = open_err(&root);
    assert_eq!(e.problem(), Some(Problem::MalformedMeta));
    assert!(e.to_string().contains("field \"index\""), "{e}");
}

#[test]
fn v30_episode_table_out_of_order() {
    let (_dir, root) = small_dataset();
    let p = root.join("meta/episodes/chunk-000/file-000.parquet");
    let f = std::fs::File::open(&p).unwrap();
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
        .unwrap()
        .build()
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    let mut w =
        parquet::arrow::ArrowWriter::try_new(std::fs::File::create(&p).unwrap(), b.schema(), None)
            .unwrap();
    for (start, len) in [(1, 1), (0, 1), (2, b.num_rows() - 2)] {
        w.write(&b.slice(start, len)).unwrap();
    }
    w.close().unwrap();
    let e = open_err(&root);
    assert_eq!(e.problem(), Some(Problem::IndexMismatch));
    let msg = e.to_string();
    assert!(
        msg.contains("meta/episodes")
            && msg.contains("out of order")
            && msg.contains("position 0 holds episode 1"),
        "{msg}"
    );
}

#[test]
fn v30_data_file_whose_episodes_are_not_consecutive() {
    use arrow_array::Int64Array;
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    // Big noisy frames and a 1 MB cap: every episode gets a file of its own.
    let cfg = sidefx_dataset::synthetic::SyntheticConfig {
        episodes: 3,
        min_len: 40,
        max_len: 40,
        image_height: 96,
        image_width: 96,
        ..small()
    };
    let wc = sidefx_dataset::WriterConfig {
        data_files_size_in_mb: 1,
        ..Default::default()
    };
    cfg.write(&root, wc, &mut |_| {}).unwrap();
    assert!(Dataset::open(&root).is_ok());
    let p = root.join("meta/episodes/chunk-000/file-000.parquet");
    let f = std::fs::File::open(&p).unwrap();
    let b = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
        .unwrap()
        .build()
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    let idx = b.schema().index_of("data/file_index").unwrap();
    let files = b
        .column(idx)
        .as_any()
        .downcast_ref::<Int64Array>()
        .unwrap()
        .values()
        .to_vec();
    assert_eq!(files, vec![0, 1, 2]);
    let mut cols = b.columns().to_vec();
    cols[idx] = Arc::new(Int64Array::from(vec![0, 1, 0]));
    write_parquet(&p, &RecordBatch::try_new(b.schema(), cols).unwrap());
    let e = open_err(&root);
    assert_eq!(e.problem(), Some(Problem::MalformedMeta));
    assert!(
        e.to_string()
            .contains("episode 2 returns to data/chunk-000/file-000.parquet"),
        "{e}"
    );
}
