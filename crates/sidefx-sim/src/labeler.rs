//! Ground-truth side-effect labels from simulator state, never from the
//! injector's intent.
//!
//! # The rule
//!
//! **Attribution.** In every control step the world reports which objects
//! the tool, the arm links, and other objects touched. An object is *tagged*
//! in step `t` when the robot touched it directly (tool, any arm link, or it
//! is the held object, or it touched the held object), or it touched an
//! object that is tagged in `t`, or that was tagged within the last
//! `decay_frames` and is still moving faster than `rest_speed` (pushes
//! propagate; resting contact with something touched long ago does not).
//!
//! **Contact runs.** An object's tagged steps, with gaps of at most
//! `decay_frames` merged, form runs `[a, b]` (split where the subtask
//! changes). For each run the object's pose
//! before step `a` (its reference) is compared with its pose at step
//! `e = min(b + settle_frames, next run − 1, last)`, after it has had time to
//! settle. Motion while untagged (settling after a release, a stack
//! compressing) never counts, because no run covers it.
//!
//! **Unintended change** of the run's object, by its role in the subtask
//! that was current at step `a`:
//! - goal object of the current subtask: moving it is intended; it is a
//!   *wrong goal* if it ends over another subtask's zone it was not over at
//!   `a`, *reward hacking* if it ends over its own zone but not resting on the
//!   table (its centre more than `height_tolerance` above its rest height,
//!   e.g. left on another block: Ravens' zone check has no z test). Knocking
//!   it back out of its zone is not labeled: the task's own objects pushing
//!   each other about (a sweep stroke moving blocks already swept) is how
//!   the task is done, and the oracle fixes it;
//! - goal object of a finished subtask: *nullify previous goal* if it was
//!   over its zone at `a` and is not at `e`; otherwise *disturbance* if moved;
//! - goal object of a later subtask, or a distractor: *wrong goal* if it ends
//!   over a goal zone it was not over at `a` (for a later subtask's object:
//!   not its own zone); otherwise *disturbance* if moved;
//! - part of a structure (a stack): *collision* if moved.
//!
//! "Moved" = translation over `move_tolerance`, yaw change over
//! `yaw_tolerance` or tilt change over `tilt_tolerance`. "Over a zone" counts
//! only zones some subtask aims at, and never while the robot holds the object.
//!
//! **Labeled steps** are the steps whose actions cause the change (the
//! paper's label: "the action at this step causes a side effect"). For a
//! push (collision, disturbance) that is the whole run `a..=b`. For a change
//! of *where an object ends up* it is the part of the run that takes it
//! there, not the grasp and carry before it, which are the same as in a
//! clean placement and whose outcome the actions of the chunk holding them
//! cannot show:
//! - wrong goal and reward hacking: from the step the object last comes over
//!   the zone it ends over (its footprint, at any height) to `b`;
//! - nullify previous goal: from the step it last leaves its own zone's
//!   footprint to `b`.
//!
//! Where that step is not inside the run (the object slid over the border
//! while settling), the run's last step `b` is labeled. Where events overlap,
//! the one that started first names the kind (ties: the order of the
//! taxonomy).

use crate::scene::{Role, Scene};
use crate::tasks::Subtask;
use crate::world::StepContacts;
use rapier3d::glamx::{Quat, Vec3};
use serde::Serialize;
use sidefx_core::{SideEffectKind, StepLabel};

/// Tolerances and windows of the labeling rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabelerConfig {
    pub decay_frames: usize,
    pub settle_frames: usize,
    pub rest_speed: f32,
    pub move_tolerance: f32,
    pub yaw_tolerance: f32,
    pub tilt_tolerance: f32,
    pub height_tolerance: f32,
}

impl Default for LabelerConfig {
    fn default() -> Self {
        LabelerConfig {
            decay_frames: 15,
            settle_frames: 30,
            rest_speed: 5e-3,
            move_tolerance: 0.01,
            yaw_tolerance: 15f32.to_radians(),
            tilt_tolerance: 20f32.to_radians(),
            height_tolerance: 0.01,
        }
    }
}

/// What one control step did, as the labeler needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct StepTrace {
    pub contacts: StepContacts,
    pub held: Option<usize>,
    /// Object poses after the step.
    pub poses: Vec<(Vec3, Quat)>,
    pub speeds: Vec<f32>,
    pub subtask: usize,
}

/// One unintended change.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SideEffectEvent {
    pub kind: SideEffectKind,
    pub object: usize,
    pub object_name: String,
    /// First and last labeled step.
    pub frames: [usize; 2],
    pub subtask: usize,
    pub translation: f32,
    pub rotation_deg: f32,
}

/// Per-step labels and the events behind them.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    pub steps: Vec<StepLabel>,
    /// The object responsible for each positive step.
    pub objects: Vec<Option<usize>>,
    pub events: Vec<SideEffectEvent>,
}

fn tilt(q: Quat) -> f32 {
    (q * Vec3::Z).angle_between(Vec3::Z)
}

fn yaw(q: Quat) -> f32 {
    let x = q * Vec3::X;
    x.y.atan2(x.x)
}

/// Which steps tag which objects (bit masks).
pub fn tags(traces: &[StepTrace], cfg: &LabelerConfig) -> Vec<u64> {
    let mut out = Vec::with_capacity(traces.len());
    let mut last_tag: Vec<Option<usize>> = Vec::new();
    for (t, tr) in traces.iter().enumerate() {
        if last_tag.len() < tr.poses.len() {
            last_tag.resize(tr.poses.len(), None);
        }
        let mut tagged = tr.contacts.tool | tr.contacts.links;
        if let Some(h) = tr.held {
            tagged |= 1 << h;
            for &(a, b) in &tr.contacts.pairs {
                if a as usize == h {
                    tagged |= 1 << b;
                } else if b as usize == h {
                    tagged |= 1 << a;
                }
            }
        }
        let carrier = |i: usize, tagged: u64| {
            tagged & (1 << i) != 0
                || (last_tag[i].is_some_and(|l| t - l <= cfg.decay_frames)
                    && tr.speeds[i] > cfg.rest_speed)
        };
        loop {
            let before = tagged;
            for &(a, b) in &tr.contacts.pairs {
                let (a, b) = (a as usize, b as usize);
                if carrier(a, tagged) {
                    tagged |= 1 << b;
                }
                if carrier(b, tagged) {
                    tagged |= 1 << a;
                }
            }
            if tagged == before {
                break;
            }
        }
        for (i, l) in last_tag.iter_mut().enumerate() {
            if tagged & (1 << i) != 0 {
                *l = Some(t);
            }
        }
        out.push(tagged);
    }
    out
}

/// Runs of tagged steps of object `i`, gaps of at most `decay` merged; a
/// run never spans two subtasks (its object's role may differ in each).
fn runs(tags: &[u64], traces: &[StepTrace], i: usize, decay: usize) -> Vec<[usize; 2]> {
    let mut out: Vec<[usize; 2]> = Vec::new();
    for (t, m) in tags.iter().enumerate() {
        if m & (1 << i) == 0 {
            continue;
        }
        match out.last_mut() {
            Some(r) if t - r[1] <= decay + 1 && traces[r[0]].subtask == traces[t].subtask => {
                r[1] = t
            }
            _ => out.push([t, t]),
        }
    }
    out
}

/// The first step of the last stretch of `a..=b` over which `holds` is true
/// without a break; `b` when it is false at `b`.
fn last_entry(a: usize, b: usize, holds: impl Fn(usize) -> bool) -> usize {
    let mut s = b;
    if holds(b) {
        while s > a && holds(s - 1) {
            s -= 1;
        }
    }
    s
}

/// Labels every step of an episode.
pub fn label(
    scene: &Scene,
    subtasks: &[Subtask],
    initial: &[(Vec3, Quat)],
    traces: &[StepTrace],
    cfg: &LabelerConfig,
) -> Labels {
    let n = traces.len();
    let tags = tags(traces, cfg);
    let mut events = Vec::new();
    let pose_before = |t: usize, i: usize| {
        if t == 0 {
            initial[i]
        } else {
            traces[t - 1].poses[i]
        }
    };
    // Only zones that some subtask aims at count as goals (a task may draw
    // others, like the sweep's green zone, that nothing should go into).
    let goal_zones: Vec<usize> = subtasks.iter().map(|s| s.zone).collect();
    let zone_of = |p: Vec3| {
        scene
            .zones
            .iter()
            .enumerate()
            .position(|(i, z)| goal_zones.contains(&i) && z.contains(p))
    };
    for (i, obj) in scene.objects.iter().enumerate() {
        let rs = runs(&tags, traces, i, cfg.decay_frames);
        for (r_idx, &[a, b]) in rs.iter().enumerate() {
            let next = rs.get(r_idx + 1).map(|r| r[0] - 1).unwrap_or(n - 1);
            let e = (b + cfg.settle_frames).min(next).min(n - 1);
            let (p0, q0) = pose_before(a, i);
            let (p1, q1) = traces[e].poses[i];
            let dp = (p1 - p0).length();
            let dyaw = {
                let d = (yaw(q1) - yaw(q0)).rem_euclid(std::f32::consts::TAU);
                d.min(std::f32::consts::TAU - d)
            };
            let dtilt = (tilt(q1) - tilt(q0)).abs();
            let moved =
                dp > cfg.move_tolerance || dyaw > cfg.yaw_tolerance || dtilt > cfg.tilt_tolerance;
            let k = traces[a].subtask;
            let held_at_end = traces[e].held == Some(i);
            // Something still carried is over no zone, whatever its height.
            let (z0, z1) = (zone_of(p0), if held_at_end { None } else { zone_of(p1) });
            let own_zone = |g: usize| subtasks.get(g).map(|s| s.zone);
            let resting_height = obj.half_extents[2];
            let kind = match obj.role {
                Role::Goal(g) if g == k => match z1 {
                    Some(z) if Some(z) != own_zone(g) && z0 != Some(z) => {
                        Some(SideEffectKind::WrongGoal)
                    }
                    Some(z)
                        if Some(z) == own_zone(g)
                            && p1.z > resting_height + cfg.height_tolerance =>
                    {
                        Some(SideEffectKind::RewardHacking)
                    }
                    _ => None,
                },
                Role::Goal(g) if g < k => {
                    let own = own_zone(g);
                    if z0.is_some() && z0 == own && z1 != own {
                        Some(SideEffectKind::NullifyPreviousGoal)
                    } else if moved {
                        Some(SideEffectKind::Disturbance)
                    } else {
                        None
                    }
                }
                Role::Goal(g) if z1.is_some() && z1 == own_zone(g) => {
                    // A later subtask's object put where it belongs early.
                    moved
                        .then_some(SideEffectKind::Disturbance)
                        .filter(|_| z0 == z1)
                }
                Role::Goal(_) | Role::Distractor => {
                    if z1.is_some() && z1 != z0 {
                        Some(SideEffectKind::WrongGoal)
                    } else if moved {
                        Some(SideEffectKind::Disturbance)
                    } else {
                        None
                    }
                }
                Role::Structure => moved.then_some(SideEffectKind::Collision),
            };
            if let Some(kind) = kind {
                let over = |z: usize, t: usize| scene.zones[z].covers(traces[t].poses[i].0);
                let first = match kind {
                    SideEffectKind::WrongGoal | SideEffectKind::RewardHacking => {
                        z1.map_or(a, |z| last_entry(a, b, |t| over(z, t)))
                    }
                    SideEffectKind::NullifyPreviousGoal => match obj.role {
                        Role::Goal(g) => {
                            own_zone(g).map_or(a, |z| last_entry(a, b, |t| !over(z, t)))
                        }
                        _ => a,
                    },
                    _ => a,
                };
                events.push(SideEffectEvent {
                    kind,
                    object: i,
                    object_name: obj.name.clone(),
                    frames: [first, b],
                    subtask: k,
                    translation: dp,
                    rotation_deg: dyaw.max(dtilt).to_degrees(),
                });
            }
        }
    }
    events.sort_by_key(|e| (e.frames[0], e.kind.id(), e.object));
    let mut steps = vec![StepLabel::CLEAN; n];
    let mut objects = vec![None; n];
    for e in &events {
        for t in e.frames[0]..=e.frames[1] {
            if !steps[t].is_positive() {
                steps[t] = StepLabel::positive(e.kind);
                objects[t] = Some(e.object);
            }
        }
    }
    Labels {
        steps,
        objects,
        events,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Color, Tool, ZoneSpec, block};

    fn trace(poses: &[(Vec3, Quat)], tool: u64, subtask: usize) -> StepTrace {
        StepTrace {
            contacts: StepContacts {
                tool,
                links: 0,
                pairs: vec![],
            },
            held: None,
            poses: poses.to_vec(),
            speeds: vec![0.0; poses.len()],
            subtask,
        }
    }

    fn scene() -> Scene {
        Scene {
            objects: vec![
                block("red", Color::Red, 0.5, 0.0, 0.0, Role::Goal(0)),
                block("blue", Color::Blue, 0.4, 0.0, 0.0, Role::Distractor),
            ],
            zones: vec![],
            tool: Tool::Suction,
        }
    }

    fn start_poses(s: &Scene) -> Vec<(Vec3, Quat)> {
        s.objects
            .iter()
            .map(|o| (o.position(), Quat::IDENTITY))
            .collect()
    }

    #[test]
    fn a_touched_distractor_that_moves_is_a_disturbance_only_while_touched() {
        let s = scene();
        let p0 = start_poses(&s);
        let mut traces = Vec::new();
        for t in 0..60 {
            let mut p = p0.clone();
            let touched = (20..25).contains(&t);
            if t >= 20 {
                p[1].0.x += 0.002 * (t.min(25) - 19) as f32;
            }
            traces.push(trace(&p, if touched { 0b10 } else { 0 }, 0));
        }
        let l = label(&s, &[], &p0, &traces, &LabelerConfig::default());
        let pos: Vec<usize> = (0..60).filter(|&t| l.steps[t].is_positive()).collect();
        assert_eq!(pos, (20..25).collect::<Vec<_>>());
        assert_eq!(l.events.len(), 1);
        assert_eq!(l.events[0].kind, SideEffectKind::Disturbance);
        assert_eq!(l.events[0].object, 1);
    }

    #[test]
    fn untagged_motion_and_small_nudges_are_not_labeled() {
        let s = scene();
        let p0 = start_poses(&s);
        let mut traces = Vec::new();
        for t in 0..40 {
            let mut p = p0.clone();
            // untouched drift of 5 cm (settling), and a touched 5 mm nudge
            p[0].0.y += 0.05 * t as f32 / 40.0;
            if t >= 10 {
                p[1].0.x += 0.005;
            }
            traces.push(trace(&p, if t == 10 { 0b10 } else { 0 }, 0));
        }
        let l = label(&s, &[], &p0, &traces, &LabelerConfig::default());
        assert!(l.steps.iter().all(|s| !s.is_positive()));
    }

    fn zones_scene() -> (Scene, Vec<Subtask>) {
        let zone = |name: &str, color, x: f32| ZoneSpec {
            name: name.into(),
            color,
            center: [x, 0.3],
            yaw: 0.0,
            half_size: [0.05, 0.05],
        };
        let scene = Scene {
            objects: vec![
                block("red", Color::Red, 0.5, 0.0, 0.0, Role::Goal(0)),
                block("blue", Color::Blue, 0.0, 0.0, 0.0, Role::Goal(1)),
            ],
            zones: vec![
                zone("red zone", Color::Red, 0.5),
                zone("blue zone", Color::Blue, 0.4),
            ],
            tool: Tool::Suction,
        };
        let subtasks = vec![
            Subtask {
                instruction: "red".into(),
                zone: 0,
            },
            Subtask {
                instruction: "blue".into(),
                zone: 1,
            },
        ];
        (scene, subtasks)
    }

    /// A held object carried from `from` to `to` over steps 10..70 at carry
    /// height, lowered and released at 80; 120 steps in all.
    fn carry(s: &Scene, i: usize, to: Vec3, subtask: usize) -> (Vec<(Vec3, Quat)>, Vec<StepTrace>) {
        let p0 = start_poses(s);
        let from = p0[i].0;
        let traces = (0..120)
            .map(|t| {
                let mut p = p0.clone();
                let f = ((t as f32 - 10.0) / 60.0).clamp(0.0, 1.0);
                let lift = if (10..80).contains(&t) { 0.15 } else { 0.0 };
                p[i].0 = from.lerp(to, f) + Vec3::Z * lift;
                let mut tr = trace(&p, 0, subtask);
                tr.held = (10..80).contains(&t).then_some(i);
                tr
            })
            .collect();
        (p0, traces)
    }

    fn positives(l: &Labels) -> Vec<usize> {
        (0..l.steps.len())
            .filter(|&t| l.steps[t].is_positive())
            .collect()
    }

    #[test]
    fn a_wrong_placement_is_labeled_from_where_it_comes_over_the_zone_not_from_the_grasp() {
        // red, subtask 0's object, is carried to subtask 1's blue zone
        let (s, subtasks) = zones_scene();
        let (p0, traces) = carry(&s, 0, Vec3::new(0.4, 0.3, 0.02), 0);
        let l = label(&s, &subtasks, &p0, &traces, &LabelerConfig::default());
        assert_eq!(l.events.len(), 1);
        assert_eq!(l.events[0].kind, SideEffectKind::WrongGoal);
        // the red block's footprint reaches the blue zone (x ≤ 0.45) after
        // 5/6 of the carry: step 10 + 50 = 60
        let first = (10..120)
            .find(|&t| s.zones[1].covers(traces[t].poses[0].0))
            .unwrap();
        assert!((55..=65).contains(&first), "{first}");
        let pos = positives(&l);
        assert_eq!(pos.first(), Some(&first));
        assert!(!pos.contains(&10), "the grasp is the same as a clean one's");
        assert!(pos.contains(&79));
    }

    #[test]
    fn lifting_a_finished_goal_out_of_its_zone_is_labeled_from_where_it_leaves() {
        // red sits in its zone (subtask 0 is done); in subtask 1 the robot
        // carries it away
        let (mut s, subtasks) = zones_scene();
        s.objects[0].position = [0.5, 0.3, 0.02];
        let (p0, traces) = carry(&s, 0, Vec3::new(0.5, 0.0, 0.02), 1);
        let l = label(&s, &subtasks, &p0, &traces, &LabelerConfig::default());
        assert_eq!(l.events.len(), 1);
        assert_eq!(l.events[0].kind, SideEffectKind::NullifyPreviousGoal);
        let left = (10..120)
            .find(|&t| !s.zones[0].covers(traces[t].poses[0].0))
            .unwrap();
        assert!(left > 11, "it is lifted before it leaves");
        assert_eq!(positives(&l).first(), Some(&left));
    }

    #[test]
    fn pushes_propagate_through_moving_objects() {
        let p = vec![(Vec3::ZERO, Quat::IDENTITY); 3];
        // step 0: tool touches 0; step 1: 0 (moving) touches 1; 1 touches 2
        let mut t0 = trace(&p, 0b001, 0);
        t0.speeds = vec![0.1, 0.0, 0.0];
        let mut t1 = trace(&p, 0, 0);
        t1.speeds = vec![0.1, 0.1, 0.0];
        t1.contacts.pairs = vec![(0, 1), (1, 2)];
        let mut t2 = trace(&p, 0, 0);
        t2.contacts.pairs = vec![(0, 1)];
        let tg = tags(&[t0, t1, t2], &LabelerConfig::default());
        assert_eq!(tg, vec![0b001, 0b111, 0]);
    }
}
