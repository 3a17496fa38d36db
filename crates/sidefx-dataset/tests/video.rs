//! Video decoding against files FFmpeg writes the way LeRobot does
//! (SVT-AV1, yuv420p, GOP 2, crf 30).

use sidefx_dataset::RgbImage;
use sidefx_dataset::video::encode::{EncodeOptions, encode};
use sidefx_dataset::video::{Codec, TIMESTAMP_TOLERANCE_S, VideoCache, VideoReader};

/// A frame that differs from its neighbours: a square that moves, on
/// gradients that shift with the frame index.
fn pattern(w: u32, h: u32, i: u32) -> RgbImage {
    let mut img = RgbImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let inside = (x + 200 - (i * 7) % 200) % w < w / 4 && (y + i * 3) % h < h / 4;
            let rgb = if inside {
                [240, 40, 40]
            } else {
                [
                    ((x * 255 / w) as u8).wrapping_add((i * 5 % 256) as u8),
                    (y * 255 / h) as u8,
                    (i * 9 % 200) as u8 + 20,
                ]
            };
            img.put(x, y, rgb);
        }
    }
    img
}

fn mean_abs_diff(a: &RgbImage, b: &RgbImage) -> f64 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let s: u64 = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(&x, &y)| x.abs_diff(y) as u64)
        .sum();
    s as f64 / a.pixels.len() as f64
}

fn write_video(
    dir: &std::path::Path,
    frames: &[RgbImage],
    fps: f64,
    opts: &EncodeOptions,
) -> std::path::PathBuf {
    let path = dir.join("cam.mp4");
    encode(frames, fps, &path, opts).unwrap();
    path
}

#[test]
fn decoded_frames_match_their_sources_within_codec_error() {
    let dir = tempfile::tempdir().unwrap();
    let src: Vec<RgbImage> = (0..24).map(|i| pattern(96, 64, i)).collect();
    let path = write_video(dir.path(), &src, 30.0, &EncodeOptions::default());
    let mut r = VideoReader::open(&path).unwrap();
    let info = r.info();
    assert_eq!(info.codec, Codec::Av1);
    assert_eq!((info.width, info.height, info.frames), (96, 64, 24));
    // GOP 2: every other frame is a keyframe.
    assert_eq!(info.keyframes, 12);
    assert!((info.fps.unwrap() - 30.0).abs() < 1e-6);
    for (i, s) in src.iter().enumerate() {
        let got = r.frame_at(i as f64 / 30.0).unwrap();
        let own = mean_abs_diff(&got, s);
        assert!(own < 10.0, "frame {i}: mean error {own}");
        // It is this frame, not a neighbour.
        for j in [i.wrapping_sub(1), i + 1] {
            if let Some(n) = src.get(j) {
                assert!(
                    mean_abs_diff(&got, n) > own + 2.0,
                    "frame {i} looks like frame {j}"
                );
            }
        }
    }
    // Sequential reading decoded each frame once, after one seek.
    assert_eq!(r.counts(), (24, 1));
}

#[test]
fn random_and_sequential_access_agree() {
    let dir = tempfile::tempdir().unwrap();
    let src: Vec<RgbImage> = (0..30).map(|i| pattern(64, 64, i)).collect();
    let opts = EncodeOptions {
        gop: 8,
        ..EncodeOptions::default()
    };
    let path = write_video(dir.path(), &src, 15.0, &opts);
    let mut seq = VideoReader::open(&path).unwrap();
    let all: Vec<RgbImage> = (0..30).map(|i| seq.frame(i).unwrap()).collect();
    let mut rnd = VideoReader::open(&path).unwrap();
    for i in [17usize, 3, 29, 0, 16, 15, 8, 9, 22, 21] {
        assert_eq!(rnd.frame_at(i as f64 / 15.0).unwrap(), all[i], "frame {i}");
    }
    // Forward within a GOP goes on decoding; backward or across a later
    // keyframe seeks.
    let (_, seeks) = rnd.counts();
    assert!(
        seeks < 10,
        "{seeks} seeks for 10 reads, some of them forward in one GOP"
    );
    // The cache hands the same frames out and keeps the reader.
    let cache = VideoCache::new(2);
    let times: Vec<f64> = (10..14).map(|i| i as f64 / 15.0).collect();
    assert_eq!(
        cache.frames_at(&path, &times).unwrap(),
        all[10..14].to_vec()
    );
    assert_eq!(cache.idle(), 1);
}

#[test]
fn a_time_between_frames_is_refused_naming_the_nearest() {
    let dir = tempfile::tempdir().unwrap();
    let src: Vec<RgbImage> = (0..6).map(|i| pattern(64, 64, i)).collect();
    let path = write_video(dir.path(), &src, 10.0, &EncodeOptions::default());
    let mut r = VideoReader::open(&path).unwrap();
    // Within LeRobot's tolerance is the frame itself.
    let near = r.frame_at(0.2 + TIMESTAMP_TOLERANCE_S / 2.0).unwrap();
    assert_eq!(near, r.frame(2).unwrap());
    let e = r.frame_at(0.25).unwrap_err().to_string();
    assert!(
        e.contains("cam.mp4") && e.contains("0.250000") && e.contains("nearest"),
        "{e}"
    );
    let e = r.frame_at(0.9).unwrap_err().to_string();
    assert!(e.contains("0.500000 s"), "{e}");
}

#[test]
fn other_codecs_and_broken_files_get_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let src: Vec<RgbImage> = (0..4).map(|i| pattern(64, 64, i)).collect();
    let opts = EncodeOptions {
        codec: "libx264".into(),
        ..EncodeOptions::default()
    };
    let path = write_video(dir.path(), &src, 10.0, &opts);
    let e = VideoReader::open(&path).err().expect("H.264 refused");
    assert!(e.unsupported && e.detail.contains("H.264"), "{e}");
    let junk = dir.path().join("junk.mp4");
    std::fs::write(&junk, b"not a video at all").unwrap();
    let e = VideoReader::open(&junk).err().expect("junk refused");
    assert!(!e.unsupported && e.to_string().contains("junk.mp4"), "{e}");
    let e = VideoReader::open(&dir.path().join("absent.mp4"))
        .err()
        .unwrap();
    assert!(e.to_string().contains("absent.mp4"), "{e}");
}

mod dataset {
    use super::{mean_abs_diff, pattern};
    use sidefx_dataset::features::{DType, Feature, Features};
    use sidefx_dataset::{
        Columns, Dataset, DatasetWriter, ImageValue, Value, Values, WriterConfig,
    };

    const CAMS: [&str; 2] = ["observation.images.top", "observation.images.wrist"];

    fn features() -> Features {
        Features::new()
            .with("observation.state", Feature::vector(DType::Float32, 3))
            .with("action", Feature::vector(DType::Float32, 3))
            .with(CAMS[0], Feature::new(DType::Video, vec![64, 80, 3]))
            .with(CAMS[1], Feature::new(DType::Video, vec![64, 64, 3]))
    }

    /// Camera `c`'s frame `i` of episode `e`: distinct across episodes.
    fn source(c: usize, e: u64, i: u64) -> sidefx_dataset::RgbImage {
        let w = if c == 0 { 80 } else { 64 };
        pattern(w, 64, (e * 37 + i * 2 + c as u64 * 11) as u32)
    }

    /// Episodes of 7, 12 and 9 frames, all in one file per camera.
    fn write(dir: &std::path::Path, cap_mb: u64) -> std::path::PathBuf {
        let root = dir.join("ds");
        let cfg = WriterConfig {
            fps: 15.0,
            video_files_size_in_mb: cap_mb,
            ..WriterConfig::default()
        };
        let mut w = DatasetWriter::create(&root, &features(), cfg).unwrap();
        for (e, len) in [7u64, 12, 9].into_iter().enumerate() {
            w.begin_episode().unwrap();
            for i in 0..len {
                let mut v = Values::new();
                v.insert(
                    "observation.state".into(),
                    Value::f32(vec![i as f32, e as f32, 0.0]),
                );
                v.insert("action".into(), Value::f32(vec![0.5; 3]));
                for (c, key) in CAMS.iter().enumerate() {
                    let img = source(c, e as u64, i);
                    v.insert(key.to_string(), Value::Image(ImageValue::Raw(img)));
                }
                w.push_frame(&v, "stack the blocks").unwrap();
            }
            w.end_episode().unwrap();
        }
        w.finish().unwrap();
        root
    }

    #[test]
    fn a_video_dataset_reads_back_each_episodes_own_frames() {
        let dir = tempfile::tempdir().unwrap();
        let root = write(dir.path(), 200);
        let ds = Dataset::open(&root).unwrap();
        // One file per camera holds all three episodes.
        let eps = ds.episodes();
        assert_eq!(eps[2].videos[0].path, eps[0].videos[0].path);
        // Where FFmpeg put the episode, within LeRobot's tolerance of 7 frames in.
        assert!((eps[1].videos[0].from_timestamp - 7.0 / 15.0).abs() < 1e-4);
        assert!((eps[2].videos[1].to_timestamp - 28.0 / 15.0).abs() < 1e-4);
        let info = ds.features().get(CAMS[0]).unwrap().info.clone().unwrap();
        assert_eq!(info["video.codec"], "av1");
        assert_eq!(info["video.width"], 80);
        assert!(
            ds.stats().contains_key(CAMS[1]),
            "video features have image stats"
        );
        assert!(
            root.join("videos/observation.images.top/chunk-000/file-000.mp4")
                .exists()
        );
        for e in 0..3u64 {
            let frames = ds.episode_frames(e, &Columns::All).unwrap();
            for f in &frames {
                for (c, key) in CAMS.iter().enumerate() {
                    let Some(Value::Image(ImageValue::Raw(got))) = f.get(key) else {
                        panic!("episode {e} frame {}: no decoded {key}", f.frame_index)
                    };
                    let want = source(c, e, f.frame_index);
                    let err = mean_abs_diff(got, &want);
                    assert!(
                        err < 10.0,
                        "episode {e} frame {} {key}: error {err}",
                        f.frame_index
                    );
                    // Not the neighbouring episode's frame at the boundary.
                    if f.frame_index == 0 && e > 0 {
                        let prev = source(c, e - 1, eps[e as usize - 1].length - 1);
                        assert!(mean_abs_diff(got, &prev) > err + 2.0);
                    }
                }
            }
            // A window and single frames agree with the whole episode.
            let win = ds.frames(e, 2..5, &Columns::only([CAMS[1]])).unwrap();
            for (k, f) in win.iter().enumerate() {
                assert_eq!(f.get(CAMS[1]), frames[2 + k].get(CAMS[1]));
            }
            let last = frames.len() as u64 - 1;
            assert_eq!(
                ds.frame(e, last).unwrap().get(CAMS[0]),
                frames[last as usize].get(CAMS[0])
            );
        }
        let report = sidefx_dataset::validate::validate(&ds, Default::default(), &mut |_| {});
        assert!(report.is_valid(), "{:?}", report.errors);
    }

    /// Frames that barely compress: a few of them pass a megabyte.
    fn noise(e: u64, i: u64) -> sidefx_dataset::RgbImage {
        let mut x = (e * 1000 + i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let pixels = (0..256 * 256 * 3)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 56) as u8
            })
            .collect();
        sidefx_dataset::RgbImage::from_pixels(256, 256, pixels).unwrap()
    }

    #[test]
    fn a_camera_rolls_over_to_new_files_and_chunks_at_the_cap() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("noisy");
        let cfg = WriterConfig {
            fps: 10.0,
            video_files_size_in_mb: 1,
            chunks_size: 2,
            ..WriterConfig::default()
        };
        let feats = Features::new()
            .with("observation.state", Feature::vector(DType::Float32, 1))
            .with("action", Feature::vector(DType::Float32, 1))
            .with(CAMS[0], Feature::new(DType::Video, vec![256, 256, 3]));
        let mut w = DatasetWriter::create(&root, &feats, cfg).unwrap();
        for e in 0..3u64 {
            w.begin_episode().unwrap();
            for i in 0..30 {
                let mut v = Values::new();
                v.insert("observation.state".into(), Value::f32(vec![0.0]));
                v.insert("action".into(), Value::f32(vec![0.0]));
                v.insert(CAMS[0].into(), Value::Image(ImageValue::Raw(noise(e, i))));
                w.push_frame(&v, "t").unwrap();
            }
            w.end_episode().unwrap();
        }
        w.finish().unwrap();
        let ds = Dataset::open(&root).unwrap();
        let spans: Vec<_> = ds.episodes().iter().map(|e| e.videos[0].clone()).collect();
        let names: Vec<String> = spans
            .iter()
            .map(|s| s.path.to_string_lossy().replace(CAMS[0], "K"))
            .collect();
        assert_eq!(
            names,
            [
                "videos/K/chunk-000/file-000.mp4",
                "videos/K/chunk-000/file-001.mp4",
                "videos/K/chunk-001/file-000.mp4"
            ]
        );
        assert!(spans.iter().all(|s| s.from_timestamp == 0.0));
        // No leftover episode parts.
        let leftovers: Vec<_> = std::fs::read_dir(root.join("videos").join(CAMS[0]))
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
        for e in [2u64, 0] {
            let got = ds.frame(e, 17).unwrap();
            let Some(Value::Image(ImageValue::Raw(img))) = got.get(CAMS[0]) else {
                panic!()
            };
            let own = mean_abs_diff(img, &noise(e, 17));
            assert!(
                own + 10.0 < mean_abs_diff(img, &noise(e, 16)),
                "episode {e}: {own}"
            );
        }
    }

    #[test]
    fn a_missing_video_file_is_named_with_its_episode() {
        let dir = tempfile::tempdir().unwrap();
        let root = write(dir.path(), 200);
        let ds = Dataset::open(&root).unwrap();
        let missing = root.join("videos/observation.images.top/chunk-000/file-000.mp4");
        std::fs::remove_file(&missing).unwrap();
        let e = ds.frame(1, 0).unwrap_err();
        assert_eq!(e.problem(), Some(sidefx_dataset::Problem::MissingFile));
        let msg = e.to_string();
        assert!(
            msg.contains("file-000.mp4") && msg.contains("episode 1"),
            "{msg}"
        );
    }

    #[test]
    fn validate_decodes_every_video_frame_and_quick_samples_three() {
        use sidefx_dataset::validate::{ValidateOptions, validate};
        let dir = tempfile::tempdir().unwrap();
        let root = write(dir.path(), 200);
        let quick = ValidateOptions {
            decode_images: false,
            ..ValidateOptions::default()
        };
        {
            let ds = Dataset::open(&root).unwrap();
            let r = validate(&ds, quick, &mut |_| {});
            assert!(r.is_valid(), "{:?}", r.errors);
            assert_eq!(r.frames_checked, 28);
        }
        // Garble the coded bytes of episode 1's frame 8 (the file's frame
        // 15, a keyframe: each episode is encoded on its own) in the wrist
        // camera's file.
        let file = root.join("videos/observation.images.wrist/chunk-000/file-000.mp4");
        let c = sidefx_dataset::video::Container::open(&file).unwrap();
        let s = c.samples[15];
        assert!(s.keyframe);
        drop(c);
        let mut bytes = std::fs::read(&file).unwrap();
        for b in &mut bytes[s.offset as usize..(s.offset + s.size as u64) as usize] {
            *b = 0xff;
        }
        std::fs::write(&file, bytes).unwrap();
        let ds = Dataset::open(&root).unwrap();
        let r = validate(&ds, ValidateOptions::default(), &mut |_| {});
        assert_eq!(r.errors.len(), 1, "{:?}", r.errors);
        let msg = r.errors[0].to_string();
        assert!(
            msg.contains("file-000.mp4")
                && msg.contains("episode 1, frame 8")
                && msg.contains("wrist")
                && msg.contains("video frame 15"),
            "{msg}"
        );
        // Frames 0, 5 and 11 of episode 1 are sampled, which need neither
        // frame 8 nor 9; the quick pass still reads every frame's columns.
        let r = validate(&ds, quick, &mut |_| {});
        assert!(r.is_valid(), "{:?}", r.errors);
        assert_eq!(r.frames_checked, 28);
    }

    #[test]
    fn a_file_of_many_short_episodes_finds_every_episodes_frames() {
        // FFmpeg places each joined episode by rounded durations; after
        // dozens of them the episode table must still say where each is.
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("many");
        let cfg = WriterConfig {
            fps: 30.0,
            ..WriterConfig::default()
        };
        let feats = Features::new()
            .with("observation.state", Feature::vector(DType::Float32, 1))
            .with("action", Feature::vector(DType::Float32, 1))
            .with(CAMS[1], Feature::new(DType::Video, vec![64, 64, 3]));
        let mut w = DatasetWriter::create(&root, &feats, cfg).unwrap();
        // One frame each: 1/30 s is no whole number of microseconds, so
        // FFmpeg's rounding adds up over the parts.
        for e in 0..120u64 {
            w.begin_episode().unwrap();
            for i in 0..1 {
                let mut v = Values::new();
                v.insert("observation.state".into(), Value::f32(vec![0.0]));
                v.insert("action".into(), Value::f32(vec![0.0]));
                v.insert(
                    CAMS[1].into(),
                    Value::Image(ImageValue::Raw(source(1, e, i))),
                );
                w.push_frame(&v, "t").unwrap();
            }
            w.end_episode().unwrap();
        }
        w.finish().unwrap();
        let ds = Dataset::open(&root).unwrap();
        // Each episode starts where the joined file has its first frame.
        let c =
            sidefx_dataset::video::Container::open(&root.join(&ds.episodes()[0].videos[0].path))
                .unwrap();
        for (e, ep) in ds.episodes().iter().enumerate() {
            assert_eq!(ep.videos[0].from_timestamp, c.samples[e].pts, "episode {e}");
        }
        for e in [0u64, 17, 118, 119] {
            for f in 0..1 {
                let fr = ds.frame(e, f).unwrap();
                let Some(Value::Image(ImageValue::Raw(img))) = fr.get(CAMS[1]) else {
                    panic!()
                };
                let own = mean_abs_diff(img, &source(1, e, f));
                assert!(own < 10.0, "episode {e} frame {f}: {own}");
            }
        }
        let r = sidefx_dataset::validate::validate(&ds, Default::default(), &mut |_| {});
        assert!(r.is_valid(), "{:?}", r.errors);
    }
}
