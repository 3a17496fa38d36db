//! `sidefx`: the command-line front end. Parsing, progress bars and printing
//! only; the work happens in the library crates.

mod aggregate;
mod allocator;
mod args;
mod baselines;
mod bench;
mod compare;
mod critic;
mod dataset;
mod demo;
mod gate_bench;
mod label;
mod perceive;
mod progress;
mod serve;
mod sim;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "sidefx",
    version,
    about = "Predict the side effects of a robot's action chunks before they run"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect, check and create LeRobot datasets.
    Dataset {
        #[command(subcommand)]
        command: dataset::DatasetCommand,
    },
    /// Simulate Ravens-style tasks and write labeled datasets; draw episodes.
    Sim {
        #[command(subcommand)]
        command: sim::SimCommand,
    },
    /// Side-effect labels in and out of datasets (label files, docs/labels.md).
    Label {
        #[command(subcommand)]
        command: label::LabelCommand,
    },
    /// Train a side effect critic on a labeled LeRobot dataset.
    Train(critic::TrainArgs),
    /// Pretrain a camera encoder on the scene's true state, for `train --camera-init`.
    Perceive(perceive::PerceiveArgs),
    /// Judge a trained critic on its held-out episodes (paper Table I metrics and more).
    Eval(critic::EvalArgs),
    /// Two evaluations of the same episodes (eval.json), compared in pairs: the MCC difference with its paired interval.
    Compare(compare::CompareArgs),
    /// The learned policy of the baselines.
    Policy {
        #[command(subcommand)]
        command: baselines::PolicyCommand,
    },
    /// Fit FAIL-Detect (logpZO, RND) on a policy's features and calibrate its bands.
    FailDetect(baselines::FailDetectArgs),
    /// The main job on built-in defaults: simulate, train the critics and baselines, evaluate, report.
    Demo(demo::DemoArgs),
    /// Write report.html and report.md for a demo folder or a critic run.
    Report(demo::ReportArgs),
    /// Run the performance benchmarks and print one table.
    Bench(bench::BenchArgs),
    /// The gates closed loop in the simulator: side effects prevented, at what cost.
    GateBench(gate_bench::GateBenchArgs),
    /// Serve a critic, a policy or a gate in openpi's websocket policy-server format.
    Serve(serve::ServeArgs),
    /// Rounds of closed-loop collection with a critic's gate and fine-tuning on what it met.
    Aggregate(aggregate::AggregateArgs),
}

fn main() -> ExitCode {
    allocator::keep_freed_pages();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Dataset { command } => dataset::run(command),
        Command::Sim { command } => sim::run(command),
        Command::Label { command } => label::run(command),
        Command::Train(args) => critic::run_train(args),
        Command::Perceive(args) => perceive::run(args),
        Command::Eval(args) if args.table.is_some() => baselines::run_table(table_args(args)),
        Command::Eval(args) => critic::run_eval(args),
        Command::Compare(args) => compare::run(args),
        Command::Policy { command } => baselines::run_policy(command),
        Command::FailDetect(args) => baselines::run_fail_detect(args),
        Command::Demo(args) => demo::run(args),
        Command::Report(args) => demo::run_report(args),
        Command::Bench(args) => bench::run(args),
        Command::Serve(args) => serve::run_serve(args),
        Command::GateBench(args) => gate_bench::run(args),
        Command::Aggregate(args) => aggregate::run(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `sidefx eval --table`'s arguments, for the table command.
fn table_args(a: critic::EvalArgs) -> crate::baselines::TableArgs {
    crate::baselines::TableArgs {
        data: a.data,
        name: a.name,
        flow: a.flow,
        bce: a.bce,
        scene_only: a.scene_only,
        fail_detect: a.fail_detect,
        vlm: a.vlm,
        backbones: a.table == Some(critic::TableChoice::Backbone),
        pi05: a.pi05,
        pi0: a.pi0,
        paligemma: a.paligemma,
        sections: a.sections,
        stride: a.stride,
        out: a
            .out
            .unwrap_or_else(|| std::path::PathBuf::from("sidefx-table")),
        json: a.json,
        device: a.device,
    }
}
