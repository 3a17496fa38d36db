//! The simulator benchmark: labeled frames per second end to end (physics,
//! labeling, two cameras, dataset writing) per task on all cores, physics
//! and labeling alone on one core, and optionally the wall time of a
//! paper-sized dataset.

use crate::episode::{EpisodeConfig, episode_seed, run_episode};
use crate::record::{GenerateConfig, GenerateError, generate};
use crate::tasks::TaskKind;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct SimBenchConfig {
    /// Episodes per task for the per-task figures.
    pub episodes_per_task: usize,
    /// Episodes of the paper-sized run across the three tasks (0 = skip).
    pub paper_episodes: usize,
    pub resolution: u32,
    pub threads: usize,
    pub seed: u64,
}

impl Default for SimBenchConfig {
    fn default() -> Self {
        SimBenchConfig {
            episodes_per_task: 6,
            paper_episodes: 0,
            resolution: 64,
            threads: 0,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Throughput {
    pub name: String,
    pub episodes: usize,
    pub frames: usize,
    pub physics_steps: u64,
    pub seconds: f64,
    pub frames_per_s: f64,
    pub physics_steps_per_s: f64,
}

impl Throughput {
    fn new(name: String, episodes: usize, frames: usize, physics_steps: u64, seconds: f64) -> Self {
        Throughput {
            name,
            episodes,
            frames,
            physics_steps,
            seconds,
            frames_per_s: frames as f64 / seconds,
            physics_steps_per_s: physics_steps as f64 / seconds,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimBench {
    /// End to end, written datasets, all worker threads.
    pub end_to_end: Vec<Throughput>,
    /// Physics, control and labeling only, one thread, no cameras or files.
    pub physics_only: Vec<Throughput>,
    pub paper: Option<Throughput>,
    pub threads: usize,
    pub peak_rss_mib: Option<f64>,
}

/// Runs the benchmark, writing scratch datasets under `dir`.
/// `progress(stage)` is called as each stage starts.
pub fn run(
    dir: &Path,
    cfg: &SimBenchConfig,
    mut progress: impl FnMut(&str),
) -> Result<SimBench, GenerateError> {
    let threads = if cfg.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        cfg.threads
    };
    let gen_cfg = |tasks: Vec<TaskKind>, episodes: usize| {
        let mut g = GenerateConfig {
            tasks,
            episodes,
            seed: cfg.seed,
            threads,
            overwrite: true,
            ..GenerateConfig::default()
        };
        g.episode.resolution = Some(cfg.resolution);
        g
    };
    let mut end_to_end = Vec::new();
    for task in TaskKind::ALL {
        progress(&format!("{} end to end", task.name()));
        let t0 = Instant::now();
        let s = generate(
            &dir.join(task.name()),
            &gen_cfg(vec![task], cfg.episodes_per_task),
            |_, _| {},
        )?;
        end_to_end.push(Throughput::new(
            task.name().into(),
            s.episodes,
            s.frames,
            s.physics_steps,
            t0.elapsed().as_secs_f64(),
        ));
    }
    let mut physics_only = Vec::new();
    let ep_cfg = EpisodeConfig {
        resolution: None,
        ..EpisodeConfig::default()
    };
    for task in TaskKind::ALL {
        progress(&format!("{} physics only", task.name()));
        let t0 = Instant::now();
        let (mut frames, mut steps) = (0, 0);
        for j in 0..cfg.episodes_per_task {
            let inject = ep_cfg.injection.choose(task, cfg.seed, j);
            let ep = run_episode(task, episode_seed(cfg.seed, j as u64), inject, &ep_cfg);
            frames += ep.frames.len();
            steps += ep.physics_steps;
        }
        physics_only.push(Throughput::new(
            task.name().into(),
            cfg.episodes_per_task,
            frames,
            steps,
            t0.elapsed().as_secs_f64(),
        ));
    }
    let paper = if cfg.paper_episodes > 0 {
        progress("paper-sized dataset");
        let t0 = Instant::now();
        let s = generate(
            &dir.join("paper"),
            &gen_cfg(TaskKind::ALL.to_vec(), cfg.paper_episodes),
            |_, _| {},
        )?;
        Some(Throughput::new(
            "all tasks".into(),
            s.episodes,
            s.frames,
            s.physics_steps,
            t0.elapsed().as_secs_f64(),
        ))
    } else {
        None
    };
    Ok(SimBench {
        end_to_end,
        physics_only,
        paper,
        threads,
        peak_rss_mib: sidefx_dataset::bench::peak_rss_mib(),
    })
}
