//! The prefix encoded once: in π0's joint pass the prefix never attends to
//! the suffix, so its keys and values at every layer are the same for every
//! flow step. Encoding them once and running only the expert's suffix
//! against them gives the joint pass's suffix output (tested) at the cost of
//! the suffix alone, which is what makes ten Euler steps affordable on a
//! 2B-parameter prefix.

use super::gemma::{Gemma, Qkv, attend};
use super::model::{blocked, joint_mask, positions};
use burn::tensor::{Bool, Device, Int, Tensor};

/// Every layer's keys and values of an encoded prefix, and which of its
/// tokens are real.
#[derive(Debug, Clone)]
pub struct PrefixKv {
    /// Per layer: keys and values `[b, kv_heads, p, hd]`, rotated keys.
    pub layers: Vec<(Tensor<4>, Tensor<4>)>,
    pub valid: Vec<Vec<bool>>,
}

impl PrefixKv {
    pub fn len(&self) -> usize {
        self.valid.first().map_or(0, Vec::len)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Each row repeated `times` times, consecutively (row i becomes rows
    /// i·times .. i·times + times).
    pub fn repeat_rows(&self, times: usize) -> PrefixKv {
        let rep = |t: &Tensor<4>| {
            let [b, h, p, d] = t.dims();
            t.clone()
                .unsqueeze_dim::<5>(1)
                .expand([b, times, h, p, d])
                .reshape([b * times, h, p, d])
        };
        PrefixKv {
            layers: self.layers.iter().map(|(k, v)| (rep(k), rep(v))).collect(),
            valid: self
                .valid
                .iter()
                .flat_map(|v| std::iter::repeat_n(v.clone(), times))
                .collect(),
        }
    }
}

/// The prefix `[b, p, w]` (bidirectional among its valid tokens) through
/// `lm`: each layer's keys and values. The last layer's MLP is skipped, as
/// nothing reads the prefix's output.
pub fn encode_prefix(lm: &Gemma, tokens: Tensor<3>, valid: &[Vec<bool>]) -> PrefixKv {
    let device = tokens.device();
    let p = tokens.dims()[1];
    let pos = positions(valid, &device);
    let mask = blocked(valid, &vec![false; p], &device);
    let mut x = tokens;
    let n = lm.layers.len();
    let mut layers = Vec::with_capacity(n);
    for (i, layer) in lm.layers.iter().enumerate() {
        let (qkv, _) = layer.project(x.clone(), pos.clone(), None);
        if i + 1 < n {
            let attended = attend(&qkv, Some(mask.clone()));
            x = layer.finish(x, attended, None, None);
        }
        layers.push((qkv.k, qkv.v));
    }
    PrefixKv {
        layers,
        valid: valid.to_vec(),
    }
}

/// Suffix tokens `[b, s, w₂]` (with their `ar` flags, see
/// [`super::model::blocked`]) through `expert` against an encoded prefix:
/// the suffix's output after the final norm, as the joint pass gives it.
pub fn suffix(
    expert: &Gemma,
    prefix: &PrefixKv,
    x: Tensor<3>,
    ar: &[bool],
    cond: Option<&Tensor<2>>,
) -> Tensor<3> {
    let device = x.device();
    let [b, s, _] = x.dims();
    let p = prefix.len();
    let (pos, rows) = suffix_mask(&prefix.valid, ar, &device);
    assert_eq!(pos.dims(), [b, s], "one suffix per prefix row");
    let mut x = x;
    for (layer, (pk, pv)) in expert.layers.iter().zip(&prefix.layers) {
        let (qs, gate) = layer.project(x.clone(), pos.clone(), cond);
        let both = Qkv {
            q: qs.q,
            k: Tensor::cat(vec![pk.clone(), qs.k], 2),
            v: Tensor::cat(vec![pv.clone(), qs.v], 2),
        };
        let attended = attend(&both, Some(rows.clone()));
        x = layer.finish(x, attended, gate, cond);
    }
    debug_assert_eq!(rows.dims()[2], p + s);
    expert.norm.modulated(x, cond).0
}

/// The suffix's positions `[b, s]` and its rows of the joint mask
/// `[b, s, p + s]`, for a suffix of these `ar` flags after a prefix of
/// these valid tokens.
fn suffix_mask(
    valid: &[Vec<bool>],
    ar: &[bool],
    device: &Device,
) -> (Tensor<2, Int>, Tensor<3, Bool>) {
    let (p, s) = (valid.first().map_or(0, Vec::len), ar.len());
    let (pos, rows) = joint_mask(valid, ar, device);
    (pos.narrow(1, p, s), rows.narrow(1, p, s))
}
