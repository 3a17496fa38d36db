//! One Gemma-style transformer block: pre-RMSNorm attention and a
//! gated-GELU MLP, each on a residual path.

use crate::attention::{Attention, AttentionConfig, KvCache, KvProjection};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig, RmsNorm, RmsNormConfig};
use burn::tensor::activation::gelu;
use burn::tensor::{Bool, Device, Tensor};

#[derive(Config, Debug)]
pub struct BlockConfig {
    pub attention: AttentionConfig,
    /// Width of the MLP's hidden layer.
    pub d_ff: usize,
    #[config(default = 1e-6)]
    pub norm_eps: f64,
}

impl BlockConfig {
    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`crate::seeding`]).
    pub fn init(&self, device: &Device) -> Block {
        let _hold = crate::seeding::hold();
        crate::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> Block {
        let d = self.attention.d_model;
        let lin = |i, o| LinearConfig::new(i, o).with_bias(false).init(device);
        let norm = || {
            RmsNormConfig::new(d)
                .with_epsilon(self.norm_eps)
                .init(device)
        };
        Block {
            attn_norm: norm(),
            attention: self.attention.init(device),
            mlp_norm: norm(),
            gate: lin(d, self.d_ff),
            up: lin(d, self.d_ff),
            down: lin(self.d_ff, d),
        }
    }

    /// The key/value side of a block only.
    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`crate::seeding`]).
    pub fn init_kv(&self, device: &Device) -> KvBlock {
        let _hold = crate::seeding::hold();
        crate::seeding::eager(self.init_kv_lazy(device))
    }

    fn init_kv_lazy(&self, device: &Device) -> KvBlock {
        KvBlock {
            norm: RmsNormConfig::new(self.attention.d_model)
                .with_epsilon(self.norm_eps)
                .init(device),
            kv: self.attention.init_kv(device),
        }
    }
}

/// The last prefix layer when the suffix has its own blocks (an action
/// expert): nothing reads that layer's prefix outputs, only its keys and
/// values, so it has no queries, output projection or MLP.
#[derive(Module, Debug)]
pub struct KvBlock {
    pub norm: RmsNorm,
    pub kv: KvProjection,
}

impl KvBlock {
    pub fn forward(&self, x: Tensor<3>, start: usize) -> KvCache {
        self.kv.forward(self.norm.forward(x), start)
    }
}

#[derive(Module, Debug)]
pub struct Block {
    pub attn_norm: RmsNorm,
    pub attention: Attention,
    pub mlp_norm: RmsNorm,
    pub gate: Linear,
    pub up: Linear,
    pub down: Linear,
}

impl Block {
    /// See [`Attention::forward`]; returns the output and this call's keys/values.
    pub fn forward(
        &self,
        x: Tensor<3>,
        start: usize,
        past: Option<&KvCache>,
        blocked: Option<Tensor<3, Bool>>,
    ) -> (Tensor<3>, KvCache) {
        let (a, kv) =
            self.attention
                .forward(self.attn_norm.forward(x.clone()), start, past, blocked);
        (self.mlp(x + a), kv)
    }

    /// The MLP on its residual path.
    pub fn mlp(&self, x: Tensor<3>) -> Tensor<3> {
        let h = self.mlp_norm.forward(x.clone());
        x + self
            .down
            .forward(gelu(self.gate.forward(h.clone())) * self.up.forward(h))
    }
}
