//! Every method's scored chunks, kept beside Table I so the report can draw
//! curves and timelines without scoring again.

use crate::{ReportError, write_atomic};
use serde::{Deserialize, Serialize};
use sidefx_baselines::table::Table;
use sidefx_core::metrics::ScoredChunk;
use std::path::Path;

pub const SCORES_FILE: &str = "scores.json";

/// One method's chunks on one dataset section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodScores {
    pub section: String,
    pub method: String,
    pub chunks: Vec<ScoredChunk>,
}

/// The chunks of every row of `t`.
pub fn of_table(t: &Table) -> Vec<MethodScores> {
    t.sections
        .iter()
        .flat_map(|s| {
            s.rows.iter().map(|r| MethodScores {
                section: s.name.clone(),
                method: r.method.clone(),
                chunks: r.chunks.clone(),
            })
        })
        .collect()
}

/// Puts saved chunks back into the rows of a table read from `table.json`;
/// every row must find its own.
pub fn attach(t: &mut Table, scores: Vec<MethodScores>, file: &Path) -> Result<(), ReportError> {
    let mut scores = scores;
    for s in &mut t.sections {
        for r in &mut s.rows {
            let i = scores
                .iter()
                .position(|m| m.section == s.name && m.method == r.method)
                .ok_or_else(|| ReportError::Invalid {
                    path: file.to_path_buf(),
                    problem: format!("no scores for {} on {}", r.method, s.name),
                })?;
            r.chunks = scores.swap_remove(i).chunks;
        }
    }
    Ok(())
}

pub fn save(scores: &[MethodScores], path: &Path) -> Result<(), ReportError> {
    let bytes = serde_json::to_vec(scores).expect("scores serialize");
    write_atomic(path, &bytes)
}

pub fn load(path: &Path) -> Result<Vec<MethodScores>, ReportError> {
    let bytes = std::fs::read(path).map_err(ReportError::io(path))?;
    serde_json::from_slice(&bytes).map_err(|e| ReportError::Invalid {
        path: path.to_path_buf(),
        problem: format!("not a list of method scores: {e}"),
    })
}
