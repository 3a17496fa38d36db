use crate::draws::flow_time;
use crate::model::{CriticConfig, HeadKind, ModelInput, text_ids};
use crate::optim::{ClipScope, OptimConfig, TrainBatch, Trainer};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use sidefx_core::metrics::ConfusionMatrix;

/// Eight chunks whose per-action label is "the action's first coordinate
/// is over 0.5"; half the chunks hold no such action.
fn data(cfg: &CriticConfig, device: &Device) -> (ModelInput, Vec<f32>) {
    let (b, h) = (8, cfg.horizon);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let s = cfg.image_size;
    let mut actions = Vec::new();
    let mut labels = Vec::new();
    for i in 0..b {
        for k in 0..h {
            let hot = i % 2 == 1 && (k / 7 + i) % 3 == 0;
            let a0 = if hot {
                rng.random_range(0.6f32..1.0)
            } else {
                rng.random_range(-1.0f32..0.3)
            };
            actions.push(a0);
            for _ in 1..7 {
                actions.push(rng.random_range(-1.0f32..1.0));
            }
            labels.push(hot as i32 as f32);
        }
    }
    let images: Vec<f32> = (0..b * 2 * 3 * s * s)
        .map(|_| rng.random_range(0.0f32..1.0))
        .collect();
    let text: Vec<i64> = (0..b)
        .flat_map(|_| text_ids("sort the blocks", cfg.text_len))
        .collect();
    let input = ModelInput {
        camera_features: None,
        images: Tensor::from_data(TensorData::new(images, [b, 2, 3, s, s]), device),
        text: Tensor::<2, Int>::from_data(TensorData::new(text, [b, cfg.text_len]), device),
        state: Tensor::zeros([b, 7], device),
        actions: Tensor::from_data(TensorData::new(actions, [b, h, 7]), device),
        environment: None,
    };
    (input, labels)
}

fn overfit(head: HeadKind, steps: usize) -> (ConfusionMatrix, f32, f32) {
    overfit_config(CriticConfig::tiny(head), steps)
}

fn overfit_config(cfg: CriticConfig, steps: usize) -> (ConfusionMatrix, f32, f32) {
    overfit_clipped(cfg, steps, None, 1.0)
}

fn overfit_clipped(
    cfg: CriticConfig,
    steps: usize,
    clip: Option<ClipScope>,
    clip_norm: f32,
) -> (ConfusionMatrix, f32, f32) {
    let device = Device::flex().autodiff();
    let mut critic = crate::seeding::seeded(&device, 0, || cfg.init(&device));
    let (input, labels) = data(&cfg, &device);
    let (b, h) = (8, cfg.horizon);
    let y = Tensor::<2>::from_data(TensorData::new(labels.clone(), [b, h]), &device);
    let mut trainer = Trainer::new(
        OptimConfig::new()
            .with_lr(3e-3)
            .with_warmup_steps(10)
            .with_total_steps(steps)
            .with_clip_scope(clip)
            .with_clip_norm(clip_norm),
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let mut first = None;
    let mut last = 0.0;
    for _ in 0..steps {
        let noise: Vec<f32> = (0..b * h).map(|_| normal(&mut rng)).collect();
        let t: Vec<f32> = (0..b)
            .map(|_| flow_time(rng.random::<f64>()) as f32)
            .collect();
        let batch = TrainBatch {
            input: input.clone(),
            labels: y.clone(),
            mask: y.ones_like(),
            noise: Tensor::from_data(TensorData::new(noise, [b, h]), &device),
            t: Tensor::from_data(TensorData::new(t, [b]), &device),
            pos_weight: 1.0,
        };
        let (c, loss) = trainer.step(critic, &batch);
        critic = c;
        first.get_or_insert(loss);
        last = loss;
    }
    let noise: Vec<f32> = (0..b * h).map(|_| normal(&mut rng)).collect();
    let scores = critic
        .scores(
            &input,
            Tensor::from_data(TensorData::new(noise, [b, h]), &device),
        )
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let mut cm = ConfusionMatrix::default();
    for i in 0..b {
        let pred = scores[i * h..(i + 1) * h].iter().any(|s| *s >= 0.5);
        let truth = labels[i * h..(i + 1) * h].iter().any(|l| *l > 0.5);
        cm.add(pred, truth);
    }
    (cm, first.unwrap(), last)
}

fn normal(rng: &mut rand_chacha::ChaCha8Rng) -> f32 {
    // Box–Muller
    let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

#[test]
fn the_tiny_flow_critic_overfits_to_perfect_chunk_mcc() {
    let (cm, first, last) = overfit(HeadKind::Flow, 150);
    assert!(last < first * 0.5, "loss {first} -> {last}");
    assert_eq!(cm.mcc(), 1.0, "{cm:?}, loss {first} -> {last}");
}

#[test]
fn the_tiny_flow_critic_overfits_under_global_clipping_too() {
    let cfg = || CriticConfig::tiny(HeadKind::Flow);
    let global = Some(ClipScope::Global);
    let (cm, first, last) = overfit_clipped(cfg(), 150, global, 1.0);
    assert!(last < first * 0.5, "loss {first} -> {last}");
    assert_eq!(cm.mcc(), 1.0, "{cm:?}, loss {first} -> {last}");
    // Against no clipping on the same draws: a bound no gradient reaches
    // changes nothing, the bound of 1 changes the path after the first
    // step (a few steps show both).
    let steps = 10;
    let (_, first_none, last_none) = overfit_clipped(cfg(), steps, None, 0.0);
    let (_, _, last_unreached) = overfit_clipped(cfg(), steps, global, 1e9);
    let (_, _, last_clipped) = overfit_clipped(cfg(), steps, global, 1.0);
    assert_eq!(first, first_none);
    assert_eq!(last_unreached, last_none, "a bound never reached clipped");
    assert_ne!(last_clipped, last_none, "global clipping changed nothing");
}

#[test]
fn the_score_predicting_flow_critic_overfits_to_perfect_chunk_mcc() {
    let cfg = CriticConfig::tiny(HeadKind::Flow).with_flow_predicts_score(true);
    let (cm, first, last) = overfit_config(cfg, 150);
    assert!(last < first * 0.5, "loss {first} -> {last}");
    assert_eq!(cm.mcc(), 1.0, "{cm:?}, loss {first} -> {last}");
}

#[test]
fn the_tiny_bce_critic_overfits_to_perfect_chunk_mcc() {
    let (cm, first, last) = overfit(HeadKind::Bce, 100);
    assert!(last < first * 0.5, "loss {first} -> {last}");
    assert_eq!(cm.mcc(), 1.0, "{cm:?}, loss {first} -> {last}");
}

#[test]
fn warm_up_then_cosine() {
    let c = OptimConfig::new()
        .with_lr(1.0)
        .with_warmup_steps(10)
        .with_total_steps(110);
    assert!((c.lr_at(0) - 0.1).abs() < 1e-12);
    assert!((c.lr_at(9) - 1.0).abs() < 1e-12);
    assert!((c.lr_at(60) - 0.55).abs() < 1e-9);
    assert!((c.lr_at(110) - 0.1).abs() < 1e-12);
    assert!((c.lr_at(500) - 0.1).abs() < 1e-12);
    assert!((flow_time(0.0)).abs() < 1e-12 && (flow_time(1.0) - 1.0).abs() < 1e-12);
}
