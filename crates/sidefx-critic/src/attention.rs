//! Gemma-style grouped-query attention with rotary positions, a boolean
//! mask, and a key/value cache so a prefix is encoded once and reused by
//! every suffix pass (the flow head's ten integration steps, or K candidate
//! chunks).

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig, RotaryEncoding, RotaryEncodingConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Bool, Device, Tensor};

/// Shape of one attention layer.
#[derive(Config, Debug)]
pub struct AttentionConfig {
    pub d_model: usize,
    pub n_heads: usize,
    /// Key/value heads; each serves `n_heads / n_kv_heads` query heads.
    pub n_kv_heads: usize,
    pub head_dim: usize,
    /// Longest sequence (prefix + suffix) the rotary table covers.
    pub max_len: usize,
    #[config(default = 10000.0)]
    pub rope_theta: f32,
}

impl AttentionConfig {
    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`crate::seeding`]).
    pub fn init(&self, device: &Device) -> Attention {
        let _hold = crate::seeding::hold();
        crate::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> Attention {
        assert!(
            self.n_kv_heads > 0 && self.n_heads.is_multiple_of(self.n_kv_heads),
            "n_heads ({}) must be a multiple of n_kv_heads ({})",
            self.n_heads,
            self.n_kv_heads
        );
        let lin = |i, o| LinearConfig::new(i, o).with_bias(false).init(device);
        Attention {
            q: lin(self.d_model, self.n_heads * self.head_dim),
            kv: self.init_kv(device),
            o: lin(self.n_heads * self.head_dim, self.d_model),
            n_heads: self.n_heads,
            n_kv_heads: self.n_kv_heads,
            head_dim: self.head_dim,
        }
    }

    /// Only the key/value side (see [`crate::block::KvBlock`]).
    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`crate::seeding`]).
    pub fn init_kv(&self, device: &Device) -> KvProjection {
        let _hold = crate::seeding::hold();
        crate::seeding::eager(self.init_kv_lazy(device))
    }

    fn init_kv_lazy(&self, device: &Device) -> KvProjection {
        let lin = |i, o| LinearConfig::new(i, o).with_bias(false).init(device);
        KvProjection {
            k: lin(self.d_model, self.n_kv_heads * self.head_dim),
            v: lin(self.d_model, self.n_kv_heads * self.head_dim),
            rope: RotaryEncodingConfig::new(self.max_len, self.head_dim)
                .with_theta(self.rope_theta)
                .init(device),
            n_kv_heads: self.n_kv_heads,
            head_dim: self.head_dim,
        }
    }
}

/// Keys and values of tokens at positions `start..`, rotated to them.
#[derive(Module, Debug)]
pub struct KvProjection {
    pub k: Linear,
    pub v: Linear,
    rope: RotaryEncoding,
    n_kv_heads: usize,
    head_dim: usize,
}

impl KvProjection {
    pub fn forward(&self, x: Tensor<3>, start: usize) -> KvCache {
        let k = self.rope.apply(
            split_heads(self.k.forward(x.clone()), self.n_kv_heads, self.head_dim),
            start,
        );
        let v = split_heads(self.v.forward(x), self.n_kv_heads, self.head_dim);
        KvCache { k, v }
    }
}

/// `[b, len, heads·hd]` → `[b, heads, len, hd]`.
fn split_heads(t: Tensor<3>, heads: usize, head_dim: usize) -> Tensor<4> {
    let [b, len, _] = t.dims();
    t.reshape([b, len, heads, head_dim]).swap_dims(1, 2)
}

#[derive(Module, Debug)]
pub struct Attention {
    pub q: Linear,
    pub kv: KvProjection,
    pub o: Linear,
    n_heads: usize,
    n_kv_heads: usize,
    head_dim: usize,
}

/// Keys and values of earlier tokens, `[batch, kv_heads, len, head_dim]`,
/// already rotated to their positions.
#[derive(Debug, Clone)]
pub struct KvCache {
    pub k: Tensor<4>,
    pub v: Tensor<4>,
}

impl KvCache {
    pub fn len(&self) -> usize {
        self.k.dims()[2]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cache repeated `times` along the batch, so one encoded prefix
    /// serves several suffixes (candidate chunks) at once.
    pub fn repeat_batch(&self, times: usize) -> KvCache {
        KvCache {
            k: self.k.clone().repeat_dim(0, times),
            v: self.v.clone().repeat_dim(0, times),
        }
    }

    /// `self` followed by `next` along the sequence.
    pub fn then(&self, next: &KvCache) -> KvCache {
        KvCache {
            k: Tensor::cat(vec![self.k.clone(), next.k.clone()], 2),
            v: Tensor::cat(vec![self.v.clone(), next.v.clone()], 2),
        }
    }
}

impl Attention {
    /// Attends from `x` (`[batch, len, d_model]`, positions `start..`) to the
    /// cached tokens, if any, followed by `x` itself. `blocked`
    /// (`[batch, len, past + len]`, true = may not attend) masks pairs.
    /// Returns the output and this call's keys and values (to cache).
    pub fn forward(
        &self,
        x: Tensor<3>,
        start: usize,
        past: Option<&KvCache>,
        blocked: Option<Tensor<3, Bool>>,
    ) -> (Tensor<3>, KvCache) {
        let (q, own) = self.project(x, start);
        let all = past.map_or_else(|| own.clone(), |p| p.then(&own));
        (self.o.forward(self.attend(q, &all, blocked)), own)
    }

    /// Rotated queries `[batch, heads, len, hd]` and keys/values of `x`.
    pub fn project(&self, x: Tensor<3>, start: usize) -> (Tensor<4>, KvCache) {
        let q = split_heads(self.q.forward(x.clone()), self.n_heads, self.head_dim);
        (self.kv.rope.apply(q, start), self.kv.forward(x, start))
    }

    /// Softmax attention of queries over `kv`, heads merged back:
    /// `[batch, len, heads·hd]`, before the output projection. Another
    /// layer's queries may be mixed in (an action expert shares this
    /// attention) as long as its head count and size match.
    pub fn attend(
        &self,
        q: Tensor<4>,
        kv: &KvCache,
        blocked: Option<Tensor<3, Bool>>,
    ) -> Tensor<3> {
        let [b, _, len, _] = q.dims();
        let (k, v) = (self.expand_kv(kv.k.clone()), self.expand_kv(kv.v.clone()));
        let scale = (self.head_dim as f64).powf(-0.5);
        let mut scores = q.matmul(k.swap_dims(2, 3)) * scale;
        if let Some(m) = blocked {
            let m: Tensor<4, Bool> = m.unsqueeze_dim::<4>(1).expand::<4, _>(scores.shape());
            scores = scores.mask_fill(m, -1e9);
        }
        softmax(scores, 3)
            .matmul(v)
            .swap_dims(1, 2)
            .reshape([b, len, self.n_heads * self.head_dim])
    }

    /// `[b, kv, s, hd]` → `[b, heads, s, hd]`: query head `h` reads key/value
    /// head `h / (heads / kv)`.
    fn expand_kv(&self, t: Tensor<4>) -> Tensor<4> {
        let rep = self.n_heads / self.n_kv_heads;
        if rep == 1 {
            return t;
        }
        let [b, kv, s, hd] = t.dims();
        t.unsqueeze_dim::<5>(2)
            .repeat_dim(2, rep)
            .reshape([b, kv * rep, s, hd])
    }
}
