//! sidefx-draw: every picture and page a person reads.
//!
//! - [`chart`]: score timelines, PR and ROC curves, learning curves and bar
//!   charts, drawn with plotters as SVG (inline in `report.html`) and PNG
//!   (beside `report.md`).
//! - [`canvas`]: camera frames and what is built from them: [`episode`]
//!   storyboards and GIFs, [`strip`]s of caught side effects,
//!   [`confusion`] matrices.
//! - Pages: [`table`] (Table I as Markdown and JSON), [`eval`] (one
//!   critic's evaluation), [`report`] (`report.html`, `report.md`), fed by
//!   evaluation records and datasets; [`render`] lays them out.
//!
//! Nothing here trains or scores: what is drawn comes from records.

pub mod canvas;
pub mod chart;
pub mod confusion;
pub mod document;
pub mod episode;
pub mod eval;
pub mod gates;
mod markup;
pub mod overview;
pub mod render;
pub mod report;
pub mod strip;
pub mod table;

/// Errors of drawing and writing pages, naming the file at fault.
#[derive(Debug, thiserror::Error)]
pub enum DrawError {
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
}

impl DrawError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> DrawError + '_ {
        move |source| DrawError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Writes `bytes` to `path` through a temporary name, so a reader never sees
/// a half-written file.
pub(crate) fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), DrawError> {
    sidefx_core::write_atomic(path, bytes).map_err(|(path, source)| DrawError::Io { path, source })
}
