//! What the report says, as data: the pictures (PNG for Markdown, SVG for
//! the HTML page) and the facts around them. [`crate::report`] gathers it,
//! [`crate::render`] lays it out.

use crate::chart::Chart;
use crate::overview::Overview;
use crate::strip::Caught;
use serde::{Deserialize, Serialize};
use sidefx_baselines::table::Table;
use sidefx_core::metrics::ChoiceEvaluation;
use std::path::PathBuf;

/// A picture of the report: its file under `report/` (PNG, for Markdown),
/// what it shows, and for charts the SVG that `report.html` inlines.
#[derive(Debug, Clone)]
pub struct Picture {
    pub file: String,
    pub caption: String,
    pub png: Vec<u8>,
    pub svg: Option<String>,
}

impl Picture {
    pub(crate) fn chart(file: String, caption: String, c: Chart) -> Picture {
        Picture {
            file,
            caption,
            png: c.png,
            svg: Some(c.svg),
        }
    }

    pub(crate) fn frames(file: String, caption: String, png: Vec<u8>) -> Picture {
        Picture {
            file,
            caption,
            png,
            svg: None,
        }
    }
}

/// How a critic ranks the candidate chunks of held-out branch points (the
/// evaluation folder's `candidates.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateRanking {
    pub method: String,
    pub run: PathBuf,
    pub choice: ChoiceEvaluation,
}

/// One Table I row's pictures.
#[derive(Debug, Clone)]
pub struct MethodPictures {
    pub method: String,
    pub confusion: Picture,
    pub pr: Picture,
    pub roc: Picture,
}

/// Everything the report says.
#[derive(Debug, Clone)]
pub struct Report {
    pub dataset: PathBuf,
    pub overview: Overview,
    pub table: Table,
    /// Table I's figures as bars.
    pub bars: Option<Picture>,
    /// Per Table I row: its confusion matrix, PR and ROC curves.
    pub methods: Vec<MethodPictures>,
    /// Training loss and validation figure of each critic run, and the
    /// held-out learning curve when the evaluation kept one.
    pub learning: Vec<Picture>,
    /// A critic's choice among held-out candidate chunks, when evaluated.
    pub candidates: Option<CandidateRanking>,
    /// The closed-loop gate benchmark and its chart, when it ran.
    pub gates: Option<(crate::gates::GateBenchReport, Picture)>,
    pub timelines: Vec<Picture>,
    /// The method whose catches are shown, and the catches.
    pub caught_by: Option<String>,
    pub caught: Vec<(Caught, Picture)>,
}
