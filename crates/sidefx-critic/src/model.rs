//! The critic: prefix tokens (camera patches, instruction bytes, robot
//! state, and — with action conditioning — one token per candidate action)
//! through the backbone once; a suffix of one token per action that either
//! carries the flow-matching state (the paper's default head) or a learned
//! query (the BCE head).

use crate::backbone::{Backbone, BackboneConfig, PrefixCache};
pub use crate::batch::{ModelInput, PAD, text_ids};
use crate::encoder::{ObservationConfig, ObservationEncoder, table};
pub use crate::head::{HeadKind, bce_loss, euler, flow_loss, noised};
use crate::pi::critic::{PiBackboneConfig, PiCritic, PiCriticConfig, PiInput};
use crate::pi::load::{LoadError, LoadReport};
use crate::stem::{CameraStem, ConvStem};
use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};
use std::path::Path;

/// How the prefix's observation and action tokens attend to each other.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum PrefixLayout {
    /// Every prefix token attends to every other (the paper's).
    Joint,
    /// The observation tokens attend only to themselves and the action
    /// tokens to the observation and to each other, so one encoded
    /// observation serves every candidate chunk.
    Staged,
}

/// Shape of the critic and its inputs.
#[derive(Config, Debug)]
pub struct CriticConfig {
    pub backbone: BackboneConfig,
    pub cameras: usize,
    /// Square image side in pixels.
    pub image_size: usize,
    pub patch: usize,
    /// Instruction bytes kept (longer text is cut, shorter padded).
    pub text_len: usize,
    /// Bytes per instruction token: each token sums the embeddings of this
    /// many consecutive bytes plus a position-in-token embedding (the text
    /// analogue of an image patch), cutting the prefix for small models.
    #[config(default = 1)]
    pub text_patch: usize,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Actions per chunk (H).
    pub horizon: usize,
    pub head: HeadKind,
    /// Off = a scene-only critic that never sees the candidate actions.
    #[config(default = true)]
    pub action_conditioning: bool,
    /// Euler steps of the flow sampler (the paper's default is 10).
    #[config(default = 10)]
    pub flow_steps: usize,
    /// Off (π0.5): the output projection predicts the velocity. On: it
    /// predicts the clean score ŷ and the velocity is `(x_t − ŷ)/t`, the
    /// exact velocity when ŷ is right. The loss and the sampler are the
    /// same; the network no longer has to carry the noise through itself,
    /// only what the observation says about y.
    #[config(default = false)]
    pub flow_predicts_score: bool,
    /// With action conditioning: each suffix token also carries its own
    /// candidate action (a linear projection), so the head that scores
    /// action i sees it directly instead of finding its prefix token.
    #[config(default = true)]
    pub suffix_actions: bool,
    /// Consecutive actions per prefix action token (the action analogue of
    /// an image patch). 1 is the paper's one token per action. Must divide
    /// the horizon.
    #[config(default = 1)]
    pub action_patch: usize,
    /// Consecutive actions per suffix token: each reads out the scores of
    /// the actions it covers. The flow head runs the suffix ten times per
    /// chunk, so p actions per token cut most of a chunk's scoring cost by
    /// about p. 1 is the paper's. Must divide the horizon.
    #[config(default = 1)]
    pub suffix_patch: usize,
    /// How the prefix's tokens attend to each other (see [`PrefixLayout`]).
    #[config(default = "PrefixLayout::Joint")]
    pub prefix_layout: PrefixLayout,
    /// Numbers of environment state the critic reads (0 = none; see
    /// [`ObservationConfig::environment`]).
    #[config(default = 0)]
    pub environment: usize,
    /// Numbers per environment token (one object of the scene).
    #[config(default = 1)]
    pub environment_token: usize,
    /// How camera images become tokens (see [`crate::stem`]).
    #[config(default = "CameraStem::Patches")]
    pub camera_stem: CameraStem,
    /// Numbers of environment state the critic learns to predict from its
    /// camera tokens while it trains — an auxiliary target that tells the
    /// encoder what a scene is made of (0 = none). It never reads them:
    /// scoring needs cameras only.
    #[config(default = 0)]
    pub aux_environment: usize,
    /// Weight of that target's mean squared error beside the head's loss.
    #[config(default = 1.0)]
    pub aux_weight: f64,
    /// The π0/π0.5 backbone instead of the small one: then `backbone`,
    /// the patches, layouts, stems and environment inputs above are unused;
    /// the cameras are SigLIP's size, the text is the prompt's tokens, and
    /// the head, action conditioning and flow steps are this config's.
    #[config(default = "None")]
    pub pi: Option<PiBackboneConfig>,
}

/// Bound of the auxiliary target's normalised values (see
/// [`Critic::loss`]).
pub const AUX_CLIP: f64 = 3.0;

impl CriticConfig {
    /// A preset: `d` wide, `layers` deep, on `image`-pixel cameras.
    #[allow(clippy::too_many_arguments)]
    fn preset(
        head: HeadKind,
        d: usize,
        heads: usize,
        kv: usize,
        layers: usize,
        image: usize,
        patch: usize,
        (text, text_patch): (usize, usize),
    ) -> Self {
        let (cameras, horizon) = (2, sidefx_core::DEFAULT_HORIZON);
        let max_len = cameras * (image / patch).pow(2) + text / text_patch + 1 + 2 * horizon;
        let hd = d / heads;
        let attention = crate::attention::AttentionConfig::new(d, heads, kv, hd, max_len);
        let block = crate::block::BlockConfig::new(attention, 4 * d);
        // π0.5's proportions: a half-width action expert sharing the heads.
        let expert = crate::attention::AttentionConfig::new(d / 2, heads, kv, hd, max_len);
        let expert = crate::block::BlockConfig::new(expert, 2 * d);
        CriticConfig::new(
            BackboneConfig::new(block, layers).with_expert(Some(expert)),
            cameras,
            image,
            patch,
            text,
            7,
            7,
            horizon,
            head,
        )
        .with_text_patch(text_patch)
    }

    /// The critic on the π backbone `pi`, for `cameras` cameras of a
    /// dataset with these state and action sizes (at most the backbone's
    /// action dims; zero-padded). The small backbone's fields keep the tiny
    /// preset's values and are unused.
    pub fn on_pi(pi: PiBackboneConfig, head: HeadKind, cameras: usize) -> Self {
        let v = &pi.model.paligemma.vision;
        let mut cfg = Self::tiny(head);
        cfg.cameras = cameras;
        cfg.image_size = v.image_size;
        cfg.patch = v.patch;
        cfg.text_len = pi.prompt_len;
        cfg.text_patch = 1;
        cfg.horizon = pi.model.horizon;
        cfg.suffix_actions = pi.suffix_actions;
        cfg.pi = Some(pi);
        cfg
    }

    /// The π critic module's configuration, on the π backbone.
    pub fn pi_critic(&self) -> Option<PiCriticConfig> {
        self.pi
            .as_ref()
            .map(|p| p.critic(self.head, self.action_conditioning, self.flow_steps))
    }

    /// That the dataset's sizes fit the π backbone, or why not.
    pub fn check_pi(&self) -> Result<(), String> {
        let Some(p) = &self.pi else { return Ok(()) };
        let a = p.model.action_dim;
        if self.action_dim > a || self.state_dim > a {
            return Err(format!(
                "state ({}) and action ({}) dimensions must be at most the π backbone's {a}",
                self.state_dim, self.action_dim
            ));
        }
        if self.horizon != p.model.horizon {
            return Err(format!(
                "the horizon {} is not the π backbone's {}",
                self.horizon, p.model.horizon
            ));
        }
        if self.environment > 0 || self.cameras == 0 {
            return Err("the π backbone reads cameras, not the scene's state".into());
        }
        Ok(())
    }

    /// For tests: trains in seconds.
    pub fn tiny(head: HeadKind) -> Self {
        Self::preset(head, 32, 4, 2, 2, 16, 8, (16, 2))
    }

    /// The CPU default: 64×64 cameras in 16×16 patches, 48 instruction
    /// bytes in 12 tokens, 4 layers of width 64 and a 32-wide action
    /// expert (≈0.25 M parameters) —
    /// sized so that training runs at a useful speed on two cores and a
    /// chunk scores in milliseconds.
    pub fn small(head: HeadKind) -> Self {
        Self::preset(head, 64, 4, 1, 4, 64, 16, (48, 4))
    }

    /// For GPUs: 128×128 cameras in 16×16 patches, 8 layers of width 256
    /// with 8 heads (2 key/value heads) and a 128-wide action expert
    /// (≈8 M parameters). Slow on a CPU; `scripts/gpu-check` times it.
    pub fn wide(head: HeadKind) -> Self {
        Self::preset(head, 256, 8, 2, 8, 128, 16, (48, 4))
    }

    /// The privileged critic: the same model reading the scene's true state
    /// (`environment` numbers in `token`-wide slots) instead of cameras.
    pub fn privileged(self, environment: usize, token: usize) -> Self {
        self.with_inputs(0, environment, token)
    }

    /// This model on `cameras` cameras and `environment` numbers of
    /// environment state in `token`-wide slots, its position table sized
    /// for the new prefix.
    pub fn with_inputs(mut self, cameras: usize, environment: usize, token: usize) -> Self {
        if (cameras, environment, token.max(1))
            == (self.cameras, self.environment, self.environment_token)
        {
            return self;
        }
        self.cameras = cameras;
        self.environment = environment;
        self.environment_token = token.max(1);
        self.fit_positions()
    }

    /// The position tables sized for this prefix and suffix.
    fn fit_positions(mut self) -> Self {
        let len = self.prefix_len() + self.horizon;
        self.backbone.block.attention.max_len = len;
        if let Some(e) = self.backbone.expert.as_mut() {
            e.attention.max_len = len;
        }
        self
    }

    /// This model on `size`-pixel cameras in `patch`-pixel cells, its
    /// position table sized for the new prefix.
    pub fn with_camera_grid(mut self, size: usize, patch: usize) -> Self {
        self.patch = patch;
        self.with_image(size)
    }

    /// This model on `size`-pixel cameras, its position table sized for
    /// the new prefix (the patch stays).
    pub fn with_image(mut self, size: usize) -> Self {
        self.image_size = size;
        self.fit_positions()
    }

    pub fn d_model(&self) -> usize {
        self.backbone.block.attention.d_model
    }

    pub fn patches_per_camera(&self) -> usize {
        (self.image_size / self.patch).pow(2)
    }

    /// The observation side (cameras, instruction, state).
    pub fn observation(&self) -> ObservationConfig {
        ObservationConfig::new(
            self.cameras,
            self.image_size,
            self.patch,
            self.text_len,
            self.state_dim,
            self.d_model(),
        )
        .with_text_patch(self.text_patch)
        .with_environment(self.environment)
        .with_environment_token(self.environment_token)
        .with_stem(self.camera_stem)
    }

    pub fn text_tokens(&self) -> usize {
        self.text_len / self.text_patch.max(1)
    }

    /// That both patches divide the horizon, or which one does not.
    pub fn check_patches(&self) -> Result<(), String> {
        for (what, p) in [("action", self.action_patch), ("suffix", self.suffix_patch)] {
            if p == 0 || !self.horizon.is_multiple_of(p) {
                return Err(format!(
                    "the horizon {} is not a multiple of the {what} patch {p}",
                    self.horizon
                ));
            }
        }
        Ok(())
    }

    /// Prefix tokens per chunk: one per `action_patch` actions.
    pub fn action_tokens(&self) -> usize {
        self.horizon / self.action_patch.max(1)
    }

    /// Suffix tokens: one per `suffix_patch` actions.
    pub fn suffix_tokens(&self) -> usize {
        self.horizon / self.suffix_patch.max(1)
    }

    /// Prefix length in tokens.
    pub fn prefix_len(&self) -> usize {
        self.observation().tokens()
            + if self.action_conditioning {
                self.action_tokens()
            } else {
                0
            }
    }

    /// Weights drawn now, in construction order, while no other thread draws
    /// (see [`crate::seeding`]).
    pub fn init(&self, device: &Device) -> Critic {
        let _hold = crate::seeding::hold();
        crate::seeding::eager(self.init_lazy(device))
    }

    fn init_lazy(&self, device: &Device) -> Critic {
        if let Err(e) = self.check_patches().and_then(|_| self.check_pi()) {
            panic!("{e}");
        }
        if let Some(pi) = self.pi_critic() {
            return Critic {
                obs: None,
                action: None,
                action_pos: None,
                suffix_pos: None,
                suffix_action: None,
                score_in: None,
                time_in: None,
                out: None,
                aux: None,
                aux_weight: 0.0,
                backbone: None,
                pi: Some(
                    pi.init(device)
                        .with_precision(self.pi.as_ref().is_some_and(|p| p.bf16)),
                ),
                prefix_layout: PrefixLayout::Joint,
                horizon: self.horizon,
                action_patch: 1,
                suffix_patch: 1,
                head: self.head,
                action_conditioning: self.action_conditioning,
                flow_steps: self.flow_steps,
                flow_predicts_score: false,
            };
        }
        let (p, q) = (self.action_patch, self.suffix_patch);
        let (d, ds) = (self.d_model(), self.backbone.suffix_width());
        let lin = |i, o| LinearConfig::new(i, o).init(device);
        Critic {
            obs: Some(self.observation().init(device)),
            action: Some(lin(p * self.action_dim, d)),
            action_pos: Some(table(self.action_tokens(), d, device)),
            suffix_pos: Some(table(self.suffix_tokens(), ds, device)),
            suffix_action: (self.action_conditioning && self.suffix_actions)
                .then(|| lin(q * self.action_dim, ds)),
            score_in: Some(lin(q, ds)),
            time_in: Some(lin(ds, ds)),
            out: Some(lin(ds, q)),
            aux: (self.aux_environment > 0 && self.cameras > 0).then(|| {
                lin(
                    self.cameras * self.patches_per_camera() * d,
                    self.aux_environment,
                )
            }),
            aux_weight: self.aux_weight,
            backbone: Some(self.backbone.init(device)),
            pi: None,
            prefix_layout: self.prefix_layout,
            horizon: self.horizon,
            action_patch: p,
            suffix_patch: q,
            head: self.head,
            action_conditioning: self.action_conditioning,
            flow_steps: self.flow_steps,
            flow_predicts_score: self.flow_predicts_score,
        }
    }
}

#[derive(Module, Debug)]
pub struct Critic {
    /// The small critic's parts are `None` on the π backbone, whose own
    /// layers are in `pi`.
    pub obs: Option<ObservationEncoder>,
    pub action: Option<Linear>,
    pub action_pos: Option<Param<Tensor<2>>>,
    pub suffix_pos: Option<Param<Tensor<2>>>,
    /// Each suffix token's own candidate action (see
    /// [`CriticConfig::suffix_actions`]).
    pub suffix_action: Option<Linear>,
    /// Flow head: projects the noised score of each action into the model.
    pub score_in: Option<Linear>,
    /// Flow head: projects the sinusoidal flow-time features.
    pub time_in: Option<Linear>,
    /// Velocity (flow) or logit (BCE) per action.
    pub out: Option<Linear>,
    /// The auxiliary read-out of the environment state from the camera
    /// tokens (see [`CriticConfig::aux_environment`]); training only.
    pub aux: Option<Linear>,
    #[module(skip)]
    aux_weight: f64,
    pub backbone: Option<Backbone>,
    /// The critic on the π0/π0.5 backbone (see [`CriticConfig::pi`]).
    pub pi: Option<PiCritic>,
    #[module(skip)]
    prefix_layout: PrefixLayout,
    horizon: usize,
    action_patch: usize,
    suffix_patch: usize,
    #[module(skip)]
    head: HeadKind,
    action_conditioning: bool,
    flow_steps: usize,
    flow_predicts_score: bool,
}

/// An encoded prefix and what the suffix takes from the input with it.
#[derive(Debug, Clone)]
pub struct Prefix {
    pub cache: PrefixCache,
    /// Suffix-width embeddings of the candidate actions `[batch, H, d]`.
    pub actions: Option<Tensor<3>>,
}

impl Prefix {
    /// Repeated along the batch (one prefix, several suffixes).
    pub fn repeat_batch(&self, times: usize) -> Prefix {
        Prefix {
            cache: self.cache.repeat_batch(times),
            actions: self.actions.clone().map(|a| a.repeat_dim(0, times)),
        }
    }
}

impl Critic {
    pub fn head(&self) -> HeadKind {
        self.head
    }

    /// A part only the small critic has.
    fn small<'a, T>(&self, part: &'a Option<T>) -> &'a T {
        part.as_ref()
            .expect("a part of the small critic, which a π critic does not have")
    }

    /// On the π backbone with a file to start from (see
    /// [`PiBackboneConfig::init_file`]): the backbone's weights read from
    /// it, and what was loaded, newly initialised and left unused.
    pub fn with_initial_weights(
        self,
        cfg: &CriticConfig,
    ) -> Result<(Critic, Option<LoadReport>), LoadError> {
        match cfg
            .pi
            .as_ref()
            .and_then(|p| Some((p, p.init_file.as_ref()?)))
        {
            Some((pi, file)) => {
                let path = Path::new(file);
                let (mut c, report) = crate::pi::load::load_all(self, path, &pi.init.names())?;
                pi.init.check(path, &report)?;
                c.pi = c.pi.map(|p| p.with_precision(pi.bf16));
                Ok((c, Some(report)))
            }
            None => Ok((self, None)),
        }
    }

    /// The π backbone's frozen parts (see [`PiBackboneConfig`]) kept from
    /// training; every other critic as it is.
    pub fn with_frozen_parts(mut self, cfg: &CriticConfig) -> Critic {
        if let (Some(pi), Some(p)) = (self.pi.take(), &cfg.pi) {
            self.pi = Some(pi.frozen(p.freeze_vision, p.freeze_language));
        }
        self
    }

    /// This critic with `stem`'s convolutional stages in its own stem
    /// (see [`crate::perception`]).
    pub fn with_camera_stages(mut self, stem: &ConvStem) -> Result<Critic, String> {
        let conv = self
            .obs
            .as_mut()
            .and_then(|o| o.conv.take())
            .ok_or("the critic has no convolutional camera stem (--camera-stem conv)")?;
        let conv = conv.with_stages_of(stem)?;
        if let Some(o) = self.obs.as_mut() {
            o.conv = Some(conv);
        }
        Ok(self)
    }

    /// What its conv stem's stages make of images `[n, 3, s, s]` (`None`
    /// without a conv stem).
    pub fn camera_stage_features(&self, images: Tensor<4>) -> Option<Tensor<4>> {
        let conv = self.obs.as_ref()?.conv.as_ref()?;
        Some(conv.stage_features(images))
    }

    /// This critic with its camera stem's stages kept from training.
    pub fn with_frozen_camera_stages(mut self) -> Critic {
        if let Some(o) = self.obs.as_mut() {
            o.conv = o.conv.take().map(ConvStem::with_frozen_stages);
        }
        self
    }

    /// The π backbone's padded action dims.
    fn pi_action_dim(&self) -> usize {
        self.pi.as_ref().map_or(0, PiCritic::action_dim)
    }

    /// A batch as the π backbone takes it.
    fn pi_input(&self, x: &ModelInput) -> PiInput {
        PiInput::from_model_input(x, self.pi_action_dim())
    }

    fn small_backbone(&self) -> &Backbone {
        self.small(&self.backbone)
    }

    /// Prefix token embeddings `[batch, prefix_len, d]`.
    pub fn prefix_tokens(&self, x: &ModelInput) -> Tensor<3> {
        let obs = self.small(&self.obs).tokens(
            &x.images,
            x.camera_features.as_ref(),
            &x.text,
            &x.state,
            x.environment.as_ref(),
        );
        if !self.action_conditioning {
            return obs;
        }
        Tensor::cat(vec![obs, self.action_tokens(x)], 1)
    }

    /// Encodes the prefix once.
    pub fn encode(&self, x: &ModelInput) -> Prefix {
        self.encode_with_hidden(x).0
    }

    /// [`Critic::encode`], also returning the prefix's hidden states
    /// entering the last layer (see [`Backbone::encode_prefix_with_hidden`],
    /// which encoding computes anyway), the observation's tokens first.
    fn encode_with_hidden(&self, x: &ModelInput) -> (Prefix, Tensor<3>) {
        let (cache, hidden) = match (self.prefix_layout, self.action_conditioning) {
            (PrefixLayout::Staged, true) => {
                let (obs, hidden) = self
                    .small_backbone()
                    .encode_prefix_with_hidden(self.obs_tokens(x));
                (
                    self.small_backbone()
                        .extend_prefix(self.action_tokens(x), &obs),
                    hidden,
                )
            }
            _ => self
                .small_backbone()
                .encode_prefix_with_hidden(self.prefix_tokens(x)),
        };
        let prefix = Prefix {
            cache,
            actions: self.suffix_actions(x),
        };
        (prefix, hidden)
    }

    fn obs_tokens(&self, x: &ModelInput) -> Tensor<3> {
        self.small(&self.obs).tokens(
            &x.images,
            x.camera_features.as_ref(),
            &x.text,
            &x.state,
            x.environment.as_ref(),
        )
    }

    /// The observation's tokens encoded alone (the staged layout's first stage).
    fn observation_cache(&self, x: &ModelInput) -> PrefixCache {
        self.small_backbone().encode_prefix(self.obs_tokens(x))
    }

    /// The auxiliary target's error: the environment state read from the
    /// camera tokens' hidden states against `target` (`[batch, n]`,
    /// normalised), mean squared over its numbers. The target is clipped to
    /// ±[`AUX_CLIP`]: a quantile normalisation puts a rare value (one
    /// tipped block's tilt) at hundreds, which would drown the rest.
    fn aux_loss(&self, aux: &Linear, hidden: Tensor<3>, target: Tensor<2>) -> Tensor<1> {
        let [b, _, d] = hidden.dims();
        let cells = aux.weight.val().dims()[0] / d;
        let flat = hidden.narrow(1, 0, cells).reshape([b, cells * d]);
        let target = target.clamp(-AUX_CLIP, AUX_CLIP);
        (aux.forward(flat) - target).powf_scalar(2.0).mean()
    }

    /// One token per `action_patch` candidate actions `[batch, H/p, d]`.
    pub(crate) fn action_tokens(&self, x: &ModelInput) -> Tensor<3> {
        self.small(&self.action)
            .forward(patched(x.actions.clone(), self.action_patch))
            + self.small(&self.action_pos).val().unsqueeze_dim::<3>(0)
    }

    fn suffix_actions(&self, x: &ModelInput) -> Option<Tensor<3>> {
        self.suffix_action
            .as_ref()
            .map(|l| l.forward(patched(x.actions.clone(), self.suffix_patch)))
    }

    /// Flow head: the velocity of every action's score at noised scores
    /// `x_t` (`[batch, H]`) and flow times `t` (`[batch]`).
    pub fn velocity(&self, prefix: &Prefix, x_t: Tensor<2>, t: Tensor<1>) -> Tensor<2> {
        let [b, h] = x_t.dims();
        let tokens = self.flow_tokens(x_t.clone(), t.clone(), prefix.actions.clone());
        let y = self.small_backbone().suffix(tokens, &prefix.cache);
        self.flow_velocity(self.small(&self.out).forward(y).reshape([b, h]), x_t, t)
    }

    /// The velocity from the output projection (see
    /// [`CriticConfig::flow_predicts_score`]). t is kept ≥ 0.05 so the rare
    /// near-clean training samples cannot blow up the loss.
    fn flow_velocity(&self, out: Tensor<2>, x_t: Tensor<2>, t: Tensor<1>) -> Tensor<2> {
        if self.flow_predicts_score {
            (x_t - out) / t.clamp_min(0.05).unsqueeze_dim::<2>(1)
        } else {
            out
        }
    }

    /// Suffix tokens of the flow head: noised score, flow time, position
    /// (and the action, see [`CriticConfig::suffix_actions`]).
    fn flow_tokens(&self, x_t: Tensor<2>, t: Tensor<1>, actions: Option<Tensor<3>>) -> Tensor<3> {
        let d = self.small(&self.suffix_pos).val().dims()[1];
        let time = self
            .small(&self.time_in)
            .forward(time_features(t, d))
            .unsqueeze_dim::<3>(1);
        let [b, h] = x_t.dims();
        let q = self.suffix_patch;
        let tokens = self
            .small(&self.score_in)
            .forward(x_t.reshape([b, h / q, q]))
            + time
            + self.small(&self.suffix_pos).val().unsqueeze_dim::<3>(0);
        match actions {
            Some(a) => tokens + a,
            None => tokens,
        }
    }

    /// The flow sampler without the prefix cache: every Euler step runs the
    /// whole prefix and suffix through the backbone in one joint pass under
    /// the prefix/suffix mask. Same result as [`Critic::scores`]; kept to
    /// measure what the cache saves and to test that it saves nothing else.
    pub fn scores_uncached(&self, x: &ModelInput, noise: Tensor<2>) -> Tensor<2> {
        if let Some(pi) = &self.pi {
            return pi.scores_uncached(&self.pi_input(x), noise);
        }
        let [b, h] = noise.dims();
        let device = noise.device();
        let prefix = self.prefix_tokens(x);
        let actions = self.suffix_actions(x);
        let p = prefix.dims()[1];
        let mask = crate::mask::prefix_suffix(b, p, h / self.suffix_patch, &device);
        euler(noise, self.flow_steps, |x_t, t| {
            let suffix = self.flow_tokens(x_t.clone(), t.clone(), actions.clone());
            let y = self
                .small_backbone()
                .joint(prefix.clone(), suffix, Some(mask.clone()));
            self.flow_velocity(self.small(&self.out).forward(y).reshape([b, h]), x_t, t)
        })
        .clamp(0.0, 1.0)
    }

    /// BCE head: per-action logits `[batch, H]`.
    pub fn logits(&self, prefix: &Prefix, batch: usize) -> Tensor<2> {
        let mut q = self
            .small(&self.suffix_pos)
            .val()
            .unsqueeze_dim::<3>(0)
            .repeat_dim(0, batch);
        if let Some(a) = &prefix.actions {
            q = q + a.clone();
        }
        let y = self.small_backbone().suffix(q, &prefix.cache);
        self.small(&self.out)
            .forward(y)
            .reshape([batch, self.horizon])
    }

    /// Per-action scores in [0, 1]. The flow head integrates
    /// `flow_steps` Euler steps from `noise` (`[batch, H]`, standard normal)
    /// at t = 1 down to t = 0, reusing the prefix at every step.
    pub fn scores(&self, x: &ModelInput, noise: Tensor<2>) -> Tensor<2> {
        if let Some(pi) = &self.pi {
            return pi.scores(&self.pi_input(x), noise);
        }
        self.scores_from(&self.encode(x), noise)
    }

    /// Training loss on labels `y` (`[batch, H]`, 0/1) where `mask` is 1.
    /// Flow: π0.5's convention, `x_t = t·noise + (1 − t)·y`, target
    /// `noise − y`, mean squared error; `t` (`[batch]`) and `noise` come from
    /// the caller so training is reproducible. BCE: stable BCE with logits,
    /// positives weighted by `pos_weight`. With an auxiliary read-out and
    /// the environment state in `x`, plus its weighted error.
    pub fn loss(
        &self,
        x: &ModelInput,
        y: Tensor<2>,
        mask: Tensor<2>,
        noise: Tensor<2>,
        t: Tensor<1>,
        pos_weight: f64,
    ) -> Tensor<1> {
        if let Some(pi) = &self.pi {
            return pi.loss(&self.pi_input(x), y, mask, noise, t, pos_weight);
        }
        let (prefix, aux) = match (&self.aux, &x.environment) {
            (Some(lin), Some(target)) => {
                let (prefix, hidden) = self.encode_with_hidden(x);
                let aux = self.aux_loss(lin, hidden, target.clone());
                (prefix, Some(aux.mul_scalar(self.aux_weight)))
            }
            _ => (self.encode(x), None),
        };
        let head = self.head_loss(&prefix, y, mask, noise, t, pos_weight);
        match aux {
            Some(aux) => head + aux,
            None => head,
        }
    }

    fn head_loss(
        &self,
        prefix: &Prefix,
        y: Tensor<2>,
        mask: Tensor<2>,
        noise: Tensor<2>,
        t: Tensor<1>,
        pos_weight: f64,
    ) -> Tensor<1> {
        match self.head {
            HeadKind::Flow => {
                let x_t = noised(&y, &noise, &t);
                let v = self.velocity(prefix, x_t, t.clone());
                // The velocity error is (ŷ − y)/t when the output is the
                // score: weighting by t² gives the plain score error, instead
                // of letting near-clean samples (where x_t already shows y)
                // dominate.
                let weight = self.flow_predicts_score.then_some(&t);
                flow_loss(v, noise, y, mask, weight)
            }
            HeadKind::Bce => {
                let [b, _] = y.dims();
                bce_loss(self.logits(prefix, b), y, mask, pos_weight)
            }
        }
    }
}

/// `[batch, H, D]` actions as `[batch, H/p, p·D]`: token j holds actions
/// j·p .. j·p + p.
fn patched(actions: Tensor<3>, p: usize) -> Tensor<3> {
    let [b, h, a] = actions.dims();
    actions.reshape([b, h / p, p * a])
}

/// Sinusoidal features of the flow time, `[batch, d]` (π0.5 uses the
/// same kind of embedding for its flow time).
pub fn time_features(t: Tensor<1>, d: usize) -> Tensor<2> {
    let half = d / 2;
    let device = t.device();
    let freqs: Vec<f32> = (0..half)
        .map(|i| (-(i as f32) / half as f32 * (1000f32).ln()).exp() * std::f32::consts::TAU)
        .collect();
    let f = Tensor::<1>::from_floats(freqs.as_slice(), &device).unsqueeze_dim::<2>(0);
    let arg = t.unsqueeze_dim::<2>(1) * f;
    let mut parts = vec![arg.clone().sin(), arg.cos()];
    if d % 2 == 1 {
        let [b, _] = parts[0].dims();
        parts.push(Tensor::zeros([b, 1], &device));
    }
    Tensor::cat(parts, 1)
}

impl Critic {
    /// Scores K candidate chunks (`[K, H, action_dim]`) for one observation
    /// (`obs` with batch 1; its `actions` are ignored), `noise` `[K, H]`.
    /// A scene-only critic encodes the prefix once for all K, and so does a
    /// staged one its observation (the K chunks extend it as one batch); an
    /// action-conditioned one encodes the K prefixes as one batch. Either
    /// way each prefix is encoded once and reused by every flow step.
    pub fn score_candidates(
        &self,
        obs: &ModelInput,
        candidates: Tensor<3>,
        noise: Tensor<2>,
    ) -> Tensor<2> {
        self.candidate_endpoints(obs, candidates, noise)
            .clamp(0.0, 1.0)
    }

    /// [`Critic::score_candidates`] before the flow's end is clamped to
    /// [0, 1]: the flow lands near 0 or 1 and the clamp ties most safe
    /// candidates at exactly 0, while how far below 0 it lands still orders
    /// them (a gate's tie-break; see [`crate::judge::Readout`]).
    pub fn candidate_endpoints(
        &self,
        obs: &ModelInput,
        candidates: Tensor<3>,
        noise: Tensor<2>,
    ) -> Tensor<2> {
        let [k, _, _] = candidates.dims();
        if let Some(pi) = &self.pi {
            let candidates = crate::pi::critic::pad_last(candidates, pi.action_dim());
            return pi.candidate_endpoints(&self.pi_input(obs), candidates, noise);
        }
        let staged = self.prefix_layout == PrefixLayout::Staged;
        let prefix = if self.action_conditioning && staged {
            // One observation encoding for all K; the K chunks extend it.
            let obs_cache = self.observation_cache(obs).repeat_batch(k);
            let x = ModelInput {
                actions: candidates,
                ..obs.clone()
            };
            Prefix {
                cache: self
                    .small_backbone()
                    .extend_prefix(self.action_tokens(&x), &obs_cache),
                actions: self.suffix_actions(&x),
            }
        } else if self.action_conditioning {
            let x = ModelInput {
                camera_features: obs.camera_features.clone().map(|f| f.repeat_dim(0, k)),
                images: obs.images.clone().repeat_dim(0, k),
                text: obs.text.clone().repeat_dim(0, k),
                state: obs.state.clone().repeat_dim(0, k),
                actions: candidates,
                environment: obs.environment.clone().map(|e| e.repeat_dim(0, k)),
            };
            self.encode(&x)
        } else {
            self.encode(obs).repeat_batch(k)
        };
        self.endpoints_from(&prefix, noise)
    }

    /// The same critic sampling its flow in `steps` Euler steps.
    pub fn with_flow_steps(mut self, steps: usize) -> Critic {
        self.flow_steps = steps.max(1);
        self.pi = self.pi.map(|p| p.with_flow_steps(steps));
        self
    }

    /// Scores from an encoded prefix (see [`Critic::scores`]).
    pub fn scores_from(&self, prefix: &Prefix, noise: Tensor<2>) -> Tensor<2> {
        self.endpoints_from(prefix, noise).clamp(0.0, 1.0)
    }

    /// [`Critic::scores_from`] before the flow's end is clamped to [0, 1].
    pub fn endpoints_from(&self, prefix: &Prefix, noise: Tensor<2>) -> Tensor<2> {
        let [b, _] = noise.dims();
        match self.head {
            HeadKind::Bce => sigmoid(self.logits(prefix, b)),
            HeadKind::Flow => euler(noise, self.flow_steps, |x_t, t| {
                self.velocity(prefix, x_t, t)
            }),
        }
    }
}
