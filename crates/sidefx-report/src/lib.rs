//! The demo pipeline and the report.
//!
//! [`demo::run`] simulates a labeled dataset, trains the flow critic, the
//! scene-only critic, the baselines' policy and FAIL-Detect, judges them
//! all on the same held-out episodes and writes the report; each stage
//! records the configuration it ran with ([`stage`]) so a re-run redoes only
//! what changed. [`report::write`] turns a finished demo folder, or a single
//! critic run, into `report.html` (self-contained) and `report.md`.

pub mod demo;
pub mod overview;
pub mod plots;
pub mod render;
pub mod report;
pub mod rollout;
pub mod stage;
pub mod strip;

#[cfg(test)]
mod tests;

pub use sidefx_baselines::burn;

/// Errors of the pipeline and the report, naming the file or stage at fault.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {problem}")]
    Invalid {
        path: std::path::PathBuf,
        problem: String,
    },
    #[error("stage {stage}: {message}")]
    Stage { stage: String, message: String },
}

impl ReportError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
        move |source| ReportError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn stage(stage: &str, e: impl std::fmt::Display) -> ReportError {
        ReportError::Stage {
            stage: stage.to_string(),
            message: e.to_string(),
        }
    }
}

/// Writes `bytes` to `path` through a temporary name, so a reader never sees
/// a half-written file.
pub(crate) fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), ReportError> {
    sidefx_core::write_atomic(path, bytes)
        .map_err(|(path, source)| ReportError::Io { path, source })
}
