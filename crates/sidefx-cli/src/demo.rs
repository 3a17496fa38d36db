//! `sidefx demo`: the main job on built-in defaults.
//!
//! For now this covers the simulation and dataset stages: it simulates the
//! three tasks with injected side effects into a labeled LeRobot dataset,
//! validates it, prints its summary and draws a side-effect episode.
//! Training and evaluation join it as they land.

use crate::dataset::{check, format_summary};
use crate::progress::bar;
use anyhow::{Result, bail};
use clap::Args;
use sidefx_core::WindowConfig;
use sidefx_dataset::Dataset;
use sidefx_dataset::summary::summarize;
use sidefx_dataset::validate::ValidateOptions;
use sidefx_sim::record::{GenerateConfig, generate};
use sidefx_sim::show::{ShowConfig, show};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "sidefx-demo")]
    pub out: PathBuf,
    /// Simulated episodes (cycling through sweep, sort and stack).
    #[arg(long, default_value_t = 24)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Redo every stage even if its output exists.
    #[arg(long)]
    pub fresh: bool,
}

pub fn run(a: DemoArgs) -> Result<ExitCode> {
    let data = a.out.join("dataset");
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    // Reuse a finished dataset made with the same settings unless asked not
    // to; a partial one never reads.
    if a.fresh || !same_settings(&data, a.episodes, a.seed) {
        std::fs::create_dir_all(&a.out)?;
        let cfg = GenerateConfig {
            episodes: a.episodes,
            seed: a.seed,
            overwrite: true,
            ..GenerateConfig::default()
        };
        let pb = bar(cfg.episodes as u64, "simulating");
        let s = generate(&data, &cfg, |n, _| pb.set_position(n as u64))?;
        pb.finish_and_clear();
        println!(
            "simulated {} episodes ({} frames) into {}",
            s.episodes,
            s.frames,
            data.display()
        );
    } else {
        println!("reusing {}", data.display());
    }
    let (report, _) = check(&data, ValidateOptions::default())?;
    if !report.is_valid() {
        for e in &report.errors {
            eprintln!("  - {e}");
        }
        bail!("the demo dataset failed validation");
    }
    println!("validated {} frames", report.frames_checked);
    let ds = Dataset::open(&data)?;
    let pb = bar(ds.num_episodes() as u64, "reading labels");
    let s = summarize(&ds, WindowConfig::default(), &mut |n| pb.set_position(n))?;
    pb.finish_and_clear();
    print!("\n{}", format_summary(&s));
    // Draw the first episode with a labeled side effect.
    let shown = (0..ds.num_episodes() as u64)
        .find(|&e| matches!(ds.labels(e), Ok(Some(l)) if l.iter().any(|s| s.is_positive())));
    if let Some(e) = shown {
        let png = a.out.join(format!("episode-{e}.png"));
        show(&ds, e, &png, &ShowConfig::default())?;
        println!("\nepisode {e} drawn with its labels: {}", png.display());
    }
    println!("\noutput in {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}

/// Whether `data` is a finished demo dataset of `episodes` episodes made
/// with `seed` (its sidecar records each episode's seed).
fn same_settings(data: &std::path::Path, episodes: usize, seed: u64) -> bool {
    let Ok(ds) = Dataset::open(data) else {
        return false;
    };
    let Ok(sidecar) = std::fs::read_to_string(data.join(sidefx_sim::record::SIDECAR)) else {
        return false;
    };
    let first: Option<serde_json::Value> = sidecar
        .lines()
        .next()
        .and_then(|l| serde_json::from_str(l).ok());
    ds.num_episodes() == episodes
        && first.and_then(|v| v["seed"].as_u64())
            == Some(sidefx_sim::episode::episode_seed(seed, 0))
}
