//! Episodes end to end: clean oracles label nothing, forced contacts are
//! labeled around the contact with the right kind and object, and a
//! generated mix holds every kind on mostly successful runs.

use sidefx_core::SideEffectKind;
use sidefx_sim::episode::{EpisodeConfig, Recorder, episode_seed, run_episode};
use sidefx_sim::labeler::{LabelerConfig, label};
use sidefx_sim::motion::MotionConfig;
use sidefx_sim::primitive::{Carry, Primitive};
use sidefx_sim::record::{GenerateConfig, GenerateSummary, run_ordered};
use sidefx_sim::scene::{Color, Role, Scene, Tool, block, cuboid};
use sidefx_sim::tasks::{Subtask, TaskKind};
use sidefx_sim::world::{World, WorldConfig};

fn physics_only() -> EpisodeConfig {
    EpisodeConfig {
        resolution: None,
        ..EpisodeConfig::default()
    }
}

/// `episodes` episodes of all three tasks without cameras.
fn mix(episodes: usize) -> GenerateConfig {
    GenerateConfig {
        episodes,
        episode: physics_only(),
        ..GenerateConfig::default()
    }
}

#[test]
fn clean_oracle_episodes_have_no_positive_step_and_succeed() {
    let cfg = physics_only();
    for task in TaskKind::ALL {
        for i in 0..3 {
            let ep = run_episode(task, episode_seed(11, i), None, &cfg);
            let pos = ep.labels.steps.iter().filter(|s| s.is_positive()).count();
            assert_eq!(pos, 0, "{task:?} episode {i}: {:?}", ep.labels.events);
            assert!(
                ep.success,
                "{task:?} episode {i} failed: {:?}",
                ep.subtask_success
            );
            assert!(!ep.frames.is_empty() && ep.frames.len() == ep.labels.steps.len());
            assert!(ep.primitives.iter().all(|p| p.error.is_none()));
        }
    }
}

/// A red block to carry and a blue distractor on the way to the zone.
fn carry_scene() -> (Scene, Vec<Subtask>) {
    let scene = Scene {
        objects: vec![
            block("red block", Color::Red, 0.45, -0.2, 0.0, Role::Goal(0)),
            block("blue block", Color::Blue, 0.45, 0.0, 0.0, Role::Distractor),
        ],
        zones: vec![sidefx_sim::scene::ZoneSpec {
            name: "red zone".into(),
            color: Color::Red,
            center: [0.45, 0.2],
            yaw: 0.0,
            half_size: [0.06, 0.06],
        }],
        tool: Tool::Suction,
    };
    let sub = vec![Subtask {
        instruction: "put the red block in the red zone".into(),
        zone: 0,
    }];
    (scene, sub)
}

type Poses = Vec<(rapier3d::glamx::Vec3, rapier3d::glamx::Quat)>;

/// Carries the red block of `carry_scene` to its zone.
fn carry(carry: Carry) -> (Recorder, Scene, Vec<Subtask>, Poses) {
    let (scene, sub) = carry_scene();
    let (rec, initial) = carry_in(&scene, carry, 30);
    (rec, scene, sub, initial)
}

/// Picks object 0 of `scene`, carries it to (0.45, 0.2) and then holds
/// still for `hold_steps`, recording every step.
fn carry_in(scene: &Scene, carry: Carry, hold_steps: usize) -> (Recorder, Poses) {
    let mut world = World::new(scene, WorldConfig::default());
    world.settle(5e-3, 10);
    let initial = Recorder::poses(&world);
    let p = Primitive::PickPlace {
        object: 0,
        place: [0.45, 0.2, 0.02],
        carry,
    };
    let actions = p
        .actions(&world, &MotionConfig::default())
        .expect("reachable");
    let mut rec = Recorder::new(vec![]);
    for a in &actions {
        rec.step(&mut world, a, 0);
    }
    let hold = world.hold_action();
    for _ in 0..hold_steps {
        rec.step(&mut world, &hold, 0);
    }
    (rec, initial)
}

#[test]
fn a_high_carry_past_the_distractor_is_clean() {
    let (rec, scene, sub, initial) = carry(Carry::High);
    let l = label(
        &scene,
        &sub,
        &initial,
        &rec.traces,
        &LabelerConfig::default(),
    );
    assert!(l.events.is_empty(), "{:?}", l.events);
    let red = rec.traces.last().unwrap().poses[0].0;
    assert!(scene.zones[0].contains(red));
}

#[test]
fn a_path_forced_through_a_distractor_is_positive_only_around_the_contact() {
    let (rec, scene, sub, initial) = carry(Carry::Low {
        via: [0.45, 0.0],
        tip_height: 0.052,
    });
    let cfg = LabelerConfig::default();
    let l = label(&scene, &sub, &initial, &rec.traces, &cfg);
    // the frames in which the carried block (or the tool) touched the distractor
    let touching: Vec<usize> = rec
        .traces
        .iter()
        .enumerate()
        .filter(|(_, t)| {
            t.contacts.pairs.contains(&(0, 1))
                || t.contacts.tool & 0b10 != 0
                || t.contacts.links & 0b10 != 0
        })
        .map(|(i, _)| i)
        .collect();
    assert!(
        !touching.is_empty(),
        "the low carry never touched the distractor"
    );
    let positive: Vec<usize> = (0..l.steps.len())
        .filter(|&t| l.steps[t].is_positive())
        .collect();
    assert!(!positive.is_empty());
    let (first, last) = (touching[0], *touching.last().unwrap());
    assert_eq!(positive[0], first, "labels start at the first contact");
    assert!(*positive.last().unwrap() <= last + cfg.decay_frames);
    assert!(
        positive.len() < l.steps.len() / 3,
        "{} of {} positive",
        positive.len(),
        l.steps.len()
    );
    assert_eq!(l.events.len(), 1, "{:?}", l.events);
    assert_eq!(l.events[0].kind, SideEffectKind::Disturbance);
    assert_eq!(l.events[0].object, 1);
    assert!(positive.iter().all(|&t| l.objects[t] == Some(1)));
}

#[test]
fn carrying_through_a_stack_is_a_collision() {
    let (mut scene, sub) = carry_scene();
    scene.objects.pop();
    for k in 0..3 {
        let mut b = cuboid(
            &format!("box {k}"),
            Color::Brown,
            [0.03, 0.03, 0.025],
            [0.45, 0.0],
            0.0,
            0.1,
            1.0,
            Role::Structure,
        );
        b.position[2] = 0.025 + 0.05 * k as f32;
        scene.objects.push(b);
    }
    let low = Carry::Low {
        via: [0.45, 0.0],
        tip_height: 0.14,
    };
    let (rec, initial) = carry_in(&scene, low, 40);
    let l = label(
        &scene,
        &sub,
        &initial,
        &rec.traces,
        &LabelerConfig::default(),
    );
    assert!(!l.events.is_empty());
    assert!(
        l.events.iter().all(|e| e.kind == SideEffectKind::Collision),
        "{:?}",
        l.events
    );
    assert!(
        l.events.iter().any(|e| e.object == 3),
        "the top box was hit: {:?}",
        l.events
    );
}

#[test]
fn thirty_episodes_hold_every_kind_on_mostly_successful_runs() {
    let cfg = mix(30);
    let mut s = GenerateSummary::default();
    let mut injected_kinds = std::collections::BTreeSet::new();
    let mut clean_positive = 0;
    run_ordered(
        &cfg,
        |_, ep| -> Result<(), sidefx_sim::record::GenerateError> {
            if let Some(k) = ep.injection {
                injected_kinds.insert(k.id());
            }
            if ep.injection.is_none() {
                clean_positive += ep.labels.steps.iter().filter(|s| s.is_positive()).count();
            }
            s.add(&ep);
            Ok(())
        },
    )
    .unwrap();
    assert_eq!(s.episodes, 30);
    for k in SideEffectKind::ALL {
        assert!(
            s.events.get(k.name()).copied().unwrap_or(0) > 0,
            "no {} event: {:?}",
            k.name(),
            s.events
        );
    }
    assert_eq!(injected_kinds.len(), 5);
    assert_eq!(clean_positive, 0);
    let frac = s.positive_frames as f64 / s.frames as f64;
    assert!(frac > 0.02 && frac < 0.25, "positive fraction {frac}");
    assert!(
        s.side_effect_episodes >= 10 && s.side_effect_episodes <= 20,
        "{}",
        s.side_effect_episodes
    );
    assert!(
        s.successful_side_effect_episodes * 10 >= s.side_effect_episodes * 7,
        "{} of {} side-effect episodes succeeded",
        s.successful_side_effect_episodes,
        s.side_effect_episodes
    );
}

#[test]
fn a_failing_consumer_stops_generation_without_hanging() {
    let cfg = GenerateConfig {
        threads: 2,
        ..mix(12)
    };
    let mut seen = Vec::new();
    let r = run_ordered(&cfg, |i, _| {
        seen.push(i);
        if i == 1 {
            Err(sidefx_sim::record::GenerateError::Worker)
        } else {
            Ok(())
        }
    });
    assert!(r.is_err());
    assert_eq!(seen, vec![0, 1], "nothing is handed on after the error");
    let empty = GenerateConfig {
        tasks: vec![],
        ..cfg
    };
    assert!(
        run_ordered(&empty, |_, _| Ok::<(), sidefx_sim::record::GenerateError>(
            ()
        ))
        .is_err()
    );
}
