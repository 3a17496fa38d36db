//! `dataset merge`: recordings of several days or robots as one dataset.

use sidefx_dataset::features::{DType, Feature, Features};
use sidefx_dataset::merge::{MergeOptions, merge};
use sidefx_dataset::video::Container;
use sidefx_dataset::{
    Columns, Dataset, DatasetWriter, ImageValue, Problem, RgbImage, Value, Values, WriterConfig,
};
use std::path::{Path, PathBuf};

const CAM: &str = "observation.images.top";

fn feats(video: bool) -> Features {
    let mut cam = Feature::image(64, 64);
    if video {
        cam.dtype = DType::Video;
    }
    let mut f = Features::new()
        .with("observation.state", Feature::vector(DType::Float32, 2))
        .with("action", Feature::vector(DType::Float32, 2))
        .with(CAM, cam);
    sidefx_dataset::labels::add_label_features(&mut f);
    f
}

fn frame_image(day: u64, e: u64, i: u64) -> RgbImage {
    let mut img = RgbImage::new(64, 64);
    for (k, p) in img.pixels.chunks_exact_mut(3).enumerate() {
        let (x, y) = ((k % 64) as u64, (k / 64) as u64);
        p.copy_from_slice(&[
            (x * 3 + i * 9) as u8,
            (y * 3 + e * 40) as u8,
            (day * 100 + 20) as u8,
        ]);
    }
    img
}

/// A day of recording: episodes of the given lengths and tasks.
fn day(dir: &Path, name: &str, day: u64, episodes: &[(u64, &str)], video: bool) -> Dataset {
    let root = dir.join(name);
    let mut w = DatasetWriter::create(
        &root,
        &feats(video),
        WriterConfig {
            fps: 10.0,
            ..WriterConfig::default()
        },
    )
    .unwrap();
    for (e, (len, task)) in episodes.iter().enumerate() {
        w.begin_episode().unwrap();
        for i in 0..*len {
            let mut v = Values::new();
            v.insert(
                "observation.state".into(),
                Value::f32(vec![day as f32, i as f32]),
            );
            v.insert("action".into(), Value::f32(vec![e as f32, 0.0]));
            v.insert(
                CAM.into(),
                Value::Image(ImageValue::Raw(frame_image(day, e as u64, i))),
            );
            let hit = i == 2;
            v.insert("side_effect".into(), Value::bool(vec![hit]));
            v.insert(
                "side_effect.kind".into(),
                Value::i64(vec![if hit { 4 } else { -1 }]),
            );
            w.push_frame(&v, task).unwrap();
        }
        w.end_episode().unwrap();
    }
    w.finish().unwrap();
    Dataset::open(&root).unwrap()
}

fn video_file(ds: &Dataset) -> PathBuf {
    ds.root().join(&ds.episodes()[0].videos[0].path)
}

#[test]
fn two_days_merge_with_tasks_reindexed_and_videos_copied_not_reencoded() {
    let dir = tempfile::tempdir().unwrap();
    let a = day(dir.path(), "monday", 0, &[(6, "wipe"), (8, "stack")], true);
    let b = day(dir.path(), "tuesday", 1, &[(7, "stack"), (5, "pour")], true);
    let out = dir.path().join("week");
    let mut seen = Vec::new();
    let s = merge(&[a, b], &out, MergeOptions::default(), &mut |n, of| {
        seen.push((n, of))
    })
    .unwrap();
    assert_eq!((s.episodes, s.frames, s.tasks), (4, 26, 3));
    assert_eq!(seen.last(), Some(&(4, 4)));
    let (a, b) = (
        Dataset::open(dir.path().join("monday")).unwrap(),
        Dataset::open(dir.path().join("tuesday")).unwrap(),
    );
    let m = Dataset::open(&out).unwrap();
    assert_eq!(m.tasks(), ["wipe", "stack", "pour"]);
    // Tuesday's episode 0 is episode 2, its "stack" task index 1, its
    // global indices after Monday's 14 frames.
    let f = m.frame(2, 3).unwrap();
    assert_eq!(
        (f.episode_index, f.frame_index, f.index, f.task_index),
        (2, 3, 17, 1)
    );
    assert_eq!(m.task(m.frame(3, 0).unwrap().task_index), Some("pour"));
    let cols = Columns::only(["observation.state", "action", CAM, "side_effect"]);
    for (src, e, to) in [(&a, 1, 1), (&b, 0, 2), (&b, 1, 3)] {
        let want = src.episode_frames(e, &cols).unwrap();
        let got = m.episode_frames(to, &cols).unwrap();
        for (w, g) in want.iter().zip(&got) {
            assert_eq!(w.values, g.values, "episode {to} frame {}", g.frame_index);
        }
        assert_eq!(src.labels(e).unwrap(), m.labels(to).unwrap());
    }
    // The merged camera file holds the days' coded frames unchanged.
    let mut joined = Container::open(&video_file(&m)).unwrap();
    let mut k = 0;
    for src in [&a, &b] {
        let mut c = Container::open(&video_file(src)).unwrap();
        for i in 0..c.samples.len() {
            assert_eq!(
                c.read_sample(i).unwrap(),
                joined.read_sample(k).unwrap(),
                "coded frame {k}"
            );
            k += 1;
        }
    }
    assert_eq!(k, joined.samples.len());
    // Statistics over all four episodes: 4 side-effect frames of 26.
    assert!((m.stats()["side_effect"].mean[0] - 4.0 / 26.0).abs() < 1e-9);
    assert_eq!(m.stats()[CAM].count, 26);
    let report = sidefx_dataset::validate::validate(&m, Default::default(), &mut |_| {});
    assert!(report.is_valid(), "{:?}", report.errors);
}

#[test]
fn image_and_video_datasets_do_not_merge_and_the_output_is_never_half_there() {
    let dir = tempfile::tempdir().unwrap();
    let a = day(dir.path(), "images", 0, &[(4, "wipe")], false);
    let b = day(dir.path(), "videos", 1, &[(4, "wipe")], true);
    let out = dir.path().join("both");
    let e = merge(&[a, b], &out, MergeOptions::default(), &mut |_, _| {}).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::SchemaMismatch));
    let msg = e.to_string();
    assert!(msg.contains("videos") && msg.contains(CAM), "{msg}");
    assert!(!out.exists());
    let e = merge(&[], &out, MergeOptions::default(), &mut |_, _| {}).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::Usage));
}
