//! A visuomotor policy in the π0 style, built from the critic's parts: the
//! observation (camera patches, instruction, state) is the prefix, encoded
//! once by the critic's backbone; the suffix holds one token per action of
//! the chunk, carrying its noised value and the flow time, through the
//! action expert; an output projection predicts each action's velocity.
//! Trained by flow matching (t ~ Beta(1.5, 1), x_t = t·noise + (1 − t)·a,
//! target noise − a), sampled by Euler steps from noise.
//!
//! Besides acting, it gives FAIL-Detect its observation features: the mean
//! of the prefix's hidden states entering the last layer.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use sidefx_critic::backbone::{Backbone, PrefixCache};
use sidefx_critic::burn;
use sidefx_critic::encoder::{ObservationEncoder, table};
use sidefx_critic::model::{CriticConfig, ModelInput, euler, time_features};

#[derive(Config, Debug)]
pub struct PolicyConfig {
    /// The critic preset whose observation side, backbone and chunk shape
    /// the policy takes (its head settings do not apply).
    pub base: CriticConfig,
    /// Euler steps of the sampler.
    #[config(default = 10)]
    pub flow_steps: usize,
}

impl PolicyConfig {
    /// Width of the observation features.
    pub fn feature_dim(&self) -> usize {
        self.base.d_model()
    }

    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`sidefx_critic::seeding`]).
    pub fn init(&self, device: &Device) -> Policy {
        let _hold = sidefx_critic::seeding::hold();
        sidefx_critic::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> Policy {
        let b = &self.base;
        let ds = b.backbone.suffix_width();
        let lin = |i, o| LinearConfig::new(i, o).init(device);
        Policy {
            obs: b.observation().init(device),
            backbone: b.backbone.init(device),
            action_in: lin(b.action_dim, ds),
            time_in: lin(ds, ds),
            suffix_pos: table(b.horizon, ds, device),
            out: lin(ds, b.action_dim),
            horizon: b.horizon,
            flow_steps: self.flow_steps,
        }
    }
}

#[derive(Module, Debug)]
pub struct Policy {
    pub obs: ObservationEncoder,
    pub backbone: Backbone,
    /// Projects each noised action into the suffix.
    pub action_in: Linear,
    /// Projects the sinusoidal flow-time features.
    pub time_in: Linear,
    pub suffix_pos: Param<Tensor<2>>,
    /// Velocity of each action.
    pub out: Linear,
    horizon: usize,
    flow_steps: usize,
}

impl Policy {
    /// The observation's prefix cache and its features `[batch, d]`.
    pub fn encode(&self, x: &ModelInput) -> (PrefixCache, Tensor<2>) {
        let tokens = self.obs.tokens(
            &x.images,
            x.camera_features.as_ref(),
            &x.text,
            &x.state,
            x.environment.as_ref(),
        );
        let (cache, hidden) = self.backbone.encode_prefix_with_hidden(tokens);
        let [b, _, d] = hidden.dims();
        (cache, hidden.mean_dim(1).reshape([b, d]))
    }

    /// Observation features `[batch, d]` (what FAIL-Detect monitors).
    pub fn features(&self, x: &ModelInput) -> Tensor<2> {
        self.encode(x).1
    }

    /// Velocity `[b, H, A]` of noised actions `x_t` at flow times `t` `[b]`.
    pub fn velocity(&self, prefix: &PrefixCache, x_t: Tensor<3>, t: Tensor<1>) -> Tensor<3> {
        let d = self.suffix_pos.val().dims()[1];
        let time = self
            .time_in
            .forward(time_features(t, d))
            .unsqueeze_dim::<3>(1);
        let tokens =
            self.action_in.forward(x_t) + time + self.suffix_pos.val().unsqueeze_dim::<3>(0);
        self.out.forward(self.backbone.suffix(tokens, prefix))
    }

    /// Flow-matching loss on the chunk `x.actions` (normalised), over the
    /// real actions where `mask` (`[b, H]`) is 1.
    pub fn loss(
        &self,
        x: &ModelInput,
        mask: Tensor<2>,
        noise: Tensor<3>,
        t: Tensor<1>,
    ) -> Tensor<1> {
        let (prefix, _) = self.encode(x);
        let tt = t.clone().unsqueeze_dims::<3>(&[1, 2]);
        let a = x.actions.clone();
        let x_t = tt.clone() * noise.clone() + (tt.neg() + 1.0) * a.clone();
        let v = self.velocity(&prefix, x_t, t);
        let [_, _, ad] = a.dims();
        let err = (v - (noise - a))
            .powf_scalar(2.0)
            .sum_dim(2)
            .squeeze_dim::<2>(2);
        (err * mask.clone()).sum() / (mask.sum().clamp_min(1.0) * ad as f64)
    }

    /// A chunk `[b, H, A]` (normalised) for each observation of `x` (its
    /// actions are ignored), integrating from `noise` `[b, H, A]`.
    pub fn sample(&self, x: &ModelInput, noise: Tensor<3>) -> Tensor<3> {
        let (prefix, _) = self.encode(x);
        euler(noise, self.flow_steps, |x_t, t| {
            self.velocity(&prefix, x_t, t)
        })
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }
}
