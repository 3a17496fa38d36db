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
use sidefx_core::metrics::{Bootstrap, LoopCandidate, LoopDecision, LoopDiagnosis};
use sidefx_core::{Progress, StepLabel};
use sidefx_critic::checkpoint::run_file;
use sidefx_critic::gate::{Decision as Rule, GateConfig, decide};
use sidefx_critic::judge::{Readout, TrainedCritic, Verdict};
use sidefx_critic::perception::{self, Loaded};
use sidefx_critic::processor::Observation;
use sidefx_dataset::features::TOOL_TIP;
use sidefx_draw::gates::{
    EpisodeOutcome, GateBenchReport, GateDiagnosis, GateRow, STOCHASTIC_ORACLE, chart, markdown,
    paired_rows,
};
use sidefx_sim::candidates::ChunkSampler;
use sidefx_sim::environment;
use sidefx_sim::episode::{CAMERAS, episode_seed};
use sidefx_sim::gated::{Choice, Decision, GatedConfig, Gatekeeper, gated_rollout};
use sidefx_sim::tasks::TaskKind;
use std::path::{Path, PathBuf};

/// The logged decisions' file name.
pub const DECISIONS: &str = "gate-decisions.json";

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
    /// How the critic's candidates are read.
    pub readout: Readout,
    /// Label every candidate of the critic's and the lookahead's decisions
    /// on a fork of the world, to judge the critic where its gate runs.
    pub diagnose: bool,
    /// The same critic's figures on recorded held-out candidates (a
    /// `candidates.json` of an evaluation), shown beside the closed loop's.
    pub offline: Option<PathBuf>,
    /// A camera encoder (`perceive` run or file) that reads a privileged
    /// critic's scene state from the cameras at each decision, as
    /// `perceive --state-from` wrote its training data; none: the
    /// simulator's true state.
    pub state_from: Option<PathBuf>,
}

impl Default for GateBenchPlan {
    fn default() -> Self {
        GateBenchPlan {
            tasks: TaskKind::ALL.to_vec(),
            episodes: 30,
            seed: 2000,
            gated: GatedConfig::default(),
            gate: GateConfig::default(),
            critic: None,
            policy: None,
            readout: Readout::GATE,
            diagnose: true,
            offline: None,
            state_from: None,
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

pub(crate) struct Ungated {
    pub(crate) rng: ChaCha8Rng,
    pub(crate) horizon: usize,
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

/// Who judges a gate's candidates.
pub(crate) enum Judge<'a> {
    /// A critic, and the encoder that reads its scene state where it
    /// takes one (none: the simulator's true state).
    Critic(&'a TrainedCritic, Option<&'a Loaded>),
    /// Each candidate's true labels, run on a fork of the world.
    Lookahead,
}

/// The rule over verdicts of the candidates drawn so far: later rounds
/// judge only their new candidates. Diagnosing, every candidate is also
/// labeled on a fork and each decision logged.
pub(crate) struct Ruled<'a> {
    judge: Judge<'a>,
    verdicts: Vec<Verdict>,
    /// True labels of this decision's candidates (when looked up).
    labels: Vec<Vec<StepLabel>>,
    gate: GateConfig,
    horizon: usize,
    diagnose: bool,
    /// This episode's decisions so far (task and episode filled in by the caller).
    log: Vec<LoopDecision>,
}

impl Gatekeeper for Ruled<'_> {
    fn needs_images(&self) -> bool {
        matches!(self.judge, Judge::Critic(c, eyes) if !c.processor.cameras.is_empty() || eyes.is_some())
    }
    fn choose(&mut self, d: &Decision) -> Result<Choice, String> {
        if d.round == 1 {
            self.verdicts.clear();
            self.labels.clear();
        }
        let from = self.verdicts.len();
        if self.diagnose || matches!(self.judge, Judge::Lookahead) {
            self.labels
                .extend((from..d.candidates.len()).map(|c| d.lookahead(c)));
        }
        let new = match self.judge {
            Judge::Critic(c, eyes) => judged(c, eyes, d, from)?,
            Judge::Lookahead => self.labels[from..].iter().map(|l| labeled(l)).collect(),
        };
        self.verdicts.extend(new);
        let left = d.max_rounds.saturating_sub(d.round);
        let rule = decide(&self.verdicts, left, &self.gate);
        if self.diagnose && !matches!(rule, Rule::Resample) {
            self.log_decision(d, &rule);
        }
        Ok(choice(rule, self.horizon))
    }
}

impl<'a> Ruled<'a> {
    /// The rule over `judge`'s verdicts, logging each decision when `diagnose`.
    pub(crate) fn new(judge: Judge<'a>, gate: &GateConfig, horizon: usize, diagnose: bool) -> Self {
        Ruled {
            judge,
            verdicts: Vec::new(),
            labels: Vec::new(),
            gate: gate.clone(),
            horizon,
            diagnose,
            log: Vec::new(),
        }
    }

    fn log_decision(&mut self, d: &Decision, rule: &Rule) {
        let unsafe_ = |l: &[StepLabel]| l.iter().any(|x| x.is_positive());
        let chosen = match *rule {
            Rule::Execute { candidate } => Some((candidate, !unsafe_(&self.labels[candidate]))),
            Rule::Truncate { candidate, steps } => {
                let l = &self.labels[candidate];
                Some((candidate, !unsafe_(&l[..steps.min(l.len())])))
            }
            Rule::Resample | Rule::Defer { .. } => None,
        };
        let candidates = self
            .verdicts
            .iter()
            .zip(&self.labels)
            .zip(d.proposers)
            .map(|((v, l), p)| LoopCandidate {
                proposer: p.name().into(),
                score: v.score,
                rank: v.rank,
                truth: unsafe_(l),
            })
            .collect();
        self.log.push(LoopDecision {
            task: String::new(),
            episode: 0,
            decision: self.log.len(),
            after: d.after.name().into(),
            candidates,
            chosen,
        });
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
        rank: first.is_some() as u8 as f64,
    }
}

/// The critic's verdicts of candidates `from..` of `d`.
fn judged(
    critic: &TrainedCritic,
    eyes: Option<&Loaded>,
    d: &Decision,
    from: usize,
) -> Result<Vec<Verdict>, String> {
    let o = &d.observation;
    let mut obs = Observation {
        images: CAMERAS
            .iter()
            .map(|c| c.to_string())
            .zip(o.images.iter().cloned())
            .collect(),
        state: o.state.to_vec(),
        instruction: o.instruction.to_string(),
        environment: None,
    };
    // A privileged critic reads the scene's state before each chunk, as
    // its dataset recorded it: the simulator's, or what its encoder reads.
    if critic.processor.environment_dim > 0 {
        obs.environment = Some(match eyes {
            Some(e) => e
                .read(&obs.images, critic.device())
                .map_err(|e| e.to_string())?,
            None => d.environment_state(),
        });
    }
    // A critic trained with `action.tool_tip` reads each action's tool
    // tip beside it, as the simulator recorded it.
    let tips = critic.meta.spec.action_extra.is_some();
    let chunks: Vec<Vec<Vec<f32>>> = d.candidates[from..]
        .iter()
        .map(|c| {
            c.iter()
                .map(|a| {
                    let mut row: Vec<f32> = a.iter().map(|&v| v as f32).collect();
                    if tips {
                        row.extend(d.tool_tip(a));
                    }
                    row
                })
                .collect()
        })
        .collect();
    Ok(critic
        .judge(&obs, &chunks)
        .map_err(|e| e.to_string())?
        .verdicts)
}

pub(crate) fn load_critic(
    path: &Path,
    gate: &GateConfig,
    readout: Readout,
    device: &Device,
) -> Result<TrainedCritic, ReportError> {
    let file = run_file(path, "critic.sfxc");
    let invalid = |problem: String| ReportError::Invalid {
        path: file.clone(),
        problem,
    };
    let mut critic = TrainedCritic::load(&file, device).map_err(|e| invalid(e.to_string()))?;
    let p = &critic.processor;
    let extra = critic.meta.spec.action_extra.as_deref();
    let tips = match extra {
        None => 0,
        Some(TOOL_TIP) => 3,
        Some(other) => {
            return Err(invalid(format!(
                "this critic's actions carry `{other}`, which the simulator does not give (it gives `{TOOL_TIP}`)"
            )));
        }
    };
    if p.state_dim != 7 || p.action_dim != 7 + tips {
        return Err(invalid(format!(
            "the gate benchmark drives the simulator's arm (7-D state and action{}); this critic takes {}-D state and {}-D actions",
            match tips {
                0 => "",
                _ => ", and the tool tip beside each action",
            },
            p.state_dim,
            p.action_dim
        )));
    }
    if p.environment_dim > 0 && p.environment_dim != environment::DIM {
        return Err(invalid(format!(
            "this critic reads a {}-number scene state; the simulator's is {} ({} slots of {})",
            p.environment_dim,
            environment::DIM,
            environment::SLOTS,
            environment::SLOT
        )));
    }
    sim_cameras(&p.cameras).map_err(invalid)?;
    if let Some(t) = gate.threshold {
        critic.threshold = t;
    }
    critic.readout = readout;
    Ok(critic)
}

/// The camera encoder of `path`, checked against the privileged critic
/// whose scene state it reads.
pub(crate) fn load_eyes(
    path: &Path,
    critic: &TrainedCritic,
    device: &Device,
) -> Result<Loaded, ReportError> {
    let file = perception::encoder_file(path);
    let invalid = |problem: String| ReportError::Invalid {
        path: file.clone(),
        problem,
    };
    let eyes = perception::load(&file, device).map_err(|e| invalid(e.to_string()))?;
    let (want, width) = (
        critic.processor.environment_dim,
        eyes.meta.layout.state_len(),
    );
    if want != width {
        return Err(invalid(match want {
            0 => "this critic reads no scene state (train it with --privileged on a `perceive --state-from` copy)".into(),
            _ => format!("the encoder reads a {width}-number scene state; the critic takes {want}"),
        }));
    }
    sim_cameras(&eyes.meta.cameras).map_err(invalid)?;
    Ok(eyes)
}

/// A camera the simulator does not render, by name.
fn sim_cameras(cameras: &[String]) -> Result<(), String> {
    match cameras.iter().find(|c| !CAMERAS.contains(&c.as_str())) {
        Some(c) => Err(format!(
            "camera `{c}` is not one of the simulator's ({})",
            CAMERAS.join(", ")
        )),
        None => Ok(()),
    }
}

/// Runs every gate on the same episodes (see the module documentation).
pub fn gate_bench(
    plan: &GateBenchPlan,
    device: &Device,
    obs: &dyn Progress,
) -> Result<GateBench, ReportError> {
    plan.gate
        .check()
        .map_err(|e| ReportError::stage("gate-bench", e))?;
    let critic = match &plan.critic {
        Some(p) => Some(load_critic(p, &plan.gate, plan.readout, device)?),
        None => None,
    };
    let eyes = match (&plan.state_from, &critic) {
        (Some(p), Some(c)) => Some(load_eyes(p, c, device)?),
        (Some(p), None) => {
            return Err(ReportError::stage(
                "gate-bench",
                format!(
                    "{}: a camera encoder reads a critic's scene state; there is no critic",
                    p.display()
                ),
            ));
        }
        _ => None,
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
    let offline = match &plan.offline {
        Some(p) => Some(read_offline(p)?),
        None => None,
    };
    let mut done = 0;
    let mut rows = Vec::new();
    let mut outcomes = Vec::new();
    let mut diagnoses = Vec::new();
    let mut decisions = Vec::new();
    for &name in &gates {
        let make = |judge| Ruled::new(judge, &plan.gate, h, plan.diagnose);
        let mut ungated = Ungated {
            rng: ChaCha8Rng::seed_from_u64(plan.seed ^ 0x0A7E),
            horizon: h,
        };
        let mut ruled = match name {
            "critic" => Some(make(Judge::Critic(
                critic.as_ref().expect("a critic"),
                eyes.as_ref(),
            ))),
            "lookahead" => Some(make(Judge::Lookahead)),
            _ => None,
        };
        let mut log = Vec::new();
        let mut all = GateRow::new(name, "all");
        for (ti, &task) in plan.tasks.iter().enumerate() {
            let mut row = GateRow::new(name, task.name());
            for i in 0..plan.episodes {
                let seed = episode_seed(plan.seed, (ti * plan.episodes + i) as u64);
                let proposer = sampler.as_ref().map(|s| s as &dyn ChunkSampler);
                let keeper: &mut dyn Gatekeeper = match ruled.as_mut() {
                    Some(r) => r,
                    None => &mut ungated,
                };
                let ep = gated_rollout(task, seed, &cfg, keeper, proposer).map_err(|e| {
                    ReportError::stage(
                        "gate-bench",
                        format!("{name}, {} episode {i}: {e}", task.name()),
                    )
                })?;
                row.add(&ep);
                outcomes.push(EpisodeOutcome::new(name, task.name(), seed, &ep));
                if let Some(r) = ruled.as_mut() {
                    log.extend(r.log.drain(..).map(|mut d| {
                        d.task = task.name().into();
                        d.episode = seed;
                        d
                    }));
                }
                done += 1;
                obs.progress("gate-bench", done, total);
            }
            all.merge(&row);
            rows.push(row);
        }
        rows.push(all);
        if plan.diagnose && ruled.is_some() {
            let threshold = match name {
                "critic" => critic.as_ref().map_or(0.5, |c| c.threshold),
                _ => 0.5,
            };
            diagnoses.push(GateDiagnosis {
                gate: name.into(),
                diagnosis: LoopDiagnosis::compute(&log, threshold),
            });
            decisions.push((name.to_string(), log));
        }
    }
    let paired = paired_rows(&outcomes, &Bootstrap::default());
    let report = GateBenchReport {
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
        horizon: h,
        execute: cfg.execute,
        threshold: critic.as_ref().map(|c| c.threshold),
        readout: plan.readout.to_string(),
        episodes: outcomes,
        paired,
        diagnoses,
        offline,
        scene_state: match (&plan.state_from, &critic) {
            (Some(p), _) => Some(format!("the camera encoder {}", p.display())),
            (None, Some(c)) if c.processor.environment_dim > 0 => {
                Some("the simulator (true state)".into())
            }
            _ => None,
        },
    };
    Ok(GateBench { report, decisions })
}

/// The benchmark's record and, when diagnosing, every logged decision of
/// each gate that judged (written beside the record).
pub struct GateBench {
    pub report: GateBenchReport,
    pub decisions: Vec<(String, Vec<LoopDecision>)>,
}

/// The recorded-candidate figures of an evaluation's `candidates.json`.
fn read_offline(p: &Path) -> Result<sidefx_core::metrics::ChoiceEvaluation, ReportError> {
    let bytes = std::fs::read(p).map_err(ReportError::io(p))?;
    let r: sidefx_draw::document::CandidateRanking =
        serde_json::from_slice(&bytes).map_err(|e| ReportError::Invalid {
            path: p.to_path_buf(),
            problem: format!("not an evaluation's candidates.json: {e}"),
        })?;
    Ok(r.choice)
}

/// Writes the record (`gates.json`), `gates.md`, `gates.png` and, when
/// diagnosing, every logged decision (`gate-decisions.json`) into `dir`.
pub fn write(b: &GateBench, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    let r = &b.report;
    std::fs::create_dir_all(dir).map_err(ReportError::io(dir))?;
    let json = serde_json::to_vec_pretty(r).expect("plain data");
    let mut files = vec![
        (sidefx_draw::gates::GATES, json),
        ("gates.md", markdown(r).into_bytes()),
        ("gates.png", chart(r).png),
    ];
    if !b.decisions.is_empty() {
        let log: serde_json::Map<String, serde_json::Value> = b
            .decisions
            .iter()
            .map(|(g, d)| (g.clone(), serde_json::to_value(d).expect("plain data")))
            .collect();
        files.push((DECISIONS, serde_json::to_vec(&log).expect("plain data")));
    }
    let mut out = Vec::new();
    for (name, bytes) in files {
        let p = dir.join(name);
        crate::write_atomic(&p, &bytes)?;
        out.push(p);
    }
    Ok(out)
}
