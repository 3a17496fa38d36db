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

use crate::policy::{Policy, PolicyConfig};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sidefx_core::{EndPolicy, WindowConfig};
use sidefx_critic::burn;
use sidefx_critic::checkpoint::{
    self, CheckpointError, DatasetFingerprint, Kind, Sections, read_container, write_container,
};
use sidefx_critic::data::{ChunkSet, DataError, DataSpec, Normalizer};
use sidefx_critic::optim::{OptimConfig, Trainer, flow_time, normals};
use sidefx_critic::processor::Processor;
use sidefx_critic::split::{Split, SplitConfig, SplitError};
use sidefx_critic::train::TrainObserver;
use sidefx_dataset::reader::Dataset;
use std::path::{Path, PathBuf};

pub const POLICY_FILE: &str = "policy.sfxp";
pub const POLICY: Kind = Kind {
    magic: b"SFXPOLI\0",
    version: 1,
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
    pub step: usize,
    pub best_step: usize,
    pub best_val_loss: f64,
    /// `(step, train loss, validation loss)`.
    pub history: Vec<(usize, f64, f64)>,
}

impl PolicyMeta {
    /// How the policy turns raw observations into model input.
    pub fn processor(&self) -> Processor {
        Processor::new(&self.config.base, &self.spec, self.norm.clone())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Split(#[from] SplitError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Dataset(#[from] sidefx_dataset::DatasetError),
    #[error(transparent)]
    Conformal(#[from] sidefx_core::conformal::ConformalError),
    #[error("{0}")]
    Config(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

pub fn save_policy(path: &Path, meta: &PolicyMeta, policy: &Policy) -> Result<(), BaselineError> {
    let json = serde_json::to_vec(meta).map_err(|e| BaselineError::Config(e.to_string()))?;
    let weights = checkpoint::weights_of(path, policy)?;
    Ok(write_container(path, POLICY, &json, &weights, &[])?)
}

pub fn load_policy(path: &Path, device: &Device) -> Result<(PolicyMeta, Policy), BaselineError> {
    let bytes = std::fs::read(path).map_err(|source| BaselineError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let Sections { json, weights, .. } = read_container(path, POLICY, &bytes)?;
    let meta: PolicyMeta = serde_json::from_slice(json).map_err(|e| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        detail: format!("meta section: {e}"),
    })?;
    let policy = checkpoint::load_weights(path, meta.config.init(device), weights)?;
    Ok((meta, policy))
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
    obs: &dyn TrainObserver,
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

/// Trains a policy of `cfg` on the clean training episodes of `ds`.
pub fn train_policy(
    ds: &Dataset,
    cfg: PolicyConfig,
    tc: PolicyTrainConfig,
    run: &Path,
    device: &Device,
    obs: &dyn TrainObserver,
) -> Result<PolicySummary, BaselineError> {
    let started = std::time::Instant::now();
    if tc.batch_size == 0 || tc.eval_every == 0 {
        return Err(BaselineError::Config(
            "batch size and eval interval must be at least 1".into(),
        ));
    }
    std::fs::create_dir_all(run).map_err(|source| BaselineError::Io {
        path: run.to_path_buf(),
        source,
    })?;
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
    let norm = train_set.fit_normalizer(&spec)?;
    let processor = Processor::new(&cfg.base, &spec, norm.clone());
    let ad = device.clone().autodiff();
    let mut policy = sidefx_critic::seeding::seeded(&ad, tc.seed, || {
        sidefx_critic::checkpoint::number_params(cfg.init(&ad))
    });
    let mut trainer = Trainer::new(tc.optim.clone().with_total_steps(tc.max_steps));
    let mut meta = PolicyMeta {
        config: cfg.clone(),
        norm: norm.clone(),
        spec,
        split,
        clean_train,
        dataset: DatasetFingerprint::of(ds),
        train: tc.clone(),
        step: 0,
        best_step: 0,
        best_val_loss: f64::INFINITY,
        history: Vec::new(),
    };
    let per = cfg.base.horizon * cfg.base.action_dim;
    let (mut loss_sum, mut loss_n) = (0.0, 0usize);
    obs.started(0, tc.max_steps);
    for step in 0..tc.max_steps {
        let seed = tc.seed ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let (idx, t, noise) = draws(seed, train_set.samples.len(), tc.batch_size, per);
        let loss = batch_loss(&policy, &train_set, &processor, (&idx, t, noise), &ad);
        let (p, l) = trainer.step_module(policy, loss);
        policy = p;
        loss_sum += l as f64;
        loss_n += 1;
        obs.step(step + 1, l as f64);
        if (step + 1) % tc.eval_every == 0 || step + 1 == tc.max_steps {
            let plain = policy.valid();
            let val = validation_loss(&plain, &val_set, &processor, tc.seed, device);
            meta.history
                .push((step + 1, loss_sum / loss_n.max(1) as f64, val));
            (loss_sum, loss_n) = (0.0, 0);
            meta.step = step + 1;
            if val < meta.best_val_loss {
                meta.best_val_loss = val;
                meta.best_step = step + 1;
                save_policy(&run.join(POLICY_FILE), &meta, &plain)?;
            }
            obs.validated_loss(step + 1, val, meta.best_val_loss);
            if obs.should_stop() {
                break;
            }
        }
    }
    Ok(PolicySummary {
        run: run.to_path_buf(),
        steps: meta.step,
        best_step: meta.best_step,
        best_val_loss: meta.best_val_loss,
        clean_train_episodes: meta.clean_train.len(),
        clean_val_episodes: clean_val.len(),
        train_chunks: train_set.samples.len(),
        seconds: started.elapsed().as_secs_f64(),
    })
}
