//! What a dataset holds, for `sidefx dataset info`: sizes, features, tasks and
//! label statistics (positive frames and chunks per kind).

use crate::error::Result;
use crate::reader::Dataset;
use serde::Serialize;
use sidefx_core::{SideEffectKind, WindowConfig, episode_chunk_labels};

#[derive(Debug, Clone, Serialize)]
pub struct FeatureLine {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<usize>,
}

/// Counts of one kind.
#[derive(Debug, Clone, Serialize, PartialEq, Eq)]
pub struct KindCount {
    pub kind: SideEffectKind,
    pub frames: u64,
    pub chunks: u64,
    pub episodes: u64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LabelSummary {
    pub window: WindowConfig,
    pub frames: u64,
    pub positive_frames: u64,
    /// Positive frames whose kind was not recorded.
    pub positive_frames_without_kind: u64,
    pub chunks: u64,
    pub positive_chunks: u64,
    pub episodes_with_side_effects: u64,
    pub by_kind: Vec<KindCount>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DatasetSummary {
    pub path: String,
    pub codebase_version: String,
    pub robot_type: Option<String>,
    pub episodes: u64,
    pub frames: u64,
    pub fps: f64,
    pub features: Vec<FeatureLine>,
    pub tasks: Vec<String>,
    /// `None` when the dataset has no label columns.
    pub labels: Option<LabelSummary>,
}

/// Label statistics, reading only the label columns; `progress` is told how
/// many episodes are done.
pub fn label_summary(
    ds: &Dataset,
    window: WindowConfig,
    progress: &mut dyn FnMut(u64),
) -> Result<Option<LabelSummary>> {
    if !ds.has_labels() {
        return Ok(None);
    }
    let mut s = LabelSummary {
        window,
        frames: 0,
        positive_frames: 0,
        positive_frames_without_kind: 0,
        chunks: 0,
        positive_chunks: 0,
        episodes_with_side_effects: 0,
        by_kind: SideEffectKind::ALL
            .iter()
            .map(|&kind| KindCount {
                kind,
                frames: 0,
                chunks: 0,
                episodes: 0,
            })
            .collect(),
    };
    for e in 0..ds.num_episodes() as u64 {
        let labels = ds.labels(e)?.expect("dataset has labels");
        let mut seen = [false; SideEffectKind::COUNT];
        for l in &labels {
            s.frames += 1;
            if l.is_positive() {
                s.positive_frames += 1;
                match l.kind() {
                    Some(k) => {
                        s.by_kind[k.index()].frames += 1;
                        seen[k.index()] = true;
                    }
                    None => s.positive_frames_without_kind += 1,
                }
            }
        }
        if labels.iter().any(|l| l.is_positive()) {
            s.episodes_with_side_effects += 1;
        }
        for (k, seen) in seen.iter().enumerate() {
            s.by_kind[k].episodes += u64::from(*seen);
        }
        let chunks = episode_chunk_labels(&window, &labels).map_err(|e| {
            crate::DatasetError::invalid(crate::Problem::Usage, Default::default(), e.to_string())
        })?;
        for (_, c) in chunks {
            s.chunks += 1;
            s.positive_chunks += u64::from(c.positive);
            for k in c.kinds.iter() {
                s.by_kind[k.index()].chunks += 1;
            }
        }
        progress(e + 1);
    }
    Ok(Some(s))
}

/// Everything `dataset info` shows.
pub fn summarize(
    ds: &Dataset,
    window: WindowConfig,
    progress: &mut dyn FnMut(u64),
) -> Result<DatasetSummary> {
    let info = ds.info();
    Ok(DatasetSummary {
        path: ds.root().display().to_string(),
        codebase_version: info.codebase_version.clone(),
        robot_type: info.robot_type.clone(),
        episodes: ds.num_episodes() as u64,
        frames: ds.num_frames(),
        fps: info.fps,
        features: ds
            .features()
            .iter()
            .map(|(n, f)| FeatureLine {
                name: n.to_string(),
                dtype: f.dtype.to_string(),
                shape: f.shape.clone(),
            })
            .collect(),
        tasks: ds.tasks().to_vec(),
        labels: label_summary(ds, window, progress)?,
    })
}
