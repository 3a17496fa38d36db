//! PaliGemma as π0 and π0.5 embed their prefix with it: SigLIP tokens
//! through a linear projector to the language model's width (not rescaled,
//! unlike `transformers`' PaliGemma), text tokens through Gemma's tied
//! embedding scaled by √width, and the Gemma decoder over both.

use super::gemma::{Gemma, GemmaConfig};
use super::siglip::{SiglipConfig, SiglipVision};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::{Device, Int, Tensor};

#[derive(Config, Debug)]
pub struct PaliGemmaConfig {
    pub vision: SiglipConfig,
    pub language: GemmaConfig,
}

impl PaliGemmaConfig {
    /// PaliGemma 3B at 224 px: So400m/14 and Gemma 2B.
    pub fn paligemma_3b() -> PaliGemmaConfig {
        PaliGemmaConfig::new(SiglipConfig::so400m(), GemmaConfig::gemma_2b())
    }

    /// `transformers`' test sizes (the parity fixtures'): SigLIP image 20,
    /// patch 5, width 32; Gemma vocab 99, width 32, 2 layers, 4 heads, one
    /// key/value head of 8.
    pub fn test_sizes() -> PaliGemmaConfig {
        PaliGemmaConfig::new(
            SiglipConfig::new(32, 2, 4, 37, 20, 5),
            GemmaConfig::new(32, 2, 4, 1, 8, 37).with_vocab(99),
        )
    }

    pub fn init(&self, device: &Device) -> PaliGemma {
        PaliGemma {
            vision: self.vision.init(device),
            projector: LinearConfig::new(self.vision.width, self.language.width).init(device),
            language: self.language.init(device),
        }
    }
}

#[derive(Module, Debug)]
pub struct PaliGemma {
    pub vision: SiglipVision,
    pub projector: Linear,
    pub language: Gemma,
}

impl PaliGemma {
    /// Images `[b, 3, s, s]` in [-1, 1] → prefix tokens `[b, n, width]`.
    pub fn embed_images(&self, images: Tensor<4>) -> Tensor<3> {
        self.projector.forward(self.vision.forward(images))
    }

    /// Token ids `[b, len]` → prefix tokens `[b, len, width]`.
    pub fn embed_text(&self, ids: Tensor<2, Int>) -> Tensor<3> {
        self.language.embed(ids)
    }
}
