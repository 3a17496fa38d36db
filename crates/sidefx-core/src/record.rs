//! The evaluation record: everything one method's judgement of one dataset
//! says, carried unchanged from the evaluation to Table I and the report —
//! which method, the chunk horizon and stride, the threshold, how a flow
//! head was read, which episodes, and every scored chunk with its
//! per-action scores. Nothing downstream guesses these or scores again.

use crate::metrics::{ChunkEvaluation, ChunkOutcome, CurveError, ScoredChunk};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Where a flow head's sampler starts each chunk's integration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FlowStart {
    /// A standard normal draw per chunk, from `(seed, episode, start)`:
    /// the paper's sampler, which reads out one sample of the predicted
    /// distribution of scores.
    #[default]
    Noise,
    /// The centre of the noise (all zeros). A one-dimensional flow keeps
    /// its samples in order, so the noise median lands on the median of
    /// the predicted distribution: ≥ 0.5 when a side effect is more likely
    /// than not — the flow's counterpart of thresholding a BCE probability,
    /// and deterministic. (Exact per action when the actions' flows do not
    /// interact; the suffix couples them, so it is the centre otherwise.)
    Median,
}

impl FlowStart {
    /// How a person reads it.
    pub fn describe(self) -> &'static str {
        match self {
            FlowStart::Noise => "sampled noise",
            FlowStart::Median => "the noise median (zero)",
        }
    }
}

/// Which episodes a method was judged on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalEpisodes {
    /// The run's held-out episodes (the dataset must be the training one).
    HeldOut,
    /// Every episode of the dataset (a separate test recording).
    All,
}

/// One method judged on one dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluationRecord {
    /// The method's name in tables.
    pub method: String,
    /// The model file judged.
    pub run: PathBuf,
    pub dataset: PathBuf,
    /// Actions per chunk (H).
    pub horizon: usize,
    /// Frames between chunk starts.
    pub stride: usize,
    /// A chunk is predicted positive when its score reaches this.
    pub threshold: f64,
    /// Flow heads: where the sampler started (`None` for other methods).
    pub flow_start: Option<FlowStart>,
    pub split: EvalEpisodes,
    /// The episodes judged, in order.
    pub episodes: Vec<u64>,
    /// Every scored chunk, in episode and frame order.
    pub chunks: Vec<ScoredChunk>,
}

impl EvaluationRecord {
    pub fn outcomes(&self) -> Vec<ChunkOutcome> {
        self.chunks.iter().map(|k| k.outcome).collect()
    }

    /// The chunk-level metrics at the record's threshold.
    pub fn evaluation(&self) -> Result<ChunkEvaluation, CurveError> {
        ChunkEvaluation::compute(&self.outcomes(), self.threshold)
    }

    /// Whether chunk `k`'s actions reach frame `f`.
    pub fn covers(&self, k: &ScoredChunk, f: usize) -> bool {
        f >= k.start && f < k.start + self.horizon
    }

    /// The score the method gave each frame of `episode` (`len` frames): a
    /// per-action method gives each frame its action's score in the latest
    /// chunk starting at or before it; a window method gives the window's
    /// score from its start on.
    pub fn per_frame(&self, episode: u64, len: usize) -> Vec<f32> {
        per_frame(&self.chunks, episode, len)
    }
}

/// [`EvaluationRecord::per_frame`] over any chunks.
pub fn per_frame(chunks: &[ScoredChunk], episode: u64, len: usize) -> Vec<f32> {
    let mut out = vec![0f32; len];
    for k in chunks.iter().filter(|k| k.episode == episode) {
        if k.actions.is_empty() {
            for v in out.iter_mut().skip(k.start) {
                *v = k.outcome.score as f32;
            }
        } else {
            // Later chunks overwrite earlier ones: each frame shows the freshest chunk.
            for (i, &s) in k.actions.iter().enumerate() {
                if let Some(v) = out.get_mut(k.start + i) {
                    *v = s;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::window::KindSet;

    fn chunk(start: usize, score: f64, actions: Vec<f32>) -> ScoredChunk {
        ScoredChunk {
            episode: 3,
            start,
            outcome: ChunkOutcome {
                score,
                truth: false,
                kinds: KindSet::default(),
            },
            actions,
        }
    }

    #[test]
    fn frames_take_the_freshest_chunk() {
        let per_action = [
            chunk(0, 0.9, vec![0.1, 0.2, 0.9]),
            chunk(2, 0.4, vec![0.3, 0.4]),
        ];
        assert_eq!(per_frame(&per_action, 3, 5), vec![0.1, 0.2, 0.3, 0.4, 0.0]);
        assert_eq!(
            per_frame(&per_action, 4, 2),
            vec![0.0, 0.0],
            "another episode"
        );
        let windows = [chunk(0, 0.2, vec![]), chunk(3, 0.7, vec![])];
        assert_eq!(per_frame(&windows, 3, 5), vec![0.2, 0.2, 0.2, 0.7, 0.7]);
    }

    fn record(flow_start: Option<FlowStart>) -> EvaluationRecord {
        EvaluationRecord {
            method: "side effect critic (flow)".into(),
            run: "run/critic.sfxc".into(),
            dataset: "data".into(),
            horizon: 3,
            stride: 2,
            threshold: 0.5,
            flow_start,
            split: EvalEpisodes::HeldOut,
            episodes: vec![3],
            chunks: vec![
                chunk(0, 0.9, vec![0.1, 0.2, 0.9]),
                chunk(2, 0.4, vec![0.3, 0.4, 0.1]),
            ],
        }
    }

    #[test]
    fn a_record_keeps_its_horizon_and_flow_start_through_json_and_covers_its_horizon() {
        for start in [None, Some(FlowStart::Noise), Some(FlowStart::Median)] {
            let r = record(start);
            let back: EvaluationRecord =
                serde_json::from_slice(&serde_json::to_vec(&r).unwrap()).unwrap();
            assert_eq!(back, r);
        }
        let r = record(Some(FlowStart::Median));
        let k = &r.chunks[1];
        assert!(r.covers(k, 2) && r.covers(k, 4));
        assert!(!r.covers(k, 5), "H = 3 actions from frame 2 end at 4");
        assert!(!r.covers(k, 1));
        let e = r.evaluation().unwrap();
        assert_eq!((e.chunks, e.threshold), (2, 0.5));
        assert_eq!(
            e.confusion.fp, 1,
            "the 0.9 chunk is flagged, the 0.4 one is not"
        );
    }
}
