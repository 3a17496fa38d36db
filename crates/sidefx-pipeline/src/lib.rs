//! The demo pipeline, closed-loop rollouts, and a critic run's report.
//!
//! [`demo::run`] simulates a labeled dataset, trains the flow critic, the
//! scene-only critic, the baselines' policy and FAIL-Detect, judges them
//! all on the same held-out episodes and has the report drawn; each stage
//! records the configuration it ran with ([`stage`]) so a re-run redoes only
//! what changed. [`run_report::write_run`] judges one critic run and draws
//! its report. The pictures and pages themselves come from `sidefx-draw`.

pub mod aggregate;
pub mod collect;
pub mod compare;
pub mod demo;
pub mod gate_bench;
pub mod proposer;
pub mod rollout;
pub mod run_report;
pub mod stage;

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
    #[error(transparent)]
    Draw(#[from] sidefx_draw::DrawError),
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
