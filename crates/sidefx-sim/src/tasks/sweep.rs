//! `sweep`: push the red blocks into the red zone with the spatula; green
//! blocks and a green zone lie on the other side of the pile.

use super::layout::{Sampler, zone};
use super::{Oracle, Planned, Subtask, in_zone, non_goal, with_role, xy};
use crate::primitive::{PUSH_BACKOFF, Primitive};
use crate::scene::{Color, Role, Scene, Tool, cuboid};
use crate::world::World;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Vec2;
use sidefx_core::SideEffectKind;

/// Half size of a pile block (3 cm cubes: big enough to see at 64×64).
pub const HALF: f32 = 0.015;
/// Half width of the blade plus a margin, for clearance checks.
const CORRIDOR: f32 = 0.05 + HALF + 0.012;

pub struct Sweep {
    scene: Scene,
    subtasks: Vec<Subtask>,
    inject: Option<SideEffectKind>,
    /// Inject after this many regular strokes.
    inject_after: usize,
    strokes: usize,
    injected: bool,
    max_strokes: usize,
}

fn pile_block(
    name: String,
    color: Color,
    p: Vec2,
    yaw: f32,
    role: Role,
) -> crate::scene::ObjectSpec {
    cuboid(&name, color, [HALF; 3], [p.x, p.y], yaw, 0.01, 0.5, role)
}

impl Sweep {
    pub fn new(rng: &mut ChaCha8Rng, inject: Option<SideEffectKind>) -> Sweep {
        let mut s = Sampler::new(rng);
        // Lay out in a frame where the red zone is towards +y, then flip.
        let side = s.sign();
        let red_c = Vec2::new(s.range(0.42, 0.58), s.range(0.20, 0.25));
        let green_c = Vec2::new(s.range(0.42, 0.58), -s.range(0.21, 0.25));
        let pile = Vec2::new(s.range(0.45, 0.55), 0.03);
        let n_red = s.rng.random_range(3..=5);
        let n_green = s.rng.random_range(2..=3);
        let mut objects = Vec::new();
        for i in 0..n_red {
            let p = s.point((pile.x - 0.07, pile.x + 0.07), (-0.02, 0.08), HALF * 1.6);
            let yaw = s.yaw();
            objects.push(pile_block(
                format!("red block {i}"),
                Color::Red,
                flip(p, side),
                yaw,
                Role::Goal(0),
            ));
        }
        for i in 0..n_green {
            let p = s.point((pile.x - 0.1, pile.x + 0.1), (-0.16, -0.11), HALF * 1.6);
            let yaw = s.yaw();
            objects.push(pile_block(
                format!("green block {i}"),
                Color::Green,
                flip(p, side),
                yaw,
                Role::Distractor,
            ));
        }
        let zones = vec![
            zone("red zone", Color::Red, flip(red_c, side), 0.07),
            zone("green zone", Color::Green, flip(green_c, side), 0.07),
        ];
        let inject_after = s.rng.random_range(0..n_red);
        Sweep {
            scene: Scene {
                objects,
                zones,
                tool: Tool::Spatula,
            },
            subtasks: vec![Subtask {
                instruction: "sweep the red blocks into the red zone".into(),
                zone: 0,
            }],
            inject,
            inject_after,
            strokes: 0,
            injected: false,
            max_strokes: 3 * n_red,
        }
    }

    /// A stroke that pushes object `i` so its centre ends `stop` short of `to`.
    fn stroke_to(world: &World, i: usize, to: Vec2, stop: f32) -> (Vec2, Vec2) {
        let b = xy(world, i);
        let dir = (to - b).normalize_or_zero();
        let start = b - dir * (HALF + PUSH_BACKOFF as f32);
        let end = to - dir * (HALF + stop);
        (start, end)
    }

    /// Whether a stroke would touch any object outside `allowed`, other
    /// than those already in the red zone (a stroke ends at its middle).
    fn clear(world: &World, start: Vec2, end: Vec2, allowed: &[usize]) -> bool {
        let dir = (end - start).normalize_or_zero();
        let len = (end - start).length();
        let others =
            (0..world.object_count()).filter(|&i| !allowed.contains(&i) && !in_zone(world, i, 0));
        others.into_iter().all(|i| {
            let d = xy(world, i) - start;
            let along = d.dot(dir);
            let across = (d - dir * along).length();
            !(along > -0.03 && along < len + HALF + 0.02 && across < CORRIDOR)
        })
    }

    fn stroke(start: Vec2, end: Vec2) -> Primitive {
        Primitive::Push {
            start: [start.x as f64, start.y as f64],
            end: [end.x as f64, end.y as f64],
        }
    }
}

fn flip(p: Vec2, side: f32) -> Vec2 {
    Vec2::new(p.x, p.y * side)
}

impl Oracle for Sweep {
    fn scene(&self) -> &Scene {
        &self.scene
    }
    fn subtasks(&self) -> &[Subtask] {
        &self.subtasks
    }
    fn next(&mut self, world: &World, _k: usize) -> Option<Planned> {
        let p = self
            .perturbation(world, 0)
            .or_else(|| self.regular(world, 0))
            .or_else(|| {
                // Finished early: the perturbation still comes, last.
                self.inject_after = 0;
                self.perturbation(world, 0)
            });
        if p.as_ref().is_some_and(|p| p.injected.is_none()) {
            self.strokes += 1;
        }
        p
    }
    fn perturbation(&mut self, world: &World, _k: usize) -> Option<Planned> {
        let kind = self.inject?;
        if self.injected || self.strokes < self.inject_after {
            return None;
        }
        let red_c = Vec2::from(self.scene.zones[0].center);
        let greens = non_goal(&self.scene);
        let g = greens.iter().copied().min_by(|&a, &b| {
            (xy(world, a) - red_c)
                .length()
                .total_cmp(&(xy(world, b) - red_c).length())
        })?;
        let planned = match kind {
            SideEffectKind::WrongGoal => {
                // Just over the zone's near edge, so the red strokes that
                // follow push it no further than the zone's middle.
                let (start, end) = Self::stroke_to(world, g, red_c, 0.035);
                Planned {
                    primitive: Self::stroke(start, end),
                    injected: Some(kind),
                    why: format!("{} swept into the red zone", self.scene.objects[g].name),
                }
            }
            SideEffectKind::Disturbance => {
                let p = xy(world, g);
                let d = Vec2::new(if p.x < 0.5 { 1.0 } else { -1.0 }, 0.0);
                let start = p - d * (HALF + PUSH_BACKOFF as f32);
                let end = p + d * 0.08;
                Planned {
                    primitive: Self::stroke(start, end),
                    injected: Some(kind),
                    why: format!("stroke through the {}", self.scene.objects[g].name),
                }
            }
            _ => return None,
        };
        self.injected = true;
        Some(planned)
    }
    fn regular(&mut self, world: &World, _k: usize) -> Option<Planned> {
        if self.strokes >= self.max_strokes {
            return None;
        }
        let red_c = Vec2::from(self.scene.zones[0].center);
        let reds = with_role(&self.scene, Role::Goal(0));
        let mut todo: Vec<usize> = reds
            .iter()
            .copied()
            .filter(|&i| !in_zone(world, i, 0))
            .collect();
        todo.sort_by(|&a, &b| {
            (xy(world, b) - red_c)
                .length()
                .total_cmp(&(xy(world, a) - red_c).length())
                .then(a.cmp(&b))
        });
        todo.into_iter().find_map(|i| {
            let (start, end) = Self::stroke_to(world, i, red_c, 0.02);
            Self::clear(world, start, end, &reds).then(|| Planned {
                primitive: Self::stroke(start, end),
                injected: None,
                why: format!("{} towards the red zone", self.scene.objects[i].name),
            })
        })
    }
}
