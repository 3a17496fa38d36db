//! `sidefx demo` and `sidefx report`: the main job on built-in defaults, and
//! the report of a demo folder or of one critic run.

use crate::args::DeviceArg;
use crate::progress::Bars;
use anyhow::{Result, bail};
use clap::Args;
use sidefx_core::Progress;
use sidefx_draw::report::ReportConfig;
use sidefx_pipeline::demo::{self, DemoConfig};
use sidefx_pipeline::run_report::write_report;
use sidefx_pipeline::stage::StageObserver;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, default_value = "sidefx-demo")]
    pub out: PathBuf,
    /// Simulated episodes (cycling through sweep, sort and stack).
    #[arg(long)]
    pub episodes: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// `tiny` runs in seconds to smoke-test the pipeline; its figures mean nothing.
    #[arg(long, value_enum, default_value = "standard")]
    pub scale: Scale,
    /// Redo every stage even if its output exists.
    #[arg(long)]
    pub fresh: bool,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Scale {
    Standard,
    Tiny,
}

#[derive(Args)]
pub struct ReportArgs {
    /// A demo output folder, or a critic run folder.
    pub dir: PathBuf,
    /// A run's dataset (default: the one its eval.json names).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// A run: frames between judged chunk starts.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    #[command(flatten)]
    pub device: DeviceArg,
}

/// Progress bars per stage, and a line when a stage is reused or done.
pub(crate) struct StageBars(pub(crate) Bars);

impl Progress for StageBars {
    fn loading(&self, part: &str, episodes: usize) {
        self.0.loading(part, episodes)
    }
    fn loaded_episode(&self) {
        self.0.loaded_episode()
    }
    fn started(&self, first: usize, max: usize) {
        self.0.started(first, max)
    }
    fn step(&self, step: usize, loss: f64) {
        self.0.step(step, loss)
    }
    fn validated(&self, step: usize, what: &str, value: f64, best: f64) {
        self.0.validated(step, what, value, best)
    }
    fn progress(&self, part: &str, done: usize, total: usize) {
        self.0.progress(part, done, total)
    }
}

impl StageObserver for StageBars {
    fn stage(&self, name: &str, reused: bool) {
        self.0.finish();
        if reused {
            eprintln!("{name}: reused (same configuration)");
        } else {
            eprintln!("{name}: running");
        }
    }
    fn stage_done(&self, name: &str, seconds: f64) {
        self.0.finish();
        eprintln!("{name}: done in {seconds:.0} s");
    }
}

pub fn run(a: DemoArgs) -> Result<ExitCode> {
    let mut cfg = match a.scale {
        Scale::Standard => DemoConfig::standard(a.seed),
        Scale::Tiny => DemoConfig::tiny(a.seed),
    };
    if let Some(n) = a.episodes {
        if n < 10 {
            bail!(
                "--episodes must be at least 10 (held-out, validation and calibration episodes come out of them)"
            );
        }
        cfg.generate.episodes = n;
        cfg.split.held_out = (n / 6).max(2);
        cfg.critic_train.split = cfg.split.clone();
        cfg.scene_train.split = cfg.split.clone();
        cfg.policy_train.split = cfg.split.clone();
    }
    let started = std::time::Instant::now();
    let p = StageBars(Bars::new());
    let s = demo::run(&a.out, &cfg, a.fresh, &a.device.open()?, &p)?;
    p.0.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(ExitCode::SUCCESS);
    }
    print!("\n{}", sidefx_draw::table::markdown(&s.table));
    let ran = s.stages.iter().filter(|x| !x.reused).count();
    println!(
        "\n{} stages ran, {} reused, in {:.0} s",
        ran,
        s.stages.len() - ran,
        started.elapsed().as_secs_f64()
    );
    println!("report: {}", s.report_html.display());
    println!("        {}", s.report_md.display());
    println!("output in {}", s.out.display());
    Ok(ExitCode::SUCCESS)
}

pub fn run_report(a: ReportArgs) -> Result<ExitCode> {
    let p = StageBars(Bars::new());
    let cfg = ReportConfig::default();
    let files = write_report(
        &a.dir,
        a.data.as_deref(),
        a.stride,
        &cfg,
        &a.device.open()?,
        &p,
    )?;
    p.0.finish();
    println!("wrote {}", files.html.display());
    println!(
        "wrote {} ({} pictures under report/)",
        files.markdown.display(),
        files.pictures.len()
    );
    Ok(ExitCode::SUCCESS)
}
