//! The critic on datasets the tests write: loading windows, checkpoints,
//! training with resume, and evaluation.

use crate::checkpoint::{self, CheckpointError};
use crate::data::{ChunkSet, DataError, DataSpec};
use crate::eval::{EvalConfig, EvalEpisodes, evaluate};
use crate::model::{CriticConfig, HeadKind};
use crate::optim::OptimConfig;
use crate::processor::Processor;
use crate::scoring::{FlowStart, score_samples};
use crate::split::SplitConfig;
use crate::stem::CameraStem;
use crate::train::{BEST, LAST, TrainConfig, train};
use burn::tensor::Device;
use sidefx_core::{EndPolicy, WindowConfig};
use sidefx_core::{Progress, Quiet};
use sidefx_dataset::synthetic::SyntheticConfig;
use sidefx_dataset::{Dataset, WriterConfig};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

fn synthetic(dir: &Path, episodes: usize, image: usize) -> Dataset {
    let cfg = SyntheticConfig {
        episodes,
        min_len: 40,
        max_len: 90,
        image_height: image,
        image_width: image,
        seed: 5,
        ..SyntheticConfig::default()
    };
    cfg.write_and_open(&dir.join("data")).unwrap()
}

fn tiny() -> CriticConfig {
    CriticConfig::tiny(HeadKind::Flow)
}

fn window(stride: usize) -> WindowConfig {
    WindowConfig::new(50, stride, EndPolicy::Pad).unwrap()
}

fn load(ds: &Dataset, eps: &[u64], stride: usize, threads: usize) -> ChunkSet {
    let spec = DataSpec::standard(ds, 2).unwrap();
    ChunkSet::load(ds, &spec, &tiny(), window(stride), eps, threads, &|| {}).unwrap()
}

#[test]
fn windows_carry_labels_masks_and_held_actions_past_the_end() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 4, 32);
    let set = load(&ds, &[0, 1, 2, 3], 7, 2);
    for (e, ep) in set.episodes.iter().enumerate() {
        let labels = ds.labels(ep.index).unwrap().unwrap();
        assert_eq!(labels, ep.labels);
        let mine: Vec<_> = set.samples.iter().filter(|s| s.episode == e).collect();
        assert_eq!(mine.len(), ep.len.div_ceil(7));
        for s in mine {
            let want = sidefx_core::ChunkLabel::of(&s.window, &labels);
            assert_eq!(s.label, want);
        }
    }
    // The last window of episode 0 runs past the end: padded, masked, and its
    // actions past the end repeat the last real action (normalised).
    let cfg = tiny();
    let spec = DataSpec::standard(&ds, 2).unwrap();
    let norm = set.fit_normalizer(&spec).unwrap();
    let last = set.samples.iter().rposition(|s| s.episode == 0).unwrap();
    let w = set.samples[last].window;
    assert!(w.valid < 50);
    let (input, labels, mask) =
        set.batch(&[last], &Processor::new(&cfg, &spec, norm), &Device::flex());
    assert_eq!(input.images.dims(), [1, 2, 3, 16, 16]);
    assert_eq!(input.actions.dims(), [1, 50, 7]);
    let mask = mask.into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(mask.iter().filter(|m| **m == 1.0).count(), w.valid);
    let labels = labels.into_data().try_to_vec::<f32>().unwrap();
    assert!(labels[w.valid..].iter().all(|l| *l == 0.0));
    let a = input.actions.into_data().try_to_vec::<f32>().unwrap();
    let held = &a[(w.valid - 1) * 7..w.valid * 7];
    assert_eq!(&a[49 * 7..], held);
    let images = input.images.into_data().try_to_vec::<f32>().unwrap();
    assert!(images.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(images.iter().any(|v| *v > 0.0));
}

#[test]
fn loading_does_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 5, 16);
    let eps = [4, 0, 2, 3];
    let (a, b) = (load(&ds, &eps, 5, 1), load(&ds, &eps, 5, 2));
    assert_eq!(a.samples, b.samples);
    let cfg = tiny();
    let spec = DataSpec::standard(&ds, 2).unwrap();
    let norm = a.fit_normalizer(&spec).unwrap();
    assert_eq!(norm, b.fit_normalizer(&spec).unwrap());
    let idx: Vec<usize> = (0..a.samples.len()).collect();
    let p = Processor::new(&cfg, &spec, norm);
    let (x, _, _) = a.batch(&idx, &p, &Device::flex());
    let (y, _, _) = b.batch(&idx, &p, &Device::flex());
    assert_eq!(x.images.into_data(), y.images.into_data());
    assert_eq!(x.actions.into_data(), y.actions.into_data());
    assert_eq!(a.episodes[0].index, 4);
}

#[test]
fn unusable_datasets_are_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 2, 16);
    let mut spec = DataSpec::standard(&ds, 2).unwrap();
    let mut cfg = tiny();
    cfg.state_dim = 9;
    let e = ChunkSet::load(&ds, &spec, &cfg, window(5), &[0], 1, &|| {}).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(&e, DataError::Feature { field, .. } if field == "observation.state"),
        "{msg}"
    );
    assert!(msg.contains("9"), "{msg}");
    spec.cameras = vec![
        "observation.images.top".into(),
        "observation.images.side".into(),
    ];
    let e = ChunkSet::load(&ds, &spec, &tiny(), window(5), &[0], 1, &|| {}).unwrap_err();
    assert!(e.to_string().contains("observation.images.side"), "{e}");
    // more cameras asked than the dataset has: the ones it has
    assert_eq!(DataSpec::standard(&ds, 3).unwrap().cameras.len(), 2);

    // A dataset without labels.
    let dir2 = tempfile::tempdir().unwrap();
    let root = dir2.path().join("unlabeled");
    let mut w = sidefx_dataset::DatasetWriter::create(
        &root,
        &sidefx_dataset::Features::new()
            .with(
                "observation.state",
                sidefx_dataset::Feature::vector(sidefx_dataset::DType::Float32, 7),
            )
            .with(
                "action",
                sidefx_dataset::Feature::vector(sidefx_dataset::DType::Float32, 7),
            ),
        WriterConfig::default(),
    )
    .unwrap();
    w.begin_episode().unwrap();
    let mut v = sidefx_dataset::Values::new();
    v.insert(
        "observation.state".into(),
        sidefx_dataset::Value::f32(vec![0.0; 7]),
    );
    v.insert("action".into(), sidefx_dataset::Value::f32(vec![0.0; 7]));
    w.push_frame(&v, "t").unwrap();
    w.end_episode().unwrap();
    w.finish().unwrap();
    let unlabeled = Dataset::open(&root).unwrap();
    let spec = DataSpec {
        cameras: vec![],
        state: "observation.state".into(),
        action: "action".into(),
        environment: None,
        action_extra: None,
        environment_target: None,
    };
    let mut cfg = tiny();
    cfg.cameras = 0;
    let e = ChunkSet::load(&unlabeled, &spec, &cfg, window(5), &[0], 1, &|| {}).unwrap_err();
    assert!(e.to_string().contains("side_effect"), "{e}");
}

fn quick_train(steps: usize) -> TrainConfig {
    TrainConfig {
        split: SplitConfig {
            held_out: 3,
            val_fraction: 0.2,
            seed: 1,
        },
        stride: 4,
        val_stride: 8,
        min_val_chunks: 0,
        batch_size: 8,
        max_steps: steps,
        eval_every: 5,
        patience: 100,
        optim: OptimConfig::new()
            .with_lr(3e-3)
            .with_warmup_steps(3)
            .with_total_steps(steps),
        seed: 11,
        threads: 1,
        ..TrainConfig::default()
    }
}

/// Trains the tiny flow critic for 10 steps into `run`.
fn train10(
    ds: &Dataset,
    run: &Path,
    resume: bool,
    obs: &dyn Progress,
) -> Result<crate::train::TrainSummary, crate::train::TrainError> {
    train(
        ds,
        tiny(),
        quick_train(10),
        run,
        resume,
        &Device::flex(),
        obs,
    )
}

/// Stops the run after the first checkpoint.
struct StopAtFirstCheckpoint(AtomicUsize);
impl Progress for StopAtFirstCheckpoint {
    fn validated(&self, _: usize, _: &str, _: f64, _: f64) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
    fn should_stop(&self) -> bool {
        self.0.load(Ordering::Relaxed) >= 1
    }
}

#[test]
fn training_writes_checkpoints_and_a_resumed_run_matches_an_uninterrupted_one() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 10, 16);
    let device = Device::flex();
    let (straight, resumed) = (dir.path().join("a"), dir.path().join("b"));
    let s = train10(&ds, &straight, false, &Quiet).unwrap();
    assert_eq!(s.steps, 10);
    assert_eq!(
        (s.train_episodes, s.val_episodes, s.held_out_episodes),
        (6, 1, 3)
    );
    assert!(straight.join(BEST).exists() && straight.join(LAST).exists());
    // A second run into the same folder without --resume is refused.
    let e = train10(&ds, &straight, false, &Quiet);
    assert!(e.unwrap_err().to_string().contains("--resume"));

    let stop = StopAtFirstCheckpoint(AtomicUsize::new(0));
    let s = train10(&ds, &resumed, false, &stop).unwrap();
    assert_eq!(s.steps, 5);
    let s = train10(&ds, &resumed, true, &Quiet).unwrap();
    assert_eq!(s.steps, 10);

    let a = checkpoint::load(&straight.join(LAST), &device).unwrap();
    let b = checkpoint::load(&resumed.join(LAST), &device).unwrap();
    assert_eq!(a.meta.progress, b.meta.progress);
    let weights = |c: &crate::model::Critic| c.out.as_ref().unwrap().weight.val().into_data();
    assert_eq!(weights(&a.critic), weights(&b.critic));
    assert_eq!(
        a.critic.backbone.as_ref().unwrap().blocks[0]
            .attention
            .q
            .weight
            .val()
            .into_data(),
        b.critic.backbone.as_ref().unwrap().blocks[0]
            .attention
            .q
            .weight
            .val()
            .into_data()
    );
}

#[test]
fn an_averaged_run_validates_its_average_and_resumes_bit_for_bit_at_one_or_two_threads() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 10, 16);
    let device = Device::flex();
    let tc = |threads: usize| TrainConfig {
        ema: 0.9,
        threads,
        snapshots: true,
        ..quick_train(10)
    };
    let run = |name: &str, threads: usize, resume: bool, obs: &dyn Progress| {
        let out = dir.path().join(name);
        train(&ds, tiny(), tc(threads), &out, resume, &device, obs).map(|_| out)
    };
    let straight = run("two", 2, false, &Quiet).unwrap();
    let stop = StopAtFirstCheckpoint(AtomicUsize::new(0));
    run("one", 1, false, &stop).unwrap();
    let resumed = run("one", 1, true, &Quiet).unwrap();

    let a = checkpoint::load(&straight.join(LAST), &device).unwrap();
    let b = checkpoint::load(&resumed.join(LAST), &device).unwrap();
    assert_eq!(a.meta.progress, b.meta.progress);
    assert_eq!(a.meta.progress.step, 10);
    let out = |c: &crate::model::Critic| c.out.as_ref().unwrap().weight.val().into_data();
    let (avg_a, avg_b) = (a.average.as_ref().unwrap(), b.average.as_ref().unwrap());
    assert_eq!(out(&a.critic), out(&b.critic), "raw weights");
    assert_eq!(out(avg_a), out(avg_b), "averaged weights");
    // the average is not the raw weights, and it is what was validated
    assert_ne!(out(&a.critic), out(avg_a));
    let snap = straight
        .join(crate::curve::SNAPSHOTS)
        .join(crate::curve::snapshot_name(10));
    let s = checkpoint::load(&snap, &device).unwrap();
    assert_eq!(out(&s.critic), out(avg_a));
    assert!(s.average.is_none() && s.optimizer.is_none());
    // a latest checkpoint of a run that averages but holds no average
    let bytes = std::fs::read(resumed.join(LAST)).unwrap();
    let sections =
        checkpoint::read_container(&resumed.join(LAST), checkpoint::CRITIC, &bytes).unwrap();
    let (avg, optim) = checkpoint::split_average(&resumed.join(LAST), sections.optimizer).unwrap();
    assert!(avg.is_some() && !optim.is_empty());
    checkpoint::write_container(
        &resumed.join(LAST),
        checkpoint::CRITIC,
        sections.json,
        sections.weights,
        optim,
    )
    .unwrap();
    let e = run("one", 1, true, &Quiet).unwrap_err().to_string();
    assert!(e.contains("holds no average"), "{e}");
    // a cut average is refused, naming the file
    let cut = &sections.optimizer[..40];
    let e = checkpoint::split_average(Path::new("x.sfxc"), cut).unwrap_err();
    assert!(e.to_string().contains("x.sfxc") && e.to_string().contains("truncated"));
}

#[test]
fn a_warm_start_begins_from_its_parents_weights_and_keeps_its_held_out_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 10, 16);
    let device = Device::flex();
    let parent = dir.path().join("parent");
    train10(&ds, &parent, false, &Quiet).unwrap();
    let more = SyntheticConfig {
        episodes: 5,
        min_len: 40,
        max_len: 90,
        image_height: 16,
        image_width: 16,
        seed: 9,
        ..SyntheticConfig::default()
    }
    .write_and_open(&dir.path().join("more"))
    .unwrap();
    let merged_dir = dir.path().join("merged");
    let opts = sidefx_dataset::merge::MergeOptions::default();
    sidefx_dataset::merge::merge(&[ds, more], &merged_dir, opts, &mut |_, _| {}).unwrap();
    let more = Dataset::open(dir.path().join("more")).unwrap();
    let merged = Dataset::open(&merged_dir).unwrap();
    // A learning rate of 0 leaves the weights as they begin: the parent's.
    let tc = |from: &Path| TrainConfig {
        warm_start: Some(from.to_path_buf()),
        optim: OptimConfig::new().with_lr(0.0).with_total_steps(5),
        ..quick_train(5)
    };
    let child = dir.path().join("child");
    // The model settings given are the parent's own, whatever is asked.
    let s = train(
        &merged,
        CriticConfig::tiny(HeadKind::Bce),
        tc(&parent),
        &child,
        false,
        &device,
        &Quiet,
    )
    .unwrap();
    assert!(s.init_report.unwrap().contains("warm start"));
    let p = checkpoint::load(&parent.join(BEST), &device).unwrap();
    let c = checkpoint::load(&child.join(BEST), &device).unwrap();
    let json = |m: &checkpoint::CheckpointMeta| serde_json::to_string(&m.config).unwrap();
    assert_eq!(json(&c.meta), json(&p.meta));
    assert_eq!(c.meta.split.test, p.meta.split.test);
    assert_eq!(c.meta.norm, p.meta.norm);
    assert_eq!(s.held_out_episodes, p.meta.split.test.len());
    assert_eq!(
        s.train_episodes + s.val_episodes,
        15 - p.meta.split.test.len()
    );
    let out = |c: &crate::model::Critic| c.out.as_ref().unwrap().weight.val().into_data();
    assert_eq!(out(&c.critic), out(&p.critic));
    // A dataset that does not begin with the parent's episodes is refused.
    let e = train(
        &more,
        tiny(),
        tc(&parent),
        &dir.path().join("bad"),
        false,
        &device,
        &Quiet,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("not the first episodes") && e.contains("critic.sfxc"),
        "{e}"
    );
}

#[test]
fn save_then_load_gives_bit_identical_scores_and_foreign_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 8, 16);
    let device = Device::flex();
    let run = dir.path().join("run");
    train(
        &ds,
        CriticConfig::tiny(HeadKind::Bce),
        quick_train(5),
        &run,
        false,
        &device,
        &Quiet,
    )
    .unwrap();
    let file = run.join(BEST);
    let l = checkpoint::load(&file, &device).unwrap();
    let set = load(&ds, &l.meta.split.test, 6, 1);
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    let score = |c: &crate::model::Critic| {
        score_samples(
            c,
            &l.meta.processor(),
            &set,
            &idx,
            7,
            (3, FlowStart::Noise),
            &device,
            &|_| {},
        )
    };
    let before = score(&l.critic);
    // Save the loaded critic again and load that: same bytes of scores.
    let copy = dir.path().join("copy.sfxc");
    checkpoint::save(&copy, &l.meta, &l.critic, None).unwrap();
    let again = checkpoint::load(&copy, &device).unwrap();
    assert_eq!(before, score(&again.critic));
    // A file written before defaulted fields joined the config reads with
    // their defaults, as the model in it was built.
    let bytes = std::fs::read(&copy).unwrap();
    let sections = checkpoint::read_container(&copy, checkpoint::CRITIC, &bytes).unwrap();
    let mut meta: serde_json::Value = serde_json::from_slice(sections.json).unwrap();
    let config = meta["config"].as_object_mut().unwrap();
    for key in [
        "aux_environment",
        "aux_weight",
        "action_patch",
        "camera_stem",
    ] {
        assert!(config.remove(key).is_some(), "{key}");
    }
    let older = dir.path().join("older.sfxc");
    let json = serde_json::to_vec(&meta).unwrap();
    checkpoint::write_container(&older, checkpoint::CRITIC, &json, sections.weights, &[]).unwrap();
    let read = checkpoint::load(&older, &device).unwrap();
    assert_eq!(read.meta.config.aux_environment, 0);
    assert_eq!(read.meta.config.action_patch, 1);
    assert_eq!(before, score(&read.critic));
    // A required field is not made up.
    meta["config"].as_object_mut().unwrap().remove("horizon");
    let json = serde_json::to_vec(&meta).unwrap();
    checkpoint::write_container(&older, checkpoint::CRITIC, &json, sections.weights, &[]).unwrap();
    let e = checkpoint::read_meta(&older).unwrap_err();
    assert!(e.to_string().contains("horizon"), "{e}");
    // Flow scores do not depend on the batch a chunk lands in.
    let flow = CriticConfig::tiny(HeadKind::Flow).init(&device);
    let with = |batch, noise| {
        score_samples(
            &flow,
            &Processor::new(&tiny(), &l.meta.spec, l.meta.norm.clone()),
            &set,
            &idx,
            batch,
            noise,
            &device,
            &|_| {},
        )
    };
    let one = with(1, (3, FlowStart::Noise));
    let many = with(64, (3, FlowStart::Noise));
    // The median start ignores the seed; sampled noise does not.
    assert_eq!(
        with(64, (3, FlowStart::Median)),
        with(64, (4, FlowStart::Median))
    );
    assert_ne!(many, with(64, (4, FlowStart::Noise)));
    for (a, b) in one.iter().zip(&many) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5);
        }
    }

    let mut bytes = std::fs::read(&file).unwrap();
    bytes[8] = 99;
    let other = dir.path().join("v99.sfxc");
    std::fs::write(&other, &bytes).unwrap();
    let e = checkpoint::load(&other, &device).err().unwrap();
    assert!(
        matches!(
            e,
            CheckpointError::Version {
                found: 99,
                supported: checkpoint::FORMAT_VERSION,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("v99.sfxc"));
    let cut = dir.path().join("cut.sfxc");
    std::fs::write(&cut, &std::fs::read(&file).unwrap()[..500]).unwrap();
    assert!(matches!(
        checkpoint::load(&cut, &device).err().unwrap(),
        CheckpointError::Corrupt { .. }
    ));
    let junk = dir.path().join("junk.sfxc");
    std::fs::write(&junk, b"hello world, not a checkpoint").unwrap();
    assert!(matches!(
        checkpoint::load(&junk, &device).err().unwrap(),
        CheckpointError::NotACheckpoint { .. }
    ));
}

#[test]
fn evaluation_reports_the_held_out_chunks_of_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 8, 16);
    let device = Device::flex();
    let run = dir.path().join("run");
    train(&ds, tiny(), quick_train(5), &run, false, &device, &Quiet).unwrap();
    let ec = EvalConfig {
        stride: 3,
        threads: 1,
        ..EvalConfig::default()
    };
    let r = evaluate(&ds, &run.join(BEST), &ec, &device, &|_, _, _| {}).unwrap();
    let meta = checkpoint::read_meta(&run.join(BEST)).unwrap();
    let frames: usize = meta
        .split
        .test
        .iter()
        .map(|&e| ds.episode(e).unwrap().length as usize)
        .sum::<usize>();
    let expected: usize = meta
        .split
        .test
        .iter()
        .map(|&e| (ds.episode(e).unwrap().length as usize).div_ceil(3))
        .sum();
    assert!(frames > 0);
    assert_eq!(r.evaluation.chunks as usize, expected);
    assert_eq!((r.stride, r.episode_count), (3, 3));
    let c = &r.evaluation.confusion;
    assert_eq!(c.total() as usize, expected);
    assert!(r.timelines.iter().all(|t| t.scores.len() == t.labels.len()));
    // eval.json is this serialisation
    let json = serde_json::to_value(&r).unwrap();
    assert_eq!(json["stride"], 3);
    // Intervals over the three held-out episodes, drawn from the eval seed.
    let i = r.intervals.as_ref().expect("three episodes");
    assert_eq!((i.episodes, i.bootstrap.seed), (3, ec.seed));
    assert!(i.mcc.low <= i.mcc.high && i.recall.low <= i.recall.high);
    assert_eq!(json["intervals"]["resamples"], 1000);

    // Another dataset cannot be judged against this run's held-out list.
    let other = synthetic(&dir.path().join("other"), 9, 16);
    let e = evaluate(&other, &run.join(BEST), &ec, &device, &|_, _, _| {}).unwrap_err();
    assert!(e.to_string().contains("--episodes all"), "{e}");
    let all = EvalConfig {
        episodes: EvalEpisodes::All,
        ..ec
    };
    let r = evaluate(&other, &run.join(BEST), &all, &device, &|_, _, _| {}).unwrap();
    assert_eq!(r.episode_count, 9);
}

#[test]
fn the_benchmark_measures_every_figure() {
    let b = crate::bench::run(
        &tiny(),
        &crate::bench::CriticBenchConfig {
            repeat: 2,
            candidates: 3,
            train_steps: 1,
            train_repeat: 2,
            train_batch: 2,
        },
        &Device::flex(),
        &|_| {},
    );
    assert_eq!(b.candidates, 3);
    assert_eq!(b.prefix_tokens, tiny().prefix_len());
    assert!(b.parameters > 1000);
    for t in [
        b.one_chunk,
        b.k_chunks,
        b.one_chunk_uncached,
        b.k_chunks_uncached,
        b.train_samples_per_s,
    ] {
        assert!(t.min > 0.0 && t.min <= t.median && t.median <= t.max);
    }
    assert!(b.cache_speedup > 0.0);
}

#[test]
fn a_live_observation_judged_scores_exactly_what_the_dataset_path_scores() {
    use crate::judge::TrainedCritic;
    use crate::processor::{Observation, ProcessError};
    use crate::scoring::sample_noise;
    let dir = tempfile::tempdir().unwrap();
    // 24-pixel cameras for a 16-pixel critic: both paths must resize alike.
    let ds = synthetic(dir.path(), 8, 24);
    let device = Device::flex();
    let run = dir.path().join("run");
    train(&ds, tiny(), quick_train(5), &run, false, &device, &Quiet).unwrap();
    let critic = TrainedCritic::load(&run.join(BEST), &device).unwrap();
    assert_eq!(
        critic.flow_start, critic.meta.train.flow_start,
        "read as validated"
    );
    let spec = critic.meta.spec.clone();
    let set = load(&ds, &critic.meta.split.test, 6, 1);
    let p = critic.meta.processor();
    let (h, ad) = (p.horizon, p.action_dim);
    let idx: Vec<usize> = (0..set.samples.len()).collect();
    // What a robot would send: the recorded frame's full-size cameras, its state, the instruction.
    let observe = |episode: u64, frame: usize, instruction: &str| {
        let f = ds.frame(episode, frame as u64).unwrap();
        let ep = set.episodes.iter().find(|e| e.index == episode).unwrap();
        Observation {
            images: spec
                .cameras
                .iter()
                .map(|cam| match f.get(cam) {
                    Some(sidefx_dataset::Value::Image(img)) => (cam.clone(), img.to_rgb().unwrap()),
                    other => panic!("{cam}: {other:?}"),
                })
                .collect(),
            state: ep.state[frame * 7..(frame + 1) * 7].to_vec(),
            instruction: instruction.to_string(),
            environment: None,
        }
    };
    let mut judged = 0;
    for start in [FlowStart::Median, FlowStart::Noise] {
        let want = score_samples(
            &critic.critic,
            &p,
            &set,
            &idx,
            1,
            (3, start),
            &device,
            &|_| {},
        );
        for (i, smp) in set.samples.iter().enumerate().step_by(4) {
            let (e, w) = (&set.episodes[smp.episode], smp.window);
            let obs = observe(e.index, w.start, set.instruction(smp));
            let chunk: Vec<Vec<f32>> = (w.start..w.start + w.valid)
                .map(|f| e.actions[f * ad..(f + 1) * ad].to_vec())
                .collect();
            let noise = match start {
                FlowStart::Median => vec![0.0; h],
                FlowStart::Noise => sample_noise(3, e.index, w.start, h),
            };
            let j = critic.judge_with_noise(&obs, &[chunk], noise).unwrap();
            assert_eq!(
                j.scores[0], want[i],
                "episode {} frame {}",
                e.index, w.start
            );
            let real = sidefx_core::metrics::chunk_score(&want[i], &smp.label.mask).unwrap();
            assert_eq!(j.verdicts[0].score, real);
            assert_eq!(j.verdicts[0].actions, w.valid);
            judged += 1;
        }
    }
    assert!(judged >= 4);

    // K candidates at once; a short chunk's padding is never judged.
    let smp = &set.samples[0];
    let e = &set.episodes[smp.episode];
    let mut obs = observe(e.index, 0, set.instruction(smp));
    let full: Vec<Vec<f32>> = (0..h)
        .map(|f| e.actions[f * ad..(f + 1) * ad].to_vec())
        .collect();
    let short = full[..3].to_vec();
    let j = critic.judge(&obs, &[full.clone(), short.clone()]).unwrap();
    assert_eq!(j.scores.len(), 2);
    assert!(j.scores.iter().all(|s| s.len() == h));
    assert_eq!(j.verdicts[1].actions, 3);
    let top = j.scores[1][..3]
        .iter()
        .map(|&v| v as f64)
        .fold(f64::MIN, f64::max);
    assert_eq!(j.verdicts[1].score, top);
    if let Some(k) = j.verdicts[0].first_risky_step {
        assert!(j.scores[0][k] as f64 >= j.threshold);
    }
    assert!(j.safest().is_some());

    // Bad input names what is wrong.
    let bad = |obs: &Observation, chunks: &[Vec<Vec<f32>>]| critic.judge(obs, chunks).unwrap_err();
    assert_eq!(bad(&obs, &[]), ProcessError::NoCandidates);
    let mut wide = short.clone();
    wide[2].push(0.0);
    let e = bad(&obs, &[full.clone(), wide]);
    assert!(e.to_string().contains("candidate 1: action 2"), "{e}");
    let mut nan = short.clone();
    nan[0][0] = f32::NAN;
    assert!(bad(&obs, &[nan]).to_string().contains("not finite"));
    obs.images.remove(&spec.cameras[1]);
    let e = bad(&obs, &[short]);
    assert!(e.to_string().contains(&spec.cameras[1]), "{e}");
}

#[test]
fn training_on_one_or_two_threads_writes_the_same_critic() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 10, 16);
    for conv in [false, true] {
        same_critic_on_one_or_two_threads(dir.path(), &ds, conv);
    }
}

/// With `conv`, the conv stem and random shifts.
fn same_critic_on_one_or_two_threads(dir: &Path, ds: &Dataset, conv: bool) {
    let run = |threads: usize| {
        let out = dir.join(format!("threads-{threads}-{conv}"));
        let tc = TrainConfig {
            threads,
            random_shift: if conv { 2 } else { 0 },
            ..quick_train(6)
        };
        let stem = if conv {
            CameraStem::Conv
        } else {
            CameraStem::Patches
        };
        let cfg = tiny().with_camera_stem(stem);
        train(ds, cfg, tc, &out, false, &Device::flex(), &Quiet).unwrap();
        let bytes = std::fs::read(out.join(BEST)).unwrap();
        let sections = checkpoint::read_container(&out.join(BEST), checkpoint::CRITIC, &bytes)
            .unwrap()
            .weights
            .to_vec();
        let meta = checkpoint::load(&out.join(BEST), &Device::flex())
            .unwrap()
            .meta;
        (sections, meta.progress)
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.1, two.1, "training history");
    assert!(one.0 == two.0, "weights differ between one and two threads");
}

#[test]
fn a_small_validation_set_is_made_denser_until_it_has_enough_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 10, 16);
    let device = Device::flex();
    let run = |min_val_chunks: usize, name: &str| {
        let tc = TrainConfig {
            min_val_chunks,
            ..quick_train(1)
        };
        train(
            &ds,
            tiny(),
            tc,
            &dir.path().join(name),
            false,
            &device,
            &Quiet,
        )
        .unwrap()
    };
    let given = run(0, "given");
    assert_eq!(given.val_stride, 8);
    // One more than stride 8 gives: halved once is enough.
    let once = run(given.val_chunks + 1, "once");
    assert_eq!(once.val_stride, 4);
    assert!(
        once.val_chunks > given.val_chunks,
        "{} {}",
        once.val_chunks,
        given.val_chunks
    );
    // More than every frame gives: down to stride 1, and no further.
    let all = run(1_000_000, "all");
    assert_eq!(all.val_stride, 1);
    assert!(all.val_chunks > once.val_chunks);
}

#[test]
fn a_learning_curve_scores_every_snapshot_on_the_held_out_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 10, 16);
    let run = dir.path().join("run");
    let tc = TrainConfig {
        eval_every: 2,
        snapshots: true,
        ..quick_train(6)
    };
    let device = Device::flex();
    train(&ds, tiny(), tc, &run, false, &device, &Quiet).unwrap();
    let files = crate::curve::snapshots(&run).unwrap();
    assert_eq!(files.len(), 3);
    let ec = EvalConfig {
        stride: 4,
        threads: 1,
        ..EvalConfig::default()
    };
    let calls = AtomicUsize::new(0);
    let curve = crate::curve::learning_curve(&ds, &run, &ec, &device, &|_, _| {
        calls.fetch_add(1, Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(calls.load(Ordering::Relaxed), 3);
    let steps: Vec<usize> = curve.points.iter().map(|p| p.step).collect();
    assert_eq!(steps, [2, 4, 6]);
    assert!(curve.points.iter().all(|p| p.samples == p.step * 8));
    assert_eq!(curve.episodes, 3);
    // each point is what evaluating that snapshot gives
    for (file, point) in files.iter().zip(&curve.points) {
        let r = evaluate(&ds, file, &ec, &device, &|_, _, _| {}).unwrap();
        assert_eq!(r.evaluation.chunks as usize, curve.chunks);
        assert!(
            (r.evaluation.scores.mcc - point.mcc).abs() < 1e-12,
            "{}",
            file.display()
        );
        assert!((r.evaluation.scores.recall - point.recall).abs() < 1e-12);
    }
}

#[test]
fn a_robot_of_other_shapes_trains_a_critic_sized_for_it() {
    // one wrist camera, 5 state and 4 action numbers, 10 fps
    let dir = tempfile::tempdir().unwrap();
    let cfg = SyntheticConfig {
        episodes: 10,
        min_len: 40,
        max_len: 90,
        image_height: 16,
        image_width: 16,
        cameras: vec!["observation.images.wrist".into()],
        state_dim: 5,
        action_dim: 4,
        fps: 10.0,
        seed: 3,
        ..SyntheticConfig::default()
    };
    let root = dir.path().join("data");
    cfg.write(&root, WriterConfig::default(), &mut |_| {})
        .unwrap();
    let ds = Dataset::open(&root).unwrap();
    let spec = DataSpec::standard(&ds, 2).unwrap();
    assert_eq!(spec.cameras, ["observation.images.wrist"]);
    let critic = spec.size(&ds, tiny()).unwrap();
    assert_eq!(
        (critic.cameras, critic.state_dim, critic.action_dim),
        (1, 5, 4)
    );
    let run = dir.path().join("run");
    let device = Device::flex();
    crate::train::train_on(
        &ds,
        Some(&spec),
        critic,
        quick_train(4),
        &run,
        false,
        &device,
        &Quiet,
    )
    .unwrap();
    let ec = EvalConfig {
        threads: 1,
        ..EvalConfig::default()
    };
    let r = evaluate(&ds, &run.join(BEST), &ec, &device, &|_, _, _| {}).unwrap();
    assert!(r.evaluation.chunks > 0);
}

#[test]
fn a_video_dataset_trains_and_evaluates_like_its_image_twin() {
    // The same synthetic recordings, cameras as PNG and as AV1 video.
    let dir = tempfile::tempdir().unwrap();
    let write = |video: bool| {
        let cfg = SyntheticConfig {
            episodes: 6,
            min_len: 40,
            max_len: 60,
            seed: 5,
            video,
            ..SyntheticConfig::default()
        };
        let root = dir.path().join(if video { "video" } else { "image" });
        cfg.write(&root, WriterConfig::default(), &mut |_| {})
            .unwrap();
        Dataset::open(&root).unwrap()
    };
    let (img, vid) = (write(false), write(true));
    assert_eq!(vid.features().video_keys().len(), 2);
    let eps = [0, 3, 5];
    let (a, b) = (load(&img, &eps, 5, 1), load(&vid, &eps, 5, 2));
    assert_eq!(a.samples, b.samples);
    for (x, y) in a.episodes.iter().zip(&b.episodes) {
        assert_eq!((&x.actions, &x.labels), (&y.actions, &y.labels));
    }
    let spec = DataSpec::standard(&img, 2).unwrap();
    let p = Processor::new(&tiny(), &spec, a.fit_normalizer(&spec).unwrap());
    let idx: Vec<usize> = (0..a.samples.len()).collect();
    let (x, _, _) = a.batch(&idx, &p, &Device::flex());
    let (y, _, _) = b.batch(&idx, &p, &Device::flex());
    let (x, y) = (
        x.images.into_data().try_to_vec::<f32>().unwrap(),
        y.images.into_data().try_to_vec::<f32>().unwrap(),
    );
    // Pixels in [-1, 1]: codec error after the resize is a few levels of 255.
    let err = x.iter().zip(&y).map(|(p, q)| (p - q).abs()).sum::<f32>() / x.len() as f32;
    assert!(err > 0.0 && err < 0.05, "mean difference {err}");

    let run = dir.path().join("run");
    let device = Device::flex();
    train(&vid, tiny(), quick_train(4), &run, false, &device, &Quiet).unwrap();
    let ec = EvalConfig {
        threads: 2,
        ..EvalConfig::default()
    };
    let r = evaluate(&vid, &run.join(BEST), &ec, &device, &|_, _, _| {}).unwrap();
    let twin = evaluate(&img, &run.join(BEST), &ec, &device, &|_, _, _| {}).unwrap();
    assert_eq!(r.evaluation.chunks, twin.evaluation.chunks);
    assert!(r.evaluation.chunks > 0);
}

#[test]
fn an_episode_scorer_gives_the_timelines_evaluation_draws() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 6, 16);
    let device = Device::flex();
    let run = dir.path().join("run");
    train(&ds, tiny(), quick_train(4), &run, false, &device, &Quiet).unwrap();
    let ec = EvalConfig {
        threads: 1,
        episodes: EvalEpisodes::All,
        ..EvalConfig::default()
    };
    let r = evaluate(&ds, &run.join(BEST), &ec, &device, &|_, _, _| {}).unwrap();
    let scorer =
        crate::episode_scores::EpisodeScorer::load(&run.join(BEST), ec.stride, &device).unwrap();
    assert!(!r.timelines.is_empty());
    for t in &r.timelines {
        let s = scorer.frame_scores(&ds, t.episode).unwrap();
        assert_eq!(s.len(), t.scores.len());
        let worst = s
            .iter()
            .zip(&t.scores)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            worst < 1e-5,
            "episode {}: scores differ by {worst}",
            t.episode
        );
    }
}
