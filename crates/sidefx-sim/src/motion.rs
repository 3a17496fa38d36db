//! From tool-tip waypoints to joint-space actions: straight Cartesian lines
//! at a set speed, sampled at the control rate, each sample solved by IK
//! warm-started from the previous one so the joints move continuously.

use crate::kinematics::{DOF, IkConfig, Joints, Ur5, downward};
use rapier3d::glamx::DVec3;
use std::f64::consts::PI;

/// Speeds and heights of the scripted motions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionConfig {
    /// Free-space moves (m/s).
    pub transfer_speed: f64,
    /// Descents, lifts and carries near objects (m/s).
    pub approach_speed: f64,
    /// Spatula strokes (m/s).
    pub push_speed: f64,
    /// Tip height of free-space moves (m); clears every structure a task builds.
    pub safe_height: f64,
    /// Control steps the arm holds still while the suction engages or lets go.
    pub tool_dwell: usize,
    /// Control rate the lines are sampled at (`run_episode` takes it from
    /// the world's configuration).
    pub control_hz: f64,
    /// Joint speed limit; lines are sampled finely enough to respect it
    /// (`run_episode` takes it from the world's configuration).
    pub max_joint_speed: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            transfer_speed: 0.35,
            approach_speed: 0.12,
            push_speed: 0.1,
            safe_height: 0.22,
            tool_dwell: 4,
            control_hz: 30.0,
            max_joint_speed: 3.0,
        }
    }
}

/// A motion that cannot be carried out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("no IK solution for the tip at ({x:.3}, {y:.3}, {z:.3}): {source}")]
    Unreachable {
        x: f64,
        y: f64,
        z: f64,
        source: crate::kinematics::IkError,
    },
    #[error("a line needs a positive speed and control rate, got {speed} m/s at {control_hz} Hz")]
    BadSpeed { speed: f64, control_hz: f64 },
    #[error("the joints jump on the line to ({x:.3}, {y:.3}, {z:.3})")]
    Discontinuous { x: f64, y: f64, z: f64 },
}

/// Appends actions (6 joint targets + tool command) to `out`.
pub struct Trajectory<'a> {
    arm: &'a Ur5,
    cfg: &'a MotionConfig,
    ik: IkConfig,
    q: Joints,
    pos: DVec3,
    yaw: f64,
    suction: bool,
    pub out: Vec<[f64; 7]>,
}

/// The shortest signed angle from `a` to `b`.
pub fn angle_diff(a: f64, b: f64) -> f64 {
    (b - a + PI).rem_euclid(2.0 * PI) - PI
}

impl<'a> Trajectory<'a> {
    pub fn new(arm: &'a Ur5, cfg: &'a MotionConfig, q: Joints, suction: bool) -> Self {
        let tip = arm.tip(&q);
        let x = tip.matrix3.x_axis;
        Trajectory {
            arm,
            cfg,
            ik: IkConfig::default(),
            q,
            pos: tip.translation,
            yaw: x.y.atan2(x.x),
            suction,
            out: Vec::new(),
        }
    }

    pub fn position(&self) -> DVec3 {
        self.pos
    }

    fn emit(&mut self) {
        let mut a = [0.0; 7];
        a[..DOF].copy_from_slice(&self.q);
        a[DOF] = if self.suction { 1.0 } else { 0.0 };
        self.out.push(a);
    }

    /// A straight line to `to` with the tool turning to `yaw`, at `speed`.
    pub fn line(&mut self, to: DVec3, yaw: f64, speed: f64) -> Result<&mut Self, MotionError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(speed) || !positive(self.cfg.control_hz) {
            return Err(MotionError::BadSpeed {
                speed,
                control_hz: self.cfg.control_hz,
            });
        }
        let from = self.pos;
        let dyaw = angle_diff(self.yaw, yaw);
        let dist = (to - from).length();
        // Turning counts as 0.1 m per radian so pure rotations take time too.
        let path = dist.max(dyaw.abs() * 0.1);
        let n0 = (path / speed * self.cfg.control_hz).ceil().max(1.0) as usize;
        let mut n = n0;
        loop {
            if n > 16 * n0 {
                // Finer sampling does not help: the solution jumps branches.
                return Err(MotionError::Discontinuous {
                    x: to.x,
                    y: to.y,
                    z: to.z,
                });
            }
            let mut q = self.q;
            let mut plan = Vec::with_capacity(n);
            let mut ok = true;
            for k in 1..=n {
                let t = k as f64 / n as f64;
                let p = from + (to - from) * t;
                let target = downward(p, self.yaw + dyaw * t);
                let next = self.arm.inverse(&target, &q, &self.ik).map_err(|source| {
                    MotionError::Unreachable {
                        x: p.x,
                        y: p.y,
                        z: p.z,
                        source,
                    }
                })?;
                let max_step = self.cfg.max_joint_speed / self.cfg.control_hz;
                if (0..DOF).any(|i| (next[i] - q[i]).abs() > max_step) {
                    ok = false;
                    break;
                }
                q = next;
                plan.push(q);
            }
            if ok {
                for q in plan {
                    self.q = q;
                    self.emit();
                }
                self.pos = to;
                self.yaw += dyaw;
                return Ok(self);
            }
            // Too fast for the joints somewhere along the line: sample finer.
            n *= 2;
        }
    }

    /// Holds still for `steps` control steps with the tool set to `suction`.
    pub fn dwell(&mut self, steps: usize, suction: bool) -> &mut Self {
        self.suction = suction;
        for _ in 0..steps {
            self.emit();
        }
        self
    }

    pub fn yaw(&self) -> f64 {
        self.yaw
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::HOME;

    #[test]
    fn a_line_ends_on_target_and_respects_joint_speed() {
        let arm = Ur5::default();
        let cfg = MotionConfig::default();
        let mut t = Trajectory::new(&arm, &cfg, HOME, false);
        let to = DVec3::new(0.6, -0.2, 0.05);
        t.line(to, 0.5, 0.3).unwrap();
        let last = t.out.last().unwrap();
        let mut q = [0.0; 6];
        q.copy_from_slice(&last[..6]);
        assert!((arm.tip(&q).translation - to).length() < 1e-4);
        let mut prev = HOME;
        for a in &t.out {
            for i in 0..6 {
                assert!((a[i] - prev[i]).abs() <= cfg.max_joint_speed / cfg.control_hz + 1e-9);
                prev[i] = a[i];
            }
        }
        // 0.3 m/s over the line's length, at 30 Hz
        let len = (to - arm.tip(&HOME).translation).length();
        assert!(t.out.len() as f64 >= len / 0.3 * 30.0 - 1.0);
    }

    #[test]
    fn dwell_sets_the_tool_command() {
        let arm = Ur5::default();
        let cfg = MotionConfig::default();
        let mut t = Trajectory::new(&arm, &cfg, HOME, false);
        t.dwell(3, true);
        assert_eq!(t.out.len(), 3);
        assert!(t.out.iter().all(|a| a[6] == 1.0 && a[..6] == HOME));
    }

    #[test]
    fn angle_diff_wraps() {
        assert!((angle_diff(3.0, -3.0) - (2.0 * PI - 6.0)).abs() < 1e-12);
        assert!((angle_diff(0.0, 1.0) - 1.0).abs() < 1e-12);
    }
}
