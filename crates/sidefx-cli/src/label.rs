//! `sidefx label apply | export`: side-effect labels between a dataset and
//! a label file.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use sidefx_dataset::Dataset;
use sidefx_dataset::label_file::LabelFile;
use sidefx_dataset::relabel::{ApplyOptions, apply, export};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum LabelCommand {
    /// Write a labeled copy of a dataset: label columns and statistics from
    /// the label file, every other file (the videos) the original's bytes.
    Apply(ApplyArgs),
    /// Write a dataset's labels as a label file (episodes with labels count
    /// as reviewed).
    Export(ExportArgs),
}

#[derive(Args)]
pub struct ApplyArgs {
    /// The dataset to label.
    pub dataset: PathBuf,
    /// The label file (docs/labels.md).
    pub labels: PathBuf,
    /// Where the labeled copy goes (must not exist unless --overwrite).
    #[arg(long)]
    pub out: PathBuf,
    /// Write episodes nobody has reviewed as free of side effects.
    #[arg(long)]
    pub allow_unreviewed: bool,
    #[arg(long)]
    pub overwrite: bool,
}

#[derive(Args)]
pub struct ExportArgs {
    pub dataset: PathBuf,
    /// The label file to write.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(cmd: LabelCommand) -> Result<ExitCode> {
    match cmd {
        LabelCommand::Apply(a) => {
            let ds = Dataset::open(&a.dataset)
                .with_context(|| format!("cannot open dataset {}", a.dataset.display()))?;
            let labels = LabelFile::read(&a.labels)?;
            let opts = ApplyOptions {
                allow_unreviewed: a.allow_unreviewed,
                overwrite: a.overwrite,
            };
            let s = apply(&ds, &labels, &a.labels, &a.out, opts)?;
            println!(
                "labeled {} episodes ({} side-effect frames) into {}: {} data files rewritten, {} files linked, {} copied",
                s.episodes,
                s.positive_frames,
                a.out.display(),
                s.data_files,
                s.linked,
                s.copied
            );
            if !s.unreviewed.is_empty() {
                eprintln!(
                    "warning: {} unreviewed episodes written as free of side effects",
                    s.unreviewed.len()
                );
            }
        }
        LabelCommand::Export(a) => {
            let ds = Dataset::open(&a.dataset)
                .with_context(|| format!("cannot open dataset {}", a.dataset.display()))?;
            let labels = export(&ds)?;
            labels.write(&a.out)?;
            let n: usize = labels.episodes.iter().map(|e| e.intervals.len()).sum();
            println!(
                "wrote {} intervals over {} episodes to {}",
                n,
                labels.episodes.len(),
                a.out.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
