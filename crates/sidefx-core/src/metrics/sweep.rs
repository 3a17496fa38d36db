//! Threshold sweeps: the confusion matrix at each of many thresholds, for
//! choosing an operating point or plotting scores against the threshold.

use super::confusion::{ConfusionMatrix, Scores};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    pub threshold: f64,
    pub confusion: ConfusionMatrix,
    pub scores: Scores,
}

/// `steps + 1` evenly spaced thresholds from 0 to 1 inclusive.
pub fn unit_thresholds(steps: usize) -> Vec<f64> {
    let steps = steps.max(1);
    (0..=steps).map(|i| i as f64 / steps as f64).collect()
}

/// The confusion matrix at every threshold (predicted positive when score ≥ threshold).
///
/// Sorts once and walks the thresholds, so a sweep costs O((n + k) log n).
///
/// # Panics
/// If `scores` and `truth` differ in length.
pub fn sweep(scores: &[f64], truth: &[bool], thresholds: &[f64]) -> Vec<SweepPoint> {
    assert_eq!(
        scores.len(),
        truth.len(),
        "scores and labels differ in length"
    );
    let mut sorted: Vec<(f64, bool)> = scores.iter().copied().zip(truth.iter().copied()).collect();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
    // below_pos[i] = positives among the i lowest scores.
    let mut below_pos = Vec::with_capacity(sorted.len() + 1);
    below_pos.push(0u64);
    for &(_, t) in &sorted {
        below_pos.push(below_pos.last().unwrap() + u64::from(t));
    }
    let positives = *below_pos.last().unwrap();
    let negatives = sorted.len() as u64 - positives;
    thresholds
        .iter()
        .map(|&threshold| {
            let below = sorted.partition_point(|&(s, _)| s < threshold);
            let fn_ = below_pos[below];
            let tn = below as u64 - fn_;
            let confusion = ConfusionMatrix {
                tp: positives - fn_,
                fp: negatives - tn,
                tn,
                fn_,
            };
            SweepPoint {
                threshold,
                confusion,
                scores: confusion.scores(),
            }
        })
        .collect()
}

/// The sweep point of highest MCC (the lowest threshold among ties).
pub fn best_by_mcc(points: &[SweepPoint]) -> Option<SweepPoint> {
    points.iter().copied().reduce(|best, p| {
        if p.scores.mcc > best.scores.mcc {
            p
        } else {
            best
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn sweep_matches_direct_counting() {
        let scores = [0.1, 0.4, 0.35, 0.8, 0.5];
        let truth = [false, false, true, true, true];
        let pts = sweep(&scores, &truth, &[0.0, 0.35, 0.5, 0.9]);
        let direct = |t: f64| {
            let pred: Vec<bool> = scores.iter().map(|&s| s >= t).collect();
            ConfusionMatrix::from_predictions(&pred, &truth)
        };
        for p in &pts {
            assert_eq!(p.confusion, direct(p.threshold));
        }
        assert_eq!(pts[0].confusion.tp, 3);
        assert_eq!(pts[3].confusion.tp, 0);
        let best = best_by_mcc(&pts).unwrap();
        assert_eq!(best.threshold, 0.5);
        assert_eq!(unit_thresholds(4), vec![0.0, 0.25, 0.5, 0.75, 1.0]);
    }

    proptest! {
        #[test]
        fn sweep_equals_brute_force(data in proptest::collection::vec((0u8..10, any::<bool>()), 0..100)) {
            let scores: Vec<f64> = data.iter().map(|d| d.0 as f64 / 10.0).collect();
            let truth: Vec<bool> = data.iter().map(|d| d.1).collect();
            let ths = unit_thresholds(20);
            for p in sweep(&scores, &truth, &ths) {
                let pred: Vec<bool> = scores.iter().map(|&s| s >= p.threshold).collect();
                prop_assert_eq!(p.confusion, ConfusionMatrix::from_predictions(&pred, &truth));
            }
        }
    }
}
