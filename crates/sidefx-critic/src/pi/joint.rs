//! π0's mixture of transformers: the prefix (images and text) runs through
//! PaliGemma's Gemma and the suffix (the action tokens) through the action
//! expert's, layer by layer, each stream with its own norms, projections and
//! MLP, and one attention per layer over both streams' keys and values, at
//! shared positions and under one mask.

use super::gemma::{Gemma, Qkv, attend};
use burn::tensor::{Bool, Int, Tensor};

/// Both streams through every layer. `prefix` `[b, p, w₁]`, `suffix`
/// `[b, s, w₂]`, `positions` `[b, p + s]`, `blocked` `[b, p + s, p + s]`
/// (true = may not attend); `cond` `[b, w₂]` modulates the expert's
/// adaptive norms (π0.5). Returns both streams after their final norms.
pub fn joint(
    lm: &Gemma,
    expert: &Gemma,
    prefix: Tensor<3>,
    suffix: Tensor<3>,
    positions: Tensor<2, Int>,
    blocked: Option<Tensor<3, Bool>>,
    cond: Option<&Tensor<2>>,
) -> (Tensor<3>, Tensor<3>) {
    assert_eq!(
        lm.layers.len(),
        expert.layers.len(),
        "the language model and the action expert must have as many layers"
    );
    let [b, p, _] = prefix.dims();
    let s = suffix.dims()[1];
    let pos_p = positions.clone().narrow(1, 0, p);
    let pos_s = positions.narrow(1, p, s);
    let (mut xp, mut xs) = (prefix, suffix);
    for (a, e) in lm.layers.iter().zip(&expert.layers) {
        let (qp, _) = a.project(xp.clone(), pos_p.clone(), None);
        let (qs, gate) = e.project(xs.clone(), pos_s.clone(), cond);
        let both = Qkv {
            q: Tensor::cat(vec![qp.q, qs.q], 2),
            k: Tensor::cat(vec![qp.k, qs.k], 2),
            v: Tensor::cat(vec![qp.v, qs.v], 2),
        };
        let attended = attend(&both, blocked.clone());
        let width = attended.dims()[2];
        let (ap, as_) = (
            attended.clone().slice([0..b, 0..p, 0..width]),
            attended.slice([0..b, p..p + s, 0..width]),
        );
        xp = a.finish(xp, ap, None, None);
        xs = e.finish(xs, as_, gate, cond);
    }
    (lm.norm.forward(xp), expert.norm.modulated(xs, cond).0)
}
