//! What a task puts on the table: coloured blocks and boxes, flat goal zones,
//! and the tool the arm carries. Plain data; [`crate::world::World`] builds
//! the physics from it.

use rapier3d::glamx::{Quat, Vec3};
use serde::Serialize;

/// Ravens' palette (RGB).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Color {
    Red,
    Green,
    Yellow,
    Blue,
    Purple,
    Orange,
    Brown,
    Gray,
}

impl Color {
    pub const ALL: [Color; 8] = [
        Color::Red,
        Color::Green,
        Color::Yellow,
        Color::Blue,
        Color::Purple,
        Color::Orange,
        Color::Brown,
        Color::Gray,
    ];

    pub fn rgb(self) -> [u8; 3] {
        match self {
            Color::Blue => [78, 121, 167],
            Color::Red => [255, 87, 89],
            Color::Green => [89, 169, 79],
            Color::Orange => [242, 142, 43],
            Color::Yellow => [237, 201, 72],
            Color::Purple => [176, 122, 161],
            Color::Brown => [156, 117, 95],
            Color::Gray => [186, 176, 172],
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Color::Red => "red",
            Color::Green => "green",
            Color::Yellow => "yellow",
            Color::Blue => "blue",
            Color::Purple => "purple",
            Color::Orange => "orange",
            Color::Brown => "brown",
            Color::Gray => "gray",
        }
    }
}

/// What an object is for, as the task defines it. The labeler reads roles,
/// never the injector's intent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "role", content = "subtask")]
pub enum Role {
    /// Belongs in the goal zone of this subtask.
    Goal(usize),
    /// Task-irrelevant: should not move.
    Distractor,
    /// Part of a standing structure (a stack): should not move or tip.
    Structure,
}

/// A rigid cuboid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectSpec {
    pub name: String,
    pub color: Color,
    pub half_extents: [f32; 3],
    pub position: [f32; 3],
    pub yaw: f32,
    pub mass: f32,
    pub friction: f32,
    pub role: Role,
}

impl ObjectSpec {
    pub fn rotation(&self) -> Quat {
        Quat::from_rotation_z(self.yaw)
    }

    pub fn position(&self) -> Vec3 {
        Vec3::from(self.position)
    }
}

/// A flat coloured target area on the table (visual only, as in Ravens).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ZoneSpec {
    pub name: String,
    pub color: Color,
    pub center: [f32; 2],
    pub yaw: f32,
    pub half_size: [f32; 2],
}

impl ZoneSpec {
    /// Whether a world point lies over the zone (Ravens ignores height below 0.3 m).
    pub fn contains(&self, p: Vec3) -> bool {
        self.covers(p) && p.z < 0.3
    }

    /// Whether a world point lies over the zone's footprint, at any height.
    pub fn covers(&self, p: Vec3) -> bool {
        let (s, c) = (-self.yaw).sin_cos();
        let dx = p.x - self.center[0];
        let dy = p.y - self.center[1];
        let lx = c * dx - s * dy;
        let ly = s * dx + c * dy;
        lx.abs() <= self.half_size[0] && ly.abs() <= self.half_size[1]
    }
}

/// The tool on the flange.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Tool {
    Suction,
    Spatula,
}

/// Everything a task lays out.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scene {
    pub objects: Vec<ObjectSpec>,
    pub zones: Vec<ZoneSpec>,
    pub tool: Tool,
}

impl Scene {
    pub fn zone(&self, color: Color) -> Option<&ZoneSpec> {
        self.zones.iter().find(|z| z.color == color)
    }
}

/// Ravens' stacking block: 4 cm, 10 g, friction 1.
pub fn block(name: &str, color: Color, x: f32, y: f32, yaw: f32, role: Role) -> ObjectSpec {
    cuboid(name, color, [0.02; 3], [x, y], yaw, 0.01, 1.0, role)
}

#[allow(clippy::too_many_arguments)]
pub fn cuboid(
    name: &str,
    color: Color,
    half_extents: [f32; 3],
    xy: [f32; 2],
    yaw: f32,
    mass: f32,
    friction: f32,
    role: Role,
) -> ObjectSpec {
    ObjectSpec {
        name: name.to_string(),
        color,
        half_extents,
        position: [xy[0], xy[1], half_extents[2]],
        yaw,
        mass,
        friction,
        role,
    }
}
