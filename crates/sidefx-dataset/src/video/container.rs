//! The sample index of an mp4 file: where each coded frame lies in the file,
//! when it is presented, and which frames are keyframes. Reading the index
//! reads the `moov` box only; the media data is read sample by sample later.

use super::{VideoError, VideoResult};
use re_mp4::{Mp4, StsdBoxContent, TrackKind};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// The codecs LeRobot writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    Av1,
    H264,
    Hevc,
    Vp9,
    Other,
}

impl Codec {
    pub fn name(self) -> &'static str {
        match self {
            Codec::Av1 => "av1",
            Codec::H264 => "h264",
            Codec::Hevc => "hevc",
            Codec::Vp9 => "vp9",
            Codec::Other => "unknown",
        }
    }
}

/// One coded frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Presentation time in seconds.
    pub pts: f64,
    pub offset: u64,
    pub size: u32,
    pub keyframe: bool,
}

/// An mp4 file's video track: its index and an open handle to its bytes.
pub struct Container {
    pub path: PathBuf,
    file: File,
    pub codec: Codec,
    pub width: u32,
    pub height: u32,
    /// Samples in decode order, which for the codecs read here is also
    /// presentation order (checked at open).
    pub samples: Vec<Sample>,
}

impl Container {
    pub fn open(path: &Path) -> VideoResult<Self> {
        let err = |detail: String| VideoError::new(path, detail);
        let file = File::open(path).map_err(|e| err(format!("cannot open: {e}")))?;
        let size = file
            .metadata()
            .map_err(|e| err(format!("cannot stat: {e}")))?
            .len();
        // re_mp4 skips `mdat` by seeking, so only the index is read.
        let mp4 = Mp4::read(BufReader::new(&file), size)
            .map_err(|e| err(format!("not a readable mp4: {e}")))?;
        let track = mp4
            .tracks()
            .values()
            .find(|t| t.kind == Some(TrackKind::Video))
            .ok_or_else(|| err("has no video track".into()))?;
        let codec = match &track.trak(&mp4).mdia.minf.stbl.stsd.contents {
            StsdBoxContent::Av01(_) => Codec::Av1,
            StsdBoxContent::Avc1(_) => Codec::H264,
            StsdBoxContent::Hvc1(_) | StsdBoxContent::Hev1(_) => Codec::Hevc,
            StsdBoxContent::Vp09(_) => Codec::Vp9,
            _ => Codec::Other,
        };
        if track.timescale == 0 {
            return Err(err("video track has a timescale of 0".into()));
        }
        let scale = track.timescale as f64;
        let samples: Vec<Sample> = track
            .samples
            .iter()
            .map(|s| Sample {
                pts: s.composition_timestamp as f64 / scale,
                offset: s.offset,
                size: s.size as u32,
                keyframe: s.is_sync,
            })
            .collect();
        if samples.is_empty() {
            return Err(err("video track has no frames".into()));
        }
        if !samples[0].keyframe {
            return Err(err("video track does not start with a keyframe".into()));
        }
        if let Some(i) = samples.windows(2).position(|w| w[1].pts <= w[0].pts) {
            return Err(err(format!(
                "frames {i} and {} are presented out of decode order ({:.6} s, {:.6} s); reordered streams are not supported",
                i + 1,
                samples[i].pts,
                samples[i + 1].pts
            )));
        }
        Ok(Container {
            path: path.to_path_buf(),
            file,
            codec,
            width: track.width as u32,
            height: track.height as u32,
            samples,
        })
    }

    /// The coded bytes of sample `i`.
    pub fn read_sample(&mut self, i: usize) -> VideoResult<Vec<u8>> {
        let s = self.samples[i];
        let mut buf = vec![0; s.size as usize];
        self.file
            .seek(SeekFrom::Start(s.offset))
            .and_then(|_| self.file.read_exact(&mut buf))
            .map_err(|e| {
                VideoError::new(
                    &self.path,
                    format!(
                        "video frame {i}: cannot read {} bytes at offset {}: {e}",
                        s.size, s.offset
                    ),
                )
            })?;
        Ok(buf)
    }

    /// The sample presented nearest to `t` seconds.
    pub fn nearest(&self, t: f64) -> usize {
        let i = self.samples.partition_point(|s| s.pts < t);
        if i == 0 {
            return 0;
        }
        if i == self.samples.len() {
            return i - 1;
        }
        if (self.samples[i].pts - t).abs() < (t - self.samples[i - 1].pts).abs() {
            i
        } else {
            i - 1
        }
    }

    /// The last keyframe at or before sample `i`.
    pub fn keyframe_before(&self, i: usize) -> usize {
        (0..=i)
            .rev()
            .find(|&k| self.samples[k].keyframe)
            .expect("the first sample is a keyframe")
    }

    /// Frames per second as the index gives it (the mean frame interval).
    pub fn fps(&self) -> Option<f64> {
        let n = self.samples.len();
        (n > 1).then(|| (n - 1) as f64 / (self.samples[n - 1].pts - self.samples[0].pts))
    }
}
