//! sidefx-sim: Ravens-style tabletop tasks on rapier3d that generate
//! episodes with per-step side-effect labels.
//!
//! - [`world`]: rapier world, UR5 arm as kinematic link colliders, suction
//!   (a fixed joint made on contact) and spatula.
//! - [`kinematics`]: UR5 DH forward kinematics, damped-least-squares IK.
//! - [`tasks`]: `sweep`, `sort`, `stack` layouts, instructions, goal checks
//!   and scripted oracles; [`inject`] chooses the perturbation.
//! - [`labeler`]: contact-attributed ground truth (the rule is in its docs).
//! - [`candidates`]: forks of the world that label alternative chunks.
//! - [`environment`]: the scene's true state as a dataset feature.
//! - [`render`]: CPU cameras; [`episode`]: one episode end to end.
pub mod bench;
pub mod candidates;
pub mod closed_loop;
pub mod environment;
pub mod episode;
pub mod gated;
pub mod inject;
pub mod kinematics;
pub mod labeler;
pub mod motion;
pub mod primitive;
pub mod record;
pub mod recorder;
pub mod render;
pub mod scene;
pub mod seed;
pub mod sensitivity;
pub mod tasks;
pub mod world;
