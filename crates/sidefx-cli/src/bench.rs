//! `sidefx bench`: the project's performance benchmarks on small fixed
//! workloads, printed as one table (median and spread over repetitions).

use crate::args::DeviceArg;
use crate::progress::bar;
use anyhow::Result;
use clap::Args;
use serde::Serialize;
use sidefx_critic::bench::{CriticBench, CriticBenchConfig, Timing};
use sidefx_dataset::bench::{DatasetBench, DatasetBenchConfig, run as run_dataset};
use sidefx_sim::bench::{SimBench, SimBenchConfig};
use std::process::ExitCode;

#[derive(Args)]
pub struct BenchArgs {
    /// Frames written per dataset repetition.
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// Simulated episodes per task per repetition.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..))]
    pub sim_episodes: u64,
    /// Repetitions of the simulator, dataset and training measurements
    /// (critic latencies repeat 20 times each).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
    pub repeat: u64,
    /// Which benchmarks.
    #[arg(long, value_enum, default_value = "all")]
    pub suite: Suite,
    /// The critic preset timed (`tiny` is the demo's).
    #[arg(long, value_enum, default_value = "small")]
    pub critic: crate::args::Preset,
    /// Actions per action token of the timed critic (default: the preset's).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub action_patch: Option<u64>,
    /// Consecutive actions per suffix token, each reading out their scores
    /// (default: the preset's; must divide the horizon). The flow head's
    /// ten suffix passes are most of a chunk's scoring time.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub suffix_patch: Option<u64>,
    /// The trained critic the server suite serves (folder or critic.sfxc,
    /// e.g. sidefx-demo/critic); `--suite serve` needs it, `all` skips
    /// the server without it.
    #[arg(long)]
    pub serve_critic: Option<std::path::PathBuf>,
    /// `--suite pi`: which backbone.
    #[arg(long, value_enum, default_value = "pi05")]
    pub pi: crate::critic::BackboneArg,
    /// `--suite pi`: the published sizes or `transformers`' test sizes.
    #[arg(long, value_enum, default_value = "full")]
    pub pi_size: crate::critic::PiSizeArg,
    /// `--suite pi`: the language model and the expert in bf16.
    #[arg(long)]
    pub bf16: bool,
    /// `--suite pi`: parts that do not train in the timed training step.
    #[arg(long, value_enum, default_value = "none")]
    pub freeze: crate::critic::FreezeArg,
    /// `--suite pi`: the training step's batch (0 = no training step).
    #[arg(long, default_value_t = 2)]
    pub train_batch: usize,
    #[arg(long, conflicts_with = "markdown")]
    pub json: bool,
    /// Print a Markdown title and table (as scripts/gpu-check collects).
    #[arg(long)]
    pub markdown: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Suite {
    Sim,
    Dataset,
    Critic,
    /// AV1 decoding of a 224x224 camera (needs FFmpeg to make the video).
    Video,
    /// `sidefx serve` against calling the critic directly.
    Serve,
    /// The critic on a π backbone with random weights (`--pi`,
    /// `--pi-size`, `--bf16`, `--freeze`); not part of `all`.
    Pi,
    All,
}

#[derive(Serialize)]
struct Row {
    name: String,
    unit: &'static str,
    median: f64,
    min: f64,
    max: f64,
}

fn row(name: impl Into<String>, unit: &'static str, mut xs: Vec<f64>) -> Row {
    xs.sort_by(f64::total_cmp);
    Row {
        name: name.into(),
        unit,
        median: xs[xs.len() / 2],
        min: xs[0],
        max: xs[xs.len() - 1],
    }
}

fn spread(name: &str, unit: &'static str, t: Timing) -> Row {
    Row {
        name: name.into(),
        unit,
        median: t.median,
        min: t.min,
        max: t.max,
    }
}

/// The simulator: per task, labeled frames/s end to end on every core, and
/// physics with labeling on one core.
fn sim_rows(a: &BenchArgs) -> Result<(Vec<Row>, Vec<SimBench>)> {
    let cfg = SimBenchConfig {
        episodes_per_task: a.sim_episodes as usize,
        ..SimBenchConfig::default()
    };
    let mut runs = Vec::new();
    let pb = bar(a.repeat, "simulator");
    for _ in 0..a.repeat {
        let dir = tempfile::tempdir()?;
        runs.push(sidefx_sim::bench::run(dir.path(), &cfg, |stage| {
            pb.set_message(format!("sim: {stage}"))
        })?);
        pb.inc(1);
    }
    pb.finish_and_clear();
    let mut rows = Vec::new();
    let tasks: Vec<String> = runs[0].end_to_end.iter().map(|t| t.name.clone()).collect();
    for (i, task) in tasks.iter().enumerate() {
        rows.push(row(
            format!("sim {task}: labeled frames, end to end"),
            "frames/s",
            runs.iter().map(|r| r.end_to_end[i].frames_per_s).collect(),
        ));
        rows.push(row(
            format!("sim {task}: physics + labels, 1 core"),
            "frames/s",
            runs.iter()
                .map(|r| r.physics_only[i].frames_per_s)
                .collect(),
        ));
        rows.push(row(
            format!("sim {task}: physics steps, 1 core"),
            "steps/s",
            runs.iter()
                .map(|r| r.physics_only[i].physics_steps_per_s)
                .collect(),
        ));
    }
    Ok((rows, runs))
}

/// `repeat` runs of a benchmark, each in a fresh scratch folder, behind
/// one progress bar that names the stage.
fn repeated<T>(
    repeat: u64,
    len: u64,
    label: &'static str,
    mut run: impl FnMut(&std::path::Path, &mut dyn FnMut(&str, u64, u64)) -> sidefx_dataset::Result<T>,
) -> Result<Vec<T>> {
    let mut runs = Vec::new();
    for r in 0..repeat {
        let dir = tempfile::tempdir()?;
        let pb = bar(len, label);
        let res = run(dir.path(), &mut |stage, n, of| {
            pb.set_message(format!("{stage} {}/{repeat}", r + 1));
            pb.set_length(of);
            pb.set_position(n);
        })?;
        pb.finish_and_clear();
        runs.push(res);
    }
    Ok(runs)
}

fn dataset_rows(a: &BenchArgs) -> Result<(Vec<Row>, Vec<DatasetBench>)> {
    let cfg = DatasetBenchConfig {
        frames: a.frames,
        ..Default::default()
    };
    let runs = repeated(a.repeat, cfg.frames, "dataset", |dir, progress| {
        run_dataset(dir, cfg, progress)
    })?;
    let col = |f: fn(&DatasetBench) -> f64| runs.iter().map(f).collect::<Vec<_>>();
    let name = |s: &str| {
        format!(
            "dataset {s} ({}x{} x2 + 7-D)",
            cfg.image_size, cfg.image_size
        )
    };
    let rows = vec![
        row(name("write"), "frames/s", col(|r| r.write_frames_per_s)),
        row(
            name("sequential read"),
            "frames/s",
            col(|r| r.sequential_read_frames_per_s),
        ),
        row(
            name("read + PNG decode"),
            "frames/s",
            col(|r| r.sequential_read_decoded_frames_per_s),
        ),
        row(
            name("random read"),
            "frames/s",
            col(|r| r.random_read_frames_per_s),
        ),
        row(
            "dataset random read (state, action)",
            "frames/s",
            col(|r| r.random_read_state_action_frames_per_s),
        ),
        row(
            "dataset size on disk",
            "bytes/frame",
            col(|r| r.bytes_on_disk as f64 / r.frames as f64),
        ),
        row(
            "dataset write peak RSS",
            "MiB",
            col(|r| r.write_peak_rss_mib.last().map_or(f64::NAN, |x| x.1)),
        ),
    ];
    Ok((rows, runs))
}

fn video_rows(a: &BenchArgs) -> Result<(Vec<Row>, Vec<sidefx_dataset::bench::VideoBench>)> {
    let cfg = sidefx_dataset::bench::VideoBenchConfig::default();
    let runs = repeated(a.repeat, cfg.frames, "video", |dir, progress| {
        sidefx_dataset::bench::video(dir, cfg, progress)
    })?;
    let col =
        |f: fn(&sidefx_dataset::bench::VideoBench) -> f64| runs.iter().map(f).collect::<Vec<_>>();
    let s = cfg.size;
    let rows = vec![
        row(
            format!("video AV1 decode, sequential ({s}x{s})"),
            "frames/s",
            col(|r| r.sequential_decode_frames_per_s),
        ),
        row(
            format!("video AV1 random frame, median ({s}x{s})"),
            "ms",
            col(|r| r.random_frame_ms_median),
        ),
        row(
            format!("video AV1 random frame, p95 ({s}x{s})"),
            "ms",
            col(|r| r.random_frame_ms_p95),
        ),
        row("video open (mp4 index)", "ms", col(|r| r.open_ms)),
        row(
            format!("video SVT-AV1 encode via FFmpeg ({s}x{s})"),
            "frames/s",
            col(|r| r.encode_frames_per_s),
        ),
    ];
    Ok((rows, runs))
}

/// The critic: the chosen preset's flow critic on this machine's CPU (or GPU).
fn critic_rows(a: &BenchArgs) -> Result<(Vec<Row>, CriticBench)> {
    let mut cfg = a.critic.config(sidefx_critic::model::HeadKind::Flow);
    if let Some(p) = a.action_patch {
        cfg.action_patch = p as usize;
    }
    if let Some(p) = a.suffix_patch {
        cfg.suffix_patch = p as usize;
    }
    let bc = CriticBenchConfig {
        train_repeat: a.repeat as usize,
        ..CriticBenchConfig::default()
    };
    let pb = indicatif::ProgressBar::new_spinner();
    let b = sidefx_critic::bench::run(&cfg, &bc, &a.device.open()?, &|stage| {
        pb.set_message(format!("critic: {stage}"))
    });
    pb.finish_and_clear();
    let k = b.candidates;
    let mut rows = vec![
        spread("critic: 1 chunk (H=50, 10 flow steps)", "ms", b.one_chunk),
        spread(
            "critic: 1 chunk, no prefix cache",
            "ms",
            b.one_chunk_uncached,
        ),
        spread(&format!("critic: {k} candidate chunks"), "ms", b.k_chunks),
        spread(
            &format!("critic: {k} candidates, two threads"),
            "ms",
            b.k_chunks_two_threads,
        ),
        spread(
            &format!("critic: {k} candidates, no prefix cache"),
            "ms",
            b.k_chunks_uncached,
        ),
        spread("critic, staged prefix: 1 chunk", "ms", b.staged_one_chunk),
        spread(
            &format!("critic, staged prefix: {k} candidates"),
            "ms",
            b.staged_k_chunks,
        ),
        spread(
            &format!("critic, staged prefix: {k} candidates, two threads"),
            "ms",
            b.staged_k_chunks_two_threads,
        ),
        row(
            "critic: prefix cache speed-up, 1 chunk",
            "x",
            vec![b.cache_speedup],
        ),
        spread(
            &format!("critic: training (batch {})", bc.train_batch),
            "samples/s",
            b.train_samples_per_s,
        ),
        spread(
            &format!("critic: training (batch {}), two threads", bc.train_batch),
            "samples/s",
            b.train_samples_per_s_two_threads,
        ),
        row(
            "critic: training speed-up, two threads",
            "x",
            vec![b.train_speedup],
        ),
        row(
            "machine: two-thread arithmetic scaling (ideal 2)",
            "x",
            vec![b.cpu_two_thread_scaling],
        ),
        row(
            "critic: peak RSS",
            "MiB",
            vec![b.peak_rss_mib.unwrap_or(f64::NAN)],
        ),
    ];
    if let Some(mib) = b.device_reserved_mib {
        rows.push(row("critic: device memory reserved", "MiB", vec![mib]));
    }
    Ok((rows, b))
}

pub fn run(a: BenchArgs) -> Result<ExitCode> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut rows = Vec::new();
    let mut detail = serde_json::Map::new();
    let on = |s: Suite| a.suite == s || a.suite == Suite::All;
    if on(Suite::Sim) {
        let (r, runs) = sim_rows(&a)?;
        rows.extend(r);
        detail.insert("sim".into(), serde_json::to_value(&runs)?);
    }
    if on(Suite::Dataset) {
        let (r, runs) = dataset_rows(&a)?;
        rows.extend(r);
        detail.insert("dataset".into(), serde_json::to_value(&runs)?);
    }
    if on(Suite::Video) {
        let (r, runs) = video_rows(&a)?;
        rows.extend(r);
        detail.insert("video".into(), serde_json::to_value(&runs)?);
    }
    if on(Suite::Critic) {
        let (r, b) = critic_rows(&a)?;
        rows.extend(r);
        detail.insert("critic".into(), serde_json::to_value(&b)?);
    }
    if a.suite == Suite::Pi {
        let (r, b) = pi_rows(&a)?;
        rows.extend(r);
        detail.insert("pi".into(), serde_json::to_value(&b)?);
    }
    if on(Suite::Serve) {
        match (&a.serve_critic, a.suite) {
            (Some(run), _) => {
                let (r, b) = serve_rows(run, a.device)?;
                rows.extend(r);
                detail.insert("serve".into(), serde_json::to_value(&b)?);
            }
            (None, Suite::Serve) => anyhow::bail!(
                "--suite serve needs --serve-critic RUN (a trained critic, e.g. sidefx-demo/critic)"
            ),
            (None, _) => {}
        }
    }
    if a.json {
        let out = serde_json::json!({"cores": cores, "repeat": a.repeat, "critic_preset": a.critic.name(), "device": a.device.spec.to_string(), "rows": rows, "detail": detail});
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        let device = detail
            .get("critic")
            .and_then(|c| c["device"].as_str())
            .map(|name| format!(", device {} ({name})", a.device.spec))
            .unwrap_or_default();
        let title = format!(
            "sidefx bench: {cores} cores, {} repetitions (critic latencies: 20), critic preset {}{device}",
            a.repeat,
            a.critic.name()
        );
        if a.markdown {
            println!(
                "# {title}\n\n| benchmark | median | min | max | unit |\n|---|---:|---:|---:|---|"
            );
            for r in &rows {
                println!(
                    "| {} | {:.1} | {:.1} | {:.1} | {} |",
                    r.name, r.median, r.min, r.max, r.unit
                );
            }
        } else {
            println!("{title}");
            println!(
                "{:46} {:>12} {:>12} {:>12}  unit",
                "benchmark", "median", "min", "max"
            );
            for r in &rows {
                println!(
                    "{:46} {:>12.1} {:>12.1} {:>12.1}  {}",
                    r.name, r.median, r.min, r.max, r.unit
                );
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The critic on a π backbone, random weights, on the chosen device.
fn pi_rows(a: &BenchArgs) -> Result<(Vec<Row>, sidefx_critic::pi::bench::PiBench)> {
    use sidefx_critic::pi::bench::{PiBenchConfig, run};
    let (kind, size, freeze) = crate::critic::pi_choice(a.pi, a.pi_size, a.freeze)?;
    let pi = sidefx_critic::pi::setup::random(kind, size)
        .with_bf16(a.bf16)
        .with_freeze_vision(freeze.vision)
        .with_freeze_language(freeze.language);
    let cfg =
        sidefx_critic::model::CriticConfig::on_pi(pi, sidefx_critic::model::HeadKind::Flow, 2);
    let bc = PiBenchConfig {
        repeat: a.repeat as usize,
        train_batch: a.train_batch,
        ..PiBenchConfig::default()
    };
    let pb = indicatif::ProgressBar::new_spinner();
    let b = run(&cfg, &bc, &a.device.open()?, &|stage| {
        pb.set_message(format!("π critic: {stage}"))
    });
    pb.finish_and_clear();
    let k = b.candidates;
    let name = |what: &str| {
        format!(
            "π critic ({}, {}): {what}",
            if b.bf16 { "bf16" } else { "f32" },
            b.device
        )
    };
    let mut rows = vec![
        row(name("parameters"), "M", vec![b.parameters as f64 / 1e6]),
        row(name("building it"), "s", vec![b.init_seconds]),
        spread(
            &name(&format!(
                "1 chunk (H={}, {} flow steps)",
                cfg.horizon, b.flow_steps
            )),
            "ms",
            b.one_chunk,
        ),
        spread(&name(&format!("{k} candidate chunks")), "ms", b.k_chunks),
        spread(
            &name("1 chunk, no prefix cache"),
            "ms",
            b.one_chunk_uncached,
        ),
    ];
    if let Some(t) = b.train_step {
        rows.push(spread(
            &name(&format!("training step (batch {})", b.train_batch)),
            "ms",
            t,
        ));
    }
    for (what, mib) in [
        (
            "device memory reserved after scoring",
            b.device_reserved_after_scoring_mib,
        ),
        (
            "device memory reserved after training",
            b.device_reserved_after_training_mib,
        ),
    ] {
        if let Some(mib) = mib {
            rows.push(row(name(what), "MiB", vec![mib]));
        }
    }
    Ok((rows, b))
}

fn serve_rows(
    run: &std::path::Path,
    device: DeviceArg,
) -> Result<(Vec<Row>, sidefx_serve::bench::ServeBench)> {
    use sidefx_critic::checkpoint::run_file;
    let file = run_file(run, "critic.sfxc");
    let critic = sidefx_critic::judge::TrainedCritic::load(&file, &device.open()?)?;
    let cfg = sidefx_serve::bench::ServeBenchConfig::default();
    let b = sidefx_serve::bench::run(critic, &cfg).map_err(anyhow::Error::msg)?;
    let px = format!("2×{0}×{0}", b.image);
    let mut rows = Vec::new();
    for (name, l) in [
        (
            format!("judge directly, {px}, K={}", b.candidates),
            &b.direct,
        ),
        (format!("serve, 1 client, {px}"), &b.one_client),
        (
            format!("serve, {} clients, {px}", b.clients),
            &b.many_clients,
        ),
    ] {
        rows.push(Row {
            name: name.clone(),
            unit: "ms",
            median: l.p50,
            min: l.min,
            max: l.max,
        });
        rows.push(Row {
            name: format!("{name}: p99"),
            unit: "ms",
            median: l.p99,
            min: l.p99,
            max: l.p99,
        });
    }
    rows.push(Row {
        name: format!("serve overhead over judge (medians), {} errors", b.errors),
        unit: "ms",
        median: b.overhead_ms,
        min: b.overhead_ms,
        max: b.overhead_ms,
    });
    Ok((rows, b))
}
