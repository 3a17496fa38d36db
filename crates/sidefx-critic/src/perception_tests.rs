//! The camera encoder: its target, its pretraining, and a critic that takes
//! its stages fixed and reads their features computed once. End to end on a
//! dataset the tests write.

use crate::checkpoint;
use crate::data::DataSpec;
use crate::judge::TrainedCritic;
use crate::model::{CriticConfig, HeadKind};
use crate::optim::OptimConfig;
use crate::perception::{self, EncoderConfig, PretrainConfig, TargetLayout};
use crate::privileged_tests::quick_train;
use crate::processor::Observation;
use crate::split::SplitConfig;
use crate::train::{BEST, train_on};
use burn::module::Module;
use burn::tensor::Device;
use sidefx_core::{Quiet, StepLabel};
use sidefx_dataset::features::{
    ACTION, DType, ENVIRONMENT_SLOT_FIELDS, ENVIRONMENT_STATE, Feature, Features, STATE,
};
use sidefx_dataset::labels::{SIDE_EFFECT, SIDE_EFFECT_KIND, add_label_features};
use sidefx_dataset::{Dataset, DatasetWriter, ImageValue, RgbImage, Value, Values, WriterConfig};
use std::path::Path;

/// sidefx's slot fields, with two colours.
fn fields() -> Vec<&'static str> {
    ENVIRONMENT_SLOT_FIELDS
        .iter()
        .copied()
        .chain(["red", "blue"])
        .collect()
}
const SLOT: usize = ENVIRONMENT_SLOT_FIELDS.len() + 2;

fn names(slots: &[&str]) -> Vec<String> {
    slots
        .iter()
        .flat_map(|s| fields().into_iter().map(move |f| format!("{s}.{f}")))
        .collect()
}

/// One object slot: `(x, y)`, heading, colour (0 red, 1 blue).
fn object(x: f32, y: f32, yaw: f32, colour: usize, goal: bool) -> Vec<f32> {
    let mut s = vec![0.0; SLOT];
    s[0] = 1.0;
    s[2] = x;
    s[3] = y;
    s[4] = 0.02;
    s[5] = yaw.sin();
    s[6] = yaw.cos();
    s[9..12].copy_from_slice(&[0.02; 3]);
    s[12] = goal as u8 as f32;
    s[14] = !goal as u8 as f32;
    s[16 + colour] = 1.0;
    s
}

fn zone(x: f32, y: f32) -> Vec<f32> {
    let mut s = vec![0.0; SLOT];
    s[1] = 1.0;
    s[2] = x;
    s[3] = y;
    s[9..11].copy_from_slice(&[0.05, 0.05]);
    s[16] = 1.0;
    s
}

#[test]
fn the_target_gives_each_colour_its_rows_in_x_order_and_leaves_out_what_a_camera_cannot_see() {
    let names = serde_json::json!(names(&["object0", "object1", "object2", "zone0"]));
    let layout = TargetLayout::from_names(&names).unwrap();
    assert_eq!(
        (layout.objects.clone(), layout.zones.clone()),
        (vec![0, 1, 2], vec![3])
    );
    assert_eq!(layout.colours.len(), 2);
    // Red, blue and no colour, each with rows for 3 objects of 11 numbers
    // and a zone of 5.
    assert_eq!(layout.len(), 3 * (3 * 11 + 5));

    let empty = vec![0.0; SLOT];
    let blue = object(0.1, 0.2, 0.3, 1, true);
    let red = object(0.4, -0.1, 0.0, 0, false);
    let scene = [blue.clone(), empty.clone(), red.clone(), zone(0.3, 0.3)].concat();
    // Rows for as many objects of one colour as the training frames hold.
    let layout = layout.fitted_to(std::iter::once(scene.as_slice()));
    assert_eq!((layout.object_ranks, layout.zone_ranks), (1, 1));
    assert_eq!(layout.len(), 3 * (11 + 5));
    let target = |slots: &[Vec<f32>]| {
        let mut out = Vec::new();
        layout.target(&slots.concat(), &mut out);
        out
    };
    let a = target(&[blue.clone(), empty.clone(), red.clone(), zone(0.3, 0.3)]);
    // The scene's order does not matter, nor the empty slot's place.
    let b = target(&[empty.clone(), red.clone(), blue.clone(), zone(0.3, 0.3)]);
    assert_eq!(a, b);
    // Red's rows (the names' first colour): its block, then its zone.
    assert_eq!(&a[..4], &[1.0, 0.4, -0.1, 0.02]);
    assert_eq!(&a[11..16], &[1.0, 0.3, 0.3, 0.05, 0.05]);
    // Blue's: its block, no zone; nothing without a colour.
    assert_eq!(&a[16..20], &[1.0, 0.1, 0.2, 0.02]);
    assert!(a[27..].iter().all(|&v| v == 0.0));
    // An empty row's numbers are not learnt, its presence flag is.
    let mut mask = Vec::new();
    layout.mask(&a, &mut mask);
    let row = |present: bool, width: usize| {
        std::iter::once(1.0)
            .chain(std::iter::repeat_n(present as u8 as f32, width - 1))
            .collect::<Vec<f32>>()
    };
    let want = [
        row(true, 11),
        row(true, 5),
        row(true, 11),
        row(false, 5),
        row(false, 11),
        row(false, 5),
    ]
    .concat();
    assert_eq!(mask, want);
    // Roles are not part of it; a quarter turn is not either.
    let mut other_role = red.clone();
    other_role[12] = 1.0;
    other_role[14] = 0.0;
    let turned = object(0.1, 0.2, 0.3 + std::f32::consts::FRAC_PI_2, 1, true);
    let c = target(&[turned, empty.clone(), other_role, zone(0.3, 0.3)]);
    for (x, y) in a.iter().zip(&c) {
        assert!((x - y).abs() < 1e-5, "{a:?} against {c:?}");
    }
    // A small turn is.
    let d = target(&[
        object(0.1, 0.2, 0.5, 1, true),
        empty.clone(),
        red.clone(),
        zone(0.3, 0.3),
    ]);
    assert_ne!(a, d);

    // Two red blocks: two red rows, the smaller x first.
    let left = object(-0.2, 0.0, 0.0, 0, true);
    let two = [red.clone(), left.clone(), blue.clone(), zone(0.3, 0.3)].concat();
    let layout = TargetLayout::from_names(&names)
        .unwrap()
        .fitted_to([scene.as_slice(), two.as_slice()].into_iter());
    assert_eq!(layout.object_ranks, 2);
    let mut t = Vec::new();
    layout.target(&two, &mut t);
    assert_eq!((t[1], t[12]), (-0.2, 0.4));

    let bad = serde_json::json!(["object0.x", "object0.y"]);
    let e = TargetLayout::from_names(&bad).unwrap_err();
    assert!(e.contains("no field `is_object`"), "{e}");
}

#[test]
fn matching_gives_each_object_the_row_that_predicts_it_best() {
    let names = serde_json::json!(names(&["object0", "object1", "object2", "zone0"]));
    let a = object(-0.2, 0.0, 0.0, 0, true);
    let b = object(-0.19, 0.3, 0.0, 0, true);
    let scene = [a.clone(), b.clone(), vec![0.0; SLOT], zone(0.3, 0.3)].concat();
    let layout = TargetLayout::from_names(&names)
        .unwrap()
        .fitted_to(std::iter::once(scene.as_slice()));
    assert_eq!(layout.object_ranks, 2);
    let mut target = Vec::new();
    layout.target(&scene, &mut target);
    // In x order `a` is red's first row; a prediction that places `b`
    // first and `a` second gets the rows swapped, and nothing else moves.
    let mut pred = target.clone();
    pred.swap(1, 12);
    pred.swap(2, 13);
    let mut matched = Vec::new();
    layout.matched(&pred, &target, &mut matched);
    assert_eq!((matched[1], matched[2]), (-0.19, 0.3));
    assert_eq!((matched[12], matched[13]), (-0.2, 0.0));
    assert_eq!(&matched[22..], &target[22..]);
    // A prediction in x order keeps the target as it is.
    let mut same = Vec::new();
    layout.matched(&target, &target, &mut same);
    assert_eq!(same, target);
    // One object, the second row sure of it: it goes there, the first
    // row is left empty.
    let one = [b.clone(), vec![0.0; 2 * SLOT], zone(0.3, 0.3)].concat();
    let mut t1 = Vec::new();
    layout.target(&one, &mut t1);
    let mut p1 = vec![0.0; t1.len()];
    p1[11..14].copy_from_slice(&[1.0, -0.19, 0.3]);
    let mut m1 = Vec::new();
    layout.matched(&p1, &t1, &mut m1);
    assert!(m1[..11].iter().all(|&v| v == 0.0), "{m1:?}");
    assert_eq!(&m1[11..22], &t1[..11]);
}

const CAMERA: &str = "observation.images.top";
const SIZE: usize = 32;

/// Episodes in which a red block slides across a 32-pixel camera (a bright
/// 6-pixel square where it is); positive from frame 20 where it ends near
/// the far edge.
fn dataset(root: &Path) -> Dataset {
    let slots = names(&["object0", "object1", "zone0"]);
    let slot_names: Vec<&str> = slots.iter().map(String::as_str).collect();
    let mut f = Features::new()
        .with(CAMERA, Feature::image(SIZE, SIZE))
        .with(STATE, Feature::vector(DType::Float32, 7))
        .with(ACTION, Feature::vector(DType::Float32, 7))
        .with(
            ENVIRONMENT_STATE,
            Feature::named_vector(DType::Float32, &slot_names),
        );
    add_label_features(&mut f);
    let mut w = DatasetWriter::create(root, &f, WriterConfig::default()).unwrap();
    for e in 0..14 {
        let far = e % 2 == 0;
        let row = 4 + (e * 3) % 20;
        w.begin_episode().unwrap();
        for t in 0..60 {
            let s = t as f32 / 60.0;
            let col = ((if far { 24.0 } else { 12.0 }) * s) as usize + 2;
            let mut pixels = vec![30u8; SIZE * SIZE * 3];
            for y in row..row + 6 {
                for x in col..col + 6 {
                    let i = (y * SIZE + x) * 3;
                    pixels[i..i + 3].copy_from_slice(&[250, 80, 80]);
                }
            }
            let (x, y) = (
                col as f32 / SIZE as f32 * 0.5,
                row as f32 / SIZE as f32 * 0.5,
            );
            let env = [object(x, y, 0.0, 0, true), vec![0.0; SLOT], zone(0.2, 0.2)].concat();
            let mut v = Values::new();
            v.insert(STATE.into(), Value::f32(vec![s; 7]));
            v.insert(ACTION.into(), Value::f32(vec![s + 0.01; 7]));
            v.insert(
                CAMERA.into(),
                Value::Image(ImageValue::Raw(RgbImage {
                    width: SIZE as u32,
                    height: SIZE as u32,
                    pixels,
                })),
            );
            v.insert(ENVIRONMENT_STATE.into(), Value::f32(env));
            let label = match far && t >= 20 {
                true => StepLabel::positive(sidefx_core::SideEffectKind::Disturbance),
                false => StepLabel::CLEAN,
            };
            v.insert(SIDE_EFFECT.into(), Value::bool(vec![label.is_positive()]));
            v.insert(
                SIDE_EFFECT_KIND.into(),
                Value::i64(vec![label.stored_kind_id()]),
            );
            w.push_frame(&v, "slide the block").unwrap();
        }
        w.end_episode().unwrap();
    }
    w.finish().unwrap();
    Dataset::open(root).unwrap()
}

fn pretrain_config(held_out: usize) -> PretrainConfig {
    PretrainConfig {
        split: SplitConfig {
            held_out,
            val_fraction: 0.2,
            seed: 1,
        },
        stride: 3,
        batch_size: 16,
        max_steps: 150,
        eval_every: 50,
        patience: 100,
        min_steps: 0,
        optim: OptimConfig::new()
            .with_lr(3e-3)
            .with_warmup_steps(10)
            .with_total_steps(150)
            .with_weight_decay(0.0),
        seed: 2,
        threads: 1,
        matching: false,
    }
}

/// The frame read last at or before `frame`, every third.
fn read_before(frame: u64) -> usize {
    frame as usize / 3 * 3
}

fn encoder_config() -> EncoderConfig {
    EncoderConfig {
        cameras: 1,
        image_size: SIZE,
        patch: 16,
        hidden: 32,
        readout: perception::Readout::Flatten,
        coords: false,
    }
}

#[test]
fn an_encoder_learns_where_the_block_is_and_a_critic_keeps_its_stages_fixed() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(&dir.path().join("data"));
    let device = Device::flex();
    let enc_dir = dir.path().join("enc");
    let s = perception::pretrain(
        &ds,
        encoder_config(),
        pretrain_config(2),
        &enc_dir,
        &device,
        &Quiet,
    )
    .unwrap();
    assert!(
        s.figures.position_error_cm < 0.5 * s.figures.position_error_mean_cm,
        "the images place the block: {:?}",
        s.figures
    );
    // Judged again from its file, on its validation frames: the same figures.
    let again = perception::evaluate(&ds, &enc_dir, (3, false), &device, &Quiet).unwrap();
    assert_eq!(again.frames, s.figures.frames);
    assert!((again.position_error_cm - s.figures.position_error_cm).abs() < 1e-6);
    assert_eq!(again.rows.len(), 1, "{:?}", again.rows);
    assert_eq!(
        (again.rows[0].colour.as_str(), again.rows[0].rank),
        ("red", 0)
    );
    // The state it reads, written into a copy every third frame, each
    // frame between holding the last; the red block where it is.
    let seen = perception::perceive(&ds, &enc_dir, (3, 1), &device, &Quiet).unwrap();
    assert_eq!(seen.frames.len(), 14 * 20);
    let copy_dir = dir.path().join("perceived");
    let c = perception::write_perceived(&ds, &enc_dir, (3, 1), (&copy_dir, false), &device, &Quiet)
        .unwrap();
    assert_eq!((c.episodes, c.frames_read), (14, 14 * 20));
    let copy = Dataset::open(&copy_dir).unwrap();
    let cols = sidefx_dataset::Columns::Only(vec![ENVIRONMENT_STATE.to_string()]);
    let (mut off, mut count) = (0.0, 0);
    for e in [0u64, 5] {
        let truth = ds.episode_frames(e, &cols).unwrap();
        let read = copy.episode_frames(e, &cols).unwrap();
        for (t, r) in truth.iter().zip(&read) {
            let r = r.values[ENVIRONMENT_STATE].as_f32().unwrap();
            let f = read_before(t.frame_index);
            assert_eq!(
                r,
                seen.at(e, f).unwrap(),
                "episode {e} frame {}",
                t.frame_index
            );
            assert_eq!(seen.at(e, t.frame_index as usize), seen.at(e, f));
            let t = t.values[ENVIRONMENT_STATE].as_f32().unwrap();
            // The object slot: present, red, no role; the zone's slot.
            assert_eq!((r[0], r[16], r[12], r[14]), (1.0, 1.0, 0.0, 0.0));
            assert_eq!(r[2 * SLOT + 1], 1.0);
            off += ((r[2] - t[2]) as f64).hypot((r[3] - t[3]) as f64);
            count += 1;
        }
    }
    assert!(
        100.0 * off / count as f64 <= 2.0 * s.figures.position_error_cm.max(1.0),
        "{} cm off against {:?}",
        100.0 * off / count as f64,
        s.figures
    );
    // A moment's cameras read in memory, as a gate reads them, give the
    // state read from the recorded frame; a camera it lacks is named.
    let enc = perception::load(&enc_dir, &device).unwrap();
    let cams = sidefx_dataset::Columns::Only(vec![CAMERA.to_string()]);
    let frames = ds.episode_frames(5, &cams).unwrap();
    for f in [0, 6, 27] {
        let Value::Image(img) = &frames[f].values[CAMERA] else {
            panic!("frame {f}: no image");
        };
        let images = [(CAMERA.to_string(), img.to_rgb().unwrap())].into();
        let now = enc.read(&images, &device).unwrap();
        let recorded = seen.at(5, f).unwrap();
        assert_eq!(now.len(), recorded.len());
        for (i, (a, b)) in now.iter().zip(recorded).enumerate() {
            assert!(
                (a - b).abs() < 1e-4,
                "frame {f}, number {i}: {a} against {b}"
            );
        }
    }
    let err = enc
        .read(&Default::default(), &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains(CAMERA) && err.contains("no cameras"), "{err}");
    let spec = DataSpec::standard(&ds, 1).unwrap();
    let meta = perception::read_meta(&enc_dir).unwrap();
    let cfg = perception::critic_config(
        spec.size(&ds, CriticConfig::tiny(HeadKind::Flow)).unwrap(),
        &meta,
    );
    assert_eq!((cfg.image_size, cfg.patch), (SIZE, 16));
    let mut tc = quick_train(2, 0.0);
    tc.camera_init = Some(enc_dir.clone());
    let run = dir.path().join("run");
    train_on(
        &ds,
        Some(&spec),
        cfg.clone(),
        tc.clone(),
        &run,
        false,
        &device,
        &Quiet,
    )
    .unwrap();

    // The stages are the encoder's, untouched by training; the map to
    // tokens trained.
    let enc = perception::load(&enc_dir, &device).unwrap();
    let critic = checkpoint::load(&run.join(BEST), &device).unwrap().critic;
    let conv = critic.obs.as_ref().unwrap().conv.as_ref().unwrap();
    let floats = |m: &crate::stem::ConvStem| -> Vec<Vec<f32>> {
        struct All(Vec<Vec<f32>>);
        impl burn::module::ModuleVisitor for All {
            fn visit_float<const D: usize>(
                &mut self,
                p: &burn::module::Param<burn::tensor::Tensor<D>>,
            ) {
                self.0
                    .push(p.val().into_data().try_to_vec::<f32>().unwrap());
            }
        }
        let mut all = All(Vec::new());
        m.visit(&mut all);
        all.0
    };
    let (mine, theirs) = (floats(conv), floats(&enc.encoder.stem));
    assert_eq!(mine.len(), theirs.len());
    let outs = 2; // the map to tokens: weight and bias, last in order
    assert_eq!(mine[..mine.len() - outs], theirs[..theirs.len() - outs]);
    let fresh = crate::seeding::seeded(&device, tc.seed, || cfg.init(&device));
    let fresh_conv = floats(fresh.obs.as_ref().unwrap().conv.as_ref().unwrap());
    assert_ne!(
        mine[mine.len() - outs..],
        fresh_conv[fresh_conv.len() - outs..]
    );

    // Freezing keeps the stages from training and leaves the token map
    // training. (Training itself never reaches the stages either way:
    // their features are computed once.)
    let ad = device.clone().autodiff();
    let trainable = |c: &crate::model::Critic| -> Vec<bool> {
        struct Grads(Vec<bool>);
        impl burn::module::ModuleVisitor for Grads {
            fn visit_float<const D: usize>(
                &mut self,
                p: &burn::module::Param<burn::tensor::Tensor<D>>,
            ) {
                self.0
                    .push(burn::module::Parameter::is_require_grad(&p.val()));
            }
        }
        let mut g = Grads(Vec::new());
        c.obs.as_ref().unwrap().conv.as_ref().unwrap().visit(&mut g);
        g.0
    };
    let on_ad = checkpoint::load(&run.join(BEST), &ad).unwrap().critic;
    assert!(trainable(&on_ad).iter().all(|&t| t));
    let frozen = trainable(&on_ad.with_frozen_camera_stages());
    assert!(
        frozen[..frozen.len() - outs].iter().all(|&t| !t),
        "{frozen:?}"
    );
    assert!(
        frozen[frozen.len() - outs..].iter().all(|&t| t),
        "{frozen:?}"
    );

    // Each window's cached features are its own frame's: a batch of two
    // windows of different episodes carries what the stages make of its
    // images.
    let window = sidefx_core::WindowConfig::new(50, 10, sidefx_core::EndPolicy::Pad).unwrap();
    let mut set =
        crate::data::ChunkSet::load(&ds, &spec, &cfg, window, &[0, 3], 1, &|| {}).unwrap();
    let stages = |x| critic.camera_stage_features(x).unwrap();
    set.cache_camera_features(&stages, 3, &device);
    let loaded = checkpoint::load(&run.join(BEST), &device).unwrap();
    let p = loaded.meta.processor();
    let last = set.samples.len() - 1;
    let (x, _, _) = set.batch(&[1, last], &p, &device);
    let cached = x.camera_features.clone().unwrap();
    let fresh = critic
        .camera_stage_features(x.images.clone().reshape([2, 3, SIZE, SIZE]))
        .unwrap();
    let [_, c, gh, gw] = fresh.dims();
    let (cached, fresh) = (
        cached.into_data().try_to_vec::<f32>().unwrap(),
        fresh
            .reshape([2, 1, c, gh, gw])
            .into_data()
            .try_to_vec::<f32>()
            .unwrap(),
    );
    assert_eq!(cached.len(), fresh.len());
    for (p, q) in cached.iter().zip(&fresh) {
        assert!((p - q).abs() < 1e-5, "{p} against {q}");
    }

    // Scoring from images equals what training's cached features gave.
    let trained = TrainedCritic::load(&run.join(BEST), &device).unwrap();
    let mut obs = Observation {
        images: Default::default(),
        state: vec![0.3; 7],
        instruction: "slide the block".into(),
        environment: None,
    };
    obs.images.insert(
        CAMERA.into(),
        sidefx_dataset::RgbImage {
            width: SIZE as u32,
            height: SIZE as u32,
            pixels: vec![90; SIZE * SIZE * 3],
        },
    );
    let chunk: Vec<Vec<f32>> = (0..50).map(|i| vec![i as f32 / 50.0; 7]).collect();
    let judged = trained.judge(&obs, std::slice::from_ref(&chunk)).unwrap();
    let input = trained.processor.observation(&obs, &device).unwrap();
    let features = critic
        .camera_stage_features(input.images.clone().reshape([1, 3, SIZE, SIZE]))
        .unwrap();
    let [_, c, gh, gw] = features.dims();
    let cached = crate::batch::ModelInput {
        camera_features: Some(features.reshape([1, 1, c, gh, gw])),
        ..input.clone()
    };
    let x = trained
        .processor
        .chunks(std::slice::from_ref(&chunk), &device)
        .unwrap()
        .0;
    let noise = burn::tensor::Tensor::zeros([1, 50], &device);
    let a = critic.candidate_endpoints(&input, x.clone(), noise.clone());
    let b = critic.candidate_endpoints(&cached, x, noise);
    let (a, b) = (
        a.into_data().try_to_vec::<f32>().unwrap(),
        b.into_data().try_to_vec::<f32>().unwrap(),
    );
    for (p, q) in a.iter().zip(&b) {
        assert!((p - q).abs() < 1e-5, "{p} against {q}");
    }
    assert_eq!(judged.scores[0].len(), 50);

    // Shifted pixels would never reach the fixed stages' cached features.
    let mut shifted = tc.clone();
    shifted.random_shift = 1;
    let run3 = dir.path().join("run3");
    let e = train_on(
        &ds,
        Some(&spec),
        cfg.clone(),
        shifted,
        &run3,
        false,
        &device,
        &Quiet,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--random-shift"), "{e}");

    // An encoder that read one of the critic's held-out episodes is refused.
    // (A few steps: only its split matters. Made twice, matching its rows:
    // same seed, same bytes.)
    let short = || PretrainConfig {
        max_steps: 10,
        eval_every: 5,
        matching: true,
        ..pretrain_config(0)
    };
    let peeked = dir.path().join("peeked");
    let again = dir.path().join("again");
    for out in [&peeked, &again] {
        perception::pretrain(&ds, encoder_config(), short(), out, &device, &Quiet).unwrap();
    }
    assert_eq!(
        std::fs::read(peeked.join(perception::FILE)).unwrap(),
        std::fs::read(again.join(perception::FILE)).unwrap()
    );
    tc.camera_init = Some(peeked);
    let e = train_on(
        &ds,
        Some(&spec),
        cfg,
        tc,
        &dir.path().join("run2"),
        false,
        &device,
        &Quiet,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("which the critic holds out"), "{e}");
}

#[test]
fn a_dataset_without_the_scene_state_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let ds = crate::privileged_tests::dataset(&dir.path().join("data"));
    // Its environment state is not sidefx's layout.
    let e = perception::pretrain(
        &ds,
        EncoderConfig {
            image_size: 16,
            ..encoder_config()
        },
        pretrain_config(2),
        &dir.path().join("enc"),
        &Device::flex(),
        &Quiet,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains(ENVIRONMENT_STATE) && e.contains("no field `is_object`"),
        "{e}"
    );
}

#[test]
fn a_target_turns_back_into_a_state_in_the_datasets_slots() {
    let names = serde_json::json!(names(&["object0", "object1", "object2", "zone0"]));
    let blue = object(0.1, 0.2, 0.3, 1, true);
    let red = object(0.4, -0.1, 1.0, 0, false);
    let left = object(-0.2, 0.0, -0.2, 0, true);
    let scene = [blue.clone(), red.clone(), left.clone(), zone(0.3, 0.3)].concat();
    let layout = TargetLayout::from_names(&names)
        .unwrap()
        .fitted_to(std::iter::once(scene.as_slice()));
    assert_eq!(layout.state_len(), scene.len());
    let mut target = Vec::new();
    layout.target(&scene, &mut target);
    let mut state = Vec::new();
    layout.state_of(&target, &mut state);
    // Colour by colour, each in x order: red's left block, red's, then
    // blue's; the zone in the zone's slot.
    let slot = |i: usize| &state[i * SLOT..(i + 1) * SLOT];
    assert_eq!((slot(0)[2], slot(1)[2], slot(2)[2]), (-0.2, 0.4, 0.1));
    assert_eq!((slot(0)[16], slot(2)[17]), (1.0, 1.0));
    assert_eq!(&slot(3)[..4], &[0.0, 1.0, 0.3, 0.3]);
    // What the target holds is kept: the state gives the same target.
    let mut again = Vec::new();
    layout.target(&state, &mut again);
    for (a, b) in target.iter().zip(&again) {
        assert!((a - b).abs() < 1e-5, "{target:?} against {again:?}");
    }
    // The heading within a quarter turn; the roles are unknown.
    assert!((slot(1)[5] - (1.0f32 - std::f32::consts::FRAC_PI_2).sin()).abs() < 1e-5);
    assert!(state.chunks(SLOT).all(|s| s[12..16] == [0.0; 4]));
    // An unsure row (presence one half or less) is no object.
    let mut unsure = target.clone();
    unsure[0] = 0.5;
    let mut fewer = Vec::new();
    layout.state_of(&unsure, &mut fewer);
    assert_eq!(
        (fewer[2], fewer[SLOT + 2], fewer[2 * SLOT]),
        (0.4, 0.1, 0.0)
    );
}
