//! The π critic's timings and memory on one device: scoring one chunk and
//! K candidates with the flow head (the prefix encoded once, and without
//! the cache for comparison), one training step, and what the device's
//! allocator reserved after each. Weights are random: timings do not
//! depend on their values.

use crate::bench::{Timing, input, time};
use crate::draws::normals;
use crate::model::CriticConfig;
use crate::optim::{OptimConfig, Trainer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

#[derive(Debug, Clone, Copy)]
pub struct PiBenchConfig {
    /// Timed repetitions of each scoring measurement.
    pub repeat: usize,
    pub candidates: usize,
    /// Batch of the timed training steps (0 = no training step).
    pub train_batch: usize,
    pub train_steps: usize,
}

impl Default for PiBenchConfig {
    fn default() -> Self {
        PiBenchConfig {
            repeat: 5,
            candidates: 16,
            train_batch: 2,
            train_steps: 3,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct PiBench {
    pub backbone: String,
    pub parameters: usize,
    /// What the critic adds to the backbone.
    pub new_parameters: usize,
    pub bf16: bool,
    pub frozen_vision: bool,
    pub frozen_language: bool,
    /// Prefix tokens of one chunk (cameras, prompt, chunk).
    pub prefix_tokens: usize,
    pub flow_steps: usize,
    /// Building the model with random weights, in seconds.
    pub init_seconds: f64,
    pub one_chunk: Timing,
    pub candidates: usize,
    pub k_chunks: Timing,
    /// One chunk, the whole prefix recomputed at every flow step.
    pub one_chunk_uncached: Timing,
    pub device_reserved_after_scoring_mib: Option<f64>,
    pub train_batch: usize,
    /// Milliseconds per training step (forward, backward, AdamW).
    pub train_step: Option<Timing>,
    pub device_reserved_after_training_mib: Option<f64>,
    pub device: String,
}

fn mib(device: &Device) -> Option<f64> {
    crate::device::reserved_bytes(device).map(|b| b as f64 / 1048576.0)
}

/// Times the critic of `cfg` (on a π backbone) on `device`.
pub fn run(
    cfg: &CriticConfig,
    bc: &PiBenchConfig,
    device: &Device,
    progress: &dyn Fn(&str),
) -> PiBench {
    let pi = cfg.pi.as_ref().expect("a critic on a π backbone");
    let critic_cfg = cfg.pi_critic().expect("a critic on a π backbone");
    progress("building the model");
    let t = Instant::now();
    let critic = crate::seeding::seeded(device, 0, || cfg.init(device));
    let init_seconds = t.elapsed().as_secs_f64();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let h = cfg.horizon;
    let noise = |rng: &mut ChaCha8Rng, k: usize| {
        Tensor::<2>::from_data(TensorData::new(normals(rng, k * h), [k, h]), device)
    };
    let sync = |t: Tensor<2>| {
        let _ = t.into_data();
    };
    let obs = input(cfg, 1, &mut rng, device);
    progress("one chunk");
    let n1 = noise(&mut rng, 1);
    let one_chunk = time(bc.repeat, || sync(critic.scores(&obs, n1.clone())));
    progress("K candidates");
    let k = bc.candidates.max(1);
    let cands = input(cfg, k, &mut rng, device).actions;
    let nk = noise(&mut rng, k);
    let k_chunks = time(bc.repeat, || {
        sync(critic.score_candidates(&obs, cands.clone(), nk.clone()))
    });
    progress("one chunk, uncached");
    let one_chunk_uncached = time(bc.repeat.div_ceil(2), || {
        sync(critic.scores_uncached(&obs, n1.clone()))
    });
    let device_reserved_after_scoring_mib = mib(device);
    drop(critic);

    let train_step = (bc.train_batch > 0).then(|| {
        progress("training steps");
        let ad = device.clone().autodiff();
        let b = bc.train_batch;
        let mut model =
            Some(crate::seeding::seeded(&ad, 0, || cfg.init(&ad)).with_frozen_parts(cfg));
        let x = input(cfg, b, &mut rng, &ad);
        let labels: Vec<f32> = (0..b * h)
            .map(|i| ((i / 7) % 5 == 0) as u8 as f32)
            .collect();
        let y = Tensor::<2>::from_data(TensorData::new(labels, [b, h]), &ad);
        let mask = Tensor::<2>::ones([b, h], &ad);
        let n = Tensor::<2>::from_data(TensorData::new(normals(&mut rng, b * h), [b, h]), &ad);
        let t = Tensor::<1>::full([b], 0.5, &ad);
        let mut trainer = Trainer::new(OptimConfig::new().with_warmup_steps(0));
        let mut step = || {
            let m = model.take().expect("the model between steps");
            let loss = m.loss(&x, y.clone(), mask.clone(), n.clone(), t.clone(), 1.0);
            model = Some(trainer.step_module(m, loss).0);
        };
        time(bc.train_steps.max(1), &mut step)
    });
    PiBench {
        backbone: pi.init.label().to_string(),
        parameters: critic_cfg.num_params(),
        new_parameters: critic_cfg.new_params(),
        bf16: pi.bf16,
        frozen_vision: pi.freeze_vision,
        frozen_language: pi.freeze_language,
        prefix_tokens: cfg.cameras * cfg.patches_per_camera() + cfg.text_len + h,
        flow_steps: cfg.flow_steps,
        init_seconds,
        one_chunk,
        candidates: k,
        k_chunks,
        one_chunk_uncached,
        device_reserved_after_scoring_mib,
        train_batch: bc.train_batch,
        train_step,
        device_reserved_after_training_mib: mib(device),
        device: crate::device::name(device),
    }
}
