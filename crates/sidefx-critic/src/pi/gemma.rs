//! Gemma's decoder as PaliGemma and π0/π0.5 use it: RMSNorm scaling by
//! (1 + w) in f32, grouped-query attention with rotary positions (the
//! rotate-half convention, every head dimension, base 10 000) at explicit
//! positions and under an explicit mask, and a tanh-GELU gated MLP. Field
//! names are the hub's. The layer is exposed in halves (norm and project,
//! then finish) so that two weight sets can share one attention per layer.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Embedding, EmbeddingConfig, Linear, LinearConfig};
use burn::tensor::activation::{gelu_approximate, softmax};
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};

/// The value masked logits get, as openpi writes it (f32's lowest, rounded).
const MASKED: f64 = -2.381_976_3e38;

#[derive(Config, Debug)]
pub struct GemmaConfig {
    pub width: usize,
    pub layers: usize,
    pub heads: usize,
    pub kv_heads: usize,
    pub head_dim: usize,
    pub mlp: usize,
    /// Token table rows; 0 = a decoder with no embedding of its own (π0's
    /// action expert).
    #[config(default = 0)]
    pub vocab: usize,
    #[config(default = 1e-6)]
    pub eps: f64,
    #[config(default = 10000.0)]
    pub rope_theta: f64,
    /// π0.5's action expert: every norm is adaptive (adaRMS), modulated by
    /// a conditioning vector of the decoder's width (the flow time's
    /// embedding), and each residual branch is gated by it.
    #[config(default = false)]
    pub adaptive: bool,
}

impl GemmaConfig {
    /// Gemma 2B, PaliGemma's language model.
    pub fn gemma_2b() -> GemmaConfig {
        GemmaConfig::new(2048, 18, 8, 1, 256, 16384).with_vocab(257_152)
    }

    /// Gemma 300M, π0's action expert.
    pub fn gemma_300m() -> GemmaConfig {
        GemmaConfig::new(1024, 18, 8, 1, 256, 4096)
    }

    /// π0.5's action expert: Gemma 300M with adaRMS norms.
    pub fn gemma_300m_adaptive() -> GemmaConfig {
        GemmaConfig::gemma_300m().with_adaptive(true)
    }

    pub fn init(&self, device: &Device) -> Gemma {
        assert!(
            self.kv_heads > 0 && self.heads.is_multiple_of(self.kv_heads),
            "Gemma heads ({}) must be a multiple of its key/value heads ({})",
            self.heads,
            self.kv_heads
        );
        let lin = |i, o| LinearConfig::new(i, o).with_bias(false).init(device);
        let (w, q, kv) = (
            self.width,
            self.heads * self.head_dim,
            self.kv_heads * self.head_dim,
        );
        let norm = || GemmaNorm::new(w, self.eps, self.adaptive, device);
        Gemma {
            embed_tokens: (self.vocab > 0)
                .then(|| EmbeddingConfig::new(self.vocab, w).init(device)),
            layers: (0..self.layers)
                .map(|_| GemmaLayer {
                    input_layernorm: norm(),
                    self_attn: GemmaAttention {
                        q_proj: lin(w, q),
                        k_proj: lin(w, kv),
                        v_proj: lin(w, kv),
                        o_proj: lin(q, w),
                        heads: self.heads,
                        kv_heads: self.kv_heads,
                        head_dim: self.head_dim,
                        rope_theta: self.rope_theta,
                    },
                    post_attention_layernorm: norm(),
                    mlp: GemmaMlp {
                        gate_proj: lin(w, self.mlp),
                        up_proj: lin(w, self.mlp),
                        down_proj: lin(self.mlp, w),
                    },
                })
                .collect(),
            norm: norm(),
        }
    }
}

/// RMSNorm, `x·rsqrt(mean x² + eps)` in f32 whatever the weights' dtype,
/// then either Gemma's `·(1 + w)` (zero weights are the identity, so they
/// start at zero) or, adaptive, `·(1 + scale) + shift` with scale, shift and
/// a residual gate from `dense(cond)`, zero-initialised as π0.5's are.
#[derive(Module, Debug)]
pub struct GemmaNorm {
    pub weight: Option<Param<Tensor<1>>>,
    pub dense: Option<Linear>,
    eps: f64,
}

impl GemmaNorm {
    fn new(width: usize, eps: f64, adaptive: bool, device: &Device) -> GemmaNorm {
        GemmaNorm {
            weight: (!adaptive).then(|| Param::from_tensor(Tensor::zeros([width], device))),
            dense: adaptive.then(|| {
                LinearConfig::new(width, 3 * width)
                    .with_initializer(burn::nn::Initializer::Zeros)
                    .init(device)
            }),
            eps,
        }
    }

    fn rms(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.cast(burn::tensor::DType::F32);
        let rms = (x.clone().powi_scalar(2).mean_dim(2) + self.eps).sqrt();
        x / rms
    }

    /// The plain norm (panics on an adaptive one, which needs `cond`).
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.modulated(x, None).0
    }

    /// The norm and, when adaptive, the residual gate `[b, 1, width]`;
    /// `cond` is `[b, width]`.
    pub fn modulated(
        &self,
        x: Tensor<3>,
        cond: Option<&Tensor<2>>,
    ) -> (Tensor<3>, Option<Tensor<3>>) {
        let dtype = x.dtype();
        let f32 = burn::tensor::DType::F32;
        let n = self.rms(x);
        match (&self.weight, &self.dense) {
            (Some(w), _) => {
                let scale = w.val().cast(f32) + 1.0;
                ((n * scale.unsqueeze_dims::<3>(&[0, 1])).cast(dtype), None)
            }
            (None, Some(dense)) => {
                let cond = cond.expect("an adaptive norm needs the conditioning vector");
                let m = dense.forward(cond.clone()).cast(f32).unsqueeze_dim::<3>(1);
                let width = n.dims()[2];
                let scale = m.clone().narrow(2, 0, width);
                let shift = m.clone().narrow(2, width, width);
                let gate = m.narrow(2, 2 * width, width);
                (
                    (n * (scale + 1.0) + shift).cast(dtype),
                    Some(gate.cast(dtype)),
                )
            }
            (None, None) => unreachable!("a norm has a weight or a modulation"),
        }
    }
}

#[derive(Module, Debug)]
pub struct Gemma {
    pub embed_tokens: Option<Embedding>,
    pub layers: Vec<GemmaLayer>,
    pub norm: GemmaNorm,
}

#[derive(Module, Debug)]
pub struct GemmaLayer {
    pub input_layernorm: GemmaNorm,
    pub self_attn: GemmaAttention,
    pub post_attention_layernorm: GemmaNorm,
    pub mlp: GemmaMlp,
}

#[derive(Module, Debug)]
pub struct GemmaAttention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub o_proj: Linear,
    heads: usize,
    kv_heads: usize,
    head_dim: usize,
    rope_theta: f64,
}

#[derive(Module, Debug)]
pub struct GemmaMlp {
    pub gate_proj: Linear,
    pub up_proj: Linear,
    pub down_proj: Linear,
}

/// Queries `[b, heads, len, hd]` and keys and values `[b, kv_heads, len,
/// hd]` of some tokens, queries and keys rotated to their positions.
#[derive(Debug, Clone)]
pub struct Qkv {
    pub q: Tensor<4>,
    pub k: Tensor<4>,
    pub v: Tensor<4>,
}

impl Gemma {
    /// Token embeddings scaled by √width, as Gemma scales its text.
    pub fn embed(&self, ids: Tensor<2, Int>) -> Tensor<3> {
        let table = self
            .embed_tokens
            .as_ref()
            .expect("this Gemma has no token embedding (an action expert)");
        let width = table.weight.val().dims()[1];
        let x = table.forward(ids);
        // √width rounded to the activations' dtype first, as Gemma does.
        let scale = Tensor::<1>::from_data(
            TensorData::new(vec![(width as f32).sqrt()], [1]),
            &x.device(),
        )
        .cast(x.dtype());
        x * scale.unsqueeze_dims::<3>(&[0, 1])
    }

    /// The decoder on embedded tokens `[b, len, width]` at `positions`
    /// (`[b, len]`); `blocked` (`[b, len, len]`, true = may not attend).
    /// Ends with the final norm.
    pub fn forward(
        &self,
        x: Tensor<3>,
        positions: Tensor<2, Int>,
        blocked: Option<Tensor<3, Bool>>,
        cond: Option<&Tensor<2>>,
    ) -> Tensor<3> {
        let mut x = x;
        for layer in &self.layers {
            let (qkv, gate) = layer.project(x.clone(), positions.clone(), cond);
            let attended = attend(&qkv, blocked.clone());
            x = layer.finish(x, attended, gate, cond);
        }
        self.norm.modulated(x, cond).0
    }
}

impl GemmaLayer {
    /// Pre-attention norm and the projections of `x`'s tokens, and the
    /// attention branch's residual gate when the norms are adaptive.
    pub fn project(
        &self,
        x: Tensor<3>,
        positions: Tensor<2, Int>,
        cond: Option<&Tensor<2>>,
    ) -> (Qkv, Option<Tensor<3>>) {
        let (h, gate) = self.input_layernorm.modulated(x, cond);
        (self.self_attn.project(h, positions), gate)
    }

    /// The rest of the layer given the attention's merged heads
    /// (`[b, len, heads·hd]`, before the output projection).
    pub fn finish(
        &self,
        x: Tensor<3>,
        attended: Tensor<3>,
        gate: Option<Tensor<3>>,
        cond: Option<&Tensor<2>>,
    ) -> Tensor<3> {
        let x = gated(x, self.self_attn.o_proj.forward(attended), gate);
        let (h, gate) = self.post_attention_layernorm.modulated(x.clone(), cond);
        gated(x, self.mlp.forward(h), gate)
    }
}

/// `x + y`, or `x + y·gate` under an adaptive norm.
fn gated(x: Tensor<3>, y: Tensor<3>, gate: Option<Tensor<3>>) -> Tensor<3> {
    match gate {
        Some(g) => x + y * g,
        None => x + y,
    }
}

impl GemmaMlp {
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let gate = gelu_approximate(self.gate_proj.forward(x.clone()));
        self.down_proj.forward(gate * self.up_proj.forward(x))
    }
}

impl GemmaAttention {
    pub fn project(&self, x: Tensor<3>, positions: Tensor<2, Int>) -> Qkv {
        let [b, len, _] = x.dims();
        let split = |t: Tensor<3>, heads| t.reshape([b, len, heads, self.head_dim]).swap_dims(1, 2);
        let (cos, sin) = rotary(positions, self.head_dim, self.rope_theta);
        let q = split(self.q_proj.forward(x.clone()), self.heads);
        let k = split(self.k_proj.forward(x.clone()), self.kv_heads);
        let v = split(self.v_proj.forward(x), self.kv_heads);
        Qkv {
            q: rotate(q, cos.clone(), sin.clone()),
            k: rotate(k, cos, sin),
            v,
        }
    }
}

/// Softmax attention of `qkv.q` over `qkv.k`/`qkv.v` (GQA: query head `h`
/// reads key/value head `h / (heads / kv_heads)`), logits in f32, heads
/// merged back: `[b, len, heads·hd]`.
pub fn attend(qkv: &Qkv, blocked: Option<Tensor<3, Bool>>) -> Tensor<3> {
    let [b, heads, len, hd] = qkv.q.dims();
    let kv_heads = qkv.k.dims()[1];
    let expand = |t: Tensor<4>| {
        let [b, kv, s, hd] = t.dims();
        let rep = heads / kv;
        t.unsqueeze_dim::<5>(2)
            .expand([b, kv, rep, s, hd])
            .reshape([b, kv * rep, s, hd])
    };
    assert!(
        heads.is_multiple_of(kv_heads),
        "{heads} query heads, {kv_heads} key heads"
    );
    let dtype = qkv.q.dtype();
    let f32 = burn::tensor::DType::F32;
    let (k, v) = (expand(qkv.k.clone()), expand(qkv.v.clone()));
    let mut logits =
        qkv.q.clone().cast(f32).matmul(k.cast(f32).swap_dims(2, 3)) * (hd as f64).powf(-0.5);
    if let Some(m) = blocked {
        let m: Tensor<4, Bool> = m.unsqueeze_dim::<4>(1).expand::<4, _>(logits.shape());
        logits = logits.mask_fill(m, MASKED);
    }
    softmax(logits, 3)
        .cast(dtype)
        .matmul(v)
        .swap_dims(1, 2)
        .reshape([b, len, heads * hd])
}

/// cos and sin `[b, 1, len, hd]` of the rotary angles at `positions`,
/// in f32: frequency i (of hd/2) is θ^(−2i/hd), repeated for both halves.
pub fn rotary(positions: Tensor<2, Int>, head_dim: usize, theta: f64) -> (Tensor<4>, Tensor<4>) {
    let device = positions.device();
    let half = head_dim / 2;
    let inv: Vec<f32> = (0..half)
        .map(|i| (1.0 / theta.powf((2 * i) as f64 / head_dim as f64)) as f32)
        .collect();
    let inv = Tensor::<1>::from_data(TensorData::new(inv, [half]), &device);
    let pos = positions.float().cast(burn::tensor::DType::F32);
    let angles = pos.unsqueeze_dim::<3>(2) * inv.unsqueeze_dims::<3>(&[0, 1]);
    let angles = Tensor::cat(vec![angles.clone(), angles], 2).unsqueeze_dim::<4>(1);
    (angles.clone().cos(), angles.sin())
}

/// `x·cos + rotate_half(x)·sin`, rotate_half(x) = (−x₂, x₁) for the two
/// halves of the head dimension; computed in f32.
pub fn rotate(x: Tensor<4>, cos: Tensor<4>, sin: Tensor<4>) -> Tensor<4> {
    let dtype = x.dtype();
    let x = x.cast(burn::tensor::DType::F32);
    let half = x.dims()[3] / 2;
    let first = x.clone().narrow(3, 0, half);
    let second = x.clone().narrow(3, half, half);
    let rotated = Tensor::cat(vec![second.neg(), first], 3);
    (x * cos + rotated * sin).cast(dtype)
}

#[cfg(test)]
impl GemmaNorm {
    /// The same norm made adaptive with `dense` as its modulation.
    pub(super) fn into_adaptive(self, dense: Linear) -> GemmaNorm {
        GemmaNorm {
            weight: None,
            dense: Some(dense),
            eps: self.eps,
        }
    }
}
