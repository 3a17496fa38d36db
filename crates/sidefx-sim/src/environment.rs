//! The scene's true state, as LeRobot's standard
//! `observation.environment_state` feature, and the tool-tip position each
//! action commands (`action.tool_tip`). Neither is something a camera
//! gives; they are what a critic with perfect perception would read, so
//! its accuracy is the ceiling an image critic can reach on the same labels.
//!
//! # Layout
//!
//! [`SLOTS`] slots of [`SLOT`] numbers: [`OBJECT_SLOTS`] objects in scene
//! order, then [`ZONE_SLOTS`] zones. Unused slots are all zero. Each slot:
//!
//! | index | name | meaning |
//! |---|---|---|
//! | 0, 1 | `is_object`, `is_zone` | 1 for what the slot holds |
//! | 2–4 | `x`, `y`, `z` | centre in the world frame, m (zone: z = 0) |
//! | 5, 6 | `sin_yaw`, `cos_yaw` | heading about the vertical |
//! | 7 | `tilt` | angle of the object's up axis from vertical, rad |
//! | 8 | `held` | 1 while the suction holds the object |
//! | 9–11 | `half_x`, `half_y`, `half_z` | half extents, m (zone: half size, 0) |
//! | 12–15 | `goal_0`, `goal_1`, `distractor`, `structure` | the object's role: goal object of subtask 0 or 1, distractor, part of a structure; a zone: the subtask that aims at it |
//! | 16–23 | `red` … `gray` | colour, one-hot in [`Color::ALL`] order |
//!
//! The feature's `names` list these as `object3.x`, `zone1.goal_0`, … so a
//! reader never needs this table.

use crate::scene::{Color, Role, Scene};
use crate::tasks::Subtask;
use crate::world::World;
use rapier3d::glamx::Vec3;
use sidefx_dataset::features::ENVIRONMENT_SLOT_FIELDS as FIELDS;

pub const OBJECT_SLOTS: usize = 8;
pub const ZONE_SLOTS: usize = 2;
pub const SLOTS: usize = OBJECT_SLOTS + ZONE_SLOTS;
pub const SLOT: usize = 24;
/// Numbers in one environment state.
pub const DIM: usize = SLOTS * SLOT;

const ROLE: usize = 12;
const COLOR: usize = 16;

/// Names of the [`DIM`] numbers, slot by slot.
pub fn names() -> Vec<String> {
    let slot = |s: usize| {
        if s < OBJECT_SLOTS {
            format!("object{s}")
        } else {
            format!("zone{}", s - OBJECT_SLOTS)
        }
    };
    (0..SLOTS)
        .flat_map(|s| {
            FIELDS
                .iter()
                .map(|f| f.to_string())
                .chain(Color::ALL.iter().map(|c| c.name().to_string()))
                .map(move |f| format!("{}.{f}", slot(s)))
        })
        .collect()
}

/// Names of the tool-tip feature.
pub const TOOL_TIP_NAMES: [&str; 3] = ["x", "y", "z"];

/// A scene this layout cannot hold.
pub fn check(scene: &Scene, subtasks: &[Subtask]) -> Result<(), String> {
    if scene.objects.len() > OBJECT_SLOTS || scene.zones.len() > ZONE_SLOTS {
        return Err(format!(
            "{} objects and {} zones; the environment state holds {OBJECT_SLOTS} and {ZONE_SLOTS}",
            scene.objects.len(),
            scene.zones.len()
        ));
    }
    if subtasks.len() > 2 {
        return Err(format!(
            "{} subtasks; the environment state names goals of 2",
            subtasks.len()
        ));
    }
    Ok(())
}

fn color(slot: &mut [f32], c: Color) {
    let i = Color::ALL.iter().position(|&x| x == c).expect("in ALL");
    slot[COLOR + i] = 1.0;
}

/// The environment state of `world` now (see the module documentation).
/// Scenes must pass [`check`].
pub fn environment_state(world: &World, subtasks: &[Subtask]) -> Vec<f32> {
    let scene = &world.scene;
    let mut out = vec![0.0; DIM];
    for (i, o) in scene.objects.iter().enumerate() {
        let slot = &mut out[i * SLOT..(i + 1) * SLOT];
        let pose = world.object_pose(i);
        let p = pose.translation;
        let x = pose.rotation * Vec3::X;
        let yaw = x.y.atan2(x.x);
        slot[0] = 1.0;
        slot[2..5].copy_from_slice(&[p.x, p.y, p.z]);
        slot[5] = yaw.sin();
        slot[6] = yaw.cos();
        slot[7] = (pose.rotation * Vec3::Z).angle_between(Vec3::Z);
        slot[8] = (world.held() == Some(i)) as u8 as f32;
        slot[9..12].copy_from_slice(&o.half_extents);
        let role = match o.role {
            Role::Goal(k) => k.min(1),
            Role::Distractor => 2,
            Role::Structure => 3,
        };
        slot[ROLE + role] = 1.0;
        color(slot, o.color);
    }
    for (j, z) in scene.zones.iter().enumerate() {
        let s = OBJECT_SLOTS + j;
        let slot = &mut out[s * SLOT..(s + 1) * SLOT];
        slot[1] = 1.0;
        slot[2..4].copy_from_slice(&z.center);
        slot[5] = z.yaw.sin();
        slot[6] = z.yaw.cos();
        slot[9..11].copy_from_slice(&z.half_size);
        for (k, st) in subtasks.iter().enumerate().take(2) {
            if st.zone == j {
                slot[ROLE + k] = 1.0;
            }
        }
        color(slot, z.color);
    }
    out
}

/// Where the tool tip would be with the arm at `action`'s joint targets.
pub fn tool_tip(world: &World, action: &[f64; 7]) -> [f32; 3] {
    let mut q = world.joints();
    let n = q.len();
    q.copy_from_slice(&action[..n]);
    let t = world.arm.tip(&q).translation;
    [t.x as f32, t.y as f32, t.z as f32]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tasks::TaskKind;
    use crate::world::WorldConfig;
    use rand::SeedableRng;

    #[test]
    fn every_task_fits_and_the_state_says_where_each_object_is() {
        assert_eq!(names().len(), DIM);
        assert_eq!(names()[SLOT + 2], "object1.x");
        assert_eq!(names()[OBJECT_SLOTS * SLOT + COLOR], "zone0.red");
        for task in TaskKind::ALL {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let oracle = task.build(&mut rng, None);
            let scene = oracle.scene();
            check(scene, oracle.subtasks()).unwrap();
            let world = World::new(scene, WorldConfig::default());
            let env = environment_state(&world, oracle.subtasks());
            for (i, o) in scene.objects.iter().enumerate() {
                let slot = &env[i * SLOT..(i + 1) * SLOT];
                assert_eq!(slot[0], 1.0);
                assert!(
                    (slot[2] - o.position[0]).abs() < 1e-3,
                    "{task:?} object {i}"
                );
                assert_eq!(slot[ROLE..COLOR].iter().sum::<f32>(), 1.0);
                assert_eq!(slot[COLOR..].iter().sum::<f32>(), 1.0);
            }
            let unused = &env[scene.objects.len() * SLOT..OBJECT_SLOTS * SLOT];
            assert!(unused.iter().all(|&v| v == 0.0));
            let zone = &env[OBJECT_SLOTS * SLOT..(OBJECT_SLOTS + 1) * SLOT];
            assert_eq!(zone[1], 1.0);
            assert_eq!(zone[2], scene.zones[0].center[0]);
            let tip = tool_tip(&world, &world.hold_action());
            let now = world.tip().translation;
            assert!((tip[2] as f64 - now.z).abs() < 1e-6);
        }
    }
}
