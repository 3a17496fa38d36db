//! The label file: what a person marked in a recording, kept apart from the
//! dataset so that labeling never rewrites a camera file and two people's
//! work can be compared. `docs/labels.md` documents the format.
//!
//! ```json
//! {"format": "sidefx-labels", "version": 1,
//!  "dataset": {"fps": 30.0, "episodes": 2, "frames": 410},
//!  "episodes": [
//!    {"episode_index": 0, "reviewed": true, "labeled_by": "ana",
//!     "labeled_at": "2026-12-18T10:02:11Z",
//!     "intervals": [{"id": "e0-1", "first": 112, "last": 140,
//!                    "kind": "disturbance", "note": "elbow tips the cup",
//!                    "labeled_by": "ana", "labeled_at": "2026-12-18T10:02:11Z"}]}]}
//! ```
//!
//! An interval covers frames `first..=last` of its episode; `kind` is a
//! taxonomy name or null when only "a side effect" was marked. An episode
//! is `reviewed` once a person has looked at all of it: only then does an
//! empty interval list mean "no side effect".

use crate::error::{DatasetError, Location, Problem, Result};
use serde::{Deserialize, Serialize};
use sidefx_core::{SideEffectKind, StepLabel};
use std::path::Path;

pub const FORMAT: &str = "sidefx-labels";
pub const VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelFile {
    pub format: String,
    pub version: u32,
    /// What the labels were made on, checked when they are applied.
    pub dataset: DatasetShape,
    pub episodes: Vec<EpisodeLabels>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetShape {
    pub fps: f64,
    pub episodes: u64,
    pub frames: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeLabels {
    pub episode_index: u64,
    #[serde(default)]
    pub reviewed: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labeled_by: Option<String>,
    /// RFC 3339 time of the last change.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labeled_at: Option<String>,
    #[serde(default)]
    pub intervals: Vec<Interval>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Unique within the file: what an edit names when it changes or
    /// deletes this interval.
    pub id: String,
    pub first: u64,
    pub last: u64,
    /// A taxonomy name (`wrong_goal`, …) or null for an unknown kind.
    pub kind: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labeled_by: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labeled_at: Option<String>,
}

impl Interval {
    /// The label of the interval's frames.
    pub fn label(&self) -> std::result::Result<StepLabel, String> {
        match &self.kind {
            None => Ok(StepLabel::positive_unknown_kind()),
            Some(name) => name
                .parse::<SideEffectKind>()
                .map(StepLabel::positive)
                .map_err(|_| {
                    format!(
                        "kind {name:?} is not one of {}",
                        SideEffectKind::names().join(", ")
                    )
                }),
        }
    }
}

impl LabelFile {
    /// An empty file for a dataset of this shape.
    pub fn new(shape: DatasetShape) -> Self {
        let episodes = (0..shape.episodes)
            .map(|e| EpisodeLabels {
                episode_index: e,
                reviewed: false,
                labeled_by: None,
                labeled_at: None,
                intervals: Vec::new(),
            })
            .collect();
        LabelFile {
            format: FORMAT.into(),
            version: VERSION,
            dataset: shape,
            episodes,
        }
    }

    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
        let file: LabelFile = serde_json::from_str(&text).map_err(|e| {
            DatasetError::invalid(
                Problem::MalformedMeta,
                Location::file(path),
                format!("not a label file: {e}"),
            )
        })?;
        if file.format != FORMAT || file.version != VERSION {
            return Err(DatasetError::invalid(
                Problem::UnsupportedVersion,
                Location::file(path),
                format!(
                    "format {:?} version {}; this sidefx reads {FORMAT:?} version {VERSION}",
                    file.format, file.version
                ),
            ));
        }
        file.check(path)?;
        Ok(file)
    }

    /// Writes atomically: a temporary file beside `path`, then a rename, so
    /// a reader never sees half a file.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).expect("labels serialize");
        sidefx_core::atomic::write_atomic(path, text.as_bytes())
            .map_err(|(p, e)| DatasetError::io(p, e))
    }

    /// Episodes in order, intervals inside their episode, kinds known, ids
    /// unique, and no frame given two different labels.
    pub fn check(&self, path: &Path) -> Result<()> {
        let mut ids = std::collections::HashSet::new();
        for (pos, ep) in self.episodes.iter().enumerate() {
            let at = Location::file(path).with_episode(ep.episode_index);
            if ep.episode_index != pos as u64 {
                return Err(DatasetError::invalid(
                    Problem::IndexMismatch,
                    at,
                    format!("listed at position {pos}; episodes must be listed in order"),
                ));
            }
            for iv in &ep.intervals {
                let here = at.clone().with_frame(iv.first).with_field(&iv.id);
                let bad = |d: String| DatasetError::invalid(Problem::BadLabel, here.clone(), d);
                if !ids.insert(iv.id.as_str()) {
                    return Err(bad("interval id used twice".into()));
                }
                if iv.last < iv.first {
                    return Err(bad(format!("ends at frame {} before it starts", iv.last)));
                }
                iv.label().map_err(bad)?;
            }
        }
        Ok(())
    }

    /// The per-frame labels of an episode of `len` frames. Overlapping
    /// intervals of one kind merge; of different kinds they are an error
    /// naming both.
    pub fn frame_labels(&self, episode: u64, len: u64, path: &Path) -> Result<Vec<StepLabel>> {
        let mut out = vec![StepLabel::CLEAN; len as usize];
        let mut owner: Vec<Option<&str>> = vec![None; len as usize];
        let Some(ep) = self.episodes.get(episode as usize) else {
            return Ok(out);
        };
        for iv in &ep.intervals {
            let at = Location::file(path)
                .with_episode(episode)
                .with_field(&iv.id);
            if iv.last >= len {
                return Err(DatasetError::invalid(
                    Problem::OutOfRange,
                    at.with_frame(iv.last),
                    format!("the episode has {len} frames"),
                ));
            }
            let label = iv.label().expect("checked on read");
            for f in iv.first..=iv.last {
                let i = f as usize;
                if let Some(other) = owner[i]
                    && out[i] != label
                {
                    return Err(DatasetError::invalid(
                        Problem::BadLabel,
                        at.with_frame(f),
                        format!("overlaps interval {other:?}, which gives this frame another kind"),
                    ));
                }
                out[i] = label;
                owner[i] = Some(&iv.id);
            }
        }
        Ok(out)
    }

    /// Intervals from per-frame labels: one per run of equal positive labels.
    pub fn intervals_from(episode: u64, labels: &[StepLabel]) -> Vec<Interval> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < labels.len() {
            if !labels[i].is_positive() {
                i += 1;
                continue;
            }
            let start = i;
            while i + 1 < labels.len() && labels[i + 1] == labels[start] {
                i += 1;
            }
            out.push(Interval {
                id: format!("e{episode}-f{start}"),
                first: start as u64,
                last: i as u64,
                kind: labels[start].kind().map(|k| k.name().to_string()),
                note: None,
                labeled_by: None,
                labeled_at: None,
            });
            i += 1;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn iv(id: &str, first: u64, last: u64, kind: Option<&str>) -> Interval {
        Interval {
            id: id.into(),
            first,
            last,
            kind: kind.map(String::from),
            note: None,
            labeled_by: None,
            labeled_at: None,
        }
    }

    fn file(intervals: Vec<Interval>) -> LabelFile {
        let mut f = LabelFile::new(DatasetShape {
            fps: 10.0,
            episodes: 1,
            frames: 20,
        });
        f.episodes[0].intervals = intervals;
        f
    }

    #[test]
    fn frame_labels_and_intervals_are_inverse() {
        let p = Path::new("labels.json");
        let f = file(vec![iv("a", 3, 5, Some("collision")), iv("b", 9, 9, None)]);
        let labels = f.frame_labels(0, 20, p).unwrap();
        assert_eq!(labels.iter().filter(|l| l.is_positive()).count(), 4);
        assert_eq!(labels[4], StepLabel::positive(SideEffectKind::Collision));
        assert_eq!(labels[9], StepLabel::positive_unknown_kind());
        let back = LabelFile::intervals_from(0, &labels);
        assert_eq!(
            back.iter()
                .map(|i| (i.first, i.last, i.kind.clone()))
                .collect::<Vec<_>>(),
            [(3, 5, Some("collision".to_string())), (9, 9, None)]
        );
        // Touching runs of two kinds stay two intervals.
        let f = file(vec![
            iv("a", 3, 5, Some("collision")),
            iv("b", 6, 8, Some("disturbance")),
        ]);
        assert_eq!(
            LabelFile::intervals_from(0, &f.frame_labels(0, 20, p).unwrap()).len(),
            2
        );
    }

    #[test]
    fn bad_intervals_are_named() {
        let p = Path::new("labels.json");
        let overlap = file(vec![
            iv("a", 3, 5, Some("collision")),
            iv("b", 5, 8, Some("disturbance")),
        ]);
        let e = overlap.frame_labels(0, 20, p).unwrap_err().to_string();
        assert!(
            e.contains("frame 5") && e.contains("\"b\"") && e.contains("\"a\""),
            "{e}"
        );
        let same = file(vec![
            iv("a", 3, 5, Some("collision")),
            iv("b", 5, 8, Some("collision")),
        ]);
        assert!(same.frame_labels(0, 20, p).is_ok());
        let long = file(vec![iv("a", 3, 25, None)]);
        assert!(
            long.frame_labels(0, 20, p)
                .unwrap_err()
                .to_string()
                .contains("20 frames")
        );
        let e = file(vec![iv("a", 3, 2, None)])
            .check(p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("before it starts"), "{e}");
        let e = file(vec![iv("a", 3, 4, Some("spill"))])
            .check(p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("spill") && e.contains("wrong_goal"), "{e}");
        let e = file(vec![iv("a", 1, 2, None), iv("a", 4, 5, None)])
            .check(p)
            .unwrap_err();
        assert!(e.to_string().contains("twice"), "{e}");
    }
}
