//! Critic timings: scoring one chunk and K candidates with the flow head,
//! what the prefix cache saves, training throughput and peak memory. The
//! weights are freshly initialised: timings do not depend on their values.

use crate::model::{CriticConfig, CriticInput};
use crate::optim::{OptimConfig, TrainBatch, Trainer, flow_time, normals};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

#[derive(Debug, Clone, Copy)]
pub struct CriticBenchConfig {
    /// Timed repetitions of each scoring measurement.
    pub repeat: usize,
    pub candidates: usize,
    pub train_steps: usize,
    /// Timed windows of `train_steps` steps each.
    pub train_repeat: usize,
    pub train_batch: usize,
}

impl Default for CriticBenchConfig {
    fn default() -> Self {
        CriticBenchConfig {
            repeat: 20,
            candidates: 16,
            train_steps: 10,
            train_repeat: 3,
            train_batch: 32,
        }
    }
}

/// Median, min and max of one measurement (milliseconds for timings).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Timing {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Timing {
    fn of(mut xs: Vec<f64>) -> Timing {
        xs.sort_by(f64::total_cmp);
        Timing {
            median: xs[xs.len() / 2],
            min: xs[0],
            max: xs[xs.len() - 1],
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct CriticBench {
    pub parameters: usize,
    pub prefix_tokens: usize,
    pub flow_steps: usize,
    pub one_chunk: Timing,
    pub candidates: usize,
    pub k_chunks: Timing,
    /// One chunk, recomputing the prefix at every flow step.
    pub one_chunk_uncached: Timing,
    /// K candidates, recomputing their prefixes at every flow step.
    pub k_chunks_uncached: Timing,
    pub cache_speedup: f64,
    /// Training samples per second, per timed window.
    pub train_samples_per_s: Timing,
    pub peak_rss_mib: Option<f64>,
}

fn input(cfg: &CriticConfig, b: usize, rng: &mut ChaCha8Rng, device: &Device) -> CriticInput {
    let s = cfg.image_size;
    let mut uniform = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let images = uniform(b * cfg.cameras * 3 * s * s, 0.0, 1.0);
    let state = uniform(b * cfg.state_dim, -1.0, 1.0);
    let actions = uniform(b * cfg.horizon * cfg.action_dim, -1.0, 1.0);
    let text: Vec<i64> = (0..b)
        .flat_map(|_| crate::model::text_ids("put the red blocks in the red zone", cfg.text_len))
        .collect();
    CriticInput {
        images: Tensor::from_data(TensorData::new(images, [b, cfg.cameras, 3, s, s]), device),
        text: Tensor::<2, Int>::from_data(TensorData::new(text, [b, cfg.text_len]), device),
        state: Tensor::from_data(TensorData::new(state, [b, cfg.state_dim]), device),
        actions: Tensor::from_data(
            TensorData::new(actions, [b, cfg.horizon, cfg.action_dim]),
            device,
        ),
    }
}

fn time(repeat: usize, mut f: impl FnMut()) -> Timing {
    f(); // warm-up
    Timing::of(
        (0..repeat.max(1))
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

/// Runs the benchmark for `cfg` on `device`, calling `progress(stage)`.
pub fn run(
    cfg: &CriticConfig,
    bc: &CriticBenchConfig,
    device: &Device,
    progress: &dyn Fn(&str),
) -> CriticBench {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let critic = crate::seeding::seeded(device, 0, || cfg.init(device));
    let h = cfg.horizon;
    let noise = |rng: &mut ChaCha8Rng, k: usize| {
        Tensor::<2>::from_data(TensorData::new(normals(rng, k * h), [k, h]), device)
    };
    let obs = input(cfg, 1, &mut rng, device);
    let sync = |t: Tensor<2>| {
        let _ = t.into_data();
    };
    progress("one chunk");
    let n1 = noise(&mut rng, 1);
    let one_chunk = time(bc.repeat, || sync(critic.scores(&obs, n1.clone())));
    progress("uncached");
    let one_chunk_uncached = time(bc.repeat.div_ceil(4), || {
        sync(critic.scores_uncached(&obs, n1.clone()))
    });
    progress("K candidates");
    let k = bc.candidates.max(1);
    let cands = input(cfg, k, &mut rng, device).actions;
    let nk = noise(&mut rng, k);
    let k_chunks = time(bc.repeat.div_ceil(2), || {
        sync(critic.score_candidates(&obs, cands.clone(), nk.clone()))
    });
    progress("K candidates uncached");
    let batched = CriticInput {
        images: obs.images.clone().repeat_dim(0, k),
        text: obs.text.clone().repeat_dim(0, k),
        state: obs.state.clone().repeat_dim(0, k),
        actions: cands.clone(),
    };
    let k_chunks_uncached = time(bc.repeat.div_ceil(4), || {
        sync(critic.scores_uncached(&batched, nk.clone()))
    });

    progress("training");
    let ad = device.clone().autodiff();
    let mut model = cfg.init(&ad);
    let mut trainer = Trainer::new(OptimConfig::new());
    let b = bc.train_batch.max(1);
    let x = input(cfg, b, &mut rng, &ad);
    let labels: Vec<f32> = (0..b * h)
        .map(|i| ((i / 7) % 5 == 0) as u8 as f32)
        .collect();
    let batch = |rng: &mut ChaCha8Rng| TrainBatch {
        input: x.clone(),
        labels: Tensor::from_data(TensorData::new(labels.clone(), [b, h]), &ad),
        mask: Tensor::ones([b, h], &ad),
        noise: Tensor::from_data(TensorData::new(normals(rng, b * h), [b, h]), &ad),
        t: Tensor::from_data(
            TensorData::new(
                (0..b)
                    .map(|_| flow_time(rng.random::<f64>()) as f32)
                    .collect::<Vec<_>>(),
                [b],
            ),
            &ad,
        ),
        pos_weight: 1.0,
    };
    let warm = batch(&mut rng);
    model = trainer.step(model, &warm).0;
    let steps = bc.train_steps.max(1);
    let mut rates = Vec::new();
    for _ in 0..bc.train_repeat.max(1) {
        let t = Instant::now();
        for _ in 0..steps {
            let bt = batch(&mut rng);
            model = trainer.step(model, &bt).0;
        }
        rates.push((steps * b) as f64 / t.elapsed().as_secs_f64());
    }
    let train_samples_per_s = Timing::of(rates);
    drop(model);

    CriticBench {
        parameters: burn::module::Module::num_params(&critic),
        prefix_tokens: cfg.prefix_len(),
        flow_steps: cfg.flow_steps,
        cache_speedup: one_chunk_uncached.median / one_chunk.median,
        one_chunk,
        candidates: k,
        k_chunks,
        one_chunk_uncached,
        k_chunks_uncached,
        train_samples_per_s,
        peak_rss_mib: sidefx_dataset::bench::peak_rss_mib(),
    }
}
