//! Open video readers kept between reads: opening parses the mp4 index, and
//! a reader that stays open can go on decoding where the last window ended.
//! A reader is taken out while it decodes, so threads reading one file at
//! once each get their own and none waits on another's decoding.

use super::{VideoReader, VideoResult};
use crate::image::RgbImage;
use std::path::Path;
use std::sync::Mutex;

pub struct VideoCache {
    idle: Mutex<Vec<VideoReader>>,
    capacity: usize,
}

impl VideoCache {
    /// Keeps up to `capacity` idle readers (the least recently used goes).
    pub fn new(capacity: usize) -> Self {
        VideoCache {
            idle: Mutex::new(Vec::new()),
            capacity,
        }
    }

    /// Runs `f` on a reader of `path`, opening one when none is idle.
    pub fn with_reader<T>(
        &self,
        path: &Path,
        f: impl FnOnce(&mut VideoReader) -> VideoResult<T>,
    ) -> VideoResult<T> {
        let taken = {
            let mut idle = self.idle.lock().expect("video cache lock");
            idle.iter()
                .rposition(|r| r.path() == path)
                .map(|i| idle.remove(i))
        };
        let mut reader = match taken {
            Some(r) => r,
            None => VideoReader::open(path)?,
        };
        let out = f(&mut reader);
        // A reader that failed mid-decode is dropped rather than reused.
        if out.is_ok() {
            let mut idle = self.idle.lock().expect("video cache lock");
            idle.push(reader);
            if idle.len() > self.capacity {
                idle.remove(0);
            }
        }
        out
    }

    /// The frames of `path` at `times`.
    pub fn frames_at(&self, path: &Path, times: &[f64]) -> VideoResult<Vec<RgbImage>> {
        self.with_reader(path, |r| r.frames_at(times))
    }

    /// How many readers are open and idle.
    pub fn idle(&self) -> usize {
        self.idle.lock().expect("video cache lock").len()
    }
}
