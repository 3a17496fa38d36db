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
use sidefx_critic::checkpoint::{self, CheckpointMeta};
use sidefx_critic::eval::{EvalConfig, EvalEpisodes, EvalReport, evaluate};
use sidefx_critic::pi::critic::PiInit;
use sidefx_critic::train::BEST;
use sidefx_critic::train::TrainConfig;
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
    /// The fine-tuned VLM: a critic on PaliGemma (no robot pretraining)
    /// without action conditioning, the stand-in for the paper's
    /// fine-tuned Qwen3-VL.
    #[serde(default)]
    pub vlm: Option<PathBuf>,
}

/// Table II's runs on one dataset: critics that differ only in what
/// initialised their backbone; any may be missing.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct BackboneInputs {
    pub name: String,
    pub data: PathBuf,
    pub pi05: Option<PathBuf>,
    pub pi0: Option<PathBuf>,
    pub paligemma: Option<PathBuf>,
}

/// Which table: the methods (Table I) or the backbones (Table II).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TableKind {
    #[default]
    Methods,
    Backbones,
}

impl TableKind {
    pub fn is_methods(&self) -> bool {
        *self == TableKind::Methods
    }

    /// Its rows' names, in order.
    pub fn rows(self) -> &'static [&'static str] {
        match self {
            TableKind::Methods => &METHODS,
            TableKind::Backbones => &BACKBONES,
        }
    }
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
    #[serde(default, skip_serializing_if = "TableKind::is_methods")]
    pub kind: TableKind,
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

/// Table I's rows (the fine-tuned VLM last, so that the others keep the
/// places, and colours, they had before it joined).
pub const METHODS: [&str; 8] = [
    "side effect critic (flow)",
    "side effect critic (BCE head)",
    "scene-only critic",
    "FAIL-Detect logpZO",
    "FAIL-Detect RND",
    "FAIL-Detect logpZO (latched)",
    "FAIL-Detect RND (latched)",
    "fine-tuned VLM (PaliGemma, scene only)",
];

/// Table II's rows: the backbone's initialisation.
pub const BACKBONES: [&str; 3] = ["π0.5", "π0", "PaliGemma (no robot pretraining)"];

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

/// One dataset's section with the whole evaluation of each critic in it:
/// what the table keeps of one (its record) and what it does not (its
/// choice among candidate chunks, per-task scores, timelines), so a caller
/// wanting those does not judge the held-out episodes a second time.
#[derive(Debug, Clone)]
pub struct EvaluatedSection {
    pub section: TableSection,
    /// The critics' evaluations, in the order of their rows (FAIL-Detect's
    /// rows have none); each record's method is its row's.
    pub reports: Vec<EvalReport>,
}

impl EvaluatedSection {
    /// The evaluation of the row named `method` (one of [`METHODS`]).
    pub fn report(&self, method: &str) -> Option<&EvalReport> {
        self.reports.iter().find(|r| r.record.method == method)
    }
}

/// Judges every given run of one dataset at chunk stride `stride`.
pub fn section(
    inputs: &TableInputs,
    stride: usize,
    device: &Device,
    obs: &dyn Progress,
) -> Result<TableSection, BaselineError> {
    evaluated_section(inputs, stride, device, obs).map(|s| s.section)
}

/// [`section`], keeping each critic's whole evaluation.
pub fn evaluated_section(
    inputs: &TableInputs,
    stride: usize,
    device: &Device,
    obs: &dyn Progress,
) -> Result<EvaluatedSection, BaselineError> {
    let ds = Dataset::open(&inputs.data)?;
    let ec = EvalConfig {
        stride,
        episodes: EvalEpisodes::HeldOut,
        ..EvalConfig::default()
    };
    let mut rows = Vec::new();
    let mut reports = Vec::new();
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
    let critics = [
        (METHODS[0], &inputs.flow),
        (METHODS[1], &inputs.bce),
        (METHODS[2], &inputs.scene_only),
    ];
    let mut judge = |method: &str,
                     run: &Path,
                     check: &dyn Fn(&CheckpointMeta) -> Result<(), String>|
     -> Result<(), BaselineError> {
        let file = checkpoint::run_file(run, BEST);
        let meta = checkpoint::read_meta(&file)?;
        check(&meta).map_err(|e| BaselineError::Config(format!("{}: {e}", file.display())))?;
        same_split(&meta.split.test, &file)?;
        same_horizon(meta.config.horizon, &file)?;
        // `flow_start: None`: a flow critic is read the way its training validated it
        let mut r = evaluate(&ds, &file, &ec, device, &|what, done, total| {
            obs.progress(&format!("{method}: {what}"), done, total)
        })
        .map_err(|e| BaselineError::Config(e.to_string()))?;
        chunks = r.evaluation.chunks;
        r.record.method = method.to_string();
        rows.push(row(&r.evaluation, r.record.clone()));
        reports.push(r);
        Ok(())
    };
    for (method, run) in critics {
        if let Some(run) = run {
            judge(method, run, &|_| Ok(()))?;
        }
    }
    if let Some(run) = &inputs.vlm {
        judge(METHODS[7], run, &|m| {
            let c = &m.config;
            match &c.pi {
                Some(pi) if pi.init == PiInit::PaliGemma && !c.action_conditioning => Ok(()),
                _ => Err("the fine-tuned VLM is a critic on PaliGemma without action conditioning (train --backbone paligemma --init … --scene-only)".into()),
            }
        })?;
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
        for (method, s) in METHODS[3..7].iter().zip([lz, rnd, lz_l, rnd_l]) {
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
    let section = TableSection {
        name: inputs.name.clone(),
        data: inputs.data.clone(),
        held_out_episodes: held_out.map_or(0, |(h, _)| h.len()),
        chunks,
        horizon: horizon.unwrap_or(sidefx_core::DEFAULT_HORIZON),
        stride,
        rows,
    };
    Ok(EvaluatedSection { section, reports })
}

pub fn build(
    inputs: &[TableInputs],
    stride: usize,
    device: &Device,
    obs: &dyn Progress,
) -> Result<Table, BaselineError> {
    Ok(Table {
        kind: TableKind::Methods,
        sections: inputs
            .iter()
            .map(|i| section(i, stride, device, obs))
            .collect::<Result<_, _>>()?,
    })
}

/// Table II on one dataset: each critic judged on the same held-out
/// episodes. The runs must differ only in their backbone's initialisation:
/// the same head, action conditioning, flow steps and training settings.
pub fn backbone_section(
    inputs: &BackboneInputs,
    stride: usize,
    device: &Device,
    obs: &dyn Progress,
) -> Result<TableSection, BaselineError> {
    let runs = [
        (BACKBONES[0], PiInit::Pi05, &inputs.pi05),
        (BACKBONES[1], PiInit::Pi0, &inputs.pi0),
        (BACKBONES[2], PiInit::PaliGemma, &inputs.paligemma),
    ];
    let mut first: Option<(PathBuf, String)> = None;
    let mut critics = TableInputs {
        name: inputs.name.clone(),
        data: inputs.data.clone(),
        ..TableInputs::default()
    };
    let mut rows = Vec::new();
    let mut section_of = None;
    for (label, init, run) in runs {
        let Some(run) = run else { continue };
        let file = checkpoint::run_file(run, BEST);
        let meta = checkpoint::read_meta(&file)?;
        let bad = |e: String| BaselineError::Config(format!("{}: {e}", file.display()));
        match &meta.config.pi {
            Some(pi) if pi.init == init => {}
            Some(pi) => {
                return Err(bad(format!(
                    "its backbone started from {}, not {label}",
                    pi.init.label()
                )));
            }
            None => return Err(bad("not a critic on a π backbone".into())),
        }
        let c = &meta.config;
        let pi = c.pi.as_ref().expect("checked above");
        let (l, v) = (&pi.model.paligemma.language, &pi.model.paligemma.vision);
        // Threads change no figure; everything else that could is compared.
        let train = TrainConfig {
            threads: 0,
            ..meta.train.clone()
        };
        let settings = serde_json::json!({
            "head": format!("{:?}", c.head),
            "action_conditioning": c.action_conditioning,
            "flow_steps": c.flow_steps,
            "horizon": c.horizon,
            "cameras": c.cameras,
            "train": train,
            "freeze": [pi.freeze_vision, pi.freeze_language],
            "bf16": pi.bf16,
            "prompt_len": pi.prompt_len,
            "suffix_actions": pi.suffix_actions,
            "size": [l.width, l.layers, v.width, v.layers, v.image_size],
        })
        .to_string();
        match &first {
            Some((f, s)) if *s != settings => {
                return Err(bad(format!(
                    "it was trained with other settings than {} (head, action conditioning, flow steps, horizon, training, or the backbone's freezing, precision, prompt or size); Table II compares initialisations alone",
                    f.display()
                )));
            }
            Some(_) => {}
            None => first = Some((file.clone(), settings)),
        }
        critics.flow = Some(run.clone());
        let mut s = section(&critics, stride, device, obs)?;
        for mut r in s.rows.drain(..) {
            r.record.method = label.to_string();
            rows.push(r);
        }
        section_of = Some(s);
    }
    let mut s = section_of.ok_or_else(|| {
        BaselineError::Config(format!("no runs given for {}", inputs.data.display()))
    })?;
    s.rows = rows;
    Ok(s)
}

/// Table II over the runs of each dataset.
pub fn build_backbones(
    inputs: &[BackboneInputs],
    stride: usize,
    device: &Device,
    obs: &dyn Progress,
) -> Result<Table, BaselineError> {
    Ok(Table {
        kind: TableKind::Backbones,
        sections: inputs
            .iter()
            .map(|i| backbone_section(i, stride, device, obs))
            .collect::<Result<_, _>>()?,
    })
}
