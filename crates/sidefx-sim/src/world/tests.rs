use super::*;
use crate::kinematics::{IkConfig, downward};
use crate::scene::{Color, Role, block, cuboid};
use rapier3d::glamx::DVec3;

fn scene(objects: Vec<crate::scene::ObjectSpec>, tool: Tool) -> Scene {
    Scene {
        objects,
        zones: vec![],
        tool,
    }
}

fn run(world: &mut World, steps: usize) {
    let hold = world.hold_action();
    for _ in 0..steps {
        world.step(&hold);
    }
}

/// Drives the tip along a straight line at constant height, one IK solve per
/// control step.
fn move_tip(world: &mut World, from: DVec3, to: DVec3, yaw: f64, steps: usize, suction: bool) {
    let mut q = world.joints();
    for k in 0..=steps {
        let p = from + (to - from) * (k as f64 / steps as f64);
        q = world
            .arm
            .inverse(&downward(p, yaw), &q, &IkConfig::default())
            .expect("reachable");
        let mut a = [0.0; 7];
        a[..6].copy_from_slice(&q);
        a[6] = if suction { 1.0 } else { 0.0 };
        world.step(&a);
    }
}

#[test]
fn dropped_block_comes_to_rest_on_table() {
    let mut b = block("b", Color::Red, 0.5, 0.0, 0.3, Role::Distractor);
    b.position[2] = 0.15;
    let mut w = World::new(&scene(vec![b], Tool::Suction), WorldConfig::default());
    run(&mut w, 60);
    let p = w.object_pose(0);
    assert!(
        (p.translation.z - 0.02).abs() < 2e-3,
        "z = {}",
        p.translation.z
    );
    assert!(w.object_speed(0) < 1e-3);
    // upright: its z axis still vertical
    assert!((p.rotation * Vec3::Z).dot(Vec3::Z) > 0.999);
}

#[test]
fn untouched_stack_stands_for_ten_seconds() {
    let mut objs = Vec::new();
    for k in 0..3 {
        let mut b = cuboid(
            &format!("box{k}"),
            Color::Brown,
            [0.03, 0.03, 0.025],
            [0.45, -0.2],
            0.1 * k as f32,
            0.1,
            1.0,
            Role::Structure,
        );
        b.position[2] = 0.025 + 0.05 * k as f32;
        objs.push(b);
    }
    let mut w = World::new(&scene(objs.clone(), Tool::Suction), WorldConfig::default());
    // Contacts settle into the solver's allowed penetration (about 1 mm
    // each) in the first few steps; standing means no motion after that.
    run(&mut w, 15);
    let settled: Vec<_> = (0..3).map(|k| w.object_pose(k)).collect();
    run(&mut w, 300);
    for (k, o) in objs.iter().enumerate() {
        let p = w.object_pose(k);
        assert!((settled[k].translation - o.position()).length() < 4e-3);
        let moved = (p.translation - settled[k].translation).length();
        assert!(moved < 1e-3, "box {k} moved {moved} m");
        let tilt = (p.rotation * Vec3::Z).angle_between(Vec3::Z);
        assert!(tilt < 0.03, "box {k} tilted {tilt} rad");
    }
}

#[test]
fn a_push_moves_a_block() {
    let b = block("b", Color::Green, 0.5, 0.0, 0.0, Role::Distractor);
    let mut w = World::new(&scene(vec![b], Tool::Spatula), WorldConfig::default());
    let start = DVec3::new(0.38, 0.0, 0.25);
    let here = w.tip().translation;
    move_tip(&mut w, here, start, 0.0, 30, false);
    move_tip(&mut w, start, DVec3::new(0.38, 0.0, 0.005), 0.0, 20, false);
    move_tip(
        &mut w,
        DVec3::new(0.38, 0.0, 0.005),
        DVec3::new(0.6, 0.0, 0.005),
        0.0,
        60,
        false,
    );
    let c = w.step(&w.hold_action());
    let _ = c;
    w.settle(5e-3, 60);
    let p = w.object_pose(0).translation;
    // The blade face stops 3 mm before the tip x; the block's near face
    // rides on it, so the block ends up ahead of where the stroke stopped.
    assert!(p.x > 0.6, "block at x = {}", p.x);
    assert!(p.y.abs() < 0.02, "block drifted sideways to y = {}", p.y);
}

#[test]
fn tool_contacts_are_reported() {
    let b = block("b", Color::Green, 0.5, 0.0, 0.0, Role::Distractor);
    let mut w = World::new(&scene(vec![b], Tool::Spatula), WorldConfig::default());
    let start = DVec3::new(0.40, 0.0, 0.25);
    let here = w.tip().translation;
    move_tip(&mut w, here, start, 0.0, 30, false);
    move_tip(&mut w, start, DVec3::new(0.40, 0.0, 0.005), 0.0, 20, false);
    let mut seen = 0;
    let mut q = w.joints();
    for k in 0..=40 {
        let p = DVec3::new(0.40 + 0.15 * k as f64 / 40.0, 0.0, 0.005);
        q = w
            .arm
            .inverse(&downward(p, 0.0), &q, &IkConfig::default())
            .unwrap();
        let mut a = [0.0; 7];
        a[..6].copy_from_slice(&q);
        seen |= w.step(&a).tool;
    }
    assert_eq!(seen, 1);
}

#[test]
fn suction_lifts_and_releases() {
    let b = block("b", Color::Red, 0.5, 0.1, 0.0, Role::Goal(0));
    let mut w = World::new(&scene(vec![b], Tool::Suction), WorldConfig::default());
    let above = DVec3::new(0.5, 0.1, 0.2);
    let here = w.tip().translation;
    move_tip(&mut w, here, above, 0.0, 30, false);
    move_tip(&mut w, above, DVec3::new(0.5, 0.1, 0.041), 0.0, 30, false);
    move_tip(
        &mut w,
        DVec3::new(0.5, 0.1, 0.041),
        DVec3::new(0.5, 0.1, 0.041),
        0.0,
        2,
        true,
    );
    assert_eq!(w.held(), Some(0));
    move_tip(
        &mut w,
        DVec3::new(0.5, 0.1, 0.041),
        DVec3::new(0.5, -0.1, 0.15),
        0.0,
        45,
        true,
    );
    let p = w.object_pose(0).translation;
    assert!(
        (p - Vec3::new(0.5, -0.1, 0.129)).length() < 0.01,
        "held block at {p:?}"
    );
    move_tip(
        &mut w,
        DVec3::new(0.5, -0.1, 0.15),
        DVec3::new(0.5, -0.1, 0.15),
        0.0,
        2,
        false,
    );
    assert_eq!(w.held(), None);
    w.settle(5e-3, 90);
    let p = w.object_pose(0).translation;
    assert!(
        (p.z - 0.02).abs() < 3e-3 && (p.y + 0.1).abs() < 0.03,
        "dropped block at {p:?}"
    );
}

#[test]
fn a_fork_steps_exactly_as_the_original_and_apart_from_it() {
    let objects = vec![
        block("a", Color::Red, 0.5, 0.0, 0.3, Role::Distractor),
        block("b", Color::Blue, 0.5, 0.045, 0.0, Role::Distractor),
    ];
    let mut world = World::new(&scene(objects, Tool::Suction), WorldConfig::default());
    let from = DVec3::new(0.5, -0.12, 0.05);
    move_tip(&mut world, from + DVec3::Z * 0.2, from, 0.0, 10, false);
    let mut fork = world.fork();
    // The same sweep through both blocks, in the world and in its fork.
    let to = DVec3::new(0.5, 0.12, 0.05);
    move_tip(&mut world, from, to, 0.0, 20, false);
    move_tip(&mut fork, from, to, 0.0, 20, false);
    for i in 0..2 {
        assert_eq!(world.object_pose(i), fork.object_pose(i), "object {i}");
    }
    assert!(
        world.object_pose(0).translation.y > 0.02,
        "the sweep pushed a block"
    );
    // Stepping the fork leaves the original where it was.
    let before = world.object_pose(1);
    let mut other = world.fork();
    move_tip(&mut other, to, from, 0.0, 20, false);
    run(&mut world, 0);
    assert_eq!(world.object_pose(1), before);
}
