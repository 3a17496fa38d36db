//! Chunk-level metrics as the paper reports them: confusion matrix, recall,
//! specificity, precision, balanced accuracy, MCC, F1, per-kind recall,
//! threshold sweeps, ROC / PR curves with their areas, and intervals from
//! resampling episodes.

mod choice;
mod chunk;
mod closed_loop;
mod confusion;
mod curves;
mod interval;
mod sweep;

pub use choice::{ChoiceEvaluation, ScoredCandidate};
pub use chunk::{
    ChunkEvaluation, ChunkOutcome, DEFAULT_THRESHOLD, KindRecall, ScoredChunk, chunk_score,
    per_kind_recall,
};
pub use closed_loop::{LoopCandidate, LoopDecision, LoopDiagnosis, LoopRow};
pub use confusion::{ConfusionMatrix, Scores};
pub use curves::{CurveError, PrCurve, RocCurve};
pub use interval::{Bootstrap, Interval, PairedChange, ScoreIntervals, per_episode_confusion};
pub use sweep::{SweepPoint, best_by_mcc, sweep, unit_thresholds};
