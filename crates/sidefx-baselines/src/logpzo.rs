//! FAIL-Detect's logpZO: a flow from the policy's observation features to
//! noise, learned on successful (here: side-effect-free) data. At a
//! feature vector O one Euler step of size 1 from t = 0 lands at
//! Z = O + v(O, 0); the score is ‖Z‖², which is −2 log N(Z; 0, I) up to a
//! constant: large when O is unlike the training features.
//!
//! Training (data → noise): x₀ = O, x₁ ~ N(0, I), t ~ U(0, 1),
//! x_t = x₀ + t(x₁ − x₀), target x₁ − x₀, MSE. The network sees t through
//! sinusoidal features (the original feeds ⌊100 t⌋ to a U-Net's time
//! embedding).

use crate::mlp::{Mlp, MlpConfig};
use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use sidefx_critic::burn;
use sidefx_critic::model::time_features;

#[derive(Config, Debug)]
pub struct LogpZoConfig {
    /// Width of the observation features.
    pub features: usize,
    #[config(default = 512)]
    pub hidden: usize,
    #[config(default = 3)]
    pub depth: usize,
    #[config(default = 64)]
    pub time_dim: usize,
}

impl LogpZoConfig {
    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`sidefx_critic::seeding`]).
    pub fn init(&self, device: &Device) -> LogpZo {
        let _hold = sidefx_critic::seeding::hold();
        sidefx_critic::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> LogpZo {
        LogpZo {
            net: MlpConfig::new(self.features + self.time_dim, self.features)
                .with_hidden(self.hidden)
                .with_depth(self.depth)
                .init(device),
            time_dim: self.time_dim,
        }
    }
}

#[derive(Module, Debug)]
pub struct LogpZo {
    pub net: Mlp,
    time_dim: usize,
}

impl LogpZo {
    /// v(x, t) for features `[b, d]` and times `[b]`.
    pub fn velocity(&self, x: Tensor<2>, t: Tensor<1>) -> Tensor<2> {
        let tf = time_features(t, self.time_dim);
        self.net.forward(Tensor::cat(vec![x, tf], 1))
    }

    /// The flow-matching loss for features `x0`, noise `x1` and times `t`.
    pub fn loss(&self, x0: Tensor<2>, x1: Tensor<2>, t: Tensor<1>) -> Tensor<1> {
        let tt = t.clone().unsqueeze_dim::<2>(1);
        let x_t = x0.clone() + tt * (x1.clone() - x0.clone());
        (self.velocity(x_t, t) - (x1 - x0)).powf_scalar(2.0).mean()
    }

    /// ‖O + v(O, 0)‖² per row, `[b]`.
    pub fn score(&self, x: Tensor<2>) -> Tensor<1> {
        let [b, _] = x.dims();
        let t = Tensor::<1>::zeros([b], &x.device());
        let z = x.clone() + self.velocity(x, t);
        z.powf_scalar(2.0).sum_dim(1).reshape([b])
    }
}
