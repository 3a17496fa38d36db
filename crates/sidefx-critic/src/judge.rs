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
    /// What a gate orders candidates by (lower: safer): the score, or the
    /// flow's unclamped end under [`Readout::Raw`], which still orders the
    /// candidates that the clamp ties at 0.
    pub rank: f64,
}

/// How a flow critic's candidates are read for a gate. Whatever the
/// read-out, `risky` is the same test of the score against the threshold
/// except under `Mean`, whose score is itself another number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum Readout {
    /// One flow sample from the run's start; candidates ordered by their
    /// clamped score, ties to the first.
    #[default]
    Median,
    /// The same sample, candidates ordered by the flow's unclamped end.
    Raw,
    /// The mean of `n` flow samples from noise (clamped), as score and order.
    Mean(usize),
    /// The flow's expected score, as score and order: one Euler step from
    /// 0 at t = 1 to t = 0. At t = 1 the noised score is pure noise,
    /// independent of the labels, so the velocity there is `x − E[y]`
    /// and the step lands on each action's probability of a side effect
    /// as the critic learned it — the mean of many flow samples for the
    /// cost of one backbone pass, where one sample (`median`) lands on 0
    /// or 1 and ties most candidates.
    Expected,
}

impl Readout {
    /// How a gate reads its candidates unless told otherwise (`gate-bench`,
    /// `sim collect`, `aggregate`, `serve`): the expected score keeps the
    /// order among one decision's candidates that one flow sample loses
    /// (docs/closed-loop.md, *The order within a decision*).
    pub const GATE: Readout = Readout::Expected;
}

impl std::fmt::Display for Readout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Readout::Median => f.write_str("median"),
            Readout::Raw => f.write_str("raw"),
            Readout::Mean(n) => write!(f, "mean:{n}"),
            Readout::Expected => f.write_str("expected"),
        }
    }
}

impl std::str::FromStr for Readout {
    type Err = String;
    fn from_str(s: &str) -> Result<Readout, String> {
        match s {
            "median" => Ok(Readout::Median),
            "raw" => Ok(Readout::Raw),
            "expected" => Ok(Readout::Expected),
            _ => match s.strip_prefix("mean:").map(str::parse::<usize>) {
                Some(Ok(n)) if n > 0 => Ok(Readout::Mean(n)),
                _ => Err(format!(
                    "read-out `{s}` is not one of median, raw, expected, mean:N (N ≥ 1 flow samples)"
                )),
            },
        }
    }
}

impl From<Readout> for String {
    fn from(r: Readout) -> String {
        r.to_string()
    }
}

impl TryFrom<String> for Readout {
    type Error = String;
    fn try_from(s: String) -> Result<Readout, String> {
        s.parse()
    }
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
    /// The candidate with the lowest rank (the safest), ties to the first.
    pub fn safest(&self) -> Option<usize> {
        (0..self.verdicts.len()).min_by(|&a, &b| {
            self.verdicts[a]
                .rank
                .total_cmp(&self.verdicts[b].rank)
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
    /// How a gate reads the candidates (a BCE head has one read-out only).
    pub readout: Readout,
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
            readout: Readout::Median,
            meta: loaded.meta,
            processor,
            device: device.clone(),
        }
    }

    /// Where the critic's weights live (what runs beside it runs there too).
    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn with_flow_start(mut self, start: FlowStart) -> TrainedCritic {
        self.flow_start = start;
        self
    }

    /// Judges `chunks` as the next actions from `obs`.
    pub fn judge(&self, obs: &Observation, chunks: &[Chunk]) -> Result<Judgement, ProcessError> {
        let h = self.processor.horizon;
        let flow = self.meta.config.head == HeadKind::Flow;
        if let (Readout::Mean(n), true) = (self.readout, flow) {
            return self.judge_mean(obs, chunks, n);
        }
        if let (Readout::Expected, true) = (self.readout, flow) {
            let raw = self.endpoints_in(obs, chunks, vec![0.0; chunks.len() * h], 1)?;
            return Ok(self.verdicts(chunks, clamped(&raw), None));
        }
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
        let raw = self.endpoints(obs, chunks, noise)?;
        let scores = clamped(&raw);
        let ranks = (self.readout == Readout::Raw).then_some(raw);
        Ok(self.verdicts(chunks, scores, ranks))
    }

    /// The flow's ends `[K][H]` (the BCE head's probabilities), unclamped.
    fn endpoints(
        &self,
        obs: &Observation,
        chunks: &[Chunk],
        noise: Vec<f32>,
    ) -> Result<Vec<Vec<f32>>, ProcessError> {
        self.endpoints_in(obs, chunks, noise, self.meta.config.flow_steps)
    }

    /// [`TrainedCritic::endpoints`] in `steps` Euler steps.
    fn endpoints_in(
        &self,
        obs: &Observation,
        chunks: &[Chunk],
        noise: Vec<f32>,
        steps: usize,
    ) -> Result<Vec<Vec<f32>>, ProcessError> {
        let x = self.processor.observation(obs, &self.device)?;
        let (candidates, _) = self.processor.chunks(chunks, &self.device)?;
        let (k, h) = (chunks.len(), self.processor.horizon);
        assert_eq!(noise.len(), k * h, "noise for K × H actions");
        let noise = Tensor::from_data(TensorData::new(noise, [k, h]), &self.device);
        let critic = match steps == self.meta.config.flow_steps {
            true => std::borrow::Cow::Borrowed(&self.critic),
            false => std::borrow::Cow::Owned(self.critic.clone().with_flow_steps(steps)),
        };
        let flat = candidate_endpoints(&critic, &x, candidates, noise, parallel::threads(0));
        Ok(flat.chunks_exact(h).map(<[f32]>::to_vec).collect())
    }

    /// `n` flow samples from noise per candidate, averaged action by action:
    /// the probability-weighted score rather than one sample of it.
    fn judge_mean(
        &self,
        obs: &Observation,
        chunks: &[Chunk],
        n: usize,
    ) -> Result<Judgement, ProcessError> {
        let (k, h) = (chunks.len(), self.processor.horizon);
        // All samples in one call: candidate c's sample j is row j·K + c.
        let many: Vec<Chunk> = (0..n).flat_map(|_| chunks.iter().cloned()).collect();
        let noise: Vec<f32> = (0..n)
            .flat_map(|j| {
                (0..k).flat_map(move |c| sample_noise(self.seed, u64::MAX - j as u64, c, h))
            })
            .collect();
        let raw = self.endpoints(obs, &many, noise)?;
        let scores = (0..k)
            .map(|c| {
                (0..h)
                    .map(|a| {
                        (0..n)
                            .map(|j| raw[j * k + c][a].clamp(0.0, 1.0))
                            .sum::<f32>()
                            / n as f32
                    })
                    .collect()
            })
            .collect();
        Ok(self.verdicts(chunks, scores, None))
    }

    /// Verdicts of per-action `scores` (ordered by `ranks` where given).
    fn verdicts(
        &self,
        chunks: &[Chunk],
        scores: Vec<Vec<f32>>,
        ranks: Option<Vec<Vec<f32>>>,
    ) -> Judgement {
        let h = self.processor.horizon;
        let top = |s: &[f32]| s.iter().map(|&v| v as f64).fold(f64::MIN, f64::max);
        let verdicts = scores
            .iter()
            .zip(chunks)
            .enumerate()
            .map(|(c, (s, chunk))| {
                let n = chunk.len().min(h);
                let real = &s[..n];
                let score = top(real);
                let first = real.iter().position(|&v| v as f64 >= self.threshold);
                Verdict {
                    score,
                    risky: score >= self.threshold,
                    first_risky_step: first,
                    actions: n,
                    rank: ranks.as_ref().map_or(score, |r| top(&r[c][..n])),
                }
            })
            .collect();
        Judgement {
            scores,
            verdicts,
            threshold: self.threshold,
            flow_start: (self.meta.config.head == HeadKind::Flow).then_some(self.flow_start),
        }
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
    let mut v = candidate_endpoints(critic, obs, candidates, noise, threads);
    v.iter_mut().for_each(|x| *x = x.clamp(0.0, 1.0));
    v
}

/// Flow ends as scores in [0, 1].
fn clamped(raw: &[Vec<f32>]) -> Vec<Vec<f32>> {
    raw.iter()
        .map(|s| s.iter().map(|v| v.clamp(0.0, 1.0)).collect())
        .collect()
}

/// [`score_candidates`] before the clamp to [0, 1].
pub fn candidate_endpoints(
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
            .candidate_endpoints(obs, c, n)
            .into_data()
            .try_to_vec::<f32>()
            .expect("float scores")
    };
    parallel::map_ordered(parts, threads, &part)
        .into_iter()
        .flatten()
        .collect()
}
