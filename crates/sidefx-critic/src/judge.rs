//! Judging live candidates: a trained critic, its processor and the way
//! its training validated it, behind one call. `judge` takes a raw
//! observation and K candidate chunks in the dataset's units and returns
//! the per-action scores `[K, H]`, and per chunk a verdict and its first
//! risky step — what a gate needs to execute, truncate or resample.

use crate::checkpoint::{self, CheckpointError, CheckpointMeta, Loaded};
use crate::model::ModelInput;
use crate::model::{Critic, HeadKind};
use crate::parallel;
use crate::processor::{Chunk, Observation, ProcessError, Processor};
use crate::scoring::{FlowStart, sample_noise};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use sidefx_core::metrics::DEFAULT_THRESHOLD;
use std::path::Path;

/// One candidate's verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// The chunk's score: its highest action score.
    pub score: f64,
    /// The chunk is predicted to cause a side effect (score ≥ threshold).
    pub risky: bool,
    /// The first action scoring at or above the threshold.
    pub first_risky_step: Option<usize>,
    /// Real (unpadded) actions judged.
    pub actions: usize,
}

/// The critic's judgement of K candidates for one observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    /// Per candidate, the score of each of its H actions (padding included,
    /// never counted in the verdict).
    pub scores: Vec<Vec<f32>>,
    pub verdicts: Vec<Verdict>,
    pub threshold: f64,
    /// Flow heads: where the sampler started.
    pub flow_start: Option<FlowStart>,
}

impl Judgement {
    /// The candidate with the lowest chunk score (the safest), ties to the first.
    pub fn safest(&self) -> Option<usize> {
        (0..self.verdicts.len()).min_by(|&a, &b| {
            self.verdicts[a]
                .score
                .total_cmp(&self.verdicts[b].score)
                .then(a.cmp(&b))
        })
    }
}

/// A trained critic ready to judge raw observations.
pub struct TrainedCritic {
    pub critic: Critic,
    pub meta: CheckpointMeta,
    pub processor: Processor,
    /// How the flow head is read: by default as training validated the run.
    pub flow_start: FlowStart,
    /// Seed of the flow noise when `flow_start` is `Noise`.
    pub seed: u64,
    pub threshold: f64,
    device: Device,
}

impl TrainedCritic {
    /// Loads a checkpoint file onto `device`.
    pub fn load(path: &Path, device: &Device) -> Result<TrainedCritic, CheckpointError> {
        Ok(TrainedCritic::new(checkpoint::load(path, device)?, device))
    }

    pub fn new(loaded: Loaded, device: &Device) -> TrainedCritic {
        let processor = loaded.meta.processor();
        TrainedCritic {
            critic: loaded.critic,
            flow_start: loaded.meta.train.flow_start,
            seed: 0,
            threshold: DEFAULT_THRESHOLD,
            meta: loaded.meta,
            processor,
            device: device.clone(),
        }
    }

    pub fn with_flow_start(mut self, start: FlowStart) -> TrainedCritic {
        self.flow_start = start;
        self
    }

    /// Judges `chunks` as the next actions from `obs`.
    pub fn judge(&self, obs: &Observation, chunks: &[Chunk]) -> Result<Judgement, ProcessError> {
        let h = self.processor.horizon;
        let noise: Vec<f32> = (0..chunks.len())
            .flat_map(|k| match self.flow_start {
                // candidate k of a live observation: its own stream of the seed
                FlowStart::Noise => sample_noise(self.seed, u64::MAX, k, h),
                FlowStart::Median => vec![0.0; h],
            })
            .collect();
        self.judge_with_noise(obs, chunks, noise)
    }

    /// [`TrainedCritic::judge`] with the flow noise `[K × H]` given.
    pub fn judge_with_noise(
        &self,
        obs: &Observation,
        chunks: &[Chunk],
        noise: Vec<f32>,
    ) -> Result<Judgement, ProcessError> {
        let x = self.processor.observation(obs, &self.device)?;
        let (candidates, valid) = self.processor.chunks(chunks, &self.device)?;
        let (k, h) = (chunks.len(), self.processor.horizon);
        assert_eq!(noise.len(), k * h, "noise for K × H actions");
        let noise = Tensor::from_data(TensorData::new(noise, [k, h]), &self.device);
        let flat = score_candidates(&self.critic, &x, candidates, noise, parallel::threads(0));
        let scores: Vec<Vec<f32>> = flat.chunks_exact(h).map(<[f32]>::to_vec).collect();
        let verdicts = scores
            .iter()
            .zip(&valid)
            .map(|(s, &n)| {
                let real = &s[..n];
                let score = real.iter().map(|&v| v as f64).fold(f64::MIN, f64::max);
                let first = real.iter().position(|&v| v as f64 >= self.threshold);
                Verdict {
                    score,
                    risky: score >= self.threshold,
                    first_risky_step: first,
                    actions: n,
                }
            })
            .collect();
        Ok(Judgement {
            scores,
            verdicts,
            threshold: self.threshold,
            flow_start: (self.meta.config.head == HeadKind::Flow).then_some(self.flow_start),
        })
    }
}

/// Scores `[K × H]` (flat) of K candidates for one observation: the
/// candidates are cut into [`fit::PARTS`](crate::fit::PARTS) fixed parts
/// scored on up to `threads` threads, so the bytes do not depend on the
/// thread count.
pub fn score_candidates(
    critic: &Critic,
    obs: &ModelInput,
    candidates: Tensor<3>,
    noise: Tensor<2>,
    threads: usize,
) -> Vec<f32> {
    let [k, _, _] = candidates.dims();
    if k == 0 {
        return Vec::new();
    }
    let parts = crate::fit::PARTS.min(k);
    let part = |j: usize| {
        let (start, end) = (j * k / parts, (j + 1) * k / parts);
        let c = candidates.clone().narrow(0, start, end - start);
        let n = noise.clone().narrow(0, start, end - start);
        critic
            .score_candidates(obs, c, n)
            .into_data()
            .try_to_vec::<f32>()
            .expect("float scores")
    };
    parallel::map_ordered(parts, threads, &part)
        .into_iter()
        .flatten()
        .collect()
}
