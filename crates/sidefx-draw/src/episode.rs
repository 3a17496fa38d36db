//! Pictures of a labeled episode, so a person can see what happened: a PNG
//! storyboard (frames chosen around the labeled side effects, a label
//! timeline and a legend) or a GIF of the whole episode with the label of
//! each frame on its border. Works for any LeRobot dataset with image
//! features and side-effect labels, simulated or recorded.

use crate::canvas::{Canvas, kind_rgb};
use sidefx_core::StepLabel;
use sidefx_dataset::DatasetError;
use sidefx_dataset::image::RgbImage;
use sidefx_dataset::reader::{Columns, Dataset};
use std::path::{Path, PathBuf};

/// Layout of the pictures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShowConfig {
    /// Pixel scale of camera images in the storyboard.
    pub scale: u32,
    /// Frames in the storyboard.
    pub tiles: usize,
    /// Every n-th frame goes into a GIF.
    pub gif_stride: usize,
}

impl Default for ShowConfig {
    fn default() -> Self {
        ShowConfig {
            scale: 3,
            tiles: 8,
            gif_stride: 2,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ShowError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{path}: {detail}")]
    Output { path: PathBuf, detail: String },
    #[error("{0}")]
    Unusable(String),
}

/// What was drawn.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ShowSummary {
    pub frames: usize,
    pub positive_frames: usize,
    pub drawn_frames: Vec<usize>,
}

struct EpisodeView {
    images: Vec<Vec<RgbImage>>,
    labels: Vec<StepLabel>,
    tasks: Vec<String>,
    fps: f64,
}

fn load(ds: &Dataset, episode: u64) -> Result<EpisodeView, ShowError> {
    let cams: Vec<String> = ds
        .features()
        .camera_keys()
        .into_iter()
        .take(2)
        .map(|s| s.to_string())
        .collect();
    if cams.is_empty() {
        return Err(ShowError::Unusable(format!(
            "{}: no camera (image or video feature) to draw",
            ds.root().display()
        )));
    }
    let frames = ds.episode_frames(episode, &Columns::only(cams.clone()))?;
    if frames.is_empty() {
        return Err(ShowError::Unusable(format!(
            "{}: episode {episode} has no frames",
            ds.root().display()
        )));
    }
    let labels = match ds.labels(episode)? {
        Some(l) => l,
        None => vec![StepLabel::CLEAN; frames.len()],
    };
    if labels.len() != frames.len() {
        return Err(ShowError::Unusable(format!(
            "{}: episode {episode} has {} labels for {} frames",
            ds.root().display(),
            labels.len(),
            frames.len()
        )));
    }
    let mut images = Vec::with_capacity(frames.len());
    let mut tasks = Vec::with_capacity(frames.len());
    for f in &frames {
        let mut row = Vec::new();
        for c in &cams {
            let img = f
                .get(c)
                .and_then(|v| v.as_image())
                .ok_or_else(|| {
                    ShowError::Unusable(format!(
                        "episode {episode} frame {}: no {c}",
                        f.frame_index
                    ))
                })?
                .to_rgb()
                .map_err(|e| {
                    ShowError::Unusable(format!(
                        "episode {episode} frame {} {c}: {e}",
                        f.frame_index
                    ))
                })?;
            row.push(img);
        }
        images.push(row);
        tasks.push(ds.task(f.task_index).unwrap_or("").to_string());
    }
    Ok(EpisodeView {
        images,
        labels,
        tasks,
        fps: ds.fps(),
    })
}

/// Frames for a storyboard: the first and last; just before, at the start,
/// in the middle and just after every labeled run; the rest spread evenly.
pub fn pick_frames(labels: &[StepLabel], n: usize) -> Vec<usize> {
    let len = labels.len();
    if len == 0 {
        return vec![];
    }
    let mut picks = vec![0, len - 1];
    let mut t = 0;
    while t < len {
        if labels[t].is_positive() {
            let start = t;
            while t < len && labels[t].is_positive() {
                t += 1;
            }
            picks.push(start.saturating_sub(5));
            picks.push(start);
            picks.push((start + t) / 2);
            picks.push((t + 5).min(len - 1));
        }
        t += 1;
    }
    picks.sort_unstable();
    picks.dedup();
    if picks.len() > n && n >= 2 {
        // Too many to show each: keep the first and last, thin the rest evenly.
        let inner = &picks[1..picks.len() - 1];
        let step = inner.len() as f64 / (n - 2) as f64;
        let mut kept = vec![picks[0]];
        kept.extend((0..n - 2).map(|i| inner[(i as f64 * step) as usize]));
        kept.push(picks[picks.len() - 1]);
        picks = kept;
    } else if picks.len() > n {
        picks.truncate(n);
    }
    let mut k = 1;
    while picks.len() < n.min(len) {
        let cand = k * len / (n + 1);
        if !picks.contains(&cand) {
            picks.push(cand);
        }
        k += 1;
        if k > 4 * n {
            break;
        }
    }
    picks.sort_unstable();
    picks.dedup();
    picks
}

fn caption(t: usize, label: &StepLabel) -> String {
    match label.kind() {
        Some(k) if label.is_positive() => format!("t={t} {}", k.name()),
        _ if label.is_positive() => format!("t={t} side effect"),
        _ => format!("t={t}"),
    }
}

/// Draws episode `episode` of `ds` to `out` (`.png` storyboard or `.gif`).
pub fn show(
    ds: &Dataset,
    episode: u64,
    out: &Path,
    cfg: &ShowConfig,
) -> Result<ShowSummary, ShowError> {
    let view = load(ds, episode)?;
    let positive = view.labels.iter().filter(|l| l.is_positive()).count();
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let drawn = match ext.as_str() {
        "png" => storyboard(&view, episode, out, cfg)?,
        "gif" => gif(&view, out, cfg)?,
        _ => {
            return Err(ShowError::Output {
                path: out.to_path_buf(),
                detail: "write .png (storyboard) or .gif (animation)".into(),
            });
        }
    };
    Ok(ShowSummary {
        frames: view.labels.len(),
        positive_frames: positive,
        drawn_frames: drawn,
    })
}

const PAD: u32 = 8;
const BORDER: u32 = 4;
const BG: [u8; 3] = [18, 18, 22];
const INK: [u8; 3] = [230, 230, 230];

fn tile_size(view: &EpisodeView, scale: u32) -> (u32, u32) {
    let row = &view.images[0];
    let w: u32 = row.iter().map(|i| i.width * scale).sum::<u32>() + (row.len() as u32 - 1) * 2;
    let h = row.iter().map(|i| i.height * scale).max().unwrap_or(0);
    (w + 2 * BORDER, h + 2 * BORDER)
}

fn draw_tile(c: &mut Canvas, view: &EpisodeView, t: usize, x: u32, y: u32, scale: u32) {
    let (tw, th) = tile_size(view, scale);
    let label = &view.labels[t];
    let border = if label.is_positive() {
        kind_rgb(label.kind())
    } else {
        [60, 62, 70]
    };
    c.rect(x, y, tw, th, border);
    let mut xx = x + BORDER;
    for img in &view.images[t] {
        c.blit(img, xx, y + BORDER, scale);
        xx += img.width * scale + 2;
    }
}

/// Writes to a temporary name in the same folder, then renames.
fn save(out: &Path, bytes: &[u8]) -> Result<(), ShowError> {
    let err = |e: std::io::Error| ShowError::Output {
        path: out.to_path_buf(),
        detail: e.to_string(),
    };
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let tmp = out.with_file_name(format!(".{name}.partial"));
    std::fs::write(&tmp, bytes).map_err(err)?;
    std::fs::rename(&tmp, out).map_err(err)
}

fn storyboard(
    view: &EpisodeView,
    episode: u64,
    out: &Path,
    cfg: &ShowConfig,
) -> Result<Vec<usize>, ShowError> {
    let picks = pick_frames(&view.labels, cfg.tiles);
    let (tw, th) = tile_size(view, cfg.scale);
    let cols = 2u32;
    let rows = (picks.len() as u32).div_ceil(cols);
    let width = (cols * (tw + PAD) + PAD).max(760);
    let header = 52;
    let cell_h = th + 14;
    let height = header + rows * (cell_h + PAD) + 60;
    let mut c = Canvas::new(width, height, BG);
    let n = view.labels.len();
    let pos = view.labels.iter().filter(|l| l.is_positive()).count();
    c.text(
        PAD,
        PAD,
        &format!("episode {episode}: {n} frames, {pos} labeled side effect"),
        INK,
    );
    let mut tasks: Vec<&String> = Vec::new();
    for t in &view.tasks {
        if tasks.last() != Some(&t) {
            tasks.push(t);
        }
    }
    let joined = tasks
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>()
        .join(" / then: ");
    c.text(PAD, PAD + 14, &joined, [180, 180, 190]);
    c.kind_legend(PAD, PAD + 30, INK);
    for (i, &t) in picks.iter().enumerate() {
        let (col, row) = (i as u32 % cols, i as u32 / cols);
        let x = PAD + col * (tw + PAD);
        let y = header + row * (cell_h + PAD);
        c.text(x, y, &caption(t, &view.labels[t]), INK);
        draw_tile(&mut c, view, t, x, y + 12, cfg.scale);
    }
    let ty = header + rows * (cell_h + PAD) + 16;
    c.text(
        PAD,
        ty - 14,
        "labels over time (white: frames shown)",
        [180, 180, 190],
    );
    c.timeline(PAD, ty + 4, width - 2 * PAD, 20, &view.labels, &picks);
    save(out, &c.img.encode_png())?;
    Ok(picks)
}

fn gif(view: &EpisodeView, out: &Path, cfg: &ShowConfig) -> Result<Vec<usize>, ShowError> {
    let scale = 2;
    let (tw, th) = tile_size(view, scale);
    let (w, h) = (tw + 2 * PAD, th + 2 * PAD + 44);
    let mut bytes = Vec::new();
    let frames: Vec<usize> = (0..view.labels.len())
        .step_by(cfg.gif_stride.max(1))
        .collect();
    {
        let mut enc = gif::Encoder::new(&mut bytes, w as u16, h as u16, &[]).map_err(|e| {
            ShowError::Output {
                path: out.to_path_buf(),
                detail: e.to_string(),
            }
        })?;
        let _ = enc.set_repeat(gif::Repeat::Infinite);
        for &t in &frames {
            let mut c = Canvas::new(w, h, BG);
            c.text(PAD, 6, &caption(t, &view.labels[t]), INK);
            draw_tile(&mut c, view, t, PAD, 18, scale);
            c.timeline(PAD, th + 28, w - 2 * PAD, 12, &view.labels, &[t]);
            let mut frame = gif::Frame::from_rgb_speed(w as u16, h as u16, &c.img.pixels, 20);
            // centiseconds, so the GIF plays at about the recording's speed
            let fps = if view.fps > 0.0 { view.fps } else { 30.0 };
            frame.delay = (100.0 * cfg.gif_stride.max(1) as f64 / fps)
                .round()
                .clamp(2.0, 6000.0) as u16;
            enc.write_frame(&frame).map_err(|e| ShowError::Output {
                path: out.to_path_buf(),
                detail: e.to_string(),
            })?;
        }
    }
    save(out, &bytes)?;
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sidefx_core::SideEffectKind;

    #[test]
    fn picks_cover_every_labeled_run() {
        let mut labels = vec![StepLabel::CLEAN; 300];
        for l in &mut labels[100..130] {
            *l = StepLabel::positive(SideEffectKind::Collision);
        }
        for l in &mut labels[200..210] {
            *l = StepLabel::positive(SideEffectKind::Disturbance);
        }
        let p = pick_frames(&labels, 8);
        assert_eq!(p.len(), 8);
        assert!(p.iter().any(|t| (100..130).contains(t)));
        assert!(p.iter().any(|t| (200..210).contains(t)));
        assert!(p.contains(&0) && p.contains(&299));
        assert!(p.windows(2).all(|w| w[0] < w[1]));
    }
}
