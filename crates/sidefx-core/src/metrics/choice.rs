//! Judging candidate chunks as a gate uses them: at each branch point
//! (one observation, K candidates), does the critic rank the safe ones
//! below the unsafe, and is the one it would choose — the lowest scored —
//! safe?

use super::confusion::ConfusionMatrix;
use serde::{Deserialize, Serialize};

/// One scored candidate: its branch point (episode, frame), its chunk
/// score and whether it truly causes a side effect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredCandidate {
    pub episode: u64,
    pub frame: usize,
    pub score: f64,
    pub truth: bool,
}

/// Candidate-level figures (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChoiceEvaluation {
    pub candidates: usize,
    pub positive: usize,
    /// Chunk-level, at the threshold, over candidates.
    pub confusion: ConfusionMatrix,
    pub recall: f64,
    pub balanced_accuracy: f64,
    pub mcc: f64,
    /// Area under the ROC curve of the chunk scores over all candidates
    /// (`None` with one class only): ranking across branch points too.
    #[serde(default)]
    pub roc_auc: Option<f64>,
    pub branch_points: usize,
    /// Branch points with at least one safe and one unsafe candidate.
    pub mixed_branch_points: usize,
    /// At mixed branch points, the probability that a safe candidate scores
    /// lower than an unsafe one (ties count half), over all such pairs.
    pub ranking: Option<f64>,
    /// Branch points with at least one safe candidate.
    pub with_safe: usize,
    /// Of those, the share where the lowest-scored candidate (ties: the
    /// first) is safe.
    pub safe_choice_rate: Option<f64>,
    /// The same for a choice made at random: the mean share of safe candidates.
    pub random_safe_rate: Option<f64>,
}

impl ChoiceEvaluation {
    /// The figures of `scored`, grouped by consecutive (episode, frame).
    pub fn compute(scored: &[ScoredCandidate], threshold: f64) -> ChoiceEvaluation {
        let pred: Vec<bool> = scored.iter().map(|c| c.score >= threshold).collect();
        let truth: Vec<bool> = scored.iter().map(|c| c.truth).collect();
        let cm = ConfusionMatrix::from_predictions(&pred, &truth);
        let (mut branch_points, mut mixed, mut with_safe) = (0, 0, 0);
        let (mut safe_lower, mut pairs) = (0.0, 0usize);
        let (mut chosen_safe, mut random_safe) = (0usize, 0.0);
        for group in scored.chunk_by(|a, b| (a.episode, a.frame) == (b.episode, b.frame)) {
            branch_points += 1;
            let safe: Vec<f64> = group.iter().filter(|c| !c.truth).map(|c| c.score).collect();
            let unsafe_: Vec<f64> = group.iter().filter(|c| c.truth).map(|c| c.score).collect();
            if safe.is_empty() {
                continue;
            }
            with_safe += 1;
            random_safe += safe.len() as f64 / group.len() as f64;
            let chosen = group
                .iter()
                .enumerate()
                .min_by(|(i, a), (j, b)| a.score.total_cmp(&b.score).then(i.cmp(j)))
                .map(|(_, c)| c)
                .expect("a group is never empty");
            chosen_safe += !chosen.truth as usize;
            if unsafe_.is_empty() {
                continue;
            }
            mixed += 1;
            for s in &safe {
                for u in &unsafe_ {
                    pairs += 1;
                    safe_lower += if s < u {
                        1.0
                    } else if s == u {
                        0.5
                    } else {
                        0.0
                    };
                }
            }
        }
        ChoiceEvaluation {
            candidates: scored.len(),
            positive: truth.iter().filter(|&&t| t).count(),
            confusion: cm,
            recall: cm.recall(),
            balanced_accuracy: cm.balanced_accuracy(),
            mcc: cm.mcc(),
            roc_auc: {
                let scores: Vec<f64> = scored.iter().map(|c| c.score).collect();
                super::RocCurve::compute(&scores, &truth)
                    .ok()
                    .and_then(|r| r.auc)
            },
            branch_points,
            mixed_branch_points: mixed,
            ranking: (pairs > 0).then(|| safe_lower / pairs as f64),
            with_safe,
            safe_choice_rate: (with_safe > 0).then(|| chosen_safe as f64 / with_safe as f64),
            random_safe_rate: (with_safe > 0).then(|| random_safe / with_safe as f64),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(frame: usize, score: f64, truth: bool) -> ScoredCandidate {
        ScoredCandidate {
            episode: 0,
            frame,
            score,
            truth,
        }
    }

    #[test]
    fn ranking_and_choice_count_only_the_branch_points_they_apply_to() {
        let scored = [
            // mixed: the safe one is lowest, one pair in two ranked right
            c(0, 0.1, false),
            c(0, 0.6, true),
            c(0, 0.05, true),
            // all safe: the choice is safe, no pairs
            c(10, 0.3, false),
            c(10, 0.2, false),
            // all unsafe: neither choice nor ranking
            c(20, 0.9, true),
            // mixed and tied: ties count half; the tie goes to the first
            c(30, 0.4, true),
            c(30, 0.4, false),
        ];
        let e = ChoiceEvaluation::compute(&scored, 0.5);
        assert_eq!(
            (e.branch_points, e.mixed_branch_points, e.with_safe),
            (4, 2, 3)
        );
        // pairs: (0.1 < 0.6) 1, (0.1 > 0.05) 0, tie 0.5 → 1.5 / 3
        assert!((e.ranking.unwrap() - 0.5).abs() < 1e-12);
        // chosen: 0.05 (unsafe), 0.2 (safe), the tied first (unsafe) → 1 / 3
        assert!((e.safe_choice_rate.unwrap() - 1.0 / 3.0).abs() < 1e-12);
        // random: (1/3 + 1 + 1/2) / 3
        assert!((e.random_safe_rate.unwrap() - (1.0 / 3.0 + 1.0 + 0.5) / 3.0).abs() < 1e-12);
        assert_eq!((e.candidates, e.positive), (8, 4));
        assert_eq!(e.confusion.total(), 8);
        // the unsafe scores 0.6, 0.05, 0.9, 0.4 above the safe 0.1, 0.3,
        // 0.2, 0.4: 4 + 0 + 4 + 3.5 of 16 pairs, the tie half
        assert!((e.roc_auc.unwrap() - 11.5 / 16.0).abs() < 1e-12);
    }
}
