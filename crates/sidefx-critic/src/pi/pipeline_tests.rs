//! The π critic through the critic's own pipeline at test sizes: a
//! published-layout file and the tokenizer fixture in, the training loop
//! with a frozen vision tower, a checkpoint, evaluation on held-out
//! episodes.

use super::critic::PiInit;
use super::load::{Names, save};
use super::setup::{self, Freeze, PiKind, PiSize};
use crate::checkpoint;
use crate::data::DataSpec;
use crate::eval::{EvalConfig, evaluate};
use crate::model::{CriticConfig, HeadKind};
use crate::optim::OptimConfig;
use crate::split::SplitConfig;
use crate::train::{BEST, TrainConfig, train_on};
use burn::tensor::Device;
use sidefx_core::Quiet;
use sidefx_dataset::Dataset;
use sidefx_dataset::synthetic::SyntheticConfig;
use std::path::Path;

fn synthetic(dir: &Path) -> Dataset {
    let cfg = SyntheticConfig {
        episodes: 8,
        min_len: 20,
        max_len: 30,
        image_height: 24,
        image_width: 24,
        seed: 5,
        ..SyntheticConfig::default()
    };
    cfg.write_and_open(&dir.join("data")).unwrap()
}

fn quick(steps: usize) -> TrainConfig {
    TrainConfig {
        split: SplitConfig {
            held_out: 2,
            val_fraction: 0.2,
            seed: 1,
        },
        stride: 3,
        val_stride: 6,
        min_val_chunks: 0,
        batch_size: 4,
        max_steps: steps,
        eval_every: 3,
        patience: 100,
        min_steps: 0,
        optim: OptimConfig::new()
            .with_lr(3e-3)
            .with_warmup_steps(0)
            .with_total_steps(steps),
        seed: 3,
        threads: 1,
        ..TrainConfig::default()
    }
}

#[test]
fn a_pi05_file_trains_into_a_critic_that_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path());
    let device = Device::flex();
    let base = dir.path().join("pi05_base.safetensors");
    let pretrained = crate::seeding::seeded(&device, 8, || {
        setup::model(PiKind::Pi05, PiSize::Test).init(&device)
    });
    save(&pretrained, &base, &Names::pi()).unwrap();

    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/pi/tokenizer.json");
    let freeze = Freeze {
        vision: true,
        language: false,
    };
    let backbone = setup::backbone(
        PiKind::Pi05,
        PiSize::Test,
        Some(&base),
        &fixture,
        40,
        freeze,
    )
    .unwrap();
    assert_eq!(backbone.init, PiInit::Pi05);
    let spec = DataSpec::standard(&ds, 2).unwrap();
    let cfg = spec
        .size(&ds, CriticConfig::on_pi(backbone, HeadKind::Flow, 2))
        .unwrap();
    // π0.5's own statistics, padded to 32 as openpi writes them.
    let q = |x: f32| vec![x; 32];
    let stats = serde_json::json!({"norm_stats": {
        "state": {"q01": q(-2.0), "q99": q(2.0)},
        "actions": {"q01": q(-3.0), "q99": q(3.0)},
    }});
    let stats_file = dir.path().join("norm_stats.json");
    std::fs::write(&stats_file, serde_json::to_vec(&stats).unwrap()).unwrap();
    let tc = TrainConfig {
        norm_stats: Some(stats_file),
        ..quick(6)
    };
    let (state_dim, action_dim) = (cfg.state_dim, cfg.action_dim);
    let run = dir.path().join("run");
    let s = train_on(&ds, Some(&spec), cfg, tc, &run, false, &device, &Quiet).unwrap();
    assert_eq!(s.steps, 6);
    // The critic's new layers are all that the file lacks.
    let report = s.init_report.expect("started from a file");
    assert!(
        report.contains("parameters newly initialised")
            && report.contains("initialised: pi.chunk_in.weight")
            && report.contains("initialised: pi.score_out.bias")
            && !report.contains("initialised: pi.pi."),
        "{report}"
    );

    let loaded = checkpoint::load(&run.join(BEST), &device).unwrap();
    assert_eq!(loaded.meta.norm.state.q01, vec![-2.0; state_dim]);
    assert_eq!(loaded.meta.norm.action.q99, vec![3.0; action_dim]);
    let pi = &loaded.critic.pi.as_ref().expect("a π critic").pi;
    let vals = |t: burn::tensor::Tensor<4>| t.into_data().try_to_vec::<f32>().unwrap();
    // The frozen tower is the file's; the language model trained.
    let patch = |m: &super::model::PiModel| {
        vals(m.paligemma.vision.embeddings.patch_embedding.weight.val())
    };
    assert_eq!(patch(pi), patch(&pretrained), "the vision tower was frozen");
    let q = |m: &super::model::PiModel| {
        m.paligemma.language.layers[0]
            .self_attn
            .q_proj
            .weight
            .val()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    assert_ne!(q(pi), q(&pretrained), "the language model trains");

    let ec = EvalConfig {
        stride: 4,
        threads: 1,
        ..EvalConfig::default()
    };
    let r = evaluate(&ds, &run.join(BEST), &ec, &device, &|_, _, _| {}).unwrap();
    assert_eq!(r.episode_count, 2);
    assert!(r.evaluation.chunks > 0);
    // A live observation judged through the π critic's own processor:
    // the prompt tokenised from the checkpoint's tokenizer, K chunks.
    let judge = crate::judge::TrainedCritic::load(&run.join(BEST), &device).unwrap();
    let p = &judge.processor;
    assert!(p.prompt.is_some(), "the π critic's text is its prompt");
    let images = p
        .cameras
        .iter()
        .map(|k| {
            let pixels = (0..32 * 32 * 3).map(|i| (i % 251) as u8).collect();
            (
                k.clone(),
                sidefx_dataset::RgbImage {
                    width: 32,
                    height: 32,
                    pixels,
                },
            )
        })
        .collect();
    let obs = crate::processor::Observation {
        images,
        state: vec![0.1; p.state_dim],
        instruction: "put the red block in the bowl".into(),
        environment: None,
    };
    let chunks = vec![
        vec![vec![0.0; p.action_dim]; 6],
        vec![vec![0.5; p.action_dim]; 3],
    ];
    // The text is π0.5's prompt with the state normalised by the run's
    // statistics and digitised, through the fixture tokenizer.
    let mut ids = Vec::new();
    p.push_text(&obs.instruction, &obs.state, &mut ids);
    let mut normalised = obs.state.clone();
    p.norm.state.apply(&mut normalised);
    let tok = super::prompt::PromptTokenizer::from_file(&fixture, 40).unwrap();
    let want = tok.encode(&super::prompt::prompt(&obs.instruction, &normalised));
    assert_eq!(ids, want.ids);
    let mut other = Vec::new();
    p.push_text(&obs.instruction, &vec![1.5; p.state_dim], &mut other);
    assert_ne!(ids, other, "the state is in the prompt");
    let j = judge.judge(&obs, &chunks).unwrap();
    assert_eq!(j.verdicts.len(), 2);
    assert_eq!((j.verdicts[0].actions, j.verdicts[1].actions), (6, 3));
    assert!(j.scores.iter().flatten().all(|s| (0.0..=1.0).contains(s)));
    let method = &r.record.method;
    assert!(
        method.contains("side effect critic") && method.contains("π0.5"),
        "{method}"
    );
}

#[test]
fn the_pi_benchmark_measures_every_figure() {
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/pi/tokenizer.json");
    let pi = setup::backbone(
        PiKind::Pi05,
        PiSize::Test,
        None,
        &fixture,
        24,
        Freeze::default(),
    )
    .unwrap()
    .with_bf16(true)
    .with_freeze_vision(true);
    let cfg = CriticConfig::on_pi(pi, HeadKind::Flow, 2);
    let bc = super::bench::PiBenchConfig {
        repeat: 2,
        candidates: 3,
        train_batch: 2,
        train_steps: 1,
    };
    let b = super::bench::run(&cfg, &bc, &Device::flex(), &|_| {});
    let model = cfg.init(&Device::flex());
    assert_eq!(b.parameters, burn::module::Module::num_params(&model));
    assert_eq!(b.backbone, "random initialisation");
    assert!(b.bf16 && b.frozen_vision && !b.frozen_language);
    // Two 20-pixel cameras in 5-pixel patches, the prompt, the chunk.
    assert_eq!(b.prefix_tokens, 2 * 16 + 24 + 6);
    for t in [
        b.one_chunk,
        b.k_chunks,
        b.one_chunk_uncached,
        b.train_step.unwrap(),
    ] {
        assert!(
            t.min > 0.0 && t.min <= t.median && t.median <= t.max,
            "{t:?}"
        );
    }
    assert_eq!((b.candidates, b.flow_steps), (3, 10));
    assert!(
        b.device_reserved_after_scoring_mib.is_none(),
        "the CPU reports no pool"
    );
}

/// Stops a run after its first validation.
struct StopAtFirst(std::sync::atomic::AtomicUsize);
impl sidefx_core::Progress for StopAtFirst {
    fn validated(&self, _: usize, _: &str, _: f64, _: f64) {
        self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
    fn should_stop(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed) >= 1
    }
}

#[test]
fn a_resumed_pi_run_matches_an_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path());
    let device = Device::flex();
    let base = dir.path().join("pi0_base.safetensors");
    let model = setup::model(PiKind::Pi0, PiSize::Test);
    save(
        &crate::seeding::seeded(&device, 8, || model.init(&device)),
        &base,
        &Names::pi(),
    )
    .unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/pi/tokenizer.json");
    let backbone = setup::backbone(
        PiKind::Pi0,
        PiSize::Test,
        Some(&base),
        &fixture,
        24,
        Freeze {
            vision: false,
            language: true,
        },
    )
    .unwrap();
    let spec = DataSpec::standard(&ds, 2).unwrap();
    let cfg = spec
        .size(&ds, CriticConfig::on_pi(backbone, HeadKind::Bce, 2))
        .unwrap();
    let train = |run: &Path, resume: bool, obs: &dyn sidefx_core::Progress| {
        train_on(
            &ds,
            Some(&spec),
            cfg.clone(),
            quick(6),
            run,
            resume,
            &device,
            obs,
        )
        .unwrap()
    };
    let (straight, resumed) = (dir.path().join("a"), dir.path().join("b"));
    assert_eq!(train(&straight, false, &Quiet).steps, 6);
    let stop = StopAtFirst(std::sync::atomic::AtomicUsize::new(0));
    assert_eq!(train(&resumed, false, &stop).steps, 3);
    assert_eq!(train(&resumed, true, &Quiet).steps, 6);
    let weights = |run: &Path| {
        let l = checkpoint::load(&run.join(crate::train::LAST), &device).unwrap();
        let pi = l.critic.pi.unwrap();
        (
            pi.score_out
                .weight
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
            pi.pi.expert.layers[1]
                .mlp
                .down_proj
                .weight
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap(),
        )
    };
    assert_eq!(
        weights(&straight),
        weights(&resumed),
        "the resumed run is the straight one"
    );
}
