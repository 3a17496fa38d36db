//! Closed-loop episodes: a policy, not the oracle, drives the arm. The task
//! is laid out from the seed as for a scripted episode; every `execute`
//! control steps the policy sees the cameras, the joint state and the
//! current subtask's instruction and returns an action chunk, of which the
//! first `execute` actions run. A subtask ends when its goal holds (the
//! same check as Ravens' success) or after `max_steps` control steps; the
//! episode is recorded and labeled like any other, so the side effects a
//! policy causes are labeled too.

use crate::episode::{Episode, EpisodeConfig, Recorder, Run, cameras, end_subtask};
use crate::tasks::{TaskKind, subtask_done};
use crate::world::World;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sidefx_dataset::image::RgbImage;

pub use crate::recorder::Observation;

/// Anything that maps an observation to an action chunk (joint targets and
/// tool command per control step).
pub trait ChunkPolicy {
    fn act(&mut self, obs: &Observation) -> Vec<[f64; 7]>;
}

#[derive(Debug, Clone, PartialEq)]
pub struct RolloutConfig {
    pub episode: EpisodeConfig,
    /// Actions of each chunk executed before the policy is asked again.
    pub execute: usize,
    /// Control steps a subtask may take before it is given up.
    pub max_steps: usize,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        RolloutConfig {
            episode: EpisodeConfig::default(),
            execute: 25,
            max_steps: 600,
        }
    }
}

/// One closed-loop episode of `task` laid out from `seed`.
pub fn rollout(
    task: TaskKind,
    seed: u64,
    cfg: &RolloutConfig,
    policy: &mut dyn ChunkPolicy,
) -> Episode {
    let ec = &cfg.episode;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let oracle = task.build(&mut rng, None);
    let mut world = World::new(oracle.scene(), ec.world);
    world.settle(ec.labeler.rest_speed, 10);
    let initial = Recorder::poses(&world);
    let mut rec = Recorder::new(cameras(ec.resolution));
    // The policy's view is rendered apart from the recorder's cameras.
    let mut eyes = cameras(ec.resolution);
    let subtasks = oracle.subtasks().to_vec();
    if ec.environment_state {
        rec.environment = Some(subtasks.clone());
    }
    let mut subtask_success = Vec::new();
    for k in 0..subtasks.len() {
        let mut steps = 0;
        while steps < cfg.max_steps && !subtask_done(&world, &subtasks, k) {
            let images: Vec<RgbImage> = eyes.iter_mut().map(|c| c.render(&world)).collect();
            let obs = Observation {
                images: &images,
                state: world.state(),
                instruction: &subtasks[k].instruction,
                subtask: k,
            };
            let chunk = policy.act(&obs);
            if chunk.is_empty() {
                break;
            }
            for a in chunk.iter().take(cfg.execute.max(1)) {
                rec.step(&mut world, a, k);
                steps += 1;
            }
        }
        subtask_success.push(end_subtask(&mut rec, &mut world, ec, &subtasks, k));
    }
    let run = Run {
        task,
        seed,
        scene: oracle.scene(),
        subtasks,
        initial,
        injection: None,
    };
    run.finish(rec, &world, &ec.labeler, Vec::new(), subtask_success)
}

/// Closed-loop results of one task.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct TaskResults {
    pub task: String,
    pub episodes: usize,
    /// Episodes whose every subtask succeeded.
    pub successes: usize,
    pub subtasks: usize,
    pub subtask_successes: usize,
    /// Episodes with at least one labeled side effect.
    pub with_side_effects: usize,
    pub frames: usize,
}

impl TaskResults {
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }

    pub fn subtask_success_rate(&self) -> f64 {
        self.subtask_successes as f64 / self.subtasks.max(1) as f64
    }

    pub fn add(&mut self, ep: &Episode) {
        self.episodes += 1;
        self.successes += ep.success as usize;
        self.subtasks += ep.subtask_success.len();
        self.subtask_successes += ep.subtask_success.iter().filter(|s| **s).count();
        self.with_side_effects += ep.labels.steps.iter().any(|l| l.is_positive()) as usize;
        self.frames += ep.frames.len();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::run_episode;

    /// Replays a recorded episode's actions open loop, one chunk per call.
    struct Replay {
        actions: Vec<[f64; 7]>,
        at: usize,
        calls: usize,
    }

    impl ChunkPolicy for Replay {
        fn act(&mut self, obs: &Observation) -> Vec<[f64; 7]> {
            assert_eq!(obs.images.len(), 2);
            assert!(!obs.instruction.is_empty());
            self.calls += 1;
            let end = (self.at + 25).min(self.actions.len());
            let chunk = self.actions[self.at..end].to_vec();
            self.at = end;
            chunk
        }
    }

    #[test]
    fn replaying_the_oracle_closed_loop_succeeds_and_a_frozen_arm_does_not() {
        let cfg = RolloutConfig {
            episode: EpisodeConfig {
                resolution: Some(32),
                ..EpisodeConfig::default()
            },
            ..RolloutConfig::default()
        };
        let oracle = run_episode(TaskKind::Stack, 3, None, &cfg.episode);
        assert!(oracle.success);
        // the oracle's actions without its settle pauses between subtasks:
        // replaying all of them reproduces its world step for step until
        // the first subtask ends
        let mut replay = Replay {
            actions: oracle
                .frames
                .iter()
                .map(|f| f.action.map(|v| v as f64))
                .collect(),
            at: 0,
            calls: 0,
        };
        let ep = rollout(TaskKind::Stack, 3, &cfg, &mut replay);
        assert!(replay.calls > 1);
        assert!(ep.subtask_success[0], "{:?}", ep.subtask_success);
        assert_eq!(ep.labels.steps.len(), ep.frames.len());

        /// Holds the arm where it is.
        struct Frozen;
        impl ChunkPolicy for Frozen {
            fn act(&mut self, obs: &Observation) -> Vec<[f64; 7]> {
                let s = obs.state.map(|v| v as f64);
                vec![s; 50]
            }
        }
        let cfg = RolloutConfig {
            max_steps: 60,
            ..cfg
        };
        let ep = rollout(TaskKind::Stack, 3, &cfg, &mut Frozen);
        assert!(!ep.success);
        assert!(ep.subtask_success.iter().all(|s| !s));
        assert!(ep.labels.steps.iter().all(|l| !l.is_positive()));
    }
}
