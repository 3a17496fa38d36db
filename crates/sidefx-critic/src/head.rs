//! The critic's heads, whatever the backbone: which head scores the
//! actions, the flow's noising convention, both heads' losses and the
//! Euler sampler.

use burn::config::Config;
use burn::tensor::Tensor;

/// Which head scores the actions.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum HeadKind {
    /// Flow matching over per-action scores, integrated with Euler steps.
    Flow,
    /// Per-action logits trained with binary cross-entropy.
    Bce,
}

/// π0.5's flow convention: `x_t = t·noise + (1 − t)·y`, `t` `[batch]`.
pub fn noised(y: &Tensor<2>, noise: &Tensor<2>, t: &Tensor<1>) -> Tensor<2> {
    let tt = t.clone().unsqueeze_dim::<2>(1);
    tt.clone() * noise.clone() + (tt.neg() + 1.0) * y.clone()
}

/// The flow head's loss: the squared error of velocity `v` against the
/// target `noise − y`, summed where `mask` is 1 and divided by its count;
/// each sample's error times `max(t, 0.05)²` when `t_weight` is given.
pub fn flow_loss(
    v: Tensor<2>,
    noise: Tensor<2>,
    y: Tensor<2>,
    mask: Tensor<2>,
    t_weight: Option<&Tensor<1>>,
) -> Tensor<1> {
    let count = mask.clone().sum().clamp_min(1.0);
    let mut err = (v - (noise - y)).powf_scalar(2.0) * mask;
    if let Some(t) = t_weight {
        let tt = t.clone().unsqueeze_dim::<2>(1);
        err = err * tt.clamp_min(0.05).powf_scalar(2.0);
    }
    err.sum() / count
}

/// The BCE head's loss: stable BCE of logits `z` against `y` where `mask`
/// is 1, positives weighted by `pos_weight`, divided by the mask's count.
pub fn bce_loss(z: Tensor<2>, y: Tensor<2>, mask: Tensor<2>, pos_weight: f64) -> Tensor<1> {
    let count = mask.clone().sum().clamp_min(1.0);
    // −[w·y·log σ(z) + (1−y)·log(1−σ(z))], with log σ(z) = −softplus(−z)
    let softplus = |v: Tensor<2>| burn::tensor::activation::softplus(v, 1.0);
    let pos = softplus(z.clone().neg()) * y.clone() * pos_weight;
    let neg = softplus(z) * (y.neg() + 1.0);
    ((pos + neg) * mask).sum() / count
}

/// Integrates a flow from noise at t = 1 to data at t = 0 in `steps` Euler
/// steps, `x ← x − v(x, t)·dt`; `velocity` takes `x` and the batch's flow
/// times `[batch]` (the first dimension of `x` is the batch).
pub fn euler<const D: usize>(
    noise: Tensor<D>,
    steps: usize,
    mut velocity: impl FnMut(Tensor<D>, Tensor<1>) -> Tensor<D>,
) -> Tensor<D> {
    let b = noise.dims()[0];
    let device = noise.device();
    let n = steps.max(1);
    let dt = 1.0 / n as f64;
    let mut x_t = noise;
    for i in 0..n {
        let t = Tensor::<1>::full([b], 1.0 - i as f64 * dt, &device);
        x_t = x_t.clone() - velocity(x_t, t) * dt;
    }
    x_t
}
