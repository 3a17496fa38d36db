//! Closed-loop collection: gated episodes in the simulator — the
//! stochastic oracle proposing, a critic's gate (or none) choosing — written
//! as a labeled dataset of what ran, with every decision's candidates and
//! their true labels (each run on a fork of the world) as its candidate
//! table. These are the states and candidates a gate meets, which recorded
//! episodes hold too rarely (see `docs/closed-loop.md`); the dataset merges
//! with generated ones (`sidefx dataset merge`) to train on.

use crate::ReportError;
use crate::burn::tensor::Device;
use crate::gate_bench::{Judge, Ruled, Ungated, load_critic};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sidefx_core::Progress;
use sidefx_critic::gate::GateConfig;
use sidefx_critic::judge::Readout;
use sidefx_dataset::candidates::CandidateWriter;
use sidefx_sim::episode::episode_seed;
use sidefx_sim::gated::{GatedConfig, Gatekeeper, gated_rollout};
use sidefx_sim::record::{
    SIDECAR, STATE_NAMES, candidate_rows, episode_writer, sidecar_line, write_episode,
};
use sidefx_sim::tasks::TaskKind;
use std::path::{Path, PathBuf};

/// What to collect.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectPlan {
    pub tasks: Vec<TaskKind>,
    /// Episodes per task.
    pub episodes: usize,
    /// Layout seed, apart from the datasets' (0), the rollouts' (1000) and
    /// the gate benchmark's (2000).
    pub seed: u64,
    /// How episodes run (its `record` is set here); its episode config is
    /// the dataset's (cameras, resolution), to merge with generated data.
    pub gated: GatedConfig,
    pub gate: GateConfig,
    /// The critic whose gate chooses (none: a random candidate, ungated).
    pub critic: Option<PathBuf>,
    pub readout: Readout,
    pub overwrite: bool,
}

impl Default for CollectPlan {
    fn default() -> Self {
        CollectPlan {
            tasks: TaskKind::ALL.to_vec(),
            episodes: 30,
            seed: 3000,
            gated: GatedConfig::default(),
            gate: GateConfig::default(),
            critic: None,
            readout: Readout::GATE,
            overwrite: false,
        }
    }
}

/// What was collected.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CollectSummary {
    pub out: PathBuf,
    pub episodes: usize,
    pub frames: usize,
    pub with_side_effects: usize,
    pub successes: usize,
    pub candidates: usize,
    pub positive_candidates: usize,
}

/// Runs the plan's gated episodes and writes them to `out`.
pub fn collect(
    plan: &CollectPlan,
    out: &Path,
    device: &Device,
    obs: &dyn Progress,
) -> Result<CollectSummary, ReportError> {
    plan.gate
        .check()
        .map_err(|e| ReportError::stage("collect", e))?;
    if plan.tasks.is_empty() || plan.episodes == 0 {
        return Err(ReportError::stage(
            "collect",
            "collection needs at least one task and one episode",
        ));
    }
    let critic = match &plan.critic {
        Some(p) => Some(load_critic(p, &plan.gate, plan.readout, device)?),
        None => None,
    };
    let mut cfg = plan.gated.clone();
    cfg.record = true;
    cfg.max_rounds = plan.gate.resample_budget + 1;
    cfg.candidates = plan.gate.candidates;
    if let Some(c) = &critic {
        cfg.horizon = c.processor.horizon;
    }
    let invalid = |e: String| ReportError::Invalid {
        path: out.to_path_buf(),
        problem: e,
    };
    let mut writer =
        episode_writer(out, &cfg.episode, plan.overwrite).map_err(|e| invalid(e.to_string()))?;
    let mut table =
        CandidateWriter::create(writer.partial_path(), cfg.horizon, STATE_NAMES.len(), true)
            .map_err(|e| invalid(e.to_string()))?;
    let mut keeper: Box<dyn Gatekeeper + '_> = match &critic {
        Some(c) => Box::new(Ruled::new(
            Judge::Critic(c, None),
            &plan.gate,
            cfg.horizon,
            false,
        )),
        None => Box::new(Ungated {
            rng: ChaCha8Rng::seed_from_u64(plan.seed ^ 0x0A7E),
            horizon: cfg.horizon,
        }),
    };
    let total = plan.tasks.len() * plan.episodes;
    let mut summary = CollectSummary {
        out: out.to_path_buf(),
        ..CollectSummary::default()
    };
    let mut sidecar = Vec::new();
    for (ti, &task) in plan.tasks.iter().enumerate() {
        for i in 0..plan.episodes {
            let index = ti * plan.episodes + i;
            let seed = episode_seed(plan.seed, index as u64);
            let g = gated_rollout(task, seed, &cfg, keeper.as_mut(), None).map_err(|e| {
                ReportError::stage("collect", format!("{} episode {i}: {e}", task.name()))
            })?;
            let ep = &g.episode;
            write_episode(&mut writer, ep).map_err(|e| invalid(e.to_string()))?;
            let rows = candidate_rows(index, ep);
            table.write(&rows).map_err(|e| invalid(e.to_string()))?;
            serde_json::to_writer(&mut sidecar, &sidecar_line(index, ep))
                .expect("JSON into memory");
            sidecar.push(b'\n');
            summary.episodes += 1;
            summary.frames += ep.frames.len();
            summary.with_side_effects += ep.labels.steps.iter().any(|l| l.is_positive()) as usize;
            summary.successes += ep.success as usize;
            summary.candidates += rows.len();
            summary.positive_candidates += ep
                .candidates
                .iter()
                .filter(|c| c.labels.iter().any(|l| l.is_positive()))
                .count();
            obs.progress("collect", index + 1, total);
        }
    }
    table.finish().map_err(|e| invalid(e.to_string()))?;
    let side = writer.partial_path().join(SIDECAR);
    std::fs::write(&side, &sidecar).map_err(ReportError::io(&side))?;
    writer.finish().map_err(|e| invalid(e.to_string()))?;
    Ok(summary)
}
