//! Write a dataset, read it back: values, labels, meta files and stats.

use sidefx_core::StepLabel;
use sidefx_dataset::labels::{SIDE_EFFECT, SIDE_EFFECT_KIND};
use sidefx_dataset::synthetic::SyntheticConfig;
use sidefx_dataset::{Columns, Dataset, ImageValue, Value, Version, WriterConfig};

fn small() -> SyntheticConfig {
    SyntheticConfig {
        episodes: 5,
        min_len: 20,
        max_len: 50,
        side_effect_rate: 0.6,
        seed: 7,
        ..Default::default()
    }
}

#[test]
fn every_value_reads_back_as_written() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let cfg = small();
    let summary = cfg
        .write(&root, WriterConfig::default(), &mut |_| {})
        .unwrap();
    assert_eq!(summary.episodes, 5);
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.version(), Version::V30);
    assert_eq!(ds.num_episodes(), 5);
    assert_eq!(ds.num_frames(), summary.frames);
    assert!(ds.has_labels() && ds.has_label_kinds());
    for e in 0..5u64 {
        let (frames, task) = cfg.episode(e as usize);
        let read = ds.episode_frames(e, &Columns::All).unwrap();
        assert_eq!(read.len(), frames.len());
        assert_eq!(ds.episode(e).unwrap().tasks, vec![task.to_string()]);
        for (i, (want, got)) in frames.iter().zip(&read).enumerate() {
            assert_eq!(got.frame_index, i as u64);
            assert_eq!(got.episode_index, e);
            assert_eq!(ds.task(got.task_index), Some(task));
            assert!((got.timestamp - i as f64 / 30.0).abs() < 1e-4);
            for (k, v) in want {
                match (v, &got.values[k]) {
                    (Value::Image(ImageValue::Raw(raw)), Value::Image(enc)) => {
                        assert_eq!(&enc.to_rgb().unwrap(), raw, "{k}")
                    }
                    (a, b) => assert_eq!(a, b, "episode {e} frame {i} {k}"),
                }
            }
        }
        // Labels without images, and random access.
        let labels = ds.labels(e).unwrap().unwrap();
        let want: Vec<StepLabel> = frames
            .iter()
            .map(|v| {
                let flag = v[SIDE_EFFECT].as_numeric().unwrap().get_f64(0) != 0.0;
                StepLabel::from_stored(
                    flag,
                    v[SIDE_EFFECT_KIND].as_numeric().unwrap().get_f64(0) as i64,
                )
                .unwrap()
            })
            .collect();
        assert_eq!(labels, want);
        let mid = frames.len() as u64 / 2;
        let one = ds.frame(e, mid).unwrap();
        assert_eq!(one.values["action"], frames[mid as usize]["action"]);
        let window = ds.frames(e, 3..9, &Columns::only(["action"])).unwrap();
        assert_eq!(window.len(), 6);
        assert_eq!(window[0].frame_index, 3);
        assert_eq!(window[0].values.len(), 1);
    }
    let stats = ds.stats();
    assert_eq!(stats["action"].count, summary.frames);
    assert_eq!(stats["observation.images.top"].mean.len(), 3);
    assert_eq!(stats["index"].max, vec![(summary.frames - 1) as f64]);
}

#[test]
fn files_roll_over_at_the_size_cap_and_episodes_never_straddle() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let cfg = SyntheticConfig {
        episodes: 12,
        ..small()
    };
    // 1 MB cap and 2 files per chunk: several files, more than one chunk folder.
    let wc = WriterConfig {
        data_files_size_in_mb: 1,
        chunks_size: 2,
        ..Default::default()
    };
    let cfg = SyntheticConfig {
        image_height: 96,
        image_width: 96,
        ..cfg
    };
    let s = cfg.write(&root, wc, &mut |_| {}).unwrap();
    assert!(s.data_files >= 3, "{} files", s.data_files);
    assert!(root.join("data/chunk-001/file-000.parquet").exists());
    let ds = Dataset::open(&root).unwrap();
    for e in 0..12u64 {
        let ep = ds.episode(e).unwrap().clone();
        let last = ds.frame(e, ep.length - 1).unwrap();
        assert_eq!(last.index, ep.to - 1);
    }
    for f in std::fs::read_dir(root.join("data/chunk-000")).unwrap() {
        let len = f.unwrap().metadata().unwrap().len();
        assert!(len < 2 * 1024 * 1024, "file of {len} bytes");
    }
}

#[test]
fn deterministic_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    small()
        .write(&a, WriterConfig::default(), &mut |_| {})
        .unwrap();
    small()
        .write(&b, WriterConfig::default(), &mut |_| {})
        .unwrap();
    for rel in [
        "data/chunk-000/file-000.parquet",
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
    ] {
        assert_eq!(
            std::fs::read(a.join(rel)).unwrap(),
            std::fs::read(b.join(rel)).unwrap(),
            "{rel}"
        );
    }
}

mod property {
    use proptest::prelude::*;
    use sidefx_dataset::{
        Columns, DType, Dataset, DatasetWriter, Feature, Features, Value, Values, WriterConfig,
    };

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
        #[test]
        fn numeric_values_survive_the_round_trip(
            episodes in proptest::collection::vec(
                proptest::collection::vec((proptest::collection::vec(-1e30f32..1e30, 3), any::<i64>(), any::<bool>(), any::<f64>().prop_filter("finite", |x| x.is_finite())), 1..12),
                1..4),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let root = dir.path().join("ds");
            let feats = Features::new()
                .with("action", Feature::vector(DType::Float32, 3))
                .with("count", Feature::vector(DType::Int64, 1))
                .with("flag", Feature::vector(DType::Bool, 1))
                .with("reward", Feature::vector(DType::Float64, 1));
            let mut w = DatasetWriter::create(&root, &feats, WriterConfig::default()).unwrap();
            for ep in &episodes {
                w.begin_episode().unwrap();
                for (a, c, f, r) in ep {
                    let mut v = Values::new();
                    v.insert("action".into(), Value::f32(a.clone()));
                    v.insert("count".into(), Value::i64(vec![*c]));
                    v.insert("flag".into(), Value::bool(vec![*f]));
                    v.insert("reward".into(), Value::f64(vec![*r]));
                    w.push_frame(&v, "t").unwrap();
                }
                w.end_episode().unwrap();
            }
            w.finish().unwrap();
            let ds = Dataset::open(&root).unwrap();
            for (e, ep) in episodes.iter().enumerate() {
                let frames = ds.episode_frames(e as u64, &Columns::All).unwrap();
                prop_assert_eq!(frames.len(), ep.len());
                for (fr, (a, c, f, r)) in frames.iter().zip(ep) {
                    prop_assert_eq!(&fr.values["action"], &Value::f32(a.clone()));
                    prop_assert_eq!(&fr.values["count"], &Value::i64(vec![*c]));
                    prop_assert_eq!(&fr.values["flag"], &Value::bool(vec![*f]));
                    prop_assert_eq!(&fr.values["reward"], &Value::f64(vec![*r]));
                }
            }
        }
    }
}
