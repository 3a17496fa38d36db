//! `sidefx gate-bench`: the gates closed loop in the simulator.

use crate::args::{DeviceArg, tasks};
use crate::progress::Bars;
use anyhow::Result;
use clap::Args;
use sidefx_critic::gate::GateConfig;
use sidefx_draw::gates::markdown;
use sidefx_pipeline::gate_bench::{GateBenchPlan, gate_bench, write};
use sidefx_sim::gated::GatedConfig;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct GateBenchArgs {
    /// The critic run to gate with (folder or critic.sfxc); without it,
    /// only the ungated and lookahead gates run.
    #[arg(long)]
    pub critic: Option<PathBuf>,
    /// A policy run (folder or policy.sfxp) proposing the candidates
    /// instead of the stochastic oracle.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// sweep, sort, stack or all.
    #[arg(long, default_value = "all")]
    pub task: String,
    /// Episodes per task.
    #[arg(long, default_value_t = GateBenchPlan::default().episodes)]
    pub episodes: usize,
    #[arg(long, default_value_t = GateBenchPlan::default().seed)]
    pub seed: u64,
    /// Candidates per round.
    #[arg(long, default_value_t = GateConfig::default().candidates)]
    pub candidates: usize,
    /// Probability that a candidate is a perturbation of the oracle's chunk.
    #[arg(long, default_value_t = GatedConfig::default().perturb)]
    pub perturb: f64,
    /// Actions run before the next decision.
    #[arg(long, default_value_t = GatedConfig::default().execute)]
    pub execute: usize,
    /// The shortest safe prefix worth executing, in actions.
    #[arg(long, default_value_t = GateConfig::default().min_prefix)]
    pub min_prefix: usize,
    /// Rounds of more candidates when nothing can be executed.
    #[arg(long, default_value_t = GateConfig::default().resample_budget)]
    pub resample_budget: usize,
    /// Score at or above which an action is risky (default: the critic's).
    #[arg(long)]
    pub threshold: Option<f64>,
    /// Folder for gates.{json,md,png}.
    #[arg(long, default_value = "sidefx-gate-bench")]
    pub out: PathBuf,
    /// Print the report as JSON instead of Markdown.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub device: DeviceArg,
}

pub fn run(a: GateBenchArgs) -> Result<ExitCode> {
    let plan = GateBenchPlan {
        tasks: tasks(&a.task)?,
        episodes: a.episodes,
        seed: a.seed,
        gated: GatedConfig {
            perturb: a.perturb,
            execute: a.execute,
            ..GatedConfig::default()
        },
        gate: GateConfig {
            candidates: a.candidates,
            threshold: a.threshold,
            min_prefix: a.min_prefix,
            resample_budget: a.resample_budget,
        },
        critic: a.critic,
        policy: a.policy,
    };
    let bars = Bars::new();
    let report = gate_bench(&plan, &a.device.open()?, &bars)?;
    bars.finish();
    let files = write(&report, &a.out)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!("{}", markdown(&report));
        for f in files {
            println!("  {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
