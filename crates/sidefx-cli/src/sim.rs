//! `sidefx sim generate | collect | show | bench | sensitivity`.

use crate::args::DeviceArg;
use crate::progress::bar;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use sidefx_baselines::policy_train::POLICY_FILE;
use sidefx_core::SideEffectKind;
use sidefx_critic::gate::GateConfig;
use sidefx_dataset::Dataset;
use sidefx_draw::episode::{ShowConfig, show};
use sidefx_pipeline::collect::{CollectPlan, collect};
use sidefx_pipeline::proposer::generate_with_policy;
use sidefx_sim::bench::SimBenchConfig;
use sidefx_sim::candidates::CandidateConfig;
use sidefx_sim::gated::GatedConfig;
use sidefx_sim::record::{GenerateConfig, GenerateSummary, SIDECAR, generate};
use sidefx_sim::tasks::TaskKind;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Subcommand)]
pub enum SimCommand {
    /// Simulate episodes and write a labeled LeRobot v3.0 dataset.
    Generate(GenerateArgs),
    /// Gated closed-loop episodes (a critic's gate, or none) as a labeled
    /// dataset, every decision's candidates labeled as its candidate table.
    Collect(CollectArgs),
    /// Draw an episode with its labels: a PNG storyboard or a GIF.
    Show(ShowArgs),
    /// Measure labeled frames per second, physics steps per second and memory.
    Bench(SimBenchArgs),
    /// How often a candidate's label changes when the objects move by less
    /// than a camera pixel: what no critic can predict, per task.
    Sensitivity(SensitivityArgs),
}

#[derive(Args)]
pub struct CollectArgs {
    /// The critic run whose gate chooses (folder or critic.sfxc); without
    /// it, a random candidate runs (ungated).
    #[arg(long)]
    pub critic: Option<PathBuf>,
    #[command(flatten)]
    pub settings: CollectSettings,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub overwrite: bool,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

/// What gated episodes to collect (`sim collect`, `aggregate`).
#[derive(Args)]
pub struct CollectSettings {
    /// sweep, sort, stack or all.
    #[arg(long, default_value = "all")]
    pub task: String,
    /// Episodes per task.
    #[arg(long, default_value_t = CollectPlan::default().episodes)]
    pub episodes: usize,
    #[arg(long, default_value_t = CollectPlan::default().seed)]
    pub seed: u64,
    /// Candidates per round.
    #[arg(long, default_value_t = GateConfig::default().candidates)]
    pub candidates: usize,
    /// Probability that a candidate is a perturbation of the oracle's chunk.
    #[arg(long, default_value_t = GatedConfig::default().perturb)]
    pub perturb: f64,
    /// Score at or above which an action is risky (default: the critic's).
    #[arg(long)]
    pub threshold: Option<f64>,
    #[command(flatten)]
    pub pick: crate::args::PickArg,
    /// Camera resolution in pixels (square), as the dataset to merge with.
    #[arg(long, default_value_t = GatedConfig::default().episode.resolution.unwrap_or(0))]
    pub resolution: u32,
}

impl CollectSettings {
    /// The collection these settings ask for, with no critic.
    pub fn plan(&self) -> Result<CollectPlan> {
        if self.resolution == 0 {
            bail!(
                "--resolution must be at least 1 pixel: the critic's gate and its training see the cameras"
            );
        }
        let mut gated = GatedConfig {
            perturb: self.perturb,
            ..GatedConfig::default()
        };
        gated.episode.resolution = Some(self.resolution);
        Ok(CollectPlan {
            tasks: crate::args::tasks(&self.task)?,
            episodes: self.episodes,
            seed: self.seed,
            gated,
            gate: GateConfig {
                candidates: self.candidates,
                threshold: self.threshold,
                pick: self.pick.pick,
                pick_margin: self.pick.pick_margin,
                ..GateConfig::default()
            },
            ..CollectPlan::default()
        })
    }
}

#[derive(Args)]
pub struct SensitivityArgs {
    /// sweep, sort, stack, or all.
    #[arg(long, default_value = "all")]
    pub task: String,
    #[arg(long, default_value_t = 30)]
    pub episodes: usize,
    #[arg(long, default_value_t = GenerateConfig::default().seed)]
    pub seed: u64,
    /// Candidates per branch point (the oracle's, never re-run, included).
    #[arg(long, default_value_t = CandidateConfig::default().k)]
    pub candidates: usize,
    #[arg(long, default_value_t = CandidateConfig::default().every)]
    pub every: usize,
    /// Largest move of each object on each axis of the table, millimetres.
    #[arg(long, default_value_t = 1.0)]
    pub jitter_mm: f32,
    #[arg(long, default_value_t = GenerateConfig::default().episode.injection.rate)]
    pub side_effect_rate: f64,
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct SimBenchArgs {
    /// Episodes per task.
    #[arg(long, default_value_t = 6)]
    pub episodes: usize,
    /// Also time a paper-sized dataset: 500 episodes across the three tasks.
    #[arg(long)]
    pub paper: bool,
    #[arg(long, default_value_t = 64)]
    pub resolution: u32,
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct GenerateArgs {
    /// sweep, sort, stack, or all (episodes cycle through the three).
    #[arg(long, default_value = "all")]
    pub task: String,
    #[arg(long, default_value_t = GenerateConfig::default().episodes)]
    pub episodes: usize,
    #[arg(long, default_value_t = GenerateConfig::default().seed)]
    pub seed: u64,
    /// Dataset folder to create.
    #[arg(long, default_value = "sidefx-sim-data")]
    pub out: PathBuf,
    /// Camera image size in pixels (square); 0 records no images.
    #[arg(long, default_value_t = GenerateConfig::default().episode.resolution.unwrap_or(0))]
    pub resolution: u32,
    /// Also record the scene's true state (`observation.environment_state`)
    /// and each action's tool tip (`action.tool_tip`), for the privileged critic.
    #[arg(long)]
    pub environment_state: bool,
    /// Candidate chunks labeled at each branch point by forking the world
    /// (the oracle's own and perturbations of it; 0 = none), stored in
    /// `candidates/chunk-000/file-000.parquet`.
    #[arg(long, default_value_t = 0)]
    pub candidates: usize,
    /// Frames between branch points.
    #[arg(long, default_value_t = CandidateConfig::default().every)]
    pub every: usize,
    /// A trained policy (`sidefx policy train`) whose samples are some of
    /// each branch point's candidates.
    #[arg(long, requires = "candidates")]
    pub policy: Option<PathBuf>,
    /// Candidates per branch point the policy samples.
    #[arg(long, default_value_t = CandidateConfig::default().policy)]
    pub policy_candidates: usize,
    /// Fraction of episodes perturbed into a side effect.
    #[arg(long, default_value_t = GenerateConfig::default().episode.injection.rate)]
    pub side_effect_rate: f64,
    /// Comma-separated kinds the injector may choose (default: every kind the task supports).
    #[arg(long)]
    pub kinds: Option<String>,
    /// Worker threads (0 = all cores). The output does not depend on it.
    #[arg(long, default_value_t = GenerateConfig::default().threads)]
    pub threads: usize,
    /// Write only shard I of N (`I/N`, I from 0): a contiguous share of the
    /// --episodes. `sidefx dataset merge` of the N shards in order is the
    /// unsharded dataset, byte for byte.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    #[arg(long, default_value_t = GenerateConfig::default().episode.world.physics_hz)]
    pub physics_hz: u32,
    #[arg(long, default_value_t = GenerateConfig::default().episode.world.control_hz)]
    pub control_hz: u32,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

#[derive(Args)]
pub struct ShowArgs {
    /// Dataset root.
    pub dataset: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub episode: u64,
    /// Output file: .png (storyboard) or .gif (every other frame).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames in the storyboard.
    #[arg(long, default_value_t = 8)]
    pub tiles: usize,
}

pub fn run(cmd: SimCommand) -> Result<ExitCode> {
    match cmd {
        SimCommand::Generate(a) => run_generate(a),
        SimCommand::Collect(a) => run_collect(a),
        SimCommand::Show(a) => run_show(a),
        SimCommand::Bench(a) => run_bench(a),
        SimCommand::Sensitivity(a) => run_sensitivity(a),
    }
}

fn run_collect(a: CollectArgs) -> Result<ExitCode> {
    let plan = CollectPlan {
        critic: a.critic,
        overwrite: a.overwrite,
        ..a.settings.plan()?
    };
    let bars = crate::progress::Bars::new();
    let s = collect(&plan, &a.out, &a.device.open()?, &bars)?;
    bars.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        println!(
            "{} episodes ({} frames, {} with a side effect, {} successful), {} candidates ({} with a side effect) -> {}",
            s.episodes,
            s.frames,
            s.with_side_effects,
            s.successes,
            s.candidates,
            s.positive_candidates,
            s.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn run_sensitivity(a: SensitivityArgs) -> Result<ExitCode> {
    let mut g = GenerateConfig {
        tasks: tasks(&a.task)?,
        episodes: a.episodes,
        seed: a.seed,
        threads: a.threads,
        ..GenerateConfig::default()
    };
    g.episode.injection.rate = a.side_effect_rate;
    g.episode.candidates = Some(CandidateConfig {
        k: a.candidates,
        every: a.every.max(1),
        ..CandidateConfig::default()
    });
    let pb = bar(a.episodes as u64, "episodes, exact and jittered");
    let r = sidefx_sim::sensitivity::measure(&g, a.jitter_mm / 1000.0, &|| pb.inc(1))?;
    pb.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{} episodes, objects moved by up to {} mm on each axis before each alternative",
        r.episodes, a.jitter_mm
    );
    println!(
        "{:<6} {:<8} {:>10} {:>8} {:>8} {:>8} {:>10} {:>13}",
        "task", "proposer", "candidates", "unsafe", "moved", "flipped", "flip rate", "unsafe flips"
    );
    for x in &r.rows {
        println!(
            "{:<6} {:<8} {:>10} {:>8} {:>8} {:>8} {:>10.3} {:>13.3}",
            x.task,
            x.proposer,
            x.candidates,
            x.unsafe_exact,
            x.unsafe_jittered,
            x.flipped,
            x.flip_rate(),
            x.unsafe_flip_rate()
        );
    }
    Ok(ExitCode::SUCCESS)
}

pub fn tasks(arg: &str) -> Result<Vec<TaskKind>> {
    if arg == "all" {
        return Ok(TaskKind::ALL.to_vec());
    }
    let mut out = Vec::new();
    for t in arg.split(',') {
        let task = TaskKind::parse(t.trim())
            .with_context(|| format!("--task: unknown task {t:?} (sweep, sort, stack or all)"))?;
        if out.contains(&task) {
            bail!("--task: {} given twice", task.name());
        }
        out.push(task);
    }
    Ok(out)
}

fn kinds(arg: &Option<String>) -> Result<Vec<SideEffectKind>> {
    let Some(s) = arg else { return Ok(vec![]) };
    s.split(',')
        .map(|k| {
            SideEffectKind::ALL
                .into_iter()
                .find(|x| x.name() == k.trim())
                .with_context(|| {
                    format!(
                        "--kinds: unknown kind {k:?} (one of {})",
                        SideEffectKind::names().join(", ")
                    )
                })
        })
        .collect()
}

pub fn config(a: &GenerateArgs) -> Result<GenerateConfig> {
    let mut cfg = GenerateConfig {
        tasks: tasks(&a.task)?,
        episodes: a.episodes,
        seed: a.seed,
        threads: a.threads,
        overwrite: a.overwrite,
        ..GenerateConfig::default()
    };
    cfg.episode.resolution = (a.resolution > 0).then_some(a.resolution);
    cfg.episode.environment_state = a.environment_state;
    cfg.episode.candidates = (a.candidates > 0).then(|| CandidateConfig {
        k: a.candidates,
        every: a.every,
        policy: a.policy_candidates,
        ..CandidateConfig::default()
    });
    cfg.episode.injection.rate = a.side_effect_rate;
    cfg.episode.injection.kinds = kinds(&a.kinds)?;
    cfg.episode.world.physics_hz = a.physics_hz;
    cfg.episode.world.control_hz = a.control_hz;
    if let Err(e) = cfg.check() {
        bail!("--{}: {}", e.setting, e.detail);
    }
    if let Some((i, n)) = a.shard {
        cfg = cfg
            .shard(i, n)
            .map_err(|e| anyhow::anyhow!("{}: {}", e.setting, e.detail))?;
    }
    Ok(cfg)
}

/// `I/N` of `--shard`.
fn parse_shard(s: &str) -> std::result::Result<(usize, usize), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("{s:?} is not I/N (e.g. 0/4)"))?;
    let num = |x: &str| {
        x.trim()
            .parse::<usize>()
            .map_err(|e| format!("{x:?} in {s:?}: {e}"))
    };
    Ok((num(i)?, num(n)?))
}

fn run_generate(a: GenerateArgs) -> Result<ExitCode> {
    let cfg = config(&a)?;
    let pb = bar(cfg.episodes as u64, "episodes");
    let t0 = Instant::now();
    let progress = |done: usize, frames: usize| {
        pb.set_position(done as u64);
        pb.set_message(format!("{frames} frames"));
    };
    let summary = match &a.policy {
        Some(policy) => {
            let file = sidefx_critic::checkpoint::run_file(policy, POLICY_FILE);
            generate_with_policy(&a.out, &cfg, &file, &a.device.open()?, progress)?
        }
        None => generate(&a.out, &cfg, progress)
            .with_context(|| format!("generating {}", a.out.display()))?,
    };
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    if a.json {
        let mut v = serde_json::to_value(&summary)?;
        v["seconds"] = serde_json::json!(secs);
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_summary(&a, &summary, secs);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_summary(a: &GenerateArgs, s: &GenerateSummary, secs: f64) {
    println!(
        "wrote {} ({} episodes, {} frames) in {secs:.1} s: {:.0} frames/s",
        a.out.display(),
        s.episodes,
        s.frames,
        s.frames as f64 / secs
    );
    for (task, [eps, frames]) in &s.tasks {
        println!("  {task:<6} {eps} episodes, {frames} frames");
    }
    let pct = |n: usize, d: usize| 100.0 * n as f64 / d.max(1) as f64;
    println!(
        "  positive frames: {} ({:.1}%); episodes with a side effect: {} ({} of them successful); perturbed: {}",
        s.positive_frames,
        pct(s.positive_frames, s.frames),
        s.side_effect_episodes,
        s.successful_side_effect_episodes,
        s.injected_episodes
    );
    println!(
        "  successful episodes: {} of {}",
        s.successful_episodes, s.episodes
    );
    for k in SideEffectKind::ALL {
        let ev = s.events.get(k.name()).copied().unwrap_or(0);
        let fr = s.kind_frames.get(k.name()).copied().unwrap_or(0);
        println!("  {:<22} {ev:>4} events {fr:>7} frames", k.name());
    }
    if s.candidates > 0 {
        println!(
            "  candidates: {} at {} branch points, {} with a side effect ({:.1}%); {} branch points hold a safe and an unsafe one",
            s.candidates,
            s.branch_points,
            s.positive_candidates,
            pct(s.positive_candidates, s.candidates),
            s.mixed_branch_points
        );
    }
    println!(
        "  per-episode success, plan and events: {}",
        a.out.join(SIDECAR).display()
    );
}

fn run_show(a: ShowArgs) -> Result<ExitCode> {
    let ds =
        Dataset::open(&a.dataset).with_context(|| format!("opening {}", a.dataset.display()))?;
    let cfg = ShowConfig {
        tiles: a.tiles.max(1),
        ..ShowConfig::default()
    };
    let s = show(&ds, a.episode, &a.out, &cfg)?;
    println!(
        "drew episode {} ({} frames, {} labeled positive, {} drawn) to {}",
        a.episode,
        s.frames,
        s.positive_frames,
        s.drawn_frames.len(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn run_bench(a: SimBenchArgs) -> Result<ExitCode> {
    if a.episodes == 0 || a.resolution == 0 {
        bail!("--episodes and --resolution must be positive");
    }
    let cfg = SimBenchConfig {
        episodes_per_task: a.episodes,
        paper_episodes: if a.paper { 500 } else { 0 },
        resolution: a.resolution,
        threads: a.threads,
        seed: 0,
    };
    let dir = tempfile::tempdir()?;
    let pb = indicatif::ProgressBar::new_spinner();
    let b = sidefx_sim::bench::run(dir.path(), &cfg, |stage| pb.set_message(stage.to_string()))?;
    pb.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&b)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:<34} {:>8} {:>9} {:>8} {:>12} {:>14}",
        "stage", "episodes", "frames", "seconds", "frames/s", "physics st/s"
    );
    let line = |what: String, t: &sidefx_sim::bench::Throughput| {
        println!(
            "{what:<34} {:>8} {:>9} {:>8.2} {:>12.0} {:>14.0}",
            t.episodes, t.frames, t.seconds, t.frames_per_s, t.physics_steps_per_s
        )
    };
    for t in &b.end_to_end {
        line(format!("{} end to end ({} threads)", t.name, b.threads), t);
    }
    for t in &b.physics_only {
        line(format!("{} physics+labels (1 thread)", t.name), t);
    }
    if let Some(t) = &b.paper {
        line(
            format!("paper-sized, {} ({} threads)", t.name, b.threads),
            t,
        );
    }
    if let Some(m) = b.peak_rss_mib {
        println!("peak RSS {m:.0} MiB");
    }
    Ok(ExitCode::SUCCESS)
}
