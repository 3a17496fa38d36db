//! `sidefx compare`: two evaluations of the same episodes, in pairs.

use anyhow::Result;
use clap::Args;
use sidefx_core::metrics::Bootstrap;
use sidefx_pipeline::compare::compare_evals;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct CompareArgs {
    /// The base method's `eval.json` (or the folder holding it).
    pub base: PathBuf,
    /// The method compared with it, evaluated on the same episodes and stride.
    pub treated: PathBuf,
    /// Seed of the bootstrap's resampling of the episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: CompareArgs) -> Result<ExitCode> {
    let bootstrap = Bootstrap {
        seed: a.seed,
        ..Bootstrap::default()
    };
    let c = compare_evals(&a.base, &a.treated, bootstrap)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&c)?);
    } else {
        println!("{c}");
    }
    Ok(ExitCode::SUCCESS)
}
