//! The GPU backends against Flex, on the same weights and inputs: the
//! critic's forward pass, one flow-matching training step, `judge`, and the
//! prefix cache. CI runs these on lavapipe (Mesa's Vulkan on the CPU), which
//! runs the real GPU path: cubecl's kernels compiled to SPIR-V, fusion,
//! autotuning and device buffers. `SIDEFX_TEST_DEVICE` picks another device
//! (`scripts/gpu-check` runs them on `cuda`). On lavapipe nearly all of
//! their time is compiling kernels (a training step compiles about 250), so
//! `scripts/test` runs them with the minimal autotune level.
//!
//! Tolerances. Both backends compute in f32; they differ in the order of
//! every reduction (matmul tiles, softmax and norm sums, fused kernels) and
//! in fused multiply-adds, each worth a few ulps (~1e-7 relative). On
//! lavapipe the largest differences measured were 2.4e-7 (a velocity),
//! 1.5e-7 (BCE scores), 7.5e-8 (flow scores after ten Euler steps) and
//! 1.2e-7 (the prefix cache). The bound on outputs, 1e-4, leaves a GPU's
//! tensor-core tiles and other sums a few hundred times that room, and is
//! far below any difference that matters: a score crosses the 0.5
//! threshold by it only when it is that close to the threshold already.

use crate::backbone::BackboneConfig;
use crate::block::BlockConfig;
use crate::device::DeviceSpec;
use crate::mask::prefix_suffix;
use crate::model::{CriticConfig, HeadKind, ModelInput};
use crate::optim::{OptimConfig, TrainBatch, Trainer};
use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Scores, velocities and backbone outputs: absolute, on values of order 1.
const OUTPUT_TOL: f32 = 1e-4;
/// Gradients, relative to the largest: the sums of a backward pass (over
/// the batch, the sequence, the heads) differ by their order.
const GRAD_TOL: f32 = 1e-4;
/// Parameters after one AdamW step, on top of what the gradients'
/// difference moves them (see the test): a few ulps of values of order 1.
const PARAM_TOL: f32 = 1e-6;

fn gpu() -> Device {
    let default = if cfg!(feature = "vulkan") {
        "vulkan"
    } else {
        "cuda"
    };
    let name = std::env::var("SIDEFX_TEST_DEVICE").unwrap_or_else(|_| default.to_string());
    let spec: DeviceSpec = name.parse().unwrap();
    let device = spec.open().unwrap_or_else(|e| panic!("{e}"));
    eprintln!("GPU tests on {spec}: {}", crate::device::name(&device));
    device
}

fn uniform(rng: &mut ChaCha8Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

/// Largest |a − b|, after checking the shapes agree and nothing is NaN.
fn worst(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    assert!(a.iter().chain(b).all(|v| v.is_finite()), "a NaN or inf");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The same host data as a model input on `device`.
struct HostInput {
    images: Vec<f32>,
    text: Vec<i64>,
    state: Vec<f32>,
    actions: Vec<f32>,
    b: usize,
}

impl HostInput {
    fn new(cfg: &CriticConfig, b: usize, seed: u64) -> HostInput {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let s = cfg.image_size;
        HostInput {
            images: uniform(&mut rng, b * cfg.cameras * 3 * s * s, -1.0, 1.0),
            text: (0..b)
                .flat_map(|i| {
                    let words = ["push the blue block left", "stack the red blocks"];
                    crate::model::text_ids(words[i % 2], cfg.text_len)
                })
                .collect(),
            state: uniform(&mut rng, b * cfg.state_dim, -1.0, 1.0),
            actions: uniform(&mut rng, b * cfg.horizon * cfg.action_dim, -1.0, 1.0),
            b,
        }
    }

    fn on(&self, cfg: &CriticConfig, device: &Device) -> ModelInput {
        let (b, s) = (self.b, cfg.image_size);
        ModelInput {
            camera_features: None,
            images: Tensor::from_data(
                TensorData::new(self.images.clone(), [b, cfg.cameras, 3, s, s]),
                device,
            ),
            text: Tensor::<2, Int>::from_data(
                TensorData::new(self.text.clone(), [b, cfg.text_len]),
                device,
            ),
            state: Tensor::from_data(
                TensorData::new(self.state.clone(), [b, cfg.state_dim]),
                device,
            ),
            actions: Tensor::from_data(
                TensorData::new(self.actions.clone(), [b, cfg.horizon, cfg.action_dim]),
                device,
            ),
            environment: None,
        }
    }
}

fn tensor2(v: &[f32], shape: [usize; 2], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), device)
}

/// Every float parameter's values, in traversal order.
fn params<M: Module>(m: &M) -> Vec<Vec<f32>> {
    struct Collect(Vec<Vec<f32>>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.push(values(p.val()));
        }
    }
    let mut c = Collect(Vec::new());
    m.visit(&mut c);
    c.0
}

/// Every float parameter's gradient, in the same order (zeros where the
/// backward pass did not reach it).
fn gradients<M: Module>(m: &M, grads: &burn::tensor::Gradients) -> Vec<Vec<f32>> {
    struct Collect<'a>(&'a burn::tensor::Gradients, Vec<Vec<f32>>);
    impl ModuleVisitor for Collect<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let v = p.val();
            let n = v.shape().num_elements();
            self.1
                .push(v.grad(self.0).map(values).unwrap_or_else(|| vec![0.0; n]));
        }
    }
    let mut c = Collect(grads, Vec::new());
    m.visit(&mut c);
    c.1
}

#[test]
fn the_prefix_cache_equals_the_joint_pass_on_the_gpu() {
    let gpu = gpu();
    let att = crate::attention::AttentionConfig::new(32, 4, 2, 8, 64);
    let plain = BackboneConfig::new(BlockConfig::new(att.clone(), 64), 3);
    let expert = plain.clone().with_expert(Some(BlockConfig::new(
        crate::attention::AttentionConfig::new(16, 4, 2, 8, 64),
        32,
    )));
    for c in [plain, expert] {
        let bb = c.init(&gpu);
        let (b, p, s) = (2, 9, 6);
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let pre = Tensor::<3>::from_data(
            TensorData::new(uniform(&mut rng, b * p * 32, -1.0, 1.0), [b, p, 32]),
            &gpu,
        );
        let w = c.suffix_width();
        let suf = Tensor::<3>::from_data(
            TensorData::new(uniform(&mut rng, b * s * w, -1.0, 1.0), [b, s, w]),
            &gpu,
        );
        let joint = bb.joint(pre.clone(), suf.clone(), Some(prefix_suffix(b, p, s, &gpu)));
        let cache = bb.encode_prefix(pre);
        let cached = bb.suffix(suf, &cache);
        let (j, c) = (values(joint), values(cached));
        assert!(j.iter().any(|v| v.abs() > 0.1), "outputs are not all ~0");
        let d = worst(&j, &c);
        eprintln!("prefix cache vs joint pass: {d:.2e}");
        assert!(d < OUTPUT_TOL, "{d}");
    }
}

#[test]
fn the_critic_forward_pass_matches_flex() {
    let gpu = gpu();
    let flex = Device::flex();
    for head in [HeadKind::Flow, HeadKind::Bce] {
        let cfg = CriticConfig::tiny(head);
        let on_flex = crate::seeding::seeded(&flex, 3, || cfg.init(&flex));
        let weights = crate::checkpoint::weights_of(std::path::Path::new("w"), &on_flex).unwrap();
        let on_gpu =
            crate::checkpoint::load_weights(std::path::Path::new("w"), cfg.init(&gpu), &weights)
                .unwrap();
        let host = HostInput::new(&cfg, 3, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let noise = uniform(&mut rng, 3 * cfg.horizon, -2.0, 2.0);
        let shape = [3, cfg.horizon];
        let flow = head == HeadKind::Flow;
        let scores = |c: &crate::model::Critic, d: &Device| {
            let x = host.on(&cfg, d);
            let cached = values(c.scores(&x, tensor2(&noise, shape, d)));
            // Recomputing the prefix at every flow step: the flow head's.
            let uncached = flow.then(|| values(c.scores_uncached(&x, tensor2(&noise, shape, d))));
            (cached, uncached)
        };
        let (flex_cached, flex_uncached) = scores(&on_flex, &flex);
        let (gpu_cached, gpu_uncached) = scores(&on_gpu, &gpu);
        let d = worst(&flex_cached, &gpu_cached);
        eprintln!("{head:?} scores, GPU vs Flex: {d:.2e}");
        assert!(d < OUTPUT_TOL, "{head:?}: {d}");
        if let (Some(flex_uncached), Some(gpu_uncached)) = (flex_uncached, gpu_uncached) {
            // The prefix cache on the GPU: the same scores as without it.
            let d = worst(&gpu_cached, &gpu_uncached);
            eprintln!("prefix cache vs none, on the GPU: {d:.2e}");
            assert!(d < OUTPUT_TOL, "cached vs uncached on the GPU: {d}");
            assert!(worst(&flex_cached, &flex_uncached) < OUTPUT_TOL);
            // One velocity evaluation: the forward pass itself.
            let t: Vec<f32> = vec![0.9, 0.5, 0.1];
            let velocity = |c: &crate::model::Critic, d: &Device| {
                let x = host.on(&cfg, d);
                let prefix = c.encode(&x);
                let t = Tensor::<1>::from_data(TensorData::new(t.clone(), [3]), d);
                values(c.velocity(&prefix, tensor2(&noise, shape, d), t))
            };
            let d = worst(&velocity(&on_flex, &flex), &velocity(&on_gpu, &gpu));
            eprintln!("velocity, GPU vs Flex: {d:.2e}");
            assert!(d < OUTPUT_TOL, "{d}");
        }
    }
}

#[test]
fn one_flow_training_step_matches_flex() {
    let gpu = gpu().autodiff();
    let flex = Device::flex().autodiff();
    let cfg = CriticConfig::tiny(HeadKind::Flow);
    // The same starting weights on both devices, as fresh leaves of each
    // device's autodiff graph: through burnpack bytes, as a checkpoint loads.
    let here = std::path::Path::new("start");
    let plain = Device::flex();
    let start = crate::seeding::seeded(&plain, 7, || cfg.init(&plain));
    let weights = crate::checkpoint::weights_of(here, &start).unwrap();
    let b = 4;
    let host = HostInput::new(&cfg, b, 8);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let h = cfg.horizon;
    let labels: Vec<f32> = (0..b * h)
        .map(|i| ((i / 7) % 3 == 0) as u8 as f32)
        .collect();
    let mask: Vec<f32> = (0..b * h)
        .map(|i| (i % h < h - 5 * (i / h)) as u8 as f32)
        .collect();
    let noise = crate::draws::normals(&mut rng, b * h);
    let t: Vec<f32> = (0..b)
        .map(|_| crate::draws::flow_time(rng.random_range(0.0..1.0)) as f32)
        .collect();
    let optim = OptimConfig::new().with_lr(1e-3).with_warmup_steps(0);
    let run = |d: &Device| {
        let batch = TrainBatch {
            input: host.on(&cfg, d),
            labels: tensor2(&labels, [b, h], d),
            mask: tensor2(&mask, [b, h], d),
            noise: tensor2(&noise, [b, h], d),
            t: Tensor::from_data(TensorData::new(t.clone(), [b]), d),
            pos_weight: 1.0,
        };
        let loss_of = |c: &crate::model::Critic| {
            let x = &batch;
            c.loss(
                &x.input,
                x.labels.clone(),
                x.mask.clone(),
                x.noise.clone(),
                x.t.clone(),
                1.0,
            )
        };
        let critic = crate::checkpoint::load_weights(here, cfg.init(d), &weights).unwrap();
        let loss = loss_of(&critic);
        let first = loss.clone().into_scalar::<f32>();
        let grads = loss.backward();
        let g = gradients(&critic, &grads);
        let grads = burn::optim::GradientsParams::from_grads(grads, &critic);
        let critic = Trainer::new(optim.clone()).apply(critic, grads);
        let after = loss_of(&critic).into_scalar::<f32>();
        (first, after, g, params(&critic))
    };
    let (flex_first, flex_after, flex_grads, flex_params) = run(&flex);
    let (gpu_first, gpu_after, gpu_grads, gpu_params) = run(&gpu);
    eprintln!("loss: Flex {flex_first} then {flex_after}; GPU {gpu_first} then {gpu_after}");
    assert!(flex_first.is_finite() && flex_first > 0.0);
    assert!(flex_after < flex_first, "the step lowers the batch's loss");
    let rel = |a: f32, b: f32| (a - b).abs() / a.abs().max(1e-6);
    assert!(rel(flex_first, gpu_first) < OUTPUT_TOL, "first loss");
    assert!(
        rel(flex_after, gpu_after) < OUTPUT_TOL,
        "loss after the step"
    );
    assert_eq!(flex_grads.len(), gpu_grads.len());
    assert_eq!(flex_params.len(), gpu_params.len());
    // Gradients against the largest anywhere: a parameter's gradient is a
    // sum over the batch and the sequence whose terms may cancel, leaving
    // it small while its rounding is that of the terms.
    let scale = flex_grads
        .iter()
        .flatten()
        .fold(0.0f32, |m, v| m.max(v.abs()));
    let (mut grad_worst, mut param_worst) = (0.0f32, 0.0f32);
    for (i, (fg, gg)) in flex_grads.iter().zip(&gpu_grads).enumerate() {
        let d = worst(fg, gg);
        grad_worst = grad_worst.max(d / scale);
        assert!(
            d <= GRAD_TOL * scale,
            "parameter {i}: gradient off by {d:.2e}, the largest is {scale:.2e}"
        );
        // AdamW's first update is lr·ĝ/(|ĝ| + ε) for the clipped gradient
        // ĝ: its slope in ĝ is at most lr/ε (100 here), so a gradient
        // that differs by δ near zero moves the update by up to 100·δ.
        // Clipping scales ĝ by a factor computed from a norm, equal to a
        // few ulps on both devices (the 1e-5 term).
        let slope = (optim.lr / 1e-5) as f32;
        let pairs = flex_params[i].iter().zip(&gpu_params[i]);
        for (j, ((pf, pg), (a, b))) in pairs.zip(fg.iter().zip(gg)).enumerate() {
            let allowed = PARAM_TOL + slope * ((a - b).abs() + 1e-5 * a.abs());
            let d = (pf - pg).abs();
            param_worst = param_worst.max(d / allowed);
            assert!(
                d <= allowed,
                "parameter {i}[{j}]: {pf} vs {pg}, gradient {a:e} vs {b:e}"
            );
        }
    }
    eprintln!(
        "gradients, GPU vs Flex: {grad_worst:.2e} of the largest; \
         parameters after the step: {param_worst:.2} of what the gradients' difference allows"
    );
}

#[test]
fn judge_on_the_gpu_matches_flex() {
    use crate::judge::TrainedCritic;
    use crate::processor::Observation;
    use crate::scoring::FlowStart;
    use crate::train::{BEST, TrainConfig, train};
    use sidefx_dataset::Dataset;
    use sidefx_dataset::synthetic::SyntheticConfig;

    let gpu = gpu();
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    SyntheticConfig {
        episodes: 6,
        min_len: 40,
        max_len: 60,
        image_height: 24,
        image_width: 24,
        seed: 5,
        ..SyntheticConfig::default()
    }
    .write(&root, sidefx_dataset::WriterConfig::default(), &mut |_| {})
    .unwrap();
    let ds = Dataset::open(&root).unwrap();
    let run = dir.path().join("run");
    let tc = TrainConfig {
        split: crate::split::SplitConfig {
            held_out: 2,
            val_fraction: 0.2,
            seed: 1,
        },
        stride: 8,
        val_stride: 8,
        min_val_chunks: 0,
        batch_size: 8,
        max_steps: 4,
        eval_every: 4,
        optim: OptimConfig::new().with_lr(3e-3).with_total_steps(4),
        threads: 1,
        ..TrainConfig::default()
    };
    let flex = Device::flex();
    let tiny = CriticConfig::tiny(HeadKind::Flow);
    train(&ds, tiny, tc, &run, false, &flex, &sidefx_core::Quiet).unwrap();
    let load = |d: &Device, start| {
        TrainedCritic::load(&run.join(BEST), d)
            .unwrap()
            .with_flow_start(start)
    };
    let spec = load(&flex, FlowStart::Median).meta.spec.clone();
    let frame = ds.frame(0, 3).unwrap();
    let obs = Observation {
        images: spec
            .cameras
            .iter()
            .map(|cam| match frame.get(cam) {
                Some(sidefx_dataset::Value::Image(img)) => (cam.clone(), img.to_rgb().unwrap()),
                other => panic!("{cam}: {other:?}"),
            })
            .collect(),
        state: vec![0.1; 7],
        instruction: "push the blue block into the zone".into(),
        environment: None,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let chunks: Vec<Vec<Vec<f32>>> = [50, 50, 20]
        .iter()
        .map(|&n| (0..n).map(|_| uniform(&mut rng, 7, -0.5, 0.5)).collect())
        .collect();
    for start in [FlowStart::Median, FlowStart::Noise] {
        let a = load(&flex, start).judge(&obs, &chunks).unwrap();
        let b = load(&gpu, start).judge(&obs, &chunks).unwrap();
        let d = worst(&a.scores.concat(), &b.scores.concat());
        eprintln!("judge {start:?}, GPU vs Flex: {d:.2e}");
        assert!(d < OUTPUT_TOL, "{start:?}: {d}");
        for (va, vb) in a.verdicts.iter().zip(&b.verdicts) {
            assert_eq!(va.actions, vb.actions);
            if (va.score - a.threshold).abs() > OUTPUT_TOL as f64 {
                assert_eq!(va.risky, vb.risky);
            }
        }
    }
}
