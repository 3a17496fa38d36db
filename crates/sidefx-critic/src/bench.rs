//! Critic timings: scoring one chunk and K candidates with the flow head,
//! what the prefix cache saves, training throughput and peak memory. The
//! weights are freshly initialised: timings do not depend on their values.

use crate::draws::{flow_time, normals};
use crate::fit::{Goal, NoCheckpoints, Objective, RunState, Schedule, fit};
use crate::judge::score_candidates;
use crate::model::{Critic, CriticConfig, ModelInput};
use crate::optim::{OptimConfig, Trainer};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sidefx_core::Quiet;
use std::ops::Range;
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
    /// K candidates on one thread.
    pub k_chunks: Timing,
    /// K candidates, their parts on two threads.
    pub k_chunks_two_threads: Timing,
    /// One chunk, recomputing the prefix at every flow step.
    pub one_chunk_uncached: Timing,
    /// K candidates, recomputing their prefixes at every flow step.
    pub k_chunks_uncached: Timing,
    /// The same model in the staged prefix layout (one observation
    /// encoding for all K): one chunk, K on one thread, K on two.
    pub staged_one_chunk: Timing,
    pub staged_k_chunks: Timing,
    pub staged_k_chunks_two_threads: Timing,
    pub cache_speedup: f64,
    /// Training samples per second through the training loop, per timed
    /// window, computing the batch's parts on one thread.
    pub train_samples_per_s: Timing,
    /// The same on two threads.
    pub train_samples_per_s_two_threads: Timing,
    /// Two-thread over one-thread training throughput (medians).
    pub train_speedup: f64,
    /// What this machine gives two threads of independent arithmetic: twice
    /// the work in the same time would be 2. The ceiling of the speed-ups
    /// above.
    pub cpu_two_thread_scaling: f64,
    pub peak_rss_mib: Option<f64>,
    /// The device timed, as it names itself.
    pub device: String,
    /// What the device's allocator holds after the runs (GPU backends;
    /// its pools keep what they reserved, so this is their high-water mark).
    pub device_reserved_mib: Option<f64>,
}

pub(crate) fn input(
    cfg: &CriticConfig,
    b: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> ModelInput {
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
    ModelInput {
        camera_features: None,
        images: Tensor::from_data(TensorData::new(images, [b, cfg.cameras, 3, s, s]), device),
        text: Tensor::<2, Int>::from_data(TensorData::new(text, [b, cfg.text_len]), device),
        state: Tensor::from_data(TensorData::new(state, [b, cfg.state_dim]), device),
        actions: Tensor::from_data(
            TensorData::new(actions, [b, cfg.horizon, cfg.action_dim]),
            device,
        ),
        environment: None,
    }
}

pub(crate) fn time(repeat: usize, mut f: impl FnMut()) -> Timing {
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

/// A flow critic's loss on one fixed random batch, with each step's labels,
/// flow times and noise drawn from the step.
struct BenchObjective<'a> {
    cfg: &'a CriticConfig,
    input: ModelInput,
    batch: usize,
    device: Device,
}

impl Objective for BenchObjective<'_> {
    type Model = Critic;
    /// Flow noise `[b, H]` and times `[b]`.
    type Draw = (Vec<f32>, Vec<f32>);

    fn batch_size(&self) -> usize {
        self.batch
    }

    fn draw(&self, step: usize) -> Self::Draw {
        let mut rng = ChaCha8Rng::seed_from_u64(step as u64);
        let noise = normals(&mut rng, self.batch * self.cfg.horizon);
        let t = (0..self.batch)
            .map(|_| flow_time(rng.random::<f64>()) as f32)
            .collect();
        (noise, t)
    }

    fn loss(&self, critic: &Critic, (noise, t): &Self::Draw, part: Range<usize>) -> Tensor<1> {
        let (h, b, dev) = (self.cfg.horizon, part.len(), &self.device);
        let rows = |x: Tensor<2>| x.narrow(0, part.start, b);
        let input = ModelInput {
            camera_features: None,
            images: self.input.images.clone().narrow(0, part.start, b),
            text: self.input.text.clone().narrow(0, part.start, b),
            state: rows(self.input.state.clone()),
            actions: self.input.actions.clone().narrow(0, part.start, b),
            environment: None,
        };
        let labels: Vec<f32> = (part.start * h..part.end * h)
            .map(|i| ((i / 7) % 5 == 0) as u8 as f32)
            .collect();
        critic.loss(
            &input,
            Tensor::from_data(TensorData::new(labels, [b, h]), dev),
            Tensor::ones([b, h], dev),
            Tensor::from_data(
                TensorData::new(noise[part.start * h..part.end * h].to_vec(), [b, h]),
                dev,
            ),
            Tensor::from_data(TensorData::new(t[part].to_vec(), [b]), dev),
            1.0,
        )
    }

    fn measures(&self) -> Option<(&'static str, Goal)> {
        None
    }

    fn validate(&self, _: &Critic) -> f64 {
        f64::NAN
    }
}

/// Work done by two threads at once over one thread's, for a fixed amount
/// of dependent floating-point arithmetic per thread (no memory traffic).
fn cpu_scaling() -> f64 {
    fn spin() -> f64 {
        let mut x = 1.0f64;
        for i in 0..60_000_000u64 {
            x = x.mul_add(1.000_000_1, (i & 7) as f64 * 1e-9);
        }
        std::hint::black_box(x)
    }
    let timed = |threads: usize| {
        let t = Instant::now();
        crate::parallel::map_ordered(threads, threads, &|_| spin());
        t.elapsed().as_secs_f64()
    };
    timed(1); // warm-up
    let one = timed(1);
    2.0 * one / timed(2)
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
    let on = |threads: usize| {
        time(bc.repeat.div_ceil(2), || {
            let _ = score_candidates(&critic, &obs, cands.clone(), nk.clone(), threads);
        })
    };
    let k_chunks = on(1);
    progress("K candidates, two threads");
    let k_chunks_two_threads = on(2);
    progress("K candidates uncached");
    let batched = ModelInput {
        camera_features: None,
        images: obs.images.clone().repeat_dim(0, k),
        text: obs.text.clone().repeat_dim(0, k),
        state: obs.state.clone().repeat_dim(0, k),
        actions: cands.clone(),
        environment: None,
    };
    let k_chunks_uncached = time(bc.repeat.div_ceil(4), || {
        sync(critic.scores_uncached(&batched, nk.clone()))
    });
    progress("staged layout");
    let staged_cfg = cfg
        .clone()
        .with_prefix_layout(crate::model::PrefixLayout::Staged);
    let staged = crate::seeding::seeded(device, 0, || staged_cfg.init(device));
    let staged_one_chunk = time(bc.repeat, || sync(staged.scores(&obs, n1.clone())));
    let staged_on = |threads: usize| {
        time(bc.repeat.div_ceil(2), || {
            let _ = score_candidates(&staged, &obs, cands.clone(), nk.clone(), threads);
        })
    };
    let staged_k_chunks = staged_on(1);
    let staged_k_chunks_two_threads = staged_on(2);

    progress("training");
    let ad = device.clone().autodiff();
    let b = bc.train_batch.max(1);
    let objective = BenchObjective {
        cfg,
        input: input(cfg, b, &mut rng, &ad),
        batch: b,
        device: ad.clone(),
    };
    let steps = bc.train_steps.max(1);
    let rates = |threads: usize| {
        let mut model = crate::seeding::seeded(&ad, 0, || cfg.init(&ad));
        let mut trainer = Trainer::new(OptimConfig::new());
        let schedule = |max_steps| Schedule {
            max_steps,
            eval_every: usize::MAX,
            patience: usize::MAX,
            min_steps: 0,
            threads,
            ema: 0.0,
        };
        let mut window = |max_steps| {
            let state = RunState::new(Goal::Minimise);
            let fitted = fit(
                &objective,
                model.clone(),
                None,
                &mut trainer,
                state,
                &schedule(max_steps),
                &mut NoCheckpoints,
                &ad,
                &Quiet,
            )
            .unwrap_or_else(|never| match never {});
            model = fitted.model;
            (fitted.steps_run * b) as f64 / fitted.step_seconds.max(1e-9)
        };
        window(1); // warm-up
        Timing::of((0..bc.train_repeat.max(1)).map(|_| window(steps)).collect())
    };
    let train_samples_per_s = rates(1);
    progress("training, two threads");
    let train_samples_per_s_two_threads = rates(2);

    CriticBench {
        parameters: burn::module::Module::num_params(&critic),
        prefix_tokens: cfg.prefix_len(),
        flow_steps: cfg.flow_steps,
        cache_speedup: one_chunk_uncached.median / one_chunk.median,
        one_chunk,
        candidates: k,
        k_chunks,
        k_chunks_two_threads,
        one_chunk_uncached,
        k_chunks_uncached,
        staged_one_chunk,
        staged_k_chunks,
        staged_k_chunks_two_threads,
        train_speedup: train_samples_per_s_two_threads.median / train_samples_per_s.median,
        cpu_two_thread_scaling: cpu_scaling(),
        train_samples_per_s,
        train_samples_per_s_two_threads,
        peak_rss_mib: sidefx_dataset::bench::peak_rss_mib(),
        device: crate::device::name(device),
        device_reserved_mib: crate::device::reserved_bytes(device).map(|b| b as f64 / 1048576.0),
    }
}
