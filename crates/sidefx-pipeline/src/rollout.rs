//! Closed-loop rollouts: the baselines' policy drives the simulator's arm
//! (behind the simulator's `ChunkPolicy`), each task's success is
//! counted, and the episodes can be written as a labeled dataset. It needs
//! the simulator and a policy together, so it lives in the pipeline.

use crate::ReportError;
use crate::burn::tensor::Device;
use sidefx_baselines::policy_train::load_policy;
use sidefx_baselines::runner::PolicyRunner;
use sidefx_core::Progress;
use sidefx_sim::closed_loop::{ChunkPolicy, Observation, RolloutConfig, TaskResults, rollout};
use sidefx_sim::episode::{EpisodeConfig, episode_seed};
use sidefx_sim::record::{episode_writer, write_episode};
use sidefx_sim::tasks::TaskKind;
use std::path::{Path, PathBuf};

/// What to roll out.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutPlan {
    pub tasks: Vec<TaskKind>,
    /// Episodes per task.
    pub episodes: usize,
    /// Layout seed (episode i of a task uses a seed derived from it; keep
    /// it apart from the training data's).
    pub seed: u64,
    pub config: RolloutConfig,
    /// Also write the rollouts, labeled, as a LeRobot dataset here.
    pub out: Option<PathBuf>,
    pub overwrite: bool,
}

impl Default for RolloutPlan {
    fn default() -> Self {
        RolloutPlan {
            tasks: TaskKind::ALL.to_vec(),
            episodes: 10,
            seed: 1000,
            config: RolloutConfig::default(),
            out: None,
            overwrite: false,
        }
    }
}

/// The learned policy as the simulator's closed-loop driver.
struct Driver {
    runner: PolicyRunner,
    error: Option<String>,
}

impl ChunkPolicy for Driver {
    fn act(&mut self, obs: &Observation) -> Vec<[f64; 7]> {
        match self.runner.act(obs.images, &obs.state, obs.instruction) {
            Ok(chunk) => chunk
                .iter()
                .map(|a| std::array::from_fn(|i| a.get(i).copied().unwrap_or(0.0) as f64))
                .collect(),
            Err(e) => {
                // an empty chunk ends the subtask; the error is reported after
                self.error.get_or_insert(e.to_string());
                Vec::new()
            }
        }
    }
}

/// Rolls the policy of `policy_file` out under `plan`: success per task.
pub fn rollouts(
    policy_file: &Path,
    plan: &RolloutPlan,
    device: &Device,
    obs: &dyn Progress,
) -> Result<Vec<TaskResults>, ReportError> {
    let invalid = |path: &Path, problem: String| ReportError::Invalid {
        path: path.to_path_buf(),
        problem,
    };
    let (meta, policy) =
        load_policy(policy_file, device).map_err(|e| invalid(policy_file, e.to_string()))?;
    let b = &meta.config.base;
    if b.state_dim != 7 || b.action_dim != 7 {
        return Err(invalid(
            policy_file,
            format!(
                "the simulator's arm has 7-D state and action; this policy takes {} and {}",
                b.state_dim, b.action_dim
            ),
        ));
    }
    let cfg = RolloutConfig {
        episode: EpisodeConfig {
            resolution: Some(b.image_size as u32),
            ..plan.config.episode.clone()
        },
        ..plan.config.clone()
    };
    let mut driver = Driver {
        runner: PolicyRunner::new(meta, policy, device.clone(), plan.seed),
        error: None,
    };
    let mut writer = match &plan.out {
        Some(out) => Some(
            episode_writer(out, &cfg.episode, plan.overwrite)
                .map_err(|e| invalid(out, e.to_string()))?,
        ),
        None => None,
    };
    let total = plan.tasks.len() * plan.episodes;
    let mut results = Vec::new();
    for (ti, &task) in plan.tasks.iter().enumerate() {
        let mut r = TaskResults {
            task: task.name().to_string(),
            ..TaskResults::default()
        };
        for i in 0..plan.episodes {
            let seed = episode_seed(plan.seed, (ti * plan.episodes + i) as u64);
            let ep = rollout(task, seed, &cfg, &mut driver);
            if let Some(e) = driver.error.take() {
                return Err(invalid(
                    policy_file,
                    format!("{} episode {i}: {e}", task.name()),
                ));
            }
            r.add(&ep);
            if let (Some(w), Some(out)) = (writer.as_mut(), &plan.out) {
                write_episode(w, &ep).map_err(|e| invalid(out, e.to_string()))?;
            }
            obs.progress("rollouts", ti * plan.episodes + i + 1, total);
        }
        results.push(r);
    }
    if let (Some(w), Some(out)) = (writer, &plan.out) {
        w.finish().map_err(|e| invalid(out, e.to_string()))?;
    }
    Ok(results)
}
