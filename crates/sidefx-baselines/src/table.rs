//! The paper's Table I: for each dataset, the side effect critic (flow),
//! the critic with the BCE head, the scene-only critic, and FAIL-Detect's
//! logpZO and RND, each judged on the same held-out episodes at the chunk
//! level (recall, balanced accuracy, MCC), with a confusion-matrix picture
//! per row.

use crate::BaselineError;
use crate::burn;
use crate::faildetect::{Mode, load_fail_detect, score_episodes};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use sidefx_core::EvaluationRecord;
use sidefx_core::Progress;
use sidefx_core::metrics::{
    Bootstrap, ChunkEvaluation, ConfusionMatrix, DEFAULT_THRESHOLD, Interval, ScoredChunk,
};
use sidefx_critic::checkpoint;
use sidefx_critic::eval::{EvalConfig, EvalEpisodes, evaluate};
use sidefx_critic::train::BEST;
use sidefx_dataset::reader::Dataset;
use std::path::{Path, PathBuf};

/// The runs to compare on one dataset; any may be missing.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct TableInputs {
    /// Column heading (e.g. "sim").
    pub name: String,
    pub data: PathBuf,
    pub flow: Option<PathBuf>,
    pub bce: Option<PathBuf>,
    pub scene_only: Option<PathBuf>,
    /// A FAIL-Detect file (`fail_detect.sfxf`) or the folder holding it.
    pub fail_detect: Option<PathBuf>,
}

/// One method's row: its metrics and the evaluation record they come from
/// (the method, how it was read, and every scored chunk).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TableRow {
    pub recall: f64,
    pub balanced_accuracy: f64,
    pub mcc: f64,
    pub confusion: ConfusionMatrix,
    pub roc_auc: Option<f64>,
    /// MCC's 95 % interval over the episodes (see
    /// [`sidefx_core::metrics::Bootstrap`]); `None` with fewer than two.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mcc_interval: Option<Interval>,
    pub record: EvaluationRecord,
}

impl TableRow {
    pub fn method(&self) -> &str {
        &self.record.method
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TableSection {
    pub name: String,
    pub data: PathBuf,
    pub held_out_episodes: usize,
    pub chunks: u64,
    /// Actions per chunk (H) of every row.
    pub horizon: usize,
    pub stride: usize,
    pub rows: Vec<TableRow>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Table {
    pub sections: Vec<TableSection>,
}

impl Table {
    /// The table with each record's chunks left out: the figures alone,
    /// small enough to print.
    pub fn figures(&self) -> Table {
        let mut t = self.clone();
        for s in &mut t.sections {
            for r in &mut s.rows {
                r.record.chunks.clear();
            }
        }
        t
    }
}

pub const METHODS: [&str; 7] = [
    "side effect critic (flow)",
    "side effect critic (BCE head)",
    "scene-only critic",
    "FAIL-Detect logpZO",
    "FAIL-Detect RND",
    "FAIL-Detect logpZO (latched)",
    "FAIL-Detect RND (latched)",
];

fn row(e: &ChunkEvaluation, record: EvaluationRecord) -> TableRow {
    TableRow {
        recall: e.scores.recall,
        balanced_accuracy: e.scores.balanced_accuracy,
        mcc: e.scores.mcc,
        confusion: e.confusion,
        roc_auc: e.roc_auc,
        mcc_interval: Bootstrap::default()
            .intervals(&record.chunks, record.threshold)
            .map(|i| i.mcc),
        record,
    }
}

/// Judges every given run of one dataset at chunk stride `stride`.
pub fn section(
    inputs: &TableInputs,
    stride: usize,
    device: &Device,
    obs: &dyn Progress,
) -> Result<TableSection, BaselineError> {
    let ds = Dataset::open(&inputs.data)?;
    let ec = EvalConfig {
        stride,
        episodes: EvalEpisodes::HeldOut,
        ..EvalConfig::default()
    };
    let mut rows = Vec::new();
    let mut held_out: Option<(Vec<u64>, PathBuf)> = None;
    let mut same_split = |eps: &[u64], run: &Path| -> Result<(), BaselineError> {
        match &held_out {
            None => held_out = Some((eps.to_vec(), run.to_path_buf())),
            Some((h, first)) if h.as_slice() != eps => {
                return Err(BaselineError::Config(format!(
                    "{} and {} hold out different episodes of {}: train them with the same split settings",
                    first.display(),
                    run.display(),
                    inputs.data.display()
                )));
            }
            Some(_) => {}
        }
        Ok(())
    };
    let mut chunks = 0;
    let mut horizon = None;
    let mut same_horizon = |h: usize, run: &Path| -> Result<(), BaselineError> {
        match horizon {
            Some(first) if first != h => Err(BaselineError::Config(format!(
                "{} scores chunks of {h} actions, the other runs of {} chunks of {first}",
                run.display(),
                inputs.data.display()
            ))),
            _ => {
                horizon = Some(h);
                Ok(())
            }
        }
    };
    let critics = [&inputs.flow, &inputs.bce, &inputs.scene_only];
    for (method, run) in METHODS.iter().zip(critics) {
        let Some(run) = run else { continue };
        let file = checkpoint::run_file(run, BEST);
        let meta = checkpoint::read_meta(&file)?;
        same_split(&meta.split.test, &file)?;
        same_horizon(meta.config.horizon, &file)?;
        // `flow_start: None`: a flow critic is read the way its training validated it
        let r = evaluate(&ds, &file, &ec, device, &|what, done, total| {
            obs.progress(&format!("{method}: {what}"), done, total)
        })
        .map_err(|e| BaselineError::Config(e.to_string()))?;
        chunks = r.evaluation.chunks;
        let mut record = r.record;
        record.method = method.to_string();
        rows.push(row(&r.evaluation, record));
    }
    if let Some(run) = &inputs.fail_detect {
        let file = checkpoint::run_file(run, crate::faildetect::FAIL_DETECT_FILE);
        let fd = load_fail_detect(&file, device)?;
        fd.policy_meta
            .dataset
            .check(&ds)
            .map_err(|e| BaselineError::Config(format!("{}: {e}", file.display())))?;
        if fd.meta.config.stride != stride {
            return Err(BaselineError::Config(format!(
                "{} scores every {} frames (its band's time step); judge it at --stride {}",
                file.display(),
                fd.meta.config.stride,
                fd.meta.config.stride
            )));
        }
        let test = fd.policy_meta.split.test.clone();
        same_split(&test, &file)?;
        let h = fd.policy_meta.config.base.horizon;
        same_horizon(h, &file)?;
        let (lz, rnd) = score_episodes(&fd, &ds, &test, Mode::Band, device, obs)?;
        let (lz_l, rnd_l) = score_episodes(&fd, &ds, &test, Mode::Latched, device, obs)?;
        for (method, s) in METHODS[3..].iter().zip([lz, rnd, lz_l, rnd_l]) {
            let e = ChunkEvaluation::compute(&s.outcomes, DEFAULT_THRESHOLD)
                .map_err(|e| BaselineError::Config(format!("{}: {e}", inputs.data.display())))?;
            chunks = e.chunks;
            let record = EvaluationRecord {
                method: method.to_string(),
                run: file.clone(),
                dataset: inputs.data.clone(),
                horizon: h,
                stride,
                threshold: DEFAULT_THRESHOLD,
                flow_start: None,
                split: EvalEpisodes::HeldOut,
                episodes: test.clone(),
                chunks: s
                    .windows
                    .iter()
                    .zip(&s.outcomes)
                    .map(|(&(episode, start), &outcome)| ScoredChunk {
                        episode,
                        start,
                        outcome,
                        actions: Vec::new(),
                    })
                    .collect(),
            };
            rows.push(row(&e, record));
        }
    }
    Ok(TableSection {
        name: inputs.name.clone(),
        data: inputs.data.clone(),
        held_out_episodes: held_out.map_or(0, |(h, _)| h.len()),
        chunks,
        horizon: horizon.unwrap_or(sidefx_core::DEFAULT_HORIZON),
        stride,
        rows,
    })
}

pub fn build(
    inputs: &[TableInputs],
    stride: usize,
    device: &Device,
    obs: &dyn Progress,
) -> Result<Table, BaselineError> {
    Ok(Table {
        sections: inputs
            .iter()
            .map(|i| section(i, stride, device, obs))
            .collect::<Result<_, _>>()?,
    })
}
