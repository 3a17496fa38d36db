//! What the dataset holds, for the report: sizes and label statistics from
//! the dataset itself, and task success from the simulator's sidecar when
//! the dataset was simulated.

use crate::DrawError;
use serde::{Deserialize, Serialize};
use sidefx_core::WindowConfig;
use sidefx_dataset::reader::Dataset;
use sidefx_dataset::summary::{DatasetSummary, summarize};
use std::collections::BTreeMap;

/// Task success of one task of a simulated dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskSuccess {
    pub task: String,
    pub episodes: u64,
    pub successes: u64,
    pub with_side_effects: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Overview {
    pub summary: DatasetSummary,
    /// Empty when the dataset has no simulator sidecar (a robot's recording).
    pub tasks: Vec<TaskSuccess>,
}

/// The overview of `ds` with chunks of `window`.
pub fn overview(ds: &Dataset, window: WindowConfig) -> Result<Overview, DrawError> {
    let summary = summarize(ds, window, &mut |_| {}).map_err(|e| DrawError::Invalid {
        path: ds.root().to_path_buf(),
        problem: e.to_string(),
    })?;
    Ok(Overview {
        summary,
        tasks: task_success(ds)?,
    })
}

/// Per task: episodes, successes and episodes with a labeled side effect,
/// from `meta/sidefx_sim.jsonl`.
fn task_success(ds: &Dataset) -> Result<Vec<TaskSuccess>, DrawError> {
    let path = ds.root().join(sidefx_sim::record::SIDECAR);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(DrawError::io(&path)(e)),
    };
    let mut by: BTreeMap<String, TaskSuccess> = BTreeMap::new();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| DrawError::Invalid {
            path: path.clone(),
            problem: format!("line {}: {e}", n + 1),
        })?;
        let task = v["task"].as_str().ok_or_else(|| DrawError::Invalid {
            path: path.clone(),
            problem: format!("line {}: no \"task\"", n + 1),
        })?;
        let t = by.entry(task.to_string()).or_insert_with(|| TaskSuccess {
            task: task.to_string(),
            episodes: 0,
            successes: 0,
            with_side_effects: 0,
        });
        t.episodes += 1;
        t.successes += u64::from(v["success"].as_bool().unwrap_or(false));
        t.with_side_effects += u64::from(v["positive_frames"].as_u64().unwrap_or(0) > 0);
    }
    Ok(by.into_values().collect())
}
