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
    /// Control steps a subtask may take before it is given up.
    #[arg(long, default_value_t = GatedConfig::default().max_steps)]
    pub max_steps: usize,
    /// The shortest safe prefix worth executing, in actions.
    #[arg(long, default_value_t = GateConfig::default().min_prefix)]
    pub min_prefix: usize,
    /// Rounds of more candidates when nothing can be executed.
    #[arg(long, default_value_t = GateConfig::default().resample_budget)]
    pub resample_budget: usize,
    #[command(flatten)]
    pub pick: crate::args::PickArg,
    /// Score at or above which an action is risky (default: the critic's).
    #[arg(long)]
    pub threshold: Option<f64>,
    /// How the critic's candidates are read: median (one flow sample,
    /// ordered by the clamped score), raw (the same sample ordered by the
    /// flow's unclamped end), expected (the flow's expected score, one
    /// Euler step from t = 1) or mean:N (the mean of N flow samples).
    #[arg(long, default_value_t = GateBenchPlan::default().readout)]
    pub readout: sidefx_critic::judge::Readout,
    /// Do not label every candidate of the critic's and the lookahead's
    /// decisions (the closed-loop diagnosis).
    #[arg(long)]
    pub no_diagnosis: bool,
    /// An evaluation's candidates.json, to show the critic's figures on
    /// recorded held-out candidates beside the closed loop's.
    #[arg(long)]
    pub offline: Option<PathBuf>,
    /// A camera encoder (`sidefx perceive` run or file) that reads a
    /// privileged critic's scene state from the cameras at each decision,
    /// as `perceive --state-from` wrote its training data (default: the
    /// simulator's true state).
    #[arg(long)]
    pub state_from: Option<PathBuf>,
    /// Folder for gates.{json,md,png} and gate-decisions.json.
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
            max_steps: a.max_steps,
            ..GatedConfig::default()
        },
        gate: GateConfig {
            candidates: a.candidates,
            threshold: a.threshold,
            min_prefix: a.min_prefix,
            resample_budget: a.resample_budget,
            pick: a.pick.pick,
            pick_margin: a.pick.pick_margin,
        },
        critic: a.critic,
        policy: a.policy,
        readout: a.readout,
        diagnose: !a.no_diagnosis,
        offline: a.offline,
        state_from: a.state_from,
    };
    let bars = Bars::new();
    let bench = gate_bench(&plan, &a.device.open()?, &bars)?;
    bars.finish();
    let files = write(&bench, &a.out)?;
    let report = bench.report;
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
