//! A copy of a dataset with one numeric feature's values replaced.

mod common;

use common::*;
use sidefx_dataset::rewrite::replace_feature;
use sidefx_dataset::{Columns, Dataset, NumericVec, Problem};

const STATE: &str = "observation.state";

/// Each frame's new state: episode, frame and component told apart.
fn new_state(ds: &Dataset) -> Vec<NumericVec> {
    let dim = ds.features().get(STATE).unwrap().numel();
    ds.episodes()
        .iter()
        .map(|ep| {
            NumericVec::Float32(
                (0..ep.length as usize * dim)
                    .map(|i| 100.0 * ep.index as f32 + (i / dim) as f32 + 0.01 * (i % dim) as f32)
                    .collect(),
            )
        })
        .collect()
}

#[test]
fn a_feature_is_replaced_and_everything_else_carried_over() {
    let (dir, root) = small_dataset();
    let ds = Dataset::open(&root).unwrap();
    let out = dir.path().join("copy");
    let s = replace_feature(&ds, STATE, new_state(&ds), &out, false).unwrap();
    assert_eq!(s.data_files, 1);
    assert!(s.linked + s.copied > 0, "{s:?}");
    let copy = Dataset::open(&out).unwrap();
    assert_eq!(copy.num_frames(), ds.num_frames());
    let dim = ds.features().get(STATE).unwrap().numel();
    let mut largest = f64::MIN;
    for ep in ds.episodes() {
        let before = ds.episode_frames(ep.index, &Columns::All).unwrap();
        let after = copy.episode_frames(ep.index, &Columns::All).unwrap();
        assert_eq!(before.len(), after.len());
        for (b, a) in before.iter().zip(&after) {
            let want: Vec<f32> = (0..dim)
                .map(|c| 100.0 * ep.index as f32 + a.frame_index as f32 + 0.01 * c as f32)
                .collect();
            assert_eq!(a.values[STATE].as_f32().unwrap(), want.as_slice());
            largest = largest.max(want[dim - 1] as f64);
            // Every other column as it was: actions, labels, images.
            for (k, v) in &b.values {
                if k != STATE {
                    assert_eq!(
                        &a.values[k], v,
                        "episode {} frame {}: {k}",
                        ep.index, a.frame_index
                    );
                }
            }
        }
    }
    // The statistics follow the new values; the original's do not move.
    let max = &copy.stats()[STATE].max;
    assert!(
        (max[dim - 1] - largest).abs() < 1e-3,
        "{max:?} against {largest}"
    );
    assert!(ds.stats()[STATE].max[dim - 1] < 50.0);
    let reopened = Dataset::open(&root).unwrap();
    assert_eq!(reopened.stats()[STATE].max, ds.stats()[STATE].max);
}

#[test]
fn a_replacement_that_does_not_fit_is_refused_by_name_and_writes_nothing() {
    let (dir, root) = small_dataset();
    let ds = Dataset::open(&root).unwrap();
    let out = dir.path().join("copy");
    let e = replace_feature(&ds, "observation.nothing", new_state(&ds), &out, false).unwrap_err();
    assert!(e.to_string().contains("observation.nothing"), "{e}");
    let mut short = new_state(&ds);
    if let NumericVec::Float32(v) = &mut short[1] {
        v.pop();
    }
    let e = replace_feature(&ds, STATE, short, &out, false).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::ShapeMismatch), "{e}");
    assert!(e.to_string().contains("episode 1"), "{e}");
    let e = replace_feature(&ds, STATE, new_state(&ds)[..1].to_vec(), &out, false).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::IndexMismatch), "{e}");
    assert!(!out.exists());
    // An existing copy is kept unless asked.
    replace_feature(&ds, STATE, new_state(&ds), &out, false).unwrap();
    let e = replace_feature(&ds, STATE, new_state(&ds), &out, false).unwrap_err();
    assert_eq!(e.problem(), Some(Problem::AlreadyExists), "{e}");
    replace_feature(&ds, STATE, new_state(&ds), &out, true).unwrap();
}
