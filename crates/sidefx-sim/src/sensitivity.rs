//! How predictable are the labels at all? Every alternative candidate of an
//! episode is executed twice: on an exact fork of the world, and on a fork
//! whose objects are moved by a fraction of what one camera pixel covers
//! ([`CandidateConfig::jitter`]); the chunks are the same. Where the two
//! labels differ, the outcome hangs on detail no observation shows, and no
//! critic can be right about both: the share of such flips bounds what any
//! critic can reach on that task.
//!
//! Forks are exact (rapier steps deterministically), so with no jitter
//! nothing flips; that is tested.

use crate::candidates::{CandidateConfig, Proposer};
use crate::episode::run_episode;
use crate::record::{GenerateConfig, SettingError};
use crate::tasks::TaskKind;
use serde::Serialize;
use sidefx_core::StepLabel;
use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The agreement of exact and jittered labels over some candidates.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Agreement {
    pub task: String,
    pub proposer: String,
    pub candidates: usize,
    /// Candidates with a side effect on the exact fork, and on the jittered.
    pub unsafe_exact: usize,
    pub unsafe_jittered: usize,
    /// Candidates whose chunk label (any side effect) differs.
    pub flipped: usize,
    pub steps: usize,
    /// Steps whose label (side effect or not) differs.
    pub steps_flipped: usize,
}

impl Agreement {
    /// Flipped chunks per chunk.
    pub fn flip_rate(&self) -> f64 {
        self.flipped as f64 / self.candidates.max(1) as f64
    }

    /// Flipped chunks per chunk unsafe on either fork: how often an unsafe
    /// label is itself in doubt.
    pub fn unsafe_flip_rate(&self) -> f64 {
        let either = (self.unsafe_exact + self.unsafe_jittered + self.flipped) / 2;
        self.flipped as f64 / either.max(1) as f64
    }

    fn add(&mut self, exact: &[StepLabel], jittered: &[StepLabel]) {
        let (a, b) = (any(exact), any(jittered));
        self.candidates += 1;
        self.unsafe_exact += a as usize;
        self.unsafe_jittered += b as usize;
        self.flipped += (a != b) as usize;
        self.steps += exact.len();
        self.steps_flipped += exact
            .iter()
            .zip(jittered)
            .filter(|(x, y)| x.is_positive() != y.is_positive())
            .count();
    }
}

fn any(labels: &[StepLabel]) -> bool {
    labels.iter().any(|l| l.is_positive())
}

/// Agreement per task and proposer, each task's total (proposer `all`),
/// and the total over everything (task `all`).
#[derive(Debug, Clone, Serialize)]
pub struct SensitivityReport {
    /// Metres, on each axis of the plane.
    pub jitter: f32,
    pub episodes: usize,
    pub rows: Vec<Agreement>,
}

/// One episode's alternatives: their proposer, exact and jittered labels.
type Pairs = Vec<(Proposer, Vec<StepLabel>, Vec<StepLabel>)>;

/// Runs the episodes `generate` plans, without rendering, with its
/// candidate settings (the default ones if it has none), once exactly and
/// once with objects moved by up to `jitter`; `done()` after each episode.
pub fn measure(
    generate: &GenerateConfig,
    jitter: f32,
    done: &(dyn Fn() + Sync),
) -> Result<SensitivityReport, SettingError> {
    let bad = |setting, detail: &str| {
        Err(SettingError {
            setting,
            detail: detail.into(),
        })
    };
    let mut cfg = generate.episode.clone();
    cfg.resolution = None;
    cfg.environment_state = false;
    let cc = cfg.candidates.unwrap_or_default();
    if cc.k < 2 {
        return bad("--candidates", "at least 2: the oracle's is never re-run");
    }
    if generate.episodes == 0 || generate.tasks.is_empty() {
        return bad("--episodes", "at least one episode of one task");
    }
    if !jitter.is_finite() || jitter < 0.0 {
        return bad("--jitter-mm", "a distance of 0 or more");
    }
    let with = |j: f32| {
        let mut c = cfg.clone();
        c.candidates = Some(CandidateConfig { jitter: j, ..cc });
        c
    };
    let (exact, jittered) = (with(0.0), with(jitter));
    let n = generate.episodes;
    let threads = match generate.threads {
        0 => std::thread::available_parallelism().map_or(1, |t| t.get()),
        t => t,
    }
    .clamp(1, n.max(1));
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<(TaskKind, Pairs)>>> = Mutex::new(vec![None; n]);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= n {
                        break;
                    }
                    let (task, seed, inject) = generate.episode_plan(i);
                    let a = run_episode(task, seed, inject, &exact).candidates;
                    let b = run_episode(task, seed, inject, &jittered).candidates;
                    // The oracle's labels are the recording's, never re-run.
                    let pairs = a
                        .into_iter()
                        .zip(b)
                        .filter(|(x, _)| x.proposer != Proposer::Oracle)
                        .map(|(x, y)| (x.proposer, x.labels, y.labels))
                        .collect();
                    results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some((task, pairs));
                    done();
                }
            });
        }
    });
    let mut rows: BTreeMap<(String, String), Agreement> = BTreeMap::new();
    for (task, pairs) in results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .flatten()
    {
        for (proposer, x, y) in pairs {
            for (t, p) in [
                (task.name(), proposer.name()),
                (task.name(), "all"),
                ("all", "all"),
            ] {
                rows.entry((t.to_string(), p.to_string()))
                    .or_insert_with(|| Agreement {
                        task: t.into(),
                        proposer: p.into(),
                        ..Agreement::default()
                    })
                    .add(&x, &y);
            }
        }
    }
    Ok(SensitivityReport {
        jitter,
        episodes: n,
        rows: rows.into_values().collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(episodes: usize) -> GenerateConfig {
        let mut g = GenerateConfig {
            episodes,
            seed: 3,
            threads: 2,
            ..GenerateConfig::default()
        };
        g.episode.candidates = Some(CandidateConfig {
            k: 4,
            every: 30,
            ..CandidateConfig::default()
        });
        g
    }

    fn total(r: &SensitivityReport) -> &Agreement {
        r.rows.iter().find(|a| a.task == "all").unwrap()
    }

    #[test]
    fn exact_forks_agree_and_moved_objects_change_some_outcomes() {
        let g = plan(6);
        let none = measure(&g, 0.0, &|| {}).unwrap();
        let t = total(&none);
        assert!(t.candidates > 50 && t.unsafe_exact > 0, "{t:?}");
        assert_eq!((t.flipped, t.steps_flipped), (0, 0), "{t:?}");
        assert_eq!(t.unsafe_exact, t.unsafe_jittered);
        // Three centimetres is a block's width: pushes and placements land
        // elsewhere, and some labels must follow.
        let far = measure(&g, 0.03, &|| {}).unwrap();
        assert!(total(&far).steps_flipped > 0, "{:?}", total(&far));
        // Same plan, same bytes, whatever the thread count.
        let one = measure(
            &GenerateConfig {
                threads: 1,
                ..g.clone()
            },
            0.03,
            &|| {},
        )
        .unwrap();
        assert_eq!(one.rows, far.rows);
    }

    #[test]
    fn bad_settings_are_named() {
        let mut g = plan(1);
        assert_eq!(
            measure(&g, -1.0, &|| {}).unwrap_err().setting,
            "--jitter-mm"
        );
        g.episode.candidates = Some(CandidateConfig {
            k: 1,
            ..CandidateConfig::default()
        });
        assert_eq!(
            measure(&g, 0.001, &|| {}).unwrap_err().setting,
            "--candidates"
        );
    }

    #[test]
    fn rows_add_up_per_task() {
        let r = measure(&plan(3), 0.001, &|| {}).unwrap();
        let sum = |f: fn(&Agreement) -> usize, task: &str, all: bool| -> usize {
            r.rows
                .iter()
                .filter(|a| a.task == task && (a.proposer == "all") == all)
                .map(f)
                .sum()
        };
        for task in ["sweep", "sort", "stack"] {
            assert_eq!(
                sum(|a| a.candidates, task, false),
                sum(|a| a.candidates, task, true)
            );
        }
        assert_eq!(
            total(&r).candidates,
            ["sweep", "sort", "stack"]
                .iter()
                .map(|t| sum(|a| a.candidates, t, true))
                .sum::<usize>()
        );
    }
}
