//! sidefx-sim: Ravens-style tabletop tasks on rapier3d.
pub mod kinematics;
pub mod scene;
pub mod world;
