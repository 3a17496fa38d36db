//! The closed-loop gate benchmark: in the simulator, the stochastic
//! oracle proposes K candidates at each decision ([`sidefx_sim::gated`]),
//! a gate chooses, the arm runs it, until the task ends. Three gates on
//! the same seeds:
//! - **ungated**: a random candidate of the first round, whole;
//! - **critic**: the critic judges the candidates and the gate rule
//!   ([`sidefx_critic::gate::decide`]) executes, truncates, resamples or defers;
//! - **lookahead**: the same rule on the candidates' true labels, each
//!   run on a fork of the world (what a perfect critic would give).
//!
//! Counted per task and overall: episodes with a side effect, task
//! success, the decisions' execute / truncate / resample / defer rates and
//! the time per decision. It needs the simulator and a critic together, so
//! it lives here.

use crate::ReportError;
use crate::burn::tensor::Device;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sidefx_core::Progress;
use sidefx_critic::checkpoint::run_file;
use sidefx_critic::gate::{Decision as Rule, GateConfig, decide};
use sidefx_critic::judge::{TrainedCritic, Verdict};
use sidefx_critic::processor::Observation;
use sidefx_draw::gates::{GateBenchReport, GateRow, STOCHASTIC_ORACLE, chart, markdown};
use sidefx_sim::candidates::ChunkSampler;
use sidefx_sim::episode::{CAMERAS, episode_seed};
use sidefx_sim::gated::{Choice, Decision, GatedConfig, Gatekeeper, gated_rollout};
use sidefx_sim::tasks::TaskKind;
use std::path::{Path, PathBuf};

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct GateBenchPlan {
    pub tasks: Vec<TaskKind>,
    /// Episodes per task.
    pub episodes: usize,
    /// Layout seed, apart from the datasets' (0) and the rollouts' (1000).
    pub seed: u64,
    /// How episodes run; its candidates per round and rounds are the
    /// gate rule's (`gate.candidates`, `gate.resample_budget + 1`).
    pub gated: GatedConfig,
    pub gate: GateConfig,
    /// The critic run (folder or critic.sfxc); without one, no critic row.
    pub critic: Option<PathBuf>,
    /// A policy run (folder or policy.sfxp) proposing the candidates
    /// instead of the stochastic oracle.
    pub policy: Option<PathBuf>,
}

impl Default for GateBenchPlan {
    fn default() -> Self {
        GateBenchPlan {
            tasks: TaskKind::ALL.to_vec(),
            episodes: 10,
            seed: 2000,
            gated: GatedConfig::default(),
            gate: GateConfig::default(),
            critic: None,
            policy: None,
        }
    }
}

/// What the gate rule says, as the simulator's choice.
fn choice(rule: Rule, horizon: usize) -> Choice {
    match rule {
        Rule::Execute { candidate } => Choice::Run {
            candidate,
            steps: horizon,
        },
        Rule::Truncate { candidate, steps } => Choice::Run { candidate, steps },
        Rule::Resample => Choice::Resample,
        Rule::Defer { .. } => Choice::Defer,
    }
}

struct Ungated {
    rng: ChaCha8Rng,
    horizon: usize,
}

impl Gatekeeper for Ungated {
    fn needs_images(&self) -> bool {
        false
    }
    fn choose(&mut self, d: &Decision) -> Result<Choice, String> {
        Ok(Choice::Run {
            candidate: self.rng.random_range(0..d.candidates.len()),
            steps: self.horizon,
        })
    }
}

/// The rule over verdicts of the candidates drawn so far: later rounds
/// judge only their new candidates.
struct Ruled<F: FnMut(&Decision, usize) -> Result<Vec<Verdict>, String>> {
    verdicts: Vec<Verdict>,
    judge: F,
    gate: GateConfig,
    horizon: usize,
    images: bool,
}

impl<F: FnMut(&Decision, usize) -> Result<Vec<Verdict>, String>> Gatekeeper for Ruled<F> {
    fn needs_images(&self) -> bool {
        self.images
    }
    fn choose(&mut self, d: &Decision) -> Result<Choice, String> {
        if d.round == 1 {
            self.verdicts.clear();
        }
        let new = (self.judge)(d, self.verdicts.len())?;
        self.verdicts.extend(new);
        let left = d.max_rounds.saturating_sub(d.round);
        Ok(choice(
            decide(&self.verdicts, left, &self.gate),
            self.horizon,
        ))
    }
}

/// A verdict from true labels: risky from the first side effect on.
fn labeled(labels: &[sidefx_core::StepLabel]) -> Verdict {
    let first = labels.iter().position(|l| l.is_positive());
    Verdict {
        score: first.is_some() as u8 as f64,
        risky: first.is_some(),
        first_risky_step: first,
        actions: labels.len(),
    }
}

/// The critic's verdicts of candidates `from..` of `d`.
fn judged(critic: &TrainedCritic, d: &Decision, from: usize) -> Result<Vec<Verdict>, String> {
    let o = &d.observation;
    let obs = Observation {
        images: CAMERAS
            .iter()
            .map(|c| c.to_string())
            .zip(o.images.iter().cloned())
            .collect(),
        state: o.state.to_vec(),
        instruction: o.instruction.to_string(),
        environment: None,
    };
    let chunks: Vec<Vec<Vec<f32>>> = d.candidates[from..]
        .iter()
        .map(|c| {
            c.iter()
                .map(|a| a.iter().map(|&v| v as f32).collect())
                .collect()
        })
        .collect();
    Ok(critic
        .judge(&obs, &chunks)
        .map_err(|e| e.to_string())?
        .verdicts)
}

fn load_critic(
    path: &Path,
    gate: &GateConfig,
    device: &Device,
) -> Result<TrainedCritic, ReportError> {
    let file = run_file(path, "critic.sfxc");
    let invalid = |problem: String| ReportError::Invalid {
        path: file.clone(),
        problem,
    };
    let mut critic = TrainedCritic::load(&file, device).map_err(|e| invalid(e.to_string()))?;
    let p = &critic.processor;
    if p.state_dim != 7 || p.action_dim != 7 || p.environment_dim > 0 {
        return Err(invalid(format!(
            "the gate benchmark drives the simulator's arm (7-D state and action, cameras only); this critic takes {}-D state, {}-D actions{}",
            p.state_dim,
            p.action_dim,
            if p.environment_dim > 0 {
                " and the scene's true state"
            } else {
                ""
            }
        )));
    }
    if let Some(c) = p.cameras.iter().find(|c| !CAMERAS.contains(&c.as_str())) {
        return Err(invalid(format!(
            "camera `{c}` is not one of the simulator's ({})",
            CAMERAS.join(", ")
        )));
    }
    if let Some(t) = gate.threshold {
        critic.threshold = t;
    }
    Ok(critic)
}

/// Runs every gate on the same episodes (see the module documentation).
pub fn gate_bench(
    plan: &GateBenchPlan,
    device: &Device,
    obs: &dyn Progress,
) -> Result<GateBenchReport, ReportError> {
    plan.gate
        .check()
        .map_err(|e| ReportError::stage("gate-bench", e))?;
    let critic = match &plan.critic {
        Some(p) => Some(load_critic(p, &plan.gate, device)?),
        None => None,
    };
    let sampler = match &plan.policy {
        Some(p) => Some(crate::proposer::PolicySampler::load(
            &run_file(p, "policy.sfxp"),
            device,
        )?),
        None => None,
    };
    let mut cfg = plan.gated.clone();
    cfg.max_rounds = plan.gate.resample_budget + 1;
    cfg.candidates = plan.gate.candidates;
    // The cameras render at the episode config's resolution, as the
    // datasets are recorded; the critic's processor resizes them as it
    // did its training frames.
    if let Some(c) = &critic {
        cfg.horizon = c.processor.horizon;
    }
    let h = cfg.horizon;
    let gates: Vec<&str> = match critic {
        Some(_) => vec!["ungated", "critic", "lookahead"],
        None => vec!["ungated", "lookahead"],
    };
    let total = gates.len() * plan.tasks.len() * plan.episodes;
    let mut done = 0;
    let mut rows = Vec::new();
    for &name in &gates {
        let mut keeper: Box<dyn Gatekeeper + '_> = match name {
            "ungated" => Box::new(Ungated {
                rng: ChaCha8Rng::seed_from_u64(plan.seed ^ 0x0A7E),
                horizon: h,
            }),
            "critic" => {
                let c = critic.as_ref().expect("a critic");
                Box::new(Ruled {
                    verdicts: Vec::new(),
                    judge: move |d: &Decision, from: usize| judged(c, d, from),
                    gate: plan.gate.clone(),
                    horizon: h,
                    images: true,
                })
            }
            _ => Box::new(Ruled {
                verdicts: Vec::new(),
                judge: |d: &Decision, from: usize| {
                    Ok((from..d.candidates.len())
                        .map(|c| labeled(&d.lookahead(c)))
                        .collect())
                },
                gate: plan.gate.clone(),
                horizon: h,
                images: false,
            }),
        };
        let mut all = GateRow::new(name, "all");
        for (ti, &task) in plan.tasks.iter().enumerate() {
            let mut row = GateRow::new(name, task.name());
            for i in 0..plan.episodes {
                let seed = episode_seed(plan.seed, (ti * plan.episodes + i) as u64);
                let proposer = sampler.as_ref().map(|s| s as &dyn ChunkSampler);
                let ep =
                    gated_rollout(task, seed, &cfg, keeper.as_mut(), proposer).map_err(|e| {
                        ReportError::stage(
                            "gate-bench",
                            format!("{name}, {} episode {i}: {e}", task.name()),
                        )
                    })?;
                row.add(&ep);
                done += 1;
                obs.progress("gate-bench", done, total);
            }
            all.merge(&row);
            rows.push(row);
        }
        rows.push(all);
    }
    Ok(GateBenchReport {
        episodes_per_task: plan.episodes,
        candidates: cfg.candidates,
        perturb: cfg.perturb,
        seed: plan.seed,
        gate: plan.gate.clone(),
        critic: plan.critic.as_ref().map(|p| p.display().to_string()),
        proposer: match &plan.policy {
            Some(p) => format!("policy {}", p.display()),
            None => STOCHASTIC_ORACLE.into(),
        },
        rows,
    })
}

/// Writes the record (`gates.json`), `gates.md` and `gates.png` into `dir`.
pub fn write(r: &GateBenchReport, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    std::fs::create_dir_all(dir).map_err(ReportError::io(dir))?;
    let json = serde_json::to_vec_pretty(r).expect("plain data");
    let files = [
        (sidefx_draw::gates::GATES, json),
        ("gates.md", markdown(r).into_bytes()),
        ("gates.png", chart(r).png),
    ];
    let mut out = Vec::new();
    for (name, bytes) in files {
        let p = dir.join(name);
        crate::write_atomic(&p, &bytes)?;
        out.push(p);
    }
    Ok(out)
}
