//! Observation tokens — camera patches, instruction bytes, robot state —
//! shared by the critic's prefix and by the baselines' policy.
//!
//! Cameras: a linear patch embedding of each `patch × patch` square, or a
//! convolutional stem down to the same grid ([`crate::stem`]), plus
//! patch-position and camera embeddings. Instruction:
//! byte ids, `text_patch` bytes summed into one token with a
//! position-in-token embedding. State: one linear token. Environment
//! state (a privileged critic's view of the scene as numbers, no cameras):
//! the vector cut into `environment_token`-wide slots, one linear token
//! each plus a slot embedding, so each object of the scene is a token.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Embedding, EmbeddingConfig, Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Int, Tensor};

use crate::stem::{CameraStem, ConvStem};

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
    /// Numbers of environment state (0 = none).
    #[config(default = 0)]
    pub environment: usize,
    /// Numbers per environment token.
    #[config(default = 1)]
    pub environment_token: usize,
    /// How camera images become tokens.
    #[config(default = "CameraStem::Patches")]
    pub stem: CameraStem,
}

impl ObservationConfig {
    pub fn patches_per_camera(&self) -> usize {
        (self.image_size / self.patch).pow(2)
    }

    pub fn environment_tokens(&self) -> usize {
        self.environment / self.environment_token.max(1)
    }

    /// Tokens per observation.
    pub fn tokens(&self) -> usize {
        self.cameras * self.patches_per_camera()
            + self.text_len / self.text_patch.max(1)
            + 1
            + self.environment_tokens()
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
        assert!(
            self.environment_token >= 1 && self.environment.is_multiple_of(self.environment_token),
            "environment state of {} is not a multiple of its token width {}",
            self.environment,
            self.environment_token
        );
        let d = self.d_model;
        let cams = self.cameras > 0;
        let env = self.environment > 0;
        let conv = cams && self.stem.is_conv();
        ObservationEncoder {
            patch: (cams && !conv)
                .then(|| LinearConfig::new(3 * self.patch * self.patch, d).init(device)),
            conv: conv.then(|| {
                crate::stem::init(self.patch, d, self.stem == CameraStem::ConvCoords, device)
            }),
            camera: cams.then(|| table(self.cameras, d, device)),
            patch_pos: cams.then(|| table(self.patches_per_camera(), d, device)),
            text: EmbeddingConfig::new(257, d).init(device),
            text_sub_pos: table(self.text_patch, d, device),
            state: LinearConfig::new(self.state_dim, d).init(device),
            environment: env.then(|| LinearConfig::new(self.environment_token, d).init(device)),
            environment_pos: env.then(|| table(self.environment_tokens(), d, device)),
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
    /// Camera patches (none without cameras or with the conv stem).
    pub patch: Option<Linear>,
    /// The convolutional stem, when the config asks for it.
    pub conv: Option<ConvStem>,
    pub camera: Option<Param<Tensor<2>>>,
    pub patch_pos: Option<Param<Tensor<2>>>,
    pub text: Embedding,
    /// Position of a byte inside its instruction token.
    pub text_sub_pos: Param<Tensor<2>>,
    pub state: Linear,
    /// Environment-state slots (none without environment state).
    pub environment: Option<Linear>,
    pub environment_pos: Option<Param<Tensor<2>>>,
    patch_size: usize,
}

impl ObservationEncoder {
    /// Tokens `[batch, cams·patches + text tokens + 1 (+ environment
    /// tokens), d]` of images `[batch, cams, 3, size, size]` in [0, 1], byte
    /// ids `[batch, len]`, (normalised) state `[batch, state_dim]` and, for
    /// a critic that reads it, environment state `[batch, environment]`.
    /// `features` are the conv stem's stage features of `images` when
    /// computed already (see [`crate::batch::ModelInput::camera_features`]).
    pub fn tokens(
        &self,
        images: &Tensor<5>,
        features: Option<&Tensor<5>>,
        text: &Tensor<2, Int>,
        state: &Tensor<2>,
        environment: Option<&Tensor<2>>,
    ) -> Tensor<3> {
        let [b, len] = text.dims();
        let d = self.text_sub_pos.val().dims()[1];
        let mut parts = Vec::with_capacity(4);
        if let (Some(camera), Some(pos)) = (&self.camera, &self.patch_pos) {
            let [_, cams, c, h, w] = images.dims();
            let p = self.patch_size;
            let (gh, gw) = (h / p, w / p);
            let cells = match (&self.patch, &self.conv) {
                (Some(patch), _) => patch.forward(
                    images
                        .clone()
                        .reshape([b * cams, c, gh, p, gw, p])
                        .permute([0, 2, 4, 1, 3, 5])
                        .reshape([b, cams, gh * gw, c * p * p]),
                ),
                (None, Some(stem)) => match features {
                    Some(f) => {
                        let [_, _, fc, fh, fw] = f.dims();
                        stem.tokens_of(f.clone().reshape([b * cams, fc, fh, fw]))
                    }
                    None => stem.forward(images.clone().reshape([b * cams, c, h, w])),
                }
                .reshape([b, cams, gh * gw, d]),
                (None, None) => unreachable!("a camera critic has a camera stem"),
            };
            let img = cells
                + pos.val().unsqueeze_dims::<4>(&[0, 1])
                + camera.val().unsqueeze_dims::<4>(&[0, 2]);
            parts.push(img.reshape([b, cams * gh * gw, d]));
        }
        let tp = self.text_sub_pos.val().dims()[0];
        let text = (self
            .text
            .forward(text.clone())
            .reshape([b, len / tp, tp, d])
            + self.text_sub_pos.val().unsqueeze_dims::<4>(&[0, 1]))
        .sum_dim(2)
        .reshape([b, len / tp, d]);
        parts.push(text);
        parts.push(self.state.forward(state.clone()).unsqueeze_dim::<3>(1));
        if let (Some(lin), Some(pos)) = (&self.environment, &self.environment_pos) {
            let env = environment.expect("a critic of environment state is given it");
            let slots = pos.val().dims()[0];
            let [_, n] = env.dims();
            let tokens = lin.forward(env.clone().reshape([b, slots, n / slots]))
                + pos.val().unsqueeze_dim::<3>(0);
            parts.push(tokens);
        }
        Tensor::cat(parts, 1)
    }
}
