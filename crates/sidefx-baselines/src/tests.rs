use crate::burn;
use crate::logpzo::LogpZoConfig;
use crate::policy::PolicyConfig;
use crate::rnd::RndConfig;
use burn::module::Module;
use burn::tensor::{Device, Gradients, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sidefx_critic::draws::normals;
use sidefx_critic::grads::coverage;
use sidefx_critic::model::{CriticConfig, HeadKind, ModelInput};
use sidefx_critic::optim::{OptimConfig, Trainer};
use sidefx_critic::seeding::seeded;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn t2(v: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v, shape), device)
}

fn t3(v: Vec<f32>, shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v, shape), device)
}

fn uniform(r: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect()
}

/// A random batch of `b` observations and chunks for `cfg`.
fn input(cfg: &CriticConfig, b: usize, seed: u64, device: &Device) -> ModelInput {
    let mut r = rng(seed);
    let s = cfg.image_size;
    let images: Vec<f32> = (0..b * cfg.cameras * 3 * s * s)
        .map(|_| r.random_range(0.0f32..1.0))
        .collect();
    let text: Vec<i64> = (0..b * cfg.text_len)
        .map(|_| r.random_range(1i64..200))
        .collect();
    ModelInput {
        camera_features: None,
        images: Tensor::from_data(TensorData::new(images, [b, cfg.cameras, 3, s, s]), device),
        text: Tensor::<2, Int>::from_data(TensorData::new(text, [b, cfg.text_len]), device),
        state: t2(
            uniform(&mut r, b * cfg.state_dim),
            [b, cfg.state_dim],
            device,
        ),
        actions: t3(
            uniform(&mut r, b * cfg.horizon * cfg.action_dim),
            [b, cfg.horizon, cfg.action_dim],
            device,
        ),
        environment: None,
    }
}

fn policy_cfg() -> PolicyConfig {
    PolicyConfig::new(CriticConfig::tiny(HeadKind::Flow))
}

fn assert_all_grads<M: Module>(m: &M, grads: &Gradients) {
    let v = coverage(m, grads);
    assert!(v.total > 0);
    assert!(v.missing.is_empty(), "no gradient: {:?}", v.missing);
}

#[test]
fn the_policy_samples_chunks_deterministically_and_every_parameter_learns() {
    let device = Device::flex().autodiff();
    let cfg = policy_cfg();
    let base = &cfg.base;
    let p = cfg.init(&device);
    let x = input(base, 3, 1, &device);
    let (h, a) = (base.horizon, base.action_dim);
    let noise = t3(normals(&mut rng(2), 3 * h * a), [3, h, a], &device);
    let mask = Tensor::<2>::ones([3, h], &device);
    let t = Tensor::<1>::from_floats([0.2, 0.5, 0.9], &device);
    let grads = p.loss(&x, mask, noise.clone(), t).backward();
    assert_all_grads(&p, &grads);
    let plain = p.valid();
    let xv = input(base, 3, 1, &Device::flex());
    let nv = noise.inner();
    let one = plain.sample(&xv, nv.clone());
    assert_eq!(one.dims(), [3, h, a]);
    let again = plain.sample(&xv, nv);
    assert_eq!(one.into_data(), again.into_data());
    assert_eq!(plain.features(&xv).dims(), [3, cfg.feature_dim()]);
}

#[test]
fn the_policy_learns_to_reproduce_a_demonstrated_chunk() {
    let device = Device::flex().autodiff();
    let cfg = policy_cfg();
    let base = &cfg.base;
    let (h, a) = (base.horizon, base.action_dim);
    // Seeded: an unseeded draw depends on what tests on other threads drew.
    let mut p = seeded(&device, 1, || cfg.init(&device));
    let mut x = input(base, 4, 3, &device);
    // each demonstration ramps every joint from 0 to its state value
    let ramp = Tensor::<1>::from_floats(
        (0..h)
            .map(|i| (i + 1) as f32 / h as f32)
            .collect::<Vec<_>>()
            .as_slice(),
        &device,
    );
    x.actions = ramp.unsqueeze_dims::<3>(&[0, 2]) * x.state.clone().unsqueeze_dim::<3>(1);
    let mut trainer = Trainer::new(
        OptimConfig::new()
            .with_lr(3e-3)
            .with_warmup_steps(5)
            .with_total_steps(300),
    );
    let mask = Tensor::<2>::ones([4, h], &device);
    let mut r = rng(4);
    for _ in 0..300 {
        let noise = t3(normals(&mut r, 4 * h * a), [4, h, a], &device);
        let t: Vec<f32> = (0..4).map(|_| r.random_range(0.0f32..1.0)).collect();
        let t = Tensor::<1>::from_floats(t.as_slice(), &device);
        let loss = p.loss(&x, mask.clone(), noise, t);
        p = trainer.step_module(p, loss).0;
    }
    let plain = p.valid();
    let xv = x.clone();
    let xv = ModelInput {
        camera_features: None,
        images: xv.images.inner(),
        text: xv.text.inner(),
        state: xv.state.inner(),
        actions: xv.actions.inner(),
        environment: None,
    };
    let noise = t3(normals(&mut rng(9), 4 * h * a), [4, h, a], &Device::flex());
    let err = |chunk: Tensor<3>| {
        (chunk - xv.actions.clone())
            .abs()
            .mean()
            .into_scalar::<f32>()
    };
    let trained = err(plain.sample(&xv, noise.clone()));
    let flex = Device::flex();
    let untrained = err(seeded(&flex, 1, || cfg.init(&flex)).sample(&xv, noise));
    // the demonstrated actions have mean |a| ≈ 0.25
    assert!(
        trained < 0.08 && trained < untrained / 4.0,
        "{trained} vs {untrained}"
    );
}

/// Trains `steps` of logpZO on features drawn around 0; returns the model.
fn trained_logpzo(d: usize, steps: usize) -> crate::logpzo::LogpZo {
    let device = Device::flex().autodiff();
    let cfg = LogpZoConfig::new(d).with_hidden(64).with_depth(2);
    let mut m = seeded(&device, 2, || cfg.init(&device));
    let mut trainer = Trainer::new(
        OptimConfig::new()
            .with_lr(3e-3)
            .with_warmup_steps(10)
            .with_total_steps(steps),
    );
    let mut r = rng(5);
    let b = 64;
    for _ in 0..steps {
        let x0: Vec<f32> = normals(&mut r, b * d).iter().map(|v| 0.3 * v).collect();
        let x1 = normals(&mut r, b * d);
        let t: Vec<f32> = (0..b).map(|_| r.random_range(0.0f32..1.0)).collect();
        let loss = m.loss(
            t2(x0, [b, d], &device),
            t2(x1, [b, d], &device),
            Tensor::<1>::from_floats(t.as_slice(), &device),
        );
        m = trainer.step_module(m, loss).0;
    }
    m.valid()
}

#[test]
fn logpzo_scores_rise_under_a_shift_of_the_observations() {
    let d = 8;
    let m = trained_logpzo(d, 400);
    let device = Device::flex();
    let mut r = rng(6);
    let score = |shift: f32, r: &mut ChaCha8Rng| {
        let x: Vec<f32> = normals(r, 256 * d)
            .iter()
            .map(|v| 0.3 * v + shift)
            .collect();
        m.score(t2(x, [256, d], &device))
            .mean()
            .into_scalar::<f32>()
    };
    let (clean, shifted) = (score(0.0, &mut r), score(1.0, &mut r));
    // at the data, Z is about standard normal: ‖Z‖² ≈ d
    assert!(clean < 2.0 * d as f32, "{clean}");
    assert!(shifted > 2.0 * clean, "{shifted} vs {clean}");
}

#[test]
fn rnd_errs_less_on_training_chunks_than_on_perturbed_ones() {
    let device = Device::flex().autodiff();
    let (d, h, a, n) = (6, 10, 3, 32);
    let cfg = RndConfig::new(d, h, a).with_hidden(64).with_depth(2);
    let mut m = seeded(&device, 3, || cfg.init(&device));
    let mut r = rng(7);
    let feats = uniform(&mut r, n * d);
    // smooth training chunks: each a ramp from its features
    let chunks: Vec<f32> = (0..n)
        .flat_map(|i| {
            let f = feats[i * d];
            (0..h * a).map(move |j| (f * (j as f32 / (h * a) as f32)).tanh())
        })
        .collect();
    let x = t2(feats.clone(), [n, d], &device);
    let c = t3(chunks.clone(), [n, h, a], &device);
    let mask = Tensor::<2>::ones([n, h], &device);
    let mut trainer = Trainer::new(
        OptimConfig::new()
            .with_lr(3e-3)
            .with_warmup_steps(10)
            .with_total_steps(300),
    );
    let before = m
        .valid()
        .score(x.clone().inner(), c.clone().inner(), mask.clone().inner());
    let grads = m.loss(x.clone(), c.clone(), mask.clone()).backward();
    // the target is frozen: only the predictor learns
    let v = coverage(&m.target, &grads);
    assert_eq!(v.missing.len(), v.total, "the target must get no gradient");
    assert_all_grads(&m.predictor, &grads);
    let target_before = m.target.clone().valid().layers[0].weight.val().into_data();
    for _ in 0..300 {
        let loss = m.loss(x.clone(), c.clone(), mask.clone());
        m = trainer.step_module(m, loss).0;
    }
    let m = m.valid();
    assert_eq!(m.target.layers[0].weight.val().into_data(), target_before);
    let device = Device::flex();
    let xv = t2(feats, [n, d], &device);
    let trained = m.score(
        xv.clone(),
        t3(chunks.clone(), [n, h, a], &device),
        mask.clone().inner(),
    );
    let perturbed: Vec<f32> = chunks
        .iter()
        .zip(uniform(&mut r, n * h * a))
        .map(|(c, u)| c + 0.5 * u)
        .collect();
    let off = m.score(xv, t3(perturbed, [n, h, a], &device), mask.inner());
    let mean = |t: Tensor<1>| t.mean().into_scalar::<f32>();
    let (on, off, before) = (mean(trained), mean(off), mean(before));
    assert!(on < before / 3.0, "training error {on}, untrained {before}");
    assert!(off > 2.0 * on, "perturbed {off} vs training {on}");
}

#[test]
fn an_rnd_score_over_a_partial_window_is_its_mean_step_error_times_h() {
    let device = Device::flex();
    let (d, h, a) = (4, 6, 2);
    let cfg = RndConfig::new(d, h, a).with_hidden(16).with_depth(2);
    let m = seeded(&device, 5, || cfg.init(&device));
    let mut r = rng(9);
    let x = t2(uniform(&mut r, d), [1, d], &device);
    let c = t3(uniform(&mut r, h * a), [1, h, a], &device);
    let e = m
        .step_errors(x.clone(), c.clone())
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    // two real steps of six: the score does not shrink with the padding
    let mask = t2(vec![1.0, 1.0, 0.0, 0.0, 0.0, 0.0], [1, h], &device);
    let partial = m.score(x.clone(), c.clone(), mask).into_scalar::<f32>();
    assert!((partial - (e[0] + e[1]) / 2.0 * h as f32).abs() < 1e-4);
    let whole = m
        .score(x, c, Tensor::ones([1, h], &device))
        .into_scalar::<f32>();
    assert!((whole - e.iter().sum::<f32>()).abs() < 1e-4);
}

#[test]
fn each_task_with_enough_calibration_episodes_gets_its_own_band() {
    use crate::faildetect::task_bands;
    let mut r = rng(4);
    let mut episodes = Vec::new();
    for (task, scale, n) in [("calm", 1.0, 12), ("busy", 10.0, 12), ("rare", 5.0, 2)] {
        for _ in 0..n {
            let s: Vec<f64> = (0..8)
                .map(|_| scale * (1.0 + r.random_range(0.0..0.5)))
                .collect();
            episodes.push((task.to_string(), s.clone(), s));
        }
    }
    let band = crate::faildetect::FailDetectConfig::default().band;
    let bands = task_bands(&episodes, &band, 5).unwrap();
    assert_eq!(bands.keys().collect::<Vec<_>>(), ["busy", "calm"]);
    let (calm, busy) = (&bands["calm"].0, &bands["busy"].0);
    for k in 0..8 {
        assert!(
            busy.upper(k) > 5.0 * calm.upper(k),
            "window {k}: {} vs {}",
            busy.upper(k),
            calm.upper(k)
        );
        assert!(calm.upper(k) >= 1.0);
    }
}
