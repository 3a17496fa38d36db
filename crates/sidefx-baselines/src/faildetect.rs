//! FAIL-Detect on a dataset: logpZO and RND trained on a policy's
//! observation features over side-effect-free episodes, each thresholded by
//! a functional conformal band calibrated on other side-effect-free
//! episodes, then scored on chunk windows exactly like the critic.
//!
//! - **Features** O_k: the policy's observation features at window k's
//!   first frame (one observation; the original concatenates two frames),
//!   z-scored with the fitting episodes' statistics. **Chunks** A_k: the
//!   window's recorded actions, quantile-normalised as the policy's
//!   training did — the same transform when fitting and when scoring.
//! - **Episodes**: the policy's clean training episodes are split (seeded)
//!   into those the two networks fit (1 − `calibration_fraction`) and those
//!   that calibrate the bands, joined by the clean validation episodes.
//!   Calibration series are never fitted on: a band on training scores
//!   would be too tight.
//! - **Per-chunk flag**: a score series has one value per window (stride
//!   `stride`, the band's time axis); window k is flagged when its score
//!   reaches the band there, `S(k) ≥ U(k)`. As a chunk score (for the
//!   chunk-level metrics at threshold 0.5 and for ROC/PR) it reports
//!   `0.5 · S(k)/U(k)`, which is ≥ 0.5 exactly when flagged. The episode's
//!   first crossing is FAIL-Detect's own alarm and is reported too. In the
//!   cumulative mode ([`Mode::Cumulative`]) the running sum of the
//!   episode's scores is compared with one calibrated constant instead.

use crate::BaselineError;
use crate::logpzo::{LogpZo, LogpZoConfig};
use crate::policy::Policy;
use crate::policy_train::{PolicyMeta, clean_episodes, load_policy, load_windows};
use crate::rnd::{Rnd, RndConfig};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sidefx_core::Progress;
use sidefx_core::conformal::{
    BandConfig, ConformalError, CumulativeThreshold, FunctionalBand, QuantileRule, seeded_order,
};
use sidefx_core::metrics::ChunkOutcome;
use sidefx_critic::burn;
use sidefx_critic::checkpoint::{
    self, CheckpointError, DatasetFingerprint, Kind, Sections, read_container, write_container,
};
use sidefx_critic::data::ChunkSet;
use sidefx_critic::draws::normals;
use sidefx_critic::fit::{self, Goal, NoCheckpoints, Objective, RunState, Schedule};
use sidefx_critic::optim::{OptimConfig, Trainer};
use sidefx_dataset::reader::Dataset;
use std::ops::Range;
use std::path::{Path, PathBuf};

pub const FAIL_DETECT_FILE: &str = "fail_detect.sfxf";
pub const FAIL_DETECT: Kind = Kind {
    magic: b"SFXFAIL\0",
    version: 1,
    name: "FAIL-Detect",
};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FailDetectConfig {
    /// Frames between windows: the score series' time step.
    pub stride: usize,
    /// Training steps, unless `epochs` is set.
    pub steps: usize,
    /// Passes over the fitting windows (FAIL-Detect trains 200); sets the
    /// steps from the number of windows.
    #[serde(default)]
    pub epochs: Option<usize>,
    /// Calibrate a band per task (the task text at an episode's first
    /// frame), as FAIL-Detect calibrates per setting, where the task has
    /// at least `min_task_episodes` calibration episodes; the rest use the
    /// band of all.
    #[serde(default)]
    pub per_task: bool,
    #[serde(default = "default_min_task_episodes")]
    pub min_task_episodes: usize,
    pub batch_size: usize,
    /// FAIL-Detect's Adam learning rate.
    pub lr: f64,
    pub hidden: usize,
    pub depth: usize,
    /// Share of the clean training episodes kept for calibration.
    pub calibration_fraction: f64,
    pub band: BandConfig,
    pub seed: u64,
    pub threads: usize,
}

fn default_min_task_episodes() -> usize {
    5
}

impl Default for FailDetectConfig {
    fn default() -> Self {
        FailDetectConfig {
            stride: 5,
            steps: 3000,
            epochs: Some(200),
            per_task: true,
            min_task_episodes: default_min_task_episodes(),
            batch_size: 128,
            lr: 1e-4,
            hidden: 512,
            depth: 3,
            calibration_fraction: 0.25,
            // FAIL-Detect's α for flow policies, and its code's quantile.
            band: BandConfig {
                rule: QuantileRule::Interpolated,
                ..BandConfig::default()
            },
            seed: 0,
            threads: 0,
        }
    }
}

/// Both networks, trained together (they share nothing; one optimizer).
#[derive(Module, Debug)]
pub struct Nets {
    pub logpzo: LogpZo,
    pub rnd: Rnd,
}

/// Per-dimension z-scoring of the features.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureNorm {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl FeatureNorm {
    fn fit(rows: &[f32], d: usize) -> FeatureNorm {
        let n = (rows.len() / d).max(1) as f64;
        let mut mean = vec![0.0f64; d];
        for r in rows.chunks_exact(d) {
            for (m, v) in mean.iter_mut().zip(r) {
                *m += *v as f64 / n;
            }
        }
        let mut var = vec![0.0f64; d];
        for r in rows.chunks_exact(d) {
            for ((s, v), m) in var.iter_mut().zip(r).zip(&mean) {
                *s += (*v as f64 - m).powi(2) / n;
            }
        }
        FeatureNorm {
            mean: mean.iter().map(|m| *m as f32).collect(),
            std: var.iter().map(|v| v.sqrt().max(1e-6) as f32).collect(),
        }
    }

    fn apply(&self, rows: &mut [f32]) {
        let d = self.mean.len();
        for r in rows.chunks_exact_mut(d) {
            for ((v, m), s) in r.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }
}

/// The thresholds of both scores: the functional bands, and the
/// cumulative-sum constants of the alternative mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bands {
    pub logpzo: FunctionalBand,
    pub rnd: FunctionalBand,
    pub logpzo_cumulative: CumulativeThreshold,
    pub rnd_cumulative: CumulativeThreshold,
    /// Per task (see [`FailDetectConfig::per_task`]): logpZO's and RND's bands.
    #[serde(default)]
    pub per_task: std::collections::BTreeMap<String, (FunctionalBand, FunctionalBand)>,
}

impl Bands {
    /// The (logpZO, RND) bands an episode of `task` is judged by.
    pub fn for_task(&self, task: &str) -> (&FunctionalBand, &FunctionalBand) {
        match self.per_task.get(task) {
            Some((l, r)) => (l, r),
            None => (&self.logpzo, &self.rnd),
        }
    }
}

/// How a score series is turned into flags.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// `S(k) ≥ U(k)` against the functional band (the paper's comparison).
    #[default]
    Band,
    /// The running sum of the episode's scores up to window k against one
    /// constant.
    Cumulative,
    /// FAIL-Detect's own operating mode: once the band is crossed, every
    /// later window of the episode is flagged too (the alarm latches).
    Latched,
}

/// The JSON section of a FAIL-Detect run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FailDetectMeta {
    /// The policy whose features are monitored.
    pub policy: PathBuf,
    pub dataset: DatasetFingerprint,
    pub config: FailDetectConfig,
    pub logpzo: LogpZoConfig,
    pub rnd: RndConfig,
    pub features: FeatureNorm,
    pub fit_episodes: Vec<u64>,
    pub calibration_episodes: Vec<u64>,
    pub bands: Bands,
    /// `(step, loss)` every 100 steps.
    pub history: Vec<(usize, f64)>,
}

/// Windows of a set, as FAIL-Detect sees them: features, chunks, masks.
struct Windows {
    features: Vec<f32>,
    chunks: Vec<f32>,
    masks: Vec<f32>,
    n: usize,
}

/// Features (raw), normalised chunks and masks of every window of `set`.
fn windows(policy: &Policy, meta: &PolicyMeta, set: &ChunkSet, device: &Device) -> Windows {
    let mut w = Windows {
        features: Vec::new(),
        chunks: Vec::new(),
        masks: Vec::new(),
        n: set.samples.len(),
    };
    let all: Vec<usize> = (0..set.samples.len()).collect();
    let processor = meta.processor();
    for part in all.chunks(64) {
        let (input, _, mask) = set.batch(part, &processor, device);
        let vec = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().expect("floats");
        w.features.extend(vec(policy.features(&input)));
        let [b, h, a] = input.actions.dims();
        w.chunks.extend(vec(input.actions.reshape([b, h * a])));
        w.masks.extend(vec(mask));
    }
    w
}

/// Both scores of every window, `(logpZO, RND)`.
fn scores(
    nets: &Nets,
    w: &Windows,
    d: usize,
    h: usize,
    a: usize,
    device: &Device,
) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(w.n);
    for start in (0..w.n).step_by(256) {
        let b = (w.n - start).min(256);
        let x = Tensor::<2>::from_data(
            TensorData::new(w.features[start * d..(start + b) * d].to_vec(), [b, d]),
            device,
        );
        let c = Tensor::<3>::from_data(
            TensorData::new(
                w.chunks[start * h * a..(start + b) * h * a].to_vec(),
                [b, h, a],
            ),
            device,
        );
        let m = Tensor::<2>::from_data(
            TensorData::new(w.masks[start * h..(start + b) * h].to_vec(), [b, h]),
            device,
        );
        let vec = |t: Tensor<1>| t.into_data().try_to_vec::<f32>().expect("floats");
        let lz = vec(nets.logpzo.score(x.clone()));
        let rn = vec(nets.rnd.score(x, c, m));
        out.extend(lz.iter().zip(&rn).map(|(l, r)| (*l as f64, *r as f64)));
    }
    out
}

/// Per-episode series (ordered by window start) of one score.
fn series(set: &ChunkSet, s: &[(f64, f64)], pick: fn(&(f64, f64)) -> f64) -> Vec<Vec<f64>> {
    let mut by_ep: Vec<Vec<f64>> = vec![Vec::new(); set.episodes.len()];
    for (smp, v) in set.samples.iter().zip(s) {
        by_ep[smp.episode].push(pick(v));
    }
    by_ep.into_iter().filter(|v| !v.is_empty()).collect()
}

/// The task of the set's `e`-th episode: the task text at its first frame.
fn task_of(set: &ChunkSet, e: usize) -> &str {
    set.instruction_at(e, 0)
}

/// One calibration episode for [`task_bands`]: its task and its logpZO
/// and RND series.
pub type TaskSeries = (String, Vec<f64>, Vec<f64>);

/// Bands per task from calibration episodes: each task with at least `min`
/// episodes, and enough to split into shape and calibration series, gets
/// its own; the rest none (they are judged by the band of all).
pub fn task_bands(
    episodes: &[TaskSeries],
    band: &BandConfig,
    min: usize,
) -> Result<std::collections::BTreeMap<String, (FunctionalBand, FunctionalBand)>, ConformalError> {
    let mut tasks: Vec<&str> = episodes.iter().map(|(t, _, _)| t.as_str()).collect();
    tasks.sort_unstable();
    tasks.dedup();
    let mut out = std::collections::BTreeMap::new();
    for task in tasks {
        let mine: Vec<&TaskSeries> = episodes.iter().filter(|(t, _, _)| t == task).collect();
        if mine.len() < min.max(1) {
            continue;
        }
        let logpzo: Vec<Vec<f64>> = mine.iter().map(|e| e.1.clone()).collect();
        let rnd: Vec<Vec<f64>> = mine.iter().map(|e| e.2.clone()).collect();
        let l = FunctionalBand::calibrate(&logpzo, band);
        let r = FunctionalBand::calibrate(&rnd, band);
        match (l, r) {
            (Ok(l), Ok(r)) => {
                out.insert(task.to_string(), (l, r));
            }
            (Err(ConformalError::TooFew { .. }), _) | (_, Err(ConformalError::TooFew { .. })) => {}
            (Err(e), _) | (_, Err(e)) => return Err(e),
        }
    }
    Ok(out)
}

/// logpZO's flow loss plus RND's distillation loss on the fitting windows.
struct FitObjective<'a> {
    fit: &'a Windows,
    fc: &'a FailDetectConfig,
    /// Horizon, action and feature dimensions.
    dims: (usize, usize, usize),
    autodiff: Device,
}

impl Objective for FitObjective<'_> {
    type Model = Nets;
    /// Window indices, flow noise `[b, d]` and flow times `[b]`.
    type Draw = (Vec<usize>, Vec<f32>, Vec<f32>);

    fn batch_size(&self) -> usize {
        self.fc.batch_size
    }

    fn draw(&self, step: usize) -> Self::Draw {
        let seed = fit::step_seed(self.fc.seed, step);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (b, d) = (self.fc.batch_size, self.dims.2);
        let idx: Vec<usize> = (0..b).map(|_| rng.random_range(0..self.fit.n)).collect();
        let x1 = normals(&mut rng, b * d);
        let t = (0..b).map(|_| rng.random::<f32>()).collect();
        (idx, x1, t)
    }

    fn loss(&self, nets: &Nets, (idx, x1, t): &Self::Draw, part: Range<usize>) -> Tensor<1> {
        let ((h, a, d), b, dev) = (self.dims, part.len(), &self.autodiff);
        let idx = &idx[part.clone()];
        let gather = |v: &[f32], per: usize| -> Vec<f32> {
            idx.iter()
                .flat_map(|&i| v[i * per..(i + 1) * per].iter().copied())
                .collect()
        };
        let w = self.fit;
        let x0 = Tensor::<2>::from_data(TensorData::new(gather(&w.features, d), [b, d]), dev);
        let chunks =
            Tensor::<3>::from_data(TensorData::new(gather(&w.chunks, h * a), [b, h, a]), dev);
        let mask = Tensor::<2>::from_data(TensorData::new(gather(&w.masks, h), [b, h]), dev);
        let x1 = x1[part.start * d..part.end * d].to_vec();
        let x1 = Tensor::<2>::from_data(TensorData::new(x1, [b, d]), dev);
        let t = Tensor::<1>::from_data(TensorData::new(t[part].to_vec(), [b]), dev);
        nets.logpzo.loss(x0.clone(), x1, t) + nets.rnd.loss(x0, chunks, mask)
    }

    fn measures(&self) -> Option<(&'static str, Goal)> {
        None
    }

    fn validate(&self, _: &Nets) -> f64 {
        f64::NAN
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct FailDetectSummary {
    pub run: PathBuf,
    pub fit_episodes: usize,
    pub calibration_episodes: usize,
    pub fit_windows: usize,
    pub final_loss: f64,
    pub seconds: f64,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> BaselineError + '_ {
    move |source| BaselineError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Fits logpZO and RND on the features of `policy_file`'s policy and
/// calibrates their bands; writes `run/fail_detect.sfxf`.
pub fn train_fail_detect(
    ds: &Dataset,
    policy_file: &Path,
    fc: FailDetectConfig,
    run: &Path,
    device: &Device,
    obs: &dyn Progress,
) -> Result<FailDetectSummary, BaselineError> {
    let started = std::time::Instant::now();
    if !(fc.calibration_fraction > 0.0 && fc.calibration_fraction < 1.0) {
        return Err(BaselineError::Config(format!(
            "the calibration fraction must be in (0, 1), got {}",
            fc.calibration_fraction
        )));
    }
    std::fs::create_dir_all(run).map_err(io(run))?;
    let (pmeta, policy) = load_policy(policy_file, device)?;
    pmeta
        .dataset
        .check(ds)
        .map_err(|e| BaselineError::Config(format!("{}: {e}", policy_file.display())))?;
    let order = seeded_order(pmeta.clean_train.len(), fc.seed);
    let n_cal = ((pmeta.clean_train.len() as f64) * fc.calibration_fraction).round() as usize;
    let mut calibration: Vec<u64> = order[..n_cal]
        .iter()
        .map(|&i| pmeta.clean_train[i])
        .collect();
    calibration.extend(clean_episodes(ds, &pmeta.split.val)?);
    calibration.sort_unstable();
    let mut fit: Vec<u64> = order[n_cal..]
        .iter()
        .map(|&i| pmeta.clean_train[i])
        .collect();
    fit.sort_unstable();
    if fit.is_empty() {
        return Err(BaselineError::Config(
            "no episodes left to fit FAIL-Detect on".into(),
        ));
    }
    let cfg = &pmeta.config;
    let (h, a, d) = (cfg.base.horizon, cfg.base.action_dim, cfg.feature_dim());
    obs.loading("fitting", fit.len());
    let fit_set = load_windows(ds, &pmeta.spec, cfg, &fit, fc.stride, fc.threads, obs)?;
    let mut fw = windows(&policy, &pmeta, &fit_set, device);
    drop(fit_set);
    let fnorm = FeatureNorm::fit(&fw.features, d);
    fnorm.apply(&mut fw.features);

    let lz_cfg = LogpZoConfig::new(d)
        .with_hidden(fc.hidden)
        .with_depth(fc.depth);
    let rnd_cfg = RndConfig::new(d, h, a)
        .with_hidden(fc.hidden)
        .with_depth(fc.depth);
    let ad = device.clone().autodiff();
    let nets = sidefx_critic::seeding::seeded(&ad, fc.seed, || {
        sidefx_critic::checkpoint::number_params(Nets {
            logpzo: lz_cfg.init(&ad),
            rnd: rnd_cfg.init(&ad),
        })
    });
    let steps = match fc.epochs {
        Some(e) => (e * fw.n).div_ceil(fc.batch_size.max(1)),
        None => fc.steps,
    };
    // Adam at a constant rate, as FAIL-Detect trains (no warm-up, no decay,
    // no clipping).
    let optim = OptimConfig::new()
        .with_lr(fc.lr)
        .with_warmup_steps(1)
        .with_min_lr_ratio(1.0)
        .with_weight_decay(0.0)
        .with_clip_norm(0.0)
        .with_total_steps(steps.max(1));
    let mut trainer = Trainer::new(optim);
    let objective = FitObjective {
        fit: &fw,
        fc: &fc,
        dims: (h, a, d),
        autodiff: ad.clone(),
    };
    let schedule = Schedule {
        max_steps: steps,
        // The loss history's interval; FAIL-Detect validates nothing.
        eval_every: 100,
        patience: usize::MAX,
        min_steps: 0,
        threads: fc.threads,
        ema: 0.0,
    };
    let state = RunState::new(Goal::Minimise);
    let fitted = fit::fit(
        &objective,
        nets,
        None,
        &mut trainer,
        state,
        &schedule,
        &mut NoCheckpoints,
        &ad,
        obs,
    )
    .unwrap_or_else(|never| match never {});
    let history = fitted.losses;
    let nets = fitted.model;
    let nets = nets.valid();

    obs.loading("calibration", calibration.len());
    let cal_set = load_windows(
        ds,
        &pmeta.spec,
        cfg,
        &calibration,
        fc.stride,
        fc.threads,
        obs,
    )?;
    let mut cw = windows(&policy, &pmeta, &cal_set, device);
    fnorm.apply(&mut cw.features);
    let s = scores(&nets, &cw, d, h, a, device);
    let (lz, rn) = (series(&cal_set, &s, |v| v.0), series(&cal_set, &s, |v| v.1));
    let (alpha, rule) = (fc.band.alpha, fc.band.rule);
    let per_task = if fc.per_task {
        // One pass over the windows, each into its episode's two series.
        let mut episodes: Vec<TaskSeries> = (0..cal_set.episodes.len())
            .map(|e| (task_of(&cal_set, e).to_string(), Vec::new(), Vec::new()))
            .collect();
        for (smp, v) in cal_set.samples.iter().zip(&s) {
            episodes[smp.episode].1.push(v.0);
            episodes[smp.episode].2.push(v.1);
        }
        episodes.retain(|(_, l, _)| !l.is_empty());
        task_bands(&episodes, &fc.band, fc.min_task_episodes)?
    } else {
        Default::default()
    };
    let bands = Bands {
        logpzo: FunctionalBand::calibrate(&lz, &fc.band)?,
        rnd: FunctionalBand::calibrate(&rn, &fc.band)?,
        logpzo_cumulative: CumulativeThreshold::calibrate(&lz, alpha, rule)?,
        rnd_cumulative: CumulativeThreshold::calibrate(&rn, alpha, rule)?,
        per_task,
    };
    let meta = FailDetectMeta {
        policy: policy_file.to_path_buf(),
        dataset: DatasetFingerprint::of(ds),
        config: fc,
        logpzo: lz_cfg,
        rnd: rnd_cfg,
        features: fnorm,
        fit_episodes: fit,
        calibration_episodes: calibration,
        bands,
        history,
    };
    let file = run.join(FAIL_DETECT_FILE);
    let json = serde_json::to_vec(&meta).map_err(|e| BaselineError::Config(e.to_string()))?;
    let weights = checkpoint::weights_of(&file, &nets)?;
    write_container(&file, FAIL_DETECT, &json, &weights, &[])?;
    Ok(FailDetectSummary {
        run: run.to_path_buf(),
        fit_episodes: meta.fit_episodes.len(),
        calibration_episodes: meta.calibration_episodes.len(),
        fit_windows: fw.n,
        final_loss: meta.history.last().map_or(f64::NAN, |h| h.1),
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// A trained FAIL-Detect run with its policy.
pub struct FailDetect {
    pub meta: FailDetectMeta,
    pub nets: Nets,
    pub policy_meta: PolicyMeta,
    pub policy: Policy,
}

pub fn load_fail_detect(path: &Path, device: &Device) -> Result<FailDetect, BaselineError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let Sections { json, weights, .. } = read_container(path, FAIL_DETECT, &bytes)?;
    let meta: FailDetectMeta =
        serde_json::from_slice(json).map_err(|e| CheckpointError::Corrupt {
            path: path.to_path_buf(),
            detail: format!("meta section: {e}"),
        })?;
    let init = Nets {
        logpzo: meta.logpzo.init(device),
        rnd: meta.rnd.init(device),
    };
    let nets = checkpoint::load_weights(path, init, weights)?;
    let (policy_meta, policy) = load_policy(&meta.policy, device)?;
    Ok(FailDetect {
        meta,
        nets,
        policy_meta,
        policy,
    })
}

/// One FAIL-Detect score's view of a set of episodes.
#[derive(Debug, Clone)]
pub struct Scored {
    /// Per window of the set, in its sample order.
    pub outcomes: Vec<ChunkOutcome>,
    /// Per window: the score compared (the running sum in the cumulative
    /// mode) and the threshold it was compared with.
    pub compared: Vec<(f64, f64)>,
    /// Per episode of the set: the first flagged window, if any.
    pub first_crossing: Vec<Option<usize>>,
    /// Per window: its dataset episode and start frame.
    pub windows: Vec<(u64, usize)>,
}

/// Scores every window of `episodes` (at the run's stride) with both
/// scores, flagged as `mode` says: `(logpZO, RND)`.
pub fn score_episodes(
    fd: &FailDetect,
    ds: &Dataset,
    episodes: &[u64],
    mode: Mode,
    device: &Device,
    obs: &dyn Progress,
) -> Result<(Scored, Scored), BaselineError> {
    let (m, pm) = (&fd.meta, &fd.policy_meta);
    let cfg = &pm.config;
    let (h, a, d) = (cfg.base.horizon, cfg.base.action_dim, cfg.feature_dim());
    obs.loading("scoring", episodes.len());
    let set = load_windows(
        ds,
        &pm.spec,
        cfg,
        episodes,
        m.config.stride,
        m.config.threads,
        obs,
    )?;
    let mut w = windows(&fd.policy, pm, &set, device);
    m.features.apply(&mut w.features);
    let s = scores(&fd.nets, &w, d, h, a, device);
    let b = &m.bands;
    let judge = |which: usize, cumulative: &CumulativeThreshold, pick: fn(&(f64, f64)) -> f64| {
        let n = set.episodes.len();
        let (mut k_in_ep, mut sum, mut first) = (vec![0usize; n], vec![0.0; n], vec![None; n]);
        let mut latched = vec![0.0f64; n];
        let mut compared = Vec::with_capacity(set.samples.len());
        let outcomes = set
            .samples
            .iter()
            .zip(&s)
            .map(|(smp, v)| {
                let e = smp.episode;
                let k = k_in_ep[e];
                k_in_ep[e] += 1;
                sum[e] += pick(v);
                let bands = b.for_task(task_of(&set, e));
                let band = if which == 0 { bands.0 } else { bands.1 };
                let (score, upper) = match mode {
                    Mode::Band | Mode::Latched => (pick(v), band.upper(k)),
                    Mode::Cumulative => (sum[e], cumulative.threshold),
                };
                compared.push((score, upper));
                if score >= upper && first[smp.episode].is_none() {
                    first[smp.episode] = Some(k);
                }
                let mut flag = flag_score(score, upper);
                if mode == Mode::Latched {
                    latched[e] = latched[e].max(flag);
                    flag = latched[e];
                }
                ChunkOutcome::new(flag, &smp.label)
            })
            .collect();
        let windows = set
            .samples
            .iter()
            .map(|smp| (set.episodes[smp.episode].index, smp.window.start))
            .collect();
        Scored {
            outcomes,
            compared,
            first_crossing: first,
            windows,
        }
    };
    Ok((
        judge(0, &b.logpzo_cumulative, |v| v.0),
        judge(1, &b.rnd_cumulative, |v| v.1),
    ))
}

/// `0.5 · S/U`: ≥ 0.5 exactly when `S ≥ U` (for U > 0).
pub fn flag_score(score: f64, upper: f64) -> f64 {
    if upper > 0.0 {
        0.5 * score / upper
    } else if score >= upper {
        1.0
    } else {
        0.0
    }
}
