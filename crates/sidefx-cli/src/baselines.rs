//! `sidefx policy train`, `sidefx fail-detect` and `sidefx eval --table`:
//! the baselines the critic is compared with, and the paper's Table I.

use crate::critic::{Bars, Preset, device, preset_for};
use crate::progress::bar;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use sidefx_baselines::faildetect::{FAIL_DETECT_FILE, FailDetectConfig, train_fail_detect};
use sidefx_baselines::policy::PolicyConfig;
use sidefx_baselines::policy_train::{POLICY_FILE, PolicyTrainConfig, load_policy, train_policy};
use sidefx_baselines::runner::PolicyRunner;
use sidefx_baselines::table::{self, TableInputs};
use sidefx_core::conformal::{BandConfig, QuantileRule};
use sidefx_critic::model::HeadKind;
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::split::SplitConfig;
use sidefx_dataset::Dataset;
use sidefx_sim::closed_loop::{ChunkPolicy, Observation, RolloutConfig, TaskResults, rollout};
use sidefx_sim::episode::{EpisodeConfig, episode_seed};
use sidefx_sim::record::{episode_writer, write_episode};
use sidefx_sim::tasks::TaskKind;
use std::path::PathBuf;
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
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Layout seed (episode i of a task uses a seed derived from it; keep
    /// it apart from the training data's).
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Actions of each chunk executed before the policy is asked again.
    #[arg(long, default_value_t = 25)]
    pub execute: usize,
    /// Control steps a subtask may take.
    #[arg(long, default_value_t = 600)]
    pub max_steps: usize,
    /// Also write the rollouts, labeled, as a LeRobot dataset here (for
    /// `sim show`, or to judge a critic on the policy's own episodes).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long)]
    pub overwrite: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct PolicyTrainArgs {
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, value_enum, default_value = "small")]
    pub config: Preset,
    /// Run folder (policy.sfxp).
    #[arg(long, default_value = "sidefx-policy")]
    pub out: PathBuf,
    /// Split settings: keep them equal to the critic's to share its held-out episodes.
    #[arg(long, default_value_t = 50)]
    pub held_out: usize,
    #[arg(long, default_value_t = 0.1)]
    pub val_fraction: f64,
    #[arg(long, default_value_t = 0)]
    pub split_seed: u64,
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    #[arg(long, default_value_t = 250)]
    pub eval_every: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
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
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    #[arg(long, default_value_t = 3000)]
    pub steps: usize,
    #[arg(long, default_value_t = 128)]
    pub batch: usize,
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    #[arg(long, default_value_t = 512)]
    pub hidden: usize,
    /// Band miscoverage α (FAIL-Detect's flow-policy setting by default).
    #[arg(long, default_value_t = sidefx_core::conformal::DEFAULT_ALPHA)]
    pub alpha: f64,
    /// Share of the clean training episodes kept for calibration.
    #[arg(long, default_value_t = 0.25)]
    pub calibration_fraction: f64,
    /// Take the band's quantile at split conformal's (n + 1) rank instead
    /// of FAIL-Detect's interpolated one.
    #[arg(long)]
    pub conformal_rank: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
}

/// Table I over the runs of one dataset, or of several (`sections`).
pub struct TableArgs {
    pub data: Option<PathBuf>,
    pub name: String,
    pub flow: Option<PathBuf>,
    pub bce: Option<PathBuf>,
    pub scene_only: Option<PathBuf>,
    pub fail_detect: Option<PathBuf>,
    pub sections: Option<PathBuf>,
    pub stride: usize,
    pub out: PathBuf,
    pub json: bool,
}

pub fn run_policy(c: PolicyCommand) -> Result<ExitCode> {
    match c {
        PolicyCommand::Train(a) => policy_train(a),
        PolicyCommand::Rollout(a) => policy_rollout(a),
    }
}

/// The learned policy as the simulator's closed-loop driver.
struct Driver {
    runner: PolicyRunner,
    error: Option<anyhow::Error>,
}

impl ChunkPolicy for Driver {
    fn act(&mut self, obs: &Observation) -> Vec<[f64; 7]> {
        match self.runner.act(obs.images, &obs.state, obs.instruction) {
            Ok(chunk) => chunk
                .iter()
                .map(|a| std::array::from_fn(|i| a.get(i).copied().unwrap_or(0.0) as f64))
                .collect(),
            Err(e) => {
                // an empty chunk ends the subtask; the error is reported after
                self.error.get_or_insert(e.into());
                Vec::new()
            }
        }
    }
}

fn policy_rollout(a: RolloutArgs) -> Result<ExitCode> {
    let file = if a.policy.is_dir() {
        a.policy.join(POLICY_FILE)
    } else {
        a.policy.clone()
    };
    let dev = device();
    let (meta, policy) = load_policy(&file, &dev)?;
    let b = &meta.config.base;
    if b.state_dim != 7 || b.action_dim != 7 {
        bail!(
            "{}: the simulator's arm has 7-D state and action; this policy takes {} and {}",
            file.display(),
            b.state_dim,
            b.action_dim
        );
    }
    let tasks: Vec<TaskKind> = if a.task == "all" {
        TaskKind::ALL.to_vec()
    } else {
        vec![TaskKind::parse(&a.task).with_context(|| format!("unknown task {:?}", a.task))?]
    };
    let cfg = RolloutConfig {
        episode: EpisodeConfig {
            resolution: Some(b.image_size as u32),
            ..EpisodeConfig::default()
        },
        execute: a.execute,
        max_steps: a.max_steps,
    };
    let mut driver = Driver {
        runner: PolicyRunner::new(meta, policy, dev, a.seed),
        error: None,
    };
    let mut writer = match &a.out {
        Some(out) => Some(
            episode_writer(out, &cfg.episode, a.overwrite)
                .with_context(|| format!("creating {}", out.display()))?,
        ),
        None => None,
    };
    let pb = bar((tasks.len() * a.episodes) as u64, "rollouts");
    let mut results = Vec::new();
    for (ti, &task) in tasks.iter().enumerate() {
        let mut r = TaskResults {
            task: task.name().to_string(),
            ..TaskResults::default()
        };
        for i in 0..a.episodes {
            let seed = episode_seed(a.seed, (ti * a.episodes + i) as u64);
            let ep = rollout(task, seed, &cfg, &mut driver);
            if let Some(e) = driver.error.take() {
                return Err(e.context(format!("{} episode {i}", task.name())));
            }
            r.add(&ep);
            if let Some(w) = writer.as_mut() {
                write_episode(w, &ep)?;
            }
            pb.inc(1);
        }
        results.push(r);
    }
    pb.finish_and_clear();
    if let Some(w) = writer {
        w.finish()?;
    }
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
    let cfg = PolicyConfig::new(preset_for(&ds, a.config, HeadKind::Flow));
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
    let s = train_policy(&ds, cfg, tc, &a.out, &device(), &bars)?;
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
    let policy_file = if a.policy.is_dir() {
        a.policy.join(POLICY_FILE)
    } else {
        a.policy.clone()
    };
    let out = a
        .out
        .clone()
        .unwrap_or_else(|| policy_file.parent().map(PathBuf::from).unwrap_or_default());
    let fc = FailDetectConfig {
        stride: a.stride,
        steps: a.steps,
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
    let s = train_fail_detect(&ds, &policy_file, fc, &out, &device(), &bars)?;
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
    let inputs: Vec<TableInputs> = match (&a.sections, &a.data) {
        (Some(f), None) => serde_json::from_slice(
            &std::fs::read(f).with_context(|| format!("reading {}", f.display()))?,
        )
        .with_context(|| format!("{}: a JSON list of table sections", f.display()))?,
        (None, Some(d)) => vec![TableInputs {
            name: a.name.clone(),
            data: d.clone(),
            flow: a.flow.clone(),
            bce: a.bce.clone(),
            scene_only: a.scene_only.clone(),
            fail_detect: a.fail_detect.clone(),
        }],
        _ => bail!("give either --data (with the runs) or --sections FILE"),
    };
    let bars = Bars::new();
    let t = table::build(&inputs, a.stride, &device(), &bars)?;
    bars.finish();
    let files = table::write_all(&t, &a.out)
        .with_context(|| format!("writing the table into {}", a.out.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&t)?);
    } else {
        print!("{}", table::markdown(&t));
        for f in files {
            println!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
