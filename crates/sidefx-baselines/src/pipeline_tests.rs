use crate::burn;
use crate::faildetect::{
    FAIL_DETECT_FILE, FailDetectConfig, Mode, load_fail_detect, score_episodes, train_fail_detect,
};
use crate::policy::PolicyConfig;
use crate::policy_train::{POLICY_FILE, PolicyTrainConfig, clean_episodes, train_policy};
use crate::table::{self, TableInputs};
use burn::tensor::Device;
use sidefx_core::Quiet;
use sidefx_critic::model::{CriticConfig, HeadKind};
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::split::SplitConfig;
use sidefx_critic::train::TrainConfig;
use sidefx_dataset::reader::Dataset;
use sidefx_dataset::synthetic::SyntheticConfig;
use std::path::Path;

fn synthetic(dir: &Path, episodes: usize) -> Dataset {
    let cfg = SyntheticConfig {
        episodes,
        min_len: 40,
        max_len: 90,
        image_height: 16,
        image_width: 16,
        side_effect_rate: 0.4,
        seed: 9,
        ..SyntheticConfig::default()
    };
    cfg.write_and_open(&dir.join("data")).unwrap()
}

fn split() -> SplitConfig {
    SplitConfig {
        held_out: 4,
        val_fraction: 0.25,
        seed: 2,
    }
}

#[test]
fn policy_and_fail_detect_train_calibrate_and_score_held_out_windows() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 20);
    let device = Device::flex();
    let run = dir.path().join("baselines");
    let tc = PolicyTrainConfig {
        split: split(),
        stride: 6,
        batch_size: 8,
        max_steps: 6,
        eval_every: 3,
        optim: OptimConfig::new().with_lr(3e-3).with_warmup_steps(2),
        seed: 4,
        threads: 1,
    };
    let cfg = PolicyConfig::new(CriticConfig::tiny(HeadKind::Flow));
    let s = train_policy(&ds, cfg, tc, &run, false, &device, &Quiet).unwrap();
    assert!(s.clean_train_episodes > 0 && s.best_val_loss.is_finite());
    let split = split().split(ds.num_episodes()).unwrap();
    let clean = clean_episodes(&ds, &split.train).unwrap();
    assert_eq!(s.clean_train_episodes, clean.len());
    assert!(
        clean.len() < split.train.len(),
        "some training episodes have side effects"
    );

    let fc = FailDetectConfig {
        stride: 6,
        steps: 20,
        epochs: None,
        min_task_episodes: 2,
        batch_size: 16,
        hidden: 32,
        depth: 2,
        lr: 1e-3,
        threads: 1,
        ..FailDetectConfig::default()
    };
    let f = train_fail_detect(&ds, &run.join(POLICY_FILE), fc, &run, &device, &Quiet).unwrap();
    assert!(f.fit_episodes > 0 && f.calibration_episodes > 0);
    let fd = load_fail_detect(&run.join(FAIL_DETECT_FILE), &device).unwrap();
    // calibration and fitting never share an episode, and neither holds a
    // side effect or a held-out episode
    for e in &fd.meta.calibration_episodes {
        assert!(!fd.meta.fit_episodes.contains(e));
        assert!(!split.test.contains(e));
    }
    let (lz, rnd) = score_episodes(&fd, &ds, &split.test, Mode::Band, &device, &Quiet).unwrap();
    let expected: usize = split
        .test
        .iter()
        .map(|&e| (ds.episode(e).unwrap().length as usize).div_ceil(6))
        .sum();
    // window k of an episode is judged against the band at k, and flagged
    // exactly when its score reaches it
    // an episode is judged by its task's band (the band of all where its
    // task has too few calibration episodes)
    let mut at = 0;
    for (i, &e) in split.test.iter().enumerate() {
        let n = (ds.episode(e).unwrap().length as usize).div_ceil(6);
        let task = ds
            .task(ds.frame(e, 0).unwrap().task_index)
            .unwrap()
            .to_string();
        for k in 0..n {
            let (score, upper) = lz.compared[at + k];
            assert_eq!(upper, fd.meta.bands.for_task(&task).0.upper(k));
            assert_eq!(lz.outcomes[at + k].score >= 0.5, score >= upper);
        }
        let first = (0..n).find(|&k| lz.compared[at + k].0 >= lz.compared[at + k].1);
        assert_eq!(lz.first_crossing[i], first);
        at += n;
    }
    for s in [&lz, &rnd] {
        assert_eq!(s.outcomes.len(), expected);
        assert_eq!(s.first_crossing.len(), split.test.len());
        assert!(s.outcomes.iter().all(|o| o.score.is_finite()));
    }
    // a calibration episode is scored under its band's threshold at the
    // rate the band was built for: not every window is flagged
    for mode in [Mode::Band, Mode::Cumulative] {
        let cal = &fd.meta.calibration_episodes;
        let (c, _) = score_episodes(&fd, &ds, cal, mode, &device, &Quiet).unwrap();
        let flagged = c.outcomes.iter().filter(|o| o.score >= 0.5).count();
        assert!(
            flagged < c.outcomes.len() / 2,
            "{mode:?}: {flagged} of {}",
            c.outcomes.len()
        );
    }
    // the cumulative and latched modes latch: once an episode crosses, it
    // stays flagged; latched flags every window the band does and more
    let (latched, _) =
        score_episodes(&fd, &ds, &split.test, Mode::Latched, &device, &Quiet).unwrap();
    // each window's latched score is the running maximum of its episode's
    let mut at = 0;
    for &e in &split.test {
        let n = (ds.episode(e).unwrap().length as usize).div_ceil(6);
        let mut max = f64::MIN;
        for k in at..at + n {
            max = max.max(lz.outcomes[k].score);
            assert_eq!(
                latched.outcomes[k].score,
                max,
                "episode {e}, window {}",
                k - at
            );
        }
        at += n;
    }
    let (c, _) = score_episodes(&fd, &ds, &split.test, Mode::Cumulative, &device, &Quiet).unwrap();
    let mut at = 0;
    for &e in &split.test {
        let n = (ds.episode(e).unwrap().length as usize).div_ceil(6);
        let flags: Vec<bool> = latched.outcomes[at..at + n]
            .iter()
            .map(|o| o.score >= 0.5)
            .collect();
        if let Some(f) = flags.iter().position(|x| *x) {
            assert!(
                flags[f..].iter().all(|x| *x),
                "latched, episode {e}: {flags:?}"
            );
        }
        at += n;
    }
    let mut at = 0;
    for &e in &split.test {
        let n = (ds.episode(e).unwrap().length as usize).div_ceil(6);
        let flags: Vec<bool> = c.outcomes[at..at + n]
            .iter()
            .map(|o| o.score >= 0.5)
            .collect();
        if let Some(f) = flags.iter().position(|x| *x) {
            assert!(flags[f..].iter().all(|x| *x), "episode {e}: {flags:?}");
        }
        at += n;
    }
    // Table I: three tiny critics with the same split, and the baselines
    let critic_run = |name: &str, head, scene_only: bool| {
        let mut cfg = CriticConfig::tiny(head);
        cfg.action_conditioning = !scene_only;
        let out = dir.path().join(name);
        let tc = TrainConfig {
            split: crate::pipeline_tests::split(),
            stride: 6,
            val_stride: 6,
            min_val_chunks: 0,
            batch_size: 8,
            max_steps: 4,
            eval_every: 2,
            threads: 1,
            ..TrainConfig::default()
        };
        sidefx_critic::train::train(&ds, cfg, tc, &out, false, &device, &Quiet).unwrap();
        out
    };
    let inputs = TableInputs {
        name: "synthetic".into(),
        data: ds.root().to_path_buf(),
        flow: Some(critic_run("flow", HeadKind::Flow, false)),
        bce: Some(critic_run("bce", HeadKind::Bce, false)),
        scene_only: Some(critic_run("scene", HeadKind::Flow, true)),
        fail_detect: Some(run.clone()),
        vlm: None,
    };
    let t = table::build(std::slice::from_ref(&inputs), 6, &device, &Quiet).unwrap();
    let sec = &t.sections[0];
    assert_eq!(sec.held_out_episodes, split.test.len());
    let methods: Vec<&str> = sec.rows.iter().map(|r| r.method()).collect();
    // Every row but the fine-tuned VLM's, which needs a π backbone.
    assert_eq!(methods, table::METHODS[..7]);
    for r in &sec.rows {
        assert_eq!(r.confusion.total() as usize, expected, "{}", r.method());
    }
    // table.json is this serialisation: every row with its record
    let json = serde_json::to_value(&t).unwrap();
    assert_eq!(
        json["sections"][0]["rows"].as_array().unwrap().len(),
        table::METHODS.len() - 1
    );
    let back: table::Table = serde_json::from_value(json).unwrap();
    assert_eq!(back.sections[0].rows[0].record.chunks.len(), expected);
    // at another stride than its band's, FAIL-Detect is refused by name
    let e = table::build(&[inputs], 5, &device, &Quiet).unwrap_err();
    assert!(e.to_string().contains("--stride 6"), "{e}");

    // a FAIL-Detect file refuses to load as something else
    let e = crate::policy_train::load_policy(&run.join(FAIL_DETECT_FILE), &device).unwrap_err();
    assert!(
        e.to_string().contains("not a sidefx policy checkpoint"),
        "{e}"
    );
}

/// Asks the run to stop at its first checkpoint.
struct StopAtFirst(std::sync::atomic::AtomicBool);
impl sidefx_core::Progress for StopAtFirst {
    fn validated(&self, _: usize, _: &str, _: f64, _: f64) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    fn should_stop(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
}

#[test]
fn a_resumed_policy_run_matches_an_uninterrupted_one_at_any_thread_count() {
    use crate::policy_train::{POLICY_LAST, load_policy};
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path(), 16);
    let device = Device::flex();
    let tc = |threads| PolicyTrainConfig {
        split: split(),
        stride: 8,
        batch_size: 6,
        max_steps: 4,
        eval_every: 2,
        optim: OptimConfig::new().with_lr(3e-3).with_warmup_steps(2),
        seed: 5,
        threads,
    };
    let cfg = || PolicyConfig::new(CriticConfig::tiny(HeadKind::Flow));
    let straight = dir.path().join("straight");
    train_policy(&ds, cfg(), tc(1), &straight, false, &device, &Quiet).unwrap();
    let resumed = dir.path().join("resumed");
    let stop = StopAtFirst(Default::default());
    let first = train_policy(&ds, cfg(), tc(2), &resumed, false, &device, &stop).unwrap();
    assert_eq!(first.steps, 2);
    let e = train_policy(&ds, cfg(), tc(2), &resumed, false, &device, &Quiet).unwrap_err();
    assert!(e.to_string().contains("already holds a run"), "{e}");
    let done = train_policy(&ds, cfg(), tc(2), &resumed, true, &device, &Quiet).unwrap();
    assert_eq!(done.steps, 4);

    let weights = |run: &Path, file: &str| {
        let (meta, policy) = load_policy(&run.join(file), &device).unwrap();
        let bytes = sidefx_critic::checkpoint::weights_of(&run.join(file), &policy).unwrap();
        (meta.progress, bytes)
    };
    for file in [POLICY_FILE, POLICY_LAST] {
        let (a, b) = (weights(&straight, file), weights(&resumed, file));
        assert_eq!(a.0, b.0, "{file}: training state");
        assert!(a.1 == b.1, "{file}: weights differ");
    }
}
