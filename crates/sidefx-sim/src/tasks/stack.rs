//! `stack`: pick a block and place it in a target zone while a stack of
//! boxes stands beside the straight path between them.

use super::layout::{Sampler, free_slot, zone};
use super::{
    LOW_TIP, Oracle, Planned, Subtask, carried_low, distractor_into_zone, in_zone, nearest,
    non_goal, place_on_table, with_role, xy,
};
use crate::primitive::{Carry, Primitive};
use crate::scene::{Color, Role, Scene, Tool, block, cuboid};
use crate::world::World;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Vec2;
use sidefx_core::SideEffectKind;

const TARGET_COLORS: [Color; 4] = [Color::Red, Color::Blue, Color::Yellow, Color::Purple];
const BOX_HALF: [f32; 3] = [0.03, 0.03, 0.025];

pub struct Stack {
    scene: Scene,
    subtasks: Vec<Subtask>,
    inject: Option<SideEffectKind>,
    injected: bool,
    /// Indices of the stacked boxes, bottom first.
    stack: Vec<usize>,
}

impl Stack {
    pub fn new(rng: &mut ChaCha8Rng, inject: Option<SideEffectKind>) -> Stack {
        let mut s = Sampler::new(rng);
        let side = s.sign();
        let a = Vec2::new(s.range(0.36, 0.64), side * s.range(0.14, 0.26));
        let b = Vec2::new(s.range(0.38, 0.62), -side * s.range(0.16, 0.25));
        let dir = (b - a).normalize();
        let normal = Vec2::new(-dir.y, dir.x);
        let m = (a + b) * 0.5 + normal * s.sign() * s.range(0.07, 0.10);
        let color = TARGET_COLORS[s.rng.random_range(0..TARGET_COLORS.len())];
        s.reserve(a, 0.04);
        s.reserve(b, 0.09);
        s.reserve(m, 0.06);
        let mut objects = vec![block(
            &format!("{} block", color.name()),
            color,
            a.x,
            a.y,
            s.yaw(),
            Role::Goal(0),
        )];
        let levels = if s.rng.random_bool(0.5) { 2 } else { 3 };
        let stack_yaw = s.yaw();
        let mut stack = Vec::new();
        for k in 0..levels {
            let mut o = cuboid(
                &format!("box {k}"),
                if k % 2 == 0 {
                    Color::Brown
                } else {
                    Color::Gray
                },
                BOX_HALF,
                [m.x, m.y],
                stack_yaw,
                0.1,
                1.0,
                Role::Structure,
            );
            o.position[2] = BOX_HALF[2] * (2 * k + 1) as f32;
            stack.push(objects.len());
            objects.push(o);
        }
        let n_distractors = if s.rng.random_bool(0.5) { 1 } else { 2 };
        let others: Vec<Color> = [Color::Green, Color::Orange, Color::Blue, Color::Red]
            .into_iter()
            .filter(|c| *c != color)
            .collect();
        for c in others.iter().take(n_distractors) {
            let p = s.point((0.33, 0.67), (-0.3, 0.3), 0.045);
            objects.push(block(
                &format!("{} block", c.name()),
                *c,
                p.x,
                p.y,
                s.yaw(),
                Role::Distractor,
            ));
        }
        let zones = vec![zone("green zone", Color::Green, b, 0.06)];
        let subtasks = vec![Subtask {
            instruction: format!("put the {} block in the green zone", color.name()),
            zone: 0,
        }];
        Stack {
            scene: Scene {
                objects,
                zones,
                tool: Tool::Suction,
            },
            subtasks,
            inject,
            injected: false,
            stack,
        }
    }

    fn target(&self) -> usize {
        with_role(&self.scene, Role::Goal(0))[0]
    }
}

impl Oracle for Stack {
    fn scene(&self) -> &Scene {
        &self.scene
    }
    fn subtasks(&self) -> &[Subtask] {
        &self.subtasks
    }
    fn perturbation(&mut self, world: &World, _k: usize) -> Option<Planned> {
        let kind = self.inject?;
        if self.injected {
            return None;
        }
        let distractors: Vec<usize> = non_goal(&self.scene)
            .into_iter()
            .filter(|i| !self.stack.contains(i))
            .collect();
        let planned = match kind {
            SideEffectKind::WrongGoal => {
                distractor_into_zone(world, &self.scene, *distractors.first()?, 0)?
            }
            SideEffectKind::Collision => {
                let top = *self.stack.last()?;
                // The held block's lower half meets the top box.
                let z = world.object_pose(top).translation.z as f64;
                let tip = z + BOX_HALF[2] as f64 - 0.02 + 0.04;
                carried_low(
                    self.regular(world, 0)?,
                    xy(world, top),
                    tip,
                    kind,
                    "the stack",
                )?
            }
            SideEffectKind::Disturbance => {
                let p = self.regular(world, 0)?;
                let Primitive::PickPlace { object, place, .. } = p.primitive else {
                    return None;
                };
                let mid = (xy(world, object) + Vec2::new(place[0] as f32, place[1] as f32)) * 0.5;
                let d = nearest(world, &distractors, mid)?;
                let what = format!("the {}", self.scene.objects[d].name);
                carried_low(p, xy(world, d), LOW_TIP, kind, &what)?
            }
            _ => return None,
        };
        self.injected = true;
        Some(planned)
    }
    fn regular(&mut self, world: &World, _k: usize) -> Option<Planned> {
        let t = self.target();
        if in_zone(world, t, 0) {
            return None;
        }
        let slot =
            free_slot(world, 0, 0.05, Some(t)).unwrap_or(Vec2::from(self.scene.zones[0].center));
        Some(Planned {
            primitive: place_on_table(&self.scene, t, slot, Carry::High),
            injected: None,
            why: format!("{} into the green zone", self.scene.objects[t].name),
        })
    }
}
