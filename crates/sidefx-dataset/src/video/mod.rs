//! Video cameras: frames of LeRobot's mp4 files at a timestamp.
//!
//! The mp4 index is read once per file; a frame is found by its presentation
//! time (within [`TIMESTAMP_TOLERANCE_S`], LeRobot's own tolerance), decoded
//! from the nearest earlier keyframe, and a reader that is asked for the
//! next frames of a window goes on decoding instead of seeking again. AV1 is
//! decoded in Rust; other codecs are named in the error.

mod av1;
mod cache;
pub mod color;
pub mod container;
pub mod encode;

pub use cache::VideoCache;
pub use container::{Codec, Container, Sample};

use crate::image::RgbImage;
use std::path::{Path, PathBuf};

/// LeRobot accepts a decoded frame within this distance of the asked time.
pub const TIMESTAMP_TOLERANCE_S: f64 = 1e-4;

/// A video that cannot be read, with the file and what went wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {detail}", path.display())]
pub struct VideoError {
    pub path: PathBuf,
    pub detail: String,
    /// The file is fine but this build cannot decode it.
    pub unsupported: bool,
}

impl VideoError {
    pub fn new(path: &Path, detail: impl Into<String>) -> Self {
        VideoError {
            path: path.to_path_buf(),
            detail: detail.into(),
            unsupported: false,
        }
    }

    fn unsupported(path: &Path, detail: impl Into<String>) -> Self {
        VideoError {
            unsupported: true,
            ..VideoError::new(path, detail)
        }
    }
}

pub type VideoResult<T> = std::result::Result<T, VideoError>;

/// What a video file holds.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoInfo {
    pub codec: Codec,
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub keyframes: usize,
    /// Presentation time of the first and last frame, in seconds.
    pub first: f64,
    pub last: f64,
    pub fps: Option<f64>,
}

/// One open video file and its decoder.
pub struct VideoReader {
    file: Container,
    decoder: av1::Av1Decoder,
    /// The index of the next sample the decoder would take without a seek.
    next: usize,
    /// Counts, for tests and benchmarks: samples decoded and seeks made.
    decoded: u64,
    seeks: u64,
}

impl VideoReader {
    pub fn open(path: &Path) -> VideoResult<Self> {
        let file = Container::open(path)?;
        match file.codec {
            Codec::Av1 => {}
            Codec::H264 => {
                return Err(VideoError::unsupported(
                    path,
                    "H.264 video; this build of sidefx decodes AV1 only (LeRobot's default). Re-encode with `ffmpeg -c:v libsvtav1 -pix_fmt yuv420p -g 2`",
                ));
            }
            other => {
                return Err(VideoError::unsupported(
                    path,
                    format!(
                        "{} video; sidefx decodes AV1 (LeRobot's default)",
                        other.name()
                    ),
                ));
            }
        }
        let decoder = av1::Av1Decoder::new().map_err(|e| VideoError::new(path, e))?;
        Ok(VideoReader {
            file,
            decoder,
            next: usize::MAX,
            decoded: 0,
            seeks: 0,
        })
    }

    pub fn path(&self) -> &Path {
        &self.file.path
    }

    pub fn info(&self) -> VideoInfo {
        let s = &self.file.samples;
        VideoInfo {
            codec: self.file.codec,
            width: self.file.width,
            height: self.file.height,
            frames: s.len(),
            keyframes: s.iter().filter(|s| s.keyframe).count(),
            first: s[0].pts,
            last: s[s.len() - 1].pts,
            fps: self.file.fps(),
        }
    }

    /// (samples decoded, seeks) since open.
    pub fn counts(&self) -> (u64, u64) {
        (self.decoded, self.seeks)
    }

    /// The index of the frame presented at `t` seconds, or an error naming
    /// the nearest frame when none is within the tolerance.
    pub fn index_at(&self, t: f64) -> VideoResult<usize> {
        let i = self.file.nearest(t);
        let pts = self.file.samples[i].pts;
        if (pts - t).abs() > TIMESTAMP_TOLERANCE_S || !t.is_finite() {
            let info = self.info();
            return Err(VideoError::new(
                &self.file.path,
                format!(
                    "no frame within {TIMESTAMP_TOLERANCE_S} s of {t:.6} s; the nearest is at {pts:.6} s (the video holds {} frames, {:.6}–{:.6} s)",
                    info.frames, info.first, info.last
                ),
            ));
        }
        Ok(i)
    }

    /// The frame presented at `t` seconds.
    pub fn frame_at(&mut self, t: f64) -> VideoResult<RgbImage> {
        let i = self.index_at(t)?;
        self.frame(i)
    }

    /// The frames at each of `times`, in the order given; consecutive times
    /// decode once, forward.
    pub fn frames_at(&mut self, times: &[f64]) -> VideoResult<Vec<RgbImage>> {
        times.iter().map(|&t| self.frame_at(t)).collect()
    }

    /// Frame `i` of the file (decode order).
    pub fn frame(&mut self, i: usize) -> VideoResult<RgbImage> {
        if i >= self.file.samples.len() {
            return Err(VideoError::new(
                &self.file.path,
                format!(
                    "video frame {i} asked; the file has {}",
                    self.file.samples.len()
                ),
            ));
        }
        let key = self.file.keyframe_before(i);
        // Go on from where the decoder is when that is on the way to `i`
        // and no keyframe closer to `i` lies between; otherwise seek.
        if self.next > i || key > self.next {
            self.decoder.flush();
            self.next = key;
            self.seeks += 1;
        }
        let path = self.file.path.clone();
        loop {
            let at = self.next;
            let data = self.file.read_sample(at)?;
            let pictures = self
                .decoder
                .decode(data, at as i64)
                .map_err(|e| VideoError::new(&path, format!("video frame {at}: {e}")))?;
            self.decoded += 1;
            self.next = at + 1;
            if let Some((_, p)) = pictures.iter().find(|(tag, _)| *tag == i as i64) {
                return av1::to_rgb(p)
                    .map_err(|e| VideoError::new(&path, format!("video frame {i}: {e}")));
            }
            if at >= i {
                self.next = usize::MAX;
                return Err(VideoError::new(
                    &path,
                    format!("video frame {i}: the decoder gave no picture for it"),
                ));
            }
        }
    }
}
