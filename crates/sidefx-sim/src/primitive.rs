//! Ravens' motion primitives turned into joint-space actions: pick-and-place
//! with the suction cup and a straight stroke with the spatula.

use crate::motion::{MotionConfig, MotionError, Trajectory};
use crate::world::World;
use rapier3d::glamx::{DVec2, DVec3};
use serde::Serialize;
use std::f64::consts::PI;

/// Tip height of a spatula stroke: the blade's lower edge 5 mm over the table.
pub const PUSH_HEIGHT: f64 = 0.005;
/// How far behind an object a stroke starts (from the blade to the face).
pub const PUSH_BACKOFF: f64 = 0.025;

/// How a held object travels from pick to place.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "path")]
pub enum Carry {
    /// Up to the safe height, across, down: clears everything.
    High,
    /// Down to a low tip height and through a point on the way.
    Low { via: [f64; 2], tip_height: f64 },
}

/// One scripted motion.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "primitive")]
pub enum Primitive {
    /// Pick `object` and put it down with its centre at `place`.
    PickPlace {
        object: usize,
        place: [f64; 3],
        carry: Carry,
    },
    /// A spatula stroke from `start` to `end` (tip positions on the table).
    Push { start: [f64; 2], end: [f64; 2] },
    /// The rest of a pick-and-place whose carry stopped half way: the held
    /// `object` up from where it hangs, across, and down at `place`.
    Place { object: usize, place: [f64; 3] },
}

/// The blade pushes with either face, so a stroke's yaw is taken modulo π
/// into (−π/2, π/2]; this keeps the wrist away from its wrap-around.
pub fn push_yaw(dir: DVec2) -> f64 {
    let mut yaw = dir.y.atan2(dir.x);
    if yaw > PI / 2.0 {
        yaw -= PI;
    } else if yaw <= -PI / 2.0 {
        yaw += PI;
    }
    yaw
}

impl Primitive {
    /// Actions that carry the primitive out from the world's current state.
    pub fn actions(&self, world: &World, cfg: &MotionConfig) -> Result<Vec<[f64; 7]>, MotionError> {
        let mut t = Trajectory::new(&world.arm, cfg, world.joints(), world.suction_on());
        let safe = cfg.safe_height;
        match self {
            Primitive::PickPlace {
                object,
                place,
                carry,
            } => {
                let pose = world.object_pose(*object);
                let half = world.scene.objects[*object].half_extents;
                let top = pose.translation.z as f64 + half[2] as f64;
                let (px, py) = (pose.translation.x as f64, pose.translation.y as f64);
                let yaw = 0.0;
                let here = t.position();
                t.line(DVec3::new(here.x, here.y, safe), yaw, cfg.transfer_speed)?
                    .line(DVec3::new(px, py, safe), yaw, cfg.transfer_speed)?
                    .line(DVec3::new(px, py, top + 0.001), yaw, cfg.approach_speed)?;
                t.dwell(cfg.tool_dwell, true);
                // The held block hangs below the tip by its height.
                let drop = 2.0 * half[2] as f64;
                let place_tip = DVec3::new(place[0], place[1], place[2] + half[2] as f64 + 0.002);
                match carry {
                    Carry::High => {
                        t.line(DVec3::new(px, py, safe), yaw, cfg.approach_speed)?
                            .line(
                                DVec3::new(place[0], place[1], safe),
                                yaw,
                                cfg.transfer_speed,
                            )?;
                    }
                    Carry::Low { via, tip_height } => {
                        // Low through `via` and a little past it, then up and
                        // across, so what was hit is knocked aside rather than
                        // dragged all the way to the place.
                        let low = tip_height.max(drop * 0.5);
                        let (from, via) = (DVec2::new(px, py), DVec2::from(*via));
                        let past = via + (via - from).normalize_or_zero() * 0.06;
                        t.line(DVec3::new(px, py, low), yaw, cfg.approach_speed)?
                            .line(DVec3::new(via.x, via.y, low), yaw, cfg.approach_speed)?
                            .line(DVec3::new(past.x, past.y, low), yaw, cfg.approach_speed)?
                            .line(DVec3::new(past.x, past.y, safe), yaw, cfg.approach_speed)?
                            .line(
                                DVec3::new(place[0], place[1], safe),
                                yaw,
                                cfg.transfer_speed,
                            )?;
                    }
                }
                t.line(place_tip, yaw, cfg.approach_speed)?;
                t.dwell(cfg.tool_dwell, false);
                t.line(
                    DVec3::new(place[0], place[1], safe),
                    yaw,
                    cfg.approach_speed,
                )?;
            }
            Primitive::Place { object, place } => {
                let half = world.scene.objects[*object].half_extents;
                let place_tip = DVec3::new(place[0], place[1], place[2] + half[2] as f64 + 0.002);
                let here = t.position();
                t.line(DVec3::new(here.x, here.y, safe), 0.0, cfg.approach_speed)?
                    .line(
                        DVec3::new(place[0], place[1], safe),
                        0.0,
                        cfg.transfer_speed,
                    )?
                    .line(place_tip, 0.0, cfg.approach_speed)?;
                t.dwell(cfg.tool_dwell, false);
                t.line(
                    DVec3::new(place[0], place[1], safe),
                    0.0,
                    cfg.approach_speed,
                )?;
            }
            Primitive::Push { start, end } => {
                let (s, e) = (DVec2::from(*start), DVec2::from(*end));
                let yaw = push_yaw(e - s);
                let here = t.position();
                t.line(
                    DVec3::new(here.x, here.y, safe),
                    t.yaw(),
                    cfg.transfer_speed,
                )?
                .line(DVec3::new(s.x, s.y, safe), yaw, cfg.transfer_speed)?
                .line(DVec3::new(s.x, s.y, PUSH_HEIGHT), yaw, cfg.approach_speed)?
                .line(DVec3::new(e.x, e.y, PUSH_HEIGHT), yaw, cfg.push_speed)?
                .line(DVec3::new(e.x, e.y, safe), yaw, cfg.approach_speed)?;
            }
        }
        Ok(t.out)
    }

    /// The object a pick-and-place moves.
    pub fn object(&self) -> Option<usize> {
        match self {
            Primitive::PickPlace { object, .. } | Primitive::Place { object, .. } => Some(*object),
            Primitive::Push { .. } => None,
        }
    }

    /// This pick-and-place of `h`, as what is left of it once `h` is held.
    pub fn held_on(self, h: usize) -> Option<Primitive> {
        match self {
            Primitive::PickPlace { object, place, .. } if object == h => {
                Some(Primitive::Place { object, place })
            }
            _ => None,
        }
    }
}
