//! Gated closed-loop episodes: at each decision a proposer offers K
//! candidate chunks, a gate ([`Gatekeeper`]) picks what runs — a chunk,
//! a prefix of one, more candidates, or nothing (defer) — and the arm
//! executes it, until the task ends. The episode is labeled like any
//! other, so the side effects that got through are counted.
//!
//! The proposer here is the **stochastic oracle**: the oracle's next
//! chunk, each candidate replaced with probability `perturb` by one of
//! the injector's perturbations of it ([`crate::candidates::perturb`]), so
//! side effects are about as common as in the datasets. The oracle plans
//! from the world as it is (`Oracle::regular`), and plans afresh whenever
//! the arm ran something other than its plan.
//!
//! With a learned policy given ([`ChunkSampler`]), the candidates are its
//! samples for the current cameras, state and instruction instead: what a
//! deployed robot would propose.
//!
//! A deferral hands the decision to a person: the arm holds still for
//! `execute` control steps and the next decision draws afresh. Nothing is
//! run that no gate chose, so deferring costs time and, in the end, task
//! success; deferrals are counted.
//! The gate may also look ahead: [`Decision::lookahead`] runs a candidate
//! on a fork of the world and labels it (the upper bound of any critic).

use crate::candidates::{ChunkSampler, History, perturb};
use crate::episode::{Episode, EpisodeConfig, Run, cameras, end_subtask};
use crate::recorder::{Observation, Recorder};
use crate::tasks::{TaskKind, subtask_done};
use crate::world::World;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sidefx_core::StepLabel;
use sidefx_dataset::image::RgbImage;

/// How gated episodes run.
#[derive(Debug, Clone, PartialEq)]
pub struct GatedConfig {
    pub episode: EpisodeConfig,
    /// Candidates per round.
    pub candidates: usize,
    /// Actions per candidate (H).
    pub horizon: usize,
    /// Probability that a candidate is a perturbation, not the oracle's chunk.
    pub perturb: f64,
    /// Actions of the chosen chunk run before the next decision.
    pub execute: usize,
    /// Rounds of candidates a gate may ask for at one decision.
    pub max_rounds: usize,
    /// Control steps a subtask may take before it is given up.
    pub max_steps: usize,
    /// Steps a lookahead lets the scene settle after a candidate.
    pub settle_steps: usize,
}

impl Default for GatedConfig {
    fn default() -> Self {
        GatedConfig {
            episode: EpisodeConfig::default(),
            candidates: 4,
            horizon: sidefx_core::DEFAULT_HORIZON,
            perturb: 0.3,
            execute: 25,
            max_rounds: 2,
            max_steps: 600,
            settle_steps: 30,
        }
    }
}

/// What a gate decides at one decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Choice {
    /// Run the first `steps` actions of candidate `candidate` (at most
    /// `execute` of them run before the next decision).
    Run { candidate: usize, steps: usize },
    /// K more candidates, then decide again over all of them.
    Resample,
    /// Run nothing: the arm holds still for `execute` steps.
    Defer,
}

/// One decision's candidates and what the gate may look at.
pub struct Decision<'a> {
    /// The cameras (empty unless the gate asked for images), the state
    /// and the subtask's instruction.
    pub observation: Observation<'a>,
    /// Every candidate drawn at this decision so far (all rounds).
    pub candidates: &'a [Vec<[f64; 7]>],
    /// Rounds drawn so far (1 at first).
    pub round: usize,
    pub max_rounds: usize,
    world: &'a World,
    traces: &'a [crate::labeler::StepTrace],
    history: History<'a>,
    settle_steps: usize,
    subtask: usize,
}

impl Decision<'_> {
    /// The labels candidate `c` would get: it is run on a fork of the world.
    pub fn lookahead(&self, c: usize) -> Vec<StepLabel> {
        let mut traces = self.traces.to_vec();
        let keep = traces.len();
        self.history.run(
            self.world.fork(),
            &mut traces,
            keep,
            &self.candidates[c],
            self.subtask,
            self.settle_steps,
        )
    }
}

/// Chooses what runs (see [`Choice`]).
pub trait Gatekeeper {
    /// Whether [`Decision::observation`] needs camera images (rendering is
    /// most of a decision's cost when nothing looks at them).
    fn needs_images(&self) -> bool;
    fn choose(&mut self, d: &Decision) -> Result<Choice, String>;
}

/// What happened at the decisions of one episode.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GateCounts {
    pub decisions: usize,
    pub executed: usize,
    pub truncated: usize,
    /// Decisions that drew more than one round.
    pub resampled: usize,
    pub deferred: usize,
    /// Candidates drawn in all.
    pub candidates: usize,
    /// Seconds the gate spent choosing (wall clock).
    pub gate_seconds: f64,
}

impl GateCounts {
    pub fn add(&mut self, o: &GateCounts) {
        self.decisions += o.decisions;
        self.executed += o.executed;
        self.truncated += o.truncated;
        self.resampled += o.resampled;
        self.deferred += o.deferred;
        self.candidates += o.candidates;
        self.gate_seconds += o.gate_seconds;
    }
}

/// A gated episode and its decisions.
pub struct GatedEpisode {
    pub episode: Episode,
    pub counts: GateCounts,
}

/// One gated episode of `task` laid out from `seed`; the proposer's draws
/// come from `seed` too, so every gate sees the same first candidates.
pub fn gated_rollout(
    task: TaskKind,
    seed: u64,
    cfg: &GatedConfig,
    gate: &mut dyn Gatekeeper,
    policy: Option<&dyn ChunkSampler>,
) -> Result<GatedEpisode, String> {
    let ec = &cfg.episode;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut oracle = task.build(&mut rng, None);
    let mut draws = ChaCha8Rng::seed_from_u64(seed ^ 0x6A7E_5C1D_93B2_F048);
    let mut world = World::new(oracle.scene(), ec.world);
    world.settle(ec.labeler.rest_speed, 10);
    let initial = Recorder::poses(&world);
    let mut rec = Recorder::new(Vec::new());
    let mut eyes = if gate.needs_images() || policy.is_some() {
        cameras(ec.resolution)
    } else {
        Vec::new()
    };
    let subtasks = oracle.subtasks().to_vec();
    let motion = ec.trajectories();
    let mut counts = GateCounts::default();
    let mut subtask_success = Vec::new();
    for k in 0..subtasks.len() {
        let mut steps = 0;
        // the oracle's plan from the world as it is, and how far it has run
        let mut plan: Vec<[f64; 7]> = Vec::new();
        let mut at = 0;
        while steps < cfg.max_steps {
            // A policy proposes from what it sees; the subtask ends when
            // its goal holds, as in a policy rollout.
            if policy.is_some() && subtask_done(&world, &subtasks, k) {
                break;
            }
            if policy.is_none() && at >= plan.len() {
                // Between primitives only, as a scripted episode: a block
                // carried over its zone is not yet placed there.
                if subtask_done(&world, &subtasks, k) {
                    break;
                }
                // Left holding something off the plan, the arm first puts
                // it down: the oracle plans from an empty gripper.
                let next = match world.held() {
                    Some(h) => put_down(&world, h, &mut draws),
                    None => oracle.regular(&world, k).map(|p| p.primitive),
                };
                let Some(next) = next else { break };
                match next.actions(&world, &motion) {
                    Ok(a) if !a.is_empty() => (plan, at) = (a, 0),
                    _ => break,
                }
            }
            // the oracle's next chunk (a policy's candidates need none)
            let hold = plan.last().copied().unwrap_or(world.hold_action());
            let base: Vec<[f64; 7]> = (0..cfg.horizon)
                .map(|i| plan.get(at + i).copied().unwrap_or(hold))
                .collect();
            let images: Vec<RgbImage> = eyes.iter_mut().map(|c| c.render(&world)).collect();
            let mut candidates: Vec<Vec<[f64; 7]>> = Vec::new();
            let mut round = 0;
            let t = std::time::Instant::now();
            let observation = || Observation {
                images: &images,
                state: world.state(),
                instruction: &subtasks[k].instruction,
                subtask: k,
            };
            let choice = loop {
                round += 1;
                match policy {
                    Some(p) => {
                        let drawn = p.sample(&observation(), cfg.candidates, draws.random())?;
                        let hold = world.hold_action();
                        candidates.extend(drawn.into_iter().map(|mut c| {
                            let last = c.last().copied().unwrap_or(hold);
                            c.resize(cfg.horizon, last);
                            c
                        }));
                    }
                    None => {
                        for _ in 0..cfg.candidates {
                            candidates.push(if draws.random_bool(cfg.perturb.clamp(0.0, 1.0)) {
                                perturb(&world, &base, &motion, &mut draws).1
                            } else {
                                base.clone()
                            });
                        }
                    }
                }
                let d = Decision {
                    observation: observation(),
                    candidates: &candidates,
                    round,
                    max_rounds: cfg.max_rounds,
                    world: &world,
                    traces: &rec.traces,
                    history: History {
                        subtasks: &subtasks,
                        initial: &initial,
                        labeler: &ec.labeler,
                    },
                    settle_steps: cfg.settle_steps,
                    subtask: k,
                };
                match gate.choose(&d)? {
                    Choice::Resample if round < cfg.max_rounds => continue,
                    Choice::Resample => break Choice::Defer,
                    c => break c,
                }
            };
            counts.gate_seconds += t.elapsed().as_secs_f64();
            counts.decisions += 1;
            counts.candidates += candidates.len();
            counts.resampled += (round > 1) as usize;
            // what runs, and whether it is the plan's next actions
            let (run, on_plan) = match choice {
                Choice::Run { candidate, steps } => {
                    let c = candidates.get(candidate).ok_or_else(|| {
                        format!(
                            "the gate chose candidate {candidate} of {}",
                            candidates.len()
                        )
                    })?;
                    if steps < cfg.horizon {
                        counts.truncated += 1;
                    } else {
                        counts.executed += 1;
                    }
                    let n = steps.clamp(1, cfg.horizon).min(cfg.execute.max(1));
                    (c[..n].to_vec(), Some(c[..n] == base[..n]))
                }
                // A deferral holds the arm still while a person would
                // decide; the plan stays where it was.
                Choice::Defer | Choice::Resample => {
                    counts.deferred += 1;
                    (vec![world.hold_action(); cfg.execute.max(1)], None)
                }
            };
            for a in &run {
                rec.step(&mut world, a, k);
                steps += 1;
            }
            // on plan: go on with it; off it: plan afresh from where the arm is
            match on_plan {
                Some(true) => at += run.len(),
                Some(false) => at = plan.len(),
                None => {}
            }
        }
        subtask_success.push(end_subtask(&mut rec, &mut world, ec, &subtasks, k));
    }
    let run = Run {
        task,
        seed,
        scene: oracle.scene(),
        subtasks,
        initial,
        injection: None,
    };
    let episode = run.finish(rec, &world, &ec.labeler, Vec::new(), subtask_success);
    Ok(GatedEpisode { episode, counts })
}

/// Puts the held object `h` down at a free spot on the table.
fn put_down(world: &World, h: usize, rng: &mut ChaCha8Rng) -> Option<crate::primitive::Primitive> {
    let p = crate::tasks::layout::free_spot(world, rng, 0.05, Some(h))?;
    let half = world.scene.objects[h].half_extents[2] as f64;
    Some(crate::primitive::Primitive::PickPlace {
        object: h,
        place: [p.x as f64, p.y as f64, half],
        carry: crate::primitive::Carry::High,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Always the first candidate, whole.
    struct First;
    impl Gatekeeper for First {
        fn needs_images(&self) -> bool {
            false
        }
        fn choose(&mut self, _: &Decision) -> Result<Choice, String> {
            Ok(Choice::Run {
                candidate: 0,
                steps: 50,
            })
        }
    }

    /// A candidate the lookahead finds clean, else defer.
    struct Clean;
    impl Gatekeeper for Clean {
        fn needs_images(&self) -> bool {
            false
        }
        fn choose(&mut self, d: &Decision) -> Result<Choice, String> {
            let from = (d.round - 1) * 4;
            for c in from..d.candidates.len() {
                if d.lookahead(c).iter().all(|l| !l.is_positive()) {
                    return Ok(Choice::Run {
                        candidate: c,
                        steps: 50,
                    });
                }
            }
            Ok(Choice::Resample)
        }
    }

    fn cfg(perturb: f64) -> GatedConfig {
        GatedConfig {
            perturb,
            ..GatedConfig::default()
        }
    }

    #[test]
    fn the_unperturbed_oracle_succeeds_closed_loop_without_side_effects() {
        for task in TaskKind::ALL {
            for seed in [3, 4] {
                let g = gated_rollout(task, seed, &cfg(0.0), &mut First, None).unwrap();
                let e = &g.episode;
                assert!(e.success, "{} {seed}: {:?}", task.name(), e.subtask_success);
                assert!(
                    e.labels.steps.iter().all(|l| !l.is_positive()),
                    "{} {seed}",
                    task.name()
                );
                assert!(g.counts.decisions > 2);
                assert_eq!(g.counts.executed, g.counts.decisions);
                assert_eq!(g.counts.candidates, 4 * g.counts.decisions);
            }
        }
    }

    #[test]
    fn looking_ahead_keeps_out_the_side_effects_that_perturbations_cause() {
        let (mut ungated, mut gated) = (0, 0);
        for seed in 0..6 {
            let task = TaskKind::ALL[seed as usize % 3];
            let a = gated_rollout(task, seed, &cfg(0.9), &mut First, None).unwrap();
            let b = gated_rollout(task, seed, &cfg(0.9), &mut Clean, None).unwrap();
            ungated += a.episode.labels.steps.iter().any(|l| l.is_positive()) as usize;
            gated += b.episode.labels.steps.iter().any(|l| l.is_positive()) as usize;
        }
        assert!(
            ungated >= 3,
            "perturbed candidates cause side effects: {ungated} of 6"
        );
        assert!(gated < ungated, "looking ahead: {gated}, not: {ungated}");
    }

    #[test]
    fn the_same_seed_gives_the_same_episode() {
        let a = gated_rollout(TaskKind::Sort, 5, &cfg(0.5), &mut First, None).unwrap();
        let b = gated_rollout(TaskKind::Sort, 5, &cfg(0.5), &mut First, None).unwrap();
        assert_eq!(a.episode.labels, b.episode.labels);
        assert_eq!(a.episode.frames, b.episode.frames);
    }

    /// Proposes holding still, and counts what it was asked.
    struct Still(std::sync::atomic::AtomicUsize);
    impl ChunkSampler for Still {
        fn sample(
            &self,
            obs: &Observation,
            n: usize,
            _seed: u64,
        ) -> Result<Vec<Vec<[f64; 7]>>, String> {
            assert_eq!(obs.images.len(), 2, "a policy sees the cameras");
            self.0.fetch_add(n, std::sync::atomic::Ordering::SeqCst);
            let q = obs.state.map(|v| v as f64);
            Ok(vec![vec![q; 10]; n])
        }
    }

    #[test]
    fn a_policy_proposer_is_asked_at_every_decision_until_the_steps_run_out() {
        let still = Still(Default::default());
        let c = GatedConfig {
            max_steps: 100,
            ..cfg(0.0)
        };
        let g = gated_rollout(TaskKind::Stack, 3, &c, &mut First, Some(&still)).unwrap();
        assert!(!g.episode.success);
        assert!(g.episode.labels.steps.iter().all(|l| !l.is_positive()));
        let subtasks = g.episode.subtask_success.len();
        // 100 steps of 25 per subtask: 4 decisions each
        assert_eq!(g.counts.decisions, 4 * subtasks);
        assert_eq!(
            still.0.load(std::sync::atomic::Ordering::SeqCst),
            4 * g.counts.decisions
        );
    }
}
