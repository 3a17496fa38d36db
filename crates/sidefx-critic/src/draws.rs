//! The random draws of flow matching, from a generator the caller seeds:
//! standard-normal noise and flow times.

use rand::RngExt;

/// `n` standard normal draws (Box–Muller), for flow noise.
pub fn normals(rng: &mut impl rand::Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| {
            let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
            ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
        })
        .collect()
}

/// Flow times from uniform draws `u ∈ [0, 1)`: Beta(1.5, 1) by inverting
/// its CDF `t^1.5` (π0.5's time distribution).
pub fn flow_time(u: f64) -> f64 {
    u.powf(1.0 / 1.5)
}
