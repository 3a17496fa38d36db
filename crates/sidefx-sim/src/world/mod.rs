//! The physics world: table, objects, and the UR5 whose links are kinematic
//! colliders driven by joint-space position control, so the arm itself can
//! hit things.
//!
//! One control step (1/control_hz) runs `physics_hz / control_hz` physics
//! steps; the joints move linearly from where they are to the commanded
//! targets across those steps, limited by a joint speed. Contacts are read
//! after every physics step so a brief touch is never missed.

use crate::kinematics::{self, DOF, HOME, Joints, Ur5};
use crate::scene::{Scene, Tool};
use rapier3d::glamx::{DAffine3, DQuat, Quat, Vec3};
use rapier3d::prelude::*;

/// Physics and control rates and solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldConfig {
    pub physics_hz: u32,
    pub control_hz: u32,
    pub solver_iterations: usize,
    /// Joint speed limit of the position controller (rad/s).
    pub max_joint_speed: f64,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            physics_hz: 240,
            control_hz: 30,
            solver_iterations: 4,
            max_joint_speed: 3.0,
        }
    }
}

impl WorldConfig {
    /// Physics steps per control step.
    pub fn substeps(&self) -> u32 {
        (self.physics_hz / self.control_hz.max(1)).max(1)
    }

    /// The physics step, chosen so a control step lasts exactly
    /// 1/control_hz even when the rates do not divide.
    pub fn dt(&self) -> f32 {
        1.0 / (self.control_hz.max(1) * self.substeps()) as f32
    }
}

/// Most objects a scene may hold (contacts are kept as 64-bit masks).
pub const MAX_OBJECTS: usize = 64;

/// What a collider belongs to (stored in its `user_data`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Entity {
    Ground,
    /// Arm link 1..=6 (6 = the flange body, without its tool).
    Link(usize),
    /// The suction cup or the spatula.
    Tool,
    Object(usize),
}

impl Entity {
    fn encode(self) -> u128 {
        match self {
            Entity::Ground => 0,
            Entity::Link(i) => 1_000 + i as u128,
            Entity::Tool => 2_000,
            Entity::Object(i) => 10_000 + i as u128,
        }
    }

    fn decode(v: u128) -> Entity {
        match v {
            0 => Entity::Ground,
            1_000..=1_999 => Entity::Link((v - 1_000) as usize),
            2_000 => Entity::Tool,
            10_000.. => Entity::Object((v - 10_000) as usize),
            // Nothing else is ever stored; treat strays as scenery.
            _ => Entity::Ground,
        }
    }
}

/// Contacts seen during one control step, as bit masks over objects
/// (scenes hold at most 64 objects).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepContacts {
    /// Objects touched by the tool.
    pub tool: u64,
    /// Objects touched by an arm link other than the tool.
    pub links: u64,
    /// Object–object contact pairs (i < j).
    pub pairs: Vec<(u8, u8)>,
}

impl StepContacts {
    fn add_pair(&mut self, a: usize, b: usize) {
        let p = (a.min(b) as u8, a.max(b) as u8);
        if !self.pairs.contains(&p) {
            self.pairs.push(p);
        }
    }
}

/// A box to draw: pose, half extents, colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solid {
    pub rotation: Quat,
    pub translation: Vec3,
    pub half_extents: Vec3,
    pub rgb: [u8; 3],
}

pub const ARM_RGB: [u8; 3] = [150, 155, 165];
pub const TOOL_RGB: [u8; 3] = [70, 72, 78];

/// A running simulation.
pub struct World {
    pub config: WorldConfig,
    pub arm: Ur5,
    pub scene: Scene,
    phys: PhysicsWorld,
    objects: Vec<RigidBodyHandle>,
    /// Kinematic bodies of the arm, one per joint (index i = after joint i+1).
    links: Vec<RigidBodyHandle>,
    /// Collider boxes of the arm and tool, in their body frames, for drawing.
    link_shapes: Vec<(usize, Pose, Vec3, [u8; 3])>,
    q: Joints,
    suction_on: bool,
    held: Option<(usize, ImpulseJointHandle)>,
    steps: u64,
}

fn pose_of(t: &DAffine3) -> Pose {
    let r = DQuat::from_mat3(&t.matrix3);
    Pose::from_parts(
        Vec3::new(
            t.translation.x as f32,
            t.translation.y as f32,
            t.translation.z as f32,
        ),
        Quat::from_xyzw(r.x as f32, r.y as f32, r.z as f32, r.w as f32).normalize(),
    )
}

/// Suction cup half width and the spatula blade (half extents in the flange
/// frame: along tool x = push direction, tool y = blade width, tool z = down).
const CUP_HALF: f32 = 0.01;
const BLADE_HALF: [f32; 3] = [0.003, 0.05, 0.02];

impl World {
    /// Builds the world.
    ///
    /// # Panics
    /// If the scene holds more than [`MAX_OBJECTS`] objects.
    pub fn new(scene: &Scene, config: WorldConfig) -> World {
        assert!(
            scene.objects.len() <= MAX_OBJECTS,
            "a scene holds at most {MAX_OBJECTS} objects, this one {}",
            scene.objects.len()
        );
        let mut phys = PhysicsWorld::new();
        phys.gravity = Vector::new(0.0, 0.0, -9.8);
        phys.integration_parameters.dt = config.dt();
        phys.integration_parameters.num_solver_iterations = config.solver_iterations;

        // Table: a fixed slab whose top is z = 0.
        phys.insert(
            RigidBodyBuilder::fixed().translation(Vector::new(0.5, 0.0, -0.05)),
            ColliderBuilder::cuboid(1.0, 1.0, 0.05)
                .friction(1.0)
                .user_data(Entity::Ground.encode()),
        );

        let mut objects = Vec::new();
        for (i, o) in scene.objects.iter().enumerate() {
            let h = o.half_extents;
            let (body, _) = phys.insert(
                RigidBodyBuilder::dynamic()
                    .pose(Pose::from_parts(o.position(), o.rotation()))
                    .ccd_enabled(false),
                ColliderBuilder::cuboid(h[0], h[1], h[2])
                    .mass(o.mass)
                    .friction(o.friction)
                    .restitution(0.0)
                    .user_data(Entity::Object(i).encode()),
            );
            objects.push(body);
        }

        let arm = Ur5::default();
        let frames = arm.frames(&HOME);
        let mut links = Vec::new();
        let mut link_shapes = Vec::new();
        let radii = [0.06_f32, 0.045, 0.035, 0.035, 0.035, 0.035];
        for i in 0..DOF {
            let body_pose = pose_of(&frames[i + 1]);
            let handle =
                phys.insert_body(RigidBodyBuilder::kinematic_position_based().pose(body_pose));
            // The segment from the previous joint origin is fixed in this
            // joint's frame (DH geometry), so the box never slides on the body.
            let prev = frames[i + 1]
                .inverse()
                .transform_point3(frames[i].translation);
            let prev = Vec3::new(prev.x as f32, prev.y as f32, prev.z as f32);
            let len = prev.length();
            let local = Pose::from_parts(prev * 0.5, Quat::from_rotation_arc(Vec3::Z, prev / len));
            let half = Vec3::new(radii[i], radii[i], len * 0.5 + radii[i] * 0.5);
            let collider = ColliderBuilder::cuboid(half.x, half.y, half.z)
                .position(local)
                .user_data(Entity::Link(i + 1).encode());
            phys.insert_collider(collider, Some(handle));
            link_shapes.push((i, local, half, ARM_RGB));
            links.push(handle);
        }

        // Tool colliders on the flange body, tool z pointing away from the flange.
        let flange = links[DOF - 1];
        let off = arm.tip_offset as f32;
        let mut tool_box = |half: Vec3, center_z: f32, phys: &mut PhysicsWorld| {
            let local = Pose::from_translation(Vec3::new(0.0, 0.0, center_z));
            phys.insert_collider(
                ColliderBuilder::cuboid(half.x, half.y, half.z)
                    .position(local)
                    .friction(0.5)
                    .user_data(Entity::Tool.encode()),
                Some(flange),
            );
            link_shapes.push((DOF - 1, local, half, TOOL_RGB));
        };
        match scene.tool {
            Tool::Suction => tool_box(
                Vec3::new(CUP_HALF, CUP_HALF, off * 0.5),
                off * 0.5,
                &mut phys,
            ),
            Tool::Spatula => {
                let shaft = off - 2.0 * BLADE_HALF[2];
                tool_box(Vec3::new(0.008, 0.008, shaft * 0.5), shaft * 0.5, &mut phys);
                tool_box(Vec3::from(BLADE_HALF), off - BLADE_HALF[2], &mut phys);
            }
        }

        World {
            config,
            arm,
            scene: scene.clone(),
            phys,
            objects,
            links,
            link_shapes,
            q: HOME,
            suction_on: false,
            held: None,
            steps: 0,
        }
    }

    pub fn joints(&self) -> Joints {
        self.q
    }

    pub fn suction_on(&self) -> bool {
        self.suction_on
    }

    /// The object held by suction, if any.
    pub fn held(&self) -> Option<usize> {
        self.held.map(|h| h.0)
    }

    /// Physics steps taken so far.
    pub fn physics_steps(&self) -> u64 {
        self.steps
    }

    /// Robot state: 6 joint angles and the tool state (1 = suction holding or on).
    pub fn state(&self) -> [f32; 7] {
        let mut s = [0.0; 7];
        for (v, q) in s.iter_mut().zip(&self.q) {
            *v = *q as f32;
        }
        s[6] = if self.suction_on { 1.0 } else { 0.0 };
        s
    }

    pub fn object_pose(&self, i: usize) -> Pose {
        *self.phys.bodies[self.objects[i]].position()
    }

    pub fn object_speed(&self, i: usize) -> f32 {
        let b = &self.phys.bodies[self.objects[i]];
        b.linvel().length()
    }

    pub fn object_count(&self) -> usize {
        self.objects.len()
    }

    /// Moves object `i` by `offset` (metres), as it is, waking it: for
    /// asking how much an outcome depends on a pose known only to within a
    /// camera pixel.
    pub fn nudge_object(&mut self, i: usize, offset: Vec3) {
        let b = &mut self.phys.bodies[self.objects[i]];
        let t = b.translation() + offset;
        b.set_translation(t, true);
    }

    /// The tip frame at the current joints.
    pub fn tip(&self) -> DAffine3 {
        self.arm.tip(&self.q)
    }

    /// Runs one control step towards `action` (6 joint targets + tool command).
    pub fn step(&mut self, action: &[f64; 7]) -> StepContacts {
        let on = action[6] > 0.5;
        if on && !self.suction_on {
            self.suction_on = true;
        } else if !on && self.suction_on {
            self.suction_on = false;
            self.release();
        }
        if self.suction_on && self.held.is_none() && self.scene.tool == Tool::Suction {
            self.try_grasp();
        }

        let n = self.config.substeps();
        let max_delta = self.config.max_joint_speed / self.config.control_hz as f64;
        let q0 = self.q;
        let mut target = q0;
        for i in 0..DOF {
            let want = kinematics::clamp_joint(i, action[i]);
            target[i] = q0[i] + (want - q0[i]).clamp(-max_delta, max_delta);
        }
        self.wake_near_arm(&target);
        let mut contacts = StepContacts::default();
        for k in 1..=n {
            let t = k as f64 / n as f64;
            for i in 0..DOF {
                self.q[i] = q0[i] + (target[i] - q0[i]) * t;
            }
            let frames = self.arm.frames(&self.q);
            for (i, link) in self.links.iter().enumerate() {
                self.phys.bodies[*link].set_next_kinematic_position(pose_of(&frames[i + 1]));
            }
            self.phys.step();
            self.steps += 1;
            self.read_contacts(&mut contacts);
        }
        contacts
    }

    /// Rapier does not wake a sleeping body that a kinematic body moves
    /// into, so objects near where the arm will be are woken first.
    fn wake_near_arm(&mut self, target: &Joints) {
        const MARGIN: f32 = 0.08;
        let frames = self.arm.frames(target);
        let mut near = Vec::new();
        for (i, &body) in self.objects.iter().enumerate() {
            let b = &self.phys.bodies[body];
            if !b.is_sleeping() {
                continue;
            }
            let c = b.translation();
            let r = Vec3::from(self.scene.objects[i].half_extents).length();
            let close = self.link_shapes.iter().any(|(link, local, half, _)| {
                let p = pose_of(&frames[link + 1]) * *local;
                (p.translation - c).length() < half.length() + r + MARGIN
            });
            if close {
                near.push(body);
            }
        }
        for body in near {
            self.phys.wake_up(body, true);
        }
    }

    fn read_contacts(&self, out: &mut StepContacts) {
        for pair in self.phys.narrow_phase.contact_pairs() {
            if !pair.has_any_active_contact() {
                continue;
            }
            let a = Entity::decode(self.phys.colliders[pair.collider1].user_data);
            let b = Entity::decode(self.phys.colliders[pair.collider2].user_data);
            match (a, b) {
                (Entity::Object(i), Entity::Object(j)) => out.add_pair(i, j),
                (Entity::Tool, Entity::Object(i)) | (Entity::Object(i), Entity::Tool) => {
                    out.tool |= 1 << i
                }
                (Entity::Link(_), Entity::Object(i)) | (Entity::Object(i), Entity::Link(_)) => {
                    out.links |= 1 << i
                }
                _ => {}
            }
        }
    }

    /// Makes a fixed joint to the object under the cup: its top face within
    /// 5 mm below the tip and the tip over the face.
    fn try_grasp(&mut self) {
        let tip = self.tip().translation;
        let tip = Vec3::new(tip.x as f32, tip.y as f32, tip.z as f32);
        let mut best: Option<(usize, f32)> = None;
        for i in 0..self.objects.len() {
            let pose = self.object_pose(i);
            let h = Vec3::from(self.scene.objects[i].half_extents);
            let local = pose.inverse_transform_point(tip);
            let over = local.x.abs() <= h.x + 0.002 && local.y.abs() <= h.y + 0.002;
            let gap = local.z - h.z;
            if over && (-0.004..=0.005).contains(&gap) && best.is_none_or(|b| gap < b.1) {
                best = Some((i, gap));
            }
        }
        let Some((i, _)) = best else { return };
        let flange = self.links[DOF - 1];
        let fpose = *self.phys.bodies[flange].position();
        let opose = self.object_pose(i);
        let rel = fpose.inverse() * opose;
        let joint = FixedJointBuilder::new()
            .local_frame1(rel)
            .local_frame2(Pose::IDENTITY)
            .contacts_enabled(false)
            .build();
        let h = self
            .phys
            .insert_impulse_joint(flange, self.objects[i], joint);
        self.held = Some((i, h));
    }

    fn release(&mut self) {
        if let Some((i, h)) = self.held.take() {
            self.phys.remove_impulse_joint(h);
            self.phys.wake_up(self.objects[i], true);
        }
    }

    /// Steps with the arm still until every object is slower than
    /// `speed` (m/s) or `max_steps` control steps have passed. Returns the
    /// control steps taken.
    pub fn settle(&mut self, speed: f32, max_steps: usize) -> usize {
        let hold = self.hold_action();
        for n in 0..max_steps {
            if (0..self.objects.len()).all(|i| self.object_speed(i) < speed) {
                return n;
            }
            self.step(&hold);
        }
        max_steps
    }

    /// An independent copy of the world as it is now: the same bodies,
    /// contacts, joints and solver warm starts, so stepping the copy with
    /// an action gives what stepping this world with it would. Candidate
    /// chunks are judged on copies; the pipelines hold only scratch space
    /// and start empty.
    pub fn fork(&self) -> World {
        let p = &self.phys;
        World {
            config: self.config,
            arm: self.arm,
            scene: self.scene.clone(),
            phys: PhysicsWorld {
                gravity: p.gravity,
                integration_parameters: p.integration_parameters,
                physics_pipeline: PhysicsPipeline::new(),
                collision_pipeline: CollisionPipeline::new(),
                islands: p.islands.clone(),
                broad_phase: p.broad_phase.clone(),
                narrow_phase: p.narrow_phase.clone(),
                bodies: p.bodies.clone(),
                colliders: p.colliders.clone(),
                impulse_joints: p.impulse_joints.clone(),
                multibody_joints: p.multibody_joints.clone(),
                soft_bodies: p.soft_bodies.clone(),
                ccd_solver: CCDSolver::new(),
            },
            objects: self.objects.clone(),
            links: self.links.clone(),
            link_shapes: self.link_shapes.clone(),
            q: self.q,
            suction_on: self.suction_on,
            held: self.held,
            steps: self.steps,
        }
    }

    /// The action that keeps the arm where it is.
    pub fn hold_action(&self) -> [f64; 7] {
        let mut a = [0.0; 7];
        a[..DOF].copy_from_slice(&self.q);
        a[6] = if self.suction_on { 1.0 } else { 0.0 };
        a
    }

    /// Every box to draw: objects, then arm links and tool.
    pub fn solids(&self, out: &mut Vec<Solid>) {
        out.clear();
        for (i, o) in self.scene.objects.iter().enumerate() {
            let p = self.object_pose(i);
            out.push(Solid {
                rotation: p.rotation,
                translation: p.translation,
                half_extents: Vec3::from(o.half_extents),
                rgb: o.color.rgb(),
            });
        }
        for (link, local, half, rgb) in &self.link_shapes {
            let body = self.phys.bodies[self.links[*link]].position();
            let p = *body * *local;
            out.push(Solid {
                rotation: p.rotation,
                translation: p.translation,
                half_extents: *half,
                rgb: *rgb,
            });
        }
    }
}

#[cfg(test)]
mod tests;
