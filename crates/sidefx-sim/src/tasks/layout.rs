//! Random layouts without overlaps, and free places found at run time.

use crate::scene::{Color, ZoneSpec};
use crate::world::World;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Vec2;

/// Places points in rectangles, keeping each at a minimum distance from
/// those already placed (rejection sampling with a bounded number of tries).
pub struct Sampler<'r> {
    pub rng: &'r mut ChaCha8Rng,
    placed: Vec<(Vec2, f32)>,
}

impl<'r> Sampler<'r> {
    pub fn new(rng: &'r mut ChaCha8Rng) -> Self {
        Sampler {
            rng,
            placed: Vec::new(),
        }
    }

    /// Keeps `p` clear of later points by `radius`.
    pub fn reserve(&mut self, p: Vec2, radius: f32) {
        self.placed.push((p, radius));
    }

    /// A point in [x0,x1]×[y0,y1] at least `radius` (plus the others' radii)
    /// from every reserved point; the least crowded try if none fits.
    pub fn point(&mut self, x: (f32, f32), y: (f32, f32), radius: f32) -> Vec2 {
        let mut best = (Vec2::new(x.0, y.0), f32::NEG_INFINITY);
        for _ in 0..200 {
            let p = Vec2::new(
                self.rng.random_range(x.0..=x.1),
                self.rng.random_range(y.0..=y.1),
            );
            let clearance = self
                .placed
                .iter()
                .map(|(q, r)| (p - *q).length() - r - radius)
                .fold(f32::INFINITY, f32::min);
            if clearance >= 0.0 {
                best = (p, clearance);
                break;
            }
            if clearance > best.1 {
                best = (p, clearance);
            }
        }
        self.reserve(best.0, radius);
        best.0
    }

    pub fn yaw(&mut self) -> f32 {
        self.rng
            .random_range(-std::f32::consts::FRAC_PI_4..=std::f32::consts::FRAC_PI_4)
    }

    pub fn sign(&mut self) -> f32 {
        if self.rng.random_bool(0.5) { 1.0 } else { -1.0 }
    }

    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        self.rng.random_range(lo..=hi)
    }
}

/// A square zone.
pub fn zone(name: &str, color: Color, center: Vec2, half: f32) -> ZoneSpec {
    ZoneSpec {
        name: name.into(),
        color,
        center: [center.x, center.y],
        yaw: 0.0,
        half_size: [half, half],
    }
}

/// Distance from `p` to the nearest object centre, ignoring `skip`.
pub fn clearance(world: &World, p: Vec2, skip: Option<usize>) -> f32 {
    (0..world.object_count())
        .filter(|i| Some(*i) != skip)
        .map(|i| {
            let t = world.object_pose(i).translation;
            (Vec2::new(t.x, t.y) - p).length()
        })
        .fold(f32::INFINITY, f32::min)
}

/// Slot offsets inside a zone, as fractions of its half size.
const SLOTS: [(f32, f32); 5] = [
    (-0.45, -0.45),
    (0.45, 0.45),
    (-0.45, 0.45),
    (0.45, -0.45),
    (0.0, 0.0),
];

/// A place inside zone `z` at least `spacing` from every object but `skip`.
pub fn free_slot(world: &World, z: usize, spacing: f32, skip: Option<usize>) -> Option<Vec2> {
    let zone = &world.scene.zones[z];
    SLOTS
        .iter()
        .map(|(fx, fy)| {
            Vec2::new(
                zone.center[0] + fx * zone.half_size[0],
                zone.center[1] + fy * zone.half_size[1],
            )
        })
        .find(|p| clearance(world, *p, skip) >= spacing)
}

/// A place on the table, outside every zone, at least `spacing` from every
/// object but `skip`.
pub fn free_spot(
    world: &World,
    rng: &mut ChaCha8Rng,
    spacing: f32,
    skip: Option<usize>,
) -> Option<Vec2> {
    for _ in 0..300 {
        let p = Vec2::new(rng.random_range(0.32..=0.68), rng.random_range(-0.3..=0.3));
        let outside = world.scene.zones.iter().all(|z| {
            (p.x - z.center[0]).abs() > z.half_size[0] + spacing * 0.5
                || (p.y - z.center[1]).abs() > z.half_size[1] + spacing * 0.5
        });
        if outside && clearance(world, p, skip) >= spacing {
            return Some(p);
        }
    }
    None
}
