//! Scoring the samples of a [`ChunkSet`] in batches, with flow noise drawn
//! per sample from `(seed, episode, start)` so a sample's score does not
//! depend on the batch it lands in or on the order of evaluation.

use crate::data::{ChunkSet, Item};
use crate::draws::normals;
use crate::model::Critic;
use crate::parallel;
use crate::processor::Processor;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sidefx_core::metrics::{ChunkOutcome, chunk_score};
use std::sync::atomic::{AtomicUsize, Ordering};

pub use sidefx_core::FlowStart;

/// Flow noise `[H]` for the chunk of `episode` starting at `start`.
pub fn sample_noise(seed: u64, episode: u64, start: usize, horizon: usize) -> Vec<f32> {
    // splitmix-style mixing so neighbouring windows get unrelated streams
    let key = seed
        ^ episode.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (start as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    normals(&mut ChaCha8Rng::seed_from_u64(key), horizon)
}

/// Per-action scores `[H]` of `indices` of `set.samples`, `batch` at a time
/// (the batches spread over the cores; each is computed alone, so the
/// scores do not depend on the thread count), calling `progress(done)`
/// after each batch.
#[allow(clippy::too_many_arguments)]
pub fn score_samples(
    critic: &Critic,
    p: &Processor,
    set: &ChunkSet,
    indices: &[usize],
    batch: usize,
    flow: (u64, FlowStart),
    device: &Device,
    progress: &(dyn Fn(usize) + Sync),
) -> Vec<Vec<f32>> {
    let items: Vec<Item> = indices.iter().map(|&i| Item::Window(i)).collect();
    score_items(critic, p, set, &items, batch, flow, device, progress)
}

/// Flow noise `[H]` of candidate `candidate` at `frame` of `episode`: its
/// own stream, unrelated to the recorded window's there.
pub fn candidate_noise(
    seed: u64,
    episode: u64,
    frame: usize,
    candidate: u32,
    h: usize,
) -> Vec<f32> {
    let seed = seed ^ (candidate as u64 + 1).wrapping_mul(0x94D0_49BB_1331_11EB);
    sample_noise(seed, episode, frame, h)
}

/// [`score_samples`] of recorded windows and candidates.
#[allow(clippy::too_many_arguments)]
pub fn score_items(
    critic: &Critic,
    p: &Processor,
    set: &ChunkSet,
    items: &[Item],
    batch: usize,
    (seed, start): (u64, FlowStart),
    device: &Device,
    progress: &(dyn Fn(usize) + Sync),
) -> Vec<Vec<f32>> {
    let h = p.horizon;
    let parts: Vec<&[Item]> = items.chunks(batch.max(1)).collect();
    let done = AtomicUsize::new(0);
    let score = |k: usize| -> Vec<Vec<f32>> {
        let part = parts[k];
        let (input, _, _) = set.batch_items(part, p, device);
        let noise: Vec<f32> = part
            .iter()
            .flat_map(|item| match (start, *item) {
                (FlowStart::Median, _) => vec![0.0; h],
                (FlowStart::Noise, Item::Window(i)) => {
                    let s = &set.samples[i];
                    sample_noise(seed, set.episodes[s.episode].index, s.window.start, h)
                }
                (FlowStart::Noise, Item::Candidate(i)) => {
                    let c = &set.candidates[i];
                    candidate_noise(seed, set.episodes[c.episode].index, c.frame, c.candidate, h)
                }
            })
            .collect();
        let noise = Tensor::from_data(TensorData::new(noise, [part.len(), h]), device);
        let scores = critic
            .scores(&input, noise)
            .into_data()
            .try_to_vec::<f32>()
            .expect("float scores");
        progress(done.fetch_add(part.len(), Ordering::Relaxed) + part.len());
        scores.chunks_exact(h).map(<[f32]>::to_vec).collect()
    };
    let threads = parallel::threads(0);
    parallel::map_ordered(parts.len(), threads, &score)
        .into_iter()
        .flatten()
        .collect()
}

/// Chunk outcomes of scored samples (max over real actions vs any label).
pub fn outcomes(set: &ChunkSet, indices: &[usize], scores: &[Vec<f32>]) -> Vec<ChunkOutcome> {
    indices
        .iter()
        .zip(scores)
        .map(|(&i, s)| {
            let label = &set.samples[i].label;
            let score = chunk_score(s, &label.mask).unwrap_or(0.0);
            ChunkOutcome::new(score, label)
        })
        .collect()
}

/// The scored windows `indices` of `set` as evaluation records them: each
/// window's outcome and its real actions' scores.
pub fn scored_chunks(
    set: &ChunkSet,
    indices: &[usize],
    outcomes: &[ChunkOutcome],
    scores: &[Vec<f32>],
) -> Vec<sidefx_core::metrics::ScoredChunk> {
    indices
        .iter()
        .zip(outcomes)
        .zip(scores)
        .map(|((&i, out), s)| {
            let smp = &set.samples[i];
            sidefx_core::metrics::ScoredChunk {
                episode: set.episodes[smp.episode].index,
                start: smp.window.start,
                outcome: *out,
                actions: s[..smp.window.valid.min(s.len())].to_vec(),
            }
        })
        .collect()
}
