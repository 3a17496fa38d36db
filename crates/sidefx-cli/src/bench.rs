//! `sidefx bench`: the performance benchmarks, printed as one table.

use crate::progress::bar;
use anyhow::Result;
use clap::Args;
use serde::Serialize;
use sidefx_dataset::bench::{DatasetBenchConfig, run as run_dataset};
use std::process::ExitCode;

#[derive(Args)]
pub struct BenchArgs {
    /// Frames written per repetition.
    #[arg(long, default_value_t = 20_000, value_parser = clap::value_parser!(u64).range(1..))]
    pub frames: u64,
    /// Repetitions (median and spread are reported).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
    pub repeat: u64,
    /// Which benchmarks: the dataset I/O, the critic (small config), or both.
    #[arg(long, value_enum, default_value = "all")]
    pub suite: Suite,
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Suite {
    Dataset,
    Critic,
    All,
}

#[derive(Serialize)]
struct Row {
    name: &'static str,
    unit: &'static str,
    median: f64,
    min: f64,
    max: f64,
}

fn row(name: &'static str, unit: &'static str, mut xs: Vec<f64>) -> Row {
    xs.sort_by(f64::total_cmp);
    Row {
        name,
        unit,
        median: xs[xs.len() / 2],
        min: xs[0],
        max: xs[xs.len() - 1],
    }
}

fn timing(name: &'static str, t: sidefx_critic::bench::Timing) -> Row {
    Row {
        name,
        unit: "ms",
        median: t.median_ms,
        min: t.min_ms,
        max: t.max_ms,
    }
}

fn one(name: &'static str, unit: &'static str, v: f64) -> Row {
    row(name, unit, vec![v])
}

/// The critic rows: the `small` flow critic on this machine's CPU.
fn critic_rows() -> Result<(Vec<Row>, sidefx_critic::bench::CriticBench)> {
    use sidefx_critic::model::{CriticConfig, HeadKind};
    let cfg = CriticConfig::small(HeadKind::Flow);
    let pb = indicatif::ProgressBar::new_spinner();
    let b = sidefx_critic::bench::run(
        &cfg,
        &Default::default(),
        &crate::critic::device(),
        &|stage| pb.set_message(format!("critic: {stage}")),
    );
    pb.finish_and_clear();
    let rows = vec![
        timing("critic: score 1 chunk (H=50, 10 flow steps)", b.one_chunk),
        timing("critic: score K=16 candidate chunks", b.k_chunks),
        timing(
            "critic: 1 chunk, prefix recomputed per step",
            b.one_chunk_uncached,
        ),
        one("critic: prefix cache speed-up", "x", b.cache_speedup),
        one(
            "critic: training (batch 32)",
            "samples/s",
            b.train_samples_per_s,
        ),
        one(
            "critic: peak RSS",
            "MiB",
            b.peak_rss_mib.unwrap_or(f64::NAN),
        ),
    ];
    Ok((rows, b))
}

pub fn run(a: BenchArgs) -> Result<ExitCode> {
    let mut rows = Vec::new();
    let mut critic = None;
    if a.suite != Suite::Dataset {
        let (r, b) = critic_rows()?;
        rows.extend(r);
        critic = Some(b);
    }
    if a.suite == Suite::Critic {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if a.json {
            println!(
                "{}",
                serde_json::to_string_pretty(
                    &serde_json::json!({"cores": cores, "rows": rows, "critic": critic})
                )?
            );
        } else {
            print_table(cores, &rows);
        }
        return Ok(ExitCode::SUCCESS);
    }
    let cfg = DatasetBenchConfig {
        frames: a.frames,
        ..Default::default()
    };
    let mut runs = Vec::new();
    for r in 0..a.repeat {
        let dir = tempfile::tempdir()?;
        let pb = bar(cfg.frames, "dataset");
        let res = run_dataset(dir.path(), cfg, &mut |stage, n, of| {
            pb.set_message(format!("{stage} {}/{}", r + 1, a.repeat));
            pb.set_length(of);
            pb.set_position(n);
        })?;
        pb.finish_and_clear();
        runs.push(res);
    }
    let col =
        |f: fn(&sidefx_dataset::bench::DatasetBench) -> f64| runs.iter().map(f).collect::<Vec<_>>();
    let dataset_rows = vec![
        row("dataset write", "frames/s", col(|r| r.write_frames_per_s)),
        row(
            "dataset sequential read",
            "frames/s",
            col(|r| r.sequential_read_frames_per_s),
        ),
        row(
            "dataset sequential read + PNG decode",
            "frames/s",
            col(|r| r.sequential_read_decoded_frames_per_s),
        ),
        row(
            "dataset random read (all columns)",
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
            "write peak RSS",
            "MiB",
            col(|r| r.write_peak_rss_mib.last().map_or(f64::NAN, |x| x.1)),
        ),
    ];
    let critic_rows = std::mem::take(&mut rows);
    rows = dataset_rows;
    rows.extend(critic_rows);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if a.json {
        let out = serde_json::json!({"cores": cores, "frames": cfg.frames, "repeat": a.repeat, "rows": rows, "critic": critic, "write_peak_rss_mib": runs.last().map(|r| &r.write_peak_rss_mib)});
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "sidefx bench: {cores} cores, {} frames of 2 x {}x{} RGB + 7-D state and action, {} runs",
            cfg.frames, cfg.image_size, cfg.image_size, a.repeat
        );
        print_rows(&rows);
        if let Some(last) = runs.last() {
            let trace: Vec<String> = last
                .write_peak_rss_mib
                .iter()
                .map(|(n, m)| format!("{n} frames: {m:.0} MiB"))
                .collect();
            println!("peak RSS while writing: {}", trace.join(", "));
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn print_rows(rows: &[Row]) {
    println!(
        "{:46} {:>12} {:>12} {:>12}  unit",
        "benchmark", "median", "min", "max"
    );
    for r in rows {
        println!(
            "{:46} {:>12.1} {:>12.1} {:>12.1}  {}",
            r.name, r.median, r.min, r.max, r.unit
        );
    }
}

fn print_table(cores: usize, rows: &[Row]) {
    println!("sidefx bench: {cores} cores");
    print_rows(rows);
}
