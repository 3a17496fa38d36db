//! `sidefx train` and `sidefx eval`: the side effect critic on a labeled
//! LeRobot dataset.

use crate::args::{DeviceArg, Preset};
use crate::progress::{Bars, bar};
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use indicatif::ProgressBar;
use sidefx_critic::checkpoint::run_file;
use sidefx_critic::curve::learning_curve;
use sidefx_critic::data::DataSpec;
use sidefx_critic::eval::{EvalConfig, EvalEpisodes, evaluate};
use sidefx_critic::model::HeadKind;
use sidefx_critic::optim::{ClipScope, OptimConfig};
use sidefx_critic::pi::setup::{Freeze, PiKind, PiSize};
use sidefx_critic::scoring::FlowStart;
use sidefx_critic::split::SplitConfig;
use sidefx_critic::train::{BEST, TrainConfig, train_on};
use sidefx_dataset::Dataset;
use sidefx_draw::report::CURVE;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Mutex;

#[derive(Clone, Copy, ValueEnum)]
pub enum Head {
    Flow,
    Bce,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackboneArg {
    /// The small transformer of `--config`, trained from scratch.
    Small,
    /// π0.5 (LeRobot's `pi05_base`), fine-tuned.
    Pi05,
    /// π0 (LeRobot's `pi0_base`), fine-tuned.
    Pi0,
    /// π0.5's architecture on a PaliGemma checkpoint: no robot pretraining.
    Paligemma,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum PiSizeArg {
    /// The published sizes (3.35 B parameters; for a GPU).
    Full,
    /// `transformers`' test sizes: seconds on a CPU, for smoke runs.
    Test,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum FreezeArg {
    None,
    /// The SigLIP tower and projector.
    Vision,
    /// PaliGemma's language model.
    Language,
    Both,
}

#[derive(Args)]
pub struct TrainArgs {
    /// A labeled LeRobot dataset (v2.1 or v3.0).
    #[arg(long)]
    pub data: PathBuf,
    /// The small backbone's size (`tiny` with the conv stem is the
    /// measured recipe on two cores; `small` is the larger one).
    #[arg(long, value_enum, default_value = "tiny")]
    pub config: Preset,
    /// The backbone: the small one of `--config`, or a π backbone
    /// (`--init`, `--tokenizer`).
    #[arg(long, value_enum, default_value = "small")]
    pub backbone: BackboneArg,
    /// The π backbone's weights: LeRobot's `model.safetensors` (π0.5, π0)
    /// or a `transformers` PaliGemma checkpoint, a file or a folder of
    /// shards. Without it the weights are random.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// PaliGemma's `tokenizer.json` (required with a π backbone).
    #[arg(long)]
    pub tokenizer: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "full")]
    pub pi_size: PiSizeArg,
    /// Prompt length in tokens on a π backbone.
    #[arg(long, default_value_t = 200)]
    pub prompt_len: usize,
    /// Parts of a π backbone that do not train.
    #[arg(long, value_enum, default_value = "none")]
    pub freeze: FreezeArg,
    /// A π backbone's language model and expert in bf16 (the vision tower,
    /// norms and projections stay f32).
    #[arg(long)]
    pub bf16: bool,
    /// State and action quantiles from openpi's `norm_stats.json`, a
    /// LeRobot dataset's `meta/stats.json` or LeRobot's normaliser
    /// `…normalizer_processor.safetensors`, instead of fitted on the
    /// training episodes.
    #[arg(long)]
    pub norm_stats: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "flow")]
    pub head: Head,
    /// Scene-only ablation: the critic never sees the candidate actions.
    #[arg(long)]
    pub scene_only: bool,
    /// The staged prefix layout: the observation's tokens attend only to
    /// themselves, the actions' to the observation and their own chunk, so
    /// one encoded observation serves every candidate.
    #[arg(long)]
    pub staged: bool,
    /// The paper's configuration: the candidate actions only in the prefix,
    /// not also in each suffix token.
    #[arg(long)]
    pub no_suffix_actions: bool,
    /// Consecutive actions per action token (default: the preset's; must
    /// divide the horizon). Fewer tokens, faster scoring and training.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub action_patch: Option<u64>,
    /// Consecutive actions per suffix token, each reading out their scores
    /// (default: the preset's; must divide the horizon). The flow head's
    /// ten suffix passes are most of a chunk's scoring time.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub suffix_patch: Option<u64>,
    /// The privileged critic: reads the scene's true state
    /// (`observation.environment_state`) instead of the cameras.
    #[arg(long)]
    pub privileged: bool,
    /// Each action also carries the tool tip it commands (`action.tool_tip`).
    #[arg(long)]
    pub tool_tip: bool,
    /// Also learn to predict the scene's true state
    /// (`observation.environment_state`) from the camera tokens while
    /// training, weighted by this much beside the head's loss (0 = off).
    /// A training-only target: the critic still scores from cameras alone.
    #[arg(long, default_value_t = 0.0, conflicts_with = "privileged")]
    pub aux_environment: f64,
    /// Side the cameras are resized to, in pixels (default: the preset's;
    /// a multiple of its patch).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub image_size: Option<u64>,
    /// How camera tokens are made on the small backbone: a convolutional
    /// stem (strided residual convs with GroupNorm; the default, which led
    /// the ablation) or linear patches.
    #[arg(long, value_enum)]
    pub camera_stem: Option<StemArg>,
    /// A camera encoder pretrained on the scene's state (`sidefx
    /// perceive`): the critic takes its image size, grid and stem stages,
    /// and keeps the stages fixed.
    #[arg(long, conflicts_with_all = ["image_size", "privileged", "resume", "warm_start"])]
    pub camera_init: Option<PathBuf>,
    /// Random-shift augmentation: training images moved by up to this many
    /// pixels, their border repeated (0 = none).
    #[arg(long, default_value_t = TrainConfig::recipe().random_shift)]
    pub random_shift: usize,
    /// Keep the weights of every validation under snapshots/, for
    /// `sidefx eval --curve`.
    #[arg(long)]
    pub snapshots: bool,
    /// Validate and keep an exponential moving average of the weights with
    /// this decay (e.g. 0.995; 0 = the raw weights).
    #[arg(long, default_value_t = TrainConfig::recipe().ema)]
    pub ema: f64,
    /// Flow head: the output predicts the clean score and the velocity is
    /// derived from it, instead of predicting the velocity (π0.5).
    #[arg(long)]
    pub flow_predicts_score: bool,
    /// Run folder for checkpoints.
    #[arg(long, default_value = "sidefx-run")]
    pub out: PathBuf,
    /// Continue the run in --out (its stored settings are used).
    #[arg(long)]
    pub resume: bool,
    /// Fine-tune this run's critic (a run folder or `.sfxc` file) on
    /// --data, which must begin with the run's own episodes (`dataset
    /// merge RUN_DATA NEW`). Its architecture, features, normalisation and
    /// split are kept (the new episodes go to training and validation);
    /// the flags here set the training.
    #[arg(long, conflicts_with_all = ["resume", "norm_stats", "init"])]
    pub warm_start: Option<PathBuf>,
    /// Episodes held out for evaluation, never trained on.
    #[arg(long, default_value_t = TrainConfig::recipe().split.held_out)]
    pub held_out: usize,
    #[arg(long, default_value_t = TrainConfig::recipe().split.val_fraction)]
    pub val_fraction: f64,
    #[arg(long, default_value_t = TrainConfig::recipe().split.seed)]
    pub split_seed: u64,
    /// Frames between training chunk starts.
    #[arg(long, default_value_t = TrainConfig::recipe().stride)]
    pub stride: usize,
    /// Frames between validation chunk starts.
    #[arg(long, default_value_t = TrainConfig::recipe().val_stride)]
    pub val_stride: usize,
    /// Validation windows made denser (the stride halved, down to 1) until
    /// there are at least this many (0 = --val-stride as given).
    #[arg(long, default_value_t = TrainConfig::recipe().min_val_chunks)]
    pub min_val_chunks: usize,
    #[arg(long, default_value_t = TrainConfig::recipe().batch_size)]
    pub batch: usize,
    #[arg(long, default_value_t = TrainConfig::recipe().max_steps)]
    pub steps: usize,
    #[arg(long, default_value_t = TrainConfig::recipe().eval_every)]
    pub eval_every: usize,
    /// Validations without improvement before stopping early.
    #[arg(long, default_value_t = TrainConfig::recipe().patience)]
    pub patience: usize,
    /// No early stop before this step.
    #[arg(long, default_value_t = TrainConfig::recipe().min_steps)]
    pub min_steps: usize,
    /// Share of positive chunks in a batch (0 = sample uniformly).
    #[arg(long, default_value_t = TrainConfig::recipe().positive_fraction)]
    pub positive_fraction: f64,
    /// BCE weight of positive actions, on top of the sampling.
    #[arg(long, default_value_t = TrainConfig::recipe().pos_weight)]
    pub pos_weight: f64,
    /// Positive chunks drawn kind by kind (each kind present equally
    /// often), not in proportion to how many each kind has.
    #[arg(long, num_args = 0..=1, default_value_t = TrainConfig::recipe().balance_kinds,
          default_missing_value = "true", action = clap::ArgAction::Set)]
    pub balance_kinds: bool,
    /// Share of batch elements drawn from the training episodes' candidate
    /// chunks, when the dataset has them (`sim generate --candidates`).
    #[arg(long, default_value_t = TrainConfig::recipe().candidate_fraction)]
    pub candidate_fraction: f64,
    /// Candidates only from branch points with a safe and an unsafe one
    /// (`--mixed-candidates false`: from every branch point).
    #[arg(long, num_args = 0..=1, default_value_t = TrainConfig::recipe().mixed_candidates,
          default_missing_value = "true", action = clap::ArgAction::Set)]
    pub mixed_candidates: bool,
    #[arg(long, default_value_t = TrainConfig::recipe().optim.lr)]
    pub lr: f64,
    #[arg(long, default_value_t = TrainConfig::recipe().optim.warmup_steps)]
    pub warmup: usize,
    /// What the gradient clipping norm (1) bounds (default: each parameter).
    #[arg(long, value_enum)]
    pub clip: Option<ClipArg>,
    #[arg(long, default_value_t = TrainConfig::recipe().seed)]
    pub seed: u64,
    /// How validation reads the flow head.
    #[arg(long, value_enum, default_value = "median")]
    pub flow_start: Start,
    /// Threads reading the dataset (0 = all cores).
    #[arg(long, default_value_t = TrainConfig::recipe().threads)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

/// What the gradient clipping norm bounds.
#[derive(Clone, Copy, ValueEnum)]
pub enum ClipArg {
    /// Each parameter's gradient on its own (burn's `GradientClipping::Norm`).
    Parameter,
    /// All gradients together, as PyTorch's `clip_grad_norm_`.
    Global,
}

impl From<ClipArg> for ClipScope {
    fn from(c: ClipArg) -> Self {
        match c {
            ClipArg::Parameter => ClipScope::PerParameter,
            ClipArg::Global => ClipScope::Global,
        }
    }
}

/// The training settings the flags give: each default is
/// [`TrainConfig::recipe`]'s.
fn train_config(a: &TrainArgs) -> TrainConfig {
    TrainConfig {
        split: SplitConfig {
            held_out: a.held_out,
            val_fraction: a.val_fraction,
            seed: a.split_seed,
        },
        stride: a.stride,
        val_stride: a.val_stride,
        min_val_chunks: a.min_val_chunks,
        batch_size: a.batch,
        max_steps: a.steps,
        eval_every: a.eval_every,
        patience: a.patience,
        min_steps: a.min_steps,
        positive_fraction: a.positive_fraction,
        pos_weight: a.pos_weight,
        balance_kinds: a.balance_kinds,
        optim: OptimConfig::new()
            .with_lr(a.lr)
            .with_warmup_steps(a.warmup)
            .with_total_steps(a.steps)
            .with_clip_scope(a.clip.map(Into::into)),
        seed: a.seed,
        flow_start: a.flow_start.into(),
        threads: a.threads,
        candidate_fraction: a.candidate_fraction,
        mixed_candidates: a.mixed_candidates,
        random_shift: a.random_shift,
        snapshots: a.snapshots,
        norm_stats: a.norm_stats.clone(),
        ema: a.ema,
        warm_start: a.warm_start.clone(),
        camera_init: a.camera_init.clone(),
    }
}

/// How the small backbone makes camera tokens.
#[derive(Clone, Copy, ValueEnum)]
pub enum StemArg {
    /// Strided residual convolutions down to the patch grid.
    Conv,
    /// One linear map of each patch (a ViT stem).
    Patches,
}

impl From<StemArg> for sidefx_critic::stem::CameraStem {
    fn from(s: StemArg) -> Self {
        match s {
            StemArg::Conv => Self::Conv,
            StemArg::Patches => Self::Patches,
        }
    }
}

/// Where the flow head's integration starts.
#[derive(Clone, Copy, ValueEnum)]
pub enum Start {
    /// Seeded standard normal noise per chunk (the paper's sampler).
    Noise,
    /// The noise median (zero): a deterministic reading, ≥ 0.5 when a side
    /// effect is more likely than not.
    Median,
}

impl From<Start> for FlowStart {
    fn from(s: Start) -> Self {
        match s {
            Start::Noise => FlowStart::Noise,
            Start::Median => FlowStart::Median,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TableChoice {
    /// Table I: the critic against its baselines.
    Methods,
    /// Table II: the critic on backbones that differ in initialisation.
    Backbone,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Which {
    /// The run's held-out episodes.
    HeldOut,
    /// Every episode (a separate test dataset).
    All,
}

#[derive(Args)]
pub struct EvalArgs {
    /// A run folder (its critic.sfxc) or a checkpoint file.
    #[arg(long, required_unless_present = "table")]
    pub run: Option<PathBuf>,
    #[arg(long, required_unless_present = "sections")]
    pub data: Option<PathBuf>,
    /// A table instead of one run: `methods` (Table I, the default) judges
    /// the runs given by --flow, --bce, --scene-only, --fail-detect and
    /// --vlm, `backbone` (Table II) those given by --pi05, --pi0 and
    /// --paligemma (or either from a --sections file), side by side on
    /// their held-out episodes; writes table.md, table.json and a confusion
    /// matrix PNG per row into --out (default ./sidefx-table).
    #[arg(long, value_enum, num_args = 0..=1, default_missing_value = "methods", conflicts_with = "run")]
    pub table: Option<TableChoice>,
    /// Table: the flow critic's run.
    #[arg(long, requires = "table")]
    pub flow: Option<PathBuf>,
    /// Table: the BCE critic's run.
    #[arg(long, requires = "table")]
    pub bce: Option<PathBuf>,
    /// Table: the scene-only critic's run.
    #[arg(long, requires = "table")]
    pub scene_only: Option<PathBuf>,
    /// Table: a FAIL-Detect run (folder or fail_detect.sfxf).
    #[arg(long, requires = "table")]
    pub fail_detect: Option<PathBuf>,
    /// Table I: the fine-tuned VLM's run (`train --backbone paligemma
    /// --scene-only`).
    #[arg(long, requires = "table")]
    pub vlm: Option<PathBuf>,
    /// Table II: the run on the π0.5 backbone.
    #[arg(long, requires = "table")]
    pub pi05: Option<PathBuf>,
    /// Table II: the run on the π0 backbone.
    #[arg(long, requires = "table")]
    pub pi0: Option<PathBuf>,
    /// Table II: the run on PaliGemma (no robot pretraining).
    #[arg(long, requires = "table")]
    pub paligemma: Option<PathBuf>,
    /// Table: the dataset's column heading.
    #[arg(long, requires = "table", default_value = "sim")]
    pub name: String,
    /// Table: a JSON list of datasets with their runs (`name`, `data`,
    /// `flow`, `bce`, `scene_only`, `fail_detect`), one column group each.
    #[arg(long, requires = "table", conflicts_with = "data")]
    pub sections: Option<PathBuf>,
    /// Frames between chunk starts.
    #[arg(long, default_value_t = EvalConfig::default().stride)]
    pub stride: usize,
    #[arg(long, value_enum, default_value = "held-out")]
    pub episodes: Which,
    #[arg(long, default_value_t = EvalConfig::default().batch_size)]
    pub batch: usize,
    /// Seed of the flow noise.
    #[arg(long, default_value_t = EvalConfig::default().seed)]
    pub seed: u64,
    /// Where the flow head's sampler starts (default: as the run was validated).
    #[arg(long, value_enum)]
    pub flow_start: Option<Start>,
    /// Euler steps of the flow head's sampler (default: the run's); 1 from
    /// the median start is the flow's expected score.
    #[arg(long)]
    pub flow_steps: Option<usize>,
    /// Folder for eval.json, eval.md and timelines.png (default: the run folder).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also the learning curve: every snapshot of the run (`train
    /// --snapshots`) scored on its held-out episodes, into curve.json.
    #[arg(long)]
    pub curve: bool,
    #[arg(long, default_value_t = EvalConfig::default().threads)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

/// The π backbone the flags name.
pub fn pi_choice(
    backbone: BackboneArg,
    size: PiSizeArg,
    freeze: FreezeArg,
) -> Result<(PiKind, PiSize, Freeze)> {
    let kind = match backbone {
        BackboneArg::Small => bail!("not a π backbone: pi05, pi0 or paligemma"),
        BackboneArg::Pi05 => PiKind::Pi05,
        BackboneArg::Pi0 => PiKind::Pi0,
        BackboneArg::Paligemma => PiKind::PaliGemma,
    };
    let size = match size {
        PiSizeArg::Full => PiSize::Full,
        PiSizeArg::Test => PiSize::Test,
    };
    let freeze = Freeze {
        vision: matches!(freeze, FreezeArg::Vision | FreezeArg::Both),
        language: matches!(freeze, FreezeArg::Language | FreezeArg::Both),
    };
    Ok((kind, size, freeze))
}

pub fn run_train(a: TrainArgs) -> Result<ExitCode> {
    let ds = Dataset::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?;
    let head = match a.head {
        Head::Flow => HeadKind::Flow,
        Head::Bce => HeadKind::Bce,
    };
    let preset = match a.backbone {
        BackboneArg::Small => a.config.config(head),
        kind => {
            let Some(tokenizer) = &a.tokenizer else {
                bail!("a π backbone needs --tokenizer (PaliGemma's tokenizer.json)");
            };
            let (kind, size, freeze) = pi_choice(kind, a.pi_size, a.freeze)?;
            let pi = sidefx_critic::pi::setup::backbone(
                kind,
                size,
                a.init.as_deref(),
                tokenizer,
                a.prompt_len,
                freeze,
            )?
            .with_bf16(a.bf16);
            let cameras = a.config.config(head).cameras;
            sidefx_critic::model::CriticConfig::on_pi(pi, head, cameras)
        }
    };
    if a.backbone != BackboneArg::Small {
        let small_only = [
            ("--privileged", a.privileged),
            ("--image-size", a.image_size.is_some()),
            ("--camera-stem", a.camera_stem.is_some()),
            ("--camera-init", a.camera_init.is_some()),
            ("--staged", a.staged),
            ("--flow-predicts-score", a.flow_predicts_score),
            ("--no-suffix-actions", a.no_suffix_actions),
            ("--action-patch", a.action_patch.is_some()),
            ("--suffix-patch", a.suffix_patch.is_some()),
            ("--aux-environment", a.aux_environment > 0.0),
        ];
        let given: Vec<&str> = small_only
            .iter()
            .filter(|(_, on)| *on)
            .map(|(f, _)| *f)
            .collect();
        if !given.is_empty() {
            bail!(
                "{} configure the small backbone; a π backbone takes the paper's layout",
                given.join(", ")
            );
        }
    }
    let mut spec = DataSpec::standard(&ds, if a.privileged { 0 } else { preset.cameras })?;
    if a.privileged {
        spec = spec.privileged();
    }
    if a.tool_tip {
        spec = spec.with_tool_tip();
    }
    if !(a.aux_environment >= 0.0 && a.aux_environment.is_finite()) {
        bail!("--aux-environment must be a finite weight ≥ 0");
    }
    if a.aux_environment > 0.0 {
        spec = spec.with_environment_target();
    }
    let preset = match a.image_size {
        Some(n) if !(n as usize).is_multiple_of(preset.patch) => {
            bail!(
                "--image-size {n} is not a multiple of the patch {}",
                preset.patch
            )
        }
        Some(n) => preset.with_image(n as usize),
        None => preset,
    };
    let mut cfg = spec.size(&ds, preset)?;
    cfg.aux_weight = a.aux_environment;
    cfg.action_conditioning = !a.scene_only;
    if a.backbone == BackboneArg::Small {
        cfg.suffix_actions = !a.no_suffix_actions;
    }
    if let Some(p) = a.action_patch {
        cfg.action_patch = p as usize;
    }
    if let Some(p) = a.suffix_patch {
        cfg.suffix_patch = p as usize;
    }
    if a.staged {
        cfg.prefix_layout = sidefx_critic::model::PrefixLayout::Staged;
    }
    cfg.flow_predicts_score = a.flow_predicts_score;
    if a.backbone == BackboneArg::Small {
        cfg.camera_stem = a.camera_stem.unwrap_or(StemArg::Conv).into();
    }
    if let Some(file) = &a.camera_init {
        let meta = sidefx_critic::perception::read_meta(file)?;
        cfg = sidefx_critic::perception::critic_config(cfg, &meta);
    }
    let tc = train_config(&a);
    if !(0.0..1.0).contains(&tc.ema) {
        bail!("--ema must be in [0, 1): the moving average's decay per step");
    }
    if !(0.0..=1.0).contains(&tc.positive_fraction) {
        bail!("--positive-fraction must be in [0, 1]");
    }
    if !(0.0..=1.0).contains(&tc.candidate_fraction) {
        bail!("--candidate-fraction must be in [0, 1]");
    }
    let bars = Bars::new();
    let summary = train_on(
        &ds,
        Some(&spec),
        cfg,
        tc,
        &a.out,
        a.resume,
        &a.device.open()?,
        &bars,
    )?;
    bars.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        println!(
            "trained {} steps in {:.0} s ({:.1} samples/s){}; best validation MCC {:.3} at step {}",
            summary.steps,
            summary.seconds,
            summary.samples_per_second,
            if summary.early_stopped {
                " (stopped early)"
            } else {
                ""
            },
            summary.best_val_mcc,
            summary.best_step
        );
        println!(
            "  episodes: {} training ({} chunks, {} positive), {} validation ({} chunks, every {} frames), {} held out",
            summary.train_episodes,
            summary.train_chunks,
            summary.train_positive_chunks,
            summary.val_episodes,
            summary.val_chunks,
            summary.val_stride,
            summary.held_out_episodes
        );
        if let Some(r) = &summary.init_report {
            match &a.init {
                Some(init) => println!("  backbone from {}: {r}", init.display()),
                None => println!("  {r}"),
            }
        }
        println!("  best critic: {}", a.out.join(BEST).display());
        println!(
            "  evaluate: sidefx eval --run {} --data {}",
            a.out.display(),
            a.data.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

pub fn run_eval(a: EvalArgs) -> Result<ExitCode> {
    let (Some(run), Some(data)) = (a.run.clone(), a.data.clone()) else {
        bail!("give --run and --data (or --table)");
    };
    let ds = Dataset::open(&data).with_context(|| format!("opening {}", data.display()))?;
    let file = run_file(&run, BEST);
    let ec = EvalConfig {
        stride: a.stride,
        batch_size: a.batch,
        seed: a.seed,
        flow_start: a.flow_start.map(Into::into),
        flow_steps: a.flow_steps,
        episodes: match a.episodes {
            Which::HeldOut => EvalEpisodes::HeldOut,
            Which::All => EvalEpisodes::All,
        },
        threads: a.threads,
    };
    let current: Mutex<Option<(String, ProgressBar)>> = Mutex::new(None);
    let progress = |what: &str, done: usize, total: usize| {
        let mut cur = current.lock().expect("bar");
        if cur.as_ref().is_none_or(|(w, _)| w != what) {
            if let Some((_, pb)) = cur.take() {
                pb.finish_and_clear();
            }
            *cur = Some((what.to_string(), bar(total as u64, what)));
        }
        if let Some((_, pb)) = cur.as_ref() {
            pb.set_position(done as u64);
        }
    };
    let report = evaluate(&ds, &file, &ec, &a.device.open()?, &progress)?;
    if let Some((_, pb)) = current.lock().expect("bar").take() {
        pb.finish_and_clear();
    }
    let dir = a.out.clone().unwrap_or_else(|| {
        if run.is_dir() {
            run.clone()
        } else {
            run.parent().map(Path::to_path_buf).unwrap_or_default()
        }
    });
    let mut files = sidefx_draw::eval::write_all(&report, &dir)
        .with_context(|| format!("writing the report into {}", dir.display()))?;
    if a.curve {
        let run_dir = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let curve = learning_curve(&ds, &run_dir, &ec, &a.device.open()?, &|done, total| {
            progress("learning curve", done, total)
        })?;
        if let Some((_, pb)) = current.lock().expect("bar").take() {
            pb.finish_and_clear();
        }
        let path = dir.join(CURVE);
        sidefx_core::write_atomic(&path, &serde_json::to_vec_pretty(&curve)?)
            .map_err(|(p, e)| anyhow::anyhow!("writing {}: {e}", p.display()))?;
        if !a.json {
            println!("| step | chunks seen | recall | bal. acc. | MCC |\n|---|---|---|---|---|");
            for p in &curve.points {
                println!(
                    "| {} | {} | {:.3} | {:.3} | {:.3} |",
                    p.step, p.samples, p.recall, p.balanced_accuracy, p.mcc
                );
            }
        }
        files.push(path);
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", sidefx_draw::eval::markdown(&report));
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        train: TrainArgs,
    }

    fn settings(args: &[&str]) -> serde_json::Value {
        let cli = Cli::try_parse_from([&["train", "--data", "d"], args].concat()).unwrap();
        serde_json::to_value(train_config(&cli.train)).unwrap()
    }

    #[test]
    fn the_flags_left_out_give_the_recipe() {
        let recipe = serde_json::to_value(TrainConfig::recipe()).unwrap();
        assert_eq!(settings(&[]), recipe);
        // and each flag still moves its own setting
        let mut all = settings(&["--mixed-candidates", "false", "--flow-start", "noise"]);
        assert_eq!(all["mixed_candidates"], serde_json::json!(null));
        assert_eq!(all["flow_start"], serde_json::json!("noise"));
        all = settings(&["--mixed-candidates"]);
        assert_eq!(all["mixed_candidates"], serde_json::json!(true));
        assert_eq!(all["balance_kinds"], serde_json::json!(null));
        all = settings(&["--balance-kinds"]);
        assert_eq!(all["balance_kinds"], serde_json::json!(true));
    }
}
