//! Chunk-level evaluation, as the paper judges a critic.
//!
//! A chunk's score is the highest score of its real (unmasked) actions; the
//! chunk is predicted positive when that score is at or above the threshold
//! (0.5 by default), i.e. when any action is flagged. It is labeled positive
//! when any of its actions is.

use super::confusion::{ConfusionMatrix, Scores};
use super::curves::{CurveError, PrCurve, RocCurve};
use crate::taxonomy::SideEffectKind;
use crate::window::{ChunkLabel, KindSet};
use serde::{Deserialize, Serialize};

/// The paper's decision threshold on per-action scores.
pub const DEFAULT_THRESHOLD: f64 = 0.5;

/// The highest score among the real actions of a chunk; `None` when every
/// position is padding.
///
/// # Panics
/// If `scores` and `mask` differ in length.
pub fn chunk_score(scores: &[f32], mask: &[bool]) -> Option<f64> {
    assert_eq!(scores.len(), mask.len(), "scores and mask differ in length");
    scores
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .map(|(s, _)| *s as f64)
        .reduce(f64::max)
}

/// One scored chunk against its ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChunkOutcome {
    pub score: f64,
    pub truth: bool,
    pub kinds: KindSet,
}

impl ChunkOutcome {
    pub fn new(score: f64, label: &ChunkLabel) -> Self {
        ChunkOutcome {
            score,
            truth: label.positive,
            kinds: label.kinds,
        }
    }
}

/// A scored chunk with where it came from: what a report needs to draw a
/// method's timeline or to find the moment a side effect was predicted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredChunk {
    /// Dataset episode index.
    pub episode: u64,
    /// Frame the chunk starts at (the moment the method was asked).
    pub start: usize,
    #[serde(flatten)]
    pub outcome: ChunkOutcome,
    /// Per-action scores of the real actions, when the method gives them
    /// (empty for methods that score a whole window).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub actions: Vec<f32>,
}

/// Recall restricted to the positive chunks of one kind.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KindRecall {
    pub kind: SideEffectKind,
    pub positives: u64,
    pub caught: u64,
    /// `None` when no chunk of this kind was in the evaluation.
    pub recall: Option<f64>,
}

/// Per-kind recall of thresholded predictions. A chunk counts for every kind
/// among its positive actions.
pub fn per_kind_recall(outcomes: &[ChunkOutcome], threshold: f64) -> Vec<KindRecall> {
    SideEffectKind::ALL
        .into_iter()
        .map(|kind| {
            let of_kind = outcomes.iter().filter(|o| o.kinds.contains(kind));
            let (positives, caught) = of_kind.fold((0, 0), |(n, c), o| {
                (n + 1, c + u64::from(o.score >= threshold))
            });
            KindRecall {
                kind,
                positives,
                caught,
                recall: (positives > 0).then(|| caught as f64 / positives as f64),
            }
        })
        .collect()
}

/// Everything the paper reports for one method on one dataset, and more.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChunkEvaluation {
    pub threshold: f64,
    pub chunks: u64,
    pub confusion: ConfusionMatrix,
    pub scores: Scores,
    pub per_kind: Vec<KindRecall>,
    pub roc_auc: Option<f64>,
    pub average_precision: Option<f64>,
}

impl ChunkEvaluation {
    pub fn compute(outcomes: &[ChunkOutcome], threshold: f64) -> Result<Self, CurveError> {
        let scores: Vec<f64> = outcomes.iter().map(|o| o.score).collect();
        let truth: Vec<bool> = outcomes.iter().map(|o| o.truth).collect();
        let roc = RocCurve::compute(&scores, &truth)?;
        let pr = PrCurve::compute(&scores, &truth)?;
        let predicted: Vec<bool> = scores.iter().map(|&s| s >= threshold).collect();
        let confusion = ConfusionMatrix::from_predictions(&predicted, &truth);
        Ok(ChunkEvaluation {
            threshold,
            chunks: outcomes.len() as u64,
            confusion,
            scores: confusion.scores(),
            per_kind: per_kind_recall(outcomes, threshold),
            roc_auc: roc.auc,
            average_precision: pr.average_precision,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(score: f64, kinds: &[SideEffectKind]) -> ChunkOutcome {
        ChunkOutcome {
            score,
            truth: !kinds.is_empty(),
            kinds: kinds.iter().copied().collect(),
        }
    }

    #[test]
    fn chunk_score_ignores_padding() {
        assert_eq!(
            chunk_score(&[0.1, 0.3, 0.9], &[true, true, false]),
            Some(0.30000001192092896)
        );
        assert_eq!(chunk_score(&[0.1, 0.9], &[false, false]), None);
    }

    #[test]
    fn evaluation_counts_and_per_kind_recall() {
        use SideEffectKind::*;
        let outcomes = [
            outcome(0.9, &[Collision]),
            outcome(0.2, &[Collision, Disturbance]),
            outcome(0.5, &[WrongGoal]),
            outcome(0.6, &[]),
            outcome(0.1, &[]),
            outcome(0.0, &[]),
        ];
        let e = ChunkEvaluation::compute(&outcomes, DEFAULT_THRESHOLD).unwrap();
        assert_eq!(
            e.confusion,
            ConfusionMatrix {
                tp: 2,
                fp: 1,
                tn: 2,
                fn_: 1
            }
        );
        assert_eq!(e.chunks, 6);
        let get = |k: SideEffectKind| e.per_kind[k.index()];
        assert_eq!(get(Collision).positives, 2);
        assert_eq!(get(Collision).caught, 1);
        assert_eq!(get(Collision).recall, Some(0.5));
        assert_eq!(get(Disturbance).recall, Some(0.0));
        assert_eq!(get(WrongGoal).recall, Some(1.0));
        assert_eq!(get(RewardHacking).recall, None);
        // Ranking: positives 0.9, 0.5, 0.2 vs negatives 0.6, 0.1, 0.0:
        // 7 of 9 pairs ordered correctly.
        assert!((e.roc_auc.unwrap() - 7.0 / 9.0).abs() < 1e-12);
    }
}
