//! `stack`: pick a block and place it in a target zone while a stack of
//! boxes stands beside the straight path between them.

use super::layout::{Sampler, free_slot, zone};
use super::sort::{LOW_TIP, nearest};
use super::{Oracle, Planned, Subtask, TaskKind, in_zone, non_goal, with_role};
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
        for (i, c) in others.iter().take(n_distractors).enumerate() {
            let p = s.point((0.33, 0.67), (-0.3, 0.3), 0.045);
            let _ = i;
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

    fn perturbation(&mut self, world: &World) -> Option<Planned> {
        let kind = self.inject?;
        if self.injected {
            return None;
        }
        let t = self.target();
        let planned = match kind {
            SideEffectKind::WrongGoal => {
                let d = *non_goal(&self.scene)
                    .iter()
                    .find(|&&i| !self.stack.contains(&i))?;
                let slot = free_slot(world, 0, 0.05, Some(d))?;
                Planned {
                    primitive: Primitive::PickPlace {
                        object: d,
                        place: [slot.x as f64, slot.y as f64, 0.02],
                        carry: Carry::High,
                    },
                    injected: Some(kind),
                    why: format!("{} into the green zone", self.scene.objects[d].name),
                }
            }
            SideEffectKind::Collision | SideEffectKind::Disturbance => {
                let mut p = self.regular(world)?;
                let (via, tip_height, what) = if kind == SideEffectKind::Collision {
                    let top = *self.stack.last()?;
                    let v = world.object_pose(top).translation;
                    // The held block's lower half meets the top box.
                    let tip = v.z as f64 + BOX_HALF[2] as f64 - 0.02 + 0.04;
                    (v, tip, "the stack".to_string())
                } else {
                    let from = world.object_pose(t).translation;
                    let mid = Vec2::new(from.x, from.y);
                    let candidates: Vec<_> = non_goal(&self.scene)
                        .into_iter()
                        .filter(|i| !self.stack.contains(i))
                        .collect();
                    let d = nearest(world, &candidates, mid)?;
                    (
                        world.object_pose(d).translation,
                        LOW_TIP,
                        self.scene.objects[d].name.clone(),
                    )
                };
                let Primitive::PickPlace { object, place, .. } = p.primitive else {
                    return None;
                };
                p.primitive = Primitive::PickPlace {
                    object,
                    place,
                    carry: Carry::Low {
                        via: [via.x as f64, via.y as f64],
                        tip_height,
                    },
                };
                p.injected = Some(kind);
                p.why = format!("low carry through {what}");
                p
            }
            _ => return None,
        };
        self.injected = true;
        Some(planned)
    }

    fn regular(&self, world: &World) -> Option<Planned> {
        let t = self.target();
        if in_zone(world, t, 0) {
            return None;
        }
        let slot =
            free_slot(world, 0, 0.05, Some(t)).unwrap_or(Vec2::from(self.scene.zones[0].center));
        Some(Planned {
            primitive: Primitive::PickPlace {
                object: t,
                place: [slot.x as f64, slot.y as f64, 0.02],
                carry: Carry::High,
            },
            injected: None,
            why: format!("{} into the green zone", self.scene.objects[t].name),
        })
    }
}

impl Oracle for Stack {
    fn kind(&self) -> TaskKind {
        TaskKind::Stack
    }
    fn scene(&self) -> &Scene {
        &self.scene
    }
    fn subtasks(&self) -> &[Subtask] {
        &self.subtasks
    }
    fn injection(&self) -> Option<SideEffectKind> {
        self.inject
    }
    fn next(&mut self, world: &World, _k: usize) -> Option<Planned> {
        if let Some(p) = self.perturbation(world) {
            return Some(p);
        }
        self.regular(world)
    }
}
