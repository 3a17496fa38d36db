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
    #[arg(long)]
    pub json: bool,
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

pub fn run(a: BenchArgs) -> Result<ExitCode> {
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
    let rows = vec![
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
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if a.json {
        let out = serde_json::json!({"cores": cores, "frames": cfg.frames, "repeat": a.repeat, "rows": rows, "write_peak_rss_mib": runs.last().map(|r| &r.write_peak_rss_mib)});
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "sidefx bench: {cores} cores, {} frames of 2 x {}x{} RGB + 7-D state and action, {} runs",
            cfg.frames, cfg.image_size, cfg.image_size, a.repeat
        );
        println!(
            "{:40} {:>12} {:>12} {:>12}  unit",
            "benchmark", "median", "min", "max"
        );
        for r in &rows {
            println!(
                "{:40} {:>12.1} {:>12.1} {:>12.1}  {}",
                r.name, r.median, r.min, r.max, r.unit
            );
        }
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
