//! Label files in and out of datasets: `label apply` and `label export`.

mod common;

use common::*;
use sidefx_core::{SideEffectKind, StepLabel};
use sidefx_dataset::features::{DType, Feature, Features};
use sidefx_dataset::label_file::{Interval, LabelFile};
use sidefx_dataset::relabel::{ApplyOptions, apply, export};
use sidefx_dataset::{
    Dataset, DatasetWriter, ImageValue, Problem, RgbImage, Value, Values, WriterConfig,
};
use std::path::{Path, PathBuf};

/// An unlabeled recording with one video camera, as a robot team has it.
fn unlabeled_video(dir: &Path) -> PathBuf {
    let root = dir.join("recording");
    let feats = Features::new()
        .with("observation.state", Feature::vector(DType::Float32, 2))
        .with("action", Feature::vector(DType::Float32, 2))
        .with(
            "observation.images.top",
            Feature::new(DType::Video, vec![64, 64, 3]),
        );
    let cfg = WriterConfig {
        fps: 10.0,
        ..WriterConfig::default()
    };
    let mut w = DatasetWriter::create(&root, &feats, cfg).unwrap();
    for (e, len) in [14u64, 9, 11].into_iter().enumerate() {
        w.begin_episode().unwrap();
        for i in 0..len {
            let mut img = RgbImage::new(64, 64);
            for p in img.pixels.chunks_exact_mut(3) {
                p.copy_from_slice(&[(i * 10) as u8, (e * 60) as u8, 90]);
            }
            let mut v = Values::new();
            v.insert("observation.state".into(), Value::f32(vec![i as f32, 0.0]));
            v.insert("action".into(), Value::f32(vec![0.0, 1.0]));
            v.insert(
                "observation.images.top".into(),
                Value::Image(ImageValue::Raw(img)),
            );
            w.push_frame(&v, "wipe the table").unwrap();
        }
        w.end_episode().unwrap();
    }
    w.finish().unwrap();
    root
}

fn interval(id: &str, first: u64, last: u64, kind: Option<&str>) -> Interval {
    Interval {
        id: id.into(),
        first,
        last,
        kind: kind.map(String::from),
        note: Some("seen in review".into()),
        labeled_by: Some("ana".into()),
        labeled_at: Some("2026-12-18T10:00:00Z".into()),
    }
}

fn reviewed(ds: &Dataset) -> LabelFile {
    let mut f = export(ds).unwrap();
    for e in &mut f.episodes {
        e.reviewed = true;
    }
    f.episodes[0].intervals = vec![interval("a", 3, 6, Some("disturbance"))];
    f.episodes[2].intervals = vec![
        interval("b", 0, 1, None),
        interval("c", 8, 10, Some("collision")),
    ];
    f
}

fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(root).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn applied_labels_read_back_and_the_videos_are_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let root = unlabeled_video(dir.path());
    let ds = Dataset::open(&root).unwrap();
    assert!(!ds.has_labels());
    let untouched = export(&ds).unwrap();
    assert!(
        untouched
            .episodes
            .iter()
            .all(|e| !e.reviewed && e.intervals.is_empty())
    );

    let labels = reviewed(&ds);
    let path = dir.path().join("labels.json");
    labels.write(&path).unwrap();
    let labels = LabelFile::read(&path).unwrap();
    let out = dir.path().join("labeled");
    let s = apply(&ds, &labels, &path, &out, ApplyOptions::default()).unwrap();
    assert_eq!((s.episodes, s.positive_frames, s.data_files), (3, 9, 1));

    let l = Dataset::open(&out).unwrap();
    assert!(l.has_label_kinds());
    let e0 = l.labels(0).unwrap().unwrap();
    assert_eq!(e0[2], StepLabel::CLEAN);
    assert_eq!(e0[3], StepLabel::positive(SideEffectKind::Disturbance));
    let e2 = l.labels(2).unwrap().unwrap();
    assert_eq!(e2[1], StepLabel::positive_unknown_kind());
    assert_eq!(e2[10], StepLabel::positive(SideEffectKind::Collision));
    assert!(
        l.labels(1)
            .unwrap()
            .unwrap()
            .iter()
            .all(|x| !x.is_positive())
    );
    // Everything else reads as before, cameras included.
    for e in 0..3 {
        assert_eq!(
            ds.frame(e, 2).unwrap().get("observation.images.top"),
            l.frame(e, 2).unwrap().get("observation.images.top")
        );
    }
    assert_eq!(l.episodes()[1].videos, ds.episodes()[1].videos);
    // The camera files are byte for byte the recording's.
    let video = "videos/observation.images.top/chunk-000/file-000.mp4";
    assert_eq!(
        std::fs::read(root.join(video)).unwrap(),
        std::fs::read(out.join(video)).unwrap()
    );
    assert_eq!(files_under(&root), files_under(&out));
    assert!(s.linked + s.copied >= 1);
    // Statistics cover the new columns: 9 of 34 frames.
    let mean = l.stats()["side_effect"].mean[0];
    assert!((mean - 9.0 / 34.0).abs() < 1e-9, "{mean}");
    let report = sidefx_dataset::validate::validate(&l, Default::default(), &mut |_| {});
    assert!(report.is_valid(), "{:?}", report.errors);

    // And out again: the same intervals.
    let back = export(&l).unwrap();
    let spans = |f: &LabelFile| -> Vec<(u64, u64, u64, Option<String>)> {
        f.episodes
            .iter()
            .flat_map(|e| {
                e.intervals
                    .iter()
                    .map(move |i| (e.episode_index, i.first, i.last, i.kind.clone()))
            })
            .collect()
    };
    assert_eq!(spans(&back), spans(&labels));
    assert!(back.episodes.iter().all(|e| e.reviewed));
}

#[test]
fn applying_to_a_labeled_dataset_replaces_its_labels_in_v30_and_v21() {
    let (_dir, v3, v21) = v3_and_v21(&|_, b| b);
    for root in [v3, v21] {
        let ds = Dataset::open(&root).unwrap();
        assert!(
            ds.labels(0)
                .unwrap()
                .unwrap()
                .iter()
                .any(|l| l.is_positive())
        );
        let mut labels = export(&ds).unwrap();
        for e in &mut labels.episodes {
            e.intervals.clear();
        }
        labels.episodes[1].intervals = vec![interval("x", 2, 4, Some("wrong_goal"))];
        let out = root.with_file_name(format!(
            "{}-relabeled",
            root.file_name().unwrap().to_string_lossy()
        ));
        apply(
            &ds,
            &labels,
            Path::new("l.json"),
            &out,
            ApplyOptions::default(),
        )
        .unwrap();
        let l = Dataset::open(&out).unwrap();
        assert_eq!(l.version(), ds.version());
        assert!(
            l.labels(0)
                .unwrap()
                .unwrap()
                .iter()
                .all(|x| !x.is_positive())
        );
        let e1 = l.labels(1).unwrap().unwrap();
        assert_eq!(e1.iter().filter(|x| x.is_positive()).count(), 3);
        assert_eq!(e1[2], StepLabel::positive(SideEffectKind::WrongGoal));
        // The other columns are untouched.
        let cols = sidefx_dataset::Columns::only(["observation.state", "observation.images.top"]);
        assert_eq!(
            ds.episode_frames(2, &cols).unwrap(),
            l.episode_frames(2, &cols).unwrap()
        );
        let report = sidefx_dataset::validate::validate(&l, Default::default(), &mut |_| {});
        assert!(report.is_valid(), "{:?}", report.errors);
    }
}

#[test]
fn unreviewed_mismatched_or_bad_labels_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let root = unlabeled_video(dir.path());
    let ds = Dataset::open(&root).unwrap();
    let out = dir.path().join("labeled");
    let p = Path::new("labels.json");
    let mut labels = reviewed(&ds);
    labels.episodes[1].reviewed = false;
    let e = apply(&ds, &labels, p, &out, ApplyOptions::default()).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::BadLabel));
    assert!(
        e.to_string().contains("episodes 1") && e.to_string().contains("labels.json"),
        "{e}"
    );
    let allowed = ApplyOptions {
        allow_unreviewed: true,
        ..ApplyOptions::default()
    };
    let s = apply(&ds, &labels, p, &out, allowed).unwrap();
    assert_eq!(s.unreviewed, [1]);
    // The output exists now: a second apply refuses to overwrite it.
    let e = apply(&ds, &labels, p, &out, allowed).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::AlreadyExists));

    let mut past_end = reviewed(&ds);
    past_end.episodes[1].intervals = vec![interval("z", 5, 9, None)];
    let out2 = dir.path().join("labeled2");
    let e = apply(&ds, &past_end, p, &out2, ApplyOptions::default()).unwrap_err();
    assert!(
        e.to_string().contains("episode 1") && e.to_string().contains("9 frames"),
        "{e}"
    );
    let mut other = reviewed(&ds);
    other.dataset.frames += 1;
    let e = apply(&ds, &other, p, &out2, ApplyOptions::default()).unwrap_err();
    assert!(e.to_string().contains("35 frames"), "{e}");
    // Nothing half-written is left beside the output.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains("labeled2")), "{names:?}");
}
