//! Binary confusion matrix and the paper's chunk-level scores.
//!
//! Undefined ratios follow scikit-learn's `zero_division=0` convention: a
//! recall, precision or F1 with a zero denominator is 0, and MCC is 0 when any
//! marginal is empty. Balanced accuracy is the mean recall over the classes
//! that occur in the ground truth (as `balanced_accuracy_score` does).

use serde::{Deserialize, Serialize};

/// Counts of a binary classifier's outcomes. Positive = "has a side effect".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ConfusionMatrix {
    pub tp: u64,
    pub fp: u64,
    pub tn: u64,
    #[serde(rename = "fn")]
    pub fn_: u64,
}

fn ratio(num: u64, den: u64) -> f64 {
    if den == 0 {
        0.0
    } else {
        num as f64 / den as f64
    }
}

impl ConfusionMatrix {
    /// Counts predictions against ground truth, pairwise.
    ///
    /// # Panics
    /// If the slices differ in length.
    pub fn from_predictions(predicted: &[bool], truth: &[bool]) -> Self {
        assert_eq!(
            predicted.len(),
            truth.len(),
            "predictions and labels differ in length"
        );
        let mut m = ConfusionMatrix::default();
        for (&p, &t) in predicted.iter().zip(truth) {
            m.add(p, t);
        }
        m
    }

    pub fn add(&mut self, predicted: bool, truth: bool) {
        match (predicted, truth) {
            (true, true) => self.tp += 1,
            (true, false) => self.fp += 1,
            (false, false) => self.tn += 1,
            (false, true) => self.fn_ += 1,
        }
    }

    pub fn merge(&mut self, other: &ConfusionMatrix) {
        self.tp += other.tp;
        self.fp += other.fp;
        self.tn += other.tn;
        self.fn_ += other.fn_;
    }

    pub fn total(&self) -> u64 {
        self.tp + self.fp + self.tn + self.fn_
    }

    pub fn positives(&self) -> u64 {
        self.tp + self.fn_
    }

    pub fn negatives(&self) -> u64 {
        self.tn + self.fp
    }

    /// TP / (TP + FN): the fraction of side effects caught.
    pub fn recall(&self) -> f64 {
        ratio(self.tp, self.positives())
    }

    /// TN / (TN + FP): the fraction of clean chunks let through.
    pub fn specificity(&self) -> f64 {
        ratio(self.tn, self.negatives())
    }

    /// TP / (TP + FP).
    pub fn precision(&self) -> f64 {
        ratio(self.tp, self.tp + self.fp)
    }

    pub fn accuracy(&self) -> f64 {
        ratio(self.tp + self.tn, self.total())
    }

    /// Mean of recall and specificity over the classes present in the truth.
    pub fn balanced_accuracy(&self) -> f64 {
        match (self.positives() > 0, self.negatives() > 0) {
            (true, true) => 0.5 * (self.recall() + self.specificity()),
            (true, false) => self.recall(),
            (false, true) => self.specificity(),
            (false, false) => 0.0,
        }
    }

    /// Matthews correlation coefficient in [-1, 1]; 0 when undefined.
    pub fn mcc(&self) -> f64 {
        let (tp, fp, tn, fn_) = (
            self.tp as f64,
            self.fp as f64,
            self.tn as f64,
            self.fn_ as f64,
        );
        let den = (tp + fp) * (tp + fn_) * (tn + fp) * (tn + fn_);
        if den == 0.0 {
            return 0.0;
        }
        ((tp * tn - fp * fn_) / den.sqrt()).clamp(-1.0, 1.0)
    }

    /// 2TP / (2TP + FP + FN).
    pub fn f1(&self) -> f64 {
        ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn_)
    }

    /// All scores at once, for reports.
    pub fn scores(&self) -> Scores {
        Scores {
            recall: self.recall(),
            specificity: self.specificity(),
            precision: self.precision(),
            balanced_accuracy: self.balanced_accuracy(),
            mcc: self.mcc(),
            f1: self.f1(),
            accuracy: self.accuracy(),
        }
    }
}

/// The scores derived from one confusion matrix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    pub recall: f64,
    pub specificity: f64,
    pub precision: f64,
    pub balanced_accuracy: f64,
    pub mcc: f64,
    pub f1: f64,
    pub accuracy: f64,
}

/// The counts of several groups pooled, as one evaluation of all of them.
impl<'a> std::iter::Sum<&'a ConfusionMatrix> for ConfusionMatrix {
    fn sum<I: Iterator<Item = &'a ConfusionMatrix>>(iter: I) -> Self {
        let mut all = ConfusionMatrix::default();
        iter.for_each(|m| all.merge(m));
        all
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn hand_computed_values() {
        // tp=5 fp=2 tn=10 fn=3, worked by hand:
        // recall 5/8, specificity 10/12, precision 5/7,
        // balanced accuracy (0.625 + 0.8333..)/2 = 0.729166..,
        // MCC (5*10 - 2*3) / sqrt(7*8*12*13) = 44 / sqrt(8736), F1 10/15.
        let m = ConfusionMatrix {
            tp: 5,
            fp: 2,
            tn: 10,
            fn_: 3,
        };
        assert!(close(m.recall(), 0.625));
        assert!(close(m.specificity(), 10.0 / 12.0));
        assert!(close(m.precision(), 5.0 / 7.0));
        assert!(close(m.balanced_accuracy(), 0.729_166_666_666_666_6));
        assert!(close(m.mcc(), 44.0 / 8736f64.sqrt()));
        assert!((m.mcc() - 0.470_757).abs() < 1e-6);
        assert!(close(m.f1(), 2.0 / 3.0));
        assert!(close(m.accuracy(), 15.0 / 20.0));
    }

    #[test]
    fn from_predictions_counts_each_cell() {
        let pred = [true, true, false, false, true];
        let truth = [true, false, false, true, true];
        let m = ConfusionMatrix::from_predictions(&pred, &truth);
        assert_eq!(
            m,
            ConfusionMatrix {
                tp: 2,
                fp: 1,
                tn: 1,
                fn_: 1
            }
        );
    }

    #[test]
    fn undefined_cases_follow_sklearn() {
        // All predicted negative with positives present: precision 0/0 -> 0, MCC 0.
        let m = ConfusionMatrix::from_predictions(&[false; 4], &[true, false, true, false]);
        assert_eq!(m.precision(), 0.0);
        assert_eq!(m.mcc(), 0.0);
        assert_eq!(m.f1(), 0.0);
        assert!(close(m.balanced_accuracy(), 0.5));
        // Only negatives in the truth: balanced accuracy is the specificity.
        let m = ConfusionMatrix::from_predictions(&[false, true, false], &[false; 3]);
        assert!(close(m.balanced_accuracy(), 2.0 / 3.0));
        assert_eq!(m.recall(), 0.0);
        assert_eq!(ConfusionMatrix::default().balanced_accuracy(), 0.0);
        assert_eq!(ConfusionMatrix::default().mcc(), 0.0);
    }

    #[test]
    fn serializes_fn_as_fn() {
        let m = ConfusionMatrix {
            tp: 1,
            fp: 2,
            tn: 3,
            fn_: 4,
        };
        let json = serde_json::to_value(m).unwrap();
        assert_eq!(json["fn"], 4);
    }

    fn labels_strategy() -> impl Strategy<Value = Vec<bool>> {
        proptest::collection::vec(any::<bool>(), 2..200).prop_filter("both classes", |v| {
            v.iter().any(|&b| b) && v.iter().any(|&b| !b)
        })
    }

    proptest! {
        #[test]
        fn perfect_predictor_scores_one(truth in labels_strategy()) {
            let m = ConfusionMatrix::from_predictions(&truth, &truth);
            prop_assert!(close(m.mcc(), 1.0));
            prop_assert!(close(m.balanced_accuracy(), 1.0));
            prop_assert!(close(m.f1(), 1.0));
        }

        #[test]
        fn inverse_predictor_scores_minus_one(truth in labels_strategy()) {
            let inv: Vec<bool> = truth.iter().map(|b| !b).collect();
            let m = ConfusionMatrix::from_predictions(&inv, &truth);
            prop_assert!(close(m.mcc(), -1.0));
            prop_assert!(close(m.balanced_accuracy(), 0.0));
        }

        #[test]
        fn scores_stay_in_range(pred in proptest::collection::vec(any::<bool>(), 0..200), seed in any::<u64>()) {
            let truth: Vec<bool> = pred.iter().enumerate().map(|(i, _)| (seed >> (i % 64)) & 1 == 1).collect();
            let m = ConfusionMatrix::from_predictions(&pred, &truth);
            let s = m.scores();
            prop_assert!((-1.0..=1.0).contains(&s.mcc));
            for v in [s.recall, s.specificity, s.precision, s.balanced_accuracy, s.f1, s.accuracy] {
                prop_assert!((0.0..=1.0).contains(&v));
            }
            prop_assert_eq!(m.total() as usize, pred.len());
        }

        #[test]
        fn mcc_is_symmetric_under_swapping_prediction_and_truth(a in labels_strategy(), seed in any::<u64>()) {
            let b: Vec<bool> = a.iter().enumerate().map(|(i, &x)| x ^ ((seed >> (i % 64)) & 1 == 1)).collect();
            let ab = ConfusionMatrix::from_predictions(&a, &b).mcc();
            let ba = ConfusionMatrix::from_predictions(&b, &a).mcc();
            prop_assert!(close(ab, ba));
        }
    }
}
