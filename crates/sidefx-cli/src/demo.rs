//! `sidefx demo`: the main job on built-in defaults.
//!
//! For now this covers the dataset stage of the pipeline: it writes a
//! synthetic labeled dataset, validates it and prints its summary. Simulation,
//! training and evaluation join it as they land.

use crate::dataset::{SynthArgs, check, format_summary, synth};
use crate::progress::bar;
use anyhow::{Result, bail};
use clap::Args;
use sidefx_core::WindowConfig;
use sidefx_dataset::Dataset;
use sidefx_dataset::summary::summarize;
use sidefx_dataset::validate::ValidateOptions;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "sidefx-demo")]
    pub out: PathBuf,
    /// Episodes of the synthetic dataset.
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
    // Reuse a finished dataset unless asked not to; a partial one never reads.
    if a.fresh || Dataset::open(&data).is_err() {
        std::fs::create_dir_all(&a.out)?;
        synth(SynthArgs {
            out: data.clone(),
            episodes: a.episodes,
            seed: a.seed,
            resolution: 64,
            side_effect_rate: 0.5,
            overwrite: true,
        })?;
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
    println!("\noutput in {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}
