//! One episode end to end: lay out a task, let the (possibly perturbed)
//! oracle act, record observations and actions at the control rate, then
//! label every step from what the simulator saw.

use crate::candidates::{CandidateConfig, CandidateRun, ChunkSampler, run_candidates};
use crate::inject::InjectionConfig;
use crate::labeler::{LabelerConfig, Labels, label};
use crate::motion::MotionConfig;
pub use crate::recorder::{Frame, Recorder};
use crate::render::{Camera, Renderer};
use crate::scene::Scene;
pub use crate::seed::episode_seed;
use crate::tasks::{Planned, Subtask, TaskKind, subtask_done};
use crate::world::{World, WorldConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sidefx_core::SideEffectKind;

/// Everything that shapes an episode but its seed.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeConfig {
    pub world: WorldConfig,
    pub motion: MotionConfig,
    pub labeler: LabelerConfig,
    /// Used by dataset generation to choose each episode's perturbation.
    pub injection: InjectionConfig,
    /// Image size (square) of both cameras; `None` records no images.
    pub resolution: Option<u32>,
    /// Also record the scene's true state and each action's tool tip
    /// (see [`crate::environment`]).
    pub environment_state: bool,
    /// Fork the world at branch points and label alternative chunks
    /// (see [`crate::candidates`]).
    pub candidates: Option<CandidateConfig>,
    /// Primitives per subtask before the oracle is stopped.
    pub max_primitives: usize,
    /// Control steps recorded at the end of each subtask while objects come to rest.
    pub settle_steps: usize,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            world: WorldConfig::default(),
            motion: MotionConfig::default(),
            labeler: LabelerConfig::default(),
            injection: InjectionConfig::default(),
            resolution: Some(64),
            environment_state: false,
            candidates: None,
            max_primitives: 16,
            settle_steps: 20,
        }
    }
}

/// Camera names, as LeRobot feature keys.
pub const CAMERAS: [&str; 2] = ["observation.images.top", "observation.images.front"];

/// A primitive as executed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PrimitiveRecord {
    #[serde(flatten)]
    pub planned: Planned,
    pub subtask: usize,
    /// First frame and one past the last.
    pub frames: [usize; 2],
    /// Why it could not be carried out, if it could not.
    pub error: Option<String>,
}

/// A finished episode.
pub struct Episode {
    pub task: TaskKind,
    pub seed: u64,
    pub scene: Scene,
    pub subtasks: Vec<Subtask>,
    pub frames: Vec<Frame>,
    pub labels: Labels,
    pub injection: Option<SideEffectKind>,
    pub primitives: Vec<PrimitiveRecord>,
    /// Ravens' check of each subtask at its end.
    pub subtask_success: Vec<bool>,
    /// Every subtask succeeded when it ended.
    pub success: bool,
    /// Every subtask's goal still holds at the end of the episode.
    pub goals_hold_at_end: bool,
    pub physics_steps: u64,
    /// Labeled alternative chunks at branch points (empty unless asked for).
    pub candidates: Vec<CandidateRun>,
}

impl Episode {
    /// Whether the perturbation was carried out.
    pub fn injected(&self) -> bool {
        self.primitives
            .iter()
            .any(|p| p.planned.injected.is_some() && p.error.is_none())
    }
}

/// The two cameras at `resolution` (none without one), in [`CAMERAS`] order.
pub fn cameras(resolution: Option<u32>) -> Vec<Renderer> {
    match resolution {
        Some(r) => vec![
            Renderer::new(Camera::top(r, r)),
            Renderer::new(Camera::front(r, r)),
        ],
        None => vec![],
    }
}

/// Runs one episode of `task` with the given seed, perturbed towards
/// `inject` if given (see [`InjectionConfig::choose`]).
pub fn run_episode(
    task: TaskKind,
    seed: u64,
    inject: Option<SideEffectKind>,
    cfg: &EpisodeConfig,
) -> Episode {
    run_episode_with(task, seed, inject, cfg, None)
}

/// [`run_episode`], a learned policy proposing some of the candidates.
pub fn run_episode_with(
    task: TaskKind,
    seed: u64,
    inject: Option<SideEffectKind>,
    cfg: &EpisodeConfig,
    sampler: Option<&dyn ChunkSampler>,
) -> Episode {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut oracle = task.build(&mut rng, inject);
    let mut world = World::new(oracle.scene(), cfg.world);
    // Let contacts take up the solver's slack before anything is recorded.
    world.settle(cfg.labeler.rest_speed, 10);
    let initial = Recorder::poses(&world);
    let mut rec = Recorder::new(cameras(cfg.resolution));
    let subtasks = oracle.subtasks().to_vec();
    if cfg.environment_state {
        rec.environment = Some(subtasks.clone());
    }
    rec.branch_every = cfg.candidates.map(|c| c.every.max(1));
    let motion = cfg.trajectories();
    let mut primitives = Vec::new();
    let mut subtask_success = Vec::new();
    for k in 0..subtasks.len() {
        for _ in 0..cfg.max_primitives {
            let Some(planned) = oracle.next(&world, k) else {
                break;
            };
            let start = rec.frames.len();
            let error = match planned.primitive.actions(&world, &motion) {
                Ok(actions) => {
                    for a in &actions {
                        rec.step(&mut world, a, k);
                    }
                    None
                }
                Err(e) => Some(e.to_string()),
            };
            let failed = error.is_some();
            primitives.push(PrimitiveRecord {
                planned,
                subtask: k,
                frames: [start, rec.frames.len()],
                error,
            });
            if failed {
                break;
            }
        }
        subtask_success.push(end_subtask(&mut rec, &mut world, cfg, &subtasks, k));
    }
    let candidates = match &cfg.candidates {
        Some(cc) => {
            let actions: Vec<[f64; 7]> = rec
                .frames
                .iter()
                .map(|f| f.action.map(|v| v as f64))
                .collect();
            let recorded = label(
                oracle.scene(),
                &subtasks,
                &initial,
                &rec.traces,
                &cfg.labeler,
            );
            let ep = crate::candidates::Episode {
                seed,
                subtasks: &subtasks,
                initial: &initial,
                traces: &rec.traces,
                actions: &actions,
                labels: &recorded.steps,
                frames: &rec.frames,
                labeler: &cfg.labeler,
                motion: &motion,
            };
            run_candidates(&ep, std::mem::take(&mut rec.branches), cc, sampler)
        }
        None => Vec::new(),
    };
    let run = Run {
        task,
        seed,
        scene: oracle.scene(),
        subtasks,
        initial,
        injection: inject,
    };
    let mut ep = run.finish(rec, &world, &cfg.labeler, primitives, subtask_success);
    ep.candidates = candidates;
    ep
}

/// Holds the arm for `settle_steps` so objects come to rest, then Ravens'
/// check of subtask `k`.
pub(crate) fn end_subtask(
    rec: &mut Recorder,
    world: &mut World,
    cfg: &EpisodeConfig,
    subtasks: &[Subtask],
    k: usize,
) -> bool {
    let hold = world.hold_action();
    for _ in 0..cfg.settle_steps {
        rec.step(world, &hold, k);
    }
    subtask_done(world, subtasks, k)
}

impl EpisodeConfig {
    /// The motion settings at the world's control rate and joint limits,
    /// which the trajectories must follow.
    pub fn trajectories(&self) -> MotionConfig {
        MotionConfig {
            control_hz: self.world.control_hz as f64,
            max_joint_speed: self.world.max_joint_speed,
            ..self.motion
        }
    }
}

/// What an episode was, before its recording is labeled.
pub(crate) struct Run<'a> {
    pub task: TaskKind,
    pub seed: u64,
    pub scene: &'a Scene,
    pub subtasks: Vec<Subtask>,
    /// Object poses before the first step.
    pub initial: Vec<(rapier3d::glamx::Vec3, rapier3d::glamx::Quat)>,
    pub injection: Option<SideEffectKind>,
}

impl Run<'_> {
    /// Labels the recording and assembles the episode.
    pub(crate) fn finish(
        self,
        rec: Recorder,
        world: &World,
        labeler: &LabelerConfig,
        primitives: Vec<PrimitiveRecord>,
        subtask_success: Vec<bool>,
    ) -> Episode {
        let n = self.subtasks.len();
        let goals_hold_at_end = (0..n).all(|k| subtask_done(world, &self.subtasks, k));
        let labels = label(
            self.scene,
            &self.subtasks,
            &self.initial,
            &rec.traces,
            labeler,
        );
        Episode {
            task: self.task,
            seed: self.seed,
            scene: self.scene.clone(),
            subtasks: self.subtasks,
            frames: rec.frames,
            labels,
            injection: self.injection,
            primitives,
            success: subtask_success.iter().all(|s| *s),
            subtask_success,
            goals_hold_at_end,
            physics_steps: world.physics_steps(),
            candidates: Vec::new(),
        }
    }
}
