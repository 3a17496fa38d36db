//! Training the policy on the side-effect-free episodes of a dataset's
//! training split — the same seeded episode split as the critic's, so a
//! policy and a critic trained with the same split settings never see the
//! held-out episodes they are judged on.
//!
//! Samples are chunk windows every `stride` frames (padding past an
//! episode's end holds the last action and is masked out of the loss).
//! Every random draw of step k comes from a generator seeded by
//! `(seed, k)`. The validation loss (flow matching on the clean validation
//! episodes, with fixed draws so validations compare) picks the best
//! policy, written to `policy.sfxp`.

use crate::BaselineError;
use crate::policy::{Policy, PolicyConfig};
use burn::tensor::{Bytes, Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sidefx_core::Progress;
use sidefx_core::{EndPolicy, WindowConfig};
use sidefx_critic::burn;
use sidefx_critic::checkpoint::{
    self, DatasetFingerprint, Kind, Sections, read_container, write_container,
};
use sidefx_critic::data::{ChunkSet, DataSpec, Normalizer};
use sidefx_critic::draws::{flow_time, normals};
use sidefx_critic::fit::{self, Checkpoints, Goal, Objective, RunState, Schedule, fit};
use sidefx_critic::optim::{OptimConfig, Trainer};
use sidefx_critic::processor::Processor;
use sidefx_critic::split::{Split, SplitConfig};
use sidefx_dataset::reader::Dataset;
use std::ops::Range;
use std::path::{Path, PathBuf};

pub const POLICY_FILE: &str = "policy.sfxp";
/// The latest policy with its optimizer, to resume from.
pub const POLICY_LAST: &str = "last.sfxp";
pub const POLICY: Kind = Kind {
    magic: b"SFXPOLI\0",
    // 2: the training state is the training loop's `RunState`.
    version: 2,
    name: "policy",
};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PolicyTrainConfig {
    pub split: SplitConfig,
    pub stride: usize,
    pub batch_size: usize,
    pub max_steps: usize,
    pub eval_every: usize,
    pub optim: OptimConfig,
    pub seed: u64,
    pub threads: usize,
}

impl Default for PolicyTrainConfig {
    fn default() -> Self {
        PolicyTrainConfig {
            split: SplitConfig::default(),
            stride: 5,
            batch_size: 32,
            max_steps: 2000,
            eval_every: 250,
            optim: OptimConfig::new(),
            seed: 0,
            threads: 0,
        }
    }
}

/// The JSON section of a policy checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PolicyMeta {
    pub config: PolicyConfig,
    pub norm: Normalizer,
    pub spec: DataSpec,
    pub split: Split,
    /// The side-effect-free training episodes it learned from.
    pub clean_train: Vec<u64>,
    pub dataset: DatasetFingerprint,
    pub train: PolicyTrainConfig,
    /// Where training stands; `history` holds `(step, train loss,
    /// validation loss)`.
    pub progress: RunState,
}

impl PolicyMeta {
    /// How the policy turns raw observations into model input.
    pub fn processor(&self) -> Processor {
        Processor::new(&self.config.base, &self.spec, self.norm.clone())
    }
}

/// Writes a policy checkpoint (with the optimizer state for `last.sfxp`).
pub fn save_policy(
    path: &Path,
    meta: &PolicyMeta,
    policy: &Policy,
    optimizer: &[u8],
) -> Result<(), BaselineError> {
    let json = serde_json::to_vec(meta).map_err(|e| BaselineError::Config(e.to_string()))?;
    let weights = checkpoint::weights_of(path, policy)?;
    Ok(write_container(path, POLICY, &json, &weights, optimizer)?)
}

pub fn load_policy(path: &Path, device: &Device) -> Result<(PolicyMeta, Policy), BaselineError> {
    let (meta, policy, _) = load_policy_state(path, device)?;
    Ok((meta, policy))
}

/// A policy checkpoint with its optimizer state (empty when it has none).
fn load_policy_state(
    path: &Path,
    device: &Device,
) -> Result<(PolicyMeta, Policy, Vec<u8>), BaselineError> {
    let bytes = std::fs::read(path).map_err(|source| BaselineError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let Sections {
        json,
        weights,
        optimizer,
    } = read_container(path, POLICY, &bytes)?;
    let meta: PolicyMeta = checkpoint::meta_from_json(path, json, "/config/base")?;
    let policy = checkpoint::load_weights(path, meta.config.init(device), weights)?;
    Ok((meta, policy, optimizer.to_vec()))
}

/// The episodes of `episodes` without a labeled side effect.
pub fn clean_episodes(ds: &Dataset, episodes: &[u64]) -> Result<Vec<u64>, BaselineError> {
    let mut clean = Vec::new();
    for &e in episodes {
        let labels = ds.labels(e)?.ok_or_else(|| {
            BaselineError::Config(format!(
                "{}: episode {e} has no side_effect labels",
                ds.root().display()
            ))
        })?;
        if !labels.iter().any(|l| l.is_positive()) {
            clean.push(e);
        }
    }
    Ok(clean)
}

/// Loads the chunk windows of `episodes`.
pub fn load_windows(
    ds: &Dataset,
    spec: &DataSpec,
    cfg: &PolicyConfig,
    episodes: &[u64],
    stride: usize,
    threads: usize,
    obs: &dyn Progress,
) -> Result<ChunkSet, BaselineError> {
    let window = WindowConfig::new(cfg.base.horizon, stride, EndPolicy::Pad)
        .map_err(|e| BaselineError::Config(e.to_string()))?;
    Ok(ChunkSet::load(
        ds,
        spec,
        &cfg.base,
        window,
        episodes,
        threads,
        &|| obs.loaded_episode(),
    )?)
}

/// The flow draws (indices, times, noise) of one step or validation.
fn draws(seed: u64, n: usize, b: usize, per: usize) -> (Vec<usize>, Vec<f32>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let idx = (0..b).map(|_| rng.random_range(0..n)).collect();
    let t = (0..b)
        .map(|_| flow_time(rng.random::<f64>()) as f32)
        .collect();
    (idx, t, normals(&mut rng, b * per))
}

fn batch_loss(
    policy: &Policy,
    set: &ChunkSet,
    p: &Processor,
    (idx, t, noise): (&[usize], Vec<f32>, Vec<f32>),
    device: &Device,
) -> Tensor<1> {
    let (h, a, b) = (p.horizon, p.action_dim, idx.len());
    let (input, _, mask) = set.batch(idx, p, device);
    policy.loss(
        &input,
        mask,
        Tensor::from_data(TensorData::new(noise, [b, h, a]), device),
        Tensor::from_data(TensorData::new(t, [b]), device),
    )
}

/// Mean validation loss over fixed draws covering every window once.
fn validation_loss(
    policy: &Policy,
    set: &ChunkSet,
    p: &Processor,
    seed: u64,
    device: &Device,
) -> f64 {
    let per = p.horizon * p.action_dim;
    let all: Vec<usize> = (0..set.samples.len()).collect();
    let (mut sum, mut n) = (0.0, 0usize);
    for (k, part) in all.chunks(64).enumerate() {
        let (_, t, noise) = draws(seed ^ 0xA5A5 ^ k as u64, set.samples.len(), part.len(), per);
        let l = batch_loss(policy, set, p, (part, t, noise), device);
        sum += l.into_scalar::<f32>() as f64 * part.len() as f64;
        n += part.len();
    }
    sum / n.max(1) as f64
}

#[derive(Debug, Clone, Serialize)]
pub struct PolicySummary {
    pub run: PathBuf,
    pub steps: usize,
    pub best_step: usize,
    pub best_val_loss: f64,
    pub clean_train_episodes: usize,
    pub clean_val_episodes: usize,
    pub train_chunks: usize,
    pub seconds: f64,
}

/// The policy's flow-matching loss on clean windows, validated by the
/// same loss on the clean validation episodes.
struct PolicyObjective<'a> {
    train: &'a ChunkSet,
    val: &'a ChunkSet,
    processor: &'a Processor,
    tc: &'a PolicyTrainConfig,
    autodiff: Device,
    plain: Device,
}

impl Objective for PolicyObjective<'_> {
    type Model = Policy;
    type Draw = (Vec<usize>, Vec<f32>, Vec<f32>);

    fn batch_size(&self) -> usize {
        self.tc.batch_size
    }

    fn draw(&self, step: usize) -> Self::Draw {
        let seed = sidefx_critic::fit::step_seed(self.tc.seed, step);
        let per = self.processor.horizon * self.processor.action_dim;
        draws(seed, self.train.samples.len(), self.tc.batch_size, per)
    }

    fn loss(&self, policy: &Policy, (idx, t, noise): &Self::Draw, part: Range<usize>) -> Tensor<1> {
        let per = self.processor.horizon * self.processor.action_dim;
        let draw = (
            &idx[part.clone()],
            t[part.clone()].to_vec(),
            noise[part.start * per..part.end * per].to_vec(),
        );
        batch_loss(policy, self.train, self.processor, draw, &self.autodiff)
    }

    fn measures(&self) -> Option<(&'static str, Goal)> {
        Some(("loss", Goal::Minimise))
    }

    fn validate(&self, policy: &Policy) -> f64 {
        validation_loss(policy, self.val, self.processor, self.tc.seed, &self.plain)
    }
}

/// The best policy to `policy.sfxp`, the latest with its optimizer to
/// `last.sfxp`.
struct PolicyCheckpoints<'a> {
    run: &'a Path,
    meta: &'a dyn Fn(&RunState) -> PolicyMeta,
}

impl Checkpoints<Policy> for PolicyCheckpoints<'_> {
    type Error = BaselineError;

    fn best(&mut self, policy: &Policy, state: &RunState) -> Result<(), BaselineError> {
        save_policy(
            &self.run.join(POLICY_FILE),
            &(self.meta)(state),
            policy,
            &[],
        )
    }

    fn last(
        &mut self,
        policy: &Policy,
        _: Option<&Policy>,
        trainer: &Trainer,
        state: &RunState,
    ) -> Result<(), BaselineError> {
        let optimizer = trainer.state_bytes().map_err(BaselineError::Config)?;
        let path = self.run.join(POLICY_LAST);
        save_policy(&path, &(self.meta)(state), policy, &optimizer)
    }
}

/// Trains a policy of `cfg` on the clean training episodes of `ds`,
/// writing `policy.sfxp` (best) and `last.sfxp` under `run`. With
/// `resume`, continues from `run/last.sfxp` (its settings win).
pub fn train_policy(
    ds: &Dataset,
    cfg: PolicyConfig,
    tc: PolicyTrainConfig,
    run: &Path,
    resume: bool,
    device: &Device,
    obs: &dyn Progress,
) -> Result<PolicySummary, BaselineError> {
    let started = std::time::Instant::now();
    std::fs::create_dir_all(run).map_err(|source| BaselineError::Io {
        path: run.to_path_buf(),
        source,
    })?;
    let last_path = run.join(POLICY_LAST);
    let ad = device.clone().autodiff();
    let resumed = if resume {
        let (meta, policy, optimizer) = load_policy_state(&last_path, &ad)?;
        meta.dataset
            .check(ds)
            .map_err(|e| BaselineError::Config(format!("{}: {e}", last_path.display())))?;
        Some((meta, policy, optimizer))
    } else {
        fit::refuse_overwrite(run, &last_path).map_err(BaselineError::Config)?;
        None
    };
    let (cfg, tc) = match &resumed {
        Some((m, ..)) => (m.config.clone(), m.train.clone()),
        None => (cfg, tc),
    };
    if tc.batch_size == 0 || tc.eval_every == 0 {
        return Err(BaselineError::Config(
            "batch size and eval interval must be at least 1".into(),
        ));
    }
    let spec = DataSpec::standard(ds, cfg.base.cameras)?;
    let split = tc.split.split(ds.num_episodes())?;
    let clean_train = clean_episodes(ds, &split.train)?;
    let clean_val = clean_episodes(ds, &split.val)?;
    if clean_train.is_empty() || clean_val.is_empty() {
        return Err(BaselineError::Config(format!(
            "{}: the policy needs side-effect-free training and validation episodes ({} and {} found)",
            ds.root().display(),
            clean_train.len(),
            clean_val.len()
        )));
    }
    obs.loading("training", clean_train.len());
    let train_set = load_windows(ds, &spec, &cfg, &clean_train, tc.stride, tc.threads, obs)?;
    obs.loading("validation", clean_val.len());
    let val_set = load_windows(ds, &spec, &cfg, &clean_val, tc.stride * 2, tc.threads, obs)?;
    let norm = match &resumed {
        Some((m, ..)) => m.norm.clone(),
        None => train_set.fit_normalizer(&spec)?,
    };
    let processor = Processor::new(&cfg.base, &spec, norm.clone());
    let optim = tc.optim.clone().with_total_steps(tc.max_steps);
    let (policy, mut trainer, state) = match resumed {
        Some((meta, policy, optimizer)) => {
            let state = (!optimizer.is_empty()).then(|| Bytes::from_bytes_vec(optimizer));
            let trainer = fit::resume_trainer(optim, &last_path, meta.progress.step, state)
                .map_err(BaselineError::Config)?;
            (policy, trainer, meta.progress)
        }
        None => {
            let policy = sidefx_critic::seeding::seeded(&ad, tc.seed, || {
                sidefx_critic::checkpoint::number_params(cfg.init(&ad))
            });
            (policy, Trainer::new(optim), RunState::new(Goal::Minimise))
        }
    };
    let meta = |state: &RunState| PolicyMeta {
        config: cfg.clone(),
        norm: norm.clone(),
        spec: spec.clone(),
        split: split.clone(),
        clean_train: clean_train.clone(),
        dataset: DatasetFingerprint::of(ds),
        train: tc.clone(),
        progress: state.clone(),
    };
    let objective = PolicyObjective {
        train: &train_set,
        val: &val_set,
        processor: &processor,
        tc: &tc,
        autodiff: ad.clone(),
        plain: device.clone(),
    };
    let schedule = Schedule {
        max_steps: tc.max_steps,
        eval_every: tc.eval_every,
        // The policy trains its full schedule; the best validation is kept.
        patience: usize::MAX,
        min_steps: 0,
        threads: tc.threads,
        ema: 0.0,
    };
    let mut sink = PolicyCheckpoints { run, meta: &meta };
    let fitted = fit(
        &objective,
        policy,
        None,
        &mut trainer,
        state,
        &schedule,
        &mut sink,
        &ad,
        obs,
    )?;
    let state = fitted.state;
    Ok(PolicySummary {
        run: run.to_path_buf(),
        steps: state.step,
        best_step: state.best_step,
        best_val_loss: state.best,
        clean_train_episodes: clean_train.len(),
        clean_val_episodes: clean_val.len(),
        train_chunks: train_set.samples.len(),
        seconds: started.elapsed().as_secs_f64(),
    })
}
