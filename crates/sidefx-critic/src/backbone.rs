//! A stack of blocks with an encoded-once prefix: `encode_prefix` runs the
//! prefix tokens and keeps every layer's keys and values; `suffix` runs
//! suffix tokens against them. Equal to one joint pass under the
//! prefix/suffix mask (tested), at the cost of the suffix alone.

use crate::attention::KvCache;
use crate::block::{Block, BlockConfig};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{RmsNorm, RmsNormConfig};
use burn::tensor::{Bool, Device, Tensor};

#[derive(Config, Debug)]
pub struct BackboneConfig {
    pub block: BlockConfig,
    pub layers: usize,
}

impl BackboneConfig {
    pub fn init(&self, device: &Device) -> Backbone {
        Backbone {
            blocks: (0..self.layers).map(|_| self.block.init(device)).collect(),
            final_norm: RmsNormConfig::new(self.block.attention.d_model)
                .with_epsilon(self.block.norm_eps)
                .init(device),
        }
    }
}

#[derive(Module, Debug)]
pub struct Backbone {
    pub blocks: Vec<Block>,
    pub final_norm: RmsNorm,
}

/// Every layer's keys and values of an encoded prefix.
#[derive(Debug, Clone)]
pub struct PrefixCache {
    pub layers: Vec<KvCache>,
}

impl PrefixCache {
    /// Prefix length in tokens.
    pub fn len(&self) -> usize {
        self.layers.first().map_or(0, KvCache::len)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cache repeated along the batch (one prefix, several suffixes).
    pub fn repeat_batch(&self, times: usize) -> PrefixCache {
        PrefixCache {
            layers: self.layers.iter().map(|c| c.repeat_batch(times)).collect(),
        }
    }
}

impl Backbone {
    /// All tokens at once; `blocked` as in [`crate::attention::Attention::forward`].
    pub fn joint(&self, x: Tensor<3>, blocked: Option<Tensor<3, Bool>>) -> Tensor<3> {
        let mut x = x;
        for b in &self.blocks {
            x = b.forward(x, 0, None, blocked.clone()).0;
        }
        self.final_norm.forward(x)
    }

    /// Encodes prefix tokens (they attend to each other only).
    pub fn encode_prefix(&self, x: Tensor<3>) -> (Tensor<3>, PrefixCache) {
        let mut x = x;
        let mut layers = Vec::with_capacity(self.blocks.len());
        for b in &self.blocks {
            let (y, kv) = b.forward(x, 0, None, None);
            x = y;
            layers.push(kv);
        }
        (self.final_norm.forward(x), PrefixCache { layers })
    }

    /// Suffix tokens attending to the cached prefix and to each other.
    pub fn suffix(&self, x: Tensor<3>, prefix: &PrefixCache) -> Tensor<3> {
        let start = prefix.len();
        let mut x = x;
        for (b, kv) in self.blocks.iter().zip(&prefix.layers) {
            x = b.forward(x, start, Some(kv), None).0;
        }
        self.final_norm.forward(x)
    }
}
