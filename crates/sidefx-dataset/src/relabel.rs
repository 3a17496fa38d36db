//! Labels in and out of a dataset. [`apply`] writes a labeled copy: the
//! data files gain (or have replaced) the `side_effect` and
//! `side_effect.kind` columns, info.json, stats.json and the episode
//! table's statistics follow, and every other file — the camera videos
//! first of all — is the original's bytes, hard-linked where the file
//! system allows and copied where it does not. [`export`] reads the labels
//! back out as a label file.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::Features;
use crate::label_file::{DatasetShape, EpisodeLabels, LabelFile};
use crate::labels::add_label_features;
use crate::reader::Dataset;
use crate::rewrite::{NewColumns, copy_with};
use crate::value::NumericVec;
use sidefx_core::StepLabel;
use std::path::Path;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ApplyOptions {
    /// Write episodes no one has reviewed as free of side effects, instead
    /// of refusing.
    pub allow_unreviewed: bool,
    /// Replace an existing output.
    pub overwrite: bool,
}

#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ApplySummary {
    pub episodes: u64,
    pub positive_frames: u64,
    /// Episodes written without review (only with `allow_unreviewed`).
    pub unreviewed: Vec<u64>,
    pub data_files: u64,
    /// Files carried over unchanged: hard links and copies.
    pub linked: u64,
    pub copied: u64,
}

/// The dataset's labels as a label file: every episode reviewed when the
/// dataset carries labels, none when it does not.
pub fn export(ds: &Dataset) -> Result<LabelFile> {
    let mut file = LabelFile::new(shape(ds));
    for ep in &mut file.episodes {
        if let Some(labels) = ds.labels(ep.episode_index)? {
            ep.reviewed = true;
            ep.intervals = LabelFile::intervals_from(ep.episode_index, &labels);
        }
    }
    Ok(file)
}

fn shape(ds: &Dataset) -> DatasetShape {
    DatasetShape {
        fps: ds.fps(),
        episodes: ds.num_episodes() as u64,
        frames: ds.num_frames(),
    }
}

fn bad(path: &Path, detail: impl Into<String>) -> DatasetError {
    DatasetError::invalid(Problem::BadLabel, Location::file(path), detail)
}

/// Writes `out`, a copy of `ds` labeled by `labels` (read from `labels_path`,
/// which errors name).
pub fn apply(
    ds: &Dataset,
    labels: &LabelFile,
    labels_path: &Path,
    out: &Path,
    opts: ApplyOptions,
) -> Result<ApplySummary> {
    let want = shape(ds);
    if labels.dataset.episodes != want.episodes
        || labels.dataset.frames != want.frames
        || (labels.dataset.fps - want.fps).abs() > 1e-9
    {
        return Err(bad(
            labels_path,
            format!(
                "made for a dataset of {} episodes, {} frames at {} fps; {} has {}, {} at {}",
                labels.dataset.episodes,
                labels.dataset.frames,
                labels.dataset.fps,
                ds.root().display(),
                want.episodes,
                want.frames,
                want.fps
            ),
        ));
    }
    labels.check(labels_path)?;
    let mut summary = ApplySummary {
        episodes: want.episodes,
        ..Default::default()
    };
    let mut per_episode = Vec::with_capacity(ds.num_episodes());
    for ep in ds.episodes() {
        let reviewed = labels
            .episodes
            .get(ep.index as usize)
            .is_some_and(|e: &EpisodeLabels| e.reviewed);
        if !reviewed {
            summary.unreviewed.push(ep.index);
        }
        let l = labels.frame_labels(ep.index, ep.length, labels_path)?;
        summary.positive_frames += l.iter().filter(|l| l.is_positive()).count() as u64;
        per_episode.push(l);
    }
    if !summary.unreviewed.is_empty() && !opts.allow_unreviewed {
        let list: Vec<String> = summary
            .unreviewed
            .iter()
            .take(10)
            .map(u64::to_string)
            .collect();
        return Err(bad(
            labels_path,
            format!(
                "{} episodes are not reviewed (episodes {}{}); review them or allow unreviewed episodes to be written as free of side effects",
                summary.unreviewed.len(),
                list.join(", "),
                if summary.unreviewed.len() > 10 {
                    ", …"
                } else {
                    ""
                }
            ),
        ));
    }
    let cols = NewColumns {
        features: label_features(),
        values: per_episode
            .iter()
            .map(|l| {
                let (flag, kind) = columns(l);
                vec![flag, kind]
            })
            .collect(),
    };
    let copied = copy_with(ds, &cols, out, opts.overwrite)?;
    summary.data_files = copied.data_files;
    summary.linked = copied.linked;
    summary.copied = copied.copied;
    Ok(summary)
}

fn columns(labels: &[StepLabel]) -> (NumericVec, NumericVec) {
    (
        NumericVec::Bool(labels.iter().map(|l| l.is_positive()).collect()),
        NumericVec::Int64(labels.iter().map(|l| l.stored_kind_id()).collect()),
    )
}

fn label_features() -> Features {
    let mut f = Features::new();
    add_label_features(&mut f);
    f
}
