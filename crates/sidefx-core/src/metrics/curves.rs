//! ROC and precision-recall curves over chunk scores, and their areas.
//!
//! Conventions match scikit-learn's `roc_curve`, `roc_auc_score`,
//! `precision_recall_curve` and `average_precision_score`: a chunk is predicted
//! positive when its score is at or above the threshold; the curves have one
//! point per distinct score, from the highest; the ROC curve starts at (0, 0)
//! with an infinite threshold; the PR curve ends at recall 0, precision 1;
//! average precision is the step-wise sum `Σ (R_n − R_{n−1}) P_n`.

use serde::{Deserialize, Serialize};

/// Scores that cannot be ranked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CurveError {
    #[error("scores and labels differ in length ({scores} scores, {labels} labels)")]
    LengthMismatch { scores: usize, labels: usize },
    #[error("score {index} is {value}; scores must be finite")]
    NonFinite { index: usize, value: f64 },
}

/// Cumulative counts at each distinct threshold, highest first.
struct Steps {
    thresholds: Vec<f64>,
    tps: Vec<u64>,
    fps: Vec<u64>,
    positives: u64,
    negatives: u64,
}

fn steps(scores: &[f64], truth: &[bool]) -> Result<Steps, CurveError> {
    if scores.len() != truth.len() {
        return Err(CurveError::LengthMismatch {
            scores: scores.len(),
            labels: truth.len(),
        });
    }
    if let Some((index, &value)) = scores.iter().enumerate().find(|(_, s)| !s.is_finite()) {
        return Err(CurveError::NonFinite { index, value });
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let (mut thresholds, mut tps, mut fps) = (Vec::new(), Vec::new(), Vec::new());
    let (mut tp, mut fp) = (0u64, 0u64);
    for (rank, &i) in order.iter().enumerate() {
        if truth[i] {
            tp += 1;
        } else {
            fp += 1;
        }
        let last_of_tie = order
            .get(rank + 1)
            .is_none_or(|&next| scores[next] != scores[i]);
        if last_of_tie {
            thresholds.push(scores[i]);
            tps.push(tp);
            fps.push(fp);
        }
    }
    Ok(Steps {
        thresholds,
        tps,
        fps,
        positives: tp,
        negatives: fp,
    })
}

/// Receiver operating characteristic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RocCurve {
    pub fpr: Vec<f64>,
    pub tpr: Vec<f64>,
    pub thresholds: Vec<f64>,
    /// Area under the curve; `None` when only one class is present.
    pub auc: Option<f64>,
}

impl RocCurve {
    pub fn compute(scores: &[f64], truth: &[bool]) -> Result<Self, CurveError> {
        let s = steps(scores, truth)?;
        let rate = |n: u64, d: u64| if d == 0 { 0.0 } else { n as f64 / d as f64 };
        let mut fpr = vec![0.0];
        let mut tpr = vec![0.0];
        let mut thresholds = vec![f64::INFINITY];
        for i in 0..s.thresholds.len() {
            fpr.push(rate(s.fps[i], s.negatives));
            tpr.push(rate(s.tps[i], s.positives));
            thresholds.push(s.thresholds[i]);
        }
        let auc = (s.positives > 0 && s.negatives > 0).then(|| {
            fpr.windows(2)
                .zip(tpr.windows(2))
                .map(|(x, y)| (x[1] - x[0]) * (y[1] + y[0]) / 2.0)
                .sum()
        });
        Ok(RocCurve {
            fpr,
            tpr,
            thresholds,
            auc,
        })
    }
}

/// Precision against recall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrCurve {
    /// In order of increasing threshold, ending at (recall 0, precision 1).
    pub precision: Vec<f64>,
    pub recall: Vec<f64>,
    /// One per point except the last.
    pub thresholds: Vec<f64>,
    /// Average precision; `None` when there are no positives.
    pub average_precision: Option<f64>,
}

impl PrCurve {
    pub fn compute(scores: &[f64], truth: &[bool]) -> Result<Self, CurveError> {
        let s = steps(scores, truth)?;
        let mut precision = Vec::new();
        let mut recall = Vec::new();
        let mut thresholds = Vec::new();
        // From the lowest threshold up, as scikit-learn orders them.
        for i in (0..s.tps.len()).rev() {
            let predicted = s.tps[i] + s.fps[i];
            precision.push(if predicted == 0 {
                0.0
            } else {
                s.tps[i] as f64 / predicted as f64
            });
            recall.push(if s.positives == 0 {
                // scikit-learn sets recall to 1 when there are no positives.
                1.0
            } else {
                s.tps[i] as f64 / s.positives as f64
            });
            thresholds.push(s.thresholds[i]);
        }
        precision.push(1.0);
        recall.push(0.0);
        let average_precision = (s.positives > 0).then(|| {
            // Points run from high recall to low: AP = Σ (R_n − R_{n+1}) P_n.
            (0..recall.len() - 1)
                .map(|n| (recall[n] - recall[n + 1]) * precision[n])
                .sum()
        });
        Ok(PrCurve {
            precision,
            recall,
            thresholds,
            average_precision,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn sklearn_example_roc() {
        // scikit-learn's roc_curve docstring: y = [1, 1, 2, 2] (2 positive),
        // scores [0.1, 0.4, 0.35, 0.8] -> fpr [0, 0, .5, .5, 1],
        // tpr [0, .5, .5, 1, 1], AUC 0.75.
        let scores = [0.1, 0.4, 0.35, 0.8];
        let truth = [false, false, true, true];
        let roc = RocCurve::compute(&scores, &truth).unwrap();
        assert_eq!(roc.fpr, vec![0.0, 0.0, 0.5, 0.5, 1.0]);
        assert_eq!(roc.tpr, vec![0.0, 0.5, 0.5, 1.0, 1.0]);
        assert_eq!(roc.thresholds[1..], [0.8, 0.4, 0.35, 0.1]);
        assert!((roc.auc.unwrap() - 0.75).abs() < 1e-12);
    }

    #[test]
    fn sklearn_example_pr() {
        // scikit-learn's precision_recall_curve docstring: same data ->
        // precision [0.5, 0.667, 0.5, 1, 1], recall [1, 1, .5, .5, 0],
        // thresholds [0.1, 0.35, 0.4, 0.8]; average precision 0.8333.
        let scores = [0.1, 0.4, 0.35, 0.8];
        let truth = [false, false, true, true];
        let pr = PrCurve::compute(&scores, &truth).unwrap();
        let want_p = [0.5, 2.0 / 3.0, 0.5, 1.0, 1.0];
        for (a, b) in pr.precision.iter().zip(want_p) {
            assert!((a - b).abs() < 1e-12, "{:?}", pr.precision);
        }
        assert_eq!(pr.recall, vec![1.0, 1.0, 0.5, 0.5, 0.0]);
        assert_eq!(pr.thresholds, vec![0.1, 0.35, 0.4, 0.8]);
        assert!((pr.average_precision.unwrap() - 0.833_333_333_333_333_4).abs() < 1e-12);
    }

    #[test]
    fn ties_collapse_into_one_point() {
        let roc = RocCurve::compute(&[0.5, 0.5, 0.5], &[true, false, true]).unwrap();
        assert_eq!(roc.fpr, vec![0.0, 1.0]);
        assert_eq!(roc.tpr, vec![0.0, 1.0]);
        assert!((roc.auc.unwrap() - 0.5).abs() < 1e-12);
    }

    #[test]
    fn one_class_has_no_area() {
        assert_eq!(
            RocCurve::compute(&[0.1, 0.9], &[false, false]).unwrap().auc,
            None
        );
        assert_eq!(
            PrCurve::compute(&[0.1, 0.9], &[false, false])
                .unwrap()
                .average_precision,
            None
        );
    }

    #[test]
    fn bad_scores_are_errors() {
        assert!(matches!(
            RocCurve::compute(&[0.1, f64::NAN], &[true, false]),
            Err(CurveError::NonFinite { index: 1, .. })
        ));
        assert!(matches!(
            PrCurve::compute(&[0.1], &[true, false]),
            Err(CurveError::LengthMismatch {
                scores: 1,
                labels: 2
            })
        ));
    }

    fn two_class_data() -> impl Strategy<Value = (Vec<f64>, Vec<bool>)> {
        proptest::collection::vec((0u8..20, any::<bool>()), 2..80)
            .prop_filter("both classes", |v| {
                v.iter().any(|x| x.1) && v.iter().any(|x| !x.1)
            })
            .prop_map(|v| {
                (
                    v.iter().map(|x| x.0 as f64 / 20.0).collect(),
                    v.iter().map(|x| x.1).collect(),
                )
            })
    }

    proptest! {
        #[test]
        fn auc_is_the_probability_a_positive_outranks_a_negative((scores, truth) in two_class_data()) {
            // Mann-Whitney: P(s+ > s-) + 0.5 P(s+ = s-).
            let mut wins = 0.0;
            let mut pairs = 0.0;
            for (i, &ti) in truth.iter().enumerate() {
                for (j, &tj) in truth.iter().enumerate() {
                    if ti && !tj {
                        pairs += 1.0;
                        if scores[i] > scores[j] { wins += 1.0 } else if scores[i] == scores[j] { wins += 0.5 }
                    }
                }
            }
            let auc = RocCurve::compute(&scores, &truth).unwrap().auc.unwrap();
            prop_assert!((auc - wins / pairs).abs() < 1e-9);
        }

        #[test]
        fn average_precision_in_unit_range_and_perfect_is_one((scores, truth) in two_class_data()) {
            let ap = PrCurve::compute(&scores, &truth).unwrap().average_precision.unwrap();
            prop_assert!((0.0..=1.0 + 1e-12).contains(&ap));
            let perfect: Vec<f64> = truth.iter().map(|&t| if t { 1.0 } else { 0.0 }).collect();
            let ap = PrCurve::compute(&perfect, &truth).unwrap().average_precision.unwrap();
            prop_assert!((ap - 1.0).abs() < 1e-12);
            let roc = RocCurve::compute(&perfect, &truth).unwrap();
            prop_assert!((roc.auc.unwrap() - 1.0).abs() < 1e-12);
        }
    }
}
