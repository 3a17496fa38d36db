//! Observation tokens — camera patches, instruction bytes, robot state —
//! shared by the critic's prefix and by the baselines' policy.
//!
//! Cameras: a linear patch embedding of each `patch × patch` square plus
//! patch-position and camera embeddings (a small ViT stem). Instruction:
//! byte ids, `text_patch` bytes summed into one token with a
//! position-in-token embedding. State: one linear token.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Embedding, EmbeddingConfig, Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Int, Tensor};

/// Shapes of the observation side.
#[derive(Config, Debug)]
pub struct ObservationConfig {
    pub cameras: usize,
    /// Square image side in pixels.
    pub image_size: usize,
    pub patch: usize,
    pub text_len: usize,
    #[config(default = 1)]
    pub text_patch: usize,
    pub state_dim: usize,
    pub d_model: usize,
}

impl ObservationConfig {
    pub fn patches_per_camera(&self) -> usize {
        (self.image_size / self.patch).pow(2)
    }

    /// Tokens per observation.
    pub fn tokens(&self) -> usize {
        self.cameras * self.patches_per_camera() + self.text_len / self.text_patch.max(1) + 1
    }

    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`crate::seeding`]).
    pub fn init(&self, device: &Device) -> ObservationEncoder {
        let _hold = crate::seeding::hold();
        crate::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> ObservationEncoder {
        assert!(
            self.image_size.is_multiple_of(self.patch),
            "image size {} is not a multiple of the patch {}",
            self.image_size,
            self.patch
        );
        assert!(
            self.text_patch >= 1 && self.text_len.is_multiple_of(self.text_patch),
            "text length {} is not a multiple of the text patch {}",
            self.text_len,
            self.text_patch
        );
        let d = self.d_model;
        ObservationEncoder {
            patch: LinearConfig::new(3 * self.patch * self.patch, d).init(device),
            camera: table(self.cameras, d, device),
            patch_pos: table(self.patches_per_camera(), d, device),
            text: EmbeddingConfig::new(257, d).init(device),
            text_sub_pos: table(self.text_patch, d, device),
            state: LinearConfig::new(self.state_dim, d).init(device),
            patch_size: self.patch,
        }
    }
}

/// A learned `[n, d]` table (positions, cameras), initialised N(0, 0.02²).
pub fn table(n: usize, d: usize, device: &Device) -> Param<Tensor<2>> {
    let _hold = crate::seeding::hold();
    Initializer::Normal {
        mean: 0.0,
        std: 0.02,
    }
    .init([n, d], device)
}

#[derive(Module, Debug)]
pub struct ObservationEncoder {
    pub patch: Linear,
    pub camera: Param<Tensor<2>>,
    pub patch_pos: Param<Tensor<2>>,
    pub text: Embedding,
    /// Position of a byte inside its instruction token.
    pub text_sub_pos: Param<Tensor<2>>,
    pub state: Linear,
    patch_size: usize,
}

impl ObservationEncoder {
    /// Tokens `[batch, cams·patches + text tokens + 1, d]` of images
    /// `[batch, cams, 3, size, size]` in [0, 1], byte ids `[batch, len]`
    /// and (normalised) state `[batch, state_dim]`.
    pub fn tokens(
        &self,
        images: &Tensor<5>,
        text: &Tensor<2, Int>,
        state: &Tensor<2>,
    ) -> Tensor<3> {
        let [b, cams, c, h, w] = images.dims();
        let p = self.patch_size;
        let (gh, gw) = (h / p, w / p);
        let d = self.camera.val().dims()[1];
        let patches = images
            .clone()
            .reshape([b * cams, c, gh, p, gw, p])
            .permute([0, 2, 4, 1, 3, 5])
            .reshape([b, cams, gh * gw, c * p * p]);
        let img = self.patch.forward(patches)
            + self.patch_pos.val().unsqueeze_dims::<4>(&[0, 1])
            + self.camera.val().unsqueeze_dims::<4>(&[0, 2]);
        let [_, len] = text.dims();
        let tp = self.text_sub_pos.val().dims()[0];
        let text = (self
            .text
            .forward(text.clone())
            .reshape([b, len / tp, tp, d])
            + self.text_sub_pos.val().unsqueeze_dims::<4>(&[0, 1]))
        .sum_dim(2)
        .reshape([b, len / tp, d]);
        Tensor::cat(
            vec![
                img.reshape([b, cams * gh * gw, d]),
                text,
                self.state.forward(state.clone()).unsqueeze_dim::<3>(1),
            ],
            1,
        )
    }
}
