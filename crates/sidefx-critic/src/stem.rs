//! A convolutional camera stem, beside the linear patch embedding.
//!
//! ResNet-style stages with GroupNorm (batch statistics would tie a chunk's
//! score to its batch-mates, and policies trained from scratch such as ACT
//! and Diffusion Policy use GroupNorm for that reason): each stage halves
//! the image with a strided 3×3 convolution, and all but the first (at full
//! resolution, where it would cost most) add a residual block of two 3×3
//! convolutions. After `log2(patch)` stages the grid is the patch
//! embedding's, so the stem's channels at each cell become that cell's
//! token and the rest of the model is unchanged. Convolutions see edges and
//! small objects that a linear map of a 16×16 square must learn pixel by
//! pixel.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

/// How camera images become tokens.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum CameraStem {
    /// One linear map of each `patch × patch` square (a ViT stem).
    Patches,
    /// Strided residual convolutions down to the same grid ([`ConvStem`]).
    Conv,
    /// The same with two coordinate channels (each pixel's column and row
    /// in [-1, 1]) beside the colour ones, as CoordConv: a convolution
    /// cannot otherwise tell where on the image it is, which regressing
    /// positions needs.
    ConvCoords,
}

impl CameraStem {
    /// Whether this is a convolutional stem, with or without coordinates.
    pub fn is_conv(self) -> bool {
        matches!(self, CameraStem::Conv | CameraStem::ConvCoords)
    }
}

/// Channels of stage `i`.
fn channels(i: usize) -> usize {
    (16 << i).min(64)
}

fn conv(c_in: usize, c_out: usize, stride: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([c_in, c_out], [3, 3])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
        .with_bias(false)
        .init(device)
}

fn norm(c: usize, device: &Device) -> GroupNorm {
    GroupNormConfig::new((c / 4).min(8), c).init(device)
}

/// Channels of the stages' output for a `patch`-pixel grid.
pub fn out_channels(patch: usize) -> usize {
    channels(patch.trailing_zeros() as usize - 1)
}

/// The stem of a `patch`-pixel grid with `d`-wide tokens; `coords` adds
/// the coordinate channels ([`CameraStem::ConvCoords`]).
pub fn init(patch: usize, d: usize, coords: bool, device: &Device) -> ConvStem {
    assert!(
        patch.is_power_of_two() && patch >= 2,
        "a convolutional stem halves the image down to the patch grid: the patch ({patch}) must be a power of two"
    );
    let n = patch.trailing_zeros() as usize;
    let mut stages = Vec::with_capacity(n);
    for i in 0..n {
        let c_in = match i {
            0 => 3 + 2 * coords as usize,
            _ => channels(i - 1),
        };
        let c = channels(i);
        stages.push(Stage {
            down: conv(c_in, c, 2, device),
            down_norm: norm(c, device),
            residual: (i > 0).then(|| Residual {
                a: conv(c, c, 1, device),
                a_norm: norm(c, device),
                b: conv(c, c, 1, device),
                b_norm: norm(c, device),
            }),
        });
    }
    ConvStem {
        stages,
        out: LinearConfig::new(channels(n - 1), d).init(device),
        coords,
    }
}

#[derive(Module, Debug)]
pub struct ConvStem {
    stages: Vec<Stage>,
    /// Channels of a grid cell to its token.
    out: Linear,
    /// Coordinate channels beside the colours.
    coords: bool,
}

#[derive(Module, Debug)]
struct Stage {
    down: Conv2d,
    down_norm: GroupNorm,
    residual: Option<Residual>,
}

#[derive(Module, Debug)]
struct Residual {
    a: Conv2d,
    a_norm: GroupNorm,
    b: Conv2d,
    b_norm: GroupNorm,
}

impl ConvStem {
    /// This stem with `from`'s convolutional stages (its map to tokens
    /// kept): a pretrained encoder's ([`crate::perception`]).
    pub fn with_stages_of(mut self, from: &ConvStem) -> Result<ConvStem, String> {
        if from.stages.len() != self.stages.len() || from.coords != self.coords {
            return Err(format!(
                "{} stages{} where the critic's stem has {}{}",
                from.stages.len(),
                if from.coords { " with coordinates" } else { "" },
                self.stages.len(),
                if self.coords { " with coordinates" } else { "" },
            ));
        }
        self.stages = from.stages.clone();
        Ok(self)
    }

    /// This stem with its stages kept from training (the map to tokens
    /// still trains).
    pub fn with_frozen_stages(mut self) -> ConvStem {
        self.stages = self.stages.no_grad();
        self
    }

    /// Tokens `[n, cells, d]` of images `[n, 3, h, w]`, cells row-major as
    /// the patch embedding orders them.
    pub fn forward(&self, images: Tensor<4>) -> Tensor<3> {
        self.tokens_of(self.stage_features(images))
    }

    /// What the stages make of images `[n, 3, h, w]`: `[n, channels, h /
    /// patch, w / patch]`.
    pub fn stage_features(&self, images: Tensor<4>) -> Tensor<4> {
        let mut x = match self.coords {
            true => with_coordinates(images),
            false => images,
        };
        for s in &self.stages {
            x = relu(s.down_norm.forward(s.down.forward(x)));
            if let Some(r) = &s.residual {
                let y = relu(r.a_norm.forward(r.a.forward(x.clone())));
                let y = r.b_norm.forward(r.b.forward(y));
                x = relu(x + y);
            }
        }
        x
    }

    /// Tokens `[n, cells, d]` of stage features `[n, channels, rows,
    /// columns]` ([`ConvStem::stage_features`]).
    pub fn tokens_of(&self, x: Tensor<4>) -> Tensor<3> {
        let [n, c, gh, gw] = x.dims();
        let cells = x.permute([0, 2, 3, 1]).reshape([n, gh * gw, c]);
        self.out.forward(cells)
    }
}

/// Images `[n, 3, h, w]` with each pixel's column and row in [-1, 1] as
/// two more channels.
pub(crate) fn with_coordinates(images: Tensor<4>) -> Tensor<4> {
    let [n, _, h, w] = images.dims();
    let device = images.device();
    let at = |i: usize, across: usize| (2 * i + 1) as f32 / across as f32 - 1.0;
    let mut grid = Vec::with_capacity(2 * h * w);
    grid.extend((0..h * w).map(|k| at(k % w, w)));
    grid.extend((0..h * w).map(|k| at(k / w, h)));
    let grid = Tensor::<4>::from_data(burn::tensor::TensorData::new(grid, [1, 2, h, w]), &device);
    Tensor::cat(vec![images, grid.repeat_dim(0, n)], 1)
}
