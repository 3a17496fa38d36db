use crate::burn;
use crate::faildetect::{
    FAIL_DETECT_FILE, FailDetectConfig, load_fail_detect, score_episodes, train_fail_detect,
};
use crate::policy::PolicyConfig;
use crate::policy_train::{POLICY_FILE, PolicyTrainConfig, clean_episodes, train_policy};
use burn::tensor::Device;
use sidefx_critic::model::{CriticConfig, HeadKind};
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::split::SplitConfig;
use sidefx_critic::train::Quiet;
use sidefx_dataset::reader::Dataset;
use sidefx_dataset::synthetic::SyntheticConfig;
use sidefx_dataset::writer::WriterConfig;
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
    let root = dir.join("data");
    cfg.write(&root, WriterConfig::default(), &mut |_| {})
        .unwrap();
    Dataset::open(&root).unwrap()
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
    let s = train_policy(&ds, cfg, tc, &run, &device, &Quiet).unwrap();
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
    let (lz, rnd) = score_episodes(&fd, &ds, &split.test, &device, &Quiet).unwrap();
    let expected: usize = split
        .test
        .iter()
        .map(|&e| (ds.episode(e).unwrap().length as usize).div_ceil(6))
        .sum();
    for s in [&lz, &rnd] {
        assert_eq!(s.outcomes.len(), expected);
        assert_eq!(s.first_crossing.len(), split.test.len());
        assert!(s.outcomes.iter().all(|o| o.score.is_finite()));
    }
    // a calibration episode is scored under its band's threshold at the
    // rate the band was built for: not every window is flagged
    let (cal, _) =
        score_episodes(&fd, &ds, &fd.meta.calibration_episodes, &device, &Quiet).unwrap();
    let flagged = cal.outcomes.iter().filter(|o| o.score >= 0.5).count();
    assert!(
        flagged < cal.outcomes.len() / 2,
        "{flagged} of {}",
        cal.outcomes.len()
    );
    // a FAIL-Detect file refuses to load as something else
    let e = crate::policy_train::load_policy(&run.join(FAIL_DETECT_FILE), &device).unwrap_err();
    assert!(
        e.to_string().contains("not a sidefx policy checkpoint"),
        "{e}"
    );
}
