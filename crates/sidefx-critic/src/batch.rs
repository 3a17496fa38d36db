//! A batch as every critic takes it: camera images, instruction ids, state
//! and the candidate chunk, already normalised.

use burn::tensor::{Int, Tensor};

/// Byte id of padding; bytes are shifted by one.
pub const PAD: i64 = 0;

/// A batch of observations and candidate chunks, already normalised.
#[derive(Debug, Clone)]
pub struct ModelInput {
    /// `[batch, cameras, 3, size, size]`, values in [0, 1].
    pub images: Tensor<5>,
    /// `[batch, text_len]` byte ids (byte + 1; 0 = padding), or on the π
    /// backbone the prompt's token ids (0 = padding).
    pub text: Tensor<2, Int>,
    /// `[batch, state_dim]`.
    pub state: Tensor<2>,
    /// `[batch, horizon, action_dim]`.
    pub actions: Tensor<3>,
    /// `[batch, environment]`, for a critic of environment state.
    pub environment: Option<Tensor<2>>,
    /// `[batch, cameras, channels, rows, columns]`: what the camera stem's
    /// fixed stages make of `images`, computed once per training frame
    /// (see [`crate::perception`]); `None` runs the stages on the images.
    pub camera_features: Option<Tensor<5>>,
}

/// Instruction bytes as ids, cut or padded to `len`.
pub fn text_ids(instruction: &str, len: usize) -> Vec<i64> {
    let mut ids: Vec<i64> = instruction
        .bytes()
        .take(len)
        .map(|b| b as i64 + 1)
        .collect();
    ids.resize(len, PAD);
    ids
}
