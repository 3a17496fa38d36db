//! `sidefx policy train`, `sidefx fail-detect` and `sidefx eval --table`:
//! the baselines the critic is compared with, and the paper's Table I.

use crate::args::{DeviceArg, Preset};
use crate::progress::Bars;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use sidefx_baselines::faildetect::{FAIL_DETECT_FILE, FailDetectConfig, train_fail_detect};
use sidefx_baselines::policy::PolicyConfig;
use sidefx_baselines::policy_train::{POLICY_FILE, PolicyTrainConfig, train_policy};
use sidefx_baselines::table::{self, BackboneInputs, TableInputs};
use sidefx_core::conformal::{BandConfig, QuantileRule};
use sidefx_critic::checkpoint::run_file;
use sidefx_critic::data::DataSpec;
use sidefx_critic::model::HeadKind;
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::split::SplitConfig;
use sidefx_dataset::Dataset;
use sidefx_pipeline::rollout::{RolloutPlan, rollouts};
use sidefx_sim::closed_loop::RolloutConfig;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum PolicyCommand {
    /// Train the flow-matching policy on the side-effect-free training episodes.
    Train(PolicyTrainArgs),
    /// Run the policy closed loop in the simulator and report task success per task.
    Rollout(RolloutArgs),
}

#[derive(Args)]
pub struct RolloutArgs {
    /// The policy run (folder or policy.sfxp).
    #[arg(long)]
    pub policy: PathBuf,
    /// sweep, sort, stack or all.
    #[arg(long, default_value = "all")]
    pub task: String,
    /// Episodes per task.
    #[arg(long, default_value_t = RolloutPlan::default().episodes)]
    pub episodes: usize,
    /// Layout seed (episode i of a task uses a seed derived from it; keep
    /// it apart from the training data's).
    #[arg(long, default_value_t = RolloutPlan::default().seed)]
    pub seed: u64,
    /// Actions of each chunk executed before the policy is asked again.
    #[arg(long, default_value_t = RolloutConfig::default().execute)]
    pub execute: usize,
    /// Control steps a subtask may take.
    #[arg(long, default_value_t = RolloutConfig::default().max_steps)]
    pub max_steps: usize,
    /// Also write the rollouts, labeled, as a LeRobot dataset here (for
    /// `sim show`, or to judge a critic on the policy's own episodes).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long)]
    pub overwrite: bool,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

#[derive(Args)]
pub struct PolicyTrainArgs {
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, value_enum, default_value = "small")]
    pub config: Preset,
    /// Run folder (policy.sfxp best, last.sfxp latest).
    #[arg(long, default_value = "sidefx-policy")]
    pub out: PathBuf,
    /// Continue the run in --out (its stored settings are used).
    #[arg(long)]
    pub resume: bool,
    /// Split settings: keep them equal to the critic's to share its held-out episodes.
    #[arg(long, default_value_t = PolicyTrainConfig::default().split.held_out)]
    pub held_out: usize,
    #[arg(long, default_value_t = PolicyTrainConfig::default().split.val_fraction)]
    pub val_fraction: f64,
    #[arg(long, default_value_t = PolicyTrainConfig::default().split.seed)]
    pub split_seed: u64,
    #[arg(long, default_value_t = PolicyTrainConfig::default().stride)]
    pub stride: usize,
    #[arg(long, default_value_t = PolicyTrainConfig::default().batch_size)]
    pub batch: usize,
    #[arg(long, default_value_t = PolicyTrainConfig::default().max_steps)]
    pub steps: usize,
    #[arg(long, default_value_t = PolicyTrainConfig::default().eval_every)]
    pub eval_every: usize,
    #[arg(long, default_value_t = PolicyTrainConfig::default().optim.lr)]
    pub lr: f64,
    #[arg(long, default_value_t = PolicyTrainConfig::default().seed)]
    pub seed: u64,
    #[arg(long, default_value_t = PolicyTrainConfig::default().threads)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

#[derive(Args)]
pub struct FailDetectArgs {
    #[arg(long)]
    pub data: PathBuf,
    /// The policy run (folder or policy.sfxp) whose features are monitored.
    #[arg(long)]
    pub policy: PathBuf,
    /// Output folder (default: the policy's folder).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Frames between scored windows (the band's time step).
    #[arg(long, default_value_t = FailDetectConfig::default().stride)]
    pub stride: usize,
    /// Passes over the fitting windows (FAIL-Detect's 200); 0 = use --steps.
    #[arg(long, default_value_t = FailDetectConfig::default().epochs.unwrap_or(0))]
    pub epochs: usize,
    #[arg(long, default_value_t = FailDetectConfig::default().steps)]
    pub steps: usize,
    /// One band for all tasks instead of one per task.
    #[arg(long)]
    pub one_band: bool,
    #[arg(long, default_value_t = FailDetectConfig::default().batch_size)]
    pub batch: usize,
    #[arg(long, default_value_t = FailDetectConfig::default().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = FailDetectConfig::default().hidden)]
    pub hidden: usize,
    /// Band miscoverage α (FAIL-Detect's flow-policy setting by default).
    #[arg(long, default_value_t = FailDetectConfig::default().band.alpha)]
    pub alpha: f64,
    /// Share of the clean training episodes kept for calibration.
    #[arg(long, default_value_t = FailDetectConfig::default().calibration_fraction)]
    pub calibration_fraction: f64,
    /// Take the band's quantile at split conformal's (n + 1) rank instead
    /// of FAIL-Detect's interpolated one.
    #[arg(long)]
    pub conformal_rank: bool,
    #[arg(long, default_value_t = FailDetectConfig::default().seed)]
    pub seed: u64,
    #[arg(long, default_value_t = FailDetectConfig::default().threads)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

/// Table I over the runs of one dataset, or of several (`sections`).
pub struct TableArgs {
    pub data: Option<PathBuf>,
    pub name: String,
    pub flow: Option<PathBuf>,
    pub bce: Option<PathBuf>,
    pub scene_only: Option<PathBuf>,
    pub fail_detect: Option<PathBuf>,
    pub vlm: Option<PathBuf>,
    /// Table II (the backbones) instead of Table I.
    pub backbones: bool,
    pub pi05: Option<PathBuf>,
    pub pi0: Option<PathBuf>,
    pub paligemma: Option<PathBuf>,
    pub sections: Option<PathBuf>,
    pub stride: usize,
    pub out: PathBuf,
    pub json: bool,
    pub device: DeviceArg,
}

pub fn run_policy(c: PolicyCommand) -> Result<ExitCode> {
    match c {
        PolicyCommand::Train(a) => policy_train(a),
        PolicyCommand::Rollout(a) => policy_rollout(a),
    }
}

fn policy_rollout(a: RolloutArgs) -> Result<ExitCode> {
    let file = run_file(&a.policy, POLICY_FILE);
    let plan = RolloutPlan {
        tasks: crate::args::tasks(&a.task)?,
        episodes: a.episodes,
        seed: a.seed,
        config: RolloutConfig {
            execute: a.execute,
            max_steps: a.max_steps,
            ..RolloutConfig::default()
        },
        out: a.out.clone(),
        overwrite: a.overwrite,
    };
    let bars = Bars::new();
    let results = rollouts(&file, &plan, &a.device.open()?, &bars)?;
    bars.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    } else {
        println!("| Task | Episodes | Success | Subtask success | Episodes with side effects |");
        println!("|---|---|---|---|---|");
        for r in &results {
            println!(
                "| {} | {} | {:.0}% ({}) | {:.0}% | {} |",
                r.task,
                r.episodes,
                100.0 * r.success_rate(),
                r.successes,
                100.0 * r.subtask_success_rate(),
                r.with_side_effects
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn policy_train(a: PolicyTrainArgs) -> Result<ExitCode> {
    let ds = Dataset::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?;
    let preset = a.config.config(HeadKind::Flow);
    let spec = DataSpec::standard(&ds, preset.cameras)?;
    let cfg = PolicyConfig::new(spec.size(&ds, preset)?);
    let tc = PolicyTrainConfig {
        split: SplitConfig {
            held_out: a.held_out,
            val_fraction: a.val_fraction,
            seed: a.split_seed,
        },
        stride: a.stride,
        batch_size: a.batch,
        max_steps: a.steps,
        eval_every: a.eval_every,
        optim: OptimConfig::new().with_lr(a.lr).with_total_steps(a.steps),
        seed: a.seed,
        threads: a.threads,
    };
    let bars = Bars::new();
    let s = train_policy(&ds, cfg, tc, &a.out, a.resume, &a.device.open()?, &bars)?;
    bars.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!(
            "trained the policy {} steps in {:.0} s on {} clean episodes ({} chunks); best validation loss {:.4} at step {}",
            s.steps,
            s.seconds,
            s.clean_train_episodes,
            s.train_chunks,
            s.best_val_loss,
            s.best_step
        );
        println!("  policy: {}", a.out.join(POLICY_FILE).display());
        println!(
            "  next: sidefx fail-detect --data {} --policy {}",
            a.data.display(),
            a.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

pub fn run_fail_detect(a: FailDetectArgs) -> Result<ExitCode> {
    let ds = Dataset::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?;
    let policy_file = run_file(&a.policy, POLICY_FILE);
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| policy_file.parent().map(PathBuf::from).unwrap_or_default());
    let fc = FailDetectConfig {
        stride: a.stride,
        steps: a.steps,
        epochs: (a.epochs > 0).then_some(a.epochs),
        per_task: !a.one_band,
        batch_size: a.batch,
        lr: a.lr,
        hidden: a.hidden,
        calibration_fraction: a.calibration_fraction,
        band: BandConfig {
            alpha: a.alpha,
            seed: a.seed,
            rule: if a.conformal_rank {
                QuantileRule::Conformal
            } else {
                QuantileRule::Interpolated
            },
            ..BandConfig::default()
        },
        seed: a.seed,
        threads: a.threads,
        ..FailDetectConfig::default()
    };
    let bars = Bars::new();
    let s = train_fail_detect(&ds, &policy_file, fc, &out, &a.device.open()?, &bars)?;
    bars.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!(
            "FAIL-Detect (logpZO, RND) fitted on {} windows of {} episodes, bands calibrated on {} episodes, in {:.0} s (final loss {:.4})",
            s.fit_windows, s.fit_episodes, s.calibration_episodes, s.seconds, s.final_loss
        );
        println!("  wrote {}", out.join(FAIL_DETECT_FILE).display());
    }
    Ok(ExitCode::SUCCESS)
}

pub fn run_table(a: TableArgs) -> Result<ExitCode> {
    fn sections<T: serde::de::DeserializeOwned>(f: &Path) -> Result<Vec<T>> {
        serde_json::from_slice(
            &std::fs::read(f).with_context(|| format!("reading {}", f.display()))?,
        )
        .with_context(|| format!("{}: a JSON list of table sections", f.display()))
    }
    let bars = Bars::new();
    let device = a.device.open()?;
    let t = if a.backbones {
        let inputs: Vec<BackboneInputs> = match (&a.sections, &a.data) {
            (Some(f), None) => sections(f)?,
            (None, Some(d)) => vec![BackboneInputs {
                name: a.name.clone(),
                data: d.clone(),
                pi05: a.pi05.clone(),
                pi0: a.pi0.clone(),
                paligemma: a.paligemma.clone(),
            }],
            _ => bail!("give either --data (with --pi05, --pi0, --paligemma) or --sections FILE"),
        };
        table::build_backbones(&inputs, a.stride, &device, &bars)?
    } else {
        let inputs: Vec<TableInputs> = match (&a.sections, &a.data) {
            (Some(f), None) => sections(f)?,
            (None, Some(d)) => vec![TableInputs {
                name: a.name.clone(),
                data: d.clone(),
                flow: a.flow.clone(),
                bce: a.bce.clone(),
                scene_only: a.scene_only.clone(),
                fail_detect: a.fail_detect.clone(),
                vlm: a.vlm.clone(),
            }],
            _ => bail!("give either --data (with the runs) or --sections FILE"),
        };
        table::build(&inputs, a.stride, &device, &bars)?
    };
    bars.finish();
    let files = sidefx_draw::table::write_all(&t, &a.out)
        .with_context(|| format!("writing the table into {}", a.out.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&t.figures())?);
    } else {
        print!("{}", sidefx_draw::table::markdown(&t));
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
