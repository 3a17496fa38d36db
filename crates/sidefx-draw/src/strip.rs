//! Caught side effects: chunks the critic flagged before the side effect
//! they contain began, drawn as a strip of frames from the moment it was
//! asked to the side effect, with the score it gave.

use crate::DrawError;
use crate::canvas::{Canvas, kind_rgb};
use serde::{Deserialize, Serialize};
use sidefx_core::{EvaluationRecord, SideEffectKind, StepLabel};
use sidefx_dataset::reader::{Columns, Dataset};

/// One side effect predicted ahead of time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Caught {
    pub episode: u64,
    pub task: String,
    /// Frame the flagged chunk starts at: when the critic was asked.
    pub asked: usize,
    /// The chunk's score (its highest action score).
    pub score: f64,
    /// First labeled frame of the side effect.
    pub onset: usize,
    pub kind: Option<SideEffectKind>,
    /// The score of the action at the onset, when the method scores actions.
    pub onset_score: Option<f32>,
}

/// Up to `n` caught side effects among the record's chunks, one per
/// episode, each the earliest flagged chunk that holds the start of a
/// labeled run and began before it; episodes of kinds not shown yet come
/// first.
pub fn find(ds: &Dataset, record: &EvaluationRecord, n: usize) -> Result<Vec<Caught>, DrawError> {
    let chunks = &record.chunks;
    let mut episodes: Vec<u64> = chunks.iter().map(|k| k.episode).collect();
    episodes.dedup();
    let mut found = Vec::new();
    for e in episodes {
        let Some(labels) = ds.labels(e).map_err(|err| DrawError::Invalid {
            path: ds.root().to_path_buf(),
            problem: format!("episode {e}: {err}"),
        })?
        else {
            continue;
        };
        let best = onsets(&labels).into_iter().find_map(|onset| {
            chunks
                .iter()
                .filter(|k| {
                    k.episode == e && k.start < onset && k.outcome.score >= record.threshold
                })
                .filter(|k| record.covers(k, onset))
                .min_by_key(|k| k.start)
                .map(|k| (k, onset))
        });
        if let Some((k, onset)) = best {
            let task = ds
                .episode(e)
                .ok()
                .and_then(|info| info.tasks.first().cloned())
                .unwrap_or_default();
            found.push(Caught {
                episode: e,
                task,
                asked: k.start,
                score: k.outcome.score,
                onset,
                kind: labels[onset].kind(),
                onset_score: k.actions.get(onset - k.start).copied(),
            });
        }
    }
    // Different kinds first, then the longest warning.
    found.sort_by_key(|c| std::cmp::Reverse(c.onset - c.asked));
    let mut picked: Vec<Caught> = Vec::new();
    for c in &found {
        if picked.len() < n && !picked.iter().any(|p| p.kind == c.kind) {
            picked.push(c.clone());
        }
    }
    for c in found {
        if picked.len() < n && !picked.contains(&c) {
            picked.push(c);
        }
    }
    Ok(picked)
}

/// First frame of every labeled run.
fn onsets(labels: &[StepLabel]) -> Vec<usize> {
    (0..labels.len())
        .filter(|&f| labels[f].is_positive() && (f == 0 || !labels[f - 1].is_positive()))
        .collect()
}

/// The frames a strip shows: the moment asked, two between, the onset and
/// a little after.
pub fn strip_frames(c: &Caught, len: usize) -> Vec<usize> {
    let gap = c.onset - c.asked;
    let mut f = vec![
        c.asked,
        c.asked + gap / 3,
        c.asked + 2 * gap / 3,
        c.onset,
        (c.onset + 10).min(len.saturating_sub(1)),
    ];
    f.dedup();
    f
}

/// A strip of both cameras at [`strip_frames`], captioned.
pub fn strip_png(ds: &Dataset, c: &Caught, method: &str) -> Result<Vec<u8>, DrawError> {
    let bad = |problem: String| DrawError::Invalid {
        path: ds.root().to_path_buf(),
        problem,
    };
    let cams: Vec<String> = ds
        .features()
        .camera_keys()
        .into_iter()
        .take(2)
        .map(String::from)
        .collect();
    if cams.is_empty() {
        return Err(bad("no camera (image or video feature) to draw".into()));
    }
    let e = c.episode;
    let frames = ds
        .episode_frames(e, &Columns::only(cams.clone()))
        .map_err(|err| bad(format!("episode {e}: {err}")))?;
    let labels = ds
        .labels(e)
        .map_err(|err| bad(format!("episode {e}: {err}")))?
        .unwrap_or_default();
    let picks = strip_frames(c, frames.len());
    let mut tiles = Vec::new();
    for &t in &picks {
        let frame = frames
            .get(t)
            .ok_or_else(|| bad(format!("episode {e} has no frame {t}")))?;
        let mut row = Vec::new();
        for cam in &cams {
            let img = frame
                .get(cam)
                .and_then(|v| v.as_image())
                .ok_or_else(|| bad(format!("episode {e} frame {t}: no {cam}")))?
                .to_rgb()
                .map_err(|err| bad(format!("episode {e} frame {t} {cam}: {err}")))?;
            row.push(img);
        }
        tiles.push(row);
    }
    let (iw, ih) = (tiles[0][0].width, tiles[0][0].height);
    let scale = (128 / iw.max(1)).max(1);
    let (tw, th) = (iw * scale, ih * scale);
    let cols = picks.len() as u32;
    let (pad, head) = (8u32, 40u32);
    let w = pad + cols * (tw + pad);
    let h = head + cams.len() as u32 * (th + 4) + 48;
    let mut cv = Canvas::new(w.max(520), h, [24, 26, 32]);
    let kind = c.kind.map_or("side effect", |k| k.name());
    cv.text(
        pad,
        8,
        &format!("episode {}: {} ({method})", c.episode, c.task),
        [230, 230, 235],
    );
    cv.text(
        pad,
        22,
        &format!(
            "asked at frame {} -> score {:.2}; the {kind} began {} frames later",
            c.asked,
            c.score,
            c.onset - c.asked
        ),
        [150, 152, 160],
    );
    for (i, (&t, row)) in picks.iter().zip(&tiles).enumerate() {
        let x = pad + i as u32 * (tw + pad);
        let label = labels.get(t).copied().unwrap_or(StepLabel::CLEAN);
        let border = if t == c.asked {
            [120, 190, 255]
        } else if label.is_positive() {
            kind_rgb(label.kind())
        } else {
            [70, 72, 80]
        };
        cv.rect(
            x - 2,
            head - 2,
            tw + 4,
            cams.len() as u32 * (th + 4),
            border,
        );
        for (j, img) in row.iter().enumerate() {
            cv.blit(img, x, head + j as u32 * (th + 4), scale);
        }
        // Two lines: a kind's name is wider than a tile.
        let below = head + cams.len() as u32 * (th + 4) + 6;
        cv.text(x, below, &format!("t={t}"), [230, 230, 235]);
        let what = if t == c.asked {
            "asked"
        } else if t == c.onset {
            kind
        } else {
            ""
        };
        cv.text(x, below + 12, what, [150, 152, 160]);
    }
    Ok(cv.img.encode_png())
}
