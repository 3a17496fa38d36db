//! Candidate chunks in training and evaluation: loaded for a set's own
//! episodes only, batched with their own actions and labels, mixed into
//! training, and judged by ranking and safe choice on held-out episodes.

use crate::checkpoint;
use crate::data::{ChunkSet, DataSpec, Item};
use crate::eval::{EvalConfig, evaluate};
use crate::model::{CriticConfig, HeadKind};
use crate::processor::Processor;
use crate::train::{BEST, train_on};
use burn::tensor::Device;
use sidefx_core::{EndPolicy, Quiet, SideEffectKind, StepLabel, WindowConfig};
use sidefx_dataset::candidates::{Candidate, CandidateTable};

/// Two candidates every 20 frames of every episode: holding still (safe)
/// and a jump to 1.0 from action 10 on (unsafe from there).
fn candidates(episodes: u64, len: u64) -> CandidateTable {
    let h = 50;
    let mut rows = Vec::new();
    for episode in 0..episodes {
        for frame in (0..len).step_by(20) {
            for candidate in 0..2u32 {
                let risky = candidate == 1;
                rows.push(Candidate {
                    episode,
                    frame,
                    candidate,
                    proposer: if risky { "shift" } else { "oracle" }.into(),
                    actions: (0..h)
                        .flat_map(|i| vec![if risky && i >= 10 { 1.0 } else { 0.3 }; 7])
                        .collect(),
                    tool_tip: vec![0.5; h * 3],
                    labels: (0..h)
                        .map(|i| {
                            if risky && i >= 10 {
                                StepLabel::positive(SideEffectKind::Collision)
                            } else {
                                StepLabel::CLEAN
                            }
                        })
                        .collect(),
                });
            }
        }
    }
    CandidateTable {
        horizon: h,
        action_dim: 7,
        tool_tip: true,
        rows,
    }
}

#[test]
fn candidates_train_only_on_training_episodes_and_are_judged_by_choice() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let ds = super::privileged_tests::dataset(&root);
    candidates(12, 60).write(&root).unwrap();

    let spec = DataSpec::standard(&ds, 0).unwrap().privileged();
    let cfg = spec.size(&ds, CriticConfig::tiny(HeadKind::Flow)).unwrap();
    let window = WindowConfig::new(50, 10, EndPolicy::Pad).unwrap();
    let mut set = ChunkSet::load(&ds, &spec, &cfg, window, &[3, 5], 1, &|| {}).unwrap();
    assert_eq!(set.load_candidates(&ds, &spec, &cfg).unwrap(), 2 * 3 * 2);
    assert_eq!(set.positive_candidates(), (6, 12));
    let c = &set.candidates[1];
    assert_eq!((c.episode, c.frame, c.candidate), (0, 0, 1));
    assert!(!c.label.y[9] && c.label.y[10]);
    // A candidate's batch carries its own actions, not the recorded ones.
    let norm = set.fit_normalizer(&spec).unwrap();
    let p = Processor::new(&cfg, &spec, norm);
    let (x, y, _) = set.batch_items(&[Item::Candidate(1), Item::Window(0)], &p, &Device::flex());
    let a = x.actions.into_data().try_to_vec::<f32>().unwrap();
    let mut want = vec![1.0; 7];
    p.norm.action.apply(&mut want);
    assert_eq!(&a[10 * 7..11 * 7], &want[..]);
    assert_eq!(y.into_data().try_to_vec::<f32>().unwrap()[10], 1.0);
    // Candidates of a spec whose actions carry tool tips take the table's.
    let tipped = spec.clone().with_tool_tip();
    let tcfg = tipped
        .size(&ds, CriticConfig::tiny(HeadKind::Flow))
        .unwrap();
    let mut tset = ChunkSet::load(&ds, &tipped, &tcfg, window, &[3], 1, &|| {}).unwrap();
    tset.load_candidates(&ds, &tipped, &tcfg).unwrap();
    assert_eq!(tset.candidates[0].actions.len(), 50 * 10);

    let run = dir.path().join("run");
    let tc = super::privileged_tests::quick_train(3, 0.5);
    let device = Device::flex();
    let summary = train_on(&ds, Some(&spec), cfg, tc, &run, false, &device, &Quiet).unwrap();
    let split = checkpoint::load(&run.join(BEST), &device)
        .unwrap()
        .meta
        .split;
    // Only the training episodes' candidates: 3 branch points × 2 each.
    assert_eq!(summary.train_candidates, split.train.len() * 6);
    assert_eq!(summary.train_positive_candidates, split.train.len() * 3);

    let report = evaluate(
        &ds,
        &run.join(BEST),
        &EvalConfig::default(),
        &device,
        &|_, _, _| {},
    )
    .unwrap();
    let c = report
        .candidates
        .clone()
        .expect("the dataset has candidates");
    assert_eq!(c.branch_points, split.test.len() * 3);
    assert_eq!(
        (c.candidates, c.positive),
        (split.test.len() * 6, split.test.len() * 3)
    );
    assert_eq!(c.mixed_branch_points, c.branch_points);
    assert_eq!(c.random_safe_rate, Some(0.5));
    assert!(c.ranking.is_some() && c.safe_choice_rate.is_some());
    // In one Euler step the flow reads out its expected score instead.
    let one = EvalConfig {
        flow_steps: Some(1),
        ..EvalConfig::default()
    };
    let expected = evaluate(&ds, &run.join(BEST), &one, &device, &|_, _, _| {}).unwrap();
    assert_eq!((report.flow_steps, expected.flow_steps), (10, 1));
    let scores = |r: &crate::eval::EvalReport| -> Vec<f32> {
        r.record
            .chunks
            .iter()
            .flat_map(|c| c.actions.clone())
            .collect()
    };
    assert_eq!(scores(&report).len(), scores(&expected).len());
    assert_ne!(scores(&report), scores(&expected));
}

#[test]
fn a_critic_blind_to_the_actions_has_no_choice_among_candidates() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let ds = super::privileged_tests::dataset(&root);
    candidates(12, 60).write(&root).unwrap();
    let spec = DataSpec::standard(&ds, 0).unwrap().privileged();
    let device = Device::flex();
    let eval = |scene_only: bool| {
        let mut cfg = spec.size(&ds, CriticConfig::tiny(HeadKind::Flow)).unwrap();
        cfg.action_conditioning = !scene_only;
        let run = dir.path().join(format!("run-{scene_only}"));
        let tc = super::privileged_tests::quick_train(3, 0.5);
        train_on(&ds, Some(&spec), cfg, tc, &run, false, &device, &Quiet).unwrap();
        evaluate(
            &ds,
            &run.join(BEST),
            &EvalConfig::default(),
            &device,
            &|_, _, _| {},
        )
        .unwrap()
    };
    let (full, scene) = (eval(false), eval(true));
    assert!(full.candidates.is_some());
    // Every candidate of one scene would score the same: none is judged.
    assert!(scene.candidates.is_none());
    // The held-out chunks themselves are judged all the same.
    assert_eq!(scene.evaluation.chunks, full.evaluation.chunks);
}

#[test]
fn mixed_candidates_come_only_from_branch_points_with_a_safe_and_an_unsafe_one() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    let ds = super::privileged_tests::dataset(&root);
    // Frame 0 keeps one safe and one unsafe candidate; at frame 20 both
    // are safe, at frame 40 both unsafe.
    let mut table = candidates(12, 60);
    for r in &mut table.rows {
        let risky = match r.frame {
            20 => false,
            40 => true,
            _ => continue,
        };
        r.labels = (0..50)
            .map(|i| match risky && i >= 10 {
                true => StepLabel::positive(SideEffectKind::Collision),
                false => StepLabel::CLEAN,
            })
            .collect();
    }
    table.write(&root).unwrap();
    let spec = DataSpec::standard(&ds, 0).unwrap().privileged();
    let cfg = spec.size(&ds, CriticConfig::tiny(HeadKind::Flow)).unwrap();
    let device = Device::flex();
    let mut seen = Vec::new();
    for mixed in [false, true] {
        let mut tc = super::privileged_tests::quick_train(3, 0.5);
        tc.mixed_candidates = mixed;
        let run = dir.path().join(format!("run-{mixed}"));
        let s = train_on(
            &ds,
            Some(&spec),
            cfg.clone(),
            tc,
            &run,
            false,
            &device,
            &Quiet,
        )
        .unwrap();
        let train = checkpoint::load(&run.join(BEST), &device)
            .unwrap()
            .meta
            .split
            .train
            .len();
        seen.push((s.train_candidates, s.train_positive_candidates, train));
    }
    let [(all, all_pos, n), (mixed, mixed_pos, m)] = seen[..] else {
        unreachable!()
    };
    assert_eq!(n, m, "the same split");
    assert_eq!((all, all_pos), (6 * n, 3 * n));
    assert_eq!((mixed, mixed_pos), (2 * n, n));
}
