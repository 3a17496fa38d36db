//! A learning curve on held-out episodes: every weight snapshot a run kept
//! (`TrainConfig::snapshots`) scored on the same chunks, against the
//! training samples it had seen. Training never reads these episodes; the
//! curve is computed afterwards, from the files.

use crate::checkpoint::{self, CheckpointMeta};
use crate::data::ChunkSet;
use crate::eval::{EvalConfig, EvalError};
use crate::processor::Processor;
use crate::scoring::{outcomes, score_samples};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use sidefx_core::metrics::{ConfusionMatrix, DEFAULT_THRESHOLD};
use sidefx_core::{EndPolicy, WindowConfig};
use sidefx_dataset::Dataset;
use std::path::{Path, PathBuf};

/// The folder of a run's snapshots.
pub const SNAPSHOTS: &str = "snapshots";

/// The snapshot file of `step` (zero-padded, so names sort by step).
pub fn snapshot_name(step: usize) -> String {
    format!("step-{step:07}.sfxc")
}

/// One point of the curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub step: usize,
    /// Training chunks seen: steps × batch size.
    pub samples: usize,
    pub recall: f64,
    pub balanced_accuracy: f64,
    pub mcc: f64,
}

/// The curve of a run and what it was measured on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearningCurve {
    pub run: PathBuf,
    pub episodes: usize,
    pub chunks: usize,
    pub stride: usize,
    pub points: Vec<CurvePoint>,
}

/// The snapshots of `run`, in step order.
pub fn snapshots(run: &Path) -> Result<Vec<PathBuf>, EvalError> {
    let dir = run.join(SNAPSHOTS);
    let io = |e: std::io::Error| EvalError::Usage(format!("reading {}: {e}", dir.display()));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(io)?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()
        .map_err(io)?;
    files.retain(|f| f.extension().is_some_and(|x| x == "sfxc"));
    files.sort();
    if files.is_empty() {
        return Err(EvalError::Usage(format!(
            "{} holds no snapshots (train with snapshots on)",
            dir.display()
        )));
    }
    Ok(files)
}

/// Scores every snapshot of `run` on its held-out episodes of `ds`, chunks
/// every `ec.stride` frames, calling `progress(done, total)` per snapshot.
pub fn learning_curve(
    ds: &Dataset,
    run: &Path,
    ec: &EvalConfig,
    device: &Device,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<LearningCurve, EvalError> {
    let files = snapshots(run)?;
    let first = checkpoint::read_meta(&files[0])?;
    first
        .dataset
        .check(ds)
        .map_err(|e| EvalError::Usage(format!("{}: {e}", files[0].display())))?;
    let CheckpointMeta {
        config,
        spec,
        split,
        train,
        ..
    } = first;
    let spec = spec.for_scoring();
    let window = WindowConfig::new(config.horizon, ec.stride, EndPolicy::Pad)
        .map_err(|e| EvalError::Usage(e.to_string()))?;
    let set = ChunkSet::load(ds, &spec, &config, window, &split.test, ec.threads, &|| {})?;
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    let flow = (ec.seed, ec.flow_start.unwrap_or(train.flow_start));
    let mut points = Vec::with_capacity(files.len());
    for (n, file) in files.iter().enumerate() {
        let loaded = checkpoint::load(file, device)?;
        let processor = Processor::new(&loaded.meta.config, &spec, loaded.meta.norm);
        let scores = score_samples(
            &loaded.critic,
            &processor,
            &set,
            &idx,
            ec.batch_size,
            flow,
            device,
            &|_| {},
        );
        let o = outcomes(&set, &idx, &scores);
        let pred: Vec<bool> = o.iter().map(|o| o.score >= DEFAULT_THRESHOLD).collect();
        let truth: Vec<bool> = o.iter().map(|o| o.truth).collect();
        let e = ConfusionMatrix::from_predictions(&pred, &truth);
        let step = loaded.meta.progress.step;
        points.push(CurvePoint {
            step,
            samples: step * train.batch_size,
            recall: e.recall(),
            balanced_accuracy: e.balanced_accuracy(),
            mcc: e.mcc(),
        });
        progress(n + 1, files.len());
    }
    Ok(LearningCurve {
        run: run.to_path_buf(),
        episodes: split.test.len(),
        chunks: set.samples.len(),
        stride: ec.stride,
        points,
    })
}
