//! Test helpers: small datasets, and a v3.0 → v2.1 rewrite with a hook to
//! corrupt what is copied.
#![allow(dead_code)]

use arrow_array::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use sidefx_dataset::synthetic::SyntheticConfig;
use sidefx_dataset::{Dataset, WriterConfig};
use std::path::Path;

pub fn small() -> SyntheticConfig {
    SyntheticConfig {
        episodes: 3,
        min_len: 12,
        max_len: 20,
        image_height: 16,
        image_width: 16,
        side_effect_rate: 1.0,
        seed: 4,
        ..Default::default()
    }
}

pub fn write_small(root: &Path) -> SyntheticConfig {
    let cfg = small();
    cfg.write(root, WriterConfig::default(), &mut |_| {})
        .unwrap();
    cfg
}

/// Each episode's rows of a single-file v3.0 dataset (one row group each).
pub fn episode_batches(root: &Path) -> Vec<RecordBatch> {
    let ds = Dataset::open(root).unwrap();
    (0..ds.num_episodes())
        .map(|e| {
            let f = std::fs::File::open(root.join("data/chunk-000/file-000.parquet")).unwrap();
            let r = ParquetRecordBatchReaderBuilder::try_new(f)
                .unwrap()
                .with_row_groups(vec![e])
                .with_batch_size(100_000)
                .build()
                .unwrap();
            let mut b: Vec<RecordBatch> = r.map(|b| b.unwrap()).collect();
            assert_eq!(b.len(), 1);
            b.pop().unwrap()
        })
        .collect()
}

pub fn write_parquet(path: &Path, batch: &RecordBatch) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let mut w =
        ArrowWriter::try_new(std::fs::File::create(path).unwrap(), batch.schema(), None).unwrap();
    w.write(batch).unwrap();
    w.close().unwrap();
}

/// Rewrites a v3.0 dataset as LeRobot v2.1 lays it out, passing each
/// episode's rows through `edit` on the way.
pub fn to_v21(v3: &Path, out: &Path, edit: &dyn Fn(usize, RecordBatch) -> RecordBatch) {
    let ds = Dataset::open(v3).unwrap();
    for (e, b) in episode_batches(v3).into_iter().enumerate() {
        write_parquet(
            &out.join(format!("data/chunk-000/episode_{e:06}.parquet")),
            &edit(e, b),
        );
    }
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(v3.join("meta/info.json")).unwrap()).unwrap();
    info["codebase_version"] = "v2.1".into();
    info["data_path"] = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet".into();
    info["total_chunks"] = 1.into();
    info["total_videos"] = 0.into();
    let obj = info.as_object_mut().unwrap();
    obj.remove("data_files_size_in_mb");
    obj.remove("video_files_size_in_mb");
    std::fs::create_dir_all(out.join("meta")).unwrap();
    std::fs::write(
        out.join("meta/info.json"),
        serde_json::to_string_pretty(&info).unwrap(),
    )
    .unwrap();
    let eps: String = ds
        .episodes()
        .iter()
        .map(|e| {
            serde_json::json!({"episode_index": e.index, "tasks": e.tasks, "length": e.length})
                .to_string()
                + "\n"
        })
        .collect();
    std::fs::write(out.join("meta/episodes.jsonl"), eps).unwrap();
    let tasks: String = ds
        .tasks()
        .iter()
        .enumerate()
        .map(|(i, t)| serde_json::json!({"task_index": i, "task": t}).to_string() + "\n")
        .collect();
    std::fs::write(out.join("meta/tasks.jsonl"), tasks).unwrap();
}

pub fn edit_info(root: &Path, f: &dyn Fn(&mut serde_json::Value)) {
    let p = root.join("meta/info.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

/// A small v3.0 dataset and its v2.1 copy (edited by `edit`), in a temp dir.
pub fn v3_and_v21(
    edit: &dyn Fn(usize, RecordBatch) -> RecordBatch,
) -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let v3 = dir.path().join("v3");
    let v21 = dir.path().join("v21");
    write_small(&v3);
    to_v21(&v3, &v21, edit);
    (dir, v3, v21)
}

/// A small v3.0 dataset at `<tempdir>/ds`.
pub fn small_dataset() -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    write_small(&root);
    (dir, root)
}
