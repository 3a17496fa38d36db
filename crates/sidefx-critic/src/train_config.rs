//! The settings of a critic training run. A checkpoint stores them, so a
//! resumed run and an evaluation read the run as it was trained.

use crate::optim::OptimConfig;
use crate::scoring::FlowStart;
use crate::split::SplitConfig;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainConfig {
    pub split: SplitConfig,
    /// Frames between training window starts.
    pub stride: usize,
    /// Frames between validation window starts.
    pub val_stride: usize,
    /// Fewer validation windows than this at `val_stride` and the stride is
    /// halved (down to 1) until there are this many: on a small dataset a
    /// validation of a few hundred chunks and a handful of positives picks
    /// checkpoints by chance (0 = `val_stride` as given; runs from before
    /// it existed).
    #[serde(default)]
    pub min_val_chunks: usize,
    pub batch_size: usize,
    pub max_steps: usize,
    pub eval_every: usize,
    /// Validations without a better MCC before stopping.
    pub patience: usize,
    /// No early stop before this step (0 in runs from before it existed).
    #[serde(default)]
    pub min_steps: usize,
    /// Probability that a batch element is a positive chunk (0 = uniform).
    pub positive_fraction: f64,
    /// BCE weight of positive actions, on top of the sampling.
    pub pos_weight: f64,
    /// Draw each positive chunk's kind uniformly from the kinds the
    /// training chunks hold, then a chunk of that kind: a kind a few
    /// episodes show is seen as often as one most positives show. Not
    /// written when false, so runs without it keep their bytes.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub balance_kinds: bool,
    pub optim: OptimConfig,
    pub seed: u64,
    /// How validation reads the flow head (the best checkpoint is chosen by it).
    #[serde(default)]
    pub flow_start: FlowStart,
    /// Threads reading the dataset (0 = all cores).
    pub threads: usize,
    /// Share of batch elements drawn from the training episodes' candidate
    /// chunks, when the dataset has them (0 = recorded windows only; 0.5
    /// cost held-out MCC at equal steps, while 0.3 from mixed branch
    /// points is what lets a gate choose among one state's candidates).
    #[serde(default)]
    pub candidate_fraction: f64,
    /// Draw candidates only from branch points that hold both a safe and
    /// an unsafe one: each then teaches what the actions change in one
    /// state, not which states go wrong (what a gate's choice among one
    /// decision's candidates rests on).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub mixed_candidates: bool,
    /// Random-shift augmentation: each training image moved by up to this
    /// many pixels either way, its border repeated (DrQ's pad and crop;
    /// 0 = none).
    #[serde(default)]
    pub random_shift: usize,
    /// Keep the weights of every validation under `snapshots/`, for a
    /// learning curve on held-out episodes ([`crate::curve`]).
    #[serde(default)]
    pub snapshots: bool,
    /// State and action quantiles from this file (see
    /// [`crate::stats_file`]) instead of fitted on the training episodes:
    /// a fine-tuned backbone keeps the normalisation it was trained with.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub norm_stats: Option<std::path::PathBuf>,
    /// Decay of an exponential moving average of the weights that
    /// validation measures and `critic.sfxc` holds (0 = none, the raw
    /// weights; `last.sfxc` keeps both). Not written when 0, so runs
    /// without it keep their bytes.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub ema: f64,
    /// Begin from this run's critic (a run folder or a `.sfxc` file)
    /// instead of fresh weights: fine-tuning on data that extends the
    /// run's own (closed-loop aggregation). The parent's architecture,
    /// features and normalisation win, and its split is kept for its
    /// episodes ([`crate::split::Split::extended`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start: Option<std::path::PathBuf>,
    /// A pretrained camera encoder (`sidefx perceive`) whose stem stages
    /// the critic starts from and keeps fixed ([`crate::perception`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_init: Option<std::path::PathBuf>,
}

impl TrainConfig {
    /// The measured settings of a flow critic trained on two CPU cores,
    /// what `sidefx train` and the demo start from (docs/critic.md,
    /// *Ablation*; docs/closed-loop.md): batches of 64 at learning rate
    /// 3e-3 for up to 2,500 steps, one-pixel random shifts, validation
    /// read at the median start, and a third of each batch from candidate
    /// chunks at branch points holding a safe and an unsafe one, when the
    /// dataset has them. `Default` stays the plain settings the tests
    /// build on, so a test's meaning does not move with the recipe.
    pub fn recipe() -> TrainConfig {
        let max_steps = 2500;
        TrainConfig {
            batch_size: 64,
            max_steps,
            eval_every: 250,
            patience: 6,
            optim: OptimConfig::new()
                .with_lr(3e-3)
                .with_warmup_steps(100)
                .with_total_steps(max_steps),
            flow_start: FlowStart::Median,
            random_shift: 1,
            candidate_fraction: 0.3,
            mixed_candidates: true,
            ..TrainConfig::default()
        }
    }
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            split: SplitConfig::default(),
            stride: 5,
            val_stride: 10,
            min_val_chunks: 2000,
            batch_size: 32,
            max_steps: 2000,
            eval_every: 200,
            patience: 4,
            min_steps: 1000,
            positive_fraction: 0.25,
            pos_weight: 1.0,
            balance_kinds: false,
            optim: OptimConfig::new(),
            seed: 0,
            flow_start: FlowStart::Noise,
            threads: 0,
            candidate_fraction: 0.0,
            mixed_candidates: false,
            random_shift: 0,
            snapshots: false,
            norm_stats: None,
            ema: 0.0,
            warm_start: None,
            camera_init: None,
        }
    }
}
