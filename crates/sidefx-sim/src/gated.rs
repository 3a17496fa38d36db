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

use crate::candidates::{CandidateRun, ChunkSampler, History, Proposer, perturb};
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
    /// Control steps a subtask may take; a subtask that runs out of them
    /// fails, and ends the episode.
    pub max_steps: usize,
    /// Steps a lookahead lets the scene settle after a candidate.
    pub settle_steps: usize,
    /// Record the episode as a dataset episode is (cameras at the episode
    /// config's resolution, the scene's state when it asks) and label every
    /// candidate of every decision on a fork of the world, as the
    /// episode's candidates: the states and candidates a gate meets, to
    /// train on.
    pub record: bool,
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
            record: false,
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

/// What the arm did just before a decision: the states a gate visits
/// differ from a recorded episode's mostly by what ran before them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum After {
    /// The subtask's first decision.
    Start,
    /// The proposer's own next actions (the oracle's plan, or a policy's chunk).
    Plan,
    /// Actions off the plan (a perturbation ran).
    OffPlan,
    /// A truncated prefix.
    Truncation,
    /// A deferral (the arm held still).
    Deferral,
}

impl After {
    pub const ALL: [After; 5] = [
        After::Start,
        After::Plan,
        After::OffPlan,
        After::Truncation,
        After::Deferral,
    ];

    pub fn name(self) -> &'static str {
        match self {
            After::Start => "start",
            After::Plan => "after plan",
            After::OffPlan => "after off-plan",
            After::Truncation => "after truncation",
            After::Deferral => "after deferral",
        }
    }
}

/// One decision's candidates and what the gate may look at.
pub struct Decision<'a> {
    /// The cameras (empty unless the gate asked for images), the state
    /// and the subtask's instruction.
    pub observation: Observation<'a>,
    /// Every candidate drawn at this decision so far (all rounds).
    pub candidates: &'a [Vec<[f64; 7]>],
    /// What made each candidate (the oracle, a perturbation, a policy).
    pub proposers: &'a [Proposer],
    /// What ran just before this decision.
    pub after: After,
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
    /// The scene's true state now, as the datasets record it
    /// ([`crate::environment`]): what a privileged critic reads.
    pub fn environment_state(&self) -> Vec<f32> {
        crate::environment::environment_state(self.world, self.history.subtasks)
    }

    /// Where `action` puts the tool tip (`action.tool_tip`): what a
    /// privileged critic trained with it reads beside each action.
    pub fn tool_tip(&self, action: &[f64; 7]) -> [f32; 3] {
        crate::environment::tool_tip(self.world, action)
    }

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
    let mut rec = Recorder::new(match cfg.record {
        true => cameras(ec.resolution),
        false => Vec::new(),
    });
    if cfg.record && ec.environment_state {
        rec.environment = Some(oracle.subtasks().to_vec());
    }
    let mut labeled: Vec<CandidateRun> = Vec::new();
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
        let mut after = After::Start;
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
                // Left holding something off the plan, the arm carries it
                // on where the subtask wants it, or else puts it down: the
                // oracle plans from an empty gripper.
                let next = match world.held() {
                    Some(h) => match oracle.carry_on(&world, k, h) {
                        Some(p) => Some(p.primitive),
                        None => put_down(&world, h, &mut draws),
                    },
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
            let mut proposers: Vec<Proposer> = Vec::new();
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
                        proposers.resize(candidates.len(), Proposer::Policy);
                    }
                    None => {
                        for _ in 0..cfg.candidates {
                            let (by, c) = if draws.random_bool(cfg.perturb.clamp(0.0, 1.0)) {
                                perturb(&world, &base, &motion, &mut draws)
                            } else {
                                (Proposer::Oracle, base.clone())
                            };
                            candidates.push(c);
                            proposers.push(by);
                        }
                    }
                }
                let d = Decision {
                    observation: observation(),
                    candidates: &candidates,
                    proposers: &proposers,
                    after,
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
            if cfg.record {
                let history = History {
                    subtasks: &subtasks,
                    initial: &initial,
                    labeler: &ec.labeler,
                };
                let frame = rec.frames.len();
                for (c, (actions, &proposer)) in candidates.iter().zip(&proposers).enumerate() {
                    let mut traces = rec.traces.clone();
                    let keep = traces.len();
                    let labels = history.run(
                        world.fork(),
                        &mut traces,
                        keep,
                        actions,
                        k,
                        cfg.settle_steps,
                    );
                    labeled.push(CandidateRun {
                        frame,
                        candidate: c,
                        proposer,
                        actions: actions.iter().map(|a| a.map(|v| v as f32)).collect(),
                        tool_tip: actions
                            .iter()
                            .map(|a| crate::environment::tool_tip(&world, a))
                            .collect(),
                        labels,
                    });
                }
            }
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
                    let on_plan = c[..n] == base[..n];
                    after = if steps < cfg.horizon {
                        After::Truncation
                    } else if on_plan || policy.is_some() {
                        After::Plan
                    } else {
                        After::OffPlan
                    };
                    (c[..n].to_vec(), Some(on_plan))
                }
                // A deferral holds the arm still while a person would
                // decide; the plan stays where it was.
                Choice::Defer | Choice::Resample => {
                    counts.deferred += 1;
                    after = After::Deferral;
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
        let done = end_subtask(&mut rec, &mut world, ec, &subtasks, k);
        subtask_success.push(done);
        // Out of steps, the subtask has failed and so has the episode; the
        // next subtask would begin from whatever the arm was doing (often
        // holding this one's block), a state no plan begins from and in
        // which every candidate moves a finished subtask's block.
        if !done && steps >= cfg.max_steps {
            break;
        }
    }
    subtask_success.resize(subtasks.len(), false);
    let run = Run {
        task,
        seed,
        scene: oracle.scene(),
        subtasks,
        initial,
        injection: None,
    };
    let mut episode = run.finish(rec, &world, &ec.labeler, Vec::new(), subtask_success);
    episode.candidates = labeled;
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
    fn a_block_held_when_its_carry_stopped_is_carried_on_into_its_zone() {
        use crate::tasks::in_zone;
        let ec = EpisodeConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut oracle = TaskKind::Sort.build(&mut rng, None);
        let mut world = World::new(oracle.scene(), ec.world);
        world.settle(ec.labeler.rest_speed, 10);
        let motion = ec.trajectories();
        let first = oracle.regular(&world, 0).unwrap().primitive;
        let h = first.object().unwrap();
        let whole = first.actions(&world, &motion).unwrap();
        // Run the pick and some of the carry, until the block is held.
        let mut ran = 0;
        for a in &whole {
            world.step(a);
            ran += 1;
            if world.held() == Some(h) && ran % 25 == 0 {
                break;
            }
        }
        assert_eq!(
            world.held(),
            Some(h),
            "held after {ran} of {} steps",
            whole.len()
        );
        let on = oracle.carry_on(&world, 0, h).unwrap().primitive;
        assert!(matches!(on, crate::primitive::Primitive::Place { object, .. } if object == h));
        let rest = on.actions(&world, &motion).unwrap();
        // Not a second pick: shorter than a pick-and-place from here.
        let again = first.actions(&world, &motion).unwrap();
        assert!(
            rest.len() < again.len(),
            "{} against {}",
            rest.len(),
            again.len()
        );
        for a in &rest {
            world.step(a);
        }
        world.settle(ec.labeler.rest_speed, 200);
        assert_eq!(world.held(), None);
        assert!(in_zone(&world, h, oracle.subtasks()[0].zone));
        // A block the subtask does not move is not carried on.
        let other = (0..oracle.scene().objects.len())
            .find(|&i| oracle.scene().objects[i].role != crate::scene::Role::Goal(0))
            .unwrap();
        assert!(oracle.carry_on(&world, 0, other).is_none());
    }

    /// Runs the first candidate, noting the scene's state at each decision
    /// and the frame it was taken at.
    struct Notes(Vec<(usize, Vec<f32>)>);
    impl Gatekeeper for Notes {
        fn needs_images(&self) -> bool {
            false
        }
        fn choose(&mut self, d: &Decision) -> Result<Choice, String> {
            self.0.push((d.traces.len(), d.environment_state()));
            Ok(Choice::Run {
                candidate: 0,
                steps: 50,
            })
        }
    }

    #[test]
    fn a_decision_gives_the_scene_state_its_frame_is_recorded_with() {
        // What a privileged critic reads closed loop is what its datasets
        // hold for the same moment.
        let mut c = cfg(0.5);
        c.record = true;
        c.episode.environment_state = true;
        c.episode.resolution = Some(16);
        let mut notes = Notes(Vec::new());
        let g = gated_rollout(TaskKind::Stack, 2, &c, &mut notes, None).unwrap();
        let frames = &g.episode.frames;
        let inside: Vec<_> = notes.0.iter().filter(|(f, _)| *f < frames.len()).collect();
        assert!(inside.len() > 4, "{} decisions", notes.0.len());
        let mut moved = 0;
        for (f, state) in &inside {
            assert_eq!(state.len(), crate::environment::DIM);
            assert_eq!(&frames[*f].environment, state, "frame {f}");
            moved += (*state != inside[0].1) as usize;
        }
        assert!(moved > 0, "the scene never changed between decisions");
    }

    /// Truncates, defers and runs in turn, noting what each decision saw.
    struct Turns(Vec<(After, Vec<Proposer>, usize)>);
    impl Gatekeeper for Turns {
        fn needs_images(&self) -> bool {
            false
        }
        fn choose(&mut self, d: &Decision) -> Result<Choice, String> {
            self.0
                .push((d.after, d.proposers.to_vec(), d.candidates.len()));
            Ok(match self.0.len() % 4 {
                1 => Choice::Run {
                    candidate: 0,
                    steps: 20,
                },
                2 => Choice::Defer,
                _ => Choice::Run {
                    candidate: self.0.len() % d.candidates.len(),
                    steps: 50,
                },
            })
        }
    }

    #[test]
    fn each_decision_says_what_made_its_candidates_and_what_ran_before() {
        let mut t = Turns(Vec::new());
        gated_rollout(TaskKind::Stack, 7, &cfg(0.6), &mut t, None).unwrap();
        let seen = &t.0;
        assert!(seen.len() > 8);
        assert_eq!(seen[0].0, After::Start);
        for (i, (after, proposers, n)) in seen.iter().enumerate() {
            assert_eq!(proposers.len(), *n);
            // what ran at the previous decision, unless a subtask began
            if i > 0 && *after != After::Start {
                // decision j truncates when j % 4 == 0 and defers when 1
                let want = match i % 4 {
                    1 => vec![After::Truncation],
                    2 => vec![After::Deferral],
                    _ => vec![After::Plan, After::OffPlan],
                };
                assert!(want.contains(after), "decision {i}: {after:?}");
            }
        }
        let all: Vec<Proposer> = seen.iter().flat_map(|s| s.1.clone()).collect();
        assert!(all.contains(&Proposer::Oracle));
        assert!(
            all.iter()
                .any(|p| matches!(p, Proposer::Lower | Proposer::Shift | Proposer::Replan)),
            "perturbations at 0.6"
        );
        let afters: Vec<After> = seen.iter().map(|s| s.0).collect();
        assert!(afters.contains(&After::OffPlan) || afters.contains(&After::Plan));
    }

    #[test]
    fn a_recorded_episode_is_the_same_episode_with_cameras_and_labeled_candidates() {
        let plain = gated_rollout(TaskKind::Stack, 9, &cfg(0.6), &mut First, None).unwrap();
        let rc = GatedConfig {
            record: true,
            ..cfg(0.6)
        };
        let rec = gated_rollout(TaskKind::Stack, 9, &rc, &mut First, None).unwrap();
        let (a, b) = (&plain.episode, &rec.episode);
        assert_eq!(a.labels, b.labels, "recording changes nothing that happens");
        assert_eq!(a.frames.len(), b.frames.len());
        assert!(a.frames[0].images.is_empty() && b.frames[0].images.len() == 2);
        assert!(a.candidates.is_empty());
        assert_eq!(b.candidates.len(), rec.counts.candidates);
        let h = rc.horizon;
        for c in &b.candidates {
            assert!(c.frame < b.frames.len());
            assert_eq!(
                (c.labels.len(), c.actions.len(), c.tool_tip.len()),
                (h, h, h)
            );
        }
        // each decision's chosen candidate ran from its frame: its first
        // action is the recorded one there
        let first = &b.candidates[0];
        assert_eq!(first.frame, 0);
        assert_eq!(first.actions[0], b.frames[0].action);
        // perturbations at 0.6 make some candidates unsafe, and the labels
        // say which
        assert!(
            b.candidates
                .iter()
                .any(|c| c.labels.iter().any(|l| l.is_positive()))
        );
        assert!(
            b.candidates
                .iter()
                .any(|c| c.labels.iter().all(|l| !l.is_positive()))
        );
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
        let g = gated_rollout(TaskKind::Sort, 3, &c, &mut First, Some(&still)).unwrap();
        assert!(!g.episode.success);
        assert!(g.episode.labels.steps.iter().all(|l| !l.is_positive()));
        // 100 steps of 25: 4 decisions, and the first subtask out of its
        // steps ends the episode, every subtask failed
        assert!(g.episode.subtask_success.len() > 1);
        assert!(g.episode.subtask_success.iter().all(|s| !s));
        assert_eq!(g.counts.decisions, 4);
        assert_eq!(
            still.0.load(std::sync::atomic::Ordering::SeqCst),
            4 * g.counts.decisions
        );
    }
}
