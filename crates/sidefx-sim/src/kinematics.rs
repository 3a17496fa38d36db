//! UR5 kinematics: forward kinematics from the published Denavit–Hartenberg
//! parameters and inverse kinematics by damped least squares.
//!
//! Everything here is `f64`: the IK residual target (1e-6 m) is below what
//! `f32` resolves comfortably at arm's length.

use rapier3d::glamx::{DAffine3, DMat3, DQuat, DVec3};
use std::f64::consts::PI;

/// Joints of the arm.
pub const DOF: usize = 6;
/// A joint configuration in radians.
pub type Joints = [f64; DOF];

/// Standard DH parameters of the UR5 (Universal Robots' published table).
pub const DH_D: [f64; DOF] = [0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823];
pub const DH_A: [f64; DOF] = [0.0, -0.425, -0.39225, 0.0, 0.0, 0.0];
pub const DH_ALPHA: [f64; DOF] = [PI / 2.0, 0.0, 0.0, PI / 2.0, -PI / 2.0, 0.0];

/// Ravens' home configuration: tool pointing down above the workspace.
pub const HOME: Joints = [-PI, -PI / 2.0, PI / 2.0, -PI / 2.0, -PI / 2.0, 0.0];

/// Joint limits (min, max). Ravens restricts the base and shoulder so the
/// solver stays on the elbow-up branch facing the table; the others keep
/// the UR5's ±360°, so a warm-started solve never has to jump a full turn.
pub const LIMITS: [(f64, f64); DOF] = [
    (-1.5 * PI, -0.5 * PI),
    (-2.36, 0.0),
    (-2.0 * PI, 2.0 * PI),
    (-2.0 * PI, 2.0 * PI),
    (-2.0 * PI, 2.0 * PI),
    (-2.0 * PI, 2.0 * PI),
];

/// The arm: where its base stands and how far the tool tip is beyond the
/// flange (`tool0`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ur5 {
    pub base: DAffine3,
    pub tip_offset: f64,
}

impl Default for Ur5 {
    fn default() -> Self {
        // Base at the world origin. Ravens turns its URDF base 180° about z;
        // the DH base frame already faces that way, so no turn is needed
        // here for the same home pose. Tip 0.12 m past tool0.
        Ur5 {
            base: DAffine3::IDENTITY,
            tip_offset: 0.12,
        }
    }
}

fn dh(theta: f64, d: f64, a: f64, alpha: f64) -> DAffine3 {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    DAffine3::from_mat3_translation(
        DMat3::from_cols(
            DVec3::new(ct, st, 0.0),
            DVec3::new(-st * ca, ct * ca, sa),
            DVec3::new(st * sa, -ct * sa, ca),
        ),
        DVec3::new(a * ct, a * st, d),
    )
}

/// Settings of the inverse-kinematics solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkConfig {
    pub max_iterations: usize,
    /// Position residual to stop at (m).
    pub position_tolerance: f64,
    /// Orientation residual to stop at (rad).
    pub rotation_tolerance: f64,
    /// Damping λ of the least-squares step.
    pub damping: f64,
    /// Largest joint change per iteration (rad), so steps stay local.
    pub max_step: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            max_iterations: 100,
            position_tolerance: 1e-6,
            rotation_tolerance: 1e-5,
            damping: 0.02,
            max_step: 0.3,
        }
    }
}

/// The solver did not reach the target.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("IK did not converge: residual {position_error:.2e} m, {rotation_error:.2e} rad")]
pub struct IkError {
    pub best: Joints,
    pub position_error: f64,
    pub rotation_error: f64,
}

impl Ur5 {
    /// The frames after each joint (index 0 = base, 6 = flange `tool0`).
    pub fn frames(&self, q: &Joints) -> [DAffine3; DOF + 1] {
        let mut out = [self.base; DOF + 1];
        let mut t = self.base;
        for i in 0..DOF {
            t *= dh(q[i], DH_D[i], DH_A[i], DH_ALPHA[i]);
            out[i + 1] = t;
        }
        out
    }

    /// The tool tip frame: the flange moved `tip_offset` along its z axis.
    pub fn tip(&self, q: &Joints) -> DAffine3 {
        self.tip_from_flange(&self.frames(q)[DOF])
    }

    pub fn tip_from_flange(&self, flange: &DAffine3) -> DAffine3 {
        *flange * DAffine3::from_translation(DVec3::new(0.0, 0.0, self.tip_offset))
    }

    /// Geometric Jacobian of the tip (rows: linear x y z, angular x y z).
    pub fn jacobian(&self, q: &Joints) -> [[f64; DOF]; 6] {
        let frames = self.frames(q);
        let p = self.tip_from_flange(&frames[DOF]).translation;
        let mut j = [[0.0; DOF]; 6];
        for i in 0..DOF {
            let z = frames[i].matrix3.z_axis;
            let lin = z.cross(p - frames[i].translation);
            for r in 0..3 {
                j[r][i] = lin[r];
                j[r + 3][i] = z[r];
            }
        }
        j
    }

    /// Joints that put the tip at `target`, starting the search from `seed`.
    pub fn inverse(
        &self,
        target: &DAffine3,
        seed: &Joints,
        cfg: &IkConfig,
    ) -> Result<Joints, IkError> {
        let mut q = *seed;
        let mut best = (f64::INFINITY, f64::INFINITY, q);
        for _ in 0..=cfg.max_iterations {
            let (ep, er) = pose_error(&self.tip(&q), target);
            let (np, nr) = (ep.length(), er.length());
            if np + nr < best.0 + best.1 {
                best = (np, nr, q);
            }
            if np <= cfg.position_tolerance && nr <= cfg.rotation_tolerance {
                return Ok(q);
            }
            let e = [ep.x, ep.y, ep.z, er.x, er.y, er.z];
            let dq = dls_step(&self.jacobian(&q), &e, cfg.damping);
            let scale = {
                let m = dq.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
                if m > cfg.max_step {
                    cfg.max_step / m
                } else {
                    1.0
                }
            };
            for i in 0..DOF {
                q[i] = clamp_joint(i, q[i] + dq[i] * scale);
            }
        }
        Err(IkError {
            best: best.2,
            position_error: best.0,
            rotation_error: best.1,
        })
    }
}

/// Keeps a joint inside its limits.
pub fn clamp_joint(i: usize, v: f64) -> f64 {
    let (lo, hi) = LIMITS[i];
    v.clamp(lo, hi)
}

/// A tool pose pointing straight down (tool z = world −z) with the given yaw
/// of its x axis about world z.
pub fn downward(position: DVec3, yaw: f64) -> DAffine3 {
    let rot = DQuat::from_rotation_z(yaw) * DQuat::from_rotation_x(PI);
    DAffine3::from_rotation_translation(rot, position)
}

/// Position error and orientation error (axis × angle) from `at` to `target`.
pub fn pose_error(at: &DAffine3, target: &DAffine3) -> (DVec3, DVec3) {
    let ep = target.translation - at.translation;
    let r = DQuat::from_mat3(&target.matrix3) * DQuat::from_mat3(&at.matrix3).inverse();
    let r = if r.w < 0.0 { -r } else { r };
    let (axis, angle) = r.to_axis_angle();
    (ep, axis * angle)
}

/// dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e.
fn dls_step(j: &[[f64; DOF]; 6], e: &[f64; 6], damping: f64) -> [f64; DOF] {
    let mut a = [[0.0; 6]; 6];
    for r in 0..6 {
        for c in 0..6 {
            a[r][c] = (0..DOF).map(|k| j[r][k] * j[c][k]).sum();
        }
        a[r][r] += damping * damping;
    }
    let y = solve6(a, *e);
    let mut dq = [0.0; DOF];
    for (k, d) in dq.iter_mut().enumerate() {
        *d = (0..6).map(|r| j[r][k] * y[r]).sum();
    }
    dq
}

/// Gaussian elimination with partial pivoting; `a` is symmetric positive
/// definite here (damped), so it never meets a zero pivot.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> [f64; 6] {
    for col in 0..6 {
        let piv = (col..6)
            .max_by(|&x, &y| a[x][col].abs().total_cmp(&a[y][col].abs()))
            .unwrap_or(col);
        a.swap(col, piv);
        b.swap(col, piv);
        let pivot_row = a[col];
        for r in col + 1..6 {
            let f = a[r][col] / pivot_row[col];
            for (x, p) in a[r][col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for r in (0..6).rev() {
        let s: f64 = (r + 1..6).map(|c| a[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn home_tip_matches_ravens() {
        let arm = Ur5::default();
        let tip = arm.tip(&HOME);
        // Ravens reports (0.487, 0.109, 0.312) for its URDF; DH geometry
        // differs from the URDF's link offsets by a few millimetres.
        let want = DVec3::new(0.487, 0.109, 0.312);
        assert!(
            (tip.translation - want).length() < 0.01,
            "home tip at {:?}",
            tip.translation
        );
        // pointing down
        assert!(tip.matrix3.z_axis.dot(DVec3::NEG_Z) > 0.999);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let arm = Ur5::default();
        let q = [-3.0, -1.4, 1.7, -1.9, -1.6, 0.3];
        let j = arm.jacobian(&q);
        let h = 1e-6;
        for i in 0..DOF {
            let mut qp = q;
            qp[i] += h;
            let d = (arm.tip(&qp).translation - arm.tip(&q).translation) / h;
            for r in 0..3 {
                assert!((d[r] - j[r][i]).abs() < 1e-5, "J[{r}][{i}]");
            }
        }
    }

    #[test]
    fn ik_round_trip_across_workspace() {
        let arm = Ur5::default();
        let cfg = IkConfig::default();
        let mut worst: f64 = 0.0;
        let mut n = 0;
        for xi in 0..=8 {
            for yi in 0..=8 {
                for zi in 0..=3 {
                    let p = DVec3::new(
                        0.30 + 0.4 * xi as f64 / 8.0,
                        -0.35 + 0.7 * yi as f64 / 8.0,
                        0.01 + 0.3 * zi as f64 / 3.0,
                    );
                    let target = downward(p, 0.4 * (xi as f64 - 4.0));
                    let q = arm.inverse(&target, &HOME, &cfg).expect("reachable");
                    let got = arm.tip(&q);
                    let (ep, er) = pose_error(&got, &target);
                    worst = worst.max(ep.length());
                    assert!(er.length() < 1e-3);
                    for (i, v) in q.iter().enumerate() {
                        assert!(*v >= LIMITS[i].0 - 1e-9 && *v <= LIMITS[i].1 + 1e-9);
                    }
                    n += 1;
                }
            }
        }
        assert!(worst < 1e-3, "worst FK∘IK error {worst} m over {n} targets");
    }

    #[test]
    fn unreachable_target_is_an_error() {
        let arm = Ur5::default();
        let far = downward(DVec3::new(2.0, 0.0, 0.1), 0.0);
        let err = arm.inverse(&far, &HOME, &IkConfig::default()).unwrap_err();
        assert!(err.position_error > 0.5);
    }

    #[test]
    fn clamping() {
        assert_eq!(clamp_joint(3, 3.0 * PI), 2.0 * PI);
        assert_eq!(clamp_joint(1, 0.5), 0.0);
        assert_eq!(clamp_joint(0, 0.0), -0.5 * PI);
    }
}
