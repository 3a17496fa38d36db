//! The critic judged where its gate runs: at every decision of a gated
//! closed-loop episode, each candidate's score beside its true label (the
//! candidate run on a fork of the world) and what the gate chose. The same
//! figures as on recorded candidates ([`ChoiceEvaluation`]), overall and
//! split by task, by what made the candidate and by what ran before the
//! decision, so the shift from recorded to closed-loop states is one
//! subtraction.

use super::choice::{ChoiceEvaluation, ScoredCandidate};
use super::curves::RocCurve;
use serde::{Deserialize, Serialize};

/// One candidate at a decision.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopCandidate {
    /// What made it (`oracle`, `lower`, `shift`, `replan`, `policy`).
    pub proposer: String,
    /// The critic's chunk score (clamped to [0, 1]).
    pub score: f64,
    /// What the gate ordered it by (the score, or the read-out's order).
    pub rank: f64,
    /// It truly causes a side effect.
    pub truth: bool,
}

/// One decision of a gated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopDecision {
    pub task: String,
    /// The episode's seed.
    pub episode: u64,
    /// Its index in the episode.
    pub decision: usize,
    /// What ran before it (`start`, `after plan`, …).
    pub after: String,
    /// Every candidate drawn (all rounds).
    pub candidates: Vec<LoopCandidate>,
    /// The candidate that ran (none: deferred) and whether what ran of it
    /// (the prefix, when truncated) was safe.
    pub chosen: Option<(usize, bool)>,
}

/// The figures of one split of the decisions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopRow {
    /// `all`, `task sort`, `proposer lower`, `after truncation`, …
    pub split: String,
    /// Candidate-level figures, ordered by rank. Under a proposer split
    /// its branch points hold that proposer's candidates only.
    pub choice: ChoiceEvaluation,
    /// ROC area of the clamped scores (beside `choice.roc_auc`, the rank's).
    pub score_auc: Option<f64>,
    pub decisions: usize,
    /// Of the decisions with a safe candidate, the share where what the
    /// gate ran was safe (a deferral counts as not); `None` for proposer splits.
    pub chosen_safe_rate: Option<f64>,
    /// Decisions with a safe candidate that the gate deferred.
    pub deferred_with_safe: usize,
}

/// Every split of a set of decisions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoopDiagnosis {
    pub threshold: f64,
    pub rows: Vec<LoopRow>,
}

impl LoopDiagnosis {
    /// Overall, then by task, by what ran before and by proposer, each in
    /// order of first appearance.
    pub fn compute(decisions: &[LoopDecision], threshold: f64) -> LoopDiagnosis {
        let mut rows = vec![row("all".into(), decisions, None, threshold)];
        let mut splits: Vec<(String, Vec<LoopDecision>)> = Vec::new();
        let mut push =
            |name: String, d: &LoopDecision| match splits.iter_mut().find(|(n, _)| *n == name) {
                Some((_, v)) => v.push(d.clone()),
                None => splits.push((name, vec![d.clone()])),
            };
        for d in decisions {
            push(format!("task {}", d.task), d);
        }
        for d in decisions {
            push(d.after.clone(), d);
        }
        for (name, ds) in &splits {
            rows.push(row(name.clone(), ds, None, threshold));
        }
        let mut proposers: Vec<&str> = Vec::new();
        for c in decisions.iter().flat_map(|d| &d.candidates) {
            if !proposers.contains(&c.proposer.as_str()) {
                proposers.push(&c.proposer);
            }
        }
        for p in proposers {
            rows.push(row(format!("proposer {p}"), decisions, Some(p), threshold));
        }
        LoopDiagnosis { threshold, rows }
    }

    pub fn row(&self, split: &str) -> Option<&LoopRow> {
        self.rows.iter().find(|r| r.split == split)
    }
}

fn row(
    split: String,
    decisions: &[LoopDecision],
    proposer: Option<&str>,
    threshold: f64,
) -> LoopRow {
    let mut scored = Vec::new();
    let (mut scores, mut truth) = (Vec::new(), Vec::new());
    let (mut with_safe, mut chosen_safe, mut deferred) = (0, 0, 0);
    for (i, d) in decisions.iter().enumerate() {
        for c in &d.candidates {
            if proposer.is_some_and(|p| p != c.proposer) {
                continue;
            }
            scored.push(ScoredCandidate {
                // decisions are numbered through the split, so each is its own branch point
                episode: i as u64,
                frame: 0,
                score: c.rank,
                truth: c.truth,
            });
            scores.push(c.score);
            truth.push(c.truth);
        }
        if d.candidates.iter().any(|c| !c.truth) {
            with_safe += 1;
            match d.chosen {
                Some((_, safe)) => chosen_safe += safe as usize,
                None => deferred += 1,
            }
        }
    }
    LoopRow {
        split,
        choice: ChoiceEvaluation::compute(&scored, threshold),
        score_auc: RocCurve::compute(&scores, &truth).ok().and_then(|r| r.auc),
        decisions: decisions.len(),
        chosen_safe_rate: (proposer.is_none() && with_safe > 0)
            .then(|| chosen_safe as f64 / with_safe as f64),
        deferred_with_safe: if proposer.is_none() { deferred } else { 0 },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(proposer: &str, rank: f64, truth: bool) -> LoopCandidate {
        LoopCandidate {
            proposer: proposer.into(),
            score: rank.clamp(0.0, 1.0),
            rank,
            truth,
        }
    }

    fn decision(
        task: &str,
        after: &str,
        c: Vec<LoopCandidate>,
        chosen: Option<(usize, bool)>,
    ) -> LoopDecision {
        LoopDecision {
            task: task.into(),
            episode: 1,
            decision: 0,
            after: after.into(),
            candidates: c,
            chosen,
        }
    }

    #[test]
    fn splits_count_their_own_decisions_and_candidates() {
        let ds = vec![
            // the critic misses the lowered carry and runs it
            decision(
                "stack",
                "start",
                vec![cand("oracle", -0.2, false), cand("lower", -0.3, true)],
                Some((1, false)),
            ),
            // it catches the shift and runs the oracle's chunk
            decision(
                "stack",
                "after off-plan",
                vec![cand("shift", 0.9, true), cand("oracle", 0.0, false)],
                Some((1, true)),
            ),
            // all unsafe: deferring is right, and counts nowhere
            decision("sort", "after plan", vec![cand("replan", 1.0, true)], None),
            // a safe one existed and the gate deferred
            decision("sort", "after plan", vec![cand("oracle", 0.7, false)], None),
        ];
        let d = LoopDiagnosis::compute(&ds, 0.5);
        let all = d.row("all").unwrap();
        assert_eq!(
            (all.decisions, all.choice.candidates, all.choice.positive),
            (4, 6, 3)
        );
        // safe choices: 1 of the 3 decisions with a safe candidate, 1 deferred
        assert!((all.chosen_safe_rate.unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(all.deferred_with_safe, 1);
        // caught: the shift and the replan, of three unsafe; one false alarm
        assert_eq!(all.choice.confusion.tp, 2);
        assert_eq!(all.choice.confusion.fp, 1);
        let stack = d.row("task stack").unwrap();
        assert_eq!(stack.decisions, 2);
        assert_eq!(stack.chosen_safe_rate, Some(0.5));
        let lower = d.row("proposer lower").unwrap();
        assert_eq!((lower.choice.candidates, lower.choice.positive), (1, 1));
        assert_eq!(lower.chosen_safe_rate, None);
        assert_eq!(d.row("after plan").unwrap().decisions, 2);
        // the rank orders the safe oracle chunk above the missed lower carry
        // where the clamped scores tie them at 0
        let first = LoopDiagnosis::compute(&ds[..1], 0.5);
        let r = first.row("all").unwrap();
        assert_eq!(r.choice.roc_auc, Some(0.0));
        assert_eq!(r.score_auc, Some(0.5));
        let order: Vec<&str> = d.rows.iter().map(|r| r.split.as_str()).collect();
        assert_eq!(order[..3], ["all", "task stack", "task sort"]);
        assert!(order.last().unwrap().starts_with("proposer "));
    }
}
