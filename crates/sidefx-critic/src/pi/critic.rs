//! The side effect critic on the π0/π0.5 backbone (the paper's §III): the
//! candidate chunk enters the prefix through a new linear layer, one token
//! per action beside the camera and prompt tokens, all attending to each
//! other; the noised per-action score vector enters the expert's H suffix
//! slots through a new input projection (one score per slot), and a new
//! output projection reads each slot's velocity. π0.5's own time MLP and
//! adaRMS carry the flow time, π0's its action-time MLP and state token;
//! everything else is the pretrained model. The flow head integrates
//! `flow_steps` Euler steps against a prefix encoded once; the BCE head
//! reads logits from the same suffix at x = 0, t = 1.

use super::cache::{PrefixKv, encode_prefix, suffix};
use super::joint::joint;
use super::load::Names;
use super::model::{PiConfig, PiModel, joint_mask};
use crate::batch::ModelInput;
use crate::head::{HeadKind, bce_loss, euler, flow_loss, noised};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{DType, Device, Int, Tensor, TensorData};

/// What a π critic's backbone starts from.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum PiInit {
    /// LeRobot's `pi05_base`: robot pretraining, π0.5's architecture.
    Pi05,
    /// LeRobot's `pi0_base`: robot pretraining, π0's architecture.
    Pi0,
    /// A `transformers` PaliGemma checkpoint: no robot pretraining; π0.5's
    /// architecture, its expert and time MLP newly initialised.
    PaliGemma,
    /// Random weights everywhere (tests, timing).
    Random,
}

impl PiInit {
    /// How the file's tensor names map onto a [`crate::model::Critic`]'s.
    pub fn names(self) -> Names {
        match self {
            PiInit::PaliGemma => Names::pi_critic_from_paligemma(),
            _ => Names::pi_critic(),
        }
        .under("pi")
    }

    /// That a load from `path` gave the backbone every weight this
    /// initialisation takes from its file (a π file: all but the critic's
    /// new layers; a PaliGemma checkpoint: its SigLIP, projector and Gemma),
    /// or which it lacks: a file of another kind loads nothing by name.
    pub fn check(
        self,
        path: &std::path::Path,
        report: &super::load::LoadReport,
    ) -> Result<(), super::load::LoadError> {
        let new = ["pi.chunk_in.", "pi.score_in.", "pi.score_out."];
        let lacking: Vec<&String> = report
            .initialised
            .iter()
            .filter(|p| match self {
                PiInit::PaliGemma => p.starts_with("pi.pi.paligemma."),
                _ => !new.iter().any(|n| p.starts_with(n)),
            })
            .collect();
        match lacking.first() {
            None => Ok(()),
            Some(first) => Err(super::load::LoadError::Missing {
                path: path.to_path_buf(),
                first: first.to_string(),
                count: lacking.len(),
            }),
        }
    }

    /// The name of its row in the backbone table.
    pub fn label(self) -> &'static str {
        match self {
            PiInit::Pi05 => "π0.5",
            PiInit::Pi0 => "π0",
            PiInit::PaliGemma => "PaliGemma (no robot pretraining)",
            PiInit::Random => "random initialisation",
        }
    }
}

/// The π backbone of a [`crate::model::CriticConfig`]: the model, what
/// initialises it, the tokenizer and which parts train.
#[derive(Config, Debug)]
pub struct PiBackboneConfig {
    pub model: PiConfig,
    pub init: PiInit,
    /// The safetensors file the backbone is loaded from when training
    /// starts (none: random weights).
    #[config(default = "None")]
    pub init_file: Option<String>,
    /// PaliGemma's `tokenizer.json`, whole, so that a checkpoint carries
    /// the tokenizer it was trained with.
    pub tokenizer: String,
    /// Prompt length in tokens (π0.5's is 200).
    #[config(default = 200)]
    pub prompt_len: usize,
    /// See [`PiCriticConfig::suffix_actions`].
    #[config(default = false)]
    pub suffix_actions: bool,
    /// The SigLIP tower and projector do not train.
    #[config(default = false)]
    pub freeze_vision: bool,
    /// PaliGemma's language model (and the token table) does not train.
    #[config(default = false)]
    pub freeze_language: bool,
    /// The language model and the expert in bf16 (see
    /// [`super::precision`]): half the memory of their weights.
    #[config(default = false)]
    pub bf16: bool,
}

impl PiBackboneConfig {
    /// The critic module's configuration with the critic's head settings.
    pub fn critic(
        &self,
        head: HeadKind,
        action_conditioning: bool,
        flow_steps: usize,
    ) -> PiCriticConfig {
        PiCriticConfig::new(self.model.clone(), head)
            .with_action_conditioning(action_conditioning)
            .with_flow_steps(flow_steps)
            .with_suffix_actions(self.suffix_actions)
    }
}

#[derive(Config, Debug)]
pub struct PiCriticConfig {
    pub pi: PiConfig,
    pub head: HeadKind,
    /// Off = the scene-only critic: no chunk tokens in the prefix (with a
    /// PaliGemma initialisation, the stand-in for the paper's fine-tuned
    /// VLM baseline).
    #[config(default = true)]
    pub action_conditioning: bool,
    /// Euler steps of the flow sampler (the paper's default is 10).
    #[config(default = 10)]
    pub flow_steps: usize,
    /// With action conditioning: each suffix slot also carries its own
    /// candidate action through the pretrained `action_in_proj` (which maps
    /// actions into the expert's width already). Off is the paper's.
    #[config(default = false)]
    pub suffix_actions: bool,
}

impl PiCriticConfig {
    /// The critic with freshly initialised weights everywhere.
    pub fn init(&self, device: &Device) -> PiCritic {
        self.wrap(self.pi.init(device), device)
    }

    /// The critic's new layers around `pi` (a loaded backbone).
    pub fn wrap(&self, pi: PiModel, device: &Device) -> PiCritic {
        let (lw, w, a) = self.widths();
        let lin = |i, o| LinearConfig::new(i, o).init(device);
        PiCritic {
            pi,
            chunk_in: self.action_conditioning.then(|| lin(a, lw)),
            score_in: lin(1, w),
            score_out: lin(w, 1),
            head: self.head,
            action_conditioning: self.action_conditioning,
            flow_steps: self.flow_steps,
            suffix_actions: self.action_conditioning && self.suffix_actions,
        }
    }

    /// Language model width, expert width, action dims.
    fn widths(&self) -> (usize, usize, usize) {
        (
            self.pi.paligemma.language.width,
            self.pi.expert.width,
            self.pi.action_dim,
        )
    }

    /// Parameters the critic adds to its backbone: the chunk projection
    /// (action dims → the language model's width) and the score's input and
    /// output projections (1 → the expert's width → 1), with biases.
    pub fn new_params(&self) -> usize {
        let (lw, w, a) = self.widths();
        let chunk = if self.action_conditioning {
            a * lw + lw
        } else {
            0
        };
        chunk + (w + w) + (w + 1)
    }

    /// Parameters of the whole critic.
    pub fn num_params(&self) -> usize {
        self.pi.num_params() + self.new_params()
    }
}

#[derive(Module, Debug)]
pub struct PiCritic {
    pub pi: PiModel,
    /// The candidate chunk into the prefix, one token per action.
    pub chunk_in: Option<Linear>,
    /// Each slot's noised score into the expert's width.
    pub score_in: Linear,
    /// Each slot's velocity (flow) or logit (BCE).
    pub score_out: Linear,
    #[module(skip)]
    head: HeadKind,
    action_conditioning: bool,
    flow_steps: usize,
    suffix_actions: bool,
}

/// A batch as the π critic takes it, already normalised and padded.
#[derive(Debug, Clone)]
pub struct PiInput {
    /// Per camera: images `[b, 3, s, s]` in [-1, 1] and which rows have it.
    pub cameras: Vec<(Tensor<4>, Vec<bool>)>,
    /// The prompt's token ids `[b, len]` and which are real.
    pub ids: Tensor<2, Int>,
    pub id_valid: Vec<Vec<bool>>,
    /// `[b, action_dim]` (π0's state token; π0.5 reads the state in the
    /// prompt).
    pub state: Tensor<2>,
    /// `[b, H, action_dim]`.
    pub actions: Tensor<3>,
}

impl PiInput {
    pub fn batch(&self) -> usize {
        self.id_valid.len()
    }

    /// Every row repeated `times` times, consecutively.
    pub fn repeat_rows(&self, times: usize) -> PiInput {
        let b = self.batch();
        let idx: Vec<i64> = (0..b as i64)
            .flat_map(|i| std::iter::repeat_n(i, times))
            .collect();
        let idx =
            Tensor::<1, Int>::from_data(TensorData::new(idx, [b * times]), &self.ids.device());
        let rows = |v: &[bool]| -> Vec<bool> {
            v.iter()
                .flat_map(|&x| std::iter::repeat_n(x, times))
                .collect()
        };
        PiInput {
            cameras: self
                .cameras
                .iter()
                .map(|(im, present)| (im.clone().select(0, idx.clone()), rows(present)))
                .collect(),
            ids: self.ids.clone().select(0, idx.clone()),
            id_valid: self
                .id_valid
                .iter()
                .flat_map(|v| std::iter::repeat_n(v.clone(), times))
                .collect(),
            state: self.state.clone().select(0, idx.clone()),
            actions: self.actions.clone().select(0, idx),
        }
    }
}

impl PiInput {
    /// The small critic's batch as this backbone takes it: each camera's
    /// values from [0, 1] to [-1, 1]; the text is already the prompt's ids
    /// (the processor's, 0 = padding); state and actions zero-padded to
    /// `action_dim`.
    pub fn from_model_input(x: &ModelInput, action_dim: usize) -> PiInput {
        let [b, c, ch, s, _] = x.images.dims();
        let cameras = (0..c)
            .map(|i| {
                let im = x.images.clone().narrow(1, i, 1).reshape([b, ch, s, s]);
                (im * 2.0 - 1.0, vec![true; b])
            })
            .collect();
        let ids = x.text.clone();
        let flat: Vec<i64> = ids
            .to_data()
            .convert::<i64>()
            .try_to_vec::<i64>()
            .expect("integer ids");
        let len = ids.dims()[1];
        let id_valid = flat
            .chunks(len.max(1))
            .map(|r| r.iter().map(|&i| i != 0).collect())
            .collect();
        PiInput {
            cameras,
            ids,
            id_valid,
            state: pad_last(x.state.clone(), action_dim),
            actions: pad_last(x.actions.clone(), action_dim),
        }
    }
}

/// Zeros appended along the last dimension up to `dim`.
pub fn pad_last<const D: usize>(x: Tensor<D>, dim: usize) -> Tensor<D> {
    let mut shape = x.dims();
    let have = shape[D - 1];
    assert!(
        have <= dim,
        "{have} dimensions; the π backbone takes at most {dim}"
    );
    if have == dim {
        return x;
    }
    shape[D - 1] = dim - have;
    let zeros = Tensor::zeros(shape, &x.device());
    Tensor::cat(vec![x, zeros], D - 1)
}

/// An encoded prefix and what the suffix takes from the input with it.
#[derive(Debug, Clone)]
pub struct PiPrefix {
    pub kv: PrefixKv,
    /// π0's state token input `[b, action_dim]`.
    state: Option<Tensor<2>>,
    /// The candidate actions in the expert's width `[b, H, w]` (see
    /// [`PiCriticConfig::suffix_actions`]).
    actions: Option<Tensor<3>>,
}

impl PiCritic {
    /// The same critic sampling its flow in `steps` Euler steps.
    pub fn with_flow_steps(mut self, steps: usize) -> PiCritic {
        self.flow_steps = steps.max(1);
        self
    }

    pub fn head(&self) -> HeadKind {
        self.head
    }

    /// Stops the vision tower (with the projector) and/or the language
    /// model from training.
    pub fn frozen(mut self, vision: bool, language: bool) -> PiCritic {
        if vision {
            self.pi.paligemma.vision = self.pi.paligemma.vision.no_grad();
            self.pi.paligemma.projector = self.pi.paligemma.projector.no_grad();
        }
        if language {
            self.pi.paligemma.language = self.pi.paligemma.language.no_grad();
        }
        self
    }

    /// [`PiCritic::scores`] without the prefix cache (one joint pass per
    /// Euler step), for timing what the cache saves.
    pub fn scores_uncached(&self, x: &PiInput, noise: Tensor<2>) -> Tensor<2> {
        match self.head {
            HeadKind::Bce => {
                let [b, h] = noise.dims();
                let device = noise.device();
                sigmoid(self.velocity_uncached(
                    x,
                    Tensor::zeros([b, h], &device),
                    Tensor::ones([b], &device),
                ))
            }
            HeadKind::Flow => euler(noise, self.flow_steps, |x_t, t| {
                self.velocity_uncached(x, x_t, t)
            })
            .clamp(0.0, 1.0),
        }
    }

    /// The precision the model runs at, whatever dtypes a loaded file had:
    /// every weight f32, or with `bf16` the language model's and the
    /// expert's weights bf16 but their norms (see [`super::precision`]).
    /// Each tensor is cast once, from its own dtype to its final one: a
    /// bf16 file never passes through an f32 copy of the whole model.
    pub fn with_precision(mut self, bf16: bool) -> PiCritic {
        use super::precision::{cast_all, cast_gemma};
        if !bf16 {
            return cast_all(self, DType::F32);
        }
        let f32 = DType::F32;
        let f = |l: Linear| cast_all(l, f32);
        let mut p = self.pi;
        p.paligemma.vision = cast_all(p.paligemma.vision, f32);
        p.paligemma.projector = f(p.paligemma.projector);
        p.paligemma.language = cast_gemma(p.paligemma.language, DType::BF16);
        p.expert = cast_gemma(p.expert, DType::BF16);
        p.action_in_proj = f(p.action_in_proj);
        p.action_out_proj = f(p.action_out_proj);
        p.time_mlp_in = p.time_mlp_in.map(f);
        p.time_mlp_out = p.time_mlp_out.map(f);
        p.state_proj = p.state_proj.map(f);
        p.action_time_mlp_in = p.action_time_mlp_in.map(f);
        p.action_time_mlp_out = p.action_time_mlp_out.map(f);
        self.pi = p;
        self.chunk_in = self.chunk_in.map(|l| cast_all(l, f32));
        self.score_in = cast_all(self.score_in, f32);
        self.score_out = cast_all(self.score_out, f32);
        self
    }

    /// The language model and the expert in bf16 (see
    /// [`super::precision`]); everything else as it is.
    pub fn into_bf16(mut self) -> PiCritic {
        use super::precision::cast_gemma;
        self.pi.paligemma.language = cast_gemma(self.pi.paligemma.language, DType::BF16);
        self.pi.expert = cast_gemma(self.pi.expert, DType::BF16);
        self
    }

    /// This critic on another backbone of the same shape.
    pub fn with_backbone(self, pi: PiModel) -> PiCritic {
        PiCritic { pi, ..self }
    }

    pub fn horizon(&self) -> usize {
        self.pi.horizon()
    }

    /// The dims actions and state are padded to: `action_in_proj`'s input
    /// (burn's Linear weight is `[in, out]`).
    pub fn action_dim(&self) -> usize {
        self.pi.action_in_proj.weight.val().dims()[0]
    }

    /// The prefix tokens `[b, p, lw]` (cameras, prompt, then the chunk) and
    /// which are real.
    pub fn prefix_tokens(&self, x: &PiInput) -> (Tensor<3>, Vec<Vec<bool>>) {
        let pre = self.pi.embed_prefix(&x.cameras, x.ids.clone(), &x.id_valid);
        match &self.chunk_in {
            Some(chunk) => {
                let tokens = chunk.forward(x.actions.clone()).cast(pre.tokens.dtype());
                let h = tokens.dims()[1];
                let valid = pre
                    .valid
                    .into_iter()
                    .map(|mut v| {
                        v.extend(std::iter::repeat_n(true, h));
                        v
                    })
                    .collect();
                (Tensor::cat(vec![pre.tokens, tokens], 1), valid)
            }
            None => (pre.tokens, pre.valid),
        }
    }

    /// Encodes the prefix once.
    pub fn encode(&self, x: &PiInput) -> PiPrefix {
        let (tokens, valid) = self.prefix_tokens(x);
        PiPrefix {
            kv: encode_prefix(&self.pi.paligemma.language, tokens, &valid),
            state: self.state(x),
            actions: self.slot_actions(x),
        }
    }

    fn state(&self, x: &PiInput) -> Option<Tensor<2>> {
        (self.pi.state_proj.is_some()).then(|| x.state.clone())
    }

    fn slot_actions(&self, x: &PiInput) -> Option<Tensor<3>> {
        self.suffix_actions
            .then(|| self.pi.action_in_proj.forward(x.actions.clone()))
    }

    /// The suffix (tokens, adaRMS conditioning, ar flags) for noised scores
    /// `x_t` `[b, H]` at flow times `t` `[b]`.
    fn suffix_input(
        &self,
        x_t: Tensor<2>,
        t: Tensor<1>,
        state: Option<Tensor<2>>,
        actions: Option<Tensor<3>>,
    ) -> (Tensor<3>, Option<Tensor<2>>, Vec<bool>) {
        let mut tokens = self.score_in.forward(x_t.unsqueeze_dim::<3>(2));
        if let Some(a) = actions {
            tokens = tokens + a;
        }
        self.pi.condition_suffix(tokens, t, state)
    }

    /// The H slots' outputs `[b, H]` from the expert's suffix output.
    fn read_out(&self, out: Tensor<3>) -> Tensor<2> {
        let [b, s, w] = out.dims();
        let h = self.horizon();
        self.score_out
            .forward(out.slice([0..b, s - h..s, 0..w]).cast(DType::F32))
            .reshape([b, h])
    }

    /// The velocity of every action's score at `x_t` `[b, H]`, `t` `[b]`.
    pub fn velocity(&self, prefix: &PiPrefix, x_t: Tensor<2>, t: Tensor<1>) -> Tensor<2> {
        let (tokens, cond, ar) =
            self.suffix_input(x_t, t, prefix.state.clone(), prefix.actions.clone());
        self.read_out(suffix(
            &self.pi.expert,
            &prefix.kv,
            tokens,
            &ar,
            cond.as_ref(),
        ))
    }

    /// [`PiCritic::velocity`] without the cache: one joint pass of prefix
    /// and suffix, as π0 trains. The reference the cached path is tested
    /// against.
    pub fn velocity_uncached(&self, x: &PiInput, x_t: Tensor<2>, t: Tensor<1>) -> Tensor<2> {
        let device = x_t.device();
        let (prefix, valid) = self.prefix_tokens(x);
        let (tokens, cond, suffix_ar) =
            self.suffix_input(x_t, t, self.state(x), self.slot_actions(x));
        let (pos, mask) = joint_mask(&valid, &suffix_ar, &device);
        let (_, out) = joint(
            &self.pi.paligemma.language,
            &self.pi.expert,
            prefix,
            tokens,
            pos,
            Some(mask),
            cond.as_ref(),
        );
        self.read_out(out)
    }

    /// BCE head: per-action logits `[b, H]`.
    pub fn logits(&self, prefix: &PiPrefix) -> Tensor<2> {
        let b = prefix.kv.valid.len();
        let device = self.score_in.weight.device();
        let x = Tensor::zeros([b, self.horizon()], &device);
        self.velocity(prefix, x, Tensor::ones([b], &device))
    }

    /// Per-action scores in [0, 1] from an encoded prefix; `noise` `[b, H]`.
    pub fn scores_from(&self, prefix: &PiPrefix, noise: Tensor<2>) -> Tensor<2> {
        self.endpoints_from(prefix, noise).clamp(0.0, 1.0)
    }

    /// [`PiCritic::scores_from`] before the flow's end is clamped to [0, 1].
    pub fn endpoints_from(&self, prefix: &PiPrefix, noise: Tensor<2>) -> Tensor<2> {
        match self.head {
            HeadKind::Bce => sigmoid(self.logits(prefix)),
            HeadKind::Flow => euler(noise, self.flow_steps, |x_t, t| {
                self.velocity(prefix, x_t, t)
            }),
        }
    }

    pub fn scores(&self, x: &PiInput, noise: Tensor<2>) -> Tensor<2> {
        self.scores_from(&self.encode(x), noise)
    }

    /// Scores K candidate chunks (`[K, H, action_dim]`) for one observation
    /// (`obs` with batch 1; its actions are ignored), `noise` `[K, H]`. With
    /// action conditioning each chunk is part of its own prefix, so the K
    /// prefixes are encoded as one batch; without, one prefix serves all K.
    pub fn score_candidates(
        &self,
        obs: &PiInput,
        candidates: Tensor<3>,
        noise: Tensor<2>,
    ) -> Tensor<2> {
        self.candidate_endpoints(obs, candidates, noise)
            .clamp(0.0, 1.0)
    }

    /// [`PiCritic::score_candidates`] before the clamp to [0, 1].
    pub fn candidate_endpoints(
        &self,
        obs: &PiInput,
        candidates: Tensor<3>,
        noise: Tensor<2>,
    ) -> Tensor<2> {
        let k = candidates.dims()[0];
        let prefix = if self.action_conditioning {
            let x = PiInput {
                actions: candidates,
                ..obs.repeat_rows(k)
            };
            self.encode(&x)
        } else {
            let p = self.encode(obs);
            PiPrefix {
                kv: p.kv.repeat_rows(k),
                state: p.state.map(|s| s.repeat_dim(0, k)),
                actions: None,
            }
        };
        self.endpoints_from(&prefix, noise)
    }

    /// Training loss on labels `y` (`[b, H]`, 0/1) where `mask` is 1, the
    /// small critic's heads and conventions (see [`crate::model::Critic::loss`]).
    pub fn loss(
        &self,
        x: &PiInput,
        y: Tensor<2>,
        mask: Tensor<2>,
        noise: Tensor<2>,
        t: Tensor<1>,
        pos_weight: f64,
    ) -> Tensor<1> {
        let prefix = self.encode(x);
        match self.head {
            HeadKind::Flow => {
                let x_t = noised(&y, &noise, &t);
                flow_loss(self.velocity(&prefix, x_t, t), noise, y, mask, None)
            }
            HeadKind::Bce => bce_loss(self.logits(&prefix), y, mask, pos_weight),
        }
    }
}
