//! The one training loop. The critic, the policy and FAIL-Detect each plug
//! in a model with its per-step draw and loss ([`Objective`]) and where its
//! checkpoints go ([`Checkpoints`]); the loop owns the rest.
//!
//! - **Per-step seeding**: step k trains on `draw(k)`, which the objective
//!   derives from `(seed, k)` alone, so a resumed run trains on what an
//!   uninterrupted one would have.
//! - **Two cores**: each step's batch is cut into [`PARTS`] fixed parts.
//!   Their gradients are computed on up to `PARTS` threads (every part after
//!   the first on a fork of the model, which has its own autodiff graph) and
//!   summed in part order, each part's loss weighted by its share of the
//!   batch. One thread computes the same parts in turn, so a seed gives the
//!   same bytes at any thread count.
//! - **Validation** every `eval_every` steps and at the last: the best model
//!   goes to [`Checkpoints::best`], the latest with the optimizer to
//!   [`Checkpoints::last`] (resume starts from it); from `min_steps` on,
//!   training stops after `patience` validations without improvement.
//! - **Averaged weights** (`Schedule::ema` > 0): an exponential moving
//!   average of the weights ([`crate::ema`]) is what validation measures
//!   and the best checkpoint holds; the latest checkpoint keeps it beside
//!   the raw weights, from which training goes on.

use crate::optim::{OptimConfig, Trainer};
use crate::parallel;
use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use sidefx_core::Progress;
use std::ops::Range;
use std::path::Path;

/// Parts of every batch, computed on up to this many threads.
pub const PARTS: usize = 2;

/// The seed of step `step`'s draw in a run seeded with `seed`: what every
/// objective's [`Objective::draw`] starts from, so steps are independent
/// and a resumed run draws what an uninterrupted one would.
pub fn step_seed(seed: u64, step: usize) -> u64 {
    seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// Refuses to start a fresh run in `run` over the one whose latest
/// checkpoint is `last`.
pub fn refuse_overwrite(run: &Path, last: &Path) -> Result<(), String> {
    match last.exists() {
        true => Err(format!(
            "{} already holds a run; pass --resume to continue it or choose another --out",
            run.display()
        )),
        false => Ok(()),
    }
}

/// The optimizer of a run resumed at `step` from the latest checkpoint
/// `last`, whose saved optimizer state is `state` (`None`: it has none).
pub fn resume_trainer(
    config: OptimConfig,
    last: &Path,
    step: usize,
    state: Option<burn::tensor::Bytes>,
) -> Result<Trainer, String> {
    let state =
        state.ok_or_else(|| format!("{}: no optimizer state to resume from", last.display()))?;
    Trainer::resume(config, step, state)
        .map_err(|e| format!("{}: optimizer state: {e}", last.display()))
}

/// Which way a validation figure improves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Goal {
    /// Higher is better (MCC).
    Maximise,
    /// Lower is better (a loss).
    Minimise,
}

impl Goal {
    fn better(self, value: f64, best: f64) -> bool {
        match self {
            Goal::Maximise => value > best,
            Goal::Minimise => value < best,
        }
    }
}

/// Where a run stands; checkpoints store it so a resumed run continues.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    pub step: usize,
    /// The best validation figure so far.
    #[serde(alias = "best_mcc")]
    pub best: f64,
    pub best_step: usize,
    /// Validations since the best one (early stopping counts these).
    pub stale: usize,
    /// `(step, mean training loss since the previous validation,
    /// validation figure)` at every validation.
    pub history: Vec<(usize, f64, f64)>,
    pub finished: bool,
}

impl RunState {
    /// A run that has not started.
    pub fn new(goal: Goal) -> RunState {
        RunState {
            step: 0,
            best: match goal {
                Goal::Maximise => f64::NEG_INFINITY,
                Goal::Minimise => f64::INFINITY,
            },
            best_step: 0,
            stale: 0,
            history: Vec::new(),
            finished: false,
        }
    }
}

/// How long a run trains and how often it validates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    pub max_steps: usize,
    /// Steps between validations and checkpoints (at least 1).
    pub eval_every: usize,
    /// Validations without improvement before stopping.
    pub patience: usize,
    /// No early stop before this step: a barely trained model's validation
    /// figure is noise, and its chance best would stop the run.
    pub min_steps: usize,
    /// Threads computing gradients (0 = all cores; at most [`PARTS`] work).
    pub threads: usize,
    /// Decay of the weights' moving average that validation uses (0: none).
    pub ema: f64,
}

/// What a model trains on.
pub trait Objective: Sync {
    type Model: Module;
    /// The random choices of one step (batch, flow times, noise).
    type Draw: Sync;
    /// Elements in every step's batch.
    fn batch_size(&self) -> usize;
    /// The draw of step `step`, from `(seed, step)` alone.
    fn draw(&self, step: usize) -> Self::Draw;
    /// Mean loss over batch elements `part` of `draw`, on the autodiff device.
    fn loss(&self, model: &Self::Model, draw: &Self::Draw, part: Range<usize>) -> Tensor<1>;
    /// What validation measures ("MCC", "loss") and which way is better;
    /// `None` for an objective that does not validate.
    fn measures(&self) -> Option<(&'static str, Goal)>;
    /// The validation figure of `model` (in validation mode).
    fn validate(&self, model: &Self::Model) -> f64;
}

/// Where a run's checkpoints go.
pub trait Checkpoints<M> {
    type Error;
    /// A new best model (in validation mode; the average, when kept).
    fn best(&mut self, model: &M, state: &RunState) -> Result<(), Self::Error>;
    /// The latest model, its moving average (when kept) and the optimizer,
    /// written at every validation.
    fn last(
        &mut self,
        model: &M,
        average: Option<&M>,
        trainer: &Trainer,
        state: &RunState,
    ) -> Result<(), Self::Error>;
}

/// Checkpoints that go nowhere (a run kept only in memory).
pub struct NoCheckpoints;
impl<M> Checkpoints<M> for NoCheckpoints {
    type Error = std::convert::Infallible;
    fn best(&mut self, _: &M, _: &RunState) -> Result<(), Self::Error> {
        Ok(())
    }
    fn last(&mut self, _: &M, _: Option<&M>, _: &Trainer, _: &RunState) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A finished (or stopped) run.
#[derive(Debug)]
pub struct Fitted<M> {
    /// The latest model (in training mode).
    pub model: M,
    /// Its moving average, when kept (in validation mode).
    pub average: Option<M>,
    pub state: RunState,
    /// `(step, mean training loss since the previous one)` at every
    /// validation point, validating or not.
    pub losses: Vec<(usize, f64)>,
    /// Steps this call ran (not counting those before a resume).
    pub steps_run: usize,
    /// Wall time of those steps alone.
    pub step_seconds: f64,
}

/// Trains `model` from `state` until the schedule ends, early stopping
/// fires or `progress` asks to stop. `device` is the autodiff device.
/// `average` is a resumed run's moving average (a fresh one starts from
/// `model` when the schedule keeps one).
#[allow(clippy::too_many_arguments)]
pub fn fit<O: Objective, C: Checkpoints<O::Model>>(
    objective: &O,
    mut model: O::Model,
    average: Option<O::Model>,
    trainer: &mut Trainer,
    mut state: RunState,
    schedule: &Schedule,
    checkpoints: &mut C,
    device: &Device,
    progress: &dyn Progress,
) -> Result<Fitted<O::Model>, C::Error> {
    let threads = parallel::threads(schedule.threads).min(PARTS);
    let every = schedule.eval_every.max(1);
    let first_step = state.step;
    let (mut loss_sum, mut loss_n) = (0.0, 0usize);
    let mut losses = Vec::new();
    let mut step_seconds = 0.0;
    let mut average = match schedule.ema > 0.0 {
        true => Some(average.unwrap_or_else(|| model.valid())),
        false => None,
    };
    progress.started(state.step, schedule.max_steps);
    while state.step < schedule.max_steps && !state.finished {
        let tick = std::time::Instant::now();
        let draw = objective.draw(state.step);
        let (grads, loss) = gradients(objective, &model, &draw, threads, device);
        model = trainer.apply(model, grads);
        average = average
            .map(|a| crate::ema::update(a, &model, crate::ema::decay_at(schedule.ema, state.step)));
        step_seconds += tick.elapsed().as_secs_f64();
        state.step += 1;
        loss_sum += loss;
        loss_n += 1;
        progress.step(state.step, loss);
        if !state.step.is_multiple_of(every) && state.step != schedule.max_steps {
            continue;
        }
        let train_loss = loss_sum / loss_n.max(1) as f64;
        (loss_sum, loss_n) = (0.0, 0);
        losses.push((state.step, train_loss));
        if let Some((what, goal)) = objective.measures() {
            let valid = average.clone().unwrap_or_else(|| model.valid());
            let figure = objective.validate(&valid);
            state.history.push((state.step, train_loss, figure));
            if goal.better(figure, state.best) {
                state.best = figure;
                state.best_step = state.step;
                state.stale = 0;
                checkpoints.best(&valid, &state)?;
            } else {
                state.stale += 1;
            }
            progress.validated(state.step, what, figure, state.best);
        }
        state.finished = (state.stale >= schedule.patience && state.step >= schedule.min_steps)
            || state.step == schedule.max_steps;
        checkpoints.last(&model, average.as_ref(), trainer, &state)?;
        if progress.should_stop() {
            break;
        }
    }
    Ok(Fitted {
        model,
        average,
        steps_run: state.step - first_step,
        state,
        losses,
        step_seconds,
    })
}

/// The batch's parts: `PARTS` contiguous ranges, the empty ones dropped.
fn parts(batch: usize) -> Vec<Range<usize>> {
    (0..PARTS)
        .map(|k| k * batch / PARTS..(k + 1) * batch / PARTS)
        .filter(|r| !r.is_empty())
        .collect()
}

/// The step's gradients (summed over the parts in part order) and loss.
fn gradients<O: Objective>(
    objective: &O,
    model: &O::Model,
    draw: &O::Draw,
    threads: usize,
    device: &Device,
) -> (GradientsParams, f64) {
    let batch = objective.batch_size();
    let one = |m: &O::Model, part: Range<usize>| {
        let share = part.len() as f64 / batch as f64;
        let loss = objective.loss(m, draw, part).mul_scalar(share);
        let value = loss.clone().into_scalar::<f32>() as f64;
        (GradientsParams::from_grads(loss.backward(), m), value)
    };
    let parts = parts(batch);
    let results: Vec<(GradientsParams, f64)> = if threads < 2 || parts.len() < 2 {
        parts.into_iter().map(|p| one(model, p)).collect()
    } else {
        std::thread::scope(|s| {
            let one = &one;
            let workers: Vec<_> = parts[1..]
                .iter()
                .map(|p| {
                    let fork = model.clone().fork(device);
                    let p = p.clone();
                    s.spawn(move || one(&fork, p))
                })
                .collect();
            let mut out = vec![one(model, parts[0].clone())];
            out.extend(
                workers
                    .into_iter()
                    .map(|w| w.join().expect("a gradient thread panicked")),
            );
            out
        })
    };
    let mut sum = GradientsAccumulator::<O::Model>::new();
    let mut loss = 0.0;
    for (g, v) in results {
        sum.accumulate(model, g);
        loss += v;
    }
    (sum.grads(), loss)
}
