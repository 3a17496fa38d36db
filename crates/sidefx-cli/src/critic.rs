//! `sidefx train` and `sidefx eval`: the side effect critic on a labeled
//! LeRobot dataset.

use crate::progress::bar;
use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use indicatif::ProgressBar;
use sidefx_critic::burn::tensor::Device;
use sidefx_critic::eval::{EvalConfig, EvalEpisodes, evaluate};
use sidefx_critic::model::{CriticConfig, HeadKind};
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::scoring::FlowStart;
use sidefx_critic::split::SplitConfig;
use sidefx_critic::train::{BEST, TrainConfig, TrainObserver, train};
use sidefx_dataset::Dataset;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Mutex;

#[derive(Clone, Copy, ValueEnum)]
pub enum Preset {
    /// Seconds to train; for tests, smoke runs and the demo.
    Tiny,
    /// The CPU default.
    Small,
}

impl Preset {
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Small => "small",
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Head {
    Flow,
    Bce,
}

#[derive(Args)]
pub struct TrainArgs {
    /// A labeled LeRobot dataset (v2.1 or v3.0).
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, value_enum, default_value = "small")]
    pub config: Preset,
    #[arg(long, value_enum, default_value = "flow")]
    pub head: Head,
    /// Scene-only ablation: the critic never sees the candidate actions.
    #[arg(long)]
    pub scene_only: bool,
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
    /// Episodes held out for evaluation, never trained on.
    #[arg(long, default_value_t = 50)]
    pub held_out: usize,
    #[arg(long, default_value_t = 0.1)]
    pub val_fraction: f64,
    #[arg(long, default_value_t = 0)]
    pub split_seed: u64,
    /// Frames between training chunk starts.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    /// Frames between validation chunk starts.
    #[arg(long, default_value_t = 10)]
    pub val_stride: usize,
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    #[arg(long, default_value_t = 200)]
    pub eval_every: usize,
    /// Validations without improvement before stopping early.
    #[arg(long, default_value_t = 4)]
    pub patience: usize,
    /// Share of positive chunks in a batch (0 = sample uniformly).
    #[arg(long, default_value_t = 0.25)]
    pub positive_fraction: f64,
    /// BCE weight of positive actions, on top of the sampling.
    #[arg(long, default_value_t = 1.0)]
    pub pos_weight: f64,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 100)]
    pub warmup: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// How validation reads the flow head.
    #[arg(long, value_enum, default_value = "noise")]
    pub flow_start: Start,
    /// Threads reading the dataset (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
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
    /// Table I: judge the runs given by --flow, --bce, --scene-only and
    /// --fail-detect (or a --sections file) side by side on their
    /// held-out episodes; writes table.md, table.json and a confusion
    /// matrix PNG per row into --out (default ./sidefx-table).
    #[arg(long, conflicts_with = "run")]
    pub table: bool,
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
    /// Table: the dataset's column heading.
    #[arg(long, requires = "table", default_value = "sim")]
    pub name: String,
    /// Table: a JSON list of datasets with their runs (`name`, `data`,
    /// `flow`, `bce`, `scene_only`, `fail_detect`), one column group each.
    #[arg(long, requires = "table", conflicts_with = "data")]
    pub sections: Option<PathBuf>,
    /// Frames between chunk starts.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    #[arg(long, value_enum, default_value = "held-out")]
    pub episodes: Which,
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Seed of the flow noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value = "noise")]
    pub flow_start: Start,
    /// Folder for eval.json, eval.md and timelines.png (default: the run folder).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
}

/// A preset sized to the dataset's state and action.
pub fn preset_for(ds: &Dataset, preset: Preset, head: HeadKind) -> CriticConfig {
    let mut cfg = match preset {
        Preset::Tiny => CriticConfig::tiny(head),
        Preset::Small => CriticConfig::small(head),
    };
    if let Some(f) = ds.features().get(sidefx_dataset::features::STATE) {
        cfg.state_dim = f.numel();
    }
    if let Some(f) = ds.features().get(sidefx_dataset::features::ACTION) {
        cfg.action_dim = f.numel();
    }
    cfg
}

/// The compute device: the GPU when built with `--features cuda`.
pub fn device() -> Device {
    #[cfg(feature = "cuda")]
    {
        Device::cuda(0)
    }
    #[cfg(not(feature = "cuda"))]
    {
        Device::flex()
    }
}

/// Progress bars for training.
pub struct Bars {
    current: Mutex<Option<ProgressBar>>,
    last_val: Mutex<String>,
}

impl Bars {
    pub fn new() -> Bars {
        Bars {
            current: Mutex::new(None),
            last_val: Mutex::new(String::new()),
        }
    }

    /// Clears the bar on screen.
    pub fn finish(&self) {
        if let Some(pb) = self.current.lock().expect("bar").take() {
            pb.finish_and_clear();
        }
    }

    /// A line above the bar (or on stderr when the bar is hidden, e.g. a log file).
    fn line(&self, line: &str) {
        let cur = self.current.lock().expect("bar");
        match cur.as_ref() {
            // A hidden bar prints nothing: write the line itself so a
            // logged run shows progress.
            Some(pb) if !pb.is_hidden() => pb.println(line),
            _ => eprintln!("{line}"),
        }
    }

    fn replace(&self, pb: ProgressBar) {
        if let Some(old) = self.current.lock().expect("bar").replace(pb) {
            old.finish_and_clear();
        }
    }
    fn with(&self, f: impl FnOnce(&ProgressBar)) {
        if let Some(pb) = self.current.lock().expect("bar").as_ref() {
            f(pb);
        }
    }
}

impl TrainObserver for Bars {
    fn loading(&self, part: &str, episodes: usize) {
        self.replace(bar(episodes as u64, part));
    }
    fn loaded_episode(&self) {
        self.with(|pb| pb.inc(1));
    }
    fn started(&self, first: usize, max: usize) {
        let pb = bar(max as u64, "training");
        pb.set_position(first as u64);
        self.replace(pb);
    }
    fn step(&self, step: usize, loss: f64) {
        let val = self.last_val.lock().expect("val").clone();
        self.with(|pb| {
            pb.set_position(step as u64);
            pb.set_message(format!("loss {loss:.4}{val}"));
        });
    }
    fn validated(&self, step: usize, mcc: f64, best: f64) {
        *self.last_val.lock().expect("val") = format!(" val MCC {mcc:.3} (best {best:.3})");
        self.line(&format!(
            "step {step}: validation MCC {mcc:.3}, best {best:.3}"
        ));
    }
    fn progress(&self, part: &str, done: usize, total: usize) {
        let same = self
            .current
            .lock()
            .expect("bar")
            .as_ref()
            .is_some_and(|pb| pb.message() == part && pb.length() == Some(total as u64));
        if !same {
            self.replace(bar(total as u64, part));
        }
        self.with(|pb| pb.set_position(done as u64));
    }
    fn validated_loss(&self, step: usize, loss: f64, best: f64) {
        *self.last_val.lock().expect("val") = format!(" val loss {loss:.4} (best {best:.4})");
        self.line(&format!(
            "step {step}: validation loss {loss:.4}, best {best:.4}"
        ));
    }
}

pub fn run_train(a: TrainArgs) -> Result<ExitCode> {
    let ds = Dataset::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?;
    let head = match a.head {
        Head::Flow => HeadKind::Flow,
        Head::Bce => HeadKind::Bce,
    };
    let mut cfg = preset_for(&ds, a.config, head);
    cfg.action_conditioning = !a.scene_only;
    cfg.flow_predicts_score = a.flow_predicts_score;
    let tc = TrainConfig {
        split: SplitConfig {
            held_out: a.held_out,
            val_fraction: a.val_fraction,
            seed: a.split_seed,
        },
        stride: a.stride,
        val_stride: a.val_stride,
        batch_size: a.batch,
        max_steps: a.steps,
        eval_every: a.eval_every,
        patience: a.patience,
        positive_fraction: a.positive_fraction,
        pos_weight: a.pos_weight,
        optim: OptimConfig::new()
            .with_lr(a.lr)
            .with_warmup_steps(a.warmup)
            .with_total_steps(a.steps),
        seed: a.seed,
        flow_start: a.flow_start.into(),
        threads: a.threads,
    };
    if !(0.0..=1.0).contains(&tc.positive_fraction) {
        bail!("--positive-fraction must be in [0, 1]");
    }
    let bars = Bars::new();
    let summary = train(&ds, cfg, tc, &a.out, a.resume, &device(), &bars)?;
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
            "  episodes: {} training ({} chunks, {} positive), {} validation ({} chunks), {} held out",
            summary.train_episodes,
            summary.train_chunks,
            summary.train_positive_chunks,
            summary.val_episodes,
            summary.val_chunks,
            summary.held_out_episodes
        );
        println!("  best critic: {}", a.out.join(BEST).display());
        println!(
            "  evaluate: sidefx eval --run {} --data {}",
            a.out.display(),
            a.data.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn checkpoint_file(run: &Path) -> PathBuf {
    if run.is_dir() {
        run.join(BEST)
    } else {
        run.to_path_buf()
    }
}

pub fn run_eval(a: EvalArgs) -> Result<ExitCode> {
    if a.table {
        return crate::baselines::run_table(crate::baselines::TableArgs {
            data: a.data,
            name: a.name,
            flow: a.flow,
            bce: a.bce,
            scene_only: a.scene_only,
            fail_detect: a.fail_detect,
            sections: a.sections,
            stride: a.stride,
            out: a.out.unwrap_or_else(|| PathBuf::from("sidefx-table")),
            json: a.json,
        });
    }
    let (Some(run), Some(data)) = (a.run.clone(), a.data.clone()) else {
        bail!("give --run and --data (or --table)");
    };
    let ds = Dataset::open(&data).with_context(|| format!("opening {}", data.display()))?;
    let file = checkpoint_file(&run);
    let ec = EvalConfig {
        stride: a.stride,
        batch_size: a.batch,
        seed: a.seed,
        flow_start: a.flow_start.into(),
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
    let report = evaluate(&ds, &file, &ec, &device(), &progress)?;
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
    let files = sidefx_critic::report::write_all(&report, &dir)
        .with_context(|| format!("writing the report into {}", dir.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", sidefx_critic::report::markdown(&report));
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
