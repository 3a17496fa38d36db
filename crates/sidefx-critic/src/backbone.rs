//! A stack of blocks with an encoded-once prefix: `encode_prefix` runs the
//! prefix tokens and keeps every layer's keys and values; `suffix` runs
//! suffix tokens against them. Equal to one joint pass under the
//! prefix/suffix mask (tested), at the cost of the suffix alone.
//!
//! The suffix may have blocks of its own, π0's *action expert*: the same
//! heads and head size (so both streams share each layer's attention) but
//! its own, narrower width. The flow head runs the suffix ten times per
//! chunk and the prefix once, so a narrow expert is where the speed is.

use crate::attention::KvCache;
use crate::block::{Block, BlockConfig, KvBlock};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{RmsNorm, RmsNormConfig};
use burn::tensor::{Bool, Device, Tensor};

#[derive(Config, Debug)]
pub struct BackboneConfig {
    pub block: BlockConfig,
    pub layers: usize,
    /// The suffix's own blocks (an action expert); `None` runs the suffix
    /// through the prefix's blocks. Heads and head size must match `block`.
    #[config(default = "None")]
    pub expert: Option<BlockConfig>,
}

impl BackboneConfig {
    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`crate::seeding`]).
    pub fn init(&self, device: &Device) -> Backbone {
        let _hold = crate::seeding::hold();
        crate::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> Backbone {
        let norm = |b: &BlockConfig| {
            RmsNormConfig::new(b.attention.d_model)
                .with_epsilon(b.norm_eps)
                .init(device)
        };
        match &self.expert {
            None => Backbone {
                blocks: (0..self.layers).map(|_| self.block.init(device)).collect(),
                last_kv: None,
                expert: Vec::new(),
                final_norm: norm(&self.block),
            },
            Some(e) => {
                let (a, b) = (&self.block.attention, &e.attention);
                assert!(
                    a.n_heads == b.n_heads
                        && a.n_kv_heads == b.n_kv_heads
                        && a.head_dim == b.head_dim,
                    "the action expert must have the prefix blocks' heads and head size"
                );
                assert!(self.layers > 0, "a backbone needs at least one layer");
                Backbone {
                    blocks: (1..self.layers).map(|_| self.block.init(device)).collect(),
                    last_kv: Some(self.block.init_kv(device)),
                    expert: (0..self.layers).map(|_| e.init(device)).collect(),
                    final_norm: norm(e),
                }
            }
        }
    }

    /// Width of the suffix stream.
    pub fn suffix_width(&self) -> usize {
        self.expert
            .as_ref()
            .unwrap_or(&self.block)
            .attention
            .d_model
    }
}

#[derive(Module, Debug)]
pub struct Backbone {
    /// Prefix blocks (all layers; without the last under an expert).
    pub blocks: Vec<Block>,
    /// Under an expert: the last prefix layer, keys and values only.
    pub last_kv: Option<KvBlock>,
    /// The action expert's blocks, one per layer (empty without one).
    pub expert: Vec<Block>,
    /// Norm of the suffix stream's output.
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
    /// Blocks the suffix runs through.
    fn suffix_blocks(&self) -> &[Block] {
        if self.expert.is_empty() {
            &self.blocks
        } else {
            &self.expert
        }
    }

    /// Prefix and suffix in one pass, each layer's attention over both
    /// streams under `blocked` (`[batch, p + s, p + s]`), each stream through
    /// its own weights; returns the suffix output. What training a joint
    /// model does; here the reference the cached path is tested against
    /// and the uncached sampler the benchmark times.
    pub fn joint(
        &self,
        prefix: Tensor<3>,
        suffix: Tensor<3>,
        blocked: Option<Tensor<3, Bool>>,
    ) -> Tensor<3> {
        let (p, s) = (prefix.dims()[1], suffix.dims()[1]);
        let (mut xp, mut xs) = (prefix, suffix);
        for (i, sb) in self.suffix_blocks().iter().enumerate() {
            let (qs, kvs) = sb.attention.project(sb.attn_norm.forward(xs.clone()), p);
            let pb = self.blocks.get(i);
            let (qp, kvp) = match (pb, &self.last_kv) {
                (Some(pb), _) => {
                    let (q, kv) = pb.attention.project(pb.attn_norm.forward(xp.clone()), 0);
                    (Some(q), kv)
                }
                (None, Some(last)) => (None, last.forward(xp.clone(), 0)),
                (None, None) => unreachable!("a prefix layer per suffix layer"),
            };
            let kv = kvp.then(&kvs);
            match (pb, qp) {
                (Some(pb), Some(qp)) => {
                    let q = Tensor::cat(vec![qp, qs], 2);
                    let out = sb.attention.attend(q, &kv, blocked.clone());
                    let ap = pb.attention.o.forward(out.clone().narrow(1, 0, p));
                    let as_ = sb.attention.o.forward(out.narrow(1, p, s));
                    xp = pb.mlp(xp + ap);
                    xs = sb.mlp(xs + as_);
                }
                _ => {
                    // The key/value-only layer: only suffix rows are queried.
                    let rows = blocked.clone().map(|m| m.narrow(1, p, s));
                    let out = sb.attention.attend(qs, &kv, rows);
                    xs = sb.mlp(xs + sb.attention.o.forward(out));
                }
            }
        }
        self.final_norm.forward(xs)
    }

    /// Encodes prefix tokens (they attend to each other only): every
    /// layer's keys and values.
    pub fn encode_prefix(&self, x: Tensor<3>) -> PrefixCache {
        self.encode_prefix_with_hidden(x).0
    }

    /// [`Backbone::encode_prefix`], also returning the prefix's hidden
    /// states entering the last layer — the deepest the prefix computes
    /// (under an expert the last layer only gives keys and values). A
    /// policy's observation features are read from here.
    pub fn encode_prefix_with_hidden(&self, x: Tensor<3>) -> (PrefixCache, Tensor<3>) {
        let mut x = x;
        let mut layers = Vec::with_capacity(self.blocks.len() + 1);
        let n = self.blocks.len();
        let mut hidden = None;
        for (i, b) in self.blocks.iter().enumerate() {
            if i + 1 == n && self.last_kv.is_none() {
                hidden = Some(x.clone());
            }
            let (y, kv) = b.forward(x, 0, None, None);
            x = y;
            layers.push(kv);
        }
        if let Some(last) = &self.last_kv {
            layers.push(last.forward(x.clone(), 0));
            hidden = Some(x);
        }
        let hidden = hidden.expect("a backbone has at least one layer");
        (PrefixCache { layers }, hidden)
    }

    /// More prefix tokens, attending to an encoded prefix and to each other
    /// (never the other way round), through the prefix's blocks: the cache
    /// of both. With the observation encoded once and repeated, K chunks'
    /// action tokens extend it as one batch.
    pub fn extend_prefix(&self, x: Tensor<3>, prefix: &PrefixCache) -> PrefixCache {
        let start = prefix.len();
        let mut x = x;
        let mut layers = Vec::with_capacity(prefix.layers.len());
        for (b, past) in self.blocks.iter().zip(&prefix.layers) {
            let (y, kv) = b.forward(x, start, Some(past), None);
            x = y;
            layers.push(past.then(&kv));
        }
        if let Some(last) = &self.last_kv {
            let past = &prefix.layers[self.blocks.len()];
            layers.push(past.then(&last.forward(x, start)));
        }
        PrefixCache { layers }
    }

    /// Suffix tokens attending to the cached prefix and to each other.
    pub fn suffix(&self, x: Tensor<3>, prefix: &PrefixCache) -> Tensor<3> {
        let start = prefix.len();
        let mut x = x;
        for (b, kv) in self.suffix_blocks().iter().zip(&prefix.layers) {
            x = b.forward(x, start, Some(kv), None).0;
        }
        self.final_norm.forward(x)
    }
}
