//! A critic loaded once and asked, episode by episode, for the score of
//! every frame's action (from the latest chunk starting at or before it):
//! the curve a labeling page draws along an episode's timeline.

use crate::checkpoint::{self, CheckpointMeta};
use crate::data::{ChunkSet, DataSpec};
use crate::eval::EvalError;
use crate::model::{Critic, CriticConfig};
use crate::processor::Processor;
use crate::scoring::{FlowStart, outcomes, score_samples};
use sidefx_core::{EndPolicy, WindowConfig};
use sidefx_dataset::reader::Dataset;
use std::path::Path;

pub struct EpisodeScorer {
    critic: Critic,
    config: CriticConfig,
    spec: DataSpec,
    processor: Processor,
    flow: (u64, FlowStart),
    window: WindowConfig,
    device: burn::tensor::Device,
}

impl EpisodeScorer {
    /// The critic of `run_file`, scoring chunks every `stride` frames.
    pub fn load(
        run_file: &Path,
        stride: usize,
        device: &burn::tensor::Device,
    ) -> Result<Self, EvalError> {
        let loaded = checkpoint::load(run_file, device)?;
        let CheckpointMeta {
            config,
            norm,
            spec,
            train,
            ..
        } = loaded.meta;
        let spec = spec.for_scoring();
        let window = WindowConfig::new(config.horizon, stride, EndPolicy::Pad)
            .map_err(|e| EvalError::Usage(e.to_string()))?;
        Ok(EpisodeScorer {
            critic: loaded.critic,
            processor: Processor::new(&config, &spec, norm),
            config,
            spec,
            flow: (0, train.flow_start),
            window,
            device: device.clone(),
        })
    }

    /// Each frame's score in episode `episode` of `ds`.
    pub fn frame_scores(&self, ds: &Dataset, episode: u64) -> Result<Vec<f32>, EvalError> {
        let set = ChunkSet::load(
            ds,
            &self.spec,
            &self.config,
            self.window,
            &[episode],
            1,
            &|| {},
        )?;
        let idx: Vec<usize> = (0..set.samples.len()).collect();
        let scores = score_samples(
            &self.critic,
            &self.processor,
            &set,
            &idx,
            64,
            self.flow,
            &self.device,
            &|_| {},
        );
        let o = outcomes(&set, &idx, &scores);
        let chunks = crate::scoring::scored_chunks(&set, &idx, &o, &scores);
        let len = set.episodes.first().map_or(0, |e| e.len);
        Ok(sidefx_core::record::per_frame(&chunks, episode, len))
    }
}
