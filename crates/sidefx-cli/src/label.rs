//! `sidefx label apply | export`: side-effect labels between a dataset and
//! a label file.

use crate::args::DeviceArg;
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
    /// Open the labeling page: cameras in sync, a frame-accurate timeline,
    /// keyboard shortcuts, the critic's scores; every edit saved at once.
    Serve(ServeArgs),
}

#[derive(Args)]
pub struct ServeArgs {
    pub dataset: PathBuf,
    /// The label file (default: DATASET.labels.json beside the dataset;
    /// created from the dataset's own labels when missing).
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// A trained critic (run folder or critic.sfxc) whose scores the
    /// timeline shows.
    #[arg(long)]
    pub critic: Option<PathBuf>,
    /// Frames between the critic's chunk starts.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    /// Address to listen on; loopback unless you mean to share the page.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: std::net::IpAddr,
    /// Port (0 = any free one).
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// Who is labeling (recorded with every edit; default: $USER).
    #[arg(long, env = "USER")]
    pub user: Option<String>,
    #[command(flatten)]
    pub device: DeviceArg,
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
        LabelCommand::Serve(a) => serve(a)?,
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

fn serve(a: ServeArgs) -> Result<()> {
    let labels = a.labels.clone().unwrap_or_else(|| {
        let name = a
            .dataset
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "dataset".into());
        a.dataset.with_file_name(format!("{name}.labels.json"))
    });
    let cfg = sidefx_label::LabelConfig {
        dataset: a.dataset.clone(),
        labels,
        critic: a.critic,
        stride: a.stride,
        addr: std::net::SocketAddr::new(a.host, a.port),
        user: a.user,
        device: a.device.open()?,
    };
    let server = sidefx_label::LabelServer::bind(&cfg)
        .with_context(|| format!("cannot serve {}", a.dataset.display()))?;
    println!(
        "labeling {} at http://{}/ (labels saved to {}); Ctrl+C stops",
        a.dataset.display(),
        server.addr(),
        server.labels_path().display()
    );
    use std::io::Write;
    std::io::stdout().flush()?;
    server.run(4);
    Ok(())
}
