//! Reading LeRobot v2.1 (one file per episode, JSON-lines meta).

mod common;

use common::*;
use sidefx_dataset::{Columns, Dataset, Problem, Version};

#[test]
fn v21_reads_the_same_frames_as_v30() {
    let (_dir, v3, v21) = v3_and_v21(&|_, b| b);
    let a = Dataset::open(&v3).unwrap();
    let b = Dataset::open(&v21).unwrap();
    assert_eq!(b.version(), Version::V21);
    assert_eq!(b.num_episodes(), a.num_episodes());
    assert_eq!(b.tasks(), a.tasks());
    assert!(
        b.stats().is_empty(),
        "no stats.json and no episodes_stats.jsonl"
    );
    for e in 0..a.num_episodes() as u64 {
        assert_eq!(
            b.episode(e).unwrap().data_path.to_str().unwrap(),
            format!("data/chunk-000/episode_{e:06}.parquet")
        );
        assert_eq!(
            a.episode_frames(e, &Columns::All).unwrap(),
            b.episode_frames(e, &Columns::All).unwrap()
        );
        assert_eq!(a.labels(e).unwrap(), b.labels(e).unwrap());
    }
    let report = sidefx_dataset::validate::validate(&b, Default::default(), &mut |_| {});
    assert!(report.is_valid(), "{:?}", report.errors);
}

#[test]
fn v21_episodes_out_of_order_are_refused() {
    let (_dir, _, v21) = v3_and_v21(&|_, b| b);
    let p = v21.join("meta/episodes.jsonl");
    let text = std::fs::read_to_string(&p).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines.swap(0, 1);
    std::fs::write(&p, lines.join("\n")).unwrap();
    let e = Dataset::open(&v21).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::IndexMismatch));
    assert!(e.to_string().contains("out of order"), "{e}");
    assert!(e.to_string().contains("episodes.jsonl"), "{e}");
}

#[test]
fn v21_missing_episode_file_is_named() {
    let (_dir, _, v21) = v3_and_v21(&|_, b| b);
    std::fs::remove_file(v21.join("data/chunk-000/episode_000002.parquet")).unwrap();
    let ds = Dataset::open(&v21).unwrap();
    let e = ds.frame(2, 0).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::MissingFile));
    assert!(e.to_string().contains("episode_000002.parquet"), "{e}");
    let report = sidefx_dataset::validate::validate(&ds, Default::default(), &mut |_| {});
    assert!(!report.is_valid());
    assert!(
        report
            .errors
            .iter()
            .any(|e| e.to_string().contains("episode_000002.parquet"))
    );
}

#[test]
fn malformed_jsonl_names_the_line() {
    let (_dir, _, v21) = v3_and_v21(&|_, b| b);
    std::fs::write(
        v21.join("meta/tasks.jsonl"),
        "{\"task_index\": 0, \"task\": \"a\"}\n{\"task_index\": 1\n",
    )
    .unwrap();
    let e = Dataset::open(&v21).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::MalformedMeta));
    assert!(
        e.to_string().contains("tasks.jsonl") && e.to_string().contains("line 2"),
        "{e}"
    );
}

#[test]
fn v21_stats_are_aggregated_from_episode_stats() {
    use sidefx_dataset::stats::numeric_stats;
    let (_dir, v3, v21) = v3_and_v21(&|_, b| b);
    let a = Dataset::open(&v3).unwrap();
    let mut lines = String::new();
    for e in 0..a.num_episodes() as u64 {
        let frames = a.episode_frames(e, &Columns::only(["action"])).unwrap();
        let flat: Vec<f32> = frames
            .iter()
            .flat_map(|f| f.values["action"].as_f32().unwrap().to_vec())
            .collect();
        let s = numeric_stats(&sidefx_dataset::NumericVec::Float32(flat), 7);
        // Written the way Python's json module writes a NaN-free record.
        lines +=
            &serde_json::json!({"episode_index": e, "stats": {"action": s.to_json()}}).to_string();
        lines.push('\n');
    }
    std::fs::write(v21.join("meta/episodes_stats.jsonl"), lines).unwrap();
    let b = Dataset::open(&v21).unwrap();
    let (got, want) = (&b.stats()["action"], &a.stats()["action"]);
    assert_eq!(got.count, want.count);
    for d in 0..7 {
        assert!((got.mean[d] - want.mean[d]).abs() < 1e-9);
        assert!((got.std[d] - want.std[d]).abs() < 1e-9);
        assert_eq!(got.min[d], want.min[d]);
        assert_eq!(got.max[d], want.max[d]);
    }
}
