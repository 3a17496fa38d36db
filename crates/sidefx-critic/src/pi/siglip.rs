//! SigLIP's vision tower as PaliGemma (and so π0 and π0.5) uses it: a
//! patch convolution, learned position embeddings, pre-LayerNorm encoder
//! layers with biased multi-head attention and a tanh-GELU MLP, a final
//! LayerNorm, and no pooling head. Field names are the hub's, so a
//! checkpoint loads by name.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{gelu_approximate, softmax};
use burn::tensor::{Device, Tensor};

#[derive(Config, Debug)]
pub struct SiglipConfig {
    pub width: usize,
    pub layers: usize,
    pub heads: usize,
    pub mlp: usize,
    /// Square input side in pixels.
    pub image_size: usize,
    pub patch: usize,
    #[config(default = 1e-6)]
    pub eps: f64,
}

impl SiglipConfig {
    /// So400m/14 at 224 px, PaliGemma's and π0.5's tower: 256 tokens.
    pub fn so400m() -> SiglipConfig {
        SiglipConfig::new(1152, 27, 16, 4304, 224, 14)
    }

    pub fn tokens(&self) -> usize {
        (self.image_size / self.patch).pow(2)
    }

    pub fn init(&self, device: &Device) -> SiglipVision {
        assert!(
            self.width.is_multiple_of(self.heads),
            "SigLIP width {} is not a multiple of its {} heads",
            self.width,
            self.heads
        );
        let lin = |i, o| LinearConfig::new(i, o).init(device);
        let norm = || {
            LayerNormConfig::new(self.width)
                .with_epsilon(self.eps)
                .init(device)
        };
        SiglipVision {
            embeddings: SiglipEmbeddings {
                patch_embedding: Conv2dConfig::new([3, self.width], [self.patch, self.patch])
                    .with_stride([self.patch, self.patch])
                    .init(device),
                position_embedding: EmbeddingConfig::new(self.tokens(), self.width).init(device),
            },
            encoder: SiglipEncoder {
                layers: (0..self.layers)
                    .map(|_| SiglipLayer {
                        layer_norm1: norm(),
                        self_attn: SiglipAttention {
                            q_proj: lin(self.width, self.width),
                            k_proj: lin(self.width, self.width),
                            v_proj: lin(self.width, self.width),
                            out_proj: lin(self.width, self.width),
                            heads: self.heads,
                        },
                        layer_norm2: norm(),
                        mlp: SiglipMlp {
                            fc1: lin(self.width, self.mlp),
                            fc2: lin(self.mlp, self.width),
                        },
                    })
                    .collect(),
            },
            post_layernorm: norm(),
        }
    }
}

#[derive(Module, Debug)]
pub struct SiglipVision {
    pub embeddings: SiglipEmbeddings,
    pub encoder: SiglipEncoder,
    pub post_layernorm: LayerNorm,
}

#[derive(Module, Debug)]
pub struct SiglipEmbeddings {
    pub patch_embedding: Conv2d,
    pub position_embedding: Embedding,
}

#[derive(Module, Debug)]
pub struct SiglipEncoder {
    pub layers: Vec<SiglipLayer>,
}

#[derive(Module, Debug)]
pub struct SiglipLayer {
    pub layer_norm1: LayerNorm,
    pub self_attn: SiglipAttention,
    pub layer_norm2: LayerNorm,
    pub mlp: SiglipMlp,
}

#[derive(Module, Debug)]
pub struct SiglipAttention {
    pub q_proj: Linear,
    pub k_proj: Linear,
    pub v_proj: Linear,
    pub out_proj: Linear,
    heads: usize,
}

#[derive(Module, Debug)]
pub struct SiglipMlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

impl SiglipVision {
    /// Images `[b, 3, s, s]` in [-1, 1] → tokens `[b, (s/patch)², width]`.
    pub fn forward(&self, images: Tensor<4>) -> Tensor<3> {
        let mut x = self.embeddings.forward(images);
        for layer in &self.encoder.layers {
            x = layer.forward(x);
        }
        self.post_layernorm.forward(x)
    }
}

impl SiglipEmbeddings {
    fn forward(&self, images: Tensor<4>) -> Tensor<3> {
        let patches = self.patch_embedding.forward(images);
        let [b, width, h, w] = patches.dims();
        let tokens = patches.reshape([b, width, h * w]).swap_dims(1, 2);
        let positions = self.position_embedding.weight.val();
        assert_eq!(
            positions.dims()[0],
            h * w,
            "the image gives {} patches, the position table has {}",
            h * w,
            positions.dims()[0]
        );
        tokens + positions.unsqueeze_dim::<3>(0)
    }
}

impl SiglipLayer {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() + self.self_attn.forward(self.layer_norm1.forward(x));
        let h = self.layer_norm2.forward(x.clone());
        x + self
            .mlp
            .fc2
            .forward(gelu_approximate(self.mlp.fc1.forward(h)))
    }
}

impl SiglipAttention {
    /// Full (bidirectional) attention over the image's own tokens.
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, n, width] = x.dims();
        let hd = width / self.heads;
        let split = |t: Tensor<3>| t.reshape([b, n, self.heads, hd]).swap_dims(1, 2);
        let q = split(self.q_proj.forward(x.clone()));
        let k = split(self.k_proj.forward(x.clone()));
        let v = split(self.v_proj.forward(x));
        let scores = q.matmul(k.swap_dims(2, 3)) * (hd as f64).powf(-0.5);
        let out = softmax(scores, 3)
            .matmul(v)
            .swap_dims(1, 2)
            .reshape([b, n, width]);
        self.out_proj.forward(out)
    }
}
