//! Evaluating a trained critic on its held-out episodes, at the chunk level
//! exactly as the paper does: a chunk is predicted positive when any real
//! action scores ≥ 0.5, labeled positive when any action is labeled.
//! Beyond the paper's recall / balanced accuracy / MCC: precision, per-kind
//! recall, ROC and PR areas, per-task scores, and the error of the predicted
//! onset step inside correctly flagged chunks.

use crate::checkpoint::{self, CheckpointError, CheckpointMeta};
use crate::data::{ChunkSet, DataError, Item};
use crate::processor::Processor;
use crate::scoring::{FlowStart, outcomes, score_items, score_samples};
use serde::{Deserialize, Serialize};
pub use sidefx_core::EvalEpisodes;
use sidefx_core::metrics::{
    Bootstrap, ChoiceEvaluation, ChunkEvaluation, ChunkOutcome, ConfusionMatrix, DEFAULT_THRESHOLD,
    ScoreIntervals, ScoredCandidate, chunk_score, per_episode_confusion,
};
use sidefx_core::{EndPolicy, EvaluationRecord, WindowConfig};
use sidefx_dataset::reader::Dataset;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Frames between chunk starts.
    pub stride: usize,
    pub batch_size: usize,
    /// Seed of the flow noise.
    pub seed: u64,
    /// Where a flow head's sampler starts; `None` reads the run the way
    /// its training validated it.
    #[serde(default)]
    pub flow_start: Option<FlowStart>,
    /// Euler steps of a flow head's sampler (`None`: the run's). One step
    /// from the median start is the flow's expected score
    /// ([`crate::judge::Readout::Expected`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flow_steps: Option<usize>,
    pub episodes: EvalEpisodes,
    pub threads: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            stride: 5,
            batch_size: 64,
            seed: 0,
            flow_start: None,
            flow_steps: None,
            episodes: EvalEpisodes::HeldOut,
            threads: 0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error("{0}")]
    Usage(String),
}

/// Onset error in steps over the correctly flagged positive chunks: the
/// first action scoring ≥ 0.5 against the first labeled one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnsetError {
    pub chunks: usize,
    pub mean_abs: Option<f64>,
    pub median_abs: Option<f64>,
    /// Negative: flagged before the labeled onset.
    pub mean_signed: Option<f64>,
}

/// Scores for one group of chunks (a task).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupScores {
    pub name: String,
    pub episodes: usize,
    pub chunks: u64,
    pub confusion: ConfusionMatrix,
    pub recall: f64,
    pub balanced_accuracy: f64,
    pub mcc: f64,
}

/// Per-frame scores of one episode, for the timeline picture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timeline {
    pub episode: u64,
    pub task: String,
    /// Score of each frame's action, from the latest chunk starting at or
    /// before it.
    pub scores: Vec<f32>,
    pub labels: Vec<sidefx_core::StepLabel>,
}

/// Everything an evaluation found. Its [`EvaluationRecord`] (every scored
/// chunk, with how it was scored) is what Table I and the report read.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub run: PathBuf,
    pub dataset: PathBuf,
    pub head: String,
    pub action_conditioning: bool,
    pub flow_steps: usize,
    /// Flow heads: where the sampler started (also in the record).
    pub flow_start: Option<FlowStart>,
    /// Whether that is how the run's training validated it (no override).
    pub flow_start_as_validated: bool,
    pub episodes: EvalEpisodes,
    pub episode_count: usize,
    pub stride: usize,
    pub horizon: usize,
    pub evaluation: ChunkEvaluation,
    /// How far recall, balanced accuracy and MCC would move under another
    /// draw of episodes (`None` with fewer than two).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub intervals: Option<ScoreIntervals>,
    /// Each episode's counts at the threshold: what a paired comparison of
    /// two methods on the same episodes resamples (`sidefx compare`).
    pub per_episode: Vec<EpisodeConfusion>,
    pub per_task: Vec<GroupScores>,
    pub onset: OnsetError,
    /// On the episodes' candidate chunks, when the dataset has them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub candidates: Option<ChoiceEvaluation>,
    pub seconds: f64,
    pub chunks_per_second: f64,
    /// Held-out episodes with a labeled side effect first, then clean ones.
    #[serde(skip)]
    pub timelines: Vec<Timeline>,
    /// The method, how it was read, and every scored chunk.
    #[serde(skip)]
    pub record: EvaluationRecord,
}

/// One episode's chunk counts at the evaluation's threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeConfusion {
    pub episode: u64,
    #[serde(flatten)]
    pub confusion: ConfusionMatrix,
}

/// The method's name in tables.
pub fn method_name(action_conditioning: bool, head: crate::model::HeadKind) -> String {
    let who = if action_conditioning {
        "side effect critic"
    } else {
        "scene-only critic"
    };
    format!("{who} ({})", format!("{head:?}").to_lowercase())
}

/// A critic's name in tables: [`method_name`], and on the π backbone what
/// initialised it.
pub fn critic_name(config: &crate::model::CriticConfig) -> String {
    let name = method_name(config.action_conditioning, config.head);
    match &config.pi {
        Some(pi) => format!("{name}, {}", pi.init.label()),
        None => name,
    }
}

fn onset(set: &ChunkSet, indices: &[usize], scores: &[Vec<f32>]) -> OnsetError {
    let mut errs: Vec<f64> = Vec::new();
    for (&i, s) in indices.iter().zip(scores) {
        let l = &set.samples[i].label;
        let first = |pred: &dyn Fn(usize) -> bool| (0..l.y.len()).find(|&k| l.mask[k] && pred(k));
        if let (Some(truth), Some(pred)) = (
            first(&|k| l.y[k]),
            first(&|k| s[k] as f64 >= DEFAULT_THRESHOLD),
        ) {
            errs.push(pred as f64 - truth as f64);
        }
    }
    let n = errs.len();
    let mut abs: Vec<f64> = errs.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    OnsetError {
        chunks: n,
        mean_abs: (n > 0).then(|| abs.iter().sum::<f64>() / n as f64),
        median_abs: (n > 0).then(|| {
            if n % 2 == 1 {
                abs[n / 2]
            } else {
                (abs[n / 2 - 1] + abs[n / 2]) / 2.0
            }
        }),
        mean_signed: (n > 0).then(|| errs.iter().sum::<f64>() / n as f64),
    }
}

fn group(name: String, episodes: usize, o: &[ChunkOutcome]) -> GroupScores {
    let pred: Vec<bool> = o.iter().map(|o| o.score >= DEFAULT_THRESHOLD).collect();
    let truth: Vec<bool> = o.iter().map(|o| o.truth).collect();
    let cm = ConfusionMatrix::from_predictions(&pred, &truth);
    GroupScores {
        name,
        episodes,
        chunks: cm.total(),
        confusion: cm,
        recall: cm.recall(),
        balanced_accuracy: cm.balanced_accuracy(),
        mcc: cm.mcc(),
    }
}

fn timeline(set: &ChunkSet, e: usize, record: &EvaluationRecord) -> Timeline {
    let ep = &set.episodes[e];
    let task = ep.tasks.first().and_then(|&t| set.tasks.get(t as usize));
    Timeline {
        episode: ep.index,
        task: task.cloned().unwrap_or_default(),
        scores: record.per_frame(ep.index, ep.len),
        labels: ep.labels.clone(),
    }
}

/// Evaluates the critic of checkpoint `run_file` on `ds`.
pub fn evaluate(
    ds: &Dataset,
    run_file: &Path,
    ec: &EvalConfig,
    device: &burn::tensor::Device,
    progress: &(dyn Fn(&str, usize, usize) + Sync),
) -> Result<EvalReport, EvalError> {
    let started = std::time::Instant::now();
    let loaded = checkpoint::load(run_file, device)?;
    let CheckpointMeta {
        config,
        norm,
        spec,
        split,
        dataset,
        train,
        ..
    } = loaded.meta;
    let spec = spec.for_scoring();
    let flow = config.head == crate::model::HeadKind::Flow;
    let flow_start = ec.flow_start.unwrap_or(train.flow_start);
    let episodes: Vec<u64> = match ec.episodes {
        EvalEpisodes::HeldOut => {
            dataset.check(ds).map_err(|e| {
                EvalError::Usage(format!(
                    "{e}; the held-out list of {} does not apply (evaluate every episode of a separate dataset with --episodes all)",
                    run_file.display()
                ))
            })?;
            split.test.clone()
        }
        EvalEpisodes::All => (0..ds.num_episodes() as u64).collect(),
    };
    let window = WindowConfig::new(config.horizon, ec.stride, EndPolicy::Pad)
        .map_err(|e| EvalError::Usage(e.to_string()))?;
    let loaded_n = std::sync::atomic::AtomicUsize::new(0);
    let set = ChunkSet::load(ds, &spec, &config, window, &episodes, ec.threads, &|| {
        let n = loaded_n.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        progress("reading", n, episodes.len());
    })?;
    let mut set = set;
    // A critic that does not see the actions gives every candidate of one
    // scene the same score: it has no choice among them to evaluate.
    if config.action_conditioning {
        set.load_candidates(ds, &spec, &config)?;
    }
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    let scored_at = std::time::Instant::now();
    let steps = ec.flow_steps.unwrap_or(config.flow_steps).max(1);
    let critic = loaded.critic.with_flow_steps(steps);
    let processor = Processor::new(&config, &spec, norm);
    let candidates = (!set.candidates.is_empty()).then(|| {
        let items: Vec<Item> = (0..set.candidates.len()).map(Item::Candidate).collect();
        let scores = score_items(
            &critic,
            &processor,
            &set,
            &items,
            ec.batch_size,
            (ec.seed, flow_start),
            device,
            &|done| progress("scoring candidates", done, items.len()),
        );
        let scored: Vec<ScoredCandidate> = set
            .candidates
            .iter()
            .zip(&scores)
            .map(|(c, s)| ScoredCandidate {
                episode: set.episodes[c.episode].index,
                frame: c.frame,
                score: chunk_score(s, &c.label.mask).unwrap_or(0.0),
                truth: c.label.positive,
            })
            .collect();
        ChoiceEvaluation::compute(&scored, DEFAULT_THRESHOLD)
    });
    let scores = score_samples(
        &critic,
        &processor,
        &set,
        &idx,
        ec.batch_size,
        (ec.seed, flow_start),
        device,
        &|done| progress("scoring", done, idx.len()),
    );
    let scoring_seconds = scored_at.elapsed().as_secs_f64();
    let o = outcomes(&set, &idx, &scores);
    let chunks = crate::scoring::scored_chunks(&set, &idx, &o, &scores);
    let evaluation = ChunkEvaluation::compute(&o, DEFAULT_THRESHOLD)
        .map_err(|e| EvalError::Usage(format!("{}: {e}", ds.root().display())))?;
    // Per task: the instruction at an episode's first frame names its task.
    let mut by_task: BTreeMap<String, (usize, Vec<ChunkOutcome>)> = BTreeMap::new();
    let mut last_ep = usize::MAX;
    for (&i, out) in idx.iter().zip(&o) {
        let e = set.samples[i].episode;
        let ep = &set.episodes[e];
        let name = ep
            .tasks
            .first()
            .and_then(|&t| set.tasks.get(t as usize))
            .cloned()
            .unwrap_or_default();
        let entry = by_task.entry(name).or_default();
        if e != last_ep {
            entry.0 += 1;
            last_ep = e;
        }
        entry.1.push(*out);
    }
    let per_task = by_task
        .into_iter()
        .map(|(name, (n, o))| group(name, n, &o))
        .collect();
    let mut order: Vec<usize> = (0..set.episodes.len()).collect();
    order.sort_by_key(|&e| !set.episodes[e].labels.iter().any(|l| l.is_positive()));
    let record = EvaluationRecord {
        method: critic_name(&config),
        run: run_file.to_path_buf(),
        dataset: ds.root().to_path_buf(),
        horizon: config.horizon,
        stride: ec.stride,
        threshold: DEFAULT_THRESHOLD,
        flow_start: flow.then_some(flow_start),
        split: ec.episodes,
        episodes: episodes.clone(),
        chunks,
    };
    let timelines = order
        .into_iter()
        .take(6)
        .map(|e| timeline(&set, e, &record))
        .collect();
    let per_episode = per_episode_confusion(&record.chunks, record.threshold);
    Ok(EvalReport {
        run: run_file.to_path_buf(),
        dataset: ds.root().to_path_buf(),
        head: format!("{:?}", config.head).to_lowercase(),
        action_conditioning: config.action_conditioning,
        flow_steps: steps,
        flow_start: record.flow_start,
        flow_start_as_validated: ec.flow_start.is_none_or(|s| s == train.flow_start),
        episodes: ec.episodes,
        episode_count: episodes.len(),
        stride: ec.stride,
        horizon: config.horizon,
        onset: onset(&set, &idx, &scores),
        intervals: Bootstrap {
            seed: ec.seed,
            ..Bootstrap::default()
        }
        .episode_intervals(&per_episode),
        per_episode: per_episode
            .into_iter()
            .map(|(episode, confusion)| EpisodeConfusion { episode, confusion })
            .collect(),
        evaluation,
        per_task,
        candidates,
        seconds: started.elapsed().as_secs_f64(),
        chunks_per_second: idx.len() as f64 / scoring_seconds.max(1e-9),
        timelines,
        record,
    })
}
