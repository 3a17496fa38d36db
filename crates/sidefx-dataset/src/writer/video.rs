//! A video camera's files, in LeRobot v3.0's concatenated layout: each
//! episode is encoded on its own (so it starts on a keyframe and its size is
//! known), and a camera's file is the stream-copied join of its episodes,
//! made when the next episode would take it past the size cap or the
//! dataset is finished. Files are numbered like the data files.
//!
//! Encoding is deterministic (SVT-AV1 gives the same bytes for the same
//! frames), and so, because sizes are only read from finished files, is
//! which episode goes to which file.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::image::RgbImage;
use crate::info::{V30_VIDEO_PATH, format_path};
use crate::video::VideoError;
use crate::video::encode::{EncodeOptions, Encoder, concat};
use std::path::{Path, PathBuf};

/// Where one episode's frames of a camera went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct VideoPlace {
    pub chunk: u64,
    pub file: u64,
    pub from_timestamp: f64,
    pub to_timestamp: f64,
}

pub(crate) struct VideoOut {
    key: String,
    root: PathBuf,
    opts: EncodeOptions,
    fps: f64,
    cap_bytes: u64,
    chunks_size: u64,
    chunk: u64,
    file: u64,
    /// Encoded episodes waiting to be joined into the current file, and
    /// whose they are.
    parts: Vec<(PathBuf, u64)>,
    part_episodes: Vec<u64>,
    /// (episode, start in its file) of the episodes whose file was joined
    /// since the writer last asked: the starts as the file has them.
    pub starts: Vec<(u64, f64)>,
    part_bytes: u64,
    part_frames: u64,
}

/// An episode being encoded.
pub(crate) struct Pending {
    encoder: Encoder,
    path: PathBuf,
    episode: u64,
}

impl VideoOut {
    pub fn new(
        key: &str,
        root: &Path,
        opts: EncodeOptions,
        fps: f64,
        cap_bytes: u64,
        chunks_size: u64,
    ) -> Self {
        VideoOut {
            key: key.to_string(),
            root: root.to_path_buf(),
            opts,
            fps,
            cap_bytes,
            chunks_size,
            chunk: 0,
            file: 0,
            parts: Vec::new(),
            part_episodes: Vec::new(),
            starts: Vec::new(),
            part_bytes: 0,
            part_frames: 0,
        }
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    fn error(&self, episode: u64, e: VideoError) -> DatasetError {
        DatasetError::invalid(
            Problem::BadImage,
            Location::file(&e.path)
                .with_episode(episode)
                .with_field(&self.key),
            e.detail,
        )
    }

    /// Starts encoding an episode's frames; FFmpeg works on them while the
    /// caller starts the other cameras.
    pub fn start_episode(&self, episode: u64, frames: &[RgbImage]) -> Result<Pending> {
        let path = self.part_path(episode);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
        }
        let first = &frames[0];
        let mut encoder = Encoder::start(&path, first.width, first.height, self.fps, &self.opts)
            .map_err(|e| self.error(episode, e))?;
        for f in frames {
            encoder.push(f).map_err(|e| self.error(episode, e))?;
        }
        Ok(Pending {
            encoder,
            path,
            episode,
        })
    }

    /// Waits for the episode's encoding and places it in the camera's files.
    pub fn finish_episode(&mut self, p: Pending) -> Result<VideoPlace> {
        let frames = p.encoder.frames();
        p.encoder.finish().map_err(|e| self.error(p.episode, e))?;
        self.place(p.episode, p.path, frames)
    }

    /// Places an episode already encoded (a stream copy out of another
    /// dataset's file), moving `part` into the camera's folder.
    pub fn add_encoded(&mut self, episode: u64, part: &Path, frames: u64) -> Result<VideoPlace> {
        let path = self.part_path(episode);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
        }
        std::fs::rename(part, &path)
            .or_else(|_| std::fs::copy(part, &path).map(|_| ()))
            .map_err(|e| DatasetError::io(part, e))?;
        self.place(episode, path, frames)
    }

    fn part_path(&self, episode: u64) -> PathBuf {
        self.root
            .join("videos")
            .join(&self.key)
            .join(format!(".episode-{episode:06}.mp4"))
    }

    fn place(&mut self, episode: u64, path: PathBuf, frames: u64) -> Result<VideoPlace> {
        let size = std::fs::metadata(&path)
            .map_err(|e| DatasetError::io(&path, e))?
            .len();
        if !self.parts.is_empty() && self.part_bytes + size > self.cap_bytes {
            self.close(episode)?;
            self.file += 1;
            if self.file >= self.chunks_size {
                self.file = 0;
                self.chunk += 1;
            }
        }
        let from = self.part_frames as f64 / self.fps;
        self.parts.push((path, frames));
        self.part_episodes.push(episode);
        self.part_bytes += size;
        self.part_frames += frames;
        Ok(VideoPlace {
            chunk: self.chunk,
            file: self.file,
            from_timestamp: from,
            to_timestamp: self.part_frames as f64 / self.fps,
        })
    }

    /// Joins the waiting episodes into the current file.
    pub fn close(&mut self, episode: u64) -> Result<()> {
        if self.parts.is_empty() {
            return Ok(());
        }
        let rel = format_path(
            V30_VIDEO_PATH,
            &[
                ("video_key", &self.key),
                ("chunk_index", &self.chunk),
                ("file_index", &self.file),
            ],
        )
        .expect("the video template is well-formed");
        let out = self.root.join(rel);
        if let Some(dir) = out.parent() {
            std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
        }
        let starts = if self.parts.len() == 1 {
            std::fs::rename(&self.parts[0].0, &out).map_err(|e| DatasetError::io(&out, e))?;
            vec![0.0]
        } else {
            let starts = concat(&self.parts, self.fps, &out).map_err(|e| self.error(episode, e))?;
            for (p, _) in &self.parts {
                std::fs::remove_file(p).map_err(|e| DatasetError::io(p, e))?;
            }
            starts
        };
        self.starts.extend(self.part_episodes.drain(..).zip(starts));
        self.parts.clear();
        self.part_bytes = 0;
        self.part_frames = 0;
        Ok(())
    }
}
