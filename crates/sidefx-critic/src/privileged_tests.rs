//! The privileged critic: environment state instead of cameras, and extra
//! per-action features beside the actions; and the image critic that
//! learns the environment state as a training target. End to end on a
//! dataset the tests write.

use crate::checkpoint;
use crate::data::{ChunkSet, DataSpec, slot_width};
use crate::judge::TrainedCritic;
use crate::model::{CriticConfig, HeadKind};
use crate::optim::OptimConfig;
use crate::processor::{Observation, ProcessError};
use crate::split::SplitConfig;
use crate::train::{BEST, TrainConfig, train_on};
use burn::tensor::Device;
use sidefx_core::{EndPolicy, Quiet, StepLabel, WindowConfig};
use sidefx_dataset::features::{
    ACTION, DType, ENVIRONMENT_STATE, Feature, Features, STATE, TOOL_TIP,
};
use sidefx_dataset::labels::{SIDE_EFFECT, SIDE_EFFECT_KIND, add_label_features};
use sidefx_dataset::{Dataset, DatasetWriter, ImageValue, RgbImage, Value, Values, WriterConfig};
use std::path::Path;

const ENV: [&str; 4] = ["object0.x", "object0.held", "object1.x", "object1.held"];

/// The camera of [`dataset`]: 16-pixel frames as bright as the second
/// object is far.
pub(crate) const CAMERA: &str = "observation.images.top";

/// Episodes where the second object sits at x = 1 are positive from frame
/// 20 on; one camera shows it.
pub(crate) fn dataset(root: &Path) -> Dataset {
    let mut f = Features::new()
        .with(CAMERA, Feature::image(16, 16))
        .with(STATE, Feature::vector(DType::Float32, 7))
        .with(ACTION, Feature::vector(DType::Float32, 7))
        .with(
            ENVIRONMENT_STATE,
            Feature::named_vector(DType::Float32, &ENV),
        )
        .with(
            TOOL_TIP,
            Feature::named_vector(DType::Float32, &["x", "y", "z"]),
        );
    add_label_features(&mut f);
    let mut w = DatasetWriter::create(root, &f, WriterConfig::default()).unwrap();
    for e in 0..12 {
        let risky = e % 2 == 0;
        w.begin_episode().unwrap();
        for t in 0..60 {
            let s = t as f32 / 60.0;
            let mut v = Values::new();
            v.insert(STATE.into(), Value::f32(vec![s; 7]));
            v.insert(ACTION.into(), Value::f32(vec![s + 0.01; 7]));
            let far = if risky { 1.0 } else { 0.0 };
            let frame = RgbImage {
                width: 16,
                height: 16,
                pixels: vec![(far * 150.0) as u8 + t as u8; 16 * 16 * 3],
            };
            v.insert(CAMERA.into(), Value::Image(ImageValue::Raw(frame)));
            v.insert(
                ENVIRONMENT_STATE.into(),
                Value::f32(vec![0.4, (t > 30) as u8 as f32, far, 0.0]),
            );
            v.insert(TOOL_TIP.into(), Value::f32(vec![0.5, s, 0.2]));
            let label = if risky && t >= 20 {
                StepLabel::positive(sidefx_core::SideEffectKind::Disturbance)
            } else {
                StepLabel::CLEAN
            };
            v.insert(SIDE_EFFECT.into(), Value::bool(vec![label.is_positive()]));
            v.insert(
                SIDE_EFFECT_KIND.into(),
                Value::i64(vec![label.stored_kind_id()]),
            );
            w.push_frame(&v, "push the block").unwrap();
        }
        w.end_episode().unwrap();
    }
    w.finish().unwrap();
    Dataset::open(root).unwrap()
}

/// Six steps of the tiny critic, `held_out` episodes held out.
pub(crate) fn quick_train(held_out: usize, candidate_fraction: f64) -> TrainConfig {
    TrainConfig {
        split: SplitConfig {
            held_out,
            val_fraction: 0.2,
            seed: 1,
        },
        stride: 5,
        val_stride: 10,
        min_val_chunks: 0,
        batch_size: 8,
        max_steps: 6,
        eval_every: 3,
        patience: 100,
        optim: OptimConfig::new()
            .with_lr(3e-3)
            .with_warmup_steps(2)
            .with_total_steps(6),
        seed: 3,
        threads: 1,
        candidate_fraction,
        ..TrainConfig::default()
    }
}

#[test]
fn a_privileged_critic_reads_the_environment_state_and_the_tool_tip_instead_of_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(&dir.path().join("data"));
    let names = ds.features().get(ENVIRONMENT_STATE).unwrap().names.clone();
    assert_eq!(slot_width(&names, 4), 2);
    assert_eq!(slot_width(&serde_json::json!(["a", "b", "c"]), 3), 3);

    let spec = DataSpec::standard(&ds, 0)
        .unwrap()
        .privileged()
        .with_tool_tip();
    let cfg = spec.size(&ds, CriticConfig::tiny(HeadKind::Flow)).unwrap();
    assert_eq!(
        (
            cfg.cameras,
            cfg.environment,
            cfg.environment_token,
            cfg.action_dim
        ),
        (0, 4, 2, 10)
    );
    // Two environment tokens replace the cameras' patches.
    assert_eq!(cfg.prefix_len(), cfg.text_tokens() + 1 + 2 + cfg.horizon);

    // The windows carry the environment at their start and the tool tip
    // beside each action.
    let window = WindowConfig::new(50, 10, EndPolicy::Pad).unwrap();
    let set = ChunkSet::load(&ds, &spec, &cfg, window, &[0, 1], 1, &|| {}).unwrap();
    assert_eq!(set.episodes[0].environment.len(), 60 * 4);
    assert_eq!(
        &set.episodes[0].actions[..10],
        &[0.01; 7]
            .iter()
            .copied()
            .chain([0.5, 0.0, 0.2])
            .collect::<Vec<_>>()[..]
    );
    let norm = set.fit_normalizer(&spec).unwrap();
    assert_eq!(norm.environment.as_ref().unwrap().dims(), 4);

    let run = dir.path().join("run");
    let tc = quick_train(2, 0.0);
    let device = Device::flex();
    train_on(&ds, Some(&spec), cfg, tc, &run, false, &device, &Quiet).unwrap();
    let loaded = checkpoint::load(&run.join(BEST), &device).unwrap();
    assert_eq!(loaded.meta.spec, spec);

    let critic = TrainedCritic::load(&run.join(BEST), &device).unwrap();
    assert_eq!(critic.processor.environment_dim, 4);
    let chunk: Vec<Vec<f32>> = (0..50).map(|i| vec![i as f32 / 50.0; 10]).collect();
    let mut obs = Observation {
        images: Default::default(),
        state: vec![0.2; 7],
        instruction: "push the block".into(),
        environment: Some(vec![0.4, 0.0, 0.0, 0.0]),
    };
    let near = critic.judge(&obs, std::slice::from_ref(&chunk)).unwrap();
    obs.environment = Some(vec![0.4, 0.0, 1.0, 0.0]);
    let far = critic.judge(&obs, std::slice::from_ref(&chunk)).unwrap();
    assert_ne!(
        near.scores, far.scores,
        "the scores depend on the environment state"
    );
    // The expected read-out: one Euler step from 0 at t = 1, each action
    // its velocity's estimate of E[y]; the same as the flow in one step.
    let two = vec![
        chunk.clone(),
        chunk
            .iter()
            .map(|a| a.iter().map(|v| 1.0 - v).collect())
            .collect(),
    ];
    let mut expected = TrainedCritic::load(&run.join(BEST), &device).unwrap();
    expected.readout = crate::judge::Readout::Expected;
    let e = expected.judge(&obs, &two).unwrap();
    let mut one = TrainedCritic::load(&run.join(BEST), &device).unwrap();
    one.critic = one.critic.clone().with_flow_steps(1);
    let o = one.judge_with_noise(&obs, &two, vec![0.0; 2 * 50]).unwrap();
    assert_eq!(e.scores, o.scores);
    assert_ne!(
        e.scores,
        critic.judge(&obs, &two).unwrap().scores,
        "not the ten-step flow's"
    );
    for v in &e.verdicts {
        assert_eq!(v.rank, v.score, "ordered by the expected score");
    }
    assert_eq!(
        "expected".parse::<crate::judge::Readout>(),
        Ok(crate::judge::Readout::Expected)
    );
    obs.environment = None;
    let e = critic.judge(&obs, &[chunk]).unwrap_err();
    assert!(matches!(e, ProcessError::Environment(_)), "{e}");
    assert!(e.to_string().contains("environment state"), "{e}");
}

#[test]
fn an_image_critic_learns_the_environment_state_as_a_target_and_scores_without_it() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(&dir.path().join("data"));
    let spec = DataSpec::standard(&ds, 1)
        .unwrap()
        .with_environment_target();
    let mut preset = CriticConfig::tiny(HeadKind::Flow);
    preset.aux_weight = 0.5;
    let cfg = spec.size(&ds, preset).unwrap();
    assert_eq!(
        (cfg.cameras, cfg.environment, cfg.aux_environment),
        (1, 0, 4)
    );
    // The critic does not read it: no environment tokens in the prefix.
    assert_eq!(
        cfg.prefix_len(),
        cfg.patches_per_camera() + cfg.text_tokens() + 1 + cfg.horizon
    );

    // Training batches carry it, normalised, though the processor reads none.
    let window = WindowConfig::new(50, 10, EndPolicy::Pad).unwrap();
    let set = ChunkSet::load(&ds, &spec, &cfg, window, &[0, 1], 1, &|| {}).unwrap();
    assert_eq!(set.episodes[0].environment.len(), 60 * 4);
    let norm = set.fit_normalizer(&spec).unwrap();
    let p = crate::processor::Processor::new(&cfg, &spec, norm.clone());
    assert_eq!(p.environment_dim, 0);
    let items = [crate::data::Item::Window(0), crate::data::Item::Window(2)];
    let (x, _, _) = set.batch_items(&items, &p, &Device::flex());
    let env = x.environment.expect("the target is in the batch");
    assert_eq!(env.dims(), [2, 4]);
    let mut want = vec![0.4, 0.0, 1.0, 0.0];
    norm.environment.as_ref().unwrap().apply(&mut want);
    assert_eq!(env.into_data().try_to_vec::<f32>().unwrap()[..4], want[..]);

    // Scoring reads the cameras alone: a spec for scoring drops the target,
    // and a dataset without the feature is refused for training, by name.
    assert_eq!(spec.for_scoring(), DataSpec::standard(&ds, 1).unwrap());
    let bare = DataSpec::standard(&ds, 1).unwrap();
    let scored = ChunkSet::load(&ds, &bare, &cfg, window, &[0], 1, &|| {}).unwrap();
    assert!(scored.episodes[0].environment.is_empty());
    let missing = DataSpec {
        environment_target: Some("observation.scene".into()),
        ..bare
    };
    let e = missing.size(&ds, cfg.clone()).unwrap_err();
    assert!(e.to_string().contains("observation.scene"), "{e}");

    let run = dir.path().join("run");
    let device = Device::flex();
    train_on(
        &ds,
        Some(&spec),
        cfg,
        quick_train(2, 0.0),
        &run,
        false,
        &device,
        &Quiet,
    )
    .unwrap();
    let loaded = checkpoint::load(&run.join(BEST), &device).unwrap();
    assert_eq!(loaded.meta.spec, spec);
    assert_eq!(loaded.meta.config.aux_weight, 0.5);
    assert!(loaded.critic.aux.is_some(), "the read-out is kept");
    let critic = TrainedCritic::load(&run.join(BEST), &device).unwrap();
    let chunk: Vec<Vec<f32>> = (0..50).map(|i| vec![i as f32 / 50.0; 7]).collect();
    let obs = Observation {
        images: [(
            CAMERA.to_string(),
            sidefx_dataset::RgbImage {
                width: 16,
                height: 16,
                pixels: vec![90; 16 * 16 * 3],
            },
        )]
        .into(),
        state: vec![0.2; 7],
        instruction: "push the block".into(),
        environment: None,
    };
    let j = critic.judge(&obs, &[chunk]).unwrap();
    assert_eq!(j.scores[0].len(), 50);
    let report = crate::eval::evaluate(
        &ds,
        &run.join(BEST),
        &crate::eval::EvalConfig::default(),
        &device,
        &|_, _, _| {},
    )
    .unwrap();
    assert_eq!(report.episode_count, 2);
}
