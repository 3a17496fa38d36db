//! Writing camera frames as video the way LeRobot does: FFmpeg's SVT-AV1,
//! `yuv420p`, a keyframe every 2 frames, crf 30. Encoding needs the `ffmpeg`
//! program (Debian's `ffmpeg`; `scripts/setup-video` installs it); decoding
//! never does.

use super::{VideoError, VideoResult};
use crate::image::RgbImage;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};

/// FFmpeg's settings for one camera stream.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodeOptions {
    /// FFmpeg's encoder name: `libsvtav1` (LeRobot's default), `libaom-av1`, `libx264`.
    pub codec: String,
    pub pix_fmt: String,
    /// Frames between keyframes.
    pub gop: u32,
    pub crf: u32,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        EncodeOptions {
            codec: "libsvtav1".into(),
            pix_fmt: "yuv420p".into(),
            gop: 2,
            crf: 30,
        }
    }
}

/// The program to run: `$SIDEFX_FFMPEG`, else `ffmpeg` on the PATH.
fn program() -> String {
    std::env::var("SIDEFX_FFMPEG").unwrap_or_else(|_| "ffmpeg".into())
}

/// A running FFmpeg that takes frames of one size on its standard input.
pub struct Encoder {
    out: PathBuf,
    tmp: PathBuf,
    codec: String,
    size: (u32, u32),
    child: Child,
    stdin: Option<ChildStdin>,
    frames: u64,
}

impl Encoder {
    /// Starts encoding `width` x `height` frames at `fps` into `out`, which
    /// appears only when [`Encoder::finish`] succeeds.
    pub fn start(
        out: &Path,
        width: u32,
        height: u32,
        fps: f64,
        opts: &EncodeOptions,
    ) -> VideoResult<Self> {
        let err = |d: String| VideoError::new(out, d);
        if let Some(dir) = out.parent() {
            std::fs::create_dir_all(dir)
                .map_err(|e| err(format!("cannot create its folder: {e}")))?;
        }
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default();
        let tmp = out.with_file_name(format!(".{name}.partial.mp4"));
        let mut cmd = Command::new(program());
        cmd.args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-s", &format!("{width}x{height}"), "-r", &format!("{fps}")])
            .args([
                "-i",
                "pipe:0",
                "-c:v",
                &opts.codec,
                "-pix_fmt",
                &opts.pix_fmt,
            ])
            .args(["-g", &opts.gop.to_string(), "-crf", &opts.crf.to_string()])
            .arg(&tmp)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(|e| {
            err(format!(
                "cannot run `{}` ({e}); encoding video needs FFmpeg: run scripts/setup-video or set SIDEFX_FFMPEG",
                program()
            ))
        })?;
        let stdin = child.stdin.take();
        Ok(Encoder {
            out: out.to_path_buf(),
            tmp,
            codec: opts.codec.clone(),
            size: (width, height),
            child,
            stdin,
            frames: 0,
        })
    }

    /// Frames sent so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    pub fn push(&mut self, frame: &RgbImage) -> VideoResult<()> {
        let (w, h) = self.size;
        if (frame.width, frame.height) != (w, h) {
            return Err(VideoError::new(
                &self.out,
                format!(
                    "frame {} is {}x{}, the video is {w}x{h}",
                    self.frames, frame.width, frame.height
                ),
            ));
        }
        let stdin = self.stdin.as_mut().expect("open until finish");
        if let Err(e) = stdin.write_all(&frame.pixels) {
            // FFmpeg stopped; its own message says why.
            return Err(self.failure(Some(format!("writing frame {}: {e}", self.frames))));
        }
        self.frames += 1;
        Ok(())
    }

    /// Waits for FFmpeg and renames the file into place.
    pub fn finish(mut self) -> VideoResult<()> {
        drop(self.stdin.take());
        let status = self.child.wait();
        match status {
            Ok(s) if s.success() => std::fs::rename(&self.tmp, &self.out)
                .map_err(|e| VideoError::new(&self.out, format!("renaming into place: {e}"))),
            Ok(_) => Err(self.failure(None)),
            Err(e) => Err(VideoError::new(
                &self.out,
                format!("waiting for FFmpeg: {e}"),
            )),
        }
    }

    fn failure(&mut self, ours: Option<String>) -> VideoError {
        drop(self.stdin.take());
        let _ = self.child.wait();
        let mut text = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_string(&mut text);
        }
        let _ = std::fs::remove_file(&self.tmp);
        // SVT-AV1 prints its banner to stderr; FFmpeg's own error is last.
        let tail: Vec<&str> = text.lines().rev().take(3).collect();
        let theirs = tail.into_iter().rev().collect::<Vec<_>>().join(" / ");
        let (w, h) = self.size;
        VideoError::new(
            &self.out,
            format!(
                "FFmpeg ({}, {w}x{h}) failed: {}{}",
                self.codec,
                if theirs.is_empty() {
                    "no message"
                } else {
                    &theirs
                },
                ours.map(|o| format!(" ({o})")).unwrap_or_default()
            ),
        )
    }
}

impl Drop for Encoder {
    fn drop(&mut self) {
        // An encoder dropped unfinished leaves no partial file behind.
        if self.stdin.is_some() {
            drop(self.stdin.take());
            let _ = self.child.wait();
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Encodes `frames` (all of one size) at `fps` into `out`.
pub fn encode<'a>(
    frames: impl IntoIterator<Item = &'a RgbImage>,
    fps: f64,
    out: &Path,
    opts: &EncodeOptions,
) -> VideoResult<()> {
    let mut frames = frames.into_iter().peekable();
    let first = frames
        .peek()
        .ok_or_else(|| VideoError::new(out, "no frames to encode"))?;
    let mut enc = Encoder::start(out, first.width, first.height, fps, opts)?;
    for f in frames {
        enc.push(f)?;
    }
    enc.finish()
}

/// Runs FFmpeg on files (no standard input): `before`, the input paths,
/// `after`, then the output. The error says how to get FFmpeg.
fn run_ffmpeg(
    before: &[&str],
    inputs: &[&std::ffi::OsStr],
    after: &[&str],
    out: &Path,
    doing: &str,
) -> Result<std::process::Output, String> {
    Command::new(program())
        .args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"])
        .args(before)
        .args(inputs)
        .args(after)
        .arg(out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .map_err(|e| {
            format!(
                "cannot run `{}` ({e}); {doing} videos needs FFmpeg: run scripts/setup-video or set SIDEFX_FFMPEG",
                program()
            )
        })
}

/// Joins mp4 files of one stream (same size and settings, each starting on
/// a keyframe) into `out` without re-encoding, the way LeRobot appends an
/// episode to a camera's file: FFmpeg's concat demuxer, stream copy.
/// Returns the presentation time at which each part starts in `out`.
///
/// FFmpeg places each part after the last by durations rounded to whole
/// microseconds and then to the file's time base, so a part may start a
/// tick away from `frames before / fps`: the starts are read back from the
/// joined file rather than assumed. The join is checked: all frames there,
/// each part's frames `k / fps` after its start.
pub fn concat(parts: &[(PathBuf, u64)], fps: f64, out: &Path) -> VideoResult<Vec<f64>> {
    let err = |d: String| VideoError::new(out, d);
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let list = out.with_file_name(format!(".{name}.parts.txt"));
    let tmp = out.with_file_name(format!(".{name}.partial.mp4"));
    let mut text = String::new();
    for (p, frames) in parts {
        let abs = std::path::absolute(p).map_err(|e| err(format!("{}: {e}", p.display())))?;
        // The concat list quotes with single quotes; a quote inside is escaped.
        text.push_str(&format!(
            "file '{}'\nduration {:.9}\n",
            abs.to_string_lossy().replace('\'', "'\\''"),
            *frames as f64 / fps
        ));
    }
    std::fs::write(&list, text).map_err(|e| err(format!("writing the list of parts: {e}")))?;
    let list_arg = list.as_os_str().to_owned();
    let output = run_ffmpeg(
        &["-f", "concat", "-safe", "0", "-i"],
        &[&list_arg],
        &["-c", "copy"],
        &tmp,
        "joining",
    )
    .map_err(err);
    let _ = std::fs::remove_file(&list);
    let output = output?;
    if !output.status.success() {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(format!(
            "FFmpeg could not join {} parts: {}",
            parts.len(),
            String::from_utf8_lossy(&output.stderr).trim()
        )));
    }
    let starts = super::Container::open(&tmp).and_then(|c| part_starts(&c, parts, fps, out));
    match starts {
        Ok(starts) => {
            std::fs::rename(&tmp, out).map_err(|e| err(format!("renaming into place: {e}")))?;
            Ok(starts)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Where each part starts in the joined file, checking its frames.
fn part_starts(
    c: &super::Container,
    parts: &[(PathBuf, u64)],
    fps: f64,
    out: &Path,
) -> VideoResult<Vec<f64>> {
    let err = |d: String| VideoError::new(out, d);
    let total: u64 = parts.iter().map(|(_, n)| n).sum();
    if c.samples.len() as u64 != total {
        return Err(err(format!(
            "joining gave {} frames, the parts hold {total}",
            c.samples.len()
        )));
    }
    let mut starts = Vec::with_capacity(parts.len());
    let mut at = 0usize;
    for (j, (_, n)) in parts.iter().enumerate() {
        let start = c.samples[at].pts;
        if !c.samples[at].keyframe {
            return Err(err(format!("part {j} does not start on a keyframe")));
        }
        for k in 0..*n as usize {
            let got = c.samples[at + k].pts - start;
            if (got - k as f64 / fps).abs() > super::TIMESTAMP_TOLERANCE_S / 2.0 {
                return Err(err(format!(
                    "joining put frame {k} of part {j} {got:.6} s after its start, not {:.6} s",
                    k as f64 / fps
                )));
            }
        }
        starts.push(start);
        at += *n as usize;
    }
    Ok(starts)
}

/// Copies `frames` frames of `src`, starting with the keyframe presented at
/// `from` seconds, into `out` without re-encoding (FFmpeg stream copy): one
/// episode out of a concatenated camera file. The copy is checked sample by
/// sample against the source, so an episode that does not start on a
/// keyframe is an error rather than a shifted video.
pub fn extract(src: &Path, from: f64, frames: u64, fps: f64, out: &Path) -> VideoResult<()> {
    let err = |d: String| VideoError::new(src, d);
    let mut source = super::Container::open(src)?;
    let start = source.nearest(from);
    let end = start + frames as usize;
    if (source.samples[start].pts - from).abs() > super::TIMESTAMP_TOLERANCE_S
        || end > source.samples.len()
    {
        return Err(err(format!(
            "no {frames} frames from {from:.6} s (the file holds {} frames, {:.6}–{:.6} s)",
            source.samples.len(),
            source.samples[0].pts,
            source.samples[source.samples.len() - 1].pts
        )));
    }
    if !source.samples[start].keyframe {
        return Err(err(format!(
            "the frame at {from:.6} s is not a keyframe: its episode cannot be copied without re-encoding"
        )));
    }
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    let tmp = out.with_file_name(format!(".{name}.partial.mp4"));
    // A quarter frame late, so that rounding never seeks to the keyframe
    // before; the seek lands on the keyframe at or before the time.
    let seek = from + 0.25 / fps;
    let seek = format!("{seek:.6}");
    let n = frames.to_string();
    let output = run_ffmpeg(
        &["-ss", &seek, "-i"],
        &[src.as_os_str()],
        &["-map", "0:v:0", "-frames:v", &n, "-c", "copy"],
        &tmp,
        "copying",
    )
    .map_err(err)?;
    let checked = if output.status.success() {
        check_copy(&mut source, start, frames, fps, &tmp)
    } else {
        Err(err(format!(
            "FFmpeg could not copy frames from {from:.6} s: {}",
            String::from_utf8_lossy(&output.stderr).trim()
        )))
    };
    if let Err(e) = checked {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, out)
        .map_err(|e| VideoError::new(out, format!("renaming into place: {e}")))
}

/// The copy holds exactly the source's samples `start..start + frames`, at
/// `k / fps`.
fn check_copy(
    source: &mut super::Container,
    start: usize,
    frames: u64,
    fps: f64,
    copy: &Path,
) -> VideoResult<()> {
    let src_path = source.path.clone();
    let mut got = super::Container::open(copy)?;
    let err = |d: String| VideoError::new(&src_path, format!("copying frames {start}..: {d}"));
    if got.samples.len() as u64 != frames {
        return Err(err(format!(
            "the copy has {} frames, not {frames}",
            got.samples.len()
        )));
    }
    for k in 0..got.samples.len() {
        if (got.samples[k].pts - k as f64 / fps).abs() > super::TIMESTAMP_TOLERANCE_S / 2.0 {
            return Err(err(format!(
                "frame {k} of the copy is at {:.6} s",
                got.samples[k].pts
            )));
        }
        if got.read_sample(k)? != source.read_sample(start + k)? {
            return Err(err(format!(
                "frame {k} of the copy is not frame {} of the source",
                start + k
            )));
        }
    }
    Ok(())
}
