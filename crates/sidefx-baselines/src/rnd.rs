//! FAIL-Detect's RND: a frozen, randomly initialised target network and a
//! predictor trained to match it, both reading the action chunk with the
//! observation features. On chunks like the training ones the predictor
//! has learned the target; elsewhere it has not, and its error is the
//! score. Per step h the error is ‖p_h − g_h‖₂ over the step's outputs; the
//! loss is its mean, the score its mean over the chunk's real steps times
//! H (the sum over a whole chunk), so a window running past an episode's
//! end scores like a whole one instead of shrinking with its padding.
//!
//! The actions are the same quantile-normalised chunk at training and at
//! scoring (the original trains on normalised actions and scores the
//! policy's raw ones).

use crate::mlp::{Mlp, MlpConfig};
use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use sidefx_critic::burn;

#[derive(Config, Debug)]
pub struct RndConfig {
    pub features: usize,
    pub horizon: usize,
    pub action_dim: usize,
    /// Outputs per chunk step.
    #[config(default = 64)]
    pub step_outputs: usize,
    #[config(default = 512)]
    pub hidden: usize,
    #[config(default = 3)]
    pub depth: usize,
}

impl RndConfig {
    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`sidefx_critic::seeding`]).
    pub fn init(&self, device: &Device) -> Rnd {
        let _hold = sidefx_critic::seeding::hold();
        sidefx_critic::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> Rnd {
        let net = || {
            MlpConfig::new(
                self.features + self.horizon * self.action_dim,
                self.horizon * self.step_outputs,
            )
            .with_hidden(self.hidden)
            .with_depth(self.depth)
            .init(device)
        };
        Rnd {
            // frozen: no gradient is tracked through it at all (a detached
            // but tracked forward would leave an orphaned autodiff graph
            // behind every step, and sweeping those grows with the run)
            target: net().no_grad(),
            predictor: net(),
            horizon: self.horizon,
            step_outputs: self.step_outputs,
        }
    }
}

#[derive(Module, Debug)]
pub struct Rnd {
    /// Never trained: its output is detached in the loss.
    pub target: Mlp,
    pub predictor: Mlp,
    horizon: usize,
    step_outputs: usize,
}

impl Rnd {
    /// Per-step errors `[b, H]` for features `[b, d]` and chunks `[b, H, A]`.
    pub fn step_errors(&self, x: Tensor<2>, actions: Tensor<3>) -> Tensor<2> {
        let [b, h, a] = actions.dims();
        let input = Tensor::cat(vec![x, actions.reshape([b, h * a])], 1);
        let g = self.target.forward(input.clone()).detach();
        let p = self.predictor.forward(input);
        (p - g)
            .reshape([b, self.horizon, self.step_outputs])
            .powf_scalar(2.0)
            .sum_dim(2)
            .reshape([b, self.horizon])
            .add_scalar(1e-12)
            .sqrt()
    }

    /// Mean per-step error over the real steps (`mask` `[b, H]`).
    pub fn loss(&self, x: Tensor<2>, actions: Tensor<3>, mask: Tensor<2>) -> Tensor<1> {
        let e = self.step_errors(x, actions) * mask.clone();
        e.sum() / mask.sum().clamp_min(1.0)
    }

    /// Mean per-step error over the real steps, times H, `[b]`.
    pub fn score(&self, x: Tensor<2>, actions: Tensor<3>, mask: Tensor<2>) -> Tensor<1> {
        let [b, h] = mask.dims();
        let real = mask.clone().sum_dim(1).clamp_min(1.0);
        ((self.step_errors(x, actions) * mask).sum_dim(1) / real * h as f64).reshape([b])
    }
}
