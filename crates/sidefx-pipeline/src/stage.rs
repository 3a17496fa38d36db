//! Stage reuse. A finished stage leaves a record (`stages/NAME.json` in the
//! output folder) with the key it was made with: its own configuration and its inputs' keys, as
//! text. A later run whose key is the same reuses the folder; any other key,
//! a missing record or `--fresh` reruns it. The record is removed before a
//! stage starts and written after its outputs, so an interrupted stage never
//! reads as finished.

use crate::{ReportError, write_atomic};
use serde::{Deserialize, Serialize};
use sidefx_core::Progress;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The folder of stage records under a pipeline's output folder.
pub const STAGES: &str = "stages";

/// Tells a person which stage a pipeline is at; training and scoring
/// progress arrive through [`Progress`].
pub trait StageObserver: Progress {
    /// A stage starts (`reused`: its finished outputs are kept).
    fn stage(&self, _name: &str, _reused: bool) {}
    /// A stage ended after `seconds`.
    fn stage_done(&self, _name: &str, _seconds: f64) {}
}

/// How one stage went.
#[derive(Debug, Clone, Serialize)]
pub struct StageOutcome {
    pub stage: String,
    pub reused: bool,
    /// This run's time, or the recorded time of the reused stage.
    pub seconds: f64,
}

/// Runs the stages of one output folder, skipping finished ones.
pub(crate) struct Runner<'a> {
    pub out: &'a Path,
    pub fresh: bool,
    pub obs: &'a dyn StageObserver,
    pub stages: Vec<StageOutcome>,
}

impl Runner<'_> {
    /// Runs `work` unless the stage finished with `key` and its `outputs`
    /// are all still there.
    pub fn stage(
        &mut self,
        name: &str,
        key: &str,
        outputs: &[PathBuf],
        work: impl FnOnce() -> Result<(), ReportError>,
    ) -> Result<(), ReportError> {
        let record = self.out.join(STAGES).join(format!("{name}.json"));
        if !self.fresh && reusable(&record, key) && outputs.iter().all(|p| p.exists()) {
            let seconds = finished(&record).map_or(0.0, |r| r.seconds);
            self.obs.stage(name, true);
            self.stages.push(StageOutcome {
                stage: name.into(),
                reused: true,
                seconds,
            });
            return Ok(());
        }
        self.obs.stage(name, false);
        invalidate(&record)?;
        let started = Instant::now();
        work()?;
        let seconds = started.elapsed().as_secs_f64();
        mark_finished(&record, name, key, seconds)?;
        self.obs.stage_done(name, seconds);
        self.stages.push(StageOutcome {
            stage: name.into(),
            reused: false,
            seconds,
        });
        Ok(())
    }
}

/// Names the stage in a library error.
pub(crate) fn failed<E: std::fmt::Display>(stage: &str) -> impl FnOnce(E) -> ReportError + '_ {
    move |e| ReportError::stage(stage, e)
}

/// Empties a stage folder before the stage writes it again.
pub(crate) fn fresh_dir(dir: &Path) -> Result<(), ReportError> {
    match std::fs::remove_dir_all(dir) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(ReportError::io(dir)(e)),
        _ => std::fs::create_dir_all(dir).map_err(ReportError::io(dir)),
    }
}

/// What a finished stage recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    pub stage: String,
    /// The program version and the configuration, as text.
    pub key: String,
    pub seconds: f64,
}

/// A key from a stage's configuration parts and its inputs' keys. Debug text
/// names every field, so any changed setting changes the key.
pub fn key(parts: &[&dyn Debug]) -> String {
    let mut k = format!("sidefx {}", env!("CARGO_PKG_VERSION"));
    for p in parts {
        k.push('\n');
        k.push_str(&format!("{p:?}"));
    }
    k
}

/// The record at `record`, if the stage finished.
pub fn finished(record: &Path) -> Option<StageRecord> {
    let bytes = std::fs::read(record).ok()?;
    serde_json::from_slice(&bytes).ok()
}

/// Whether `record` says its stage finished with `key`.
pub fn reusable(record: &Path, key: &str) -> bool {
    finished(record).is_some_and(|r| r.key == key)
}

/// Forgets that a stage finished (before its outputs are rewritten).
pub fn invalidate(record: &Path) -> Result<(), ReportError> {
    match std::fs::remove_file(record) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(ReportError::io(record)(e)),
        _ => Ok(()),
    }
}

/// Records that `stage` finished with `key`.
pub fn mark_finished(
    record: &Path,
    stage: &str,
    key: &str,
    seconds: f64,
) -> Result<(), ReportError> {
    if let Some(dir) = record.parent() {
        std::fs::create_dir_all(dir).map_err(ReportError::io(dir))?;
    }
    let r = StageRecord {
        stage: stage.to_string(),
        key: key.to_string(),
        seconds,
    };
    let bytes = serde_json::to_vec_pretty(&r).expect("a stage record serializes");
    write_atomic(record, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_is_reused_only_with_the_same_key_and_after_it_finished() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path().join("stages").join("s.json");
        let k1 = key(&[&1u32, &"a"]);
        let k2 = key(&[&2u32, &"a"]);
        assert_ne!(k1, k2);
        assert!(!reusable(&dir, &k1), "nothing ran yet");
        mark_finished(&dir, "s", &k1, 1.5).unwrap();
        assert!(reusable(&dir, &k1));
        assert!(!reusable(&dir, &k2), "another configuration reruns");
        invalidate(&dir).unwrap();
        assert!(!reusable(&dir, &k1), "an invalidated stage reruns");
        invalidate(&dir).unwrap();
    }
}
