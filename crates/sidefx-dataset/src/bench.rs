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

/// Runs the benchmark in `dir` (which must be empty scratch space).
pub fn run(
    dir: &Path,
    cfg: DatasetBenchConfig,
    progress: &mut dyn FnMut(&str, u64, u64),
) -> Result<DatasetBench> {
    let synth = SyntheticConfig {
        episodes: 1,
        min_len: cfg.episode_len as usize,
        max_len: cfg.episode_len as usize,
        image_height: cfg.image_size,
        image_width: cfg.image_size,
        side_effect_rate: 1.0,
        seed: cfg.seed,
        ..Default::default()
    };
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
