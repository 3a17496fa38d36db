//! A full pass over a dataset that reports every problem it finds, each
//! naming the file, episode, frame and field.
//!
//! Opening already checks the meta files (info.json, tasks, the episode
//! table). Validation then reads every frame of every episode and checks
//! dtypes and shapes against info.json, that rows are the frames the episode
//! table says (episode, frame and global index, timestamp = frame / fps within
//! 1e-4 s), task indices, labels, finite state and action, that images
//! decode to the declared size, and that every video frame the table names
//! decodes at its time, at the declared size (the quick mode decodes each
//! episode's first, middle and last frame of each camera instead). One
//! episode reports at most its first problem.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::DType;
use crate::reader::{Columns, Dataset};
use crate::value::Value;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// LeRobot's tolerance between stored timestamps and frame / fps.
pub const TIMESTAMP_TOLERANCE_S: f64 = 1e-4;
const READ_BLOCK: u64 = 1024;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ValidateOptions {
    /// Decode every image and video frame (slower) rather than reading PNG
    /// headers and sampling three frames of each episode's videos.
    pub decode_images: bool,
    /// Stop after this many problems.
    pub max_errors: usize,
}

impl Default for ValidateOptions {
    fn default() -> Self {
        ValidateOptions {
            decode_images: true,
            max_errors: 100,
        }
    }
}

#[derive(Debug, Default)]
pub struct ValidationReport {
    pub episodes_checked: u64,
    pub frames_checked: u64,
    pub errors: Vec<DatasetError>,
    /// True when checking stopped at `max_errors`.
    pub truncated: bool,
}

impl ValidationReport {
    pub fn is_valid(&self) -> bool {
        self.errors.is_empty()
    }
}

/// Checks every frame; `progress` is told how many episodes are done.
pub fn validate(
    ds: &Dataset,
    opts: ValidateOptions,
    progress: &mut dyn FnMut(u64),
) -> ValidationReport {
    let mut report = ValidationReport::default();
    if let Err(e) = check_files(ds) {
        report.errors.extend(e);
    }
    if let Err(e) = check_candidates(ds) {
        report.errors.push(e);
    }
    for e in 0..ds.num_episodes() as u64 {
        if report.errors.len() >= opts.max_errors {
            report.truncated = true;
            break;
        }
        match check_episode(ds, e, opts) {
            Ok(frames) => report.frames_checked += frames,
            Err(err) => report.errors.push(err),
        }
        report.episodes_checked += 1;
        progress(e + 1);
    }
    report.errors.truncate(opts.max_errors);
    report
}

/// The candidate table, when there is one, reads, and its chunks start at
/// recorded frames and have the dataset's action size.
fn check_candidates(ds: &Dataset) -> Result<()> {
    use crate::candidates::{CANDIDATES_FILE, CandidateTable};
    let Some(table) = CandidateTable::read(ds.root())? else {
        return Ok(());
    };
    let path = ds.root().join(CANDIDATES_FILE);
    let want = ds
        .features()
        .get(crate::features::ACTION)
        .map_or(0, |f| f.numel());
    if !table.rows.is_empty() && table.action_dim != want {
        return Err(DatasetError::invalid(
            Problem::ShapeMismatch,
            Location::file(&path).with_field(crate::features::ACTION),
            format!(
                "candidate actions of {} numbers, the dataset's of {want}",
                table.action_dim
            ),
        ));
    }
    for (i, r) in table.rows.iter().enumerate() {
        let at = || {
            Location::file(&path)
                .with_episode(r.episode)
                .with_frame(r.frame)
                .with_field(format!("row {i}"))
        };
        let len = ds
            .episodes()
            .get(r.episode as usize)
            .map(|e| e.length)
            .ok_or_else(|| DatasetError::invalid(Problem::OutOfRange, at(), "no such episode"))?;
        if r.frame >= len {
            return Err(DatasetError::invalid(
                Problem::OutOfRange,
                at(),
                format!("the episode has {len} frames"),
            ));
        }
    }
    Ok(())
}

/// Each data file holds exactly its episodes' rows and only declared columns.
fn check_files(ds: &Dataset) -> std::result::Result<(), Vec<DatasetError>> {
    let mut rows: BTreeMap<PathBuf, u64> = BTreeMap::new();
    for ep in ds.episodes() {
        *rows.entry(ep.data_path.clone()).or_default() += ep.length;
    }
    let mut errors = Vec::new();
    for (rel, want) in rows {
        let ep = ds
            .episodes()
            .iter()
            .find(|e| e.data_path == rel)
            .expect("from the table");
        let file = match ds.data_file(ep) {
            Ok(f) => f,
            Err(e) => {
                errors.push(e);
                continue;
            }
        };
        let at = Location::file(&file.path);
        if file.num_rows() != want {
            errors.push(DatasetError::invalid(
                Problem::IndexMismatch,
                at.clone(),
                format!(
                    "file holds {} rows; its episodes account for {want}",
                    file.num_rows()
                ),
            ));
        }
        for field in file.schema().fields() {
            if !ds.features().contains(field.name()) {
                errors.push(DatasetError::invalid(
                    Problem::SchemaMismatch,
                    at.clone().with_field(field.name()),
                    "column is not declared in info.json",
                ));
            }
        }
    }
    if errors.is_empty() {
        Ok(())
    } else {
        Err(errors)
    }
}

fn check_episode(ds: &Dataset, episode: u64, opts: ValidateOptions) -> Result<u64> {
    let ep = ds.episode(episode)?.clone();
    let path = ds.root().join(&ep.data_path);
    let images: Vec<(String, (usize, usize, usize))> = ds
        .features()
        .iter()
        .filter(|(_, f)| matches!(f.dtype, DType::Image | DType::Video))
        .map(|(n, f)| (n.to_string(), f.image_hwc().expect("checked at open")))
        .collect();
    let videos = ds.features().video_keys();
    let columns = if opts.decode_images || videos.is_empty() {
        Columns::All
    } else {
        Columns::only(
            ds.features()
                .user_features()
                .filter(|(_, f)| f.dtype != DType::Video)
                .map(|(n, _)| n),
        )
    };
    if columns != Columns::All {
        let last = ep.length - 1;
        for fr in [0, last / 2, last] {
            let frames = ds.frames(episode, fr..fr + 1, &Columns::only(videos.iter().copied()))?;
            check_images(
                &frames[0],
                &images,
                opts,
                &Location::file(&path).with_episode(episode).with_frame(fr),
            )?;
        }
    }
    let mut start = 0;
    while start < ep.length {
        let end = (start + READ_BLOCK).min(ep.length);
        let frames = ds.frames(episode, start..end, &columns)?;
        for fr in &frames {
            let at = Location::file(&path)
                .with_episode(episode)
                .with_frame(fr.frame_index);
            if fr.index != ep.from + fr.frame_index {
                return Err(DatasetError::invalid(
                    Problem::IndexMismatch,
                    at.with_field("index"),
                    format!(
                        "global index {} should be {}",
                        fr.index,
                        ep.from + fr.frame_index
                    ),
                ));
            }
            let expected_t = fr.frame_index as f64 / ds.fps();
            if (fr.timestamp - expected_t).abs() > TIMESTAMP_TOLERANCE_S {
                return Err(DatasetError::invalid(
                    Problem::IndexMismatch,
                    at.with_field("timestamp"),
                    format!(
                        "timestamp {} s should be frame_index / fps = {expected_t} s",
                        fr.timestamp
                    ),
                ));
            }
            if ds.task(fr.task_index).is_none() {
                return Err(DatasetError::invalid(
                    Problem::OutOfRange,
                    at.with_field("task_index"),
                    format!(
                        "task {} does not exist; there are {}",
                        fr.task_index,
                        ds.tasks().len()
                    ),
                ));
            }
            fr.label().map_err(|e| e.within(&at))?;
            check_images(fr, &images, opts, &at)?;
        }
        start = end;
    }
    Ok(ep.length)
}

/// The frame's cameras decode (or, quick, have readable headers) at the
/// declared size.
fn check_images(
    fr: &crate::reader::Frame,
    images: &[(String, (usize, usize, usize))],
    opts: ValidateOptions,
    at: &Location,
) -> Result<()> {
    for (key, (h, w, _)) in images {
        let Some(Value::Image(img)) = fr.values.get(key) else {
            continue;
        };
        let here = at.clone().with_field(key);
        let (iw, ih) = if opts.decode_images {
            img.to_rgb().map(|r| (r.width, r.height))
        } else {
            match img {
                crate::ImageValue::Encoded(e) => e.dimensions(),
                crate::ImageValue::Raw(r) => Ok((r.width, r.height)),
            }
        }
        .map_err(|e| DatasetError::invalid(Problem::BadImage, here.clone(), e))?;
        if (ih as usize, iw as usize) != (*h, *w) {
            return Err(DatasetError::invalid(
                Problem::ShapeMismatch,
                here,
                format!("image is {ih}x{iw} (h x w), info.json declares {h}x{w}"),
            ));
        }
    }
    Ok(())
}
