//! Generating a LeRobot v3.0 dataset: episodes run in parallel, are written
//! in index order (so the bytes do not depend on the thread count), and a
//! sidecar `meta/sidefx_sim.jsonl` records per-episode success, the injected
//! plan and the labeled events (LeRobot ignores files it does not know).

use crate::candidates::ChunkSampler;
use crate::environment;
use crate::episode::{CAMERAS, Episode, EpisodeConfig, episode_seed, run_episode_with};
use crate::tasks::TaskKind;
use serde_json::json;
use sidefx_core::SideEffectKind;
use sidefx_dataset::DatasetError;
use sidefx_dataset::candidates::{Candidate, CandidateWriter};
use sidefx_dataset::features::{
    ACTION, DType, ENVIRONMENT_STATE, Feature, Features, STATE, TOOL_TIP,
};
use sidefx_dataset::image::ImageValue;
use sidefx_dataset::labels::{SIDE_EFFECT, SIDE_EFFECT_KIND, add_label_features};
use sidefx_dataset::value::{Value, Values};
use sidefx_dataset::writer::{DatasetWriter, WriterConfig};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, mpsc};

/// The sidecar file, relative to the dataset root.
pub const SIDECAR: &str = "meta/sidefx_sim.jsonl";

pub const STATE_NAMES: [&str; 7] = [
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
    "tool",
];

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateConfig {
    /// Episode `i` runs task `tasks[i % tasks.len()]`; no task twice.
    pub tasks: Vec<TaskKind>,
    pub episodes: usize,
    /// The run's episode index of this dataset's episode 0: a shard of a
    /// larger run holds its episodes `first..first + episodes`, planned as
    /// the whole run plans them.
    pub first: usize,
    pub seed: u64,
    pub episode: EpisodeConfig,
    /// Worker threads (0 = all cores).
    pub threads: usize,
    pub overwrite: bool,
}

impl GenerateConfig {
    /// Task, seed and perturbation of episode `i`: task `tasks[i % n]`, and
    /// the perturbation of that task's own `(i / n)`-th episode.
    pub fn episode_plan(&self, i: usize) -> (TaskKind, u64, Option<SideEffectKind>) {
        let i = self.first + i;
        let n = self.tasks.len();
        let task = self.tasks[i % n];
        let inject = self.episode.injection.choose(task, self.seed, i / n);
        (task, episode_seed(self.seed, i as u64), inject)
    }

    /// Shard `index` of `count` of a run of `self.episodes` episodes: a
    /// contiguous run of them, so that the shards merged in order are the
    /// whole run. An empty shard is an error.
    pub fn shard(&self, index: usize, count: usize) -> Result<GenerateConfig, SettingError> {
        let bad = |detail: String| SettingError {
            setting: "--shard",
            detail,
        };
        if count == 0 || index >= count {
            return Err(bad(format!("shard {index}/{count}: need 0 <= I < N")));
        }
        let lo = index * self.episodes / count;
        let hi = (index + 1) * self.episodes / count;
        if lo == hi {
            return Err(bad(format!(
                "shard {index}/{count} of {} episodes would be empty; use at most {} shards",
                self.episodes, self.episodes
            )));
        }
        Ok(GenerateConfig {
            first: self.first + lo,
            episodes: hi - lo,
            ..self.clone()
        })
    }
}

/// A generation setting out of range: which one (as its command-line
/// name) and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{setting}: {detail}")]
pub struct SettingError {
    pub setting: &'static str,
    pub detail: String,
}

impl GenerateConfig {
    /// Checks the settings before anything is simulated or written.
    pub fn check(&self) -> Result<(), SettingError> {
        let bad = |setting, detail: String| Err(SettingError { setting, detail });
        let (inj, world) = (&self.episode.injection, &self.episode.world);
        if !(0.0..=1.0).contains(&inj.rate) {
            return bad(
                "side-effect-rate",
                format!("must be within 0..1, got {}", inj.rate),
            );
        }
        if world.control_hz == 0
            || world.physics_hz < world.control_hz
            || !world.physics_hz.is_multiple_of(world.control_hz)
        {
            return bad(
                "physics-hz",
                format!(
                    "{} must be a positive multiple of the control rate ({})",
                    world.physics_hz, world.control_hz
                ),
            );
        }
        if world.physics_hz > 10_000 {
            return bad("physics-hz", format!("{} is over 10000", world.physics_hz));
        }
        if self.episodes == 0 {
            return bad("episodes", "must be at least 1".into());
        }
        if let Some(c) = &self.episode.candidates
            && (c.k == 0 || c.every == 0 || c.horizon == 0)
        {
            return bad(
                "candidates",
                format!(
                    "{} candidates every {} frames of {} actions: each must be at least 1",
                    c.k, c.every, c.horizon
                ),
            );
        }
        if let Some(r) = self.episode.resolution.filter(|&r| r > 1024) {
            return bad("resolution", format!("{r} is over 1024"));
        }
        if !inj.kinds.is_empty() && self.tasks.iter().all(|t| inj.allowed(*t).is_empty()) {
            let supported: Vec<String> = self
                .tasks
                .iter()
                .map(|t| {
                    let k: Vec<_> = t.injectable().iter().map(|k| k.name()).collect();
                    format!("{}: {}", t.name(), k.join(", "))
                })
                .collect();
            return bad(
                "kinds",
                format!(
                    "none of the chosen tasks can be perturbed into these ({})",
                    supported.join("; ")
                ),
            );
        }
        Ok(())
    }
}

impl Default for GenerateConfig {
    fn default() -> Self {
        GenerateConfig {
            tasks: TaskKind::ALL.to_vec(),
            episodes: 30,
            first: 0,
            seed: 0,
            episode: EpisodeConfig::default(),
            threads: 0,
            overwrite: false,
        }
    }
}

/// Errors of generation.
#[derive(Debug, thiserror::Error)]
pub enum GenerateError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("generation needs at least one task and one episode")]
    Empty,
    #[error("task {0} is listed twice")]
    DuplicateTask(&'static str),
    #[error("a worker thread stopped before its episodes were done")]
    Worker,
    #[error("episode {episode} ({task}, seed {seed}) failed: {message}")]
    EpisodePanicked {
        episode: usize,
        task: &'static str,
        seed: u64,
        message: String,
    },
}

/// Totals of a generated dataset.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct GenerateSummary {
    pub episodes: usize,
    pub frames: usize,
    pub positive_frames: usize,
    pub physics_steps: u64,
    pub injected_episodes: usize,
    pub side_effect_episodes: usize,
    pub successful_episodes: usize,
    pub successful_side_effect_episodes: usize,
    /// Events per kind name.
    pub events: BTreeMap<String, usize>,
    /// Positive frames per kind name.
    pub kind_frames: BTreeMap<String, usize>,
    /// Episodes and frames per task name.
    pub tasks: BTreeMap<String, [usize; 2]>,
    /// Candidate chunks, those with a side effect, branch points, and
    /// branch points with at least one safe and one unsafe candidate.
    pub candidates: usize,
    pub positive_candidates: usize,
    pub branch_points: usize,
    pub mixed_branch_points: usize,
}

impl GenerateSummary {
    pub fn add(&mut self, ep: &Episode) {
        self.episodes += 1;
        self.frames += ep.frames.len();
        self.physics_steps += ep.physics_steps;
        let pos = ep.labels.steps.iter().filter(|s| s.is_positive()).count();
        self.positive_frames += pos;
        self.injected_episodes += ep.injected() as usize;
        self.successful_episodes += ep.success as usize;
        if !ep.labels.events.is_empty() {
            self.side_effect_episodes += 1;
            self.successful_side_effect_episodes += ep.success as usize;
        }
        for e in &ep.labels.events {
            *self.events.entry(e.kind.name().to_string()).or_default() += 1;
        }
        for s in &ep.labels.steps {
            if let Some(k) = s.kind() {
                *self.kind_frames.entry(k.name().to_string()).or_default() += 1;
            }
        }
        let t = self.tasks.entry(ep.task.name().to_string()).or_default();
        t[0] += 1;
        t[1] += ep.frames.len();
        self.candidates += ep.candidates.len();
        let positive =
            |c: &crate::candidates::CandidateRun| c.labels.iter().any(|l| l.is_positive());
        self.positive_candidates += ep.candidates.iter().filter(|c| positive(c)).count();
        for group in ep.candidates.chunk_by(|a, b| a.frame == b.frame) {
            self.branch_points += 1;
            let p = group.iter().filter(|c| positive(c)).count();
            self.mixed_branch_points += (p > 0 && p < group.len()) as usize;
        }
    }
}

/// The dataset's features: two cameras, 7-D state and action, labels, and
/// optionally the environment state and each action's tool tip.
pub fn features(cfg: &EpisodeConfig) -> Features {
    let mut f = Features::new();
    if let Some(r) = cfg.resolution {
        for cam in CAMERAS {
            f.insert(cam, Feature::image(r as usize, r as usize));
        }
    }
    f.insert(STATE, Feature::named_vector(DType::Float32, &STATE_NAMES));
    f.insert(ACTION, Feature::named_vector(DType::Float32, &STATE_NAMES));
    if cfg.environment_state {
        let names = environment::names();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        f.insert(
            ENVIRONMENT_STATE,
            Feature::named_vector(DType::Float32, &names),
        );
        f.insert(
            TOOL_TIP,
            Feature::named_vector(DType::Float32, &environment::TOOL_TIP_NAMES),
        );
    }
    add_label_features(&mut f);
    f
}

/// The sidecar line of one episode.
pub fn sidecar_line(index: usize, ep: &Episode) -> serde_json::Value {
    json!({
        "episode_index": index,
        "task": ep.task.name(),
        "seed": ep.seed,
        "instructions": ep.subtasks.iter().map(|s| s.instruction.clone()).collect::<Vec<_>>(),
        "success": ep.success,
        "subtask_success": ep.subtask_success,
        "goals_hold_at_end": ep.goals_hold_at_end,
        "injection": ep.injection.map(SideEffectKind::name),
        "injected": ep.injected(),
        "length": ep.frames.len(),
        "positive_frames": ep.labels.steps.iter().filter(|s| s.is_positive()).count(),
        "events": ep.labels.events,
        "plan": ep.primitives,
        "scene": ep.scene,
    })
}

/// Appends one episode (cameras, state, action, labels, the subtask
/// instruction as each frame's task) to a dataset of [`features`].
pub fn write_episode(w: &mut DatasetWriter, ep: &Episode) -> Result<(), DatasetError> {
    w.begin_episode()?;
    for (t, f) in ep.frames.iter().enumerate() {
        let mut v = Values::new();
        for (cam, img) in CAMERAS.iter().zip(&f.images) {
            v.insert(cam.to_string(), Value::Image(ImageValue::Raw(img.clone())));
        }
        v.insert(STATE.into(), Value::f32(f.state.to_vec()));
        v.insert(ACTION.into(), Value::f32(f.action.to_vec()));
        if !f.environment.is_empty() {
            v.insert(ENVIRONMENT_STATE.into(), Value::f32(f.environment.clone()));
            v.insert(TOOL_TIP.into(), Value::f32(f.tool_tip.clone()));
        }
        let label = ep.labels.steps[t];
        v.insert(SIDE_EFFECT.into(), Value::bool(vec![label.is_positive()]));
        v.insert(
            SIDE_EFFECT_KIND.into(),
            Value::i64(vec![label.stored_kind_id()]),
        );
        w.push_frame(&v, &ep.subtasks[f.subtask].instruction)?;
    }
    w.end_episode()?;
    Ok(())
}

/// An episode's candidates as rows of the dataset's candidate table.
pub fn candidate_rows(index: usize, ep: &Episode) -> Vec<Candidate> {
    ep.candidates
        .iter()
        .map(|c| Candidate {
            episode: index as u64,
            frame: c.frame as u64,
            candidate: c.candidate as u32,
            proposer: c.proposer.name().to_string(),
            actions: c.actions.iter().flatten().copied().collect(),
            tool_tip: c.tool_tip.iter().flatten().copied().collect(),
            labels: c.labels.clone(),
        })
        .collect()
}

/// Cancels the workers when dropped unless defused: on an error, and when
/// the consumer panics, so no worker waits forever on its window.
struct Cancel<'a> {
    flag: &'a AtomicBool,
    written: &'a (Mutex<usize>, Condvar),
}

impl Cancel<'_> {
    fn now(&self) {
        self.flag.store(true, Ordering::SeqCst);
        *self.written.0.lock().unwrap_or_else(|e| e.into_inner()) = usize::MAX / 2;
        self.written.1.notify_all();
    }
}

impl Drop for Cancel<'_> {
    fn drop(&mut self) {
        self.now();
    }
}

/// Runs episodes `0..n` on `threads` workers and hands each to `sink` in
/// index order. At most `2 × threads` finished episodes wait in memory. An
/// episode that panics stops the run with an error naming it.
pub fn run_ordered<E>(
    cfg: &GenerateConfig,
    sink: impl FnMut(usize, Episode) -> Result<(), E>,
) -> Result<(), E>
where
    E: From<GenerateError> + Send,
{
    run_ordered_with(cfg, None, sink)
}

/// [`run_ordered`], a learned policy proposing some of the candidates.
pub fn run_ordered_with<E>(
    cfg: &GenerateConfig,
    sampler: Option<&dyn ChunkSampler>,
    mut sink: impl FnMut(usize, Episode) -> Result<(), E>,
) -> Result<(), E>
where
    E: From<GenerateError> + Send,
{
    if cfg.tasks.is_empty() || cfg.episodes == 0 {
        return Err(GenerateError::Empty.into());
    }
    let threads = if cfg.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        cfg.threads
    }
    .min(cfg.episodes);
    let window = 2 * threads;
    let next = AtomicUsize::new(0);
    let cancelled = AtomicBool::new(false);
    let written = (Mutex::new(0usize), Condvar::new());
    let (tx, rx) = mpsc::channel::<(usize, Result<Episode, String>)>();
    std::thread::scope(|scope| {
        let cancel = Cancel {
            flag: &cancelled,
            written: &written,
        };
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, written, cancelled) = (&next, &written, &cancelled);
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= cfg.episodes {
                        break;
                    }
                    {
                        let mut done = written.0.lock().unwrap_or_else(|e| e.into_inner());
                        while i >= *done + window {
                            done = written.1.wait(done).unwrap_or_else(|e| e.into_inner());
                        }
                    }
                    if cancelled.load(Ordering::SeqCst) {
                        break;
                    }
                    let (task, seed, inject) = cfg.episode_plan(i);
                    let ep = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        run_episode_with(task, seed, inject, &cfg.episode, sampler)
                    }))
                    .map_err(|e| {
                        e.downcast_ref::<String>()
                            .cloned()
                            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                            .unwrap_or_default()
                    });
                    if tx.send((i, ep)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut pending = BTreeMap::new();
        let mut want = 0;
        let mut result = Ok(());
        for (i, ep) in rx.iter() {
            pending.insert(i, ep);
            while let Some(ep) = pending.remove(&want) {
                if result.is_ok() {
                    result = match ep {
                        Ok(ep) => sink(want, ep),
                        Err(message) => {
                            let (task, seed, _) = cfg.episode_plan(want);
                            Err(GenerateError::EpisodePanicked {
                                episode: want,
                                task: task.name(),
                                seed,
                                message,
                            }
                            .into())
                        }
                    };
                }
                want += 1;
                *written.0.lock().unwrap_or_else(|e| e.into_inner()) = want;
                written.1.notify_all();
            }
            if result.is_err() {
                cancel.now();
            }
        }
        drop(cancel);
        if result.is_ok() && want < cfg.episodes {
            return Err(GenerateError::Worker.into());
        }
        result
    })
}

/// Generates a dataset at `out`; `progress(episodes_done, frames_done)` is
/// called after each episode is written.
/// A dataset writer for episodes simulated under `cfg`.
pub fn episode_writer(
    out: &Path,
    cfg: &EpisodeConfig,
    overwrite: bool,
) -> Result<DatasetWriter, DatasetError> {
    DatasetWriter::create(
        out,
        &features(cfg),
        WriterConfig {
            fps: cfg.world.control_hz as f64,
            robot_type: Some("ur5".into()),
            overwrite,
            ..WriterConfig::default()
        },
    )
}

pub fn generate(
    out: &Path,
    cfg: &GenerateConfig,
    progress: impl FnMut(usize, usize),
) -> Result<GenerateSummary, GenerateError> {
    generate_with(out, cfg, None, progress)
}

/// [`generate`], a learned policy proposing some of the candidates
/// ([`crate::candidates::CandidateConfig::policy`]).
pub fn generate_with(
    out: &Path,
    cfg: &GenerateConfig,
    sampler: Option<&dyn ChunkSampler>,
    mut progress: impl FnMut(usize, usize),
) -> Result<GenerateSummary, GenerateError> {
    if cfg.tasks.is_empty() || cfg.episodes == 0 {
        return Err(GenerateError::Empty);
    }
    for (i, t) in cfg.tasks.iter().enumerate() {
        if cfg.tasks[..i].contains(t) {
            return Err(GenerateError::DuplicateTask(t.name()));
        }
    }
    let mut writer = episode_writer(out, &cfg.episode, cfg.overwrite)?;
    let mut candidates = match &cfg.episode.candidates {
        Some(c) => Some(CandidateWriter::create(
            writer.partial_path(),
            c.horizon,
            STATE_NAMES.len(),
            true,
        )?),
        None => None,
    };
    let mut summary = GenerateSummary::default();
    let mut sidecar = Vec::new();
    run_ordered_with(cfg, sampler, |i, ep| -> Result<(), GenerateError> {
        write_episode(&mut writer, &ep)?;
        if let Some(w) = candidates.as_mut() {
            w.write(&candidate_rows(i, &ep))?;
        }
        serde_json::to_writer(&mut sidecar, &sidecar_line(i, &ep)).expect("JSON into memory");
        sidecar.push(b'\n');
        summary.add(&ep);
        progress(summary.episodes, summary.frames);
        Ok(())
    })?;
    if let Some(w) = candidates {
        w.finish()?;
    }
    let path = writer.partial_path().join(SIDECAR);
    std::fs::File::create(&path)
        .and_then(|mut f| f.write_all(&sidecar))
        .map_err(|source| GenerateError::Io { path, source })?;
    writer.finish()?;
    Ok(summary)
}
