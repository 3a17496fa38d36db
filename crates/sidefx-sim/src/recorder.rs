//! Recording a world as it is stepped: what each control step saw (the
//! cameras, the robot state, the scene's true state when asked for) and
//! did, the trace the labeler reads, and forks of the world at branch
//! points for candidate chunks.

use crate::labeler::StepTrace;
use crate::render::Renderer;
use crate::tasks::Subtask;
use crate::world::World;
use sidefx_dataset::image::RgbImage;

/// A forked world at a branch point.
pub struct Branch {
    pub frame: usize,
    pub world: World,
}

/// What the policy sees before each chunk.
pub struct Observation<'a> {
    /// One image per camera, in [`crate::episode::CAMERAS`] order.
    pub images: &'a [RgbImage],
    pub state: [f32; 7],
    pub instruction: &'a str,
    pub subtask: usize,
}

/// One recorded step: what the robot saw and did.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub state: [f32; 7],
    pub action: [f32; 7],
    pub subtask: usize,
    /// One per camera in [`crate::episode::CAMERAS`] order (empty without cameras).
    pub images: Vec<RgbImage>,
    /// The scene's true state before the action, and where the action puts
    /// the tool tip (both empty unless recorded, see [`crate::environment`]).
    pub environment: Vec<f32>,
    pub tool_tip: Vec<f32>,
}

/// Steps a world and keeps what each step saw and did.
pub struct Recorder {
    pub cameras: Vec<Renderer>,
    /// The subtasks, when the environment state is recorded.
    pub environment: Option<Vec<Subtask>>,
    /// Frames between forks of the world kept for candidates (none: no forks).
    pub branch_every: Option<usize>,
    pub branches: Vec<Branch>,
    pub frames: Vec<Frame>,
    pub traces: Vec<StepTrace>,
}

impl Recorder {
    pub fn new(cameras: Vec<Renderer>) -> Recorder {
        Recorder {
            cameras,
            environment: None,
            branch_every: None,
            branches: Vec::new(),
            frames: Vec::new(),
            traces: Vec::new(),
        }
    }

    /// Object poses, as the labeler takes them.
    pub fn poses(world: &World) -> Vec<(rapier3d::glamx::Vec3, rapier3d::glamx::Quat)> {
        (0..world.object_count())
            .map(|i| {
                let p = world.object_pose(i);
                (p.translation, p.rotation)
            })
            .collect()
    }

    /// Renders, records the state, applies `action` for one control step.
    pub fn step(&mut self, world: &mut World, action: &[f64; 7], subtask: usize) {
        let frame = self.frames.len();
        if self.branch_every.is_some_and(|n| frame.is_multiple_of(n)) {
            self.branches.push(Branch {
                frame,
                world: world.fork(),
            });
        }
        let images = self.cameras.iter_mut().map(|c| c.render(world)).collect();
        let state = world.state();
        let (environment, tool_tip) = match &self.environment {
            Some(subtasks) => (
                crate::environment::environment_state(world, subtasks),
                crate::environment::tool_tip(world, action).to_vec(),
            ),
            None => (Vec::new(), Vec::new()),
        };
        let contacts = world.step(action);
        let n = world.object_count();
        self.frames.push(Frame {
            state,
            action: action.map(|v| v as f32),
            subtask,
            images,
            environment,
            tool_tip,
        });
        self.traces.push(StepTrace {
            contacts,
            held: world.held(),
            poses: Self::poses(world),
            speeds: (0..n).map(|i| world.object_speed(i)).collect(),
            subtask,
        });
    }
}
