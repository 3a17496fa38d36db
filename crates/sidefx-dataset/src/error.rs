//! Errors that name the file, episode, frame and field at fault.

use std::fmt;
use std::path::{Path, PathBuf};

/// Where in a dataset a problem was found. Every part is optional; the
/// message prints the parts that are known.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Location {
    pub path: Option<PathBuf>,
    pub episode: Option<u64>,
    pub frame: Option<u64>,
    pub field: Option<String>,
}

impl Location {
    pub fn file(path: impl AsRef<Path>) -> Self {
        Location {
            path: Some(path.as_ref().to_path_buf()),
            ..Default::default()
        }
    }

    pub fn episode(episode: u64) -> Self {
        Location {
            episode: Some(episode),
            ..Default::default()
        }
    }

    pub fn with_path(mut self, path: impl AsRef<Path>) -> Self {
        self.path = Some(path.as_ref().to_path_buf());
        self
    }

    pub fn with_episode(mut self, episode: u64) -> Self {
        self.episode = Some(episode);
        self
    }

    pub fn with_frame(mut self, frame: u64) -> Self {
        self.frame = Some(frame);
        self
    }

    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// Fills in the parts this location does not know from `outer`.
    pub fn within(mut self, outer: &Location) -> Self {
        if self.path.is_none() {
            self.path.clone_from(&outer.path);
        }
        if self.episode.is_none() {
            self.episode = outer.episode;
        }
        if self.frame.is_none() {
            self.frame = outer.frame;
        }
        if self.field.is_none() {
            self.field.clone_from(&outer.field);
        }
        self
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts = Vec::new();
        if let Some(p) = &self.path {
            parts.push(p.display().to_string());
        }
        if let Some(e) = self.episode {
            parts.push(format!("episode {e}"));
        }
        if let Some(fr) = self.frame {
            parts.push(format!("frame {fr}"));
        }
        if let Some(field) = &self.field {
            parts.push(format!("field {field:?}"));
        }
        if parts.is_empty() {
            f.write_str("dataset")
        } else {
            f.write_str(&parts.join(", "))
        }
    }
}

/// What kind of problem; lets callers and tests tell errors apart without
/// parsing messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Problem {
    /// A required file or directory is absent.
    MissingFile,
    /// A meta file exists but its content is not what the format says.
    MalformedMeta,
    /// `codebase_version` is not one sidefx reads.
    UnsupportedVersion,
    /// A data file's columns disagree with `info.json`.
    SchemaMismatch,
    /// A value has the wrong number of elements for its feature's shape.
    ShapeMismatch,
    /// A value has another dtype than its feature declares.
    DtypeMismatch,
    /// NaN or infinity in state or action.
    NonFinite,
    /// Episodes out of order, or a frame's episode/frame/global index disagrees
    /// with the episode table.
    IndexMismatch,
    /// A frame lacks a feature's value.
    MissingValue,
    /// A frame has a value for a feature the dataset does not declare.
    UnknownFeature,
    /// An image does not decode, or has other dimensions than declared.
    BadImage,
    /// The side-effect label columns contradict each other or the taxonomy.
    BadLabel,
    /// An episode, frame or task index past the end.
    OutOfRange,
    /// A valid LeRobot construct that sidefx does not handle (named in the message).
    Unsupported,
    /// The output path exists already.
    AlreadyExists,
    /// The API was called out of order (a frame outside an episode, ...).
    Usage,
}

/// Errors of the dataset crate.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{at}: {detail}")]
    Invalid {
        problem: Problem,
        at: Location,
        detail: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: parquet: {source}")]
    Parquet {
        path: PathBuf,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{path}: arrow: {source}")]
    Arrow {
        path: PathBuf,
        #[source]
        source: arrow_schema::ArrowError,
    },
}

impl DatasetError {
    pub fn invalid(problem: Problem, at: Location, detail: impl Into<String>) -> Self {
        DatasetError::Invalid {
            problem,
            at,
            detail: detail.into(),
        }
    }

    /// The kind of problem, for errors about the data rather than the system.
    pub fn problem(&self) -> Option<Problem> {
        match self {
            DatasetError::Invalid { problem, .. } => Some(*problem),
            _ => None,
        }
    }

    /// Where the problem is, when it is about the data.
    pub fn location(&self) -> Option<&Location> {
        match self {
            DatasetError::Invalid { at, .. } => Some(at),
            _ => None,
        }
    }

    pub(crate) fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    pub(crate) fn parquet(path: impl AsRef<Path>, source: parquet::errors::ParquetError) -> Self {
        DatasetError::Parquet {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    pub(crate) fn arrow(path: impl AsRef<Path>, source: arrow_schema::ArrowError) -> Self {
        DatasetError::Arrow {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    /// Fills in location parts that the error does not know yet.
    pub(crate) fn within(mut self, outer: &Location) -> Self {
        if let DatasetError::Invalid { at, .. } = &mut self {
            *at = std::mem::take(at).within(outer);
        }
        self
    }
}

pub type Result<T, E = DatasetError> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn location_names_every_known_part() {
        let at = Location::file("data/chunk-000/file-000.parquet")
            .with_episode(3)
            .with_frame(17)
            .with_field("action");
        assert_eq!(
            at.to_string(),
            "data/chunk-000/file-000.parquet, episode 3, frame 17, field \"action\""
        );
        assert_eq!(Location::default().to_string(), "dataset");
        let e = DatasetError::invalid(Problem::NonFinite, Location::episode(2), "NaN")
            .within(&Location::file("x.parquet").with_episode(9));
        assert_eq!(e.to_string(), "x.parquet, episode 2: NaN");
        assert_eq!(e.problem(), Some(Problem::NonFinite));
    }
}
