//! Counterfactual candidates: the same scene, different actions. At branch
//! points along an episode (every `every` frames) the world is forked and
//! K alternative chunks of H actions are executed on copies of it, the
//! scene is let settle, and each is labeled by the same labeler as the
//! episode — with the episode's own steps before the branch point in front
//! of it, so a contact that began earlier is judged as the recording's is.
//! That is ground truth for exactly the question the critic is asked: what
//! would *this* chunk do here?
//!
//! Proposers (the first candidate is always the oracle's):
//! - `oracle`: the recorded next H actions (held at the episode's end),
//!   labeled as the recording is (the recorded window with the same
//!   observation and chunk must not get another label; nothing is simulated);
//! - `lower`: the oracle's tip path pushed down to a low carry height
//!   (a held block's bottom just over the table), by IK per action;
//! - `shift`: the oracle's tip path bent towards another object and down
//!   to its height, from nothing at the first action to all of it by the
//!   third of the chunk (a stroke or carry moved into it);
//! - `replan`: a fresh primitive from the branch point — a pick-and-place
//!   of a random object to a zone, onto another object or to a free spot,
//!   carried high or low, or a spatula stroke through a random object —
//!   its first H actions: wrong goals, undone goals, blocks left on blocks;
//! - `policy`: with a learned policy given ([`ChunkSampler`]), `policy` of
//!   the alternatives are its samples for the recorded frame's cameras,
//!   state and instruction — the chunks a deployed robot would propose.
//!
//! Every draw comes from a generator seeded by the episode's seed and the
//! branch frame, so candidates do not depend on the thread count.

use crate::kinematics::IkConfig;
use crate::labeler::{LabelerConfig, StepTrace, label};
use crate::motion::MotionConfig;
use crate::primitive::{Carry, Primitive};
pub use crate::recorder::Branch;
use crate::recorder::{Frame, Observation, Recorder};
use crate::scene::Tool;
use crate::tasks::{LOW_TIP, Subtask, layout};
use crate::world::World;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::{DVec3, Quat, Vec3};
use sidefx_core::StepLabel;

/// How many candidates, how often, how long.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CandidateConfig {
    /// Candidates per branch point, the oracle's own chunk included.
    pub k: usize,
    /// Frames between branch points (the first is frame 0).
    pub every: usize,
    /// Actions per candidate (H).
    pub horizon: usize,
    /// Control steps the arm holds still after a candidate, at most, while
    /// what it moved comes to rest.
    pub settle_steps: usize,
    /// Of the `k − 1` alternatives, how many a learned policy samples when
    /// one is given ([`ChunkSampler`]); the rest are perturbations.
    pub policy: usize,
    /// Before each alternative runs, every object not held is moved in the
    /// plane by up to this much (metres) on each axis, from its own seeded
    /// stream; the chunks stay as they were. 0 (the default) forks the
    /// world exactly. For [`crate::sensitivity`]: how much a label depends
    /// on poses finer than the cameras resolve.
    pub jitter: f32,
}

impl Default for CandidateConfig {
    fn default() -> Self {
        CandidateConfig {
            k: 8,
            every: 10,
            horizon: sidefx_core::DEFAULT_HORIZON,
            settle_steps: 30,
            policy: 2,
            jitter: 0.0,
        }
    }
}

/// A learned policy proposing candidate chunks at a branch point: what the
/// robot might really do there, beside the injector's perturbations.
pub trait ChunkSampler: Sync {
    /// `n` chunks of joint targets and tool command for `obs`, drawn from
    /// `seed` alone (never from shared state), so a dataset's bytes do not
    /// depend on which worker asked.
    fn sample(&self, obs: &Observation, n: usize, seed: u64) -> Result<Vec<Vec<[f64; 7]>>, String>;
}

/// What proposed a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Proposer {
    Oracle,
    Lower,
    Shift,
    Replan,
    /// Sampled from a learned policy ([`ChunkSampler`]).
    Policy,
}

impl Proposer {
    pub fn name(self) -> &'static str {
        match self {
            Proposer::Oracle => "oracle",
            Proposer::Lower => "lower",
            Proposer::Shift => "shift",
            Proposer::Replan => "replan",
            Proposer::Policy => "policy",
        }
    }
}

/// One executed, labeled candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateRun {
    /// The recorded frame it branches from.
    pub frame: usize,
    pub candidate: usize,
    pub proposer: Proposer,
    pub actions: Vec<[f32; 7]>,
    /// Where each action puts the tool tip.
    pub tool_tip: Vec<[f32; 3]>,
    pub labels: Vec<StepLabel>,
}

/// The seed of the draws at branch frame `frame` of an episode seeded `seed`.
fn branch_seed(seed: u64, frame: usize) -> u64 {
    crate::seed::episode_seed(seed ^ 0xC4A2_D1D7_E5F3_0B19, frame as u64)
}

/// The context the candidates of one episode share.
pub struct Episode<'a> {
    pub seed: u64,
    pub subtasks: &'a [Subtask],
    /// Object poses before the first step.
    pub initial: &'a [(Vec3, Quat)],
    /// The recording's traces and actions, one per frame.
    pub traces: &'a [StepTrace],
    pub actions: &'a [[f64; 7]],
    /// The recording's labels.
    pub labels: &'a [StepLabel],
    /// The recording's frames (what a policy proposer sees).
    pub frames: &'a [Frame],
    pub labeler: &'a LabelerConfig,
    pub motion: &'a MotionConfig,
}

/// Proposes, executes and labels the candidates of every branch (in frame order).
pub fn run_candidates(
    ep: &Episode,
    branches: Vec<Branch>,
    cfg: &CandidateConfig,
    sampler: Option<&dyn ChunkSampler>,
) -> Vec<CandidateRun> {
    let mut out = Vec::new();
    // The recording's traces up to the branch point, then a candidate's.
    let mut buf: Vec<StepTrace> = Vec::new();
    let mut kept = 0;
    for b in branches {
        let t = b.frame;
        buf.truncate(kept);
        buf.extend_from_slice(&ep.traces[kept..t]);
        kept = t;
        let subtask = ep.traces.get(t).map_or(0, |s| s.subtask);
        let mut rng = ChaCha8Rng::seed_from_u64(branch_seed(ep.seed, t));
        let sampled = match sampler {
            Some(s) if cfg.k > 1 && cfg.policy > 0 => {
                let n = cfg.policy.min(cfg.k - 1);
                let f = &ep.frames[t];
                let obs = Observation {
                    images: &f.images,
                    state: f.state,
                    instruction: &ep.subtasks[subtask.min(ep.subtasks.len() - 1)].instruction,
                    subtask,
                };
                // Its own stream: the perturbations' draws stay as they were.
                let seed = branch_seed(ep.seed ^ 0x5A3C_91E7_0D2B_6F48, t);
                s.sample(&obs, n, seed)
                    .unwrap_or_else(|e| panic!("the policy proposer at frame {t}: {e}"))
            }
            _ => Vec::new(),
        };
        for c in 0..cfg.k {
            if c == 0 {
                let actions = oracle(ep.actions, t, cfg.horizon);
                let labels = (t..t + cfg.horizon)
                    .map(|f| ep.labels.get(f).copied().unwrap_or(StepLabel::CLEAN))
                    .collect();
                out.push(CandidateRun {
                    frame: t,
                    candidate: 0,
                    proposer: Proposer::Oracle,
                    tool_tip: actions
                        .iter()
                        .map(|a| crate::environment::tool_tip(&b.world, a))
                        .collect(),
                    actions: actions.iter().map(|a| a.map(|v| v as f32)).collect(),
                    labels,
                });
                continue;
            }
            let (proposer, actions) = match sampled.get(c - 1) {
                Some(chunk) => (
                    Proposer::Policy,
                    fit(chunk.clone(), cfg.horizon, b.world.hold_action()),
                ),
                None => propose(&b.world, ep, t, cfg.horizon, &mut rng),
            };
            let mut world = b.world.fork();
            if cfg.jitter > 0.0 {
                jitter(
                    &mut world,
                    cfg.jitter,
                    branch_seed(ep.seed ^ JITTER, t) ^ c as u64,
                );
            }
            let tool_tip: Vec<[f32; 3]> = actions
                .iter()
                .map(|a| crate::environment::tool_tip(&world, a))
                .collect();
            let history = History {
                subtasks: ep.subtasks,
                initial: ep.initial,
                labeler: ep.labeler,
            };
            let labels = history.run(world, &mut buf, t, &actions, subtask, cfg.settle_steps);
            out.push(CandidateRun {
                frame: t,
                candidate: c,
                proposer,
                actions: actions.iter().map(|a| a.map(|v| v as f32)).collect(),
                tool_tip,
                labels,
            });
        }
    }
    out
}

/// What labels a chunk run on a fork: the episode's subtasks, its
/// objects' first poses and the labeler.
pub struct History<'a> {
    pub subtasks: &'a [Subtask],
    pub initial: &'a [(Vec3, Quat)],
    pub labeler: &'a LabelerConfig,
}

impl History<'_> {
    /// Runs `actions` on `world` (a fork), holds the arm still for up to
    /// `settle_steps` while what it moved comes to rest, and labels the
    /// steps with the first `keep` traces of `traces` (the episode so
    /// far) in front, so a contact that began earlier is judged as the
    /// episode's is. `traces` keeps the episode's `keep` and this run's
    /// after them; the labels returned are those of `actions`.
    pub fn run(
        &self,
        mut world: World,
        traces: &mut Vec<StepTrace>,
        keep: usize,
        actions: &[[f64; 7]],
        subtask: usize,
        settle_steps: usize,
    ) -> Vec<StepLabel> {
        let mut rec = Recorder::new(vec![]);
        for a in actions {
            rec.step(&mut world, a, subtask);
        }
        // The arm holds still; a held object rests with it.
        let hold = world.hold_action();
        for _ in 0..settle_steps {
            let resting =
                (0..world.object_count()).all(|i| world.object_speed(i) < self.labeler.rest_speed);
            if resting {
                break;
            }
            rec.step(&mut world, &hold, subtask);
        }
        traces.truncate(keep);
        traces.extend(rec.traces);
        let labels = label(
            &world.scene,
            self.subtasks,
            self.initial,
            traces,
            self.labeler,
        );
        labels.steps[keep..keep + actions.len()].to_vec()
    }
}

/// Mixed into the branch seed for [`CandidateConfig::jitter`]'s stream.
const JITTER: u64 = 0x71B3_09E4_C85A_2D6F;

/// Every object not held moved by up to `by` on x and y (see
/// [`CandidateConfig::jitter`]).
fn jitter(world: &mut World, by: f32, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in 0..world.object_count() {
        let offset = Vec3::new(rng.random_range(-by..by), rng.random_range(-by..by), 0.0);
        if world.held() != Some(i) {
            world.nudge_object(i, offset);
        }
    }
}

/// The recorded next `h` actions from frame `t`, the last held past the end.
fn oracle(actions: &[[f64; 7]], t: usize, h: usize) -> Vec<[f64; 7]> {
    let last = actions.len() - 1;
    (0..h).map(|i| actions[(t + i).min(last)]).collect()
}

/// `chunk` cut or padded (holding its last action) to `h` actions.
fn fit(mut chunk: Vec<[f64; 7]>, h: usize, hold: [f64; 7]) -> Vec<[f64; 7]> {
    let last = chunk.last().copied().unwrap_or(hold);
    chunk.resize(h, last);
    chunk.truncate(h);
    chunk
}

fn propose(
    world: &World,
    ep: &Episode,
    t: usize,
    h: usize,
    rng: &mut ChaCha8Rng,
) -> (Proposer, Vec<[f64; 7]>) {
    perturb(world, &oracle(ep.actions, t, h), ep.motion, rng)
}

/// One of the injector's perturbations of `base` (the oracle's next
/// chunk) from `world`: a lower carry, a stroke shifted into another
/// object, or a fresh primitive (`replan`), cut or padded to `base`'s length.
pub fn perturb(
    world: &World,
    base: &[[f64; 7]],
    motion: &MotionConfig,
    rng: &mut ChaCha8Rng,
) -> (Proposer, Vec<[f64; 7]>) {
    let h = base.len();
    match rng.random_range(0..3) {
        0 => (Proposer::Lower, lower(world, base, rng)),
        1 => match shift(world, base, rng) {
            Some(a) => (Proposer::Shift, a),
            None => (Proposer::Lower, lower(world, base, rng)),
        },
        _ => match replan(world, rng) {
            Some(p) => match p.actions(world, motion) {
                Ok(a) => (Proposer::Replan, fit(a, h, world.hold_action())),
                Err(_) => (Proposer::Lower, lower(world, base, rng)),
            },
            None => (Proposer::Lower, lower(world, base, rng)),
        },
    }
}

/// Re-solves every action of `chunk` for its tip moved by `edit(i, tip)`,
/// warm-starting each solve from the last; an unreachable tip keeps the
/// action as it was.
fn retarget(
    world: &World,
    chunk: &[[f64; 7]],
    mut edit: impl FnMut(usize, DVec3) -> DVec3,
) -> Vec<[f64; 7]> {
    let ik = IkConfig::default();
    let mut seed = world.joints();
    chunk
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let mut q = world.joints();
            q.copy_from_slice(&a[..6]);
            let mut target = world.arm.tip(&q);
            target.translation = edit(i, target.translation);
            match world.arm.inverse(&target, &seed, &ik) {
                Ok(sol) => {
                    seed = sol;
                    let mut out = *a;
                    out[..6].copy_from_slice(&sol);
                    out
                }
                Err(_) => *a,
            }
        })
        .collect()
}

/// The tip path pushed down to a low carry: no higher than a held 4 cm
/// block's bottom a few millimetres to 3 cm over the table.
fn lower(world: &World, chunk: &[[f64; 7]], rng: &mut ChaCha8Rng) -> Vec<[f64; 7]> {
    let low = LOW_TIP + rng.random_range(-0.01..0.03);
    let ramp = (chunk.len() / 5).max(1);
    retarget(world, chunk, |i, p| {
        let w = ((i + 1) as f64 / ramp as f64).min(1.0);
        let z = p.z.min(low);
        DVec3::new(p.x, p.y, p.z + (z - p.z) * w)
    })
}

/// The tip path bent towards an object other than the held one, and down to
/// its top, reached by the third of the chunk.
fn shift(world: &World, chunk: &[[f64; 7]], rng: &mut ChaCha8Rng) -> Option<Vec<[f64; 7]>> {
    let others: Vec<usize> = (0..world.object_count())
        .filter(|&i| world.held() != Some(i))
        .collect();
    if others.is_empty() {
        return None;
    }
    let j = others[rng.random_range(0..others.len())];
    let o = world.object_pose(j).translation;
    let top = o.z as f64 + world.scene.objects[j].half_extents[2] as f64;
    let mid = {
        let mut q = world.joints();
        q.copy_from_slice(&chunk[chunk.len() / 2][..6]);
        world.arm.tip(&q).translation
    };
    let reach = rng.random_range(0.6..1.0);
    let offset = DVec3::new(
        (o.x as f64 - mid.x) * reach,
        (o.y as f64 - mid.y) * reach,
        0.0,
    );
    let height = top + rng.random_range(-0.02..0.02);
    let ramp = (chunk.len() / 3).max(1);
    Some(retarget(world, chunk, |i, p| {
        let w = ((i + 1) as f64 / ramp as f64).min(1.0);
        let z = p.z.min(height.max(0.01));
        DVec3::new(p.x + offset.x * w, p.y + offset.y * w, p.z + (z - p.z) * w)
    }))
}

/// A fresh primitive from the branch point (see the module documentation).
fn replan(world: &World, rng: &mut ChaCha8Rng) -> Option<Primitive> {
    let scene = &world.scene;
    let n = scene.objects.len();
    if n == 0 {
        return None;
    }
    let i = rng.random_range(0..n);
    if scene.tool == Tool::Spatula {
        // A stroke through object i, from a random side.
        let c = world.object_pose(i).translation;
        let a = rng.random_range(0.0..std::f64::consts::TAU);
        let (s, e) = (rng.random_range(0.04..0.08), rng.random_range(0.03..0.12));
        let (dx, dy) = (a.cos(), a.sin());
        return Some(Primitive::Push {
            start: [c.x as f64 - dx * s, c.y as f64 - dy * s],
            end: [c.x as f64 + dx * e, c.y as f64 + dy * e],
        });
    }
    let half = scene.objects[i].half_extents[2] as f64;
    let place = match rng.random_range(0..3) {
        // A zone, aimed at by some subtask or not.
        0 if !scene.zones.is_empty() => {
            let z = rng.random_range(0..scene.zones.len());
            let zone = &scene.zones[z];
            let p = layout::free_slot(world, z, 0.05, Some(i)).unwrap_or(zone.center.into());
            [p.x as f64, p.y as f64, half]
        }
        // On top of another object.
        1 if n > 1 => {
            let j = (i + rng.random_range(1..n)) % n;
            let o = world.object_pose(j).translation;
            let top = o.z as f64 + scene.objects[j].half_extents[2] as f64;
            [o.x as f64, o.y as f64, top + half]
        }
        _ => {
            let p = layout::free_spot(world, rng, 0.05, Some(i))?;
            [p.x as f64, p.y as f64, half]
        }
    };
    let carry = if rng.random_bool(0.5) {
        Carry::High
    } else {
        // Low through something on the way, or through the middle.
        let j = rng.random_range(0..n);
        let v = world.object_pose(j).translation;
        Carry::Low {
            via: [v.x as f64, v.y as f64],
            tip_height: LOW_TIP,
        }
    };
    Some(Primitive::PickPlace {
        object: i,
        place,
        carry,
    })
}
