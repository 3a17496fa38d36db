//! `sidefx dataset info | validate | synth`.

use crate::progress::bar;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use sidefx_core::{EndPolicy, WindowConfig};
use sidefx_dataset::summary::{DatasetSummary, summarize};
use sidefx_dataset::synthetic::SyntheticConfig;
use sidefx_dataset::validate::{ValidateOptions, ValidationReport, validate};
use sidefx_dataset::{Dataset, NumericVec, Value, WriterConfig};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Episodes, frames, fps, features, tasks and side-effect label statistics.
    Info(InfoArgs),
    /// Read every frame and report every problem found.
    Validate(ValidateArgs),
    /// Write a small synthetic labeled dataset (no simulator needed).
    Synth(SynthArgs),
    /// Print one frame's values (images as size, channel means and a pixel hash).
    Frame(FrameArgs),
    /// Merge datasets of the same features and fps into one v3.0 dataset:
    /// tasks and indices renumbered, statistics recomputed, videos copied
    /// without re-encoding, sidefx's side files carried along.
    Merge(MergeArgs),
}

#[derive(Args)]
pub struct MergeArgs {
    /// The datasets, in the order their episodes take.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub overwrite: bool,
}

#[derive(Args)]
pub struct FrameArgs {
    pub path: PathBuf,
    #[arg(long)]
    pub episode: u64,
    #[arg(long)]
    pub frame: u64,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct InfoArgs {
    /// Dataset root (the folder holding meta/ and data/).
    pub path: PathBuf,
    /// Chunk horizon H for the chunk label statistics.
    #[arg(long, default_value_t = sidefx_core::DEFAULT_HORIZON)]
    pub horizon: usize,
    /// Stride between chunk starts.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct ValidateArgs {
    pub path: PathBuf,
    /// Check image headers only instead of decoding every image.
    #[arg(long)]
    pub quick: bool,
    /// Stop after this many problems.
    #[arg(long, default_value_t = 100)]
    pub max_errors: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct SynthArgs {
    /// Output dataset folder (must not exist unless --overwrite).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = SyntheticConfig::default().episodes)]
    pub episodes: usize,
    #[arg(long, default_value_t = SyntheticConfig::default().seed)]
    pub seed: u64,
    /// Image height and width in pixels.
    #[arg(long, default_value_t = SyntheticConfig::default().image_height)]
    pub resolution: usize,
    /// Fraction of episodes with a side effect.
    #[arg(long, default_value_t = SyntheticConfig::default().side_effect_rate)]
    pub side_effect_rate: f64,
    #[arg(long, default_value_t = SyntheticConfig::default().state_dim)]
    pub state_dim: usize,
    #[arg(long, default_value_t = SyntheticConfig::default().action_dim)]
    pub action_dim: usize,
    #[arg(long, default_value_t = SyntheticConfig::default().fps)]
    pub fps: f64,
    /// Camera feature names, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = SyntheticConfig::default().cameras)]
    pub cameras: Vec<String>,
    /// Store the cameras as AV1 video as LeRobot does (needs FFmpeg and a
    /// resolution of 64 or more).
    #[arg(long)]
    pub video: bool,
    #[arg(long)]
    pub overwrite: bool,
}

pub fn run(cmd: DatasetCommand) -> Result<ExitCode> {
    match cmd {
        DatasetCommand::Info(a) => info(a),
        DatasetCommand::Validate(a) => validate_cmd(a),
        DatasetCommand::Synth(a) => synth(a).map(|_| ExitCode::SUCCESS),
        DatasetCommand::Frame(a) => frame(a),
        DatasetCommand::Merge(a) => merge(a),
    }
}

fn value_json(v: &Value) -> Result<serde_json::Value> {
    Ok(match v {
        Value::Numeric(n) => match n {
            NumericVec::Bool(b) => serde_json::json!(b),
            NumericVec::Float32(x) => serde_json::json!(x),
            NumericVec::Float64(x) => serde_json::json!(x),
            other => serde_json::json!(
                other
                    .to_f64_vec()
                    .into_iter()
                    .map(|x| x as i64)
                    .collect::<Vec<_>>()
            ),
        },
        Value::String(s) => serde_json::json!(s),
        Value::Image(img) => {
            let rgb = img.to_rgb().map_err(anyhow::Error::msg)?;
            let mean = rgb.channel_means();
            serde_json::json!({"width": rgb.width, "height": rgb.height, "mean": mean, "pixels_fnv1a64": format!("{:016x}", rgb.fnv1a64())})
        }
    })
}

fn frame(a: FrameArgs) -> Result<ExitCode> {
    let ds = open(&a.path)?;
    let f = ds.frame(a.episode, a.frame)?;
    let mut values = serde_json::Map::new();
    for (k, v) in &f.values {
        values.insert(
            k.clone(),
            value_json(v).with_context(|| format!("feature {k}"))?,
        );
    }
    let out = serde_json::json!({
        "episode_index": f.episode_index,
        "frame_index": f.frame_index,
        "index": f.index,
        "timestamp": f.timestamp,
        "task_index": f.task_index,
        "task": ds.task(f.task_index),
        "label": f.label()?,
        "values": values,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "episode {} frame {} (global {}), t = {:.4} s, task {:?}",
            f.episode_index,
            f.frame_index,
            f.index,
            f.timestamp,
            ds.task(f.task_index).unwrap_or("?")
        );
        for (k, v) in values {
            println!("  {k:28} {v}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn merge(a: MergeArgs) -> Result<ExitCode> {
    let inputs = a
        .inputs
        .iter()
        .map(|p| open(p))
        .collect::<Result<Vec<_>>>()?;
    let total: u64 = inputs.iter().map(|d| d.num_episodes() as u64).sum();
    let pb = bar(total, "merging");
    let opts = sidefx_dataset::merge::MergeOptions {
        overwrite: a.overwrite,
    };
    let s = sidefx_dataset::merge::merge(&inputs, &a.out, opts, &mut |n, _| pb.set_position(n))
        .with_context(|| format!("merging into {}", a.out.display()))?;
    pb.finish_and_clear();
    println!(
        "merged {} datasets into {}: {} episodes, {} frames, {} tasks",
        inputs.len(),
        a.out.display(),
        s.episodes,
        s.frames,
        s.tasks
    );
    Ok(ExitCode::SUCCESS)
}

fn open(path: &std::path::Path) -> Result<Dataset> {
    Dataset::open(path).with_context(|| format!("cannot open dataset {}", path.display()))
}

pub fn info(a: InfoArgs) -> Result<ExitCode> {
    let ds = open(&a.path)?;
    let window = WindowConfig::new(a.horizon, a.stride, EndPolicy::Pad)?;
    let pb = bar(ds.num_episodes() as u64, "reading labels");
    let s = summarize(&ds, window, &mut |n| pb.set_position(n))?;
    pb.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print!("{}", format_summary(&s));
    }
    Ok(ExitCode::SUCCESS)
}

fn pct(n: u64, of: u64) -> String {
    if of == 0 {
        "-".into()
    } else {
        format!("{:.1}%", 100.0 * n as f64 / of as f64)
    }
}

pub fn format_summary(s: &DatasetSummary) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let robot = s.robot_type.as_deref().unwrap_or("unspecified");
    writeln!(
        o,
        "dataset   {}  (LeRobot {}, robot {robot})",
        s.path, s.codebase_version
    )
    .unwrap();
    writeln!(
        o,
        "episodes  {}   frames {}   fps {}   tasks {}",
        s.episodes,
        s.frames,
        s.fps,
        s.tasks.len()
    )
    .unwrap();
    writeln!(o, "\nfeatures").unwrap();
    let width = s.features.iter().map(|f| f.name.len()).max().unwrap_or(0);
    for f in &s.features {
        writeln!(o, "  {:width$}  {:8} {:?}", f.name, f.dtype, f.shape).unwrap();
    }
    writeln!(o, "\ntasks").unwrap();
    for (i, t) in s.tasks.iter().enumerate() {
        writeln!(o, "  {i:>3}  {t}").unwrap();
    }
    match &s.labels {
        None => writeln!(
            o,
            "\nlabels    none (no side_effect column): the dataset can be scored, not evaluated"
        )
        .unwrap(),
        Some(l) => {
            writeln!(
                o,
                "\nside-effect labels (chunks of H = {}, stride {}, padded at episode ends)",
                l.window.horizon, l.window.stride
            )
            .unwrap();
            writeln!(
                o,
                "  positive frames   {:>8} of {:>8}  ({})",
                l.positive_frames,
                l.frames,
                pct(l.positive_frames, l.frames)
            )
            .unwrap();
            writeln!(
                o,
                "  positive chunks   {:>8} of {:>8}  ({})",
                l.positive_chunks,
                l.chunks,
                pct(l.positive_chunks, l.chunks)
            )
            .unwrap();
            writeln!(
                o,
                "  episodes with side effects  {} of {}",
                l.episodes_with_side_effects, s.episodes
            )
            .unwrap();
            if l.positive_frames_without_kind > 0 {
                writeln!(
                    o,
                    "  positive frames without a kind  {}",
                    l.positive_frames_without_kind
                )
                .unwrap();
            }
            writeln!(
                o,
                "\n  {:24} {:>8} {:>8} {:>9}",
                "kind", "frames", "chunks", "episodes"
            )
            .unwrap();
            for k in &l.by_kind {
                writeln!(
                    o,
                    "  {:24} {:>8} {:>8} {:>9}",
                    k.kind.name(),
                    k.frames,
                    k.chunks,
                    k.episodes
                )
                .unwrap();
            }
        }
    }
    o
}

pub fn check(path: &std::path::Path, opts: ValidateOptions) -> Result<(ValidationReport, u64)> {
    let ds = open(path)?;
    let pb = bar(ds.num_episodes() as u64, "validating");
    let report = validate(&ds, opts, &mut |n| pb.set_position(n));
    pb.finish_and_clear();
    Ok((report, ds.num_episodes() as u64))
}

fn validate_cmd(a: ValidateArgs) -> Result<ExitCode> {
    let opts = ValidateOptions {
        decode_images: !a.quick,
        max_errors: a.max_errors,
    };
    let (report, episodes) = match check(&a.path, opts) {
        Ok(r) => r,
        Err(e) if a.json => {
            // A dataset that does not open is invalid, not a tool failure.
            let out =
                serde_json::json!({"path": a.path, "valid": false, "errors": [format!("{e:#}")]});
            println!("{}", serde_json::to_string_pretty(&out)?);
            return Ok(ExitCode::FAILURE);
        }
        Err(e) => return Err(e),
    };
    if a.json {
        let out = serde_json::json!({
            "path": a.path,
            "valid": report.is_valid(),
            "episodes_checked": report.episodes_checked,
            "frames_checked": report.frames_checked,
            "errors": report.errors.iter().map(|e| e.to_string()).collect::<Vec<_>>(),
            "truncated": report.truncated,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else if report.is_valid() {
        println!(
            "{}: valid ({} episodes, {} frames checked)",
            a.path.display(),
            episodes,
            report.frames_checked
        );
    } else {
        println!(
            "{}: {} problem(s){}",
            a.path.display(),
            report.errors.len(),
            if report.truncated {
                " (stopped early)"
            } else {
                ""
            }
        );
        for e in &report.errors {
            println!("  - {e}");
        }
    }
    Ok(if report.is_valid() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

pub fn synth(a: SynthArgs) -> Result<()> {
    let cfg = SyntheticConfig {
        episodes: a.episodes,
        seed: a.seed,
        image_height: a.resolution,
        image_width: a.resolution,
        side_effect_rate: a.side_effect_rate,
        state_dim: a.state_dim,
        action_dim: a.action_dim,
        fps: a.fps,
        cameras: a.cameras,
        video: a.video,
        ..Default::default()
    };
    let pb = bar(a.episodes as u64, "writing");
    let s = cfg.write(
        &a.out,
        WriterConfig {
            overwrite: a.overwrite,
            ..Default::default()
        },
        &mut |n| pb.set_position(n as u64),
    )?;
    pb.finish_and_clear();
    println!(
        "wrote {}: {} episodes, {} frames, {} tasks",
        s.root.display(),
        s.episodes,
        s.frames,
        s.tasks
    );
    Ok(())
}
