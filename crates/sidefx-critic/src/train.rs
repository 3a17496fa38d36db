//! Training a critic on a labeled LeRobot dataset.
//!
//! - Split by episode ([`SplitConfig`]); the held-out episodes are never
//!   read here.
//! - Samples are chunk windows every `stride` frames of the training
//!   episodes. Class balance: each batch element is a positive chunk with
//!   probability `positive_fraction` (drawn uniformly from the positive
//!   chunks) and otherwise a negative one, so rare side effects are seen
//!   often (default 0.25, about twice their share in the simulator's data).
//!   The BCE head can weight positive actions on top (`pos_weight`, default
//!   1). Both push scores up, and the paper's fixed 0.5 threshold punishes
//!   over-prediction: balancing chunks to 0.5 *and* weighting actions by
//!   their inverse rate flagged 60 % of clean held-out chunks. Set
//!   `positive_fraction` to 0 to sample chunks uniformly.
//! - Every random choice of step `k` (batch, flow times, noise) comes from a
//!   generator seeded by `(seed, k)`, so a resumed run draws what an
//!   uninterrupted one would have.
//! - Every `eval_every` steps the validation MCC (chunk level, threshold
//!   0.5) is measured; the best critic is written to `critic.sfxc`, the
//!   latest state with the optimizer to `last.sfxc`; training stops after
//!   `patience` validations without improvement.

use crate::checkpoint::{self, CheckpointError, CheckpointMeta, DatasetFingerprint};
use crate::data::{CandidateChunk, ChunkSet, DataError, DataSpec, Item};
use crate::draws::{flow_time, normals};
use crate::fit::{self, Checkpoints, Goal, Objective, RunState, Schedule, fit};
use crate::model::{Critic, CriticConfig};
use crate::optim::Trainer;
use crate::processor::Processor;
use crate::scoring::{FlowStart, outcomes, score_samples};
use crate::split::SplitError;
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sidefx_core::metrics::ConfusionMatrix;
use sidefx_core::{ChunkLabel, EndPolicy, Progress, SideEffectKind, WindowConfig};
use sidefx_dataset::reader::Dataset;
use std::ops::Range;

pub use crate::train_config::TrainConfig;
use std::path::{Path, PathBuf};

pub const BEST: &str = "critic.sfxc";
pub const LAST: &str = "last.sfxc";

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Split(#[from] SplitError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Init(#[from] crate::pi::load::LoadError),
    #[error(transparent)]
    Stats(#[from] crate::stats_file::StatsError),
    #[error(transparent)]
    Perception(#[from] crate::perception::PerceptionError),
    #[error("{0}")]
    Config(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// The result of a run.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    pub run: PathBuf,
    pub steps: usize,
    pub best_step: usize,
    pub best_val_mcc: f64,
    pub train_chunks: usize,
    pub train_positive_chunks: usize,
    pub train_candidates: usize,
    pub train_positive_candidates: usize,
    pub val_chunks: usize,
    /// Frames between validation windows, after `min_val_chunks`.
    pub val_stride: usize,
    pub train_episodes: usize,
    pub val_episodes: usize,
    pub held_out_episodes: usize,
    pub early_stopped: bool,
    /// On the π backbone started from a file: what was loaded, newly
    /// initialised and left unused.
    pub init_report: Option<String>,
    pub seconds: f64,
    pub samples_per_second: f64,
}

fn windows(horizon: usize, stride: usize) -> Result<WindowConfig, TrainError> {
    WindowConfig::new(horizon, stride, EndPolicy::Pad)
        .map_err(|e| TrainError::Config(e.to_string()))
}

/// `tc.val_stride`, halved (down to 1) until the validation episodes hold
/// `tc.min_val_chunks` windows; counted from the episodes' lengths, so the
/// frames are read once, at the stride chosen.
fn val_stride(
    ds: &Dataset,
    episodes: &[u64],
    horizon: usize,
    tc: &TrainConfig,
) -> Result<usize, TrainError> {
    let count = |stride| -> Result<usize, TrainError> {
        let w = windows(horizon, stride)?;
        let mut n = 0;
        for &e in episodes {
            let len = ds.episode(e).map_err(DataError::from)?.length as usize;
            n += w
                .windows(len)
                .map_err(|e| TrainError::Config(e.to_string()))?
                .len();
        }
        Ok(n)
    };
    let mut stride = tc.val_stride;
    while stride > 1 && count(stride)? < tc.min_val_chunks {
        stride = (stride / 2).max(1);
    }
    Ok(stride)
}

/// Positive and negative items of one kind (recorded windows or candidates).
struct Pools {
    pos: Vec<usize>,
    neg: Vec<usize>,
    /// The positives again, one group per side-effect kind present (a
    /// chunk of two kinds in both; positives without a kind in a group of
    /// their own), for kind-balanced draws.
    by_kind: Vec<Vec<usize>>,
}

impl Pools {
    fn of<'a>(labels: impl Iterator<Item = &'a ChunkLabel>) -> Pools {
        Pools::of_some(labels.map(Some))
    }

    /// Items by their position in `labels`; `None` leaves one out.
    fn of_some<'a>(labels: impl Iterator<Item = Option<&'a ChunkLabel>>) -> Pools {
        let (mut pos, mut neg) = (Vec::new(), Vec::new());
        let mut groups: [Vec<usize>; SideEffectKind::COUNT + 1] = Default::default();
        for (i, l) in labels.enumerate() {
            match l {
                Some(l) if l.positive => {
                    pos.push(i);
                    if l.kinds.is_empty() {
                        groups[SideEffectKind::COUNT].push(i);
                    }
                    for k in l.kinds.iter() {
                        groups[k.index()].push(i);
                    }
                }
                Some(_) => neg.push(i),
                None => {}
            }
        }
        let by_kind = groups.into_iter().filter(|g| !g.is_empty()).collect();
        Pools { pos, neg, by_kind }
    }

    /// The candidates of `all`, or with `mixed_only` those at branch
    /// points (episode, frame) that hold a safe and an unsafe one.
    fn of_candidates(all: &[CandidateChunk], mixed_only: bool) -> Pools {
        let mut kinds: std::collections::HashMap<(usize, usize), [bool; 2]> = Default::default();
        for c in all {
            kinds.entry((c.episode, c.frame)).or_default()[c.label.positive as usize] = true;
        }
        Pools::of_some(all.iter().map(|c| {
            let mixed = kinds[&(c.episode, c.frame)] == [true, true];
            (mixed || !mixed_only).then_some(&c.label)
        }))
    }

    fn len(&self) -> usize {
        self.pos.len() + self.neg.len()
    }

    /// One index, positive with probability `positive_fraction` (0:
    /// uniform); with `balance_kinds` a positive is of a kind drawn
    /// uniformly from the kinds present, so a rare kind is seen as often
    /// as a common one.
    fn pick(&self, rng: &mut ChaCha8Rng, positive_fraction: f64, balance_kinds: bool) -> usize {
        let want_pos = positive_fraction > 0.0 && rng.random::<f64>() < positive_fraction;
        if positive_fraction <= 0.0 {
            return rng.random_range(0..self.len());
        }
        let p = if (want_pos && !self.pos.is_empty()) || self.neg.is_empty() {
            if balance_kinds && !self.by_kind.is_empty() {
                &self.by_kind[rng.random_range(0..self.by_kind.len())]
            } else {
                &self.pos
            }
        } else {
            &self.neg
        };
        p[rng.random_range(0..p.len())]
    }
}

/// What one training step draws.
pub struct Draw {
    items: Vec<Item>,
    /// Flow times, one per item.
    t: Vec<f32>,
    /// Flow noise, `H` per item.
    noise: Vec<f32>,
    /// Random-shift moves, one per item and camera (empty without augmentation).
    shifts: Vec<(i32, i32)>,
}

/// Batch items, flow times, noise and image shifts of step `step`. Without
/// candidates and shifts the draws are those of a recorded-only run, number
/// for number; the shifts come last so they change nothing before them.
fn draw(
    windows: &Pools,
    candidates: &Pools,
    tc: &TrainConfig,
    (h, cameras): (usize, usize),
    step: usize,
) -> Draw {
    let mut rng = ChaCha8Rng::seed_from_u64(crate::fit::step_seed(tc.seed, step));
    let b = tc.batch_size;
    let mix = candidates.len() > 0 && tc.candidate_fraction > 0.0;
    let items: Vec<Item> = (0..b)
        .map(|_| {
            if mix && rng.random::<f64>() < tc.candidate_fraction {
                Item::Candidate(candidates.pick(&mut rng, tc.positive_fraction, tc.balance_kinds))
            } else {
                Item::Window(windows.pick(&mut rng, tc.positive_fraction, tc.balance_kinds))
            }
        })
        .collect();
    let t: Vec<f32> = (0..b)
        .map(|_| flow_time(rng.random::<f64>()) as f32)
        .collect();
    let noise = normals(&mut rng, b * h);
    let r = tc.random_shift as i32;
    let shifts = if r > 0 {
        (0..b * cameras)
            .map(|_| (rng.random_range(-r..=r), rng.random_range(-r..=r)))
            .collect()
    } else {
        Vec::new()
    };
    Draw {
        items,
        t,
        noise,
        shifts,
    }
}

/// Validation MCC of `critic` on every sample of `val`.
pub fn validate(
    critic: &Critic,
    p: &Processor,
    val: &ChunkSet,
    noise: (u64, FlowStart),
    device: &Device,
) -> ConfusionMatrix {
    let idx: Vec<usize> = (0..val.samples.len()).collect();
    let scores = score_samples(critic, p, val, &idx, 64, noise, device, &|_| {});
    let o = outcomes(val, &idx, &scores);
    let pred: Vec<bool> = o.iter().map(|o| o.score >= 0.5).collect();
    let truth: Vec<bool> = o.iter().map(|o| o.truth).collect();
    ConfusionMatrix::from_predictions(&pred, &truth)
}

/// The critic's loss on chunk windows and its validation MCC.
struct CriticObjective<'a> {
    train: &'a ChunkSet,
    val: &'a ChunkSet,
    processor: &'a Processor,
    windows: &'a Pools,
    candidates: &'a Pools,
    tc: &'a TrainConfig,
    autodiff: Device,
    plain: Device,
}

impl Objective for CriticObjective<'_> {
    type Model = Critic;
    type Draw = Draw;

    fn batch_size(&self) -> usize {
        self.tc.batch_size
    }

    fn draw(&self, step: usize) -> Self::Draw {
        let shape = (self.processor.horizon, self.processor.cameras.len());
        draw(self.windows, self.candidates, self.tc, shape, step)
    }

    fn loss(&self, critic: &Critic, d: &Draw, part: Range<usize>) -> Tensor<1> {
        let (h, b) = (self.processor.horizon, part.len());
        let cams = self.processor.cameras.len();
        let dev = &self.autodiff;
        let shifts = d
            .shifts
            .get(part.start * cams..part.end * cams)
            .unwrap_or(&[]);
        let (input, labels, mask) =
            self.train
                .batch_shifted(&d.items[part.clone()], shifts, self.processor, dev);
        let (t, noise) = (&d.t, &d.noise);
        let noise = noise[part.start * h..part.end * h].to_vec();
        critic.loss(
            &input,
            labels,
            mask,
            Tensor::from_data(TensorData::new(noise, [b, h]), dev),
            Tensor::from_data(TensorData::new(t[part].to_vec(), [b]), dev),
            self.tc.pos_weight,
        )
    }

    fn measures(&self) -> Option<(&'static str, Goal)> {
        Some(("MCC", Goal::Maximise))
    }

    fn validate(&self, critic: &Critic) -> f64 {
        let noise = (self.tc.seed, self.tc.flow_start);
        validate(critic, self.processor, self.val, noise, &self.plain).mcc()
    }
}

/// The best critic to `critic.sfxc`, the latest with its optimizer to
/// `last.sfxc`.
struct CriticCheckpoints<'a> {
    run: &'a Path,
    meta: &'a dyn Fn(&RunState) -> CheckpointMeta,
    /// Also keep the weights of every validation (see [`crate::curve`]).
    snapshots: bool,
}

impl Checkpoints<Critic> for CriticCheckpoints<'_> {
    type Error = TrainError;

    fn best(&mut self, critic: &Critic, state: &RunState) -> Result<(), TrainError> {
        let meta = (self.meta)(state);
        Ok(checkpoint::save(&self.run.join(BEST), &meta, critic, None)?)
    }

    fn last(
        &mut self,
        critic: &Critic,
        average: Option<&Critic>,
        trainer: &Trainer,
        state: &RunState,
    ) -> Result<(), TrainError> {
        let optimizer = trainer.state_bytes().map_err(TrainError::Config)?;
        let meta = (self.meta)(state);
        if self.snapshots {
            let dir = self.run.join(crate::curve::SNAPSHOTS);
            std::fs::create_dir_all(&dir).map_err(|source| TrainError::Io {
                path: dir.clone(),
                source,
            })?;
            let file = dir.join(crate::curve::snapshot_name(state.step));
            // what validation measured: the average, when kept
            checkpoint::save(&file, &meta, average.unwrap_or(critic), None)?;
        }
        Ok(checkpoint::save_last(
            &self.run.join(LAST),
            &meta,
            critic,
            average,
            &optimizer,
        )?)
    }
}

/// The critic a warm start begins from, checked against `ds`: the
/// parent's episodes must be `ds`'s first ones (as `dataset merge` puts
/// the parent's dataset first), so its split still means what it meant.
fn warm_start(
    from: &Path,
    ds: &Dataset,
    device: &Device,
) -> Result<checkpoint::Loaded, TrainError> {
    let file = checkpoint::run_file(from, BEST);
    let l = checkpoint::load(&file, device)?;
    let parent = &l.meta.dataset;
    let prefix: u64 = ds
        .episodes()
        .iter()
        .take(parent.episodes)
        .map(|e| e.length)
        .sum();
    if ds.num_episodes() < parent.episodes || prefix != parent.frames {
        return Err(TrainError::Config(format!(
            "{}: the warm start's dataset ({}, {} episodes / {} frames) is not the first episodes of {} ({} episodes; their first {} hold {prefix} frames)",
            file.display(),
            parent.root,
            parent.episodes,
            parent.frames,
            ds.root().display(),
            ds.num_episodes(),
            parent.episodes.min(ds.num_episodes()),
        )));
    }
    Ok(l)
}

/// Trains a critic of `cfg` on `ds`, writing checkpoints under `run`.
/// With `resume`, continues from `run/last.sfxc` (its settings win).
pub fn train(
    ds: &Dataset,
    cfg: CriticConfig,
    tc: TrainConfig,
    run: &Path,
    resume: bool,
    device: &Device,
    obs: &dyn Progress,
) -> Result<TrainSummary, TrainError> {
    train_on(ds, None, cfg, tc, run, resume, device, obs)
}

/// [`train`] on the features `spec` names (`None`: the standard ones, see
/// [`DataSpec::standard`]); `cfg` must be sized for them
/// ([`DataSpec::size`]). A resumed run keeps its stored spec.
#[allow(clippy::too_many_arguments)]
pub fn train_on(
    ds: &Dataset,
    spec: Option<&DataSpec>,
    cfg: CriticConfig,
    tc: TrainConfig,
    run: &Path,
    resume: bool,
    device: &Device,
    obs: &dyn Progress,
) -> Result<TrainSummary, TrainError> {
    let started_at = std::time::Instant::now();
    std::fs::create_dir_all(run).map_err(|source| TrainError::Io {
        path: run.to_path_buf(),
        source,
    })?;
    let last_path = run.join(LAST);
    let resumed = if resume {
        let l = checkpoint::load(&last_path, &device.clone().autodiff())?;
        l.meta.dataset.check(ds).map_err(TrainError::Config)?;
        Some(l)
    } else {
        fit::refuse_overwrite(run, &last_path).map_err(TrainError::Config)?;
        None
    };
    let (parent, parent_critic) = match (&resumed, &tc.warm_start) {
        (None, Some(from)) => {
            let l = warm_start(from, ds, &device.clone().autodiff())?;
            (Some(l.meta), Some(l.critic))
        }
        _ => (None, None),
    };
    if parent.is_some() && tc.norm_stats.is_some() {
        return Err(TrainError::Config(
            "a warm start keeps its parent's normalisation; leave the statistics file out".into(),
        ));
    }
    let (cfg, tc, spec, split) = match (&resumed, &parent) {
        (Some(l), _) => (
            l.meta.config.clone(),
            l.meta.train.clone(),
            l.meta.spec.clone(),
            l.meta.split.clone(),
        ),
        (None, Some(p)) => {
            let split = p.split.extended(
                p.dataset.episodes,
                ds.num_episodes(),
                tc.split.val_fraction,
                tc.split.seed,
            )?;
            let mut tc = tc;
            tc.split.held_out = split.test.len();
            (p.config.clone(), tc, p.spec.clone(), split)
        }
        (None, None) => {
            let spec = match spec {
                Some(s) => s.clone(),
                None => DataSpec::standard(ds, cfg.cameras)?,
            };
            let split = tc.split.split(ds.num_episodes())?;
            (cfg, tc, spec, split)
        }
    };
    if tc.camera_init.is_some() && tc.random_shift > 0 {
        return Err(TrainError::Config(
            "random shifts move pixels, and a camera encoder's fixed stages read each frame once, unshifted: leave --random-shift at 0".into(),
        ));
    }
    if tc.batch_size == 0 || tc.eval_every == 0 {
        return Err(TrainError::Config(
            "batch size and eval interval must be at least 1".into(),
        ));
    }
    let h = cfg.horizon;
    cfg.check_patches()
        .and_then(|_| cfg.check_pi())
        .map_err(TrainError::Config)?;
    let load = |part: &str, eps: &[u64], stride| -> Result<ChunkSet, TrainError> {
        obs.loading(part, eps.len());
        Ok(ChunkSet::load(
            ds,
            &spec,
            &cfg,
            windows(h, stride)?,
            eps,
            tc.threads,
            &|| obs.loaded_episode(),
        )?)
    };
    let train_set = load("training", &split.train, tc.stride)?;
    let val_stride = val_stride(ds, &split.val, h, &tc)?;
    let val_set = load("validation", &split.val, val_stride)?;
    let norm = match (&resumed, &parent) {
        (Some(l), _) => l.meta.norm.clone(),
        // The parent's weights expect its normalisation.
        (None, Some(p)) => p.norm.clone(),
        (None, None) => {
            let mut norm = train_set.fit_normalizer(&spec)?;
            if let Some(file) = &tc.norm_stats {
                if let Some(extra) = &spec.action_extra {
                    return Err(TrainError::Config(format!(
                        "{}: published statistics cover `{}`, and this run's actions also hold `{extra}`",
                        file.display(),
                        spec.action
                    )));
                }
                let published = crate::stats_file::normalizer(
                    file,
                    (&spec.state, cfg.state_dim),
                    (&spec.action, cfg.action_dim),
                )?;
                norm.state = published.state;
                norm.action = published.action;
            }
            norm
        }
    };
    let processor = Processor::new(&cfg, &spec, norm.clone());
    let mut train_set = train_set;
    if tc.candidate_fraction > 0.0 {
        train_set.load_candidates(ds, &spec, &cfg)?;
    }
    let windows = Pools::of(train_set.samples.iter().map(|s| &s.label));
    let candidates = Pools::of_candidates(&train_set.candidates, tc.mixed_candidates);

    let ad = device.clone().autodiff();
    let mut init_report = None;
    let (critic, average, mut trainer, state) = match resumed {
        Some(l) => {
            let step = l.meta.progress.step;
            let trainer = fit::resume_trainer(tc.optim.clone(), &last_path, step, l.optimizer)
                .map_err(TrainError::Config)?;
            if tc.ema > 0.0 && l.average.is_none() {
                return Err(TrainError::Config(format!(
                    "{}: the run averages its weights (ema {}) but the file holds no average",
                    last_path.display(),
                    tc.ema
                )));
            }
            (l.critic, l.average, trainer, l.meta.progress)
        }
        None if parent_critic.is_some() => {
            let critic = parent_critic.expect("checked");
            init_report = parent.as_ref().map(|p| {
                format!(
                    "warm start from {} (step {}, validation MCC {:.3})",
                    tc.warm_start.as_deref().unwrap_or(Path::new("?")).display(),
                    p.progress.best_step,
                    p.progress.best
                )
            });
            let state = RunState::new(Goal::Maximise);
            (critic, None, Trainer::new(tc.optim.clone()), state)
        }
        None => {
            let critic = crate::seeding::seeded(&ad, tc.seed, || {
                crate::checkpoint::number_params(cfg.init(&ad))
            });
            let (critic, report) = critic.with_initial_weights(&cfg)?;
            init_report = report.map(|r| r.summary());
            let critic = match &tc.camera_init {
                Some(file) => {
                    let enc = crate::perception::load(file, &ad)?;
                    crate::perception::check_for_critic(
                        &enc.meta,
                        file,
                        (&cfg, &spec.cameras),
                        ds,
                        &split,
                    )
                    .map_err(TrainError::Config)?;
                    init_report = Some(format!(
                        "camera stem from {} (validation position error {:.2} cm, {:.2} cm for the mean), kept fixed",
                        file.display(),
                        enc.meta.figures.position_error_cm,
                        enc.meta.figures.position_error_mean_cm
                    ));
                    critic
                        .with_camera_stages(&enc.encoder.stem)
                        .map_err(|e| TrainError::Config(format!("{}: {e}", file.display())))?
                }
                None => critic,
            };
            // Numbered again after loading, whatever the store does to the
            // ids, as a resumed run's model is (its optimizer state is keyed
            // by them).
            let critic = crate::checkpoint::number_params(critic);
            let state = RunState::new(Goal::Maximise);
            (critic, None, Trainer::new(tc.optim.clone()), state)
        }
    };
    let critic = critic.with_frozen_parts(&cfg);
    let critic = match tc.camera_init {
        Some(_) => critic.with_frozen_camera_stages(),
        None => critic,
    };
    let (mut train_set, mut val_set) = (train_set, val_set);
    if tc.camera_init.is_some() {
        // The stages do not train: what they make of each frame is computed once.
        let fixed = critic.valid();
        let stages = |x| {
            fixed
                .camera_stage_features(x)
                .expect("a camera encoder's critic has a conv stem")
        };
        obs.loading("camera features", 2);
        train_set.cache_camera_features(&stages, 64, device);
        obs.loaded_episode();
        val_set.cache_camera_features(&stages, 64, device);
        obs.loaded_episode();
    }
    let objective = CriticObjective {
        train: &train_set,
        val: &val_set,
        processor: &processor,
        windows: &windows,
        candidates: &candidates,
        tc: &tc,
        autodiff: ad.clone(),
        plain: device.clone(),
    };
    let meta = |state: &RunState| CheckpointMeta {
        format_version: checkpoint::FORMAT_VERSION,
        config: cfg.clone(),
        norm: norm.clone(),
        spec: spec.clone(),
        window: train_set.window,
        split: split.clone(),
        dataset: DatasetFingerprint::of(ds),
        train: tc.clone(),
        progress: state.clone(),
    };
    let schedule = Schedule {
        max_steps: tc.max_steps,
        eval_every: tc.eval_every,
        patience: tc.patience,
        min_steps: tc.min_steps,
        threads: tc.threads,
        ema: tc.ema,
    };
    let mut sink = CriticCheckpoints {
        run,
        meta: &meta,
        snapshots: tc.snapshots,
    };
    let fitted = fit(
        &objective,
        critic,
        average,
        &mut trainer,
        state,
        &schedule,
        &mut sink,
        &ad,
        obs,
    )?;
    let progress = fitted.state;
    let seconds = started_at.elapsed().as_secs_f64();
    let trained = fitted.steps_run * tc.batch_size;
    Ok(TrainSummary {
        run: run.to_path_buf(),
        steps: progress.step,
        best_step: progress.best_step,
        best_val_mcc: progress.best,
        train_chunks: train_set.samples.len(),
        train_positive_chunks: windows.pos.len(),
        train_candidates: candidates.len(),
        train_positive_candidates: candidates.pos.len(),
        val_chunks: val_set.samples.len(),
        val_stride,
        train_episodes: split.train.len(),
        val_episodes: split.val.len(),
        held_out_episodes: split.test.len(),
        early_stopped: progress.finished && progress.step < tc.max_steps,
        init_report,
        seconds,
        samples_per_second: trained as f64 / fitted.step_seconds.max(1e-9),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sidefx_core::KindSet;

    fn label(kinds: &[SideEffectKind], positive: bool) -> ChunkLabel {
        ChunkLabel {
            y: vec![positive],
            mask: vec![true],
            positive,
            kinds: kinds.iter().copied().collect::<KindSet>(),
        }
    }

    #[test]
    fn balanced_draws_give_each_kind_an_equal_share() {
        use SideEffectKind::{Collision, WrongGoal};
        // 90 collisions, 10 wrong goals, one of both, 100 negatives
        let mut labels: Vec<ChunkLabel> = (0..90).map(|_| label(&[Collision], true)).collect();
        labels.extend((0..10).map(|_| label(&[WrongGoal], true)));
        labels.push(label(&[WrongGoal, Collision], true));
        labels.extend((0..100).map(|_| label(&[], false)));
        let pools = Pools::of(labels.iter());
        assert_eq!(pools.by_kind.len(), 2);
        assert_eq!(pools.by_kind.iter().map(Vec::len).sum::<usize>(), 102);
        let share = |balance: bool| {
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let (mut pos, mut wrong) = (0, 0);
            for _ in 0..20_000 {
                let l = &labels[pools.pick(&mut rng, 0.5, balance)];
                pos += l.positive as usize;
                wrong += l.kinds.contains(WrongGoal) as usize;
            }
            (pos as f64 / 20_000.0, wrong as f64 / pos as f64)
        };
        let (pos, wrong) = share(false);
        assert!((pos - 0.5).abs() < 0.02, "{pos}");
        assert!((wrong - 11.0 / 101.0).abs() < 0.02, "{wrong}");
        let (pos, wrong) = share(true);
        assert!((pos - 0.5).abs() < 0.02, "{pos}");
        // half the positives from the wrong-goal group, and the chunk of
        // both kinds now and then from the collision group
        let expected = 0.5 + 0.5 / 91.0;
        assert!((wrong - expected).abs() < 0.02, "{wrong}");
    }
}
