use super::*;
use crate::features::{ACTION, Feature, STATE};
use crate::image::{EncodedImage, ImageValue, RgbImage};
use crate::reader::{Columns, Dataset};
use crate::value::Value;

fn features() -> Features {
    let mut f = Features::new()
        .with("observation.images.top", Feature::image(8, 6))
        .with(STATE, Feature::vector(DType::Float32, 3))
        .with(ACTION, Feature::vector(DType::Float32, 3));
    crate::labels::add_label_features(&mut f);
    f
}

fn frame(x: f32) -> Values {
    let mut v = Values::new();
    v.insert(
        "observation.images.top".into(),
        Value::Image(ImageValue::Raw(RgbImage::new(6, 8))),
    );
    v.insert(STATE.into(), Value::f32(vec![x, x, x]));
    v.insert(ACTION.into(), Value::f32(vec![x; 3]));
    v.insert("side_effect".into(), Value::bool(vec![false]));
    v.insert("side_effect.kind".into(), Value::i64(vec![-1]));
    v
}

fn writer(dir: &tempfile::TempDir) -> DatasetWriter {
    DatasetWriter::create(dir.path().join("ds"), &features(), WriterConfig::default()).unwrap()
}

fn problem<T: std::fmt::Debug>(r: Result<T>) -> (Problem, String) {
    let e = r.unwrap_err();
    (e.problem().expect("a data problem"), e.to_string())
}

#[test]
fn bad_frames_are_rejected_with_their_location_and_lose_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = writer(&dir);
    w.begin_episode().unwrap();
    w.push_frame(&frame(0.0), "a").unwrap();
    w.push_frame(&frame(1.0), "a").unwrap();

    let mut nan = frame(2.0);
    nan.insert(ACTION.into(), Value::f32(vec![0.0, f32::NAN, 0.0]));
    let (p, msg) = problem(w.push_frame(&nan, "a"));
    assert_eq!(p, Problem::NonFinite);
    assert!(
        msg.contains("episode 0, frame 2, field \"action\""),
        "{msg}"
    );

    let mut inf = frame(2.0);
    inf.insert(STATE.into(), Value::f32(vec![f32::INFINITY, 0.0, 0.0]));
    assert_eq!(problem(w.push_frame(&inf, "a")).0, Problem::NonFinite);

    let mut short = frame(2.0);
    short.insert(STATE.into(), Value::f32(vec![0.0, 0.0]));
    let (p, msg) = problem(w.push_frame(&short, "a"));
    assert_eq!(p, Problem::ShapeMismatch);
    assert!(msg.contains("field \"observation.state\""), "{msg}");

    let mut f64s = frame(2.0);
    f64s.insert(STATE.into(), Value::f64(vec![0.0; 3]));
    assert_eq!(problem(w.push_frame(&f64s, "a")).0, Problem::DtypeMismatch);

    let mut missing = frame(2.0);
    missing.remove(ACTION);
    let (p, msg) = problem(w.push_frame(&missing, "a"));
    assert_eq!(p, Problem::MissingValue);
    assert!(msg.contains("field \"action\""), "{msg}");

    let mut extra = frame(2.0);
    extra.insert("observation.velocity".into(), Value::f32(vec![0.0]));
    assert_eq!(
        problem(w.push_frame(&extra, "a")).0,
        Problem::UnknownFeature
    );

    let mut managed = frame(2.0);
    managed.insert("timestamp".into(), Value::f32(vec![0.0]));
    assert_eq!(problem(w.push_frame(&managed, "a")).0, Problem::Usage);

    let mut big = frame(2.0);
    big.insert(
        "observation.images.top".into(),
        Value::Image(ImageValue::Raw(RgbImage::new(8, 8))),
    );
    let (p, msg) = problem(w.push_frame(&big, "a"));
    assert_eq!(p, Problem::ShapeMismatch);
    assert!(msg.contains("8x8"), "{msg}");

    let mut garbage = frame(2.0);
    garbage.insert(
        "observation.images.top".into(),
        Value::Image(ImageValue::Encoded(EncodedImage {
            bytes: vec![1, 2, 3],
            path: None,
        })),
    );
    assert_eq!(problem(w.push_frame(&garbage, "a")).0, Problem::BadImage);

    let mut contradiction = frame(2.0);
    contradiction.insert("side_effect.kind".into(), Value::i64(vec![9]));
    // Label contents are checked on read and by validation; the writer
    // stores what the caller labels. Only types and shapes are its business.
    w.push_frame(&contradiction, "a").unwrap();

    w.push_frame(&frame(3.0), "a").unwrap();
    w.end_episode().unwrap();
    w.finish().unwrap();
    let ds = Dataset::open(dir.path().join("ds")).unwrap();
    let frames = ds.episode_frames(0, &Columns::only([STATE])).unwrap();
    let xs: Vec<f32> = frames
        .iter()
        .map(|f| f.values[STATE].as_f32().unwrap()[0])
        .collect();
    assert_eq!(
        xs,
        vec![0.0, 1.0, 2.0, 3.0],
        "every accepted frame kept, every rejected one absent"
    );
    let e = ds.labels(0).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::BadLabel));
    assert!(e.to_string().contains("frame 2"), "{e}");
}

#[test]
fn calls_out_of_order_are_usage_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = writer(&dir);
    assert_eq!(problem(w.push_frame(&frame(0.0), "a")).0, Problem::Usage);
    assert_eq!(problem(w.end_episode()).0, Problem::Usage);
    w.begin_episode().unwrap();
    assert_eq!(problem(w.begin_episode()).0, Problem::Usage);
    assert_eq!(problem(w.end_episode()).0, Problem::Usage, "empty episode");
    w.begin_episode().unwrap();
    w.push_frame(&frame(0.0), "a").unwrap();
    let (p, _) = problem(w.finish());
    assert_eq!(p, Problem::Usage, "finish with an open episode");
}

#[test]
fn aborted_episode_leaves_no_trace() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = writer(&dir);
    w.begin_episode().unwrap();
    w.push_frame(&frame(0.0), "kept task").unwrap();
    w.end_episode().unwrap();
    w.begin_episode().unwrap();
    w.push_frame(&frame(5.0), "abandoned task").unwrap();
    w.abort_episode();
    w.begin_episode().unwrap();
    w.push_frame(&frame(1.0), "second task").unwrap();
    w.push_frame(&frame(1.5), "kept task").unwrap();
    w.end_episode().unwrap();
    let s = w.finish().unwrap();
    assert_eq!((s.episodes, s.frames, s.tasks), (2, 3, 2));
    let ds = Dataset::open(dir.path().join("ds")).unwrap();
    assert_eq!(ds.tasks(), ["kept task", "second task"]);
    assert_eq!(ds.episode(1).unwrap().tasks, ["second task", "kept task"]);
    let f = ds.frame(1, 1).unwrap();
    assert_eq!(ds.task(f.task_index), Some("kept task"));
    assert_eq!(f.index, 2);
}

#[test]
fn an_unfinished_write_never_reads_as_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("ds");
    let mut w = writer(&dir);
    w.begin_episode().unwrap();
    w.push_frame(&frame(0.0), "a").unwrap();
    w.end_episode().unwrap();
    let partial = w.partial_path().to_path_buf();
    drop(w); // as a crash would
    assert!(!root.exists());
    assert_eq!(
        Dataset::open(&root).unwrap_err().problem(),
        Some(Problem::MissingFile)
    );
    assert_eq!(
        Dataset::open(&partial).unwrap_err().problem(),
        Some(Problem::MissingFile)
    );
    // The leftover blocks a new writer unless overwrite is asked for.
    let again = DatasetWriter::create(&root, &features(), WriterConfig::default());
    assert_eq!(problem(again).0, Problem::AlreadyExists);
    let w = DatasetWriter::create(
        &root,
        &features(),
        WriterConfig {
            overwrite: true,
            ..Default::default()
        },
    )
    .unwrap();
    w.finish().unwrap();
    let ds = Dataset::open(&root).unwrap();
    assert_eq!(ds.num_episodes(), 0);
    assert!(!partial.exists());
}

#[test]
fn an_existing_dataset_is_not_overwritten_by_default() {
    let dir = tempfile::tempdir().unwrap();
    writer(&dir).finish().unwrap();
    assert_eq!(
        problem(DatasetWriter::create(
            dir.path().join("ds"),
            &features(),
            WriterConfig::default()
        ))
        .0,
        Problem::AlreadyExists
    );
}

#[test]
fn unsupported_declarations_are_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let video = features().with(
        "observation.images.wrist",
        Feature::new(DType::Video, vec![8, 8, 3]),
    );
    let no_room = WriterConfig {
        video_files_size_in_mb: 0,
        ..WriterConfig::default()
    };
    let (p, msg) = problem(DatasetWriter::create(dir.path().join("v"), &video, no_room));
    assert_eq!(p, Problem::Usage);
    assert!(msg.contains("video_files_size_in_mb"), "{msg}");
    let slash = Features::new().with("a/b", Feature::vector(DType::Float32, 1));
    assert_eq!(
        problem(DatasetWriter::create(
            dir.path().join("s"),
            &slash,
            WriterConfig::default()
        ))
        .0,
        Problem::MalformedMeta
    );
    let bad_label = Features::new().with("side_effect", Feature::vector(DType::Int64, 1));
    assert_eq!(
        problem(DatasetWriter::create(
            dir.path().join("l"),
            &bad_label,
            WriterConfig::default()
        ))
        .0,
        Problem::BadLabel
    );
    assert_eq!(
        problem(DatasetWriter::create(
            dir.path().join("f"),
            &features(),
            WriterConfig {
                fps: 0.0,
                ..Default::default()
            }
        ))
        .0,
        Problem::Usage
    );
}

#[test]
fn a_failed_episode_write_stops_the_writer() {
    let dir = tempfile::tempdir().unwrap();
    let synth = crate::synthetic::SyntheticConfig {
        min_len: 40,
        max_len: 40,
        image_height: 96,
        image_width: 96,
        ..Default::default()
    };
    let root = dir.path().join("ds");
    let cfg = WriterConfig {
        data_files_size_in_mb: 1,
        ..Default::default()
    };
    let mut w = DatasetWriter::create(&root, &synth.features(), cfg).unwrap();
    let write = |w: &mut DatasetWriter, e: usize| -> Result<EpisodeSummary> {
        let (frames, task) = synth.episode(e);
        w.begin_episode()?;
        for v in &frames {
            w.push_frame(v, task)?;
        }
        w.end_episode()
    };
    write(&mut w, 0).unwrap();
    // The next episode rolls over to a new file; make its folder unusable.
    let chunk = w.partial_path().join("data/chunk-000");
    std::fs::rename(&chunk, w.partial_path().join("moved")).unwrap();
    std::fs::write(&chunk, b"not a folder").unwrap();
    let e = write(&mut w, 1).unwrap_err();
    assert!(e.to_string().contains("data/chunk-000"), "{e}");
    let (p, msg) = problem(w.begin_episode());
    assert_eq!(p, Problem::Usage);
    assert!(msg.contains("failed earlier"), "{msg}");
    assert_eq!(problem(w.finish()).0, Problem::Usage);
    assert!(!root.exists(), "a broken write is never renamed into place");
}

#[test]
fn default_columns_must_keep_lerobot_declarations() {
    let dir = tempfile::tempdir().unwrap();
    let f = features().with("timestamp", Feature::new(DType::Float64, vec![1]));
    let (p, msg) = problem(DatasetWriter::create(
        dir.path().join("ds"),
        &f,
        WriterConfig::default(),
    ));
    assert_eq!(p, Problem::MalformedMeta);
    assert!(msg.contains("field \"timestamp\""), "{msg}");
    let same = features().with("timestamp", Feature::new(DType::Float32, vec![1]));
    DatasetWriter::create(dir.path().join("ok"), &same, WriterConfig::default()).unwrap();
}
