//! CPU cameras: a z-buffered, flat-shaded rasterizer of boxes.
//!
//! Written here rather than taken from a crate: every solid in the world is
//! a box, so a ~150-line triangle rasterizer over 12 triangles a box is all
//! it takes, it is deterministic to the bit across threads, and it renders
//! a 64×64 view in tens of microseconds (general software renderers bring
//! pipelines, shaders and dependencies this does not need).

use crate::world::{Solid, World};
use rapier3d::glamx::{Quat, Vec3};
use sidefx_dataset::image::RgbImage;

/// How a camera maps the world to the image plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Projection {
    /// Parallel rays; `half_height` metres of the world span half the image height.
    Orthographic { half_height: f32 },
    /// A pinhole with this vertical field of view (radians).
    Perspective { fovy: f32 },
}

/// A camera looking from `eye` at `target`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    pub up: Vec3,
    pub projection: Projection,
    pub width: u32,
    pub height: u32,
    /// Supersampling factor per axis (1 = none).
    pub supersample: u32,
}

pub const BACKGROUND: [u8; 3] = [28, 30, 34];
const TABLE_RGB: [u8; 3] = [72, 72, 78];
/// Zones are drawn a shade darker than blocks of their colour.
const ZONE_SHADE: f32 = 0.72;

impl Camera {
    /// Straight down over the workspace, near-orthographic like Ravens'
    /// oracle camera; image up = world +x (away from the robot).
    pub fn top(width: u32, height: u32) -> Camera {
        Camera {
            eye: Vec3::new(0.5, 0.0, 1.5),
            target: Vec3::new(0.5, 0.0, 0.0),
            up: Vec3::X,
            projection: Projection::Orthographic { half_height: 0.36 },
            width,
            height,
            supersample: 2,
        }
    }

    /// Ravens' front camera: across the table towards the robot, 45° down.
    pub fn front(width: u32, height: u32) -> Camera {
        Camera {
            eye: Vec3::new(1.05, 0.0, 0.62),
            target: Vec3::new(0.45, 0.0, 0.0),
            up: Vec3::Z,
            projection: Projection::Perspective {
                fovy: 56f32.to_radians(),
            },
            width,
            height,
            supersample: 2,
        }
    }

    fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let f = (self.target - self.eye).normalize();
        let r = f.cross(self.up).normalize();
        let u = r.cross(f);
        (r, u, f)
    }
}

/// A reusable renderer (keeps its buffers between frames).
pub struct Renderer {
    camera: Camera,
    depth: Vec<f32>,
    color: Vec<[f32; 3]>,
    solids: Vec<Solid>,
}

struct View {
    r: Vec3,
    u: Vec3,
    f: Vec3,
    eye: Vec3,
    w: f32,
    h: f32,
    scale: f32,
    perspective: bool,
}

impl View {
    /// Screen x, y and a depth key that grows towards the camera and is
    /// linear in screen space (1/z for a pinhole, −z for parallel rays).
    fn project(&self, p: Vec3) -> Option<[f32; 3]> {
        let d = p - self.eye;
        let (x, y, z) = (d.dot(self.r), d.dot(self.u), d.dot(self.f));
        if self.perspective {
            if z < 0.05 {
                return None;
            }
            Some([
                self.w * 0.5 + x / z * self.scale,
                self.h * 0.5 - y / z * self.scale,
                1.0 / z,
            ])
        } else {
            Some([
                self.w * 0.5 + x * self.scale,
                self.h * 0.5 - y * self.scale,
                -z,
            ])
        }
    }

    fn facing(&self, n: Vec3, center: Vec3) -> bool {
        if self.perspective {
            n.dot(self.eye - center) > 0.0
        } else {
            n.dot(-self.f) > 0.0
        }
    }
}

const LIGHT: Vec3 = Vec3::new(0.35, 0.25, 0.9);
/// Box faces: outward normal axis and sign.
const FACES: [(usize, f32); 6] = [
    (0, 1.0),
    (0, -1.0),
    (1, 1.0),
    (1, -1.0),
    (2, 1.0),
    (2, -1.0),
];

impl Renderer {
    pub fn new(mut camera: Camera) -> Renderer {
        camera.supersample = camera.supersample.max(1);
        let ss = camera.supersample as usize;
        let n = camera.width as usize * ss * camera.height as usize * ss;
        Renderer {
            camera,
            depth: vec![f32::NEG_INFINITY; n],
            color: vec![[0.0; 3]; n],
            solids: Vec::new(),
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Draws the world as the camera sees it.
    pub fn render(&mut self, world: &World) -> RgbImage {
        let mut solids = std::mem::take(&mut self.solids);
        world.solids(&mut solids);
        // Table and zones first: flat boxes just under and over z = 0.
        solids.push(Solid {
            rotation: Quat::IDENTITY,
            translation: Vec3::new(0.5, 0.0, -0.005),
            half_extents: Vec3::new(0.36, 0.6, 0.005),
            rgb: TABLE_RGB,
        });
        for z in &world.scene.zones {
            let c = z.color.rgb().map(|v| (v as f32 * ZONE_SHADE) as u8);
            solids.push(Solid {
                rotation: Quat::from_rotation_z(z.yaw),
                translation: Vec3::new(z.center[0], z.center[1], 0.0005),
                half_extents: Vec3::new(z.half_size[0], z.half_size[1], 0.0005),
                rgb: c,
            });
        }
        let img = self.draw(&solids);
        self.solids = solids;
        img
    }

    /// Draws a list of boxes.
    pub fn draw(&mut self, solids: &[Solid]) -> RgbImage {
        let cam = self.camera;
        let ss = cam.supersample;
        let (w, h) = (cam.width * ss, cam.height * ss);
        self.depth.fill(f32::NEG_INFINITY);
        let bg = BACKGROUND.map(|v| v as f32);
        self.color.fill(bg);
        let (r, u, f) = cam.basis();
        let (scale, perspective) = match cam.projection {
            Projection::Orthographic { half_height } => (h as f32 * 0.5 / half_height, false),
            Projection::Perspective { fovy } => (h as f32 * 0.5 / (fovy * 0.5).tan(), true),
        };
        let view = View {
            r,
            u,
            f,
            eye: cam.eye,
            w: w as f32,
            h: h as f32,
            scale,
            perspective,
        };
        let light = LIGHT.normalize();
        for s in solids {
            let axes = [
                s.rotation * Vec3::X,
                s.rotation * Vec3::Y,
                s.rotation * Vec3::Z,
            ];
            let he = s.half_extents;
            let ext = [axes[0] * he.x, axes[1] * he.y, axes[2] * he.z];
            for &(axis, sign) in &FACES {
                let n = axes[axis] * sign;
                let center = s.translation + ext[axis] * sign;
                if !view.facing(n, center) {
                    continue;
                }
                let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                let corners = [
                    center - ext[a] - ext[b],
                    center + ext[a] - ext[b],
                    center + ext[a] + ext[b],
                    center - ext[a] + ext[b],
                ];
                let shade = 0.38 + 0.62 * n.dot(light).max(0.0);
                let rgb = s.rgb.map(|v| v as f32 * shade);
                let mut p = [[0.0; 3]; 4];
                let mut ok = true;
                for (k, c) in corners.iter().enumerate() {
                    match view.project(*c) {
                        Some(q) => p[k] = q,
                        None => ok = false,
                    }
                }
                if ok {
                    self.triangle(&p[0], &p[1], &p[2], rgb, w, h);
                    self.triangle(&p[0], &p[2], &p[3], rgb, w, h);
                }
            }
        }
        self.resolve(ss)
    }

    fn triangle(
        &mut self,
        a: &[f32; 3],
        b: &[f32; 3],
        c: &[f32; 3],
        rgb: [f32; 3],
        w: u32,
        h: u32,
    ) {
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if area.abs() < 1e-9 {
            return;
        }
        let x0 = a[0].min(b[0]).min(c[0]).floor().max(0.0) as u32;
        let x1 = (a[0].max(b[0]).max(c[0]).ceil() as i64).clamp(0, w as i64) as u32;
        let y0 = a[1].min(b[1]).min(c[1]).floor().max(0.0) as u32;
        let y1 = (a[1].max(b[1]).max(c[1]).ceil() as i64).clamp(0, h as i64) as u32;
        let inv = 1.0 / area;
        for y in y0..y1 {
            let py = y as f32 + 0.5;
            for x in x0..x1 {
                let px = x as f32 + 0.5;
                let w0 = ((b[0] - px) * (c[1] - py) - (b[1] - py) * (c[0] - px)) * inv;
                let w1 = ((c[0] - px) * (a[1] - py) - (c[1] - py) * (a[0] - px)) * inv;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let d = w0 * a[2] + w1 * b[2] + w2 * c[2];
                let i = (y * w + x) as usize;
                if d > self.depth[i] {
                    self.depth[i] = d;
                    self.color[i] = rgb;
                }
            }
        }
    }

    /// Averages supersamples into the output image.
    fn resolve(&self, ss: u32) -> RgbImage {
        let cam = &self.camera;
        let mut img = RgbImage::new(cam.width, cam.height);
        let w = cam.width * ss;
        let norm = 1.0 / (ss * ss) as f32;
        for y in 0..cam.height {
            for x in 0..cam.width {
                let mut acc = [0.0f32; 3];
                for sy in 0..ss {
                    for sx in 0..ss {
                        let c = self.color[((y * ss + sy) * w + x * ss + sx) as usize];
                        for k in 0..3 {
                            acc[k] += c[k];
                        }
                    }
                }
                img.put(
                    x,
                    y,
                    acc.map(|v| (v * norm).round().clamp(0.0, 255.0) as u8),
                );
            }
        }
        img
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box(at: Vec3, rgb: [u8; 3]) -> Solid {
        Solid {
            rotation: Quat::IDENTITY,
            translation: at,
            half_extents: Vec3::splat(0.05),
            rgb,
        }
    }

    #[test]
    fn top_view_puts_a_box_where_it_is() {
        let mut r = Renderer::new(Camera::top(64, 64));
        // +x is image up, +y is image left (right-handed, looking down)
        let img = r.draw(&[unit_box(Vec3::new(0.7, 0.2, 0.05), [255, 0, 0])]);
        let scale = 32.0 / 0.36;
        let col = (32.0 - 0.2 * scale) as u32;
        let row = (32.0 - 0.2 * scale) as u32;
        let px = img.get(col, row);
        assert!(px[0] > 200 && px[1] < 20, "pixel at box: {px:?}");
        assert_eq!(img.get(60, 60), BACKGROUND);
    }

    #[test]
    fn nearer_box_hides_farther_one() {
        let mut r = Renderer::new(Camera::top(32, 32));
        let img = r.draw(&[
            unit_box(Vec3::new(0.5, 0.0, 0.05), [0, 0, 255]),
            unit_box(Vec3::new(0.5, 0.0, 0.2), [0, 255, 0]),
        ]);
        let px = img.get(16, 16);
        assert!(px[1] > 150 && px[2] == 0, "{px:?}");
        // order does not matter
        let img2 = r.draw(&[
            unit_box(Vec3::new(0.5, 0.0, 0.2), [0, 255, 0]),
            unit_box(Vec3::new(0.5, 0.0, 0.05), [0, 0, 255]),
        ]);
        assert_eq!(img, img2);
    }

    #[test]
    fn front_view_shows_a_box_on_the_table_centre() {
        let mut r = Renderer::new(Camera::front(64, 64));
        let img = r.draw(&[unit_box(Vec3::new(0.45, 0.0, 0.05), [255, 255, 0])]);
        let px = img.get(32, 32);
        assert!(px[0] > 100 && px[1] > 100 && px[2] < 20, "{px:?}");
    }
}
