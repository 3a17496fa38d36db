//! Attention masks (true = the pair is blocked).

use burn::tensor::{Bool, Device, Tensor};

/// The critic's prefix/suffix pattern over `prefix + suffix` tokens: prefix
/// tokens attend to each other only, suffix tokens to everything. A cached
/// prefix pass therefore equals the joint pass.
pub fn prefix_suffix(
    batch: usize,
    prefix: usize,
    suffix: usize,
    device: &Device,
) -> Tensor<3, Bool> {
    let n = prefix + suffix;
    let mut blocked = vec![false; n * n];
    for row in 0..prefix {
        for col in prefix..n {
            blocked[row * n + col] = true;
        }
    }
    Tensor::<2, Bool>::from_data(burn::tensor::TensorData::new(blocked, [n, n]), device)
        .unsqueeze_dim::<3>(0)
        .repeat_dim(0, batch)
}
