//! The dataset benchmark behind `sidefx bench`: write a dataset of two 64×64
//! RGB cameras plus 7-D state and action, then read it back sequentially and
//! at random.

use crate::error::Result;
use crate::reader::{Columns, Dataset};
use crate::synthetic::SyntheticConfig;
use crate::value::Value;
use crate::writer::{DatasetWriter, WriterConfig};
use rand::{RngExt, SeedableRng};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatasetBenchConfig {
    pub frames: u64,
    pub episode_len: u64,
    pub image_size: usize,
    pub random_reads: u64,
    pub seed: u64,
}

impl Default for DatasetBenchConfig {
    fn default() -> Self {
        DatasetBenchConfig {
            frames: 20_000,
            episode_len: 500,
            image_size: 64,
            random_reads: 2_000,
            seed: 0,
        }
    }
}

/// Peak resident memory so far in MiB, from /proc (None elsewhere).
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

#[derive(Debug, Clone, Serialize)]
pub struct DatasetBench {
    pub frames: u64,
    pub episodes: u64,
    pub bytes_on_disk: u64,
    pub write_frames_per_s: f64,
    /// All columns, images left as PNG bytes.
    pub sequential_read_frames_per_s: f64,
    /// All columns, both images decoded to pixels.
    pub sequential_read_decoded_frames_per_s: f64,
    /// One frame at a random episode and frame, all columns.
    pub random_read_frames_per_s: f64,
    /// One frame at random, state and action only.
    pub random_read_state_action_frames_per_s: f64,
    /// (frames written so far, peak RSS MiB) during the write.
    pub write_peak_rss_mib: Vec<(u64, f64)>,
}

fn dir_size(p: &Path) -> u64 {
    let Ok(rd) = std::fs::read_dir(p) else {
        return 0;
    };
    rd.flatten()
        .map(|e| {
            let m = e.metadata().ok();
            if m.as_ref().is_some_and(|m| m.is_dir()) {
                dir_size(&e.path())
            } else {
                m.map_or(0, |m| m.len())
            }
        })
        .sum()
}

/// The synthetic scene as one episode of `len` frames, `size` pixels square.
fn one_episode(len: usize, size: usize, seed: u64) -> SyntheticConfig {
    SyntheticConfig {
        episodes: 1,
        min_len: len,
        max_len: len,
        image_height: size,
        image_width: size,
        side_effect_rate: 1.0,
        seed,
        ..Default::default()
    }
}

/// Runs the benchmark in `dir` (which must be empty scratch space).
pub fn run(
    dir: &Path,
    cfg: DatasetBenchConfig,
    progress: &mut dyn FnMut(&str, u64, u64),
) -> Result<DatasetBench> {
    let synth = one_episode(cfg.episode_len as usize, cfg.image_size, cfg.seed);
    // One episode of frames, replayed: the benchmark times the writer, not the renderer.
    let (frames, task) = synth.episode(0);
    let root = dir.join("bench-dataset");
    let mut w = DatasetWriter::create(
        &root,
        &synth.features(),
        WriterConfig {
            overwrite: true,
            ..Default::default()
        },
    )?;
    let episodes = cfg.frames.div_ceil(cfg.episode_len);
    let mut rss = Vec::new();
    let t0 = Instant::now();
    let mut written = 0;
    for e in 0..episodes {
        w.begin_episode()?;
        let n = cfg.episode_len.min(cfg.frames - written);
        for v in &frames[..n as usize] {
            w.push_frame(v, task)?;
        }
        w.end_episode()?;
        written += n;
        progress("write", written, cfg.frames);
        if (e + 1) % (episodes / 4).max(1) == 0 || e + 1 == episodes {
            rss.extend(peak_rss_mib().map(|m| (written, m)));
        }
    }
    w.finish()?;
    let write_s = t0.elapsed().as_secs_f64();

    let ds = Dataset::open(&root)?;
    let t0 = Instant::now();
    let mut read = 0u64;
    for e in 0..ds.num_episodes() as u64 {
        read += ds.episode_frames(e, &Columns::All)?.len() as u64;
        progress("sequential read", read, cfg.frames);
    }
    let seq_s = t0.elapsed().as_secs_f64();

    let t0 = Instant::now();
    let mut decoded = 0u64;
    let decode_frames = cfg.frames.min(10_000);
    'outer: for e in 0..ds.num_episodes() as u64 {
        for f in ds.episode_frames(e, &Columns::All)? {
            for v in f.values.values() {
                if let Value::Image(img) = v {
                    std::hint::black_box(img.to_rgb().map_err(|d| {
                        crate::DatasetError::invalid(
                            crate::Problem::BadImage,
                            Default::default(),
                            d,
                        )
                    })?);
                }
            }
            decoded += 1;
            if decoded >= decode_frames {
                break 'outer;
            }
        }
        progress("decoded read", decoded, decode_frames);
    }
    let dec_s = t0.elapsed().as_secs_f64();

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let picks: Vec<(u64, u64)> = (0..cfg.random_reads)
        .map(|_| {
            let e = rng.random_range(0..ds.num_episodes() as u64);
            (
                e,
                rng.random_range(0..ds.episode(e).expect("in range").length),
            )
        })
        .collect();
    let t0 = Instant::now();
    for (i, &(e, f)) in picks.iter().enumerate() {
        std::hint::black_box(ds.frame(e, f)?);
        progress("random read", i as u64 + 1, cfg.random_reads);
    }
    let rand_s = t0.elapsed().as_secs_f64();
    let cols = Columns::only(["observation.state", "action"]);
    let t0 = Instant::now();
    for &(e, f) in &picks {
        std::hint::black_box(ds.frames(e, f..f + 1, &cols)?);
    }
    let rand_sa_s = t0.elapsed().as_secs_f64();

    Ok(DatasetBench {
        frames: cfg.frames,
        episodes,
        bytes_on_disk: dir_size(&root),
        write_frames_per_s: cfg.frames as f64 / write_s,
        sequential_read_frames_per_s: read as f64 / seq_s,
        sequential_read_decoded_frames_per_s: decoded as f64 / dec_s,
        random_read_frames_per_s: cfg.random_reads as f64 / rand_s,
        random_read_state_action_frames_per_s: cfg.random_reads as f64 / rand_sa_s,
        write_peak_rss_mib: rss,
    })
}

/// The video benchmark: one camera of the synthetic scene encoded as
/// LeRobot does (SVT-AV1, yuv420p, GOP 2, crf 30), then decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoBenchConfig {
    pub frames: u64,
    pub size: usize,
    pub random_reads: u64,
    pub seed: u64,
}

impl Default for VideoBenchConfig {
    fn default() -> Self {
        VideoBenchConfig {
            frames: 1_000,
            size: 224,
            random_reads: 300,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct VideoBench {
    pub frames: u64,
    pub size: usize,
    pub bytes: u64,
    /// FFmpeg's SVT-AV1, for scale.
    pub encode_frames_per_s: f64,
    /// Every frame in order, one reader, one thread.
    pub sequential_decode_frames_per_s: f64,
    /// A frame at a random time, each from the reader's last position.
    pub random_frame_ms_median: f64,
    pub random_frame_ms_p95: f64,
    /// Opening a file: parsing its index.
    pub open_ms: f64,
}

/// Runs the video benchmark in `dir`; needs FFmpeg to make the video.
pub fn video(
    dir: &Path,
    cfg: VideoBenchConfig,
    progress: &mut dyn FnMut(&str, u64, u64),
) -> Result<VideoBench> {
    use crate::video::{VideoReader, encode};
    let synth = one_episode(cfg.frames as usize, cfg.size, cfg.seed);
    let (frames, _) = synth.episode(0);
    let camera = synth.cameras[0].clone();
    let images: Vec<crate::RgbImage> = frames
        .iter()
        .map(|v| match v.get(&camera) {
            Some(Value::Image(crate::ImageValue::Raw(img))) => img.clone(),
            _ => unreachable!("the synthetic scene has raw camera images"),
        })
        .collect();
    let video_err = |e: crate::video::VideoError| {
        crate::DatasetError::invalid(
            crate::Problem::BadImage,
            crate::Location::file(&e.path),
            e.detail,
        )
    };
    let path = dir.join("bench.mp4");
    progress("encode", 0, cfg.frames);
    let t0 = Instant::now();
    encode::encode(&images, 30.0, &path, &encode::EncodeOptions::default()).map_err(video_err)?;
    let encode_s = t0.elapsed().as_secs_f64();

    let t0 = Instant::now();
    let mut r = VideoReader::open(&path).map_err(video_err)?;
    let open_ms = t0.elapsed().as_secs_f64() * 1e3;
    let n = r.info().frames;
    let t0 = Instant::now();
    for i in 0..n {
        std::hint::black_box(r.frame(i).map_err(video_err)?);
        if i % 100 == 0 {
            progress("sequential decode", i as u64, n as u64);
        }
    }
    let seq_s = t0.elapsed().as_secs_f64();

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut ms = Vec::with_capacity(cfg.random_reads as usize);
    for k in 0..cfg.random_reads {
        let i = rng.random_range(0..n);
        let t0 = Instant::now();
        std::hint::black_box(r.frame_at(i as f64 / 30.0).map_err(video_err)?);
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        progress("random frames", k + 1, cfg.random_reads);
    }
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    Ok(VideoBench {
        frames: n as u64,
        size: cfg.size,
        bytes: std::fs::metadata(&path).map_or(0, |m| m.len()),
        encode_frames_per_s: cfg.frames as f64 / encode_s,
        sequential_decode_frames_per_s: n as f64 / seq_s,
        random_frame_ms_median: at(0.5),
        random_frame_ms_p95: at(0.95),
        open_ms,
    })
}
