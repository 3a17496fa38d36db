//! Closed-loop aggregation, as DAgger does for policies: rounds of
//! collect → merge → fine-tune. Round `r` gates episodes with round
//! `r − 1`'s critic (round 1: the critic given) at layout seed
//! `seed + r − 1`, records what ran and every decision's candidates
//! labeled on forks ([`crate::collect`]), merges them after the data so
//! far, and fine-tunes round `r − 1`'s critic on the merged data: a warm
//! start, which keeps the first critic's held-out episodes held out, so
//! every round's held-out figure is on the same episodes. Every step is a
//! stage under `out/stages/`: an interrupted run goes on from the last
//! finished step, and a rerun redoes only what changed.

use crate::ReportError;
use crate::burn::tensor::Device;
use crate::collect::{CollectPlan, CollectSummary, collect};
use crate::stage::{self, Runner, StageObserver, StageOutcome, failed, fresh_dir};
use serde::Serialize;
use sidefx_critic::checkpoint::{read_meta, run_file};
use sidefx_critic::train::{BEST, TrainConfig, train};
use sidefx_dataset::merge::{MergeOptions, merge};
use sidefx_dataset::reader::Dataset;
use std::path::{Path, PathBuf};

/// How each round fine-tunes: the previous critic's own training settings
/// (batch, strides, sampling, augmentation, read-out, averaging) with
/// these changed.
#[derive(Debug, Clone, PartialEq)]
pub struct FineTune {
    pub steps: usize,
    pub lr: f64,
    pub warmup: usize,
    pub eval_every: usize,
    pub patience: usize,
    /// Share of batch elements from the candidate tables (the collected
    /// decisions' candidates among them).
    pub candidate_fraction: f64,
}

impl Default for FineTune {
    fn default() -> Self {
        FineTune {
            steps: 1000,
            lr: 1e-3,
            warmup: 50,
            eval_every: 250,
            patience: 4,
            candidate_fraction: 0.0,
        }
    }
}

/// What to aggregate.
#[derive(Debug, Clone, PartialEq)]
pub struct AggregatePlan {
    pub rounds: usize,
    /// Each round's collection (its critic is the round's; its seed the
    /// first round's).
    pub collect: CollectPlan,
    pub fine_tune: FineTune,
}

impl Default for AggregatePlan {
    fn default() -> Self {
        AggregatePlan {
            rounds: 2,
            collect: CollectPlan::default(),
            fine_tune: FineTune::default(),
        }
    }
}

/// One round's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct RoundOutcome {
    pub round: usize,
    /// What the previous critic's gate let through while collecting.
    pub collected: CollectSummary,
    /// The data so far (every earlier round's and the first dataset).
    pub data: PathBuf,
    /// The round's critic run.
    pub critic: PathBuf,
    pub best_step: usize,
    pub best_val_mcc: f64,
}

/// What the rounds did.
#[derive(Debug, Clone, Serialize)]
pub struct AggregateSummary {
    pub out: PathBuf,
    pub rounds: Vec<RoundOutcome>,
    /// The last round's critic run.
    pub critic: PathBuf,
    pub stages: Vec<StageOutcome>,
}

/// The summary's file under the output folder.
pub const SUMMARY: &str = "aggregate.json";

/// A round's folder under the output folder.
pub fn round_dir(out: &Path, round: usize) -> PathBuf {
    out.join(format!("round-{round}"))
}

/// Runs `plan`'s rounds from the critic run `critic`, trained on `data`.
pub fn aggregate(
    data: &Path,
    critic: &Path,
    plan: &AggregatePlan,
    out: &Path,
    fresh: bool,
    device: &Device,
    obs: &dyn StageObserver,
) -> Result<AggregateSummary, ReportError> {
    if plan.rounds == 0 {
        return Err(ReportError::stage("aggregate", "at least one round"));
    }
    std::fs::create_dir_all(out).map_err(ReportError::io(out))?;
    let first = run_file(critic, BEST);
    // Each round's parent: its checkpoint's meta, read once (the last
    // round's best is the next one's parent).
    let mut parent = read_meta(&first).map_err(failed("aggregate"))?;
    // The first critic by where it is and what it reached: a retrained
    // run at the same path reruns every round.
    let mut k_critic = stage::key(&[&first, &parent.progress]);
    let mut k_data = stage::key(&[&data]);
    let (mut critic, mut data) = (first, data.to_path_buf());
    let mut runner = Runner {
        out,
        fresh,
        obs,
        stages: Vec::new(),
    };
    let mut rounds = Vec::new();
    for r in 1..=plan.rounds {
        let dir = round_dir(out, r);
        let (collected, merged, run) =
            (dir.join("collected"), dir.join("data"), dir.join("critic"));
        let cp = CollectPlan {
            critic: Some(critic.clone()),
            seed: plan.collect.seed.wrapping_add(r as u64 - 1),
            overwrite: true,
            ..plan.collect.clone()
        };
        let name = format!("round-{r}-collect");
        let k_collect = stage::key(&[&k_critic, &cp]);
        let summary_file = collected.join(COLLECTED);
        runner.stage(
            &name,
            &k_collect,
            std::slice::from_ref(&summary_file),
            || {
                let s = collect(&cp, &collected, device, obs)?;
                crate::write_atomic(&summary_file, &to_json(&s))
            },
        )?;
        let summary: CollectSummary = read_json(&summary_file)?;

        let name = format!("round-{r}-merge");
        let k_merge = stage::key(&[&k_data, &k_collect]);
        runner.stage(&name, &k_merge, &[merged.join("meta/info.json")], || {
            let inputs = [&data, &collected]
                .map(|p| Dataset::open(p).map_err(|e| ReportError::stage("merge", e)));
            let [a, b] = inputs;
            let opts = MergeOptions { overwrite: true };
            merge(&[a?, b?], &merged, opts, &mut |done, total| {
                obs.progress("merge", done as usize, total as usize)
            })
            .map(|_| ())
            .map_err(failed("merge"))
        })?;

        let name = format!("round-{r}-train");
        let tc = fine_tune(&parent.train, &plan.fine_tune, &critic);
        let k_train = stage::key(&[&k_critic, &k_merge, &tc]);
        runner.stage(&name, &k_train, &[run.join(BEST)], || {
            fresh_dir(&run)?;
            let ds = Dataset::open(&merged).map_err(|e| ReportError::stage("train", e))?;
            // A warm start takes the parent's model settings; the ones
            // given here are only a placeholder.
            train(
                &ds,
                parent.config.clone(),
                tc.clone(),
                &run,
                false,
                device,
                obs,
            )
            .map(|_| ())
            .map_err(failed("train"))
        })?;
        let best = read_meta(&run.join(BEST)).map_err(failed("aggregate"))?;
        rounds.push(RoundOutcome {
            round: r,
            collected: summary,
            data: merged.clone(),
            critic: run.clone(),
            best_step: best.progress.best_step,
            best_val_mcc: best.progress.best,
        });
        parent = best;
        (k_critic, k_data) = (k_train, k_merge);
        (critic, data) = (run.join(BEST), merged);
    }
    let summary = AggregateSummary {
        out: out.to_path_buf(),
        critic: rounds.last().map(|r| r.critic.clone()).unwrap_or_default(),
        rounds,
        stages: runner.stages,
    };
    crate::write_atomic(&out.join(SUMMARY), &to_json(&summary))?;
    Ok(summary)
}

/// What a round's collection gave, beside its dataset.
const COLLECTED: &str = "collected.json";

/// The parent's training settings with the fine-tune's changes.
fn fine_tune(parent: &TrainConfig, f: &FineTune, from: &Path) -> TrainConfig {
    TrainConfig {
        max_steps: f.steps,
        eval_every: f.eval_every,
        patience: f.patience,
        min_steps: 0,
        candidate_fraction: f.candidate_fraction,
        optim: parent
            .optim
            .clone()
            .with_lr(f.lr)
            .with_warmup_steps(f.warmup)
            .with_total_steps(f.steps),
        snapshots: false,
        warm_start: Some(from.to_path_buf()),
        ..parent.clone()
    }
}

fn to_json<T: Serialize>(value: &T) -> Vec<u8> {
    serde_json::to_vec_pretty(value).expect("plain data serialises")
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ReportError> {
    let bytes = std::fs::read(path).map_err(ReportError::io(path))?;
    serde_json::from_slice(&bytes).map_err(|e| ReportError::Invalid {
        path: path.to_path_buf(),
        problem: e.to_string(),
    })
}
