//! π0 and π0.5: PaliGemma over the prefix (camera images, then the prompt),
//! the action expert over the suffix (the noisy action chunk, and for π0 a
//! state token first), one joint pass per flow step. π0.5 conditions the
//! expert's adaptive norms on the flow time; π0 mixes the time into each
//! action token instead. Field names follow the hub's top level (see
//! `load::Names::pi`).

use super::gemma::{Gemma, GemmaConfig};
use super::joint::joint;
use super::paligemma::{PaliGemma, PaliGemmaConfig};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::silu;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};

#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum PiVariant {
    /// A continuous state token in the suffix, the time mixed into each
    /// action token by an MLP, plain norms.
    Pi0,
    /// The state in the prompt, adaRMS norms in the expert conditioned on
    /// the time.
    Pi05,
}

#[derive(Config, Debug)]
pub struct PiConfig {
    pub paligemma: PaliGemmaConfig,
    pub expert: GemmaConfig,
    pub variant: PiVariant,
    /// Actions (and state) padded to this many dimensions.
    #[config(default = 32)]
    pub action_dim: usize,
    #[config(default = 50)]
    pub horizon: usize,
}

impl PiConfig {
    /// The published π0.5: PaliGemma 3B and a Gemma-300M expert with adaRMS.
    pub fn pi05() -> PiConfig {
        PiConfig::new(
            PaliGemmaConfig::paligemma_3b(),
            GemmaConfig::gemma_300m_adaptive(),
            PiVariant::Pi05,
        )
    }

    /// The published π0.
    pub fn pi0() -> PiConfig {
        PiConfig::new(
            PaliGemmaConfig::paligemma_3b(),
            GemmaConfig::gemma_300m(),
            PiVariant::Pi0,
        )
    }

    /// `transformers`' test sizes (see [`PaliGemmaConfig::test_sizes`]) with
    /// an expert of width 16 sharing the heads, 8 action dims, horizon 6.
    pub fn test_sizes(variant: PiVariant) -> PiConfig {
        let pg = PaliGemmaConfig::test_sizes();
        let l = &pg.language;
        let expert = GemmaConfig::new(16, l.layers, l.heads, l.kv_heads, l.head_dim, 24)
            .with_adaptive(variant == PiVariant::Pi05);
        PiConfig::new(pg, expert, variant)
            .with_action_dim(8)
            .with_horizon(6)
    }

    pub fn init(&self, device: &Device) -> PiModel {
        let l = &self.paligemma.language;
        let e = &self.expert;
        assert!(
            l.layers == e.layers
                && l.heads == e.heads
                && l.kv_heads == e.kv_heads
                && l.head_dim == e.head_dim,
            "the action expert must match the language model's layers and heads"
        );
        let w = e.width;
        let lin = |i, o| LinearConfig::new(i, o).init(device);
        let pi05 = self.variant == PiVariant::Pi05;
        PiModel {
            paligemma: self.paligemma.init(device),
            expert: e.init(device),
            action_in_proj: lin(self.action_dim, w),
            action_out_proj: lin(w, self.action_dim),
            time_mlp_in: pi05.then(|| lin(w, w)),
            time_mlp_out: pi05.then(|| lin(w, w)),
            state_proj: (!pi05).then(|| lin(self.action_dim, w)),
            action_time_mlp_in: (!pi05).then(|| lin(2 * w, w)),
            action_time_mlp_out: (!pi05).then(|| lin(w, w)),
            horizon: self.horizon,
        }
    }

    /// Parameters a model of this configuration has, without building it
    /// (the full-size π0.5 has 3.35 billion).
    pub fn num_params(&self) -> usize {
        let v = &self.paligemma.vision;
        let siglip_layer = 4 * (v.width * v.width + v.width) // q, k, v, out
            + v.width * v.mlp + v.mlp + v.mlp * v.width + v.width // MLP
            + 4 * v.width; // two LayerNorms
        let siglip = 3 * v.patch * v.patch * v.width + v.width // patch conv
            + v.tokens() * v.width
            + v.layers * siglip_layer
            + 2 * v.width;
        let gemma = |g: &GemmaConfig| {
            let (q, kv) = (g.heads * g.head_dim, g.kv_heads * g.head_dim);
            let norm = if g.adaptive {
                g.width * 3 * g.width + 3 * g.width
            } else {
                g.width
            };
            let layer =
                g.width * q + 2 * g.width * kv + q * g.width + 3 * g.width * g.mlp + 2 * norm;
            g.vocab * g.width + g.layers * layer + norm
        };
        let (lw, w, a) = (
            self.paligemma.language.width,
            self.expert.width,
            self.action_dim,
        );
        let heads = a * w
            + w
            + w * a
            + a
            + match self.variant {
                PiVariant::Pi05 => 2 * (w * w + w),
                PiVariant::Pi0 => a * w + w + 2 * w * w + w + w * w + w,
            };
        siglip + v.width * lw + lw + gemma(&self.paligemma.language) + gemma(&self.expert) + heads
    }
}

#[derive(Module, Debug)]
pub struct PiModel {
    pub paligemma: PaliGemma,
    pub expert: Gemma,
    pub action_in_proj: Linear,
    pub action_out_proj: Linear,
    pub time_mlp_in: Option<Linear>,
    pub time_mlp_out: Option<Linear>,
    pub state_proj: Option<Linear>,
    pub action_time_mlp_in: Option<Linear>,
    pub action_time_mlp_out: Option<Linear>,
    horizon: usize,
}

/// The prefix as the joint pass takes it: tokens and which are real.
#[derive(Debug, Clone)]
pub struct Prefix {
    /// `[b, p, width]`: each camera's image tokens, then the prompt's.
    pub tokens: Tensor<3>,
    /// `[b][p]`: false for a missing camera's tokens and prompt padding.
    pub valid: Vec<Vec<bool>>,
}

/// The flow time's sinusoidal embedding, `[b, width]`: periods from 4e-3
/// to 4 on a log scale, sines then cosines.
pub fn time_embedding(t: Tensor<1>, width: usize) -> Tensor<2> {
    let half = width / 2;
    let device = t.device();
    let freq: Vec<f32> = (0..half)
        .map(|i| {
            let f = if half > 1 {
                i as f64 / (half - 1) as f64
            } else {
                0.0
            };
            let period = 4e-3 * (4.0f64 / 4e-3).powf(f);
            (2.0 * std::f64::consts::PI / period) as f32
        })
        .collect();
    let freq = Tensor::<1>::from_data(TensorData::new(freq, [half]), &device);
    let x = t.unsqueeze_dim::<2>(1) * freq.unsqueeze_dim::<2>(0);
    Tensor::cat(vec![x.clone().sin(), x.cos()], 1)
}

/// Blocked pairs from per-token flags: `valid`, and `ar` (a token with
/// ar = 1 starts a block that earlier tokens cannot see). Token i sees j
/// iff both are valid and cumsum(ar)[j] ≤ cumsum(ar)[i].
pub fn blocked(valid: &[Vec<bool>], ar: &[bool], device: &Device) -> Tensor<3, Bool> {
    let n = ar.len();
    let mut c = Vec::with_capacity(n);
    let mut sum = 0usize;
    for &a in ar {
        sum += a as usize;
        c.push(sum);
    }
    let mut out = Vec::with_capacity(valid.len() * n * n);
    for v in valid {
        assert_eq!(v.len(), n, "one validity flag per token");
        for i in 0..n {
            for j in 0..n {
                out.push(!(v[i] && v[j] && c[j] <= c[i]));
            }
        }
    }
    Tensor::from_data(TensorData::new(out, [valid.len(), n, n]), device)
}

/// Positions `[b, p + s]` and blocked pairs `[b, p + s, p + s]` of a
/// prefix of these valid tokens, bidirectional, followed by a suffix of
/// real tokens with these ar flags: the joint pass's mask.
pub fn joint_mask(
    prefix_valid: &[Vec<bool>],
    suffix_ar: &[bool],
    device: &Device,
) -> (Tensor<2, Int>, Tensor<3, Bool>) {
    let p = prefix_valid.first().map_or(0, Vec::len);
    let valid: Vec<Vec<bool>> = prefix_valid
        .iter()
        .map(|v| {
            let mut v = v.clone();
            v.extend(std::iter::repeat_n(true, suffix_ar.len()));
            v
        })
        .collect();
    let mut ar = vec![false; p];
    ar.extend_from_slice(suffix_ar);
    (positions(&valid, device), blocked(&valid, &ar, device))
}

/// Positions: the count of valid tokens before each one.
pub fn positions(valid: &[Vec<bool>], device: &Device) -> Tensor<2, Int> {
    let n = valid.first().map_or(0, Vec::len);
    let mut out = Vec::with_capacity(valid.len() * n);
    for v in valid {
        let mut seen = 0i64;
        for &ok in v {
            out.push((seen - 1 + ok as i64).max(0));
            seen += ok as i64;
        }
    }
    Tensor::from_data(TensorData::new(out, [valid.len(), n]), device)
}

impl PiModel {
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Cameras (each `[b, 3, s, s]` in [-1, 1], with which rows have it)
    /// then the prompt's ids `[b, len]` and which are real.
    pub fn embed_prefix(
        &self,
        cameras: &[(Tensor<4>, Vec<bool>)],
        ids: Tensor<2, Int>,
        id_valid: &[Vec<bool>],
    ) -> Prefix {
        let mut tokens = Vec::new();
        let b = ids.dims()[0];
        let mut valid = vec![Vec::new(); b];
        let text = self.paligemma.embed_text(ids);
        for (images, present) in cameras {
            // The tower runs in f32; the language model in its own dtype.
            let t = self
                .paligemma
                .embed_images(images.clone())
                .cast(text.dtype());
            let n = t.dims()[1];
            for (row, v) in valid.iter_mut().enumerate() {
                v.extend(std::iter::repeat_n(present[row], n));
            }
            tokens.push(t);
        }
        tokens.push(text);
        for (v, ids) in valid.iter_mut().zip(id_valid) {
            v.extend_from_slice(ids);
        }
        Prefix {
            tokens: Tensor::cat(tokens, 1),
            valid,
        }
    }

    /// The suffix tokens for noisy actions `x_t` (`[b, H, action_dim]`) at
    /// times `t` (`[b]`), the adaRMS conditioning (π0.5), and the suffix's
    /// ar flags. π0 puts `state` (`[b, action_dim]`) first.
    pub fn embed_suffix(
        &self,
        x_t: Tensor<3>,
        t: Tensor<1>,
        state: Option<Tensor<2>>,
    ) -> (Tensor<3>, Option<Tensor<2>>, Vec<bool>) {
        self.condition_suffix(self.action_in_proj.forward(x_t), t, state)
    }

    /// [`PiModel::embed_suffix`] from suffix tokens already in the expert's
    /// width (`[b, H, w]`): π0.5 turns the time into the adaRMS
    /// conditioning, π0 mixes it into each token and puts the state first.
    /// The critic enters its own tokens here.
    pub fn condition_suffix(
        &self,
        tokens: Tensor<3>,
        t: Tensor<1>,
        state: Option<Tensor<2>>,
    ) -> (Tensor<3>, Option<Tensor<2>>, Vec<bool>) {
        let [b, h, w] = tokens.dims();
        let time = time_embedding(t, w);
        let mut ar = vec![false; h];
        ar[0] = true;
        let (tokens, cond, ar) = match (&self.time_mlp_in, &self.time_mlp_out) {
            (Some(a), Some(o)) => {
                let cond = silu(o.forward(silu(a.forward(time))));
                (tokens, Some(cond), ar)
            }
            _ => {
                let (mi, mo) = (
                    self.action_time_mlp_in
                        .as_ref()
                        .expect("π0's action-time MLP"),
                    self.action_time_mlp_out
                        .as_ref()
                        .expect("π0's action-time MLP"),
                );
                let time = time.unsqueeze_dim::<3>(1).expand([b, h, w]);
                let mixed = mo.forward(silu(mi.forward(Tensor::cat(vec![tokens, time], 2))));
                let state = state.expect("π0 takes the state as a suffix token");
                let s = self
                    .state_proj
                    .as_ref()
                    .expect("π0's state projection")
                    .forward(state)
                    .unsqueeze_dim::<3>(1);
                let mut flags = vec![true];
                flags.extend(ar);
                (Tensor::cat(vec![s, mixed], 1), None, flags)
            }
        };
        (tokens.cast(self.expert_dtype()), cond, ar)
    }

    /// The dtype the action expert computes in (its weights', see
    /// [`super::precision`]).
    pub fn expert_dtype(&self) -> burn::tensor::DType {
        self.expert.layers[0].self_attn.q_proj.weight.val().dtype()
    }

    /// The velocity `[b, H, action_dim]` at `x_t`, `t`: one joint pass of
    /// the prefix and the suffix.
    pub fn velocity(
        &self,
        prefix: &Prefix,
        x_t: Tensor<3>,
        t: Tensor<1>,
        state: Option<Tensor<2>>,
    ) -> Tensor<3> {
        let device = x_t.device();
        let h = x_t.dims()[1];
        let (suffix, cond, suffix_ar) = self.embed_suffix(x_t, t, state);
        let s = suffix_ar.len();
        let (pos, mask) = joint_mask(&prefix.valid, &suffix_ar, &device);
        let (_, out) = joint(
            &self.paligemma.language,
            &self.expert,
            prefix.tokens.clone(),
            suffix,
            pos,
            Some(mask),
            cond.as_ref(),
        );
        let [b, _, w] = out.dims();
        self.action_out_proj.forward(
            out.slice([0..b, s - h..s, 0..w])
                .cast(burn::tensor::DType::F32),
        )
    }
}
