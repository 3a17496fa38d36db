//! `sidefx aggregate`: rounds of closed-loop collection and fine-tuning.

use crate::args::DeviceArg;
use crate::demo::StageBars;
use crate::progress::Bars;
use crate::sim::CollectSettings;
use anyhow::{Result, bail};
use clap::Args;
use sidefx_pipeline::aggregate::{AggregatePlan, FineTune, SUMMARY, aggregate};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct AggregateArgs {
    /// The critic run to begin from (folder or critic.sfxc).
    #[arg(long)]
    pub critic: PathBuf,
    /// The dataset it was trained on: each round's data begins with it.
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, default_value_t = AggregatePlan::default().rounds)]
    pub rounds: usize,
    #[command(flatten)]
    pub collect: CollectSettings,
    /// Fine-tuning steps per round.
    #[arg(long, default_value_t = FineTune::default().steps)]
    pub steps: usize,
    #[arg(long, default_value_t = FineTune::default().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = FineTune::default().warmup)]
    pub warmup: usize,
    #[arg(long, default_value_t = FineTune::default().eval_every)]
    pub eval_every: usize,
    /// Validations without improvement before a round's training stops.
    #[arg(long, default_value_t = FineTune::default().patience)]
    pub patience: usize,
    /// Share of batch elements from the candidate tables.
    #[arg(long, default_value_t = FineTune::default().candidate_fraction)]
    pub candidate_fraction: f64,
    /// Output folder: round-N/{collected,data,critic}, aggregate.json.
    #[arg(long, default_value = "sidefx-aggregate")]
    pub out: PathBuf,
    /// Redo every step even if it finished.
    #[arg(long)]
    pub fresh: bool,
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

pub fn run(a: AggregateArgs) -> Result<ExitCode> {
    if !(0.0..=1.0).contains(&a.candidate_fraction) {
        bail!("--candidate-fraction must be in [0, 1]");
    }
    let plan = AggregatePlan {
        rounds: a.rounds,
        collect: a.collect.plan()?,
        fine_tune: FineTune {
            steps: a.steps,
            lr: a.lr,
            warmup: a.warmup,
            eval_every: a.eval_every,
            patience: a.patience,
            candidate_fraction: a.candidate_fraction,
        },
    };
    let obs = StageBars(Bars::new());
    let s = aggregate(
        &a.data,
        &a.critic,
        &plan,
        &a.out,
        a.fresh,
        &a.device.open()?,
        &obs,
    )?;
    obs.0.finish();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
        return Ok(ExitCode::SUCCESS);
    }
    for r in &s.rounds {
        let c = &r.collected;
        println!(
            "round {}: collected {} episodes ({} with a side effect, {} successful; {} candidates, {} with a side effect); critic best validation MCC {:.3} at step {} -> {}",
            r.round,
            c.episodes,
            c.with_side_effects,
            c.successes,
            c.candidates,
            c.positive_candidates,
            r.best_val_mcc,
            r.best_step,
            r.critic.display()
        );
    }
    println!("  summary: {}", s.out.join(SUMMARY).display());
    println!(
        "  gate it: sidefx gate-bench --critic {}",
        s.critic.display()
    );
    Ok(ExitCode::SUCCESS)
}
